//! A global allocator that counts the allocations of opted-in threads only, so
//! that tests running in parallel in this binary do not disturb each other's
//! counts.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

pub struct CountingAllocator;

static COUNTED: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNT_THIS_THREAD: Cell<bool> = const { Cell::new(false) };
}

/// From now on, allocations of the calling thread are counted.
pub fn count_this_thread() {
    COUNT_THIS_THREAD.with(|c| c.set(true));
}

/// Allocations (and reallocations) counted so far, over all opted-in threads.
pub fn counted() -> u64 {
    COUNTED.load(Ordering::SeqCst)
}

fn note() {
    if COUNT_THIS_THREAD.try_with(|c| c.get()).unwrap_or(false) {
        COUNTED.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}
