//! What the simulator knows of a robot: its body, its limits and its sensors,
//! as read from its URDF (`robot.rs`). Plain data, shared by the world
//! geometry, the sensor models and the node.

use interfaces::geometry::Pose2;
use interfaces::robot_model::{DiffDrive, VelocityLimits};

/// The robot's body as a box in its base frame (x forward, y left): what the
/// laser of another robot sees and what collides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub length_m: f64,
    pub width_m: f64,
    /// Centre of the box along x in the base frame (0 = on the axle centre).
    pub center_x_m: f64,
}

impl Footprint {
    /// The radius of the smallest circle about the base origin that holds the
    /// box (its farthest corner): the body's reach in any heading. The
    /// controllers measure distances from the base origin, to another robot's
    /// base origin (d_n) or to an obstacle's surface (d_o), so this is the least
    /// safe obstacle distance, and two of them summed the least safe distance
    /// between two robots.
    pub fn circumscribed_radius_m(&self) -> f64 {
        (self.center_x_m.abs() + self.length_m / 2.0).hypot(self.width_m / 2.0)
    }
}

/// A planar laser scanner (the Hokuyo UTM-30LX on the P3-AT).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaserSpec {
    /// Pose of the laser frame in the base frame.
    pub mount: Pose2,
    pub beams: usize,
    pub angle_min_rad: f64,
    pub angle_max_rad: f64,
    pub range_min_m: f64,
    pub range_max_m: f64,
    pub rate_hz: f64,
    /// Standard deviation of the additive Gaussian range noise.
    pub range_noise_stddev_m: f64,
}

impl LaserSpec {
    /// Angle between neighbouring beams.
    pub fn angle_increment_rad(&self) -> f64 {
        if self.beams > 1 {
            (self.angle_max_rad - self.angle_min_rad) / (self.beams - 1) as f64
        } else {
            0.0
        }
    }
}

/// The camera that detects the leader (the ZED on the P3-AT): range limits,
/// horizontal field of view, rate and measurement noise (docs/architecture.md §6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraSpec {
    /// Pose of the camera frame in the base frame (x along the optical axis).
    pub mount: Pose2,
    pub range_min_m: f64,
    pub range_max_m: f64,
    /// Full horizontal field of view.
    pub hfov_rad: f64,
    pub rate_hz: f64,
    pub range_noise_stddev_m: f64,
    pub bearing_noise_stddev_rad: f64,
    pub heading_noise_stddev_rad: f64,
}

/// Everything the simulator needs of one robot model.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// The URDF's `<robot name=…>`.
    pub name: String,
    pub wheel_radius_m: f64,
    pub drive: DiffDrive,
    pub footprint: Footprint,
    pub limits: VelocityLimits,
    pub laser: Option<LaserSpec>,
    pub camera: Option<CameraSpec>,
}
