//! Messages between processes over iceoryx2 shared memory.
//!
//! Every endpoint (coordinator, env-server, agent i) has one **inbox**: a publish-subscribe
//! service of byte slices that every other process publishes into, and a **sleeping flag** in
//! shared memory ([`SleepFlag`]). A message is encoded by the [`codec`], written into a loaned
//! shared memory slice and sent; if the receiver is blocked, its flag's futex is woken. Each run
//! has its own iceoryx2 prefix, so two runs never see each other's services.
//!
//! Waiting never spins without bound: a receiver checks its inbox, then yields the CPU for a
//! bounded time (cheap wake-ups when the peer answers within microseconds), then blocks on its
//! flag in short slices. Between slices it checks that the processes of its run are alive
//! (iceoryx2 marks the nodes of dead processes) and gives up after a stall timeout, so no
//! process ever waits forever.

pub mod checkpoint;
pub mod process;
pub mod sleep_flag;
pub mod yield_policy;

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

use crate::sleep_flag::{SleepFlag, Wake};
use crate::yield_policy::YieldPolicy;
use protocol::codec;
use protocol::{Endpoint, Message, ProtocolError};

type S = ipc::Service;

/// How a receiver waits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaitConfig {
    /// Inbox checks in a tight loop before yielding (0: spinning on the core the peer needs
    /// costs more than it saves on 2 cores).
    pub spin: u32,
    /// Microseconds of `yield` loop before blocking (50).
    pub yield_micros: u64,
    /// Waits that block at once, without yielding, after a yield that came back late because
    /// another busy program had the core (1,000; 0: always yield). See [`YieldPolicy`].
    pub late_yield_backoff: u32,
    /// Milliseconds of one blocking wait slice (100); liveness is checked between slices.
    pub block_slice_ms: u64,
    /// Within a phase, milliseconds without the next message after which a process gives up
    /// (2,000): the peer has stopped answering. Steps take microseconds; the env-server sends the
    /// coordinator a heartbeat during long phases.
    pub step_timeout_ms: u64,
    /// Between phases and at start-up (building large rule sets, writing results), seconds
    /// without a message after which a process gives up (600); dead peers are found sooner.
    pub idle_timeout_s: u64,
    /// Milliseconds between the env-server's heartbeats to the coordinator (500).
    pub heartbeat_ms: u64,
    /// Pin every process of the run to this CPU (`None`: let the scheduler place them).
    pub pin_cpu: Option<usize>,
}

impl Default for WaitConfig {
    fn default() -> Self {
        WaitConfig {
            spin: 0,
            yield_micros: 50,
            late_yield_backoff: yield_policy::BACKOFF_WAITS,
            block_slice_ms: 100,
            step_timeout_ms: 2_000,
            idle_timeout_s: 600,
            heartbeat_ms: 500,
            pin_cpu: None,
        }
    }
}

impl WaitConfig {
    /// Checks the settings before any process starts; the error names the key (prefixed by
    /// `prefix`).
    pub fn validate(&self, prefix: &str) -> Result<(), world::ConfigError> {
        let err = |k: &str, m: String| Err(world::ConfigError::new(format!("{prefix}{k}"), m));
        if self.block_slice_ms == 0 || self.block_slice_ms > 10_000 {
            return err("block_slice_ms", format!("{} is not in 1..=10000", self.block_slice_ms));
        }
        if self.step_timeout_ms < 10 {
            return err(
                "step_timeout_ms",
                format!("{} ms is too short to wait for a peer (at least 10)", self.step_timeout_ms),
            );
        }
        if self.idle_timeout_s == 0 {
            return err("idle_timeout_s", "must be at least 1".into());
        }
        if self.heartbeat_ms == 0 || self.heartbeat_ms >= self.step_timeout_ms {
            return err(
                "heartbeat_ms",
                format!(
                    "{} is not in 1..{}: the coordinator takes a phase without a heartbeat for step_timeout_ms as a \
                     stopped env-server",
                    self.heartbeat_ms, self.step_timeout_ms
                ),
            );
        }
        if self.yield_micros > 1_000_000 {
            return err("yield_micros", format!("{} is more than a second", self.yield_micros));
        }
        if let Some(cpu) = self.pin_cpu {
            let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
            if cpu >= cpus {
                return err("pin_cpu", format!("cpu {cpu} does not exist here ({cpus} cpus: 0..{cpus})"));
            }
        }
        Ok(())
    }
}

/// What went wrong between processes.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// Creating nodes, services or ports failed.
    #[error("iceoryx2 setup of {who}: {what}")]
    Setup {
        /// This endpoint.
        who: Endpoint,
        /// The iceoryx2 error.
        what: String,
    },
    /// Sending failed.
    #[error("{who} cannot send {kind} to {to}: {what}")]
    Send {
        /// This endpoint.
        who: Endpoint,
        /// The receiver.
        to: Endpoint,
        /// Message kind.
        kind: &'static str,
        /// Why.
        what: String,
    },
    /// Receiving failed.
    #[error("{who} cannot receive: {what}")]
    Receive {
        /// This endpoint.
        who: Endpoint,
        /// Why.
        what: String,
    },
    /// A message that cannot be decoded.
    #[error("{who} received an undecodable message: {source}")]
    Codec {
        /// This endpoint.
        who: Endpoint,
        /// Cause.
        source: codec::CodecError,
    },
    /// A message without this run's session token (never decoded).
    #[error("{who} received a message without the run's session token")]
    Foreign {
        /// This endpoint.
        who: Endpoint,
    },
    /// A message of another run or protocol version (never acted on).
    #[error("{who} rejected a message: {source}")]
    Rejected {
        /// This endpoint.
        who: Endpoint,
        /// Why.
        source: ProtocolError,
    },
    /// A process of the run has died.
    #[error("{who}: process {dead} of this run has died")]
    PeerDied {
        /// This endpoint.
        who: Endpoint,
        /// The dead process's name.
        dead: String,
    },
    /// Nothing arrived for too long.
    #[error(
        "{who}: no message for {seconds:.1} s while waiting for {waiting_for} (no process of the run was found \
         dead: a lost message, or a step or start-up slower than ipc.step_timeout_ms or ipc.idle_timeout_s allow)"
    )]
    Stalled {
        /// This endpoint.
        who: Endpoint,
        /// How long it waited.
        seconds: f64,
        /// What it was waiting for.
        waiting_for: String,
    },
}

/// The iceoryx2 node name of an endpoint (also the process name in logs and errors).
pub fn node_name(e: Endpoint) -> String {
    e.to_string()
}

fn inbox_service(e: Endpoint) -> String {
    format!("scq/inbox/{e}")
}

/// The environment variable through which `scq launch` hands its children the run's session
/// token (never written to disk).
pub const SESSION_ENV: &str = "SCQ_SESSION_TOKEN";

/// This process's session token: from [`SESSION_ENV`] (hexadecimal), 0 without it.
fn session_token() -> u64 {
    std::env::var(SESSION_ENV).ok().and_then(|v| u64::from_str_radix(v.trim(), 16).ok()).unwrap_or(0)
}

/// A fresh random session token for a run (from the kernel's random source).
pub fn new_session_token() -> std::io::Result<u64> {
    use std::io::Read as _;
    let mut b = [0u8; 8];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
    Ok(u64::from_le_bytes(b))
}

/// The iceoryx2 prefix of a run (short: it ends up in Unix socket paths).
pub fn run_prefix(run_id: u64) -> String {
    format!("scq{:012x}_", run_id & 0xFFFF_FFFF_FFFF)
}

struct Peer {
    to: Endpoint,
    publisher: Publisher<S, [u8], ()>,
    connected: bool,
    /// The peer's sleeping flag, once it exists. A peer creates it before it ever blocks, so
    /// a send that finds none needs no wake-up (the next send looks for it again).
    asleep: Option<SleepFlag>,
}

/// The shared-memory name of an endpoint's sleeping flag (under the run's prefix).
fn sleep_flag_name(run_id: u64, e: Endpoint) -> String {
    format!("/{}sleep_{}", run_prefix(run_id), node_name(e))
}

/// One process's connection to the others of its run.
pub struct Transport {
    me: Endpoint,
    run_id: u64,
    /// The run's session token: the first 8 bytes of every message frame.
    session: u64,
    endpoints: usize,
    node: Node<S>,
    inbox: Subscriber<S, [u8], ()>,
    peers: Vec<Peer>,
    wait: WaitConfig,
    last_liveness: Instant,
    /// Messages sent and received (for logs).
    pub sent: u64,
    /// Messages received.
    pub received: u64,
    /// Frames sent (one sample each; a frame holds one or more messages).
    pub frames_sent: u64,
    /// Messages of a received frame not handed out yet.
    unread: VecDeque<Message>,
    /// Messages dropped by [`Transport::recv_valid`]: undecodable, or of another run or
    /// protocol version.
    pub dropped: u64,
    /// The encoding of the message being sent (kept between sends).
    encoded: Vec<u8>,
    /// My inbox's sleeping flag: raised only while blocked, and what I block on (see
    /// [`SleepFlag`]); it also counts the frames sent to me.
    asleep: SleepFlag,
    /// The count of frames sent to me when I last found my inbox empty.
    seen: u32,
    /// Looks into my inbox (iceoryx2 `receive` calls), for logs: a poll while nothing was sent
    /// does not look.
    pub looks: u64,
    /// Wake-ups sent, and skipped because the receiver was still polling (for logs).
    pub wake_ups: (u64, u64),
    /// Wake-ups not sent because the receiver sleeps until more frames have come (see
    /// [`Transport::expect_frames`]; for logs).
    pub wake_ups_deferred: u64,
    /// How many frames must come before this receiver can go on (at least 1): a blocked wait
    /// is woken only by the last of them.
    frames_needed: u32,
    /// Heap allocations made inside iceoryx2: sample loans (one per message sent) and the
    /// liveness check's listing of the run's nodes (every 200 ms of a lasting wait).
    pub library_allocations: u64,
    /// Whether a wait may yield before blocking (see [`YieldPolicy`]); its late yields are
    /// logged.
    pub yields: YieldPolicy,
}

const BUFFER: usize = 16;

impl Transport {
    /// Opens `me`'s inbox in the run `run_id` with `agents` agents.
    pub fn open(me: Endpoint, run_id: u64, agents: usize, wait: WaitConfig) -> Result<Transport, TransportError> {
        let setup = |what: String| TransportError::Setup { who: me, what };
        let mut cfg = Config::default();
        cfg.global.prefix =
            FileName::new(run_prefix(run_id).as_bytes()).map_err(|e| setup(format!("prefix: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(&node_name(me)).map_err(|e| setup(format!("node name: {e:?}")))?)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(|e| setup(format!("node: {e:?}")))?;
        let endpoints = agents + 2;
        let inbox_svc = Self::inbox(&node, me, endpoints).map_err(setup)?;
        let inbox = inbox_svc
            .subscriber_builder()
            .buffer_size(BUFFER)
            .create()
            .map_err(|e| setup(format!("subscriber: {e:?}")))?;
        let asleep = SleepFlag::create(&sleep_flag_name(run_id, me)).map_err(setup)?;
        asleep.set_sleeping(false);
        // Not the count: the first look always looks.
        let seen = asleep.sent().wrapping_sub(1);
        let yields = YieldPolicy::new(wait.late_yield_backoff);
        Ok(Transport {
            me,
            run_id,
            session: session_token(),
            endpoints,
            node,
            inbox,
            peers: Vec::new(),
            wait,
            last_liveness: Instant::now(),
            sent: 0,
            received: 0,
            frames_sent: 0,
            unread: VecDeque::new(),
            dropped: 0,
            encoded: Vec::new(),
            asleep,
            seen,
            looks: 0,
            wake_ups: (0, 0),
            wake_ups_deferred: 0,
            frames_needed: 1,
            library_allocations: 0,
            yields,
        })
    }

    fn inbox(
        node: &Node<S>,
        e: Endpoint,
        endpoints: usize,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, [u8], ()>, String> {
        let name: ServiceName = inbox_service(e).as_str().try_into().map_err(|x| format!("service name: {x:?}"))?;
        node.service_builder(&name)
            .publish_subscribe::<[u8]>()
            .max_publishers(endpoints + 1)
            .max_subscribers(2)
            .max_nodes(endpoints + 2)
            .subscriber_max_buffer_size(BUFFER)
            .history_size(0)
            .enable_safe_overflow(false)
            .open_or_create()
            .map_err(|x| format!("inbox service of {e}: {x:?}"))
    }

    /// This endpoint.
    pub fn me(&self) -> Endpoint {
        self.me
    }

    fn peer(&mut self, to: Endpoint) -> Result<usize, TransportError> {
        if let Some(i) = self.peers.iter().position(|p| p.to == to) {
            return Ok(i);
        }
        let me = self.me;
        let setup = |what: String| TransportError::Setup { who: me, what };
        let svc = Self::inbox(&self.node, to, self.endpoints).map_err(setup)?;
        let publisher = svc
            .publisher_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| setup(format!("publisher to {to}: {e:?}")))?;
        self.peers.push(Peer { to, publisher, connected: false, asleep: None });
        Ok(self.peers.len() - 1)
    }

    /// Uses `token` as the session token instead of the one from [`SESSION_ENV`] (for tools
    /// and tests that open several endpoints in one process).
    pub fn with_session(mut self, token: u64) -> Transport {
        self.session = token;
        self
    }

    /// Sends `msg` to `to`. The first message to a peer waits (bounded) until the peer's inbox
    /// exists; later, a full inbox is retried until the peer drains it or is found dead.
    pub fn send(&mut self, to: Endpoint, msg: &Message) -> Result<(), TransportError> {
        self.send_frame(to, std::slice::from_ref(msg).iter())
    }

    /// Sends `msgs` to `to` as one frame (one sample, at most one wake-up): the session token,
    /// then each message's encoding in turn. The receiver hands them out one by one, in order.
    pub fn send_frame<'m>(
        &mut self,
        to: Endpoint,
        msgs: impl Iterator<Item = &'m Message> + Clone,
    ) -> Result<(), TransportError> {
        let me = self.me;
        let kind = msgs.clone().next().map_or("empty frame", Message::kind);
        // Encoded into one buffer kept for the purpose, after the session token: sending
        // allocates nothing.
        let mut bytes = std::mem::take(&mut self.encoded);
        bytes.clear();
        bytes.extend_from_slice(&self.session.to_le_bytes());
        let mut count = 0u64;
        let result = msgs
            .into_iter()
            .try_for_each(|msg| {
                count += 1;
                codec::encode_append(msg, &mut bytes, "message")
            })
            .map_err(|e| TransportError::Send { who: me, to, kind, what: e.to_string() })
            .and_then(|()| self.send_bytes(to, &bytes, kind));
        self.encoded = bytes;
        if result.is_ok() {
            self.sent += count;
        }
        result
    }

    /// Sends an already encoded message (also the raw floor measured by `scq bench --ipc`).
    pub fn send_bytes(&mut self, to: Endpoint, bytes: &[u8], kind: &'static str) -> Result<(), TransportError> {
        let me = self.me;
        let err = |what: String| TransportError::Send { who: me, to, kind, what };
        let p = self.peer(to)?;
        let started = Instant::now();
        let run_id = self.run_id;
        let mut count = 0;
        loop {
            let peer = &mut self.peers[p];
            // iceoryx2 0.10 allocates the shared state of every loaned sample
            // (`ChunkMutSharedState::new`): counted apart, so that a process's own
            // allocations per step can be told from the library's.
            let before = protocol::alloc_count::allocations();
            let sample = peer.publisher.loan_slice_uninit(bytes.len()).map_err(|e| err(format!("loan: {e:?}")))?;
            let reached = sample.write_from_slice(bytes).send().map_err(|e| err(format!("{e:?}")))?;
            self.library_allocations += protocol::alloc_count::allocations() - before;
            // Counted after publishing, also when not delivered (the receiver then looks into
            // its inbox, and connects). The flag is looked for after publishing too: if it does
            // not exist yet, the receiver has not looked into its inbox yet either, and will.
            if peer.asleep.is_none() {
                peer.asleep = SleepFlag::open(&sleep_flag_name(run_id, to)).ok();
            }
            if let Some(flag) = &peer.asleep {
                count = flag.count_sent();
            }
            if reached > 0 {
                break;
            }
            // Not delivered: the peer has not opened its inbox yet, or its inbox is full.
            let connected = peer.connected;
            let limit = if connected { self.step_timeout() } else { Duration::from_secs(self.wait.idle_timeout_s) };
            if started.elapsed() > limit {
                return Err(err(format!(
                    "not delivered for {:.1} s ({})",
                    limit.as_secs_f64(),
                    if connected { "its inbox stays full" } else { "it never opened its inbox" }
                )));
            }
            self.check_liveness(true)?;
            std::thread::sleep(Duration::from_micros(200));
        }
        let peer = &mut self.peers[p];
        peer.connected = true;
        // Wake the peer only if it is blocked or about to block (see [`SleepFlag`]).
        match peer.asleep.as_ref().map(|f| f.wake(count)).transpose().map_err(err)? {
            Some(Wake::Woken) => self.wake_ups.0 += 1,
            Some(Wake::NotYet) => self.wake_ups_deferred += 1,
            Some(Wake::NotAsleep) | None => self.wake_ups.1 += 1,
        }
        self.frames_sent += 1;
        Ok(())
    }

    /// Sends every queued message of `out`, in order, and hands their buffers back to
    /// `out.spares`. Consecutive messages to the same peer go in one frame (learning that goes
    /// along with an elimination message, say, or a strategy and the actions after it).
    pub fn send_all(&mut self, out: &mut protocol::Outbox) -> Result<(), TransportError> {
        out.flush_runs(|to, run| self.send_frame(to, run.iter().map(|e| &e.msg)))
    }

    /// The bytes of the next waiting message, if any, handed to `f` (no decoding).
    pub fn try_recv_bytes<R>(&mut self, f: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, TransportError> {
        // Nothing sent since the inbox was last found empty: no need to look (see
        // [`SleepFlag`]; `receive` visits every connected sender).
        let sent = self.asleep.sent();
        if sent == self.seen {
            return Ok(None);
        }
        let me = self.me;
        self.looks += 1;
        let sample = self.inbox.receive().map_err(|e| TransportError::Receive { who: me, what: format!("{e:?}") })?;
        if sample.is_none() {
            // Every frame counted by `sent` was in the inbox before the count was read.
            self.seen = sent;
        }
        Ok(sample.map(|s| f(s.payload())))
    }

    /// A message if one is waiting, its lane arrays taken from `spares` (the buffers of
    /// messages already consumed) so that receiving allocates nothing. A frame of several
    /// messages is decoded whole; its later messages are handed out by the next calls.
    pub fn try_recv(&mut self, spares: &mut protocol::Spares) -> Result<Option<Message>, TransportError> {
        if let Some(msg) = self.unread.pop_front() {
            return Ok(Some(msg));
        }
        let me = self.me;
        let run_id = self.run_id;
        let session = self.session.to_le_bytes();
        let mut unread = std::mem::take(&mut self.unread);
        let decoded = self.try_recv_bytes(|b| match b.split_at_checked(8) {
            Some((token, frame)) if token == session => {
                Some(protocol::wire::with_spares(spares, || codec::decode_frame(frame, "message", &mut unread)))
            }
            _ => None,
        });
        // One bad message spoils its frame: none of it is acted on. `Ok(false)`: no sample.
        let checked = match decoded {
            Ok(None) => Ok(false),
            Ok(Some(Some(Ok(())))) => match unread.iter().find_map(|m| m.check(run_id).err()) {
                Some(source) => Err(TransportError::Rejected { who: me, source }),
                None => Ok(true),
            },
            Ok(Some(Some(Err(source)))) => Err(TransportError::Codec { who: me, source }),
            Ok(Some(None)) => Err(TransportError::Foreign { who: me }),
            Err(e) => Err(e),
        };
        let first = match checked {
            Ok(true) => unread.pop_front(),
            _ => None,
        };
        if first.is_none() {
            while let Some(m) = unread.pop_front() {
                m.recycle(spares);
            }
        }
        self.unread = unread;
        let Some(first) = first else {
            return checked.map(|_| None);
        };
        self.received += 1 + self.unread.len() as u64;
        Ok(Some(first))
    }

    /// Says that this receiver cannot go on before `frames` more frames come (at least 1; the
    /// env-server waiting for the actions of k agents, say, which send one message each): a
    /// blocked wait of the following receives is then woken only by the last of them, not by
    /// each (see [`SleepFlag::sleep_until`]). It must be a lower bound: one too high holds a
    /// blocked wait until its time slice ends. Frames that come are still received one by one.
    pub fn expect_frames(&mut self, frames: u32) {
        self.frames_needed = frames.max(1);
    }

    /// The step timeout.
    pub fn step_timeout(&self) -> Duration {
        Duration::from_millis(self.wait.step_timeout_ms)
    }

    /// The idle timeout.
    pub fn idle_timeout(&self) -> Duration {
        Duration::from_secs(self.wait.idle_timeout_s)
    }

    /// The wait settings.
    pub fn wait_config(&self) -> &WaitConfig {
        &self.wait
    }

    /// Waits up to `timeout` for the next message (bounded spin, then yield, then blocking
    /// slices with liveness checks); `waiting_for` names what is awaited, for the stall error.
    /// Lane arrays are decoded into buffers taken from `spares`.
    pub fn recv(
        &mut self,
        timeout: Duration,
        waiting_for: &dyn Fn() -> String,
        spares: &mut protocol::Spares,
    ) -> Result<Message, TransportError> {
        self.wait_for(timeout, waiting_for, |t| t.try_recv(spares))
    }

    /// Like [`Transport::recv`], but a message that does not decode, or of another run or
    /// protocol version, is logged as an error, counted in [`Transport::dropped`] and dropped
    /// (never acted on), and the wait goes on: one bad write does not stop a run. (Should the
    /// dropped message have been one the run needs, the wait ends in the stall error.)
    pub fn recv_valid(
        &mut self,
        timeout: Duration,
        waiting_for: &dyn Fn() -> String,
        spares: &mut protocol::Spares,
    ) -> Result<Message, TransportError> {
        loop {
            match self.recv(timeout, waiting_for, spares) {
                Err(
                    e @ (TransportError::Rejected { .. }
                    | TransportError::Codec { .. }
                    | TransportError::Foreign { .. }),
                ) => {
                    self.dropped += 1;
                    tracing::error!(dropped = self.dropped, "dropped a message: {e}");
                }
                other => return other,
            }
        }
    }

    /// Like [`Transport::recv`], for raw bytes (copied out).
    pub fn recv_bytes(
        &mut self,
        timeout: Duration,
        waiting_for: &dyn Fn() -> String,
    ) -> Result<Vec<u8>, TransportError> {
        self.wait_for(timeout, waiting_for, |t| t.try_recv_bytes(|b| b.to_vec()))
    }

    fn wait_for<R>(
        &mut self,
        timeout: Duration,
        waiting_for: &dyn Fn() -> String,
        mut attempt: impl FnMut(&mut Self) -> Result<Option<R>, TransportError>,
    ) -> Result<R, TransportError> {
        for _ in 0..self.wait.spin {
            if let Some(m) = attempt(self)? {
                return Ok(m);
            }
            std::hint::spin_loop();
        }
        let started = Instant::now();
        let yield_for = Duration::from_micros(self.wait.yield_micros);
        if self.yields.may_yield() {
            // One clock read per yield: it times the yield and the whole wait at once (three
            // reads made the clock a tenth of a waiting agent's time).
            let mut before = started;
            while before - started < yield_for {
                if let Some(m) = attempt(self)? {
                    return Ok(m);
                }
                std::thread::yield_now();
                let after = Instant::now();
                if !self.yields.yielded(after - before) {
                    break;
                }
                before = after;
            }
        }
        let slice = Duration::from_millis(self.wait.block_slice_ms.max(1)).min(timeout.max(Duration::from_millis(1)));
        let got = self.block(timeout, slice, started, waiting_for, &mut attempt);
        self.asleep.set_sleeping(false);
        got
    }

    fn block<R>(
        &mut self,
        timeout: Duration,
        slice: Duration,
        started: Instant,
        waiting_for: &dyn Fn() -> String,
        attempt: &mut impl FnMut(&mut Self) -> Result<Option<R>, TransportError>,
    ) -> Result<R, TransportError> {
        let me = self.me;
        loop {
            // Raise the sleeping flag, look once more, then block: a sender that published
            // before seeing the flag is found by the look, one that published after lowers
            // the flag and wakes us (so it is raised again before every wait).
            // `seen`: the count at the last look that found the inbox empty.
            self.asleep.sleep_until(self.seen.wrapping_add(self.frames_needed));
            if let Some(m) = attempt(self)? {
                return Ok(m);
            }
            self.asleep.wait(slice).map_err(|what| TransportError::Receive { who: me, what })?;
            if let Some(m) = attempt(self)? {
                return Ok(m);
            }
            // Only a wait that lasts looks for dead processes: listing the run's nodes opens
            // and locks a file per process, and with 18 processes on 2 cores each listing
            // every LIVENESS_EVERY of short waits cost about a third of a launch's wall time.
            // A dead peer makes some wait last, so it is still found within two intervals.
            let waited = started.elapsed();
            if waited >= LIVENESS_EVERY {
                self.check_liveness(false)?;
            }
            if waited >= timeout {
                return Err(TransportError::Stalled {
                    who: me,
                    seconds: waited.as_secs_f64(),
                    waiting_for: waiting_for(),
                });
            }
        }
    }

    /// Fails if a process of this run has died (its iceoryx2 node is dead). Cheap enough to call
    /// every few hundred milliseconds (at most every [`LIVENESS_EVERY`] unless `force`, which
    /// checks now).
    pub fn check_liveness(&mut self, force: bool) -> Result<(), TransportError> {
        if !force && self.last_liveness.elapsed() < LIVENESS_EVERY {
            return Ok(());
        }
        self.last_liveness = Instant::now();
        let before = protocol::alloc_count::allocations();
        let found = self.find_dead();
        self.library_allocations += protocol::alloc_count::allocations() - before;
        found
    }

    /// Waits until every other process of the run has closed its node, for at most `timeout`,
    /// and returns how many are still alive. The process that sends the run's last messages
    /// (the coordinator's shutdown) calls it before it drops its transport: iceoryx2 may discard
    /// a sample that its subscriber has not yet received when the sample's publisher goes away
    /// (iceoryx2's issue #39), and a peer not yet scheduled to read its shutdown would then wait
    /// for it until its liveness check found some other process gone.
    pub fn linger(&self, timeout: Duration) -> usize {
        let started = Instant::now();
        let me = *self.node.id();
        loop {
            let mut others = 0;
            let listed = Node::<S>::list(self.node.config(), |state| {
                if let NodeState::Alive(v) = &state {
                    if *v.id() != me {
                        others += 1;
                    }
                }
                CallbackProgression::Continue
            });
            if listed.is_err() || others == 0 || started.elapsed() >= timeout {
                return others;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn find_dead(&self) -> Result<(), TransportError> {
        let mut dead = Vec::new();
        let me = self.me;
        Node::<S>::list(self.node.config(), |state| {
            if let NodeState::Dead(v) = &state {
                let name = v.details().as_ref().map(|d| d.name().to_string()).unwrap_or_else(|| "unknown".into());
                dead.push(name);
            }
            CallbackProgression::Continue
        })
        .map_err(|e| TransportError::Receive { who: me, what: format!("listing the run's processes: {e:?}") })?;
        if let Some(d) = dead.into_iter().next() {
            return Err(TransportError::PeerDied { who: me, dead: d });
        }
        Ok(())
    }
}

/// How often a waiting process looks for dead processes of its run, and how long a wait lasts
/// before it starts to.
pub const LIVENESS_EVERY: Duration = Duration::from_millis(200);

/// Pins the calling process to `cpu` (used with [`WaitConfig::pin_cpu`]).
pub fn pin_to_cpu(cpu: usize) -> Result<(), String> {
    let mut set = nix::sched::CpuSet::new();
    set.set(cpu).map_err(|e| format!("cpu {cpu}: {e}"))?;
    nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set).map_err(|e| format!("cpu {cpu}: {e}"))
}

/// Removes what iceoryx2 leaves of a run (its prefix's files in `/dev/shm` and
/// `/tmp/iceoryx2`); call only when no process of the run is left.
pub fn remove_run_files(run_id: u64) -> usize {
    remove_prefix_files(&run_prefix(run_id))
}

/// Where the owner record of a run lives: a small file in `/dev/shm` under the run's prefix
/// (so that [`remove_run_files`] removes it with the rest).
fn owner_path(prefix: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(format!("/dev/shm/{prefix}owner"))
}

/// A live process's start time in clock ticks since boot (field 22 of `/proc/PID/stat`): with
/// the pid, it names the process even after its pid is reused. `None` if there is no such
/// process or it has ended (a zombie that nobody reaped, as in containers whose init does not).
fn start_time(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may contain spaces.
    let mut rest = stat[stat.rfind(')')? + 2..].split(' ');
    let state = rest.next()?;
    if state == "Z" || state == "X" {
        return None;
    }
    rest.nth(18)?.parse().ok()
}

/// Records which processes own run `run_id` (the launcher and its children), so that a later
/// launch can tell whether its files are stale (see [`remove_stale_runs`]). Written again as
/// children are added.
pub fn write_run_owners(run_id: u64, pids: &[u32]) -> std::io::Result<()> {
    let text: String = pids.iter().map(|&p| format!("{p} {}\n", start_time(p).unwrap_or(0))).collect();
    let path = owner_path(&run_prefix(run_id));
    let tmp = path.with_extension("tmp");
    write_private(&tmp, text.as_bytes())?;
    std::fs::rename(&tmp, &path)
}

/// Writes a file readable and writable by this user only (like iceoryx2's own files): what a
/// run's processes share is nobody else's business.
pub fn write_private(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write as _;
    use std::os::unix::fs::OpenOptionsExt as _;
    use std::os::unix::fs::PermissionsExt as _;
    let mut f = std::fs::OpenOptions::new().write(true).create(true).truncate(true).mode(0o600).open(path)?;
    // An existing file keeps its mode on open: set it.
    f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
    f.write_all(bytes)
}

/// Whether a run whose owner record reads `text` has no live process left.
fn owners_dead(text: &str) -> bool {
    text.lines().filter_map(|l| l.split_once(' ')).all(|(pid, start)| {
        let (Ok(pid), Ok(start)) = (pid.parse::<u32>(), start.parse::<u64>()) else { return true };
        start_time(pid).is_none_or(|now| start != 0 && now != start)
    })
}

/// What [`remove_stale_runs`] found.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct StaleRuns {
    /// Runs whose processes were all dead and whose files were removed.
    pub removed_runs: usize,
    /// Files and folders removed.
    pub removed_files: usize,
    /// Prefixes of scq files without an owner record (of a version before the records, or a
    /// launch killed before it wrote one): left alone, since nothing tells whether they are
    /// in use.
    pub unowned: Vec<String>,
}

/// Removes the iceoryx2 files of every scq run of this user whose processes are all dead (a
/// launcher that was SIGKILLed cannot clean up after itself; its children die with it).
pub fn remove_stale_runs() -> StaleRuns {
    let mut found = StaleRuns::default();
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return found };
    let mut prefixes: Vec<String> = Vec::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(prefix) = scq_prefix(&name) {
            if !prefixes.iter().any(|p| p == prefix) {
                prefixes.push(prefix.to_string());
            }
        }
    }
    for prefix in prefixes {
        match std::fs::read_to_string(owner_path(&prefix)) {
            Ok(text) if owners_dead(&text) => {
                found.removed_runs += 1;
                found.removed_files += remove_prefix_files(&prefix);
            }
            Ok(_) => {}
            Err(_) => found.unowned.push(prefix),
        }
    }
    found
}

/// The run prefix a file name starts with, if it is one of ours (`scq` + 12 hex digits + `_`).
fn scq_prefix(name: &str) -> Option<&str> {
    let p = name.get(..16)?;
    (p.starts_with("scq") && p.ends_with('_') && p[3..15].bytes().all(|b| b.is_ascii_hexdigit())).then_some(p)
}

fn remove_prefix_files(prefix: &str) -> usize {
    let mut removed = 0;
    let mut stack = vec![std::path::PathBuf::from("/dev/shm"), std::path::PathBuf::from("/tmp/iceoryx2")];
    let roots = [std::path::Path::new("/dev/shm"), std::path::Path::new("/tmp/iceoryx2")];
    let mut emptied = Vec::new();
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        let mut ours = false;
        for e in entries.flatten() {
            let path = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
            if name.starts_with(prefix) {
                let ok =
                    if is_dir { std::fs::remove_dir_all(&path).is_ok() } else { std::fs::remove_file(&path).is_ok() };
                removed += ok as usize;
                ours = true;
            } else if is_dir && dir != roots[0] {
                stack.push(path);
            }
        }
        if ours && !roots.contains(&dir.as_path()) {
            emptied.push(dir);
        }
    }
    // iceoryx2 keeps one folder per node (named by the node's id, not the prefix); once our
    // files are gone it is empty. `remove_dir` leaves any folder that still holds something.
    for dir in emptied {
        removed += std::fs::remove_dir(&dir).is_ok() as usize;
    }
    removed
}
