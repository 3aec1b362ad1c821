//! The simulator's ground truth (for the recorder and the report only: no controller,
//! estimator or driver may read it, docs/architecture.md §1).

use iceoryx2::prelude::ZeroCopySend;
use serde::{Serialize, Serializer};

use super::{CapacityError, Header, message};
use crate::geometry::Pose2;
use crate::robot_model::BodyVelocity;

/// The true state of every simulated robot, `sim/truth`: published by the simulator
/// once per step. Robot `i < len()` is the i-th robot of the manifest.
/// Entries at and beyond `len()` are always zero.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/GroundTruth/v1")]
pub struct GroundTruth {
    pub header: Header,
    count: u32,
    /// Bit i: robot i is in collision (with the world or another robot) this step.
    collisions: u32,
    poses: [Pose2; GroundTruth::MAX_ROBOTS],
    velocities: [BodyVelocity; GroundTruth::MAX_ROBOTS],
}

message!(
    GroundTruth,
    "echelon/GroundTruth/v1",
    size = 696,
    fields = [header, count, collisions, poses, velocities]
);

const _: () = assert!(GroundTruth::MAX_ROBOTS <= u32::BITS as usize);

/// One robot of a [`GroundTruth`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RobotTruth {
    /// The true pose in `{g}`.
    pub pose: Pose2,
    /// The true body velocity.
    pub velocity: BodyVelocity,
    pub collided: bool,
}

impl GroundTruth {
    /// The capacity: 16 robots.
    pub const MAX_ROBOTS: usize = 16;

    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            count: 0,
            collisions: 0,
            poses: [Pose2::IDENTITY; Self::MAX_ROBOTS],
            velocities: [BodyVelocity {
                v_mps: 0.0,
                omega_radps: 0.0,
            }; Self::MAX_ROBOTS],
        }
    }

    /// Number of robots (clamped to the capacity, whatever arrived).
    #[inline]
    pub fn len(&self) -> usize {
        (self.count as usize).min(Self::MAX_ROBOTS)
    }

    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends the next robot.
    pub fn push(
        &mut self,
        pose: Pose2,
        velocity: BodyVelocity,
        collided: bool,
    ) -> Result<(), CapacityError> {
        let n = self.len();
        if n == Self::MAX_ROBOTS {
            return Err(CapacityError::TooMany {
                requested: n + 1,
                capacity: Self::MAX_ROBOTS,
            });
        }
        self.poses[n] = pose;
        self.velocities[n] = velocity;
        self.count = n as u32 + 1;
        self.set_collided(n, collided)
    }

    /// Robot `i`, if it exists.
    pub fn robot(&self, i: usize) -> Option<RobotTruth> {
        (i < self.len()).then(|| RobotTruth {
            pose: self.poses[i],
            velocity: self.velocities[i],
            collided: self.collided(i),
        })
    }

    /// All robots in manifest order.
    pub fn robots(&self) -> impl Iterator<Item = RobotTruth> + '_ {
        (0..self.len()).filter_map(move |i| self.robot(i))
    }

    #[inline]
    pub fn poses(&self) -> &[Pose2] {
        &self.poses[..self.len()]
    }

    #[inline]
    pub fn velocities(&self) -> &[BodyVelocity] {
        &self.velocities[..self.len()]
    }

    /// True if robot `i` exists and is in collision.
    #[inline]
    pub fn collided(&self, i: usize) -> bool {
        i < self.len() && self.collisions & (1u32 << i) != 0
    }

    /// True if any robot is in collision.
    #[inline]
    pub fn any_collision(&self) -> bool {
        (0..self.len()).any(|i| self.collided(i))
    }

    pub fn set_collided(&mut self, i: usize, collided: bool) -> Result<(), CapacityError> {
        let len = self.len();
        if i >= len {
            return Err(CapacityError::IndexOutOfRange { index: i, len });
        }
        if collided {
            self.collisions |= 1u32 << i;
        } else {
            self.collisions &= !(1u32 << i);
        }
        Ok(())
    }

    /// Removes every robot.
    pub fn clear(&mut self) {
        *self = Self {
            header: self.header,
            ..Self::empty()
        };
    }
}

impl Default for GroundTruth {
    fn default() -> Self {
        Self::empty()
    }
}

struct Robots<'a>(&'a GroundTruth);

impl Serialize for Robots<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.robots())
    }
}

#[derive(Serialize)]
#[serde(rename = "GroundTruth")]
struct GroundTruthJson<'a> {
    header: &'a Header,
    count: usize,
    robots: Robots<'a>,
}

/// Only the used robots, as `{pose, velocity, collided}` objects.
impl Serialize for GroundTruth {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        GroundTruthJson {
            header: &self.header,
            count: self.len(),
            robots: Robots(self),
        }
        .serialize(s)
    }
}
