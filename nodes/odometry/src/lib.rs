//! A robot's pose from its wheel odometry, as `{r}/pose`. The simulator
//! publishes `{r}/pose` as the localisation stand-in; a real robot without a
//! localisation system has only its odometry. This process republishes the
//! base driver's odometry (`{r}/base`, the pose in the frame of the driver's
//! start) as the robot's pose, so that what consumes a pose — the leader's
//! `path` strategy — runs on the robot, its waypoints then read in the frame
//! the robot started in. It drifts as odometry does; the covariance is left at
//! zero ("not estimated"), which consumers must not read as certainty.
//!
//! # Ports
//!
//! Node kind `odometry`, one per robot `{r}` without localisation:
//!
//! | | topic | type |
//! |---|---|---|
//! | in, trigger | `{r}/base` | [`BaseState`] |
//! | out | `{r}/pose`, once per base message | [`LocalisationPose`] |

pub mod node;

use interfaces::msg::{BaseState, Header, LocalisationPose};

/// The pose message for one base state: the odometry pose, same stamp.
pub fn pose_of(base: &BaseState) -> LocalisationPose {
    LocalisationPose {
        header: Header::new(base.header.stamp_ns),
        pose: base.odom,
        covariance: [[0.0; 3]; 3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::geometry::Pose2;
    use interfaces::robot_model::{BodyVelocity, WheelSpeeds};

    #[test]
    fn the_pose_is_the_odometry_at_the_same_stamp() {
        let base = BaseState::new(
            Header::new(123_456),
            WheelSpeeds {
                left_mps: 0.1,
                right_mps: 0.2,
            },
            Pose2::new(1.5, -2.0, 0.3),
            BodyVelocity {
                v_mps: 0.15,
                omega_radps: 0.2,
            },
        );
        let pose = pose_of(&base);
        assert_eq!(pose.header.stamp_ns, 123_456);
        assert_eq!(pose.pose, base.odom);
    }
}
