//! A bounded way out of a safety stop. Where a constraint is violated (G = 0:
//! an obstacle inside r_o, a robot inside r_n) the thesis's laws give no
//! motion, and a robot that got there (noise, a moving neighbour, a start
//! too close) would stand for good although the leader drives on. After the
//! stop has lasted `after_s`, the recovery turns the robot in place until the
//! nearest hazard is behind it, then drives slowly straight away from it,
//! until the controller's own law applies again (G > 0). It moves on what the
//! laser sees and where the known robots are, never into either:
//!
//! - it turns only while every point seen and every known robot body is
//!   farther from the base origin than the robot's own circumscribed radius
//!   plus `clearance_m` (turning in place sweeps that circle);
//! - it drives only while the corridor ahead, the robot's width plus
//!   `clearance_m` each side, is clear for the robot's front plus
//!   `clearance_m` plus a second of travel;
//! - it never reverses (the laser does not see behind the robot).
//!
//! Otherwise it stands. A recovery that has not freed the robot within
//! `max_s` gives up for the episode: the robot stands as `trapped`, until a
//! step finds G > 0 again (the obstacle or the robot moved away).

use interfaces::geometry::{Pose2, wrap_angle};
use interfaces::msg::LaserScan;
use interfaces::robot_model::BodyVelocity;
use serde::{Deserialize, Serialize};

/// `[recovery]` of a controller's params.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecoveryParams {
    /// `false`: a violated constraint is a stop for as long as it lasts
    /// (the thesis's behaviour).
    pub enabled: bool,
    /// How long a safety stop lasts before the recovery starts, s.
    pub after_s: f64,
    /// The longest recovery of one episode, s; then the robot stands as
    /// `trapped`.
    pub max_s: f64,
    /// The turn rate in place, rad/s.
    pub turn_rate_radps: f64,
    /// The forward speed away from the hazard, m/s.
    pub speed_mps: f64,
    /// Free space kept around the body while moving, m.
    pub clearance_m: f64,
    /// A hazard nearer than this (to its surface, from the base origin) is
    /// one to get away from, m.
    pub hazard_range_m: f64,
}

impl Default for RecoveryParams {
    fn default() -> Self {
        Self {
            enabled: true,
            after_s: 1.0,
            max_s: 20.0,
            turn_rate_radps: 0.4,
            speed_mps: 0.1,
            clearance_m: 0.05,
            hazard_range_m: 0.8,
        }
    }
}

/// Something the robot must not move into, in its body frame: a laser point
/// (radius 0) or a known robot's centre with its body radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hazard {
    pub position: [f64; 2],
    pub radius_m: f64,
}

impl Hazard {
    /// Distance from the base origin to the hazard's surface.
    fn distance_m(&self) -> f64 {
        self.position[0].hypot(self.position[1]) - self.radius_m
    }
}

/// What the robot does this step of a safety stop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recovering {
    /// Stand: the stop is young, or no motion is safe now.
    Stand,
    /// Move so: the recovery is under way.
    Move(BodyVelocity),
    /// The recovery could not free the robot within `max_s`: stand.
    GaveUp,
}

/// The recovery of one robot, one episode at a time.
#[derive(Debug, Clone)]
pub struct Recovery {
    params: RecoveryParams,
    /// The robot's circumscribed radius about its base origin, m.
    body_radius_m: f64,
    /// When the current safety stop began (stack time, ns).
    stopped_since: Option<u64>,
    /// When the recovery of this episode began moving or trying to.
    started: Option<u64>,
    /// A hazard was in range this episode (a stop for another reason, such
    /// as a neighbour beyond communication range, is not recovered from).
    saw_hazard: bool,
    gave_up: bool,
}

/// Heading error below which the robot drives rather than turns, rad.
const ALIGNED_RAD: f64 = 0.35;

impl Recovery {
    pub fn new(params: RecoveryParams, body_radius_m: f64) -> Self {
        Self {
            params,
            body_radius_m,
            stopped_since: None,
            started: None,
            saw_hazard: false,
            gave_up: false,
        }
    }

    /// The law applies again: the episode is over.
    pub fn feasible(&mut self) {
        self.stopped_since = None;
        self.started = None;
        self.saw_hazard = false;
        self.gave_up = false;
    }

    /// One step of a safety stop at `t_ns`: `hazards` are the known robots
    /// (body frame), `scan` the laser's points (mounted at `mount`).
    pub fn step(
        &mut self,
        t_ns: u64,
        hazards: &[Hazard],
        scan: &LaserScan,
        mount: &Pose2,
    ) -> Recovering {
        let p = self.params;
        if !p.enabled {
            return Recovering::Stand;
        }
        if self.gave_up {
            return Recovering::GaveUp;
        }
        let since = *self.stopped_since.get_or_insert(t_ns);
        if (t_ns.saturating_sub(since) as f64) * 1e-9 < p.after_s {
            return Recovering::Stand;
        }
        let started = *self.started.get_or_insert(t_ns);
        let seen = scan.valid_beams().map(|beam| {
            let (s, c) = beam.angle_rad.sin_cos();
            Hazard {
                position: mount.transform_point([beam.range_m * c, beam.range_m * s]),
                radius_m: 0.0,
            }
        });
        let mut nearest: Option<Hazard> = None;
        let mut can_turn = true;
        let mut ahead_clear = true;
        let reach = self.body_radius_m + p.clearance_m;
        let look_ahead = reach + p.speed_mps;
        for h in seen.chain(hazards.iter().copied()) {
            let d = h.distance_m();
            if d < p.hazard_range_m && nearest.is_none_or(|n| d < n.distance_m()) {
                nearest = Some(h);
            }
            can_turn &= d > reach;
            // In the corridor ahead: within reach sideways, in front, not beyond
            // a second of travel.
            let [x, y] = h.position;
            if x + h.radius_m > 0.0 && y.abs() - h.radius_m < reach && x - h.radius_m < look_ahead {
                ahead_clear = false;
            }
        }
        self.saw_hazard |= nearest.is_some();
        if self.saw_hazard && (t_ns.saturating_sub(started) as f64) * 1e-9 > p.max_s {
            self.gave_up = true;
            return Recovering::GaveUp;
        }
        let drive = |omega_radps: f64| {
            Recovering::Move(BodyVelocity {
                v_mps: p.speed_mps,
                omega_radps,
            })
        };
        match nearest {
            Some(h) => {
                let away = wrap_angle(h.position[1].atan2(h.position[0]) + std::f64::consts::PI);
                if away.abs() > ALIGNED_RAD {
                    if can_turn {
                        return Recovering::Move(BodyVelocity {
                            v_mps: 0.0,
                            omega_radps: p.turn_rate_radps.copysign(away),
                        });
                    }
                } else if ahead_clear {
                    let steer = if can_turn {
                        away * p.turn_rate_radps
                    } else {
                        0.0
                    };
                    return drive(steer);
                }
                Recovering::Stand
            }
            // The hazard is out of range or out of view (turned away, behind
            // the robot): straight on while the way is clear.
            None if self.saw_hazard && ahead_clear => drive(0.0),
            None => Recovering::Stand,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    const S: u64 = 1_000_000_000;

    /// A 271-beam scan over [−135°, 135°], no echo but the `hits` (angle in
    /// degrees, range).
    fn scan(hits: &[(f64, f64)]) -> LaserScan {
        let mut s = LaserScan::empty();
        s.angle_min_rad = -0.75 * PI;
        s.angle_increment_rad = PI / 180.0;
        s.range_min_m = 0.02;
        s.range_max_m = 30.0;
        for i in 0..271 {
            let deg = -135.0 + i as f64;
            match hits.iter().find(|(a, _)| (*a - deg).abs() < 0.5) {
                Some(&(_, r)) => s.push(r as f32, true).unwrap(),
                None => {
                    s.push(0.0, false).unwrap();
                    s.set_clear(i).unwrap();
                }
            }
        }
        s
    }

    fn recovery() -> Recovery {
        Recovery::new(RecoveryParams::default(), 0.4)
    }

    /// A wall 0.47 m to the right: stand for `after_s`, turn left until it is
    /// behind, then drive away; the episode ends when the law applies again.
    #[test]
    fn it_waits_then_turns_away_then_drives_away() {
        let mut r = recovery();
        let wall = scan(&[(-90.0, 0.47), (-89.0, 0.4701), (-91.0, 0.4701)]);
        let id = Pose2::IDENTITY;
        assert_eq!(r.step(0, &[], &wall, &id), Recovering::Stand);
        assert_eq!(r.step(S / 2, &[], &wall, &id), Recovering::Stand);
        let Recovering::Move(turn) = r.step(S + 1, &[], &wall, &id) else {
            panic!("no turn");
        };
        assert_eq!((turn.v_mps, turn.omega_radps.signum()), (0.0, 1.0));
        // Turned: the wall is now behind, out of the laser's view: drive on.
        let Recovering::Move(drive) = r.step(2 * S, &[], &scan(&[]), &id) else {
            panic!("no drive");
        };
        assert!(drive.v_mps > 0.0 && drive.omega_radps == 0.0, "{drive:?}");
        r.feasible();
        assert_eq!(r.step(3 * S, &[], &wall, &id), Recovering::Stand);
        // A new episode that never sees a hazard never moves.
        for k in 4..30 {
            assert_eq!(r.step(k * S, &[], &scan(&[]), &id), Recovering::Stand);
        }
    }

    /// A known robot right behind: drive straight away from it.
    #[test]
    fn a_hazard_behind_is_driven_away_from() {
        let mut r = recovery();
        let behind = [Hazard {
            position: [-0.9, 0.0],
            radius_m: 0.4,
        }];
        let id = Pose2::IDENTITY;
        r.step(0, &behind, &scan(&[]), &id);
        let Recovering::Move(v) = r.step(2 * S, &behind, &scan(&[]), &id) else {
            panic!("no motion");
        };
        assert!(v.v_mps > 0.0 && v.omega_radps.abs() < 1e-9, "{v:?}");
        // Something 0.5 m ahead, in the corridor: never forward.
        let blocked = scan(&[(0.0, 0.5)]);
        match r.step(3 * S, &behind, &blocked, &id) {
            Recovering::Move(v) => assert_eq!(v.v_mps, 0.0),
            other => assert_eq!(other, Recovering::Stand),
        }
    }

    /// Too close to turn (a point within the swept circle) and the way ahead
    /// blocked: stand, and after `max_s` give up until the law applies again.
    #[test]
    fn boxed_in_it_stands_then_gives_up() {
        let mut r = recovery();
        // A point 0.3 m to the left (inside the swept circle), a wall ahead.
        let boxed = scan(&[(90.0, 0.3), (0.0, 0.5), (5.0, 0.5), (-5.0, 0.5)]);
        let id = Pose2::IDENTITY;
        r.step(0, &[], &boxed, &id);
        assert_eq!(r.step(2 * S, &[], &boxed, &id), Recovering::Stand);
        assert_eq!(r.step(30 * S, &[], &boxed, &id), Recovering::GaveUp);
        assert_eq!(r.step(31 * S, &[], &scan(&[]), &id), Recovering::GaveUp);
        r.feasible();
        assert_eq!(r.step(32 * S, &[], &boxed, &id), Recovering::Stand);
    }

    /// A known robot (masked out of the laser) is a hazard too: too close to
    /// turn beside it, and it is never driven into.
    #[test]
    fn a_known_robot_blocks_like_an_obstacle() {
        let mut r = recovery();
        let id = Pose2::IDENTITY;
        let empty = scan(&[]);
        // The leader's centre 0.7 m ahead, body 0.4 m: its surface 0.3 m away.
        let leader = [Hazard {
            position: [0.7, 0.0],
            radius_m: 0.4,
        }];
        r.step(0, &leader, &empty, &id);
        assert_eq!(r.step(2 * S, &leader, &empty, &id), Recovering::Stand);
        // 0.95 m ahead (surface 0.55): turn away from it, never forward.
        let leader = [Hazard {
            position: [0.95, 0.0],
            radius_m: 0.4,
        }];
        let Recovering::Move(v) = r.step(3 * S, &leader, &empty, &id) else {
            panic!("no turn");
        };
        assert_eq!(v.v_mps, 0.0);
        assert!(v.omega_radps != 0.0);
    }

    #[test]
    fn disabled_it_only_stands() {
        let mut r = Recovery::new(
            RecoveryParams {
                enabled: false,
                ..RecoveryParams::default()
            },
            0.4,
        );
        let wall = scan(&[(-90.0, 0.47)]);
        for k in 0..40 {
            assert_eq!(
                r.step(k * S, &[], &wall, &Pose2::IDENTITY),
                Recovering::Stand
            );
        }
    }
}
