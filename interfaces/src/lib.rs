//! What every echelon process shares: the messages (DESIGN §2), typed topics,
//! SE(2) geometry and the robot model (ALGORITHMS §0–§1), and the node runtime
//! (DESIGN §4). Nodes and drivers depend on this crate and never on each other.

pub mod geometry;
pub mod msg;
pub mod robot_model;
pub mod runtime;
pub mod seed;
#[cfg(feature = "test-support")]
pub mod testing;
pub mod topic;
pub mod user_file;

/// Re-exported so that crates defining messages can `#[derive(ZeroCopySend)]` without
/// depending on iceoryx2 themselves (the derive expands to an unqualified trait path).
pub use iceoryx2::prelude::ZeroCopySend;
