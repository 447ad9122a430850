//! Where handlers write what they send, and the spare buffers messages are built from.
//!
//! Every message of a step carries per-lane arrays. Building them from fresh `Vec`s cost about
//! thirty heap allocations a training step; instead a receiver hands the arrays of a message
//! it has consumed back to the [`Spares`] of its [`Outbox`] ([`Message::recycle`]), and a
//! sender takes its arrays from there. In one process the router owns one outbox for every
//! node, so the arrays circulate and a step in steady state allocates nothing; a process
//! keeps its own.

use crate::message::{
    Envelope, FactorBatch, FactorHeader, LaneContribution, LaneDecision, LaneObservation, Message, Observations,
};
use crate::{ContributionTables, Endpoint, Factors, MAX_AGENTS};

/// Spare buffers kept per element type: at most this many each (enough for a step's
/// messages; more would only hold memory).
const KEEP: usize = 64;

/// A buffer type [`Spares`] keeps.
pub trait Spare: Default {
    /// An empty buffer, a spare one if there is one.
    fn take_from(spares: &mut Spares) -> Self;
    /// Keeps the buffer's memory for a later [`Spare::take_from`] (dropped if enough are kept,
    /// or if it never allocated).
    fn give_to(self, spares: &mut Spares);
}

/// Spare buffers, emptied, with their capacity.
#[derive(Debug, Default)]
pub struct Spares {
    u8s: Vec<Vec<u8>>,
    u32s: Vec<Vec<u32>>,
    f64s: Vec<Vec<f64>>,
    joints: Vec<Vec<[u8; MAX_AGENTS]>>,
    headers: Vec<Vec<FactorHeader>>,
    observations: Vec<Vec<LaneObservation>>,
    decisions: Vec<Vec<LaneDecision>>,
    contributions: Vec<Vec<LaneContribution>>,
    /// The boxes themselves are what is kept (a message holds a box).
    #[allow(clippy::vec_box)]
    factors: Vec<Box<Factors>>,
    #[allow(clippy::vec_box)]
    contribution_tables: Vec<Box<ContributionTables>>,
}

macro_rules! spare_vec {
    ($t:ty, $field:ident) => {
        impl Spare for Vec<$t> {
            fn take_from(spares: &mut Spares) -> Self {
                spares.$field.pop().unwrap_or_default()
            }
            fn give_to(mut self, spares: &mut Spares) {
                if self.capacity() > 0 && spares.$field.len() < KEEP {
                    self.clear();
                    spares.$field.push(self);
                }
            }
        }
    };
}

spare_vec!(u8, u8s);
spare_vec!(u32, u32s);
spare_vec!(f64, f64s);
spare_vec!([u8; MAX_AGENTS], joints);
spare_vec!(FactorHeader, headers);
spare_vec!(LaneObservation, observations);
spare_vec!(LaneDecision, decisions);
spare_vec!(LaneContribution, contributions);

/// A batch is kept as its four arrays, so that a batch decoded from bytes (array by array) and
/// one built here draw on the same buffers.
impl Spare for FactorBatch {
    fn take_from(spares: &mut Spares) -> Self {
        FactorBatch {
            lane_start: spares.take(),
            factors: spares.take(),
            values: spares.take(),
            constants: spares.take(),
        }
    }
    fn give_to(self, spares: &mut Spares) {
        spares.give(self.lane_start);
        spares.give(self.factors);
        spares.give(self.values);
        spares.give(self.constants);
    }
}

/// A message body kept in a box: the bodies with payoff tables, which would make every
/// [`Message`] as large. Their boxes are recycled like the arrays.
pub trait Boxed: Sized {
    /// Where spare boxes of this kind are kept.
    fn pool(spares: &mut Spares) -> &mut Vec<Box<Self>>;
    /// Hands the body's arrays to `spares`, leaving them empty.
    fn give_arrays(&mut self, spares: &mut Spares);
}

impl Boxed for Factors {
    fn pool(spares: &mut Spares) -> &mut Vec<Box<Self>> {
        &mut spares.factors
    }
    fn give_arrays(&mut self, spares: &mut Spares) {
        spares.give(std::mem::take(&mut self.batch));
        if self.riding.capacity() > 0 {
            spares.give(std::mem::take(&mut self.riding));
        }
    }
}

impl Boxed for ContributionTables {
    fn pool(spares: &mut Spares) -> &mut Vec<Box<Self>> {
        &mut spares.contribution_tables
    }
    fn give_arrays(&mut self, spares: &mut Spares) {
        spares.give(std::mem::take(&mut self.batch));
    }
}

impl Spares {
    /// A boxed message body with the given fields, in a spare box if there is one.
    pub fn boxed<T: Boxed>(&mut self, fields: T) -> Box<T> {
        match T::pool(self).pop() {
            Some(mut b) => {
                *b = fields;
                b
            }
            None => Box::new(fields),
        }
    }

    /// A spare box to decode a body into (its contents are to be overwritten).
    pub(crate) fn spare_box<T: Boxed>(&mut self) -> Option<Box<T>> {
        T::pool(self).pop()
    }

    /// Keeps a boxed body's box and arrays.
    pub fn give_box<T: Boxed>(&mut self, mut b: Box<T>) {
        b.give_arrays(self);
        let pool = T::pool(self);
        if pool.len() < KEEP {
            pool.push(b);
        }
    }

    /// An empty buffer, a spare one if there is one.
    pub fn take<T: Spare>(&mut self) -> T {
        T::take_from(self)
    }

    /// A buffer holding a copy of `items`.
    pub fn copy_of<T: Copy>(&mut self, items: &[T]) -> Vec<T>
    where
        Vec<T>: Spare,
    {
        let mut v: Vec<T> = self.take();
        v.extend_from_slice(items);
        v
    }

    /// Keeps `buffer` for a later [`Spares::take`].
    pub fn give<T: Spare>(&mut self, buffer: T) {
        buffer.give_to(self);
    }
}

impl Message {
    /// Hands this message's buffers to `spares` (what a receiver does once it has read it).
    pub fn recycle(self, spares: &mut Spares) {
        match self {
            Message::Observations(mut m) => m.recycle(spares),
            Message::Actions(m) => {
                spares.give(m.lanes);
                spares.give(m.strategy);
            }
            Message::Factors(m) => spares.give_box(m),
            Message::Assignment(m) => spares.give(m.lanes),
            Message::Decisions(m) => spares.give(m.lanes),
            Message::Contributions(m) => spares.give(m.lanes),
            Message::ContributionTables(m) => spares.give_box(m),
            Message::Deltas(m) => spares.give(m.lanes),
            Message::MaxPlus(m) => match m.body {
                crate::MaxPlusBody::Share { scope, tables } => {
                    spares.give(scope);
                    spares.give(tables);
                }
                crate::MaxPlusBody::Mu { values, .. } | crate::MaxPlusBody::Payoffs { values, .. } => {
                    spares.give(values)
                }
                crate::MaxPlusBody::History { actions } | crate::MaxPlusBody::Fixed { actions } => spares.give(actions),
                crate::MaxPlusBody::Best { iterations } => spares.give(iterations),
            },
            // Control messages: once a phase or a run, not worth keeping.
            _ => {}
        }
    }
}

impl Message {
    /// Moves the message out, leaving an empty one in its place (an empty [`Deltas`](crate::message::Deltas) with the
    /// same header, which nothing acts on): how a receiver keeps a message that arrived early
    /// without copying it.
    pub fn take(&mut self) -> Message {
        let header = *self.header();
        std::mem::replace(self, Message::Deltas(crate::Deltas { header, from: 0, to: 0, lanes: Vec::new() }))
    }
}

impl Observations {
    /// Hands this message's buffers to `spares`, leaving it with empty arrays.
    pub fn recycle(&mut self, spares: &mut Spares) {
        spares.give(std::mem::take(&mut self.lane_ids));
        spares.give(std::mem::take(&mut self.lanes));
    }
}

/// What a handler sends, in order, and the spare buffers to build it from.
#[derive(Debug, Default)]
pub struct Outbox {
    envelopes: Vec<Envelope>,
    /// Buffers to build messages from, and to hand consumed messages' buffers to.
    pub spares: Spares,
}

impl Outbox {
    /// An empty outbox.
    pub fn new() -> Outbox {
        Outbox::default()
    }

    /// Queues `msg` for `to`. Inlined, so that a message is built once, in its slot: called,
    /// the 104 bytes were copied twice through the stack, stalling on the store before.
    #[inline]
    pub fn send(&mut self, to: Endpoint, msg: Message) {
        self.envelopes.push(Envelope { to, msg });
    }

    /// Queues an envelope.
    #[inline]
    pub fn push(&mut self, envelope: Envelope) {
        self.envelopes.push(envelope);
    }

    /// Messages queued.
    pub fn len(&self) -> usize {
        self.envelopes.len()
    }

    /// Whether nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.envelopes.is_empty()
    }

    /// The queued messages, in order.
    pub fn envelopes(&self) -> &[Envelope] {
        &self.envelopes
    }

    /// Takes the queued messages out, in order (the outbox keeps its capacity).
    pub fn drain(&mut self) -> std::vec::Drain<'_, Envelope> {
        self.envelopes.drain(..)
    }

    /// Hands every queued message, in order, to `deliver` — each run of consecutive messages to
    /// one destination at once, which a transport sends as one frame — then their buffers to
    /// the spares; stops at the first error (the rest are dropped).
    pub fn flush_runs<E>(&mut self, mut deliver: impl FnMut(Endpoint, &[Envelope]) -> Result<(), E>) -> Result<(), E> {
        let mut result = Ok(());
        let queued = &self.envelopes;
        let mut start = 0;
        while start < queued.len() && result.is_ok() {
            let to = queued[start].to;
            let end = queued[start..].iter().position(|e| e.to != to).map_or(queued.len(), |k| start + k);
            result = deliver(to, &queued[start..end]);
            start = end;
        }
        for e in self.envelopes.drain(..) {
            e.msg.recycle(&mut self.spares);
        }
        result
    }

    /// Swaps the queued messages with `batch` (which must be empty): how a router takes one
    /// generation of messages out for delivery while their handlers queue the next, keeping
    /// both buffers. Delivering generation after generation is first-in first-out.
    pub fn swap_queue(&mut self, batch: &mut Vec<Envelope>) {
        debug_assert!(batch.is_empty());
        std::mem::swap(&mut self.envelopes, batch);
    }

    /// Takes the queued messages out as a `Vec` (allocates; for tests and control paths).
    pub fn take(&mut self) -> Vec<Envelope> {
        std::mem::take(&mut self.envelopes)
    }
}
