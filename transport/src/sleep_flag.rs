//! A "sleeping" flag per inbox in shared memory: what a receiver blocks on, and what tells a
//! sender whether its receiver needs waking at all; beside it, a count of the frames sent to the
//! inbox, so that a polling receiver looks into its inbox only when something was sent.
//!
//! The receiver raises its flag, looks at its inbox once more and only then blocks, in a futex
//! wait on the flag itself; the sender publishes and then reads the flag. A sequentially
//! consistent fence on both sides makes sure that at least one of them sees the other's write:
//! either the receiver finds the message, or the sender sees the flag, lowers it and wakes the
//! futex (the receiver's wait then ends, or does not start: it waits only while the flag is
//! still raised). While the receiver is still polling, a send costs the sender one load (and
//! the count's add, below).
//! A receiver also never blocks longer than a time slice, so even a lost wake-up would cost a
//! slice, not the run.
//!
//! With the flag the receiver says from which count on it wants to be woken
//! ([`SleepFlag::sleep_until`]): one that needs k more frames before it can go on (the
//! env-server waiting for k agents' actions) is woken by the sender of the k-th, and the
//! senders before skip the wake.
//!
//! The futex replaced iceoryx2's event service (in 0.10 a Unix datagram socket): each of its
//! blocking waits set the socket's flags and timeout (two `fcntl`, one `setsockopt`) around a
//! `recvfrom`, and each wake-up was a datagram, allocated and copied. With 18 processes on 2
//! cores, where most hops block, a step round took about 30% less with the futex.
//!
//! The count: iceoryx2's `Subscriber::receive` visits every publisher connected to the inbox,
//! one per process of the run, and a waiting receiver polls between its yields (`receive` was
//! the largest user-space symbol of a 16-predator launch, 7.5% of its CPU). A sender counts
//! every frame after publishing it; a receiver that read the count and then found its inbox
//! empty skips `receive` until the count moves: every frame counted then was in the inbox
//! before. The count is the receiver's last look before it blocks, so the flag's argument holds
//! for it: either the receiver sees the new count, or the sender sees the flag.

use std::num::NonZeroUsize;
use std::ptr::NonNull;
use std::sync::atomic::{fence, AtomicU32, Ordering};
use std::time::Duration;

use nix::fcntl::OFlag;
use nix::sys::mman::{mmap, munmap, shm_open, MapFlags, ProtFlags};
use nix::sys::stat::Mode;
use rustix::thread::futex;

/// The shared words: the flag and the count at which to be woken, written by the receiver (the
/// flag also lowered by a waking sender), and the count, written by the senders, on cache lines
/// of their own.
#[repr(C)]
struct Words {
    sleeping: AtomicU32,
    wake_at: AtomicU32,
    _apart: [u32; 14],
    sent: AtomicU32,
}

const LEN: usize = 128;
const _: () = assert!(std::mem::size_of::<Words>() <= LEN);

/// One inbox's flag and count, mapped from a shared-memory object named after the run and
/// endpoint (removed with the run's other files by [`crate::remove_run_files`]).
pub struct SleepFlag {
    ptr: NonNull<Words>,
}

// SAFETY: the mapping is only accessed through atomics.
unsafe impl Send for SleepFlag {}
// SAFETY: as above.
unsafe impl Sync for SleepFlag {}

impl SleepFlag {
    /// Creates (or opens) the flag `name` for the inbox's owner.
    pub fn create(name: &str) -> Result<SleepFlag, String> {
        Self::map(name, true)
    }

    /// Opens an existing flag (a sender's view of a peer's inbox); fails if the peer has not
    /// created it yet.
    pub fn open(name: &str) -> Result<SleepFlag, String> {
        Self::map(name, false)
    }

    fn map(name: &str, create: bool) -> Result<SleepFlag, String> {
        let flags = if create { OFlag::O_CREAT | OFlag::O_RDWR } else { OFlag::O_RDWR };
        let fd = shm_open(name, flags, Mode::S_IRUSR | Mode::S_IWUSR).map_err(|e| format!("shm_open {name}: {e}"))?;
        if create {
            nix::unistd::ftruncate(&fd, LEN as i64).map_err(|e| format!("ftruncate {name}: {e}"))?;
        } else {
            let len = nix::sys::stat::fstat(&fd).map_err(|e| format!("fstat {name}: {e}"))?.st_size;
            if (len as usize) < LEN {
                return Err(format!("{name} is not ready yet"));
            }
        }
        let len = NonZeroUsize::new(LEN).ok_or("zero length")?;
        // SAFETY: a fresh shared mapping of a shared-memory object of at least LEN bytes; it
        // is unmapped in Drop and only ever read and written as the atomics of `Words`
        // (aligned: the mapping is page-aligned).
        let ptr =
            unsafe { mmap(None, len, ProtFlags::PROT_READ | ProtFlags::PROT_WRITE, MapFlags::MAP_SHARED, &fd, 0) }
                .map_err(|e| format!("mmap {name}: {e}"))?;
        Ok(SleepFlag { ptr: ptr.cast() })
    }

    fn words(&self) -> &Words {
        // SAFETY: the pointer is a live, aligned mapping for as long as self lives.
        unsafe { self.ptr.as_ref() }
    }

    fn atomic(&self) -> &AtomicU32 {
        &self.words().sleeping
    }

    /// Sender, after publishing a frame (or trying to: a receiver that has not connected to
    /// the sender yet does so when it looks into its inbox): counts it, and returns the count
    /// with it (for [`SleepFlag::wake`]).
    pub fn count_sent(&self) -> u32 {
        self.words().sent.fetch_add(1, Ordering::SeqCst).wrapping_add(1)
    }

    /// Receiver: the count of frames sent so far (it wraps).
    pub fn sent(&self) -> u32 {
        self.words().sent.load(Ordering::SeqCst)
    }

    /// Receiver: about to block (`true`) or awake again (`false`). Raising it is followed by
    /// a fence, so that the inbox is looked at again after the flag is visible. A receiver
    /// raised this way is woken by the next frame; see [`SleepFlag::sleep_until`].
    pub fn set_sleeping(&self, sleeping: bool) {
        if sleeping {
            self.sleep_until(self.sent().wrapping_add(1));
        } else {
            self.atomic().store(0, Ordering::SeqCst);
        }
    }

    /// Receiver, about to block: raises the flag, to be woken only by the sender whose frame
    /// brings the count to `count` (or beyond). A receiver that found its inbox empty at count
    /// c and cannot go on before k more frames come (the env-server waiting for k agents' actions,
    /// one message each) sleeps until c + k: the frames before wake nobody. `count` must be a
    /// lower bound of what the receiver needs: one too high would hold it until its wait times
    /// out (a time slice, then it looks again).
    pub fn sleep_until(&self, count: u32) {
        // The target before the flag: a sender that sees this raised flag also sees its target.
        self.words().wake_at.store(count, Ordering::SeqCst);
        self.atomic().store(1, Ordering::SeqCst);
        fence(Ordering::SeqCst);
    }

    /// Sender, after publishing: whether the receiver must be woken.
    pub fn needs_wake_up(&self) -> bool {
        fence(Ordering::SeqCst);
        self.atomic().load(Ordering::SeqCst) != 0
    }

    /// Sender, after publishing and counting the frame that brought the count to `count`:
    /// wakes the receiver if it is blocked or about to block and the count has reached the one
    /// it sleeps until, and says whether it did. The flag is lowered first, so a receiver that
    /// has raised it but not yet started its wait does not start it.
    pub fn wake(&self, count: u32) -> Result<Wake, String> {
        if !self.needs_wake_up() {
            return Ok(Wake::NotAsleep);
        }
        // Wrapping: the count has reached `wake_at` if it is at most half the range past it.
        if (count.wrapping_sub(self.words().wake_at.load(Ordering::SeqCst)) as i32) < 0 {
            return Ok(Wake::NotYet);
        }
        if self.atomic().swap(0, Ordering::SeqCst) == 0 {
            return Ok(Wake::NotAsleep);
        }
        // Shared, not private: the waiter is another process with its own mapping of the flag.
        futex::wake(self.atomic(), futex::Flags::empty(), u32::MAX).map_err(|e| format!("futex wake: {e}"))?;
        Ok(Wake::Woken)
    }

    /// Receiver, with the flag raised and the inbox looked at once more: blocks until a sender
    /// wakes it, or for at most `timeout`. Returns at once if the flag is no longer raised (a
    /// sender has lowered it since). A signal or a spurious wake-up also ends the wait; the
    /// caller looks at its inbox again either way.
    pub fn wait(&self, timeout: Duration) -> Result<(), String> {
        let timeout = futex::Timespec {
            tv_sec: timeout.as_secs().min(i64::MAX as u64) as i64,
            tv_nsec: timeout.subsec_nanos() as _,
        };
        match futex::wait(self.atomic(), futex::Flags::empty(), 1, Some(&timeout)) {
            Ok(()) => Ok(()),
            Err(e)
                if e == rustix::io::Errno::AGAIN
                    || e == rustix::io::Errno::TIMEDOUT
                    || e == rustix::io::Errno::INTR =>
            {
                Ok(())
            }
            Err(e) => Err(format!("futex wait: {e}")),
        }
    }
}

/// What a sender's [`SleepFlag::wake`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    /// The receiver was blocked or about to block: woken.
    Woken,
    /// The receiver was still polling (or another sender had woken it): nothing to do.
    NotAsleep,
    /// The receiver sleeps until more frames have come than this one brought.
    NotYet,
}

impl Drop for SleepFlag {
    fn drop(&mut self) {
        // SAFETY: the mapping was made in `map` with this length and is not used after this.
        let _ = unsafe { munmap(self.ptr.cast(), LEN) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh flag `tag` of this test process: the receiver's view and a sender's. Its name is
    /// unlinked at once; the mappings stay valid.
    fn views(tag: &str) -> Result<(SleepFlag, SleepFlag), String> {
        let name = format!("/scqtest{}_{tag}", std::process::id());
        let own = SleepFlag::create(&name)?;
        let peer = SleepFlag::open(&name);
        let _ = nix::sys::mman::shm_unlink(name.as_str());
        Ok((own, peer?))
    }

    #[test]
    fn a_flag_is_shared_between_its_views() -> Result<(), String> {
        let (own, peer) = views("sleep")?;
        assert!(!peer.needs_wake_up());
        own.set_sleeping(true);
        assert!(peer.needs_wake_up());
        own.set_sleeping(false);
        assert!(!peer.needs_wake_up());
        let count = own.sent();
        peer.count_sent();
        peer.count_sent();
        assert_eq!(own.sent(), count.wrapping_add(2));
        assert!(SleepFlag::open("/scq-no-such-flag").is_err());
        Ok(())
    }

    /// A receiver that sleeps until k more frames is woken by the k-th, not before, also where
    /// the count wraps.
    #[test]
    fn a_receiver_waiting_for_several_frames_is_woken_by_the_last() -> Result<(), String> {
        let (own, peer) = views("until")?;
        own.sleep_until(own.sent().wrapping_add(3));
        assert_eq!(peer.wake(peer.count_sent()), Ok(Wake::NotYet));
        assert_eq!(peer.wake(peer.count_sent()), Ok(Wake::NotYet));
        assert!(peer.needs_wake_up(), "frames before the target leave the flag raised");
        assert_eq!(peer.wake(peer.count_sent()), Ok(Wake::Woken));
        assert!(!own.needs_wake_up());
        // Targets past the count's wrap: reached only once the count has wrapped too.
        own.sleep_until(1);
        assert_eq!(peer.wake(u32::MAX), Ok(Wake::NotYet));
        assert_eq!(peer.wake(0), Ok(Wake::NotYet));
        assert_eq!(peer.wake(2), Ok(Wake::Woken));
        own.sleep_until(u32::MAX);
        assert_eq!(peer.wake(u32::MAX - 1), Ok(Wake::NotYet));
        assert_eq!(peer.wake(0), Ok(Wake::Woken));
        Ok(())
    }

    /// A blocked receiver is woken through another mapping of its flag, the wake lowers the
    /// flag, and a receiver whose flag was lowered before its wait does not block.
    #[test]
    fn a_wake_through_another_mapping_ends_a_wait() -> Result<(), String> {
        let (own, peer) = views("wake")?;
        // Nobody is asleep: nothing to wake.
        own.set_sleeping(false);
        assert_eq!(peer.wake(peer.count_sent()), Ok(Wake::NotAsleep));
        // The flag was lowered before the wait: the wait returns at once, not after its timeout
        // (a minute, far beyond any scheduling delay).
        own.set_sleeping(true);
        assert_eq!(peer.wake(peer.count_sent()), Ok(Wake::Woken));
        assert!(!own.needs_wake_up());
        let started = std::time::Instant::now();
        own.wait(Duration::from_secs(60))?;
        assert!(started.elapsed() < Duration::from_secs(30));
        // A receiver blocked in its wait is woken by the sender's wake. The wake is sent only
        // once the waiter sleeps in its wait (its thread's state in /proc is S), so that the
        // futex wake, not the lowered flag, is what must end it.
        own.set_sleeping(true);
        let (tid_to, tid) = std::sync::mpsc::channel();
        let waiter = std::thread::spawn(move || {
            let _ = tid_to.send(rustix::thread::gettid().as_raw_pid());
            let started = std::time::Instant::now();
            let result = own.wait(Duration::from_secs(60));
            (result, started.elapsed())
        });
        let tid = tid.recv().map_err(|e| format!("the waiter's thread id: {e}"))?;
        let stat = format!("/proc/self/task/{tid}/stat");
        let state = || {
            let text = std::fs::read_to_string(&stat).unwrap_or_default();
            text.rsplit_once(") ").and_then(|(_, rest)| rest.chars().next())
        };
        let asleep_by = std::time::Instant::now() + Duration::from_secs(20);
        while state() != Some('S') {
            assert!(std::time::Instant::now() < asleep_by, "the waiter never slept: {:?}", state());
            std::thread::sleep(Duration::from_millis(1));
        }
        assert_eq!(peer.wake(peer.count_sent()), Ok(Wake::Woken), "the raised flag was not seen");
        let (result, waited) = waiter.join().map_err(|_| "the waiter panicked".to_string())?;
        result?;
        assert!(waited < Duration::from_secs(30), "the wait ran to its timeout ({waited:?})");
        Ok(())
    }
}
