//! A message without the run's session token is dropped and counted, never decoded or acted
//! on, and the wait goes on to the next good message.

use std::time::Duration;

use protocol::{Deltas, Endpoint, Header, Message};
use transport::{remove_run_files, Transport, WaitConfig};

#[test]
fn a_message_without_the_session_token_is_dropped_and_counted() {
    let run_id = protocol::derive_seed(std::process::id() as u64, 0x5E55, 7);
    let token = 0x1234_5678_9ABC_DEF0;
    let mut coordinator =
        Transport::open(Endpoint::Coordinator, run_id, 1, WaitConfig::default()).unwrap().with_session(token);
    let mut intruder =
        Transport::open(Endpoint::Agent(0), run_id, 1, WaitConfig::default()).unwrap().with_session(token ^ 1);
    let mut agent = Transport::open(Endpoint::Env, run_id, 1, WaitConfig::default()).unwrap().with_session(token);
    let msg = |to: u8| Message::Deltas(Deltas { header: Header::new(run_id, 0, 0), from: 0, to, lanes: vec![0.5] });
    intruder.send(Endpoint::Coordinator, &msg(9)).unwrap();
    agent.send(Endpoint::Coordinator, &msg(1)).unwrap();
    let got = coordinator
        .recv_valid(Duration::from_secs(5), &|| "a message".into(), &mut protocol::Spares::default())
        .unwrap();
    assert_eq!(got, msg(1), "the forged message got through");
    assert_eq!(coordinator.dropped, 1);
    drop((coordinator, intruder, agent));
    remove_run_files(run_id);
}
