//! What every echelon process shares: the messages (docs/architecture.md §2), typed topics,
//! SE(2) geometry and the robot model (docs/algorithms.md §0–§1), and the node runtime
//! (docs/architecture.md §4). Nodes and drivers depend on this crate and never on each other.
//!
//! - [`msg`]: every message type, `#[repr(C)]`, fixed size, versioned, with the
//!   common [`msg::Header`];
//! - [`topic`]: every topic's name, type and limits, once ([`topic::names`]);
//! - [`geometry`], [`robot_model`]: SE(2) poses, R(θ), the differential drive and the
//!   exact discretisation of Lemma 5.3;
//! - [`runtime`]: joining a domain, ports, the wait loop, the clock, readiness,
//!   real-time settings, logging;
//! - [`seed`]: one seeded random stream per consumer; [`user_file`]: reading a file
//!   a user named, bounded and checked.
//!
//! A library, so it has no ports of its own; it defines everyone else's.

pub mod geometry;
pub mod msg;
pub mod robot_model;
pub mod runtime;
pub mod seed;
pub mod topic;
pub mod user_file;

/// Re-exported so that crates defining messages can `#[derive(ZeroCopySend)]` without
/// depending on iceoryx2 themselves (the derive expands to an unqualified trait path).
pub use iceoryx2::prelude::ZeroCopySend;
