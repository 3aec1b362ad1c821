//! The nearest obstacle point of a laser scan, in the robot's body frame: what the
//! chapter 3–5 controllers call p_o (or (ρ_o, α_o)).
//!
//! A scan is in the laser's frame; the laser sits at a mount pose on the base
//! (from the URDF), which is applied to every point before distances are taken, so
//! distances and bearings are from the base origin (the robot's reference point).
//! Robots whose position the controller already knows (the leader's estimate) are
//! masked: points within a radius of them are not obstacles, since the
//! inter-robot constraint already accounts for them (docs/algorithms.md §5, "Neighbours").

use interfaces::geometry::{Pose2, wrap_angle};
use interfaces::msg::{LaserScan, Obstacle};

/// A disc of the body frame whose laser points are ignored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mask {
    pub center: [f64; 2],
    pub radius_m: f64,
}

impl Mask {
    #[inline]
    fn covers(&self, p: [f64; 2]) -> bool {
        (p[0] - self.center[0]).hypot(p[1] - self.center[1]) <= self.radius_m
    }
}

/// An obstacle point in the body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstaclePoint {
    /// ᶠp_o (m).
    pub position: [f64; 2],
    /// ρ_o = ‖ᶠp_o‖ (m).
    pub distance_m: f64,
    /// α_o = atan2(y, x) (rad).
    pub bearing_rad: f64,
}

impl ObstaclePoint {
    pub fn from_position(position: [f64; 2]) -> Self {
        Self {
            position,
            distance_m: position[0].hypot(position[1]),
            bearing_rad: position[1].atan2(position[0]),
        }
    }

    /// As `ControlStatus` carries it.
    pub fn to_msg(&self) -> Obstacle {
        Obstacle {
            distance_m: self.distance_m,
            bearing_rad: self.bearing_rad,
        }
    }
}

/// How much of the sector ahead the laser must see for the controller to move:
/// a beam sees when it has an echo or saw none within range (clear); a failed
/// beam or an error code does not. A scan that sees too little is not free
/// space but blindness, and the controller stops (`StopReason::LaserBlind`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sight {
    /// Half the sector's width about the body's x axis, where the robot drives
    /// (rad).
    pub half_width_rad: f64,
    /// The share of the sector's beams that must see, in [0, 1].
    pub min_seeing: f64,
}

/// The laser was blind in the sector ahead: `seeing` of its `beams` saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Blind {
    pub seeing: usize,
    pub beams: usize,
}

impl Sight {
    /// Counts the beams of `scan` (mounted at `mount`) pointing into the sector,
    /// and those of them that see; blind below the share (or with no beam in
    /// the sector at all). Allocation-free.
    pub fn check(&self, scan: &LaserScan, mount: &Pose2) -> Result<(), Blind> {
        let (mut seeing, mut beams) = (0, 0);
        for i in 0..scan.len() {
            let bearing = wrap_angle(mount.theta + scan.angle_rad(i));
            if bearing.abs() > self.half_width_rad {
                continue;
            }
            beams += 1;
            seeing += usize::from(scan.sees(i));
        }
        let blind = beams == 0 || (seeing as f64) < self.min_seeing * beams as f64;
        if blind {
            Err(Blind { seeing, beams })
        } else {
            Ok(())
        }
    }
}

/// The nearest obstacle point of `scan` ([`nearest_point`]), once the laser
/// is known to see the sector ahead ([`Sight::check`]).
pub fn sense(
    scan: &LaserScan,
    mount: &Pose2,
    max_range_m: f64,
    masks: &[Mask],
    sight: &Sight,
) -> Result<Option<ObstaclePoint>, Blind> {
    sight.check(scan, mount)?;
    Ok(nearest_point(scan, mount, max_range_m, masks))
}

/// The laser's pose on the base from `[x_m, y_m, yaw_deg]` (the manifest's form).
pub fn mount_from_params(mount: [f64; 3]) -> Pose2 {
    Pose2::new(mount[0], mount[1], mount[2].to_radians())
}

/// The valid beam whose point (in the body frame, `mount` applied) is nearest the
/// base origin and within `max_range_m` of it, skipping points under any mask.
/// Beams shorter than the scan's `range_min_m` are not echoes and are skipped.
/// Allocation-free.
pub fn nearest_point(
    scan: &LaserScan,
    mount: &Pose2,
    max_range_m: f64,
    masks: &[Mask],
) -> Option<ObstaclePoint> {
    let mut best: Option<([f64; 2], f64)> = None;
    for beam in scan.valid_beams() {
        if !beam.range_m.is_finite() || beam.range_m < scan.range_min_m.max(0.0) {
            continue;
        }
        let (s, c) = beam.angle_rad.sin_cos();
        let p = mount.transform_point([beam.range_m * c, beam.range_m * s]);
        let d = p[0].hypot(p[1]);
        if d > max_range_m || best.is_some_and(|(_, b)| d >= b) {
            continue;
        }
        if masks.iter().any(|m| m.covers(p)) {
            continue;
        }
        best = Some((p, d));
    }
    best.map(|(p, _)| ObstaclePoint::from_position(p))
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::FRAC_PI_2;

    /// A 181-beam scan over [−90°, 90°] with every range `far`, then `set` beams.
    fn scan(far: f32, set: &[(usize, f32)]) -> LaserScan {
        let mut s = LaserScan::empty();
        s.angle_min_rad = -FRAC_PI_2;
        s.angle_increment_rad = core::f64::consts::PI / 180.0;
        s.range_min_m = 0.02;
        s.range_max_m = 30.0;
        for _ in 0..181 {
            s.push(far, true).unwrap();
        }
        for &(i, r) in set {
            s.set(i, r, true).unwrap();
        }
        s
    }

    #[test]
    fn the_mount_is_applied_before_distances_are_taken() {
        // Beam 90 points straight ahead; 1 m from a laser 0.13 m ahead of the base.
        let s = scan(20.0, &[(90, 1.0)]);
        let mount = mount_from_params([0.13, 0.0, 0.0]);
        let o = nearest_point(&s, &mount, 3.0, &[]).unwrap();
        assert!((o.distance_m - 1.13).abs() < 1e-6, "{o:?}");
        assert!(o.bearing_rad.abs() < 1e-9);
        // A laser turned by 90° (yaw_deg = 90): the same beam now points left.
        let mount = mount_from_params([0.0, 0.0, 90.0]);
        let o = nearest_point(&s, &mount, 3.0, &[]).unwrap();
        assert!((o.position[0]).abs() < 1e-6 && (o.position[1] - 1.0).abs() < 1e-6);
        assert!((o.bearing_rad - FRAC_PI_2).abs() < 1e-6);
    }

    #[test]
    fn nearest_valid_point_within_range_wins() {
        let mut s = scan(20.0, &[(10, 2.0), (100, 1.5), (120, 0.01)]);
        s.set(50, 0.3, false).unwrap(); // invalid: ignored
        let o = nearest_point(&s, &Pose2::IDENTITY, 3.0, &[]).unwrap();
        assert!((o.distance_m - 1.5).abs() < 1e-6, "{o:?}"); // 0.01 < range_min
        assert!(nearest_point(&s, &Pose2::IDENTITY, 1.0, &[]).is_none());
        assert!(nearest_point(&scan(20.0, &[]), &Pose2::IDENTITY, 3.0, &[]).is_none());
    }

    /// Failed beams ahead are blindness, not free space; clear beams (no echo
    /// within range) and beams behind the robot are not.
    #[test]
    fn a_scan_that_sees_too_little_ahead_is_blind() {
        let sight = Sight {
            half_width_rad: FRAC_PI_2,
            min_seeing: 0.5,
        };
        let mount = Pose2::IDENTITY;
        // Every beam failed: blind, with the count.
        let mut s = scan(20.0, &[]);
        for i in 0..181 {
            s.set(i, 0.0, false).unwrap();
        }
        assert_eq!(
            sense(&s, &mount, 3.0, &[], &sight),
            Err(Blind {
                seeing: 0,
                beams: 181
            })
        );
        // No echo anywhere (an open field): clear, not blind, and no obstacle.
        for i in 0..181 {
            s.set_clear(i).unwrap();
        }
        assert_eq!(sense(&s, &mount, 3.0, &[], &sight), Ok(None));
        // 60 % failed: blind; 40 %: sees, and the nearest echo is found.
        for i in 0..109 {
            s.set(i, 0.0, false).unwrap();
        }
        assert!(sight.check(&s, &mount).is_err());
        for i in 0..109 {
            s.set_clear(i).unwrap();
        }
        for i in 0..72 {
            s.set(i, 0.0, false).unwrap();
        }
        s.set(150, 1.0, true).unwrap();
        let o = sense(&s, &mount, 3.0, &[], &sight).unwrap().unwrap();
        assert!((o.distance_m - 1.0).abs() < 1e-6);
        // A laser turned to look backwards has no beam ahead: blind.
        let backwards = mount_from_params([0.0, 0.0, 180.0]);
        let narrow = Sight {
            half_width_rad: 0.5,
            ..sight
        };
        assert_eq!(
            narrow.check(&scan(20.0, &[]), &backwards),
            Err(Blind {
                seeing: 0,
                beams: 0
            })
        );
    }

    #[test]
    fn points_on_a_known_robot_are_masked() {
        // The leader 1.5 m ahead: its body returns 1.3 m ahead; a wall 2 m to the left.
        let s = scan(20.0, &[(89, 1.31), (90, 1.3), (91, 1.31), (180, 2.0)]);
        let leader = Mask {
            center: [1.5, 0.0],
            radius_m: 0.4 + 0.2,
        };
        let o = nearest_point(&s, &Pose2::IDENTITY, 3.0, &[leader]).unwrap();
        assert!((o.distance_m - 2.0).abs() < 1e-6, "{o:?}");
        assert!((o.bearing_rad - FRAC_PI_2).abs() < 1e-6);
        // Unmasked, the leader's body is the nearest obstacle.
        let o = nearest_point(&s, &Pose2::IDENTITY, 3.0, &[]).unwrap();
        assert!((o.distance_m - 1.3).abs() < 1e-6);
    }
}
