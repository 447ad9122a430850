//! A global allocator that counts heap allocations, so that a process can report how many
//! its steps cost (the data plane's target is none). The `scq` binary installs it; the count
//! is one relaxed atomic add per allocation.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

/// The system allocator, counting allocations and reallocations.
pub struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: the caller's contract is the system allocator's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Heap allocations so far in this process (0 unless [`CountingAllocator`] is installed).
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Counts the allocations of a process's steps in steady state: phases after the first few
/// training phases, which size the buffers. Allocations that a caller attributes elsewhere
/// (`excluded`, a running count, e.g. those inside iceoryx2's sample loans) are counted apart.
#[derive(Debug, Default)]
pub struct SteadyCount {
    training_phases: u32,
    open: Option<(u64, u64, u64)>,
    /// The process's own allocations counted.
    pub allocations: u64,
    /// Excluded allocations in the same phases.
    pub excluded: u64,
    /// Steps counted.
    pub steps: u64,
}

impl SteadyCount {
    /// Training phases skipped as warm-up.
    pub const WARM_UP: u32 = 3;

    /// A phase begins; `training` says whether it trains, `steps` is the process's step count,
    /// `excluded` the running count of allocations to keep apart.
    pub fn phase_start(&mut self, training: bool, steps: u64, excluded: u64) {
        self.close(steps, excluded);
        if training {
            self.training_phases += 1;
            if self.training_phases > Self::WARM_UP {
                self.open = Some((allocations(), steps, excluded));
            }
        }
    }

    /// Ends the counted phase, if any (at its end, the next phase start or shutdown).
    pub fn close(&mut self, steps: u64, excluded: u64) {
        if let Some((a, s, x)) = self.open.take() {
            let (all, apart) = (allocations() - a, excluded - x);
            self.allocations += all.saturating_sub(apart);
            self.excluded += apart;
            self.steps += steps - s;
        }
    }

    /// The process's own allocations per step counted (`None` before any counted step).
    pub fn per_step(&self) -> Option<f64> {
        (self.steps > 0).then(|| self.allocations as f64 / self.steps as f64)
    }
}
