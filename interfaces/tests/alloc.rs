//! The counting allocator's two counts, with it as this binary's global
//! allocator: a thread's count sees that thread's allocations and no other's,
//! the process's count sees them all.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use interfaces::runtime::alloc::{CountingAllocator, allocations, count_this_thread};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn a_thread_counts_its_own_allocations_and_the_process_counts_all() {
    let mine = count_this_thread();
    assert_eq!(
        count_this_thread().allocations(),
        mine.allocations(),
        "one counter per thread"
    );
    let process_before = allocations().expect("installed");
    let mut kept: Vec<Box<u64>> = Vec::with_capacity(10);
    let before = mine.allocations();
    for i in 0..10 {
        kept.push(Box::new(std::hint::black_box(i)));
    }
    assert_eq!(
        mine.allocations() - before,
        10,
        "ten boxes, ten allocations"
    );

    // Another thread's allocations are not this thread's; its count stays
    // readable after it ended.
    let before = mine.allocations();
    let other = std::thread::spawn(|| {
        let counted = count_this_thread();
        let mut v: Vec<Box<u8>> = Vec::with_capacity(1000);
        let start = counted.allocations();
        for i in 0..1000 {
            v.push(Box::new(std::hint::black_box(i as u8)));
        }
        drop(v);
        (counted, start)
    })
    .join()
    .unwrap();
    // Spawning and joining allocate a little here; the other's thousand are not.
    assert!(mine.allocations() - before < 100, "not this thread's");
    assert_eq!(other.0.allocations() - other.1, 1000);
    assert!(
        allocations().unwrap() - process_before >= 1010,
        "the process counts all"
    );
    drop(kept);
}
