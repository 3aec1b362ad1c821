//! Chapter 5's follower controller (thesis §5.3.4): the reference-tracking law (5.21) in
//! the safe region, the multi-objective law (5.26, 5.31) in the transition and
//! dangerous regions, with the regions labelled by W (docs/algorithms.md §2, §5).
//!
//! Everything is in the follower's body frame `{f}` at time t_k: the reference pose
//! ᶠx_r from Algorithm 5.3, the nearest obstacle point and the neighbours' positions.
//! The follower itself is at the origin, so p_r − p_f = ᶠp_r.

use interfaces::geometry::{Pose2, wrap_angle};
use interfaces::robot_model::BodyVelocity;

use crate::constraints::{Potential, Product, Separation, Zone};

/// ζ and b of eq. (5.21).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingGains {
    /// Damping ζ ∈ (0, 1).
    pub zeta: f64,
    /// b > 0.
    pub b: f64,
}

/// sgn with sgn(0) = 0, as (5.21) reads (its k₂ = b|v_r| is 0 there anyway).
#[inline]
fn sgn(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The tracking law (5.21) with error e = ᶠx_r (the reference pose in the follower
/// frame) and feed-forward v_r, ω_r:
/// v = v_r cos e_θ + k₁ e_x, ω = ω_r + k₂ sgn(v_r) e_y + k₃ e_θ, with
/// k₁ = k₃ = 2ζ√(ω_r² + b v_r²) and k₂ = b|v_r|. Unsaturated.
pub fn tracking_law(error: &Pose2, v_r: f64, omega_r: f64, gains: &TrackingGains) -> BodyVelocity {
    let k13 = 2.0 * gains.zeta * (omega_r * omega_r + gains.b * v_r * v_r).sqrt();
    let k2 = gains.b * v_r.abs();
    let e_theta = wrap_angle(error.theta);
    BodyVelocity {
        v_mps: v_r * e_theta.cos() + k13 * error.x,
        omega_radps: omega_r + k2 * sgn(v_r) * error.y + k13 * e_theta,
    }
}

/// ρ, k_f, l and the potential of eqs. (5.25, 5.26, 5.31).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultiObjectiveGains {
    /// ρ > 0, the proportional gain of u_t.
    pub rho: f64,
    /// k_f > 0, the gain on ∇ϕ.
    pub k_f: f64,
    /// l > 0 (m): ω = u_y / l (docs/algorithms.md §3 Note).
    pub l_m: f64,
    pub potential: Potential,
}

/// What the multi-objective law computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MultiObjective {
    /// u_t = ᶠp̂̇_r + ρ ᶠp_r.
    pub u_t: [f64; 2],
    /// u = u_t + u_a = W u_t − k_f ∇ϕ.
    pub u: [f64; 2],
    /// v = u_x, ω = u_y / l. Unsaturated.
    pub velocity: BodyVelocity,
}

/// The multi-objective law (5.31) in the body frame:
/// u_t = ᶠp̂̇_r + ρ ᶠp_r, u_a = −(1 − W) u_t − k_f ∇ϕ, u = u_t + u_a,
/// then v = u_x, ω = u_y / l (R'(0) = I in (5.26)).
pub fn multi_objective(
    reference_point: [f64; 2],
    reference_rate: [f64; 2],
    constraints: &Product,
    gains: &MultiObjectiveGains,
) -> MultiObjective {
    let u_t = [
        reference_rate[0] + gains.rho * reference_point[0],
        reference_rate[1] + gains.rho * reference_point[1],
    ];
    let grad = gains.potential.gradient(constraints);
    let w = constraints.w;
    let u = [
        w * u_t[0] - gains.k_f * grad[0],
        w * u_t[1] - gains.k_f * grad[1],
    ];
    MultiObjective {
        u_t,
        u,
        velocity: BodyVelocity {
            v_mps: u[0],
            omega_radps: u[1] / gains.l_m,
        },
    }
}

/// Where ᶠp̂̇_r came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RateSource {
    /// (p_r,k − p'_r,k−1)/Ts, the previous point re-expressed in the current frame.
    Differenced,
    /// No usable previous reference (first one, or after a gap): v_r (cos θ_r,
    /// sin θ_r), the velocity the reference claims for itself.
    FeedForward,
}

/// ᶠp̂̇_r of eq. (5.31). The thesis differences two body-frame points; the previous
/// one must first be re-expressed in the current frame with the odometry
/// increment, or the difference also counts the follower's own motion
/// (docs/algorithms.md §5 Note). Ts is the difference of the two stamps.
#[derive(Debug, Clone)]
pub struct ReferenceRate {
    max_gap_ns: u64,
    previous: Option<(u64, [f64; 2], Pose2)>,
}

impl ReferenceRate {
    /// Differences only references at most `max_gap_ns` apart.
    pub fn new(max_gap_ns: u64) -> Self {
        Self {
            max_gap_ns,
            previous: None,
        }
    }

    /// The rate at `stamp_ns` for reference point `point` (body frame at that time),
    /// with `odom` the base's odometry pose at that time; `feed_forward` is used when
    /// there is nothing to difference against.
    pub fn update(
        &mut self,
        stamp_ns: u64,
        point: [f64; 2],
        odom: Pose2,
        feed_forward: [f64; 2],
    ) -> ([f64; 2], RateSource) {
        let result = match self.previous {
            Some((t, p, o)) if stamp_ns > t && stamp_ns - t <= self.max_gap_ns => {
                let ts = (stamp_ns - t) as f64 * 1e-9;
                // Pose of the current frame in the previous one; then the previous point
                // in the current frame.
                let increment = o.between(&odom);
                let p_prev = increment.inverse_transform_point(p);
                (
                    [(point[0] - p_prev[0]) / ts, (point[1] - p_prev[1]) / ts],
                    RateSource::Differenced,
                )
            }
            _ => (feed_forward, RateSource::FeedForward),
        };
        if self.previous.is_none_or(|(t, _, _)| stamp_ns != t) {
            self.previous = Some((stamp_ns, point, odom));
        }
        result
    }

    /// Forgets the previous reference (after a stop or a gap in the references).
    pub fn reset(&mut self) {
        self.previous = None;
    }
}

/// Everything the flexible controller needs besides its inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlexibleConfig {
    pub tracking: TrackingGains,
    pub multi: MultiObjectiveGains,
    /// r_o, δ_o, µ_o of (5.22).
    pub obstacle: Separation,
    /// r_n, δ_n, µ_n of (5.23).
    pub neighbour: Separation,
    /// R_s (m): with no obstacle point seen, a virtual one at this distance (≥ r_o +
    /// δ_o, so it has no effect).
    pub sensing_range_m: f64,
    /// The longest gap between two references that are still differenced.
    pub max_reference_gap_ns: u64,
}

/// The reference of Algorithm 5.3, as the controller uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceInput {
    /// ᶠx_r.
    pub pose: Pose2,
    /// v_r (m/s).
    pub v_mps: f64,
    /// ω_r (rad/s).
    pub omega_radps: f64,
}

/// Which law produced the command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Law {
    /// (5.21), safe region.
    Tracking,
    /// (5.31), transition or dangerous region.
    MultiObjective,
    /// G = 0: no law applies; stop.
    Stop,
}

/// One step of the flexible controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlexibleStep {
    /// The command, unsaturated (the caller saturates to the robot's limits).
    pub velocity: BodyVelocity,
    pub constraints: Product,
    pub zone: Zone,
    pub law: Law,
    pub rate_source: RateSource,
}

/// The chapter 5 follower controller, with the one piece of state it needs (the
/// previous reference point, for ᶠp̂̇_r).
#[derive(Debug, Clone)]
pub struct FlexibleController {
    config: FlexibleConfig,
    rate: ReferenceRate,
}

impl FlexibleController {
    pub fn new(config: FlexibleConfig) -> Self {
        Self {
            config,
            rate: ReferenceRate::new(config.max_reference_gap_ns),
        }
    }

    pub fn config(&self) -> &FlexibleConfig {
        &self.config
    }

    /// G = G_o G_n and W = W_o W_n (5.22–5.24) at the follower (the origin), against
    /// the nearest obstacle point (a virtual one at R_s straight ahead when none is
    /// seen) and every neighbour's position.
    pub fn constraints(&self, obstacle: Option<[f64; 2]>, neighbours: &[[f64; 2]]) -> Product {
        const ORIGIN: [f64; 2] = [0.0, 0.0];
        let obstacle = obstacle.unwrap_or([self.config.sensing_range_m, 0.0]);
        let mut product = Product::ONE.times(self.config.obstacle.factor(ORIGIN, obstacle));
        for n in neighbours {
            product = product.times(self.config.neighbour.factor(ORIGIN, *n));
        }
        product
    }

    /// One control step at `stamp_ns`, with `odom` the base's odometry at that time
    /// and `constraints` from [`FlexibleController::constraints`]: (5.21) in the safe
    /// region, (5.31) in the transition and dangerous ones, a stop where G = 0.
    pub fn step(
        &mut self,
        stamp_ns: u64,
        reference: &ReferenceInput,
        odom: Pose2,
        constraints: Product,
    ) -> FlexibleStep {
        let point = [reference.pose.x, reference.pose.y];
        let (s, c) = reference.pose.theta.sin_cos();
        let feed_forward = [reference.v_mps * c, reference.v_mps * s];
        // Updated every step, so that a step into the transition region has a rate.
        let (rate, rate_source) = self.rate.update(stamp_ns, point, odom, feed_forward);
        let zone = constraints.zone();
        let (velocity, law) = match zone {
            Zone::Safe => (
                tracking_law(
                    &reference.pose,
                    reference.v_mps,
                    reference.omega_radps,
                    &self.config.tracking,
                ),
                Law::Tracking,
            ),
            Zone::Transition | Zone::Dangerous => (
                multi_objective(point, rate, &constraints, &self.config.multi).velocity,
                Law::MultiObjective,
            ),
            Zone::Violated => (BodyVelocity::default(), Law::Stop),
        };
        FlexibleStep {
            velocity,
            constraints,
            zone,
            law,
            rate_source,
        }
    }

    /// Forgets the previous reference (call when the controller stops for a reason
    /// other than the law, so a later restart does not difference across the gap).
    pub fn reset(&mut self) {
        self.rate.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::robot_model::{VelocityLimits, unicycle_step};

    const TS: f64 = 1.0 / 30.0;
    const TS_NS: u64 = 33_333_333;

    fn config() -> FlexibleConfig {
        // Table 5.1.
        FlexibleConfig {
            tracking: TrackingGains { zeta: 0.9, b: 1.0 },
            multi: MultiObjectiveGains {
                rho: 2.0,
                k_f: 0.8,
                l_m: 1.0,
                potential: Potential::new(1.0, 1.0).unwrap(),
            },
            obstacle: Separation::new(0.5, 0.3, 0.2).unwrap(),
            neighbour: Separation::new(0.5, 0.3, 0.2).unwrap(),
            sensing_range_m: 3.0,
            max_reference_gap_ns: 200_000_000,
        }
    }

    fn p3at() -> VelocityLimits {
        VelocityLimits::new(-1.2, 1.2, 5.235988).unwrap()
    }

    #[test]
    fn tracking_law_is_5_21() {
        let g = TrackingGains { zeta: 0.9, b: 1.0 };
        let e = Pose2::new(0.3, -0.2, 0.1);
        let (vr, wr) = (0.4, 0.05);
        let k = 2.0 * 0.9 * (0.05f64.powi(2) + 0.4f64.powi(2)).sqrt();
        let u = tracking_law(&e, vr, wr, &g);
        assert!((u.v_mps - (0.4 * 0.1f64.cos() + k * 0.3)).abs() < 1e-12);
        assert!((u.omega_radps - (0.05 + 0.4 * -0.2 + k * 0.1)).abs() < 1e-12);
        // Reversing reference: sgn(v_r) flips the lateral term.
        let u = tracking_law(&e, -vr, wr, &g);
        assert!((u.omega_radps - (0.05 + 0.4 * 0.2 + k * 0.1)).abs() < 1e-12);
        // Zero error: pure feed-forward.
        let u = tracking_law(&Pose2::IDENTITY, vr, wr, &g);
        assert_eq!((u.v_mps, u.omega_radps), (vr, wr));
    }

    /// (5.21) on a unicycle converges to a reference moving on a circle.
    #[test]
    fn tracking_law_converges_on_a_circle() {
        let g = TrackingGains { zeta: 0.9, b: 1.0 };
        let (vr, wr) = (0.4, 0.1);
        let mut r = Pose2::IDENTITY;
        let mut f = Pose2::new(-1.0, 0.6, 0.4);
        for _ in 0..(60.0 / TS) as usize {
            let e = f.between(&r);
            let u = p3at().saturate(tracking_law(&e, vr, wr, &g));
            f = unicycle_step(&f, u, TS);
            r = unicycle_step(
                &r,
                BodyVelocity {
                    v_mps: vr,
                    omega_radps: wr,
                },
                TS,
            );
        }
        let e = f.between(&r);
        assert!(e.x.hypot(e.y) < 0.02 && e.theta.abs() < 0.02, "{e:?}");
    }

    #[test]
    fn reference_rate_re_expresses_the_previous_point() {
        // A point fixed in {g} has zero rate, whatever the follower does.
        let target = [3.0, 1.0];
        let mut rate = ReferenceRate::new(200_000_000);
        let mut f = Pose2::new(0.0, 0.0, 0.2);
        let u = BodyVelocity {
            v_mps: 0.8,
            omega_radps: 0.6,
        };
        for k in 0..10u64 {
            let p = f.inverse_transform_point(target);
            let (r, src) = rate.update(k * TS_NS, p, f, [9.0, 9.0]);
            if k == 0 {
                assert_eq!((r, src), ([9.0, 9.0], RateSource::FeedForward));
            } else {
                assert_eq!(src, RateSource::Differenced);
                assert!(r[0].hypot(r[1]) < 1e-6, "step {k}: {r:?}");
            }
            f = unicycle_step(&f, u, TS_NS as f64 * 1e-9);
        }
        // A point moving at V in {g}: the rate is ≈ V in the current frame (to O(Ts)).
        let v = [0.4, -0.3];
        rate.reset();
        let mut f = Pose2::new(1.0, 2.0, -0.5);
        let mut last = [0.0; 2];
        for k in 0..5u64 {
            let t = k as f64 * TS_NS as f64 * 1e-9;
            let p = f.inverse_transform_point([v[0] * t, v[1] * t]);
            last = rate.update(k * TS_NS, p, f, [0.0; 2]).0;
            if k < 4 {
                f = unicycle_step(&f, u, TS_NS as f64 * 1e-9);
            }
        }
        let (s, c) = f.theta.sin_cos();
        let expected = [c * v[0] + s * v[1], -s * v[0] + c * v[1]];
        assert!((last[0] - expected[0]).abs() < 0.02 && (last[1] - expected[1]).abs() < 0.02);
        // A gap longer than allowed falls back to the feed-forward.
        let (_, src) = rate.update(20 * TS_NS, [0.0; 2], f, [0.0; 2]);
        assert_eq!(src, RateSource::FeedForward);
    }

    #[test]
    fn multi_objective_is_w_ut_minus_kf_grad_phi() {
        let cfg = config();
        let ctl = FlexibleController::new(cfg);
        // An obstacle 0.7 m ahead (in the band) and the leader 1.4 m to the left.
        let product = ctl.constraints(Some([0.7, 0.0]), &[[0.0, 1.4]]);
        assert!(product.w > 0.0 && product.w < 1.0);
        let (p_r, rate) = ([1.0, 0.5], [0.4, 0.0]);
        let m = multi_objective(p_r, rate, &product, &cfg.multi);
        let grad = cfg.multi.potential.gradient(&product);
        let u_t = [0.4 + 2.0 * 1.0, 2.0 * 0.5];
        assert_eq!(m.u_t, u_t);
        for i in 0..2 {
            assert!((m.u[i] - (product.w * u_t[i] - 0.8 * grad[i])).abs() < 1e-12);
            // u = u_t + u_a with u_a = −(1 − W) u_t − k_f ∇ϕ.
            let u_a = -(1.0 - product.w) * u_t[i] - 0.8 * grad[i];
            assert!((m.u[i] - (u_t[i] + u_a)).abs() < 1e-12);
        }
        assert_eq!(m.velocity.v_mps, m.u[0]);
        assert_eq!(m.velocity.omega_radps, m.u[1] / 1.0);
        // The potential pushes away from the obstacle: ∇ϕ points at it.
        assert!(grad[0] > 0.0);
    }

    #[test]
    fn the_zone_picks_the_law() {
        let mut ctl = FlexibleController::new(config());
        let reference = ReferenceInput {
            pose: Pose2::new(1.0, 0.2, 0.1),
            v_mps: 0.4,
            omega_radps: 0.0,
        };
        let free = ctl.constraints(None, &[[3.0, 0.0]]);
        let s = ctl.step(0, &reference, Pose2::IDENTITY, free);
        assert_eq!((s.zone, s.law), (Zone::Safe, Law::Tracking));
        assert_eq!(
            s.velocity,
            tracking_law(&reference.pose, 0.4, 0.0, &config().tracking)
        );
        // Dangerous: an obstacle 0.6 m straight ahead, W = 0; u = −k_f ∇ϕ backs away.
        let danger = ctl.constraints(Some([0.6, 0.0]), &[]);
        let s = ctl.step(TS_NS, &reference, Pose2::IDENTITY, danger);
        assert_eq!((s.zone, s.law), (Zone::Dangerous, Law::MultiObjective));
        assert!(s.velocity.v_mps < 0.0 && s.velocity.omega_radps.abs() < 1e-12);
        // Violated: stop.
        let violated = ctl.constraints(Some([0.3, 0.0]), &[]);
        let s = ctl.step(2 * TS_NS, &reference, Pose2::IDENTITY, violated);
        assert_eq!((s.zone, s.law), (Zone::Violated, Law::Stop));
        assert_eq!(s.velocity, BodyVelocity::default());
    }

    /// A follower whose reference passes close by a point obstacle and then through a
    /// standing neighbour keeps r_o and r_n, and is back on its reference afterwards.
    #[test]
    fn closed_loop_keeps_its_distances_and_recovers() {
        let cfg = config();
        let mut ctl = FlexibleController::new(cfg);
        let obstacle = [6.0, 0.25];
        let neighbour = [12.0, -0.1];
        let vr = 0.4;
        let mut f = Pose2::IDENTITY;
        let (mut min_obstacle, mut min_neighbour) = (f64::INFINITY, f64::INFINITY);
        let mut zones = [0usize; 4];
        let steps = (50.0 / TS) as usize;
        for k in 0..steps {
            let t = k as f64 * TS;
            let r = Pose2::new(0.4 + vr * t, 0.0, 0.0);
            let reference = ReferenceInput {
                pose: f.between(&r),
                v_mps: vr,
                omega_radps: 0.0,
            };
            let o = f.inverse_transform_point(obstacle);
            let seen = (o[0].hypot(o[1]) <= cfg.sensing_range_m).then_some(o);
            let n = f.inverse_transform_point(neighbour);
            let product = ctl.constraints(seen, &[n]);
            let s = ctl.step(k as u64 * TS_NS, &reference, f, product);
            zones[s.zone as usize] += 1;
            f = unicycle_step(&f, p3at().saturate(s.velocity), TS);
            min_obstacle = min_obstacle.min((f.x - obstacle[0]).hypot(f.y - obstacle[1]));
            min_neighbour = min_neighbour.min((f.x - neighbour[0]).hypot(f.y - neighbour[1]));
        }
        assert!(min_obstacle > 0.5, "{min_obstacle}");
        assert!(min_neighbour > 0.5, "{min_neighbour}");
        assert!(zones[Zone::Transition as usize] > 0, "{zones:?}");
        let r = Pose2::new(0.4 + vr * steps as f64 * TS, 0.0, 0.0);
        let e = f.between(&r);
        assert!(e.x.hypot(e.y) < 0.1, "final error {e:?}");
    }
}
