//! When a waiting receiver may yield the CPU, and when it should block at once instead.
//!
//! Yielding (`sched_yield`) between looks at the inbox makes a wake-up cheap when the peer answers
//! within microseconds — the usual case, even with more of our processes than cores, because a
//! yield then hands the core to the very peer that is about to answer. But when another busy
//! program shares the cores, every yield can hand *it* a whole time slice (milliseconds), and a
//! step that should take microseconds waits for it. A blocked receiver, by contrast, is woken by
//! the sender's notification and, having slept, is scheduled promptly.
//!
//! A yield that comes back after more than [`LATE_YIELD`] means exactly that: our own peers do
//! a step's work in microseconds, so only a program that ran a full time slice keeps the core
//! that long (on a quiet machine such yields are a few in a run). After one, the receiver stops
//! yielding for this wait and blocks at once for the next `ipc.late_yield_backoff` waits
//! ([`BACKOFF_WAITS`]); then it tries yielding again, so that it goes back to cheap wake-ups
//! once the machine is quiet.
//!
//! Measured with 8 predator processes (10 processes, max-plus, 8×8, 20 episodes) on 2 cores:
//! beside two CPU-bound programs at nice 10, 35 s against 108–121 s when always yielding; on a
//! quiet machine 12.5 s against 12.9 s.

use std::time::Duration;

/// A yield that takes longer than this gave the core to a thread that used a time slice: some
/// other busy program shares the cores.
pub const LATE_YIELD: Duration = Duration::from_millis(2);

/// Waits that block at once after a late yield, before yielding is tried again (the default of
/// `ipc.late_yield_backoff`).
pub const BACKOFF_WAITS: u32 = 1_000;

/// The yield policy's state (one per receiver).
#[derive(Clone, Debug)]
pub struct YieldPolicy {
    /// Waits that block at once after a late yield (0: never back off).
    backoff_waits: u32,
    /// Waits left that block at once.
    backoff: u32,
    /// Yields so far (logged at the end of a process).
    pub yields: u64,
    /// Of them, late ones.
    pub late_yields: u64,
}

impl Default for YieldPolicy {
    fn default() -> Self {
        YieldPolicy::new(BACKOFF_WAITS)
    }
}

impl YieldPolicy {
    /// A policy that blocks at once for `backoff_waits` waits after a late yield.
    pub fn new(backoff_waits: u32) -> YieldPolicy {
        YieldPolicy { backoff_waits, backoff: 0, yields: 0, late_yields: 0 }
    }

    /// Called once at the start of a wait: whether this wait may yield before it blocks.
    pub fn may_yield(&mut self) -> bool {
        if self.backoff > 0 {
            self.backoff -= 1;
            false
        } else {
            true
        }
    }

    /// Called after each yield with how long it took: whether to go on yielding in this wait.
    pub fn yielded(&mut self, took: Duration) -> bool {
        self.yields += 1;
        if took <= LATE_YIELD {
            return true;
        }
        self.late_yields += 1;
        self.backoff = self.backoff_waits;
        self.backoff_waits == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_yield_makes_the_next_waits_block_at_once_then_yielding_is_tried_again() {
        let (on_time, late) = (Duration::from_micros(300), Duration::from_millis(4));
        let mut p = YieldPolicy::default();
        assert!(p.may_yield());
        // Yields to our own peers come back within microseconds: go on.
        assert!(p.yielded(on_time));
        assert!(p.yielded(LATE_YIELD));
        // Another program kept the core for a time slice: stop yielding.
        assert!(!p.yielded(late));
        for _ in 0..BACKOFF_WAITS {
            assert!(!p.may_yield());
        }
        assert!(p.may_yield(), "after the back-off, yielding is tried again");
        assert!(p.yielded(on_time));
        assert!(p.may_yield());
        assert_eq!((p.yields, p.late_yields), (4, 1));
        // Without a back-off (ipc.late_yield_backoff = 0) late yields are only counted.
        let mut always = YieldPolicy::new(0);
        for _ in 0..20 {
            assert!(always.yielded(late));
            assert!(always.may_yield());
        }
        assert_eq!(always.late_yields, 20);
    }
}
