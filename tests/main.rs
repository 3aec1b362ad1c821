//! echelon's integration tests: the real `echelon` binary and its processes over
//! real iceoryx2 shared memory. One harness binary (ripgrep's layout); every test
//! runs in an iceoryx2 domain of its own, so they run in parallel safely.
//!
//! The runtime's counting allocator counts heap allocations of the threads that ask for it,
//! so a test can assert that a node's steady-state loop allocates nothing.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod support;

mod bench;
mod blind;
mod bridge;
mod check;
mod distributed;
mod docs;
mod faults;
mod hokuyo;
mod leader_follower;
mod pioneer;
mod record;
mod recovery;
mod scenario;
mod sim;
mod spine;
mod stall;
mod virtual_structure;
mod zed;

#[global_allocator]
static ALLOCATOR: interfaces::runtime::alloc::CountingAllocator =
    interfaces::runtime::alloc::CountingAllocator;
