//! One node shape and one in-process router.
//!
//! Every part of a run — the env-server, each agent, the coordinator's schedule — is a
//! transport-free state machine with the same shape: it takes a message and writes what it
//! sends into an [`Outbox`]. The [`Router`] delivers messages between such nodes in one
//! process; the processes' loops deliver them over iceoryx2 instead. Both give the same
//! messages in the same order to every node, hence the same results.

use crate::message::{Envelope, Message};
use crate::outbox::Outbox;

/// A transport-free state machine of the protocol.
pub trait Node {
    /// Why a message could not be acted on.
    type Error;

    /// Handles one message and writes what it sends into `out` (its buffers taken from
    /// `out.spares`). May take the arrays it keeps out of `msg`; the caller recycles the rest.
    fn on(&mut self, msg: &mut Message, out: &mut Outbox) -> Result<(), Self::Error>;
}

/// What delivering one message means for the router.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Go on delivering.
    Continue,
    /// Stop: the work is done (nothing may be left in flight).
    Done,
}

/// Why routing stopped without [`Flow::Done`].
#[derive(Debug, thiserror::Error)]
pub enum RouteError<E> {
    /// A node rejected a message.
    #[error(transparent)]
    Node(E),
    /// No message is in flight but the work is not done.
    #[error("stalled: no message in flight and the work is not done")]
    Stalled,
    /// Done while messages were still in flight.
    #[error("{0} messages still in flight when the work was done")]
    InFlight(usize),
}

/// Delivers messages between the nodes of one process, first in first out, without moving or
/// allocating them: every node writes into one outbox, and the router delivers one generation
/// of messages while their handlers queue the next (swapping the two buffers), then hands the
/// delivered messages' arrays to the outbox's spares.
#[derive(Debug, Default)]
pub struct Router {
    /// Where every node writes what it sends.
    pub outbox: Outbox,
    batch: Vec<Envelope>,
    /// Messages delivered so far.
    pub delivered: u64,
}

impl Router {
    /// An empty router.
    pub fn new() -> Router {
        Router::default()
    }

    /// Delivers every queued message, and every message they cause, to `deliver` (which maps
    /// the destination to a node and hands it the message) until it says [`Flow::Done`].
    pub fn run<E>(
        &mut self,
        mut deliver: impl FnMut(&mut Envelope, &mut Outbox) -> Result<Flow, E>,
    ) -> Result<(), RouteError<E>> {
        let Router { outbox, batch, delivered } = self;
        loop {
            outbox.swap_queue(batch);
            if batch.is_empty() {
                return Err(RouteError::Stalled);
            }
            for k in 0..batch.len() {
                *delivered += 1;
                let flow = deliver(&mut batch[k], outbox).map_err(RouteError::Node)?;
                if flow == Flow::Done {
                    let in_flight = batch.len() - k - 1 + outbox.len();
                    Self::recycle(batch, outbox);
                    return if in_flight > 0 { Err(RouteError::InFlight(in_flight)) } else { Ok(()) };
                }
            }
            Self::recycle(batch, outbox);
        }
    }

    /// Delivers until no message is left in flight (for work without an end message).
    pub fn run_until_quiet<E>(
        &mut self,
        mut deliver: impl FnMut(&mut Envelope, &mut Outbox) -> Result<(), E>,
    ) -> Result<(), E> {
        let Router { outbox, batch, delivered } = self;
        while !outbox.is_empty() {
            outbox.swap_queue(batch);
            for envelope in batch.iter_mut() {
                *delivered += 1;
                deliver(envelope, outbox)?;
            }
            Self::recycle(batch, outbox);
        }
        Ok(())
    }

    fn recycle(batch: &mut Vec<Envelope>, outbox: &mut Outbox) {
        // Last first: popping costs less than a drain, and which spare buffer a later message
        // gets changes only its capacity, never its contents.
        while let Some(envelope) = batch.pop() {
            envelope.msg.recycle(&mut outbox.spares);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Deltas, Header};
    use crate::Endpoint;

    /// Node `k` forwards a message to node `k + 1` and, from node 0, also to node 2: the order
    /// of delivery is first in, first out.
    #[test]
    fn delivery_is_first_in_first_out_and_reports_stalls() {
        let msg = |to: u8| Message::Deltas(Deltas { header: Header::new(1, 0, 0), from: 0, to, lanes: vec![] });
        let mut r = Router::new();
        r.outbox.send(Endpoint::Agent(0), msg(0));
        let mut seen = Vec::new();
        let result: Result<(), RouteError<()>> = r.run(|e, out| {
            let Endpoint::Agent(k) = e.to else { return Ok(Flow::Done) };
            seen.push(k);
            if k == 0 {
                out.send(Endpoint::Agent(1), msg(1));
                out.send(Endpoint::Agent(2), msg(2));
            } else if k == 1 {
                out.send(Endpoint::Agent(3), msg(3));
            } else if k == 3 {
                out.send(Endpoint::Coordinator, msg(9));
            }
            Ok(Flow::Continue)
        });
        assert!(result.is_ok());
        assert_eq!(seen, vec![0, 1, 2, 3]);
        let stalled: Result<(), RouteError<()>> = r.run(|_, _| Ok(Flow::Continue));
        assert!(matches!(stalled, Err(RouteError::Stalled)));
    }
}
