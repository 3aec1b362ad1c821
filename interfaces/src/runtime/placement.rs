//! What a node knows of its place in the stack, as the launcher resolves it
//! from the manifest (robots, their URDFs, the seed): which robot it runs
//! for, which robot that one follows, and their kinematics and limits.

use crate::robot_model::{DiffDrive, VelocityLimits};

/// One robot's name and what the algorithms need of its body.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotInfo {
    pub name: String,
    /// Axle length d of docs/algorithms.md §1 (B and B⁻¹).
    pub drive: DiffDrive,
    /// The limits (5.2) every command is saturated to.
    pub limits: VelocityLimits,
    /// Radius of a circle around the base origin that contains the body (for
    /// masking a known robot out of a laser scan).
    pub radius_m: f64,
}

/// A node's placement in the stack.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// The robot this process runs for.
    pub robot: RobotInfo,
    /// The robot it follows (its `leader` in the manifest), if any.
    pub leader: Option<RobotInfo>,
    /// The stack's seed; derive streams with `crate::seed::stream_seed`.
    pub seed: u64,
}
