//! The `path` strategy: a robot (the leader) drives a waypoint path with the
//! virtual-target path-following law (4.11, 4.12) that chapter 4's leader-loss
//! reaction uses (Algorithm 4.2), with the multi-region obstacle avoidance of
//! Algorithm 4.1 on top, and stands still at the last waypoint.
//!
//! Design choices beyond the thesis, which only follows one straight segment:
//! - the waypoint polyline's corners are rounded with circular arcs of
//!   `corner_radius_m` (0 keeps them sharp), so the path's curvature is bounded and
//!   can be checked against the formation's flexibility (Theorem 5.2);
//! - on an arc the law gets the feed-forward ω += c(l) l̇ (and ᵛẏ its −c l̇ ᵛx term in
//!   δ̇): the terms a curved path adds to the error dynamics, all 0 on a straight
//!   segment, where the law is exactly the thesis's;
//! - the virtual target starts at the robot's projection on the first segment and
//!   stops at the end of the path; the robot is done when it has caught up with it
//!   (along-path error ≥ −goal tolerance) and then stands.

use core::f64::consts::FRAC_PI_2;

use interfaces::geometry::{Pose2, wrap_angle};
use interfaces::robot_model::BodyVelocity;

use crate::obstacle::ObstaclePoint;

/// Why a waypoint list is not a path.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("a path needs at least 2 waypoints, got {0}")]
    TooFew(usize),
    #[error("waypoint {0} is not finite")]
    NotFinite(usize),
    #[error("waypoint {0} coincides with the next one")]
    Repeated(usize),
    #[error("corner_radius_m must be finite and ≥ 0, got {0}")]
    CornerRadius(f64),
}

/// A point of the path at arc length s: position, heading θ_v and curvature c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    pub position: [f64; 2],
    pub heading_rad: f64,
    pub curvature_per_m: f64,
}

/// A straight piece (curvature 0) or a circular arc.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    start: [f64; 2],
    heading: f64,
    curvature: f64,
    length: f64,
    /// Arc length of the path at the piece's start.
    s0: f64,
}

impl Piece {
    fn at(&self, u: f64) -> PathPoint {
        let (s0, c0) = self.heading.sin_cos();
        let heading = self.heading + self.curvature * u;
        let position = if self.curvature == 0.0 {
            [self.start[0] + u * c0, self.start[1] + u * s0]
        } else {
            let (s1, c1) = heading.sin_cos();
            [
                self.start[0] + (s1 - s0) / self.curvature,
                self.start[1] + (c0 - c1) / self.curvature,
            ]
        };
        PathPoint {
            position,
            heading_rad: wrap_angle(heading),
            curvature_per_m: self.curvature,
        }
    }
}

/// A waypoint polyline with its corners rounded, parameterised by arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    pieces: Vec<Piece>,
    length: f64,
}

impl Path {
    /// The polyline through `waypoints` with every corner replaced by an arc of radius
    /// `corner_radius_m`, tangent to both segments. Where the two segments are too
    /// short for that radius (the arc may use at most half of each), the radius shrinks
    /// at that corner; a full reversal (180°) stays a sharp corner.
    pub fn new(waypoints: &[[f64; 2]], corner_radius_m: f64) -> Result<Path, PathError> {
        let n = waypoints.len();
        if n < 2 {
            return Err(PathError::TooFew(n));
        }
        if let Some(i) = waypoints
            .iter()
            .position(|w| !(w[0].is_finite() && w[1].is_finite()))
        {
            return Err(PathError::NotFinite(i));
        }
        if !(corner_radius_m.is_finite() && corner_radius_m >= 0.0) {
            return Err(PathError::CornerRadius(corner_radius_m));
        }
        let mut heading = Vec::with_capacity(n - 1);
        let mut length = Vec::with_capacity(n - 1);
        for (i, w) in waypoints.windows(2).enumerate() {
            let d = [w[1][0] - w[0][0], w[1][1] - w[0][1]];
            let l = d[0].hypot(d[1]);
            if l <= 1e-9 {
                return Err(PathError::Repeated(i));
            }
            heading.push(d[1].atan2(d[0]));
            length.push(l);
        }
        // Tangent length t_j and signed turn φ_j at every vertex (0 at both ends).
        let mut tangent = vec![0.0; n];
        let mut turn = vec![0.0; n];
        for j in 1..n - 1 {
            let phi = wrap_angle(heading[j] - heading[j - 1]);
            let half = 0.5 * phi.abs();
            if corner_radius_m == 0.0 || phi.abs() < 1e-9 || half >= FRAC_PI_2 - 1e-9 {
                continue;
            }
            let t = (corner_radius_m * half.tan()).min(0.5 * length[j - 1].min(length[j]));
            tangent[j] = t;
            turn[j] = phi;
        }
        let mut pieces = Vec::with_capacity(2 * n);
        let mut s = 0.0;
        for i in 0..n - 1 {
            let (sh, ch) = heading[i].sin_cos();
            let line = length[i] - tangent[i] - tangent[i + 1];
            if line > 1e-12 {
                let start = [
                    waypoints[i][0] + tangent[i] * ch,
                    waypoints[i][1] + tangent[i] * sh,
                ];
                pieces.push(Piece {
                    start,
                    heading: heading[i],
                    curvature: 0.0,
                    length: line,
                    s0: s,
                });
                s += line;
            }
            let j = i + 1;
            if tangent[j] > 0.0 {
                let radius = tangent[j] / (0.5 * turn[j].abs()).tan();
                let start = [
                    waypoints[j][0] - tangent[j] * ch,
                    waypoints[j][1] - tangent[j] * sh,
                ];
                let arc = radius * turn[j].abs();
                pieces.push(Piece {
                    start,
                    heading: heading[i],
                    curvature: turn[j].signum() / radius,
                    length: arc,
                    s0: s,
                });
                s += arc;
            }
        }
        Ok(Path { pieces, length: s })
    }

    /// Total arc length (m).
    pub fn length(&self) -> f64 {
        self.length
    }

    /// The point at arc length `s`, clamped to [0, length].
    pub fn at(&self, s: f64) -> PathPoint {
        let s = s.clamp(0.0, self.length);
        let piece = self
            .pieces
            .iter()
            .find(|p| s < p.s0 + p.length)
            .or(self.pieces.last());
        match piece {
            Some(p) => p.at((s - p.s0).min(p.length)),
            None => PathPoint {
                position: [0.0, 0.0],
                heading_rad: 0.0,
                curvature_per_m: 0.0,
            },
        }
    }

    /// The range of signed curvatures along the path (1/m, left turns positive),
    /// always including 0 (straight pieces, and the start): what the formation's
    /// flexibility must admit (Theorem 5.2, `flexibility::CurvatureSet::
    /// contains_interval`). A corner that stayed sharp counts as ±∞.
    pub fn curvature_range(&self) -> (f64, f64) {
        let (mut lo, mut hi) = (0.0_f64, 0.0_f64);
        for p in &self.pieces {
            lo = lo.min(p.curvature);
            hi = hi.max(p.curvature);
        }
        for w in self.pieces.windows(2) {
            let end = w[0].at(w[0].length);
            let turn = wrap_angle(w[1].heading - end.heading_rad);
            if turn > 1e-6 {
                hi = f64::INFINITY;
            } else if turn < -1e-6 {
                lo = f64::NEG_INFINITY;
            }
        }
        (lo, hi)
    }

    /// The largest |curvature| of the path (1/m): 1/radius of its tightest arc, 0 for
    /// a straight path, ∞ if a corner stayed sharp.
    pub fn max_curvature(&self) -> f64 {
        let (lo, hi) = self.curvature_range();
        hi.max(-lo)
    }

    /// The arc length of `p`'s projection on the first piece (always a straight one
    /// of positive length): where the virtual target starts.
    pub fn project_on_start(&self, p: [f64; 2]) -> f64 {
        match self.pieces.first() {
            Some(first) => {
                let (s, c) = first.heading.sin_cos();
                let along = (p[0] - first.start[0]) * c + (p[1] - first.start[1]) * s;
                along.clamp(0.0, first.length)
            }
            None => 0.0,
        }
    }
}

/// The parameters of (4.11, 4.12).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowingGains {
    /// v_f,p = v_follow (m/s), the cruise speed.
    pub v_follow_mps: f64,
    pub k1: f64,
    pub k2: f64,
    pub gamma: f64,
    /// θ_δ (rad).
    pub theta_delta_rad: f64,
    pub beta_delta: f64,
}

impl FollowingGains {
    /// From a manifest's keys (θ_δ in degrees): `[path]` and `[leader_follower]`.
    pub fn from_manifest(
        v_follow_mps: f64,
        k1: f64,
        k2: f64,
        gamma: f64,
        theta_delta_deg: f64,
        beta_delta: f64,
    ) -> Self {
        Self {
            v_follow_mps,
            k1,
            k2,
            gamma,
            theta_delta_rad: theta_delta_deg.to_radians(),
            beta_delta,
        }
    }

    /// The bound on |ω_f,p| on a straight segment from condition (4.13):
    /// k₂ + θ_δ β_δ v + (2√3/9) γ v.
    pub fn omega_bound(&self) -> f64 {
        let v = self.v_follow_mps;
        self.k2
            + self.theta_delta_rad * self.beta_delta * v
            + 2.0 * 3f64.sqrt() / 9.0 * self.gamma * v
    }
}

/// The follower's pose in the virtual target's frame {v}: (ᵛx_f, ᵛy_f, ᵛθ_f).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowingErrors {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

impl FollowingErrors {
    pub fn of(pose: &Pose2, target: &PathPoint) -> Self {
        let frame = Pose2::new(target.position[0], target.position[1], target.heading_rad);
        let e = frame.between(pose);
        Self {
            x_m: e.x,
            y_m: e.y,
            theta_rad: e.theta,
        }
    }
}

/// (sin a − sin b)/(a − b) = cos((a + b)/2) · sinc((a − b)/2), with no 0/0 at a = b
/// (docs/algorithms.md §4: it tends to cos a).
pub fn sin_difference_quotient(a: f64, b: f64) -> f64 {
    let h = 0.5 * (a - b);
    let sinc = if h.abs() < 1e-4 {
        1.0 - h * h / 6.0
    } else {
        h.sin() / h
    };
    (0.5 * (a + b)).cos() * sinc
}

/// The output of the path-following law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowingLaw {
    pub velocity: BodyVelocity,
    /// l̇, the virtual target's progress (m/s).
    pub l_dot: f64,
    /// δ, the expected transient manoeuvre (rad).
    pub delta_rad: f64,
}

/// (4.11, 4.12), with the ᵛθ_f of docs/algorithms.md §4 Note in (4.11):
/// l̇ = v cos ᵛθ + k₁ ᵛx, v = v_follow, δ = −θ_δ tanh(β_δ ᵛy),
/// ω = δ̇ − γ tanh(ᵛy)(1 − tanh² ᵛy) v (sin ᵛθ − sin δ)/(ᵛθ − δ) − k₂ tanh(ᵛθ − δ),
/// δ̇ = −θ_δ β_δ (1 − tanh²(β_δ ᵛy)) ᵛẏ. On a curved piece (curvature c) ω gets
/// + c l̇ and ᵛẏ = v sin ᵛθ − c l̇ ᵛx (module docs); with c = 0 this is the thesis's law.
pub fn following_law(e: &FollowingErrors, curvature: f64, g: &FollowingGains) -> FollowingLaw {
    let v = g.v_follow_mps;
    let th = e.theta_rad;
    let l_dot = v * th.cos() + g.k1 * e.x_m;
    let tb = (g.beta_delta * e.y_m).tanh();
    let delta = -g.theta_delta_rad * tb;
    let y_dot = v * th.sin() - curvature * l_dot * e.x_m;
    let delta_dot = -g.theta_delta_rad * g.beta_delta * (1.0 - tb * tb) * y_dot;
    let ty = e.y_m.tanh();
    let omega = curvature * l_dot + delta_dot
        - g.gamma * ty * (1.0 - ty * ty) * v * sin_difference_quotient(th, delta)
        - g.k2 * (th - delta).tanh();
    FollowingLaw {
        velocity: BodyVelocity {
            v_mps: v,
            omega_radps: omega,
        },
        l_dot,
        delta_rad: delta,
    }
}

/// The parameters of Algorithm 4.1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvoidanceGains {
    /// ρ_o,safe (m).
    pub rho_safe_m: f64,
    /// ρ_o,sen (m).
    pub rho_sen_m: f64,
    pub beta_ao: f64,
    pub k_ao: f64,
    /// α_od (rad).
    pub alpha_od_rad: f64,
    /// v_avoid (m/s).
    pub v_avoid_mps: f64,
}

impl AvoidanceGains {
    /// From a manifest's keys (angles in degrees): `[path]` and `[leader_follower]`.
    pub fn from_manifest(
        rho_safe_m: f64,
        rho_sen_m: f64,
        beta_ao: f64,
        k_ao: f64,
        alpha_od_deg: f64,
        v_avoid_mps: f64,
    ) -> Self {
        Self {
            rho_safe_m,
            rho_sen_m,
            beta_ao,
            k_ao,
            alpha_od_rad: alpha_od_deg.to_radians(),
            v_avoid_mps,
        }
    }

    /// G_αo = 2β_αo/α_od: k_αo ≤ ω̄/G_αo keeps |ω_f,a| ≤ ω̄ (docs/algorithms.md §4).
    pub fn g_alpha_o(&self) -> f64 {
        2.0 * self.beta_ao / self.alpha_od_rad
    }
}

/// The regions of Algorithm 4.1 by the nearest obstacle (ρ_o, α_o).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObstacleRegion {
    /// Nothing within ρ_o,sen: tracking only.
    Clear,
    /// R_TF: ρ_safe < ρ_o ≤ ρ_sen, |α_o| ≤ π/2.
    TrackFront,
    /// R_TB: ρ_safe < ρ_o ≤ ρ_sen, |α_o| > π/2.
    TrackBack,
    /// R_SF: ρ_o ≤ ρ_safe, |α_o| ≤ π/2.
    SafeFront,
    /// R_SB: ρ_o ≤ ρ_safe, |α_o| > π/2.
    SafeBack,
}

impl ObstacleRegion {
    pub fn of(obstacle: Option<&ObstaclePoint>, g: &AvoidanceGains) -> Self {
        let Some(o) = obstacle else {
            return ObstacleRegion::Clear;
        };
        let front = o.bearing_rad.abs() <= FRAC_PI_2;
        if o.distance_m <= g.rho_safe_m {
            if front {
                ObstacleRegion::SafeFront
            } else {
                ObstacleRegion::SafeBack
            }
        } else if o.distance_m <= g.rho_sen_m {
            if front {
                ObstacleRegion::TrackFront
            } else {
                ObstacleRegion::TrackBack
            }
        } else {
            ObstacleRegion::Clear
        }
    }
}

/// B_αo of Algorithm 4.1: β_αo (α_o − α_od)²/α_od² on (0, α_od], β_αo (α_o + α_od)²/α_od²
/// on [−α_od, 0], 0 outside (largest, β_αo, for an obstacle dead ahead).
pub fn b_alpha_o(alpha_o: f64, g: &AvoidanceGains) -> f64 {
    let (b, a) = (g.beta_ao, g.alpha_od_rad);
    if alpha_o > 0.0 && alpha_o <= a {
        b * (alpha_o - a).powi(2) / (a * a)
    } else if alpha_o <= 0.0 && alpha_o >= -a {
        b * (alpha_o + a).powi(2) / (a * a)
    } else {
        0.0
    }
}

/// ∇B_αo = dB_αo/dα_o: 2β(α_o − α_od)/α_od² on (0, α_od], 2β(α_o + α_od)/α_od² on
/// [−α_od, 0], 0 outside. It turns the robot away from the obstacle's side.
pub fn grad_b_alpha_o(alpha_o: f64, g: &AvoidanceGains) -> f64 {
    let (b, a) = (g.beta_ao, g.alpha_od_rad);
    if alpha_o > 0.0 && alpha_o <= a {
        2.0 * b * (alpha_o - a) / (a * a)
    } else if alpha_o <= 0.0 && alpha_o >= -a {
        2.0 * b * (alpha_o + a) / (a * a)
    } else {
        0.0
    }
}

/// Algorithm 4.1 around the tracking command `track`: ω_f,a = k_αo ∇B_αo, and
/// R_TF → (v_t, sat(ω_t + ω_a)), R_TB → (v_t, ω_t), R_SF → (0, ω_a),
/// R_SB → (v_avoid, 0), otherwise (v_t, ω_t). The R_TF saturation is symmetric
/// (docs/algorithms.md §4 Note); the caller saturates every region to the robot's limits.
pub fn avoid(
    track: BodyVelocity,
    obstacle: Option<&ObstaclePoint>,
    g: &AvoidanceGains,
    omega_max: f64,
) -> (BodyVelocity, ObstacleRegion) {
    let region = ObstacleRegion::of(obstacle, g);
    let omega_a = obstacle.map_or(0.0, |o| g.k_ao * grad_b_alpha_o(o.bearing_rad, g));
    let velocity = match region {
        ObstacleRegion::Clear | ObstacleRegion::TrackBack => track,
        ObstacleRegion::TrackFront => BodyVelocity {
            v_mps: track.v_mps,
            omega_radps: (track.omega_radps + omega_a).clamp(-omega_max, omega_max),
        },
        ObstacleRegion::SafeFront => BodyVelocity {
            v_mps: 0.0,
            omega_radps: omega_a,
        },
        ObstacleRegion::SafeBack => BodyVelocity {
            v_mps: g.v_avoid_mps,
            omega_radps: 0.0,
        },
    };
    (velocity, region)
}

/// One step of the path follower.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathStep {
    /// The command; the caller saturates it to the robot's limits.
    pub velocity: BodyVelocity,
    pub region: ObstacleRegion,
    pub errors: FollowingErrors,
    /// The virtual target's arc length l after this step (m).
    pub arc_length_m: f64,
    /// The path is done: the robot stands.
    pub finished: bool,
}

/// The `path` strategy's state: the path, the virtual target's arc length l, and
/// whether the robot has arrived.
#[derive(Debug, Clone)]
pub struct PathFollower {
    path: Path,
    gains: FollowingGains,
    avoidance: AvoidanceGains,
    goal_tolerance_m: f64,
    l: Option<f64>,
    finished: bool,
}

impl PathFollower {
    pub fn new(
        path: Path,
        gains: FollowingGains,
        avoidance: AvoidanceGains,
        goal_tolerance_m: f64,
    ) -> Self {
        Self {
            path,
            gains,
            avoidance,
            goal_tolerance_m,
            l: None,
            finished: false,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// One step at global pose `pose`, with the nearest obstacle point in the body
    /// frame and `dt_s` until the next step (for l).
    pub fn step(
        &mut self,
        pose: &Pose2,
        obstacle: Option<&ObstaclePoint>,
        dt_s: f64,
        omega_max: f64,
    ) -> PathStep {
        let length = self.path.length();
        let l = *self
            .l
            .get_or_insert_with(|| self.path.project_on_start([pose.x, pose.y]));
        let target = self.path.at(l);
        let errors = FollowingErrors::of(pose, &target);
        if !self.finished && l >= length - 1e-9 && errors.x_m >= -self.goal_tolerance_m {
            self.finished = true;
        }
        if self.finished {
            return PathStep {
                velocity: BodyVelocity::default(),
                region: ObstacleRegion::of(obstacle, &self.avoidance),
                errors,
                arc_length_m: l,
                finished: true,
            };
        }
        let law = following_law(&errors, target.curvature_per_m, &self.gains);
        let next = (l + law.l_dot * dt_s).clamp(0.0, length);
        self.l = Some(next);
        let (velocity, region) = avoid(law.velocity, obstacle, &self.avoidance, omega_max);
        PathStep {
            velocity,
            region,
            errors,
            arc_length_m: next,
            finished: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;
    use interfaces::robot_model::{VelocityLimits, unicycle_step};
    use proptest::prelude::*;

    const TS: f64 = 1.0 / 30.0;

    /// Table 4.1 (v_follow 0.4 for the ch5 leader).
    fn gains() -> FollowingGains {
        FollowingGains {
            v_follow_mps: 0.4,
            k1: 1.0,
            k2: 1.0,
            gamma: 1.0,
            theta_delta_rad: PI / 3.0,
            beta_delta: 1.0,
        }
    }

    fn avoidance() -> AvoidanceGains {
        AvoidanceGains {
            rho_safe_m: 0.5,
            rho_sen_m: 0.8,
            beta_ao: 6.0,
            k_ao: 1.0,
            alpha_od_rad: 99f64.to_radians(),
            v_avoid_mps: 0.3,
        }
    }

    fn p3at() -> VelocityLimits {
        VelocityLimits::new(-1.2, 1.2, 5.235988).unwrap()
    }

    const CH5: [[f64; 2]; 4] = [[0.0, 0.0], [20.0, 0.0], [20.0, 24.0], [0.0, 24.0]];

    #[test]
    fn rounded_corners_are_tangent_and_continuous() {
        let path = Path::new(&CH5, 1.0).unwrap();
        // Two 90° corners of radius 1: each replaces 2 m of polyline by π/2 m of arc.
        let expected = 64.0 - 2.0 * (2.0 - PI / 2.0);
        assert!((path.length() - expected).abs() < 1e-9, "{}", path.length());
        assert_eq!(path.at(0.0).position, [0.0, 0.0]);
        let end = path.at(path.length());
        assert!((end.position[0]).abs() < 1e-9 && (end.position[1] - 24.0).abs() < 1e-9);
        assert!((end.heading_rad - PI).abs() < 1e-9);
        assert!((path.max_curvature() - 1.0).abs() < 1e-12);
        // Both ch5 turns are to the left.
        assert_eq!(path.curvature_range(), (0.0, 1.0));
        // Position and heading continuous along the whole path (no jump at the joints).
        let n = 20_000;
        let ds = path.length() / n as f64;
        for i in 0..n {
            let (a, b) = (path.at(i as f64 * ds), path.at((i + 1) as f64 * ds));
            let step = (b.position[0] - a.position[0]).hypot(b.position[1] - a.position[1]);
            assert!(step <= ds + 1e-9, "jump at s = {}", i as f64 * ds);
            assert!(
                wrap_angle(b.heading_rad - a.heading_rad).abs() <= ds * 1.0 + 1e-9,
                "heading jump at s = {}",
                i as f64 * ds
            );
        }
        // The arc of the first corner is centred on (19, 1), radius 1.
        let mid = path.at(19.0 + PI / 4.0);
        assert!(((mid.position[0] - 19.0).hypot(mid.position[1] - 1.0) - 1.0).abs() < 1e-9);
        assert!((mid.curvature_per_m - 1.0).abs() < 1e-12);
        // Sharp corners: length 64 and infinite curvature.
        let sharp = Path::new(&CH5, 0.0).unwrap();
        assert!((sharp.length() - 64.0).abs() < 1e-9);
        assert_eq!(sharp.max_curvature(), f64::INFINITY);
        assert_eq!(sharp.curvature_range(), (0.0, f64::INFINITY));
        let right = Path::new(&[[0.0, 0.0], [5.0, 0.0], [5.0, -5.0]], 2.0).unwrap();
        assert_eq!(right.curvature_range(), (-0.5, 0.0));
        // A radius too large for short segments shrinks to fit.
        let short = Path::new(&[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]], 5.0).unwrap();
        assert!((short.max_curvature() - 2.0).abs() < 1e-9);
    }

    #[test]
    fn bad_waypoints_are_refused() {
        assert_eq!(Path::new(&[[0.0, 0.0]], 1.0), Err(PathError::TooFew(1)));
        assert_eq!(
            Path::new(&[[0.0, 0.0], [0.0, 0.0]], 1.0),
            Err(PathError::Repeated(0))
        );
        assert_eq!(
            Path::new(&[[0.0, 0.0], [f64::NAN, 0.0]], 1.0),
            Err(PathError::NotFinite(1))
        );
        assert!(Path::new(&[[0.0, 0.0], [1.0, 0.0]], -1.0).is_err());
    }

    #[test]
    fn sin_difference_quotient_has_no_0_over_0() {
        for (a, b) in [(0.3, -0.2), (1.0, 1.0 + 1e-7), (-2.0, 0.5), (1.2, 1.2)] {
            let q = sin_difference_quotient(a, b);
            if (a - b).abs() > 1e-3 {
                assert!((q - (a.sin() - b.sin()) / (a - b)).abs() < 1e-12);
            } else {
                assert!((q - a.cos()).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn on_the_path_the_law_is_pure_feed_forward() {
        let law = following_law(
            &FollowingErrors {
                x_m: 0.0,
                y_m: 0.0,
                theta_rad: 0.0,
            },
            0.0,
            &gains(),
        );
        assert_eq!(law.velocity.v_mps, 0.4);
        assert_eq!(law.velocity.omega_radps, 0.0);
        assert_eq!(law.l_dot, 0.4);
        // On an arc: the curvature feed-forward turns at v c.
        let law = following_law(
            &FollowingErrors {
                x_m: 0.0,
                y_m: 0.0,
                theta_rad: 0.0,
            },
            0.5,
            &gains(),
        );
        assert!((law.velocity.omega_radps - 0.2).abs() < 1e-12);
    }

    proptest! {
        /// On a straight segment, V of (4.14) (with (ᵛθ − δ)², docs/algorithms.md §4 Note)
        /// decreases at the rate the proof of Theorem 4.2 derives, which is ≤ 0; and
        /// |ω| stays within the (4.13) bound.
        #[test]
        fn lyapunov_derivative_is_the_proofs_and_non_positive(
            x in -3.0..3.0f64, y in -3.0..3.0f64, th in -3.1..3.1f64,
        ) {
            let g = gains();
            let e = FollowingErrors { x_m: x, y_m: y, theta_rad: th };
            let law = following_law(&e, 0.0, &g);
            let v = g.v_follow_mps;
            // Error dynamics on a straight path: ẋ = −l̇ + v cos θ, ẏ = v sin θ, θ̇ = ω.
            let (xd, yd, thd) = (-law.l_dot + v * th.cos(), v * th.sin(), law.velocity.omega_radps);
            let delta = law.delta_rad;
            let ddelta_dy = -g.theta_delta_rad * g.beta_delta
                * (1.0 - (g.beta_delta * y).tanh().powi(2));
            let ty = y.tanh();
            let v_dot = x * xd + ty * (1.0 - ty * ty) * yd
                + (th - delta) * (thd - ddelta_dy * yd) / g.gamma;
            let proof = -g.k1 * x * x + ty * (1.0 - ty * ty) * v * delta.sin()
                - g.k2 / g.gamma * (th - delta) * (th - delta).tanh();
            prop_assert!((v_dot - proof).abs() < 1e-9, "{} vs {}", v_dot, proof);
            prop_assert!(proof <= 1e-12);
            prop_assert!(law.velocity.omega_radps.abs() <= g.omega_bound() + 1e-12);
        }
    }

    #[test]
    fn grad_b_alpha_o_matches_a_central_difference_and_turns_away() {
        let g = avoidance();
        let b = |a: f64| b_alpha_o(a, &g);
        let h = 1e-6;
        for a in [-1.6, -0.9, -0.2, 0.1, 0.7, 1.5, 2.0, -2.5] {
            let fd = (b(a + h) - b(a - h)) / (2.0 * h);
            assert!((grad_b_alpha_o(a, &g) - fd).abs() < 1e-5, "at {a}");
        }
        // Obstacle on the left (α > 0): turn right (ω < 0); on the right: turn left.
        assert!(grad_b_alpha_o(0.3, &g) < 0.0 && grad_b_alpha_o(-0.3, &g) > 0.0);
        // |∇B| ≤ G_αo.
        assert!(grad_b_alpha_o(1e-9, &g).abs() <= g.g_alpha_o() + 1e-9);
    }

    #[test]
    fn algorithm_4_1_regions() {
        let g = avoidance();
        let track = BodyVelocity {
            v_mps: 0.4,
            omega_radps: 0.1,
        };
        let at = |d: f64, a: f64| ObstaclePoint::from_position([d * a.cos(), d * a.sin()]);
        let wa = |a: f64| g.k_ao * grad_b_alpha_o(a, &g);
        let (u, r) = avoid(track, None, &g, 2.5);
        assert_eq!((u, r), (track, ObstacleRegion::Clear));
        let (u, r) = avoid(track, Some(&at(1.0, 0.2)), &g, 2.5);
        assert_eq!((u, r), (track, ObstacleRegion::Clear));
        let (u, r) = avoid(track, Some(&at(0.7, 0.2)), &g, 2.5);
        assert_eq!(r, ObstacleRegion::TrackFront);
        assert_eq!(u.v_mps, 0.4);
        assert!((u.omega_radps - (0.1 + wa(0.2)).clamp(-2.5, 2.5)).abs() < 1e-12);
        let (u, r) = avoid(track, Some(&at(0.7, 2.0)), &g, 2.5);
        assert_eq!((u, r), (track, ObstacleRegion::TrackBack));
        let (u, r) = avoid(track, Some(&at(0.4, -0.5)), &g, 2.5);
        assert_eq!(r, ObstacleRegion::SafeFront);
        assert_eq!(u.v_mps, 0.0);
        assert!((u.omega_radps - wa(-0.5)).abs() < 1e-12);
        let (u, r) = avoid(track, Some(&at(0.4, 2.5)), &g, 2.5);
        assert_eq!(r, ObstacleRegion::SafeBack);
        assert_eq!(
            u,
            BodyVelocity {
                v_mps: 0.3,
                omega_radps: 0.0
            }
        );
    }

    /// Simulates the follower on a unicycle; returns the poses and steps.
    fn drive(
        follower: &mut PathFollower,
        start: Pose2,
        seconds: f64,
        obstacles: &[[f64; 2]],
    ) -> Vec<(Pose2, PathStep)> {
        let mut f = start;
        let mut out = Vec::new();
        for _ in 0..(seconds / TS) as usize {
            let nearest = obstacles
                .iter()
                .map(|o| ObstaclePoint::from_position(f.inverse_transform_point(*o)))
                .filter(|o| o.distance_m <= 3.0)
                .min_by(|a, b| a.distance_m.total_cmp(&b.distance_m));
            let s = follower.step(&f, nearest.as_ref(), TS, p3at().omega_max_radps);
            f = unicycle_step(&f, p3at().saturate(s.velocity), TS);
            out.push((f, s));
        }
        out
    }

    #[test]
    fn the_leader_drives_the_ch5_path_and_stands_at_its_end() {
        let path = Path::new(&CH5, 1.0).unwrap();
        let mut follower = PathFollower::new(path.clone(), gains(), avoidance(), 0.1);
        let run = drive(&mut follower, Pose2::new(0.0, 0.3, 0.2), 200.0, &[]);
        let (end_pose, last) = run.last().copied().unwrap();
        assert!(last.finished);
        let goal = path.at(path.length()).position;
        let miss = (end_pose.x - goal[0]).hypot(end_pose.y - goal[1]);
        assert!(miss < 0.15, "stopped {miss} m from the goal");
        // Arrival near t = 64/0.4 = 160 s (a little less: the corners are rounded).
        let arrival = run.iter().position(|(_, s)| s.finished).unwrap() as f64 * TS;
        assert!((150.0..170.0).contains(&arrival), "arrived at {arrival} s");
        // After the start transient, the cross-track error stays small, corners included.
        let worst = run[(15.0 / TS) as usize..]
            .iter()
            .filter(|(_, s)| !s.finished)
            .map(|(_, s)| s.errors.y_m.abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.05, "cross-track error up to {worst} m");
        // It stands once finished.
        let standing = run.iter().skip_while(|(_, s)| !s.finished);
        assert!(standing.clone().count() > 10);
        assert!(
            standing
                .map(|(_, s)| s.velocity)
                .all(|u| u == BodyVelocity::default())
        );
    }

    #[test]
    fn algorithm_4_1_keeps_the_safe_distance_and_gets_past() {
        let path = Path::new(&[[0.0, 0.0], [12.0, 0.0]], 0.0).unwrap();
        let mut follower = PathFollower::new(path, gains(), avoidance(), 0.1);
        let obstacle = [5.0, 0.2];
        let run = drive(&mut follower, Pose2::IDENTITY, 60.0, &[obstacle]);
        let closest = run
            .iter()
            .map(|(p, _)| (p.x - obstacle[0]).hypot(p.y - obstacle[1]))
            .fold(f64::INFINITY, f64::min);
        // ρ_safe, less at most one step of travel (the region is judged per step).
        assert!(closest >= 0.5 - 0.4 * TS - 1e-9, "came within {closest} m");
        assert!(run.iter().any(|(_, s)| s.region != ObstacleRegion::Clear));
        assert!(
            run.last().unwrap().1.finished,
            "did not get past the obstacle"
        );
    }
}
