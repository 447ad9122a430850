//! Consecutive messages to one peer travel in one frame and come out one by one, in order; a
//! frame with one bad message, or none, is dropped whole, and the wait goes on to the next good
//! frame.

use std::time::Duration;

use protocol::{Deltas, Endpoint, Header, Message, Outbox};
use transport::{remove_run_files, Transport, WaitConfig};

#[test]
fn a_frame_of_several_messages_is_received_in_order_and_a_bad_one_whole_is_dropped() {
    let run_id = protocol::derive_seed(std::process::id() as u64, 0xF4A3, 1);
    let token = 0x0F0F_1234_5678_9ABC;
    let open = |e| Transport::open(e, run_id, 2, WaitConfig::default()).unwrap().with_session(token);
    let (mut env, mut a0, mut a1) = (open(Endpoint::Env), open(Endpoint::Agent(0)), open(Endpoint::Agent(1)));
    let delta = |run: u64, from: u8, to: u8, d: f64| {
        Message::Deltas(Deltas { header: Header::new(run, 0, 0), from, to, lanes: vec![d] })
    };
    // Three to agent 1, one to env, two more to agent 1: three frames.
    let mut out = Outbox::default();
    for (to, d) in [(1, 1.0), (1, 2.0), (1, 3.0)] {
        out.send(Endpoint::Agent(to), delta(run_id, 0, to, d));
    }
    out.send(Endpoint::Env, delta(run_id, 0, 9, 4.0));
    for d in [5.0, 6.0] {
        out.send(Endpoint::Agent(1), delta(run_id, 0, 1, d));
    }
    a0.send_all(&mut out).unwrap();
    assert_eq!((a0.sent, a0.frames_sent), (6, 3));
    assert!(out.is_empty());
    let mut spares = protocol::Spares::default();
    let mut recv =
        |t: &mut Transport| t.recv_valid(Duration::from_secs(5), &|| "a message".into(), &mut spares).unwrap();
    for d in [1.0, 2.0, 3.0, 5.0, 6.0] {
        assert_eq!(recv(&mut a1), delta(run_id, 0, 1, d));
    }
    assert_eq!(recv(&mut env), delta(run_id, 0, 9, 4.0));
    assert_eq!(a1.received, 5);
    // A frame whose second message belongs to another run: neither is acted on.
    let mut out = Outbox::default();
    out.send(Endpoint::Agent(1), delta(run_id, 0, 1, 7.0));
    out.send(Endpoint::Agent(1), delta(run_id ^ 1, 0, 1, 8.0));
    a0.send_all(&mut out).unwrap();
    a0.send(Endpoint::Agent(1), &delta(run_id, 0, 1, 9.0)).unwrap();
    assert_eq!(recv(&mut a1), delta(run_id, 0, 1, 9.0), "the bad frame was acted on");
    assert_eq!(a1.dropped, 1);
    // A frame without a message is refused too.
    a0.send_frame(Endpoint::Agent(1), std::iter::empty()).unwrap();
    a0.send(Endpoint::Agent(1), &delta(run_id, 0, 1, 10.0)).unwrap();
    assert_eq!(recv(&mut a1), delta(run_id, 0, 1, 10.0));
    assert_eq!(a1.dropped, 2);
    // Polls while nothing is sent do not look into the inbox (once it was found empty), and a
    // frame sent after them is found by the next poll.
    let mut spares = protocol::Spares::default();
    assert!(a1.try_recv(&mut spares).unwrap().is_none());
    let looks = a1.looks;
    for _ in 0..100 {
        assert!(a1.try_recv(&mut spares).unwrap().is_none());
    }
    assert_eq!(a1.looks, looks, "polls of an inbox nobody sent to looked into it");
    a0.send(Endpoint::Agent(1), &delta(run_id, 0, 1, 11.0)).unwrap();
    assert_eq!(a1.try_recv(&mut spares).unwrap(), Some(delta(run_id, 0, 1, 11.0)));
    assert_eq!(a1.looks, looks + 1);
    drop((env, a0, a1));
    remove_run_files(run_id);
}
