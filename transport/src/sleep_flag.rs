//! A "sleeping" flag per inbox in shared memory, so that a sender wakes its receiver only when
//! the receiver is about to block, not while it is still polling.
//!
//! Waking a process is a system call for the sender and, for a receiver that was not asleep, a
//! stale notification that ends its next wait at once. The receiver raises its flag, looks at
//! its inbox once more and only then blocks; the sender publishes and then reads the flag. A
//! sequentially consistent fence on both sides makes sure that at least one of them sees the
//! other's write: either the receiver finds the message or the sender sees the flag and wakes
//! it. A receiver also never blocks longer than a time slice, so even a lost wake-up costs a
//! slice, not the run.

use std::num::NonZeroUsize;
use std::ptr::NonNull;
use std::sync::atomic::{fence, AtomicU32, Ordering};

use nix::fcntl::OFlag;
use nix::sys::mman::{mmap, munmap, shm_open, MapFlags, ProtFlags};
use nix::sys::stat::Mode;

const LEN: usize = 64;

/// One inbox's flag, mapped from a shared-memory object named after the run and endpoint
/// (removed with the run's other files by [`crate::remove_run_files`]).
pub struct SleepFlag {
    ptr: NonNull<AtomicU32>,
}

// SAFETY: the mapping is only accessed through an atomic.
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
        // is unmapped in Drop and only ever read and written as one AtomicU32 (aligned: the
        // mapping is page-aligned).
        let ptr =
            unsafe { mmap(None, len, ProtFlags::PROT_READ | ProtFlags::PROT_WRITE, MapFlags::MAP_SHARED, &fd, 0) }
                .map_err(|e| format!("mmap {name}: {e}"))?;
        Ok(SleepFlag { ptr: ptr.cast() })
    }

    fn atomic(&self) -> &AtomicU32 {
        // SAFETY: the pointer is a live, aligned mapping for as long as self lives.
        unsafe { self.ptr.as_ref() }
    }

    /// Receiver: about to block (`true`) or awake again (`false`). Raising it is followed by
    /// a fence, so that the inbox is looked at again after the flag is visible.
    pub fn set_sleeping(&self, sleeping: bool) {
        self.atomic().store(sleeping as u32, Ordering::SeqCst);
        if sleeping {
            fence(Ordering::SeqCst);
        }
    }

    /// Sender, after publishing: whether the receiver must be woken.
    pub fn needs_wake_up(&self) -> bool {
        fence(Ordering::SeqCst);
        self.atomic().load(Ordering::SeqCst) != 0
    }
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

    #[test]
    fn a_flag_is_shared_between_its_views() -> Result<(), String> {
        let name = format!("/scqtest{}_sleep", std::process::id());
        let own = SleepFlag::create(&name)?;
        let peer = SleepFlag::open(&name)?;
        assert!(!peer.needs_wake_up());
        own.set_sleeping(true);
        assert!(peer.needs_wake_up());
        own.set_sleeping(false);
        assert!(!peer.needs_wake_up());
        let _ = nix::sys::mman::shm_unlink(name.as_str());
        assert!(SleepFlag::open("/scq-no-such-flag").is_err());
        Ok(())
    }
}
