//! Allocations per cycle of a node's loop, measured in the running process.
//!
//! docs/architecture.md §4 promises that a node's steady-state loop does not touch the heap.
//! [`CountingAllocator`] is the process's global allocator in the `echelon`
//! binary (one relaxed atomic add per allocation, nothing else); the wait loop
//! reads the count at every cycle, and when the environment asks for it
//! ([`REPORT_DIR_ENV`]) each process writes what it counted after a warm-up to
//! a file there when its loop ends. `echelon bench latency` reads them.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// A directory: when set, every loop writes `{dir}/{process}.json` (an
/// [`AllocationReport`]) when it ends.
pub const REPORT_DIR_ENV: &str = "ECHELON_ALLOC_REPORT";
/// Wall-clock milliseconds from a loop's start before counting begins (start-up
/// work, first log lines, buffers that grow once). Default 2000.
pub const WARMUP_MS_ENV: &str = "ECHELON_ALLOC_WARMUP_MS";

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);
/// Samples this process has sent: iceoryx2 0.10 allocates one small `Rc` per
/// loaned sample (`SampleMutUninit::new`), so a node's own allocations are its
/// count minus this.
static SAMPLES_SENT: AtomicU64 = AtomicU64::new(0);

/// Counts one sent sample (the ports call it).
#[inline]
pub(super) fn note_sample_sent() {
    SAMPLES_SENT.fetch_add(1, Ordering::Relaxed);
}

/// The system allocator, counting every allocation and reallocation of the
/// process (all threads).
pub struct CountingAllocator;

#[inline]
fn note() {
    ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    if !INSTALLED.load(Ordering::Relaxed) {
        INSTALLED.store(true, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is System's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Allocations of this process so far; `None` if [`CountingAllocator`] is not
/// its global allocator (then nothing can be said).
pub fn allocations() -> Option<u64> {
    INSTALLED
        .load(Ordering::Relaxed)
        .then(|| ALLOCATIONS.load(Ordering::Relaxed))
}

/// What one loop counted after its warm-up.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct AllocationReport {
    /// The process name.
    pub process: String,
    /// Loop cycles (wakes handled) after the warm-up.
    pub cycles: u64,
    /// Allocations in those cycles; `None` when the allocator is not counting.
    pub allocations: Option<u64>,
    /// Cycles with more allocations than samples sent.
    pub cycles_with_allocations: u64,
    /// Samples sent in those cycles: iceoryx2 0.10 makes one allocation per
    /// sample it loans, which no caller can avoid.
    pub samples_sent: u64,
    /// Allocations beyond iceoryx2's one per sent sample: the node's own.
    pub own_allocations: Option<u64>,
    pub warmup_ms: u64,
}

/// The counting state of one loop: cheap enough to update every cycle.
#[derive(Debug)]
pub(super) struct CycleCounter {
    warmup_ends_ns: u64,
    warmup_ms: u64,
    counting: bool,
    cycles: u64,
    allocations: u64,
    cycles_with_allocations: u64,
    last: u64,
    samples_sent: u64,
    last_sent: u64,
}

impl CycleCounter {
    pub(super) fn new(start_ns: u64) -> CycleCounter {
        let warmup_ms = std::env::var(WARMUP_MS_ENV)
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .unwrap_or(2000);
        CycleCounter {
            warmup_ends_ns: start_ns.saturating_add(warmup_ms.saturating_mul(1_000_000)),
            warmup_ms,
            counting: false,
            cycles: 0,
            allocations: 0,
            cycles_with_allocations: 0,
            last: 0,
            samples_sent: 0,
            last_sent: 0,
        }
    }

    /// Called at the top of every loop iteration, after the previous wake was
    /// handled (so the allocations since the last call are that cycle's).
    #[inline]
    pub(super) fn cycle(&mut self) {
        let total = ALLOCATIONS.load(Ordering::Relaxed);
        let sent = SAMPLES_SENT.load(Ordering::Relaxed);
        if self.counting {
            let new = total - self.last;
            let new_sent = sent - self.last_sent;
            self.cycles += 1;
            self.allocations += new;
            self.samples_sent += new_sent;
            self.cycles_with_allocations += u64::from(new > new_sent);
        } else if super::monotonic_ns() >= self.warmup_ends_ns {
            self.counting = true;
        }
        self.last = total;
        self.last_sent = sent;
    }

    /// Writes the report if the environment asks for one. Never fails the
    /// node: a report that cannot be written is logged.
    pub(super) fn finish(&self, process: &str) {
        let Some(dir) = std::env::var_os(REPORT_DIR_ENV) else {
            return;
        };
        let report = AllocationReport {
            process: process.to_owned(),
            // The first counted call only starts the window.
            cycles: self.cycles,
            allocations: allocations().map(|_| self.allocations),
            cycles_with_allocations: self.cycles_with_allocations,
            samples_sent: self.samples_sent,
            own_allocations: allocations()
                .map(|_| self.allocations.saturating_sub(self.samples_sent)),
            warmup_ms: self.warmup_ms,
        };
        let file = std::path::Path::new(&dir).join(format!("{}.json", process.replace('/', "_")));
        let written = serde_json::to_string(&report)
            .map_err(std::io::Error::other)
            .and_then(|json| std::fs::write(&file, json));
        if let Err(e) = written {
            tracing::warn!(
                "could not write the allocation report {}: {e}",
                file.display()
            );
        }
    }
}
