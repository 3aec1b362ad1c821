//! The `leader_follower` strategy (thesis chapter 4, docs/algorithms.md §4): a follower
//! with a camera and a laser, no communication and no global pose, keeps its
//! leader at range ρ_d and bearing α_d with the barrier-function law (4.7)–(4.9),
//! under the multi-region obstacle avoidance of Algorithm 4.1, and reacts to a
//! lost leader with Algorithm 4.2.
//!
//! Pure (no IPC). The path following of Algorithm 4.2 (4.11, 4.12) and the
//! avoidance (Algorithm 4.1) are the `path` strategy's ([`crate::path`]).
//!
//! Design choices beyond the thesis (docs/algorithms.md §4 leaves them open):
//! - between camera frames, and for up to `loss_after_s` without a detection, the
//!   last seen leader position is kept in the odometry frame and re-expressed in the
//!   current body frame (the follower's own motion is accounted for, the leader's
//!   is not); the leader counts as lost after that;
//! - at the goal of Algorithm 4.2 the follower turns to the path's heading and holds
//!   it for `hold_s` (the camera looks where the leader went), then rotates in place
//!   towards the side the leader was last seen on; `search_timeout_s` after the loss
//!   it stands still and reports `leader_lost`;
//! - before the first detection the follower stands; after `loss_after_s` it
//!   searches in place like after a loss;
//! - the v_f of ω_f,t (4.9) is the command after saturation to v̄_f, the speed the
//!   robot is asked to drive, so that the (v_f/ρ) sin α term cancels in α̇ (4.3).

use interfaces::geometry::{Pose2, wrap_angle};
use interfaces::robot_model::BodyVelocity;
use serde::{Deserialize, Serialize};

use crate::obstacle::ObstaclePoint;
use crate::path::{AvoidanceGains, FollowingGains, ObstacleRegion, Path, PathFollower, avoid};

/// k_p of the tanh lemma: 0 ≤ |x| − x tanh(x/ε) ≤ k_p ε (docs/algorithms.md §4, (4.10)).
pub const K_P: f64 = 0.2785;

/// cos α is floored here in (4.9), so that a bearing near ±90° (outside any field of
/// view the law is meant for) cannot divide by 0; the command is saturated anyway.
const COS_ALPHA_FLOOR: f64 = 0.05;

/// Why barrier or law parameters cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LeaderFollowerError {
    #[error("{what}: need min < desired < max (finite), got {min} < {desired} < {max}")]
    Order {
        what: &'static str,
        min: f64,
        desired: f64,
        max: f64,
    },
    #[error("{what} must be finite and > 0, got {value}")]
    NotPositive { what: &'static str, value: f64 },
}

/// The asymmetric quadratic barrier of (4.7) / (4.8) on a measured quantity x
/// (ρ or α): B = β (x − x_d)² / (x_max − x_d)² above x_d, β (x − x_d)² / (x_d − x_min)²
/// below, so B = β at both constraint limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Barrier {
    pub beta: f64,
    pub desired: f64,
    pub min: f64,
    pub max: f64,
}

impl Barrier {
    pub fn new(
        what: &'static str,
        beta: f64,
        min: f64,
        desired: f64,
        max: f64,
    ) -> Result<Self, LeaderFollowerError> {
        if !(beta.is_finite() && beta > 0.0) {
            return Err(LeaderFollowerError::NotPositive { what, value: beta });
        }
        let finite = min.is_finite() && desired.is_finite() && max.is_finite();
        if !(finite && min < desired && desired < max) {
            return Err(LeaderFollowerError::Order {
                what,
                min,
                desired,
                max,
            });
        }
        Ok(Self {
            beta,
            desired,
            min,
            max,
        })
    }

    /// The squared half-width on x's side of x_d.
    fn span_sq(&self, x: f64) -> f64 {
        let span = if x >= self.desired {
            self.max - self.desired
        } else {
            self.desired - self.min
        };
        span * span
    }

    /// B(x) (4.7, 4.8).
    pub fn value(&self, x: f64) -> f64 {
        let e = x - self.desired;
        self.beta * e * e / self.span_sq(x)
    }

    /// ∇B = dB/dx = 2β (x − x_d) / span². Continuous at x_d (0 on both sides).
    pub fn gradient(&self, x: f64) -> f64 {
        2.0 * self.beta * (x - self.desired) / self.span_sq(x)
    }

    /// G = max(2β/(x_max − x_d), 2β/(x_d − x_min)): |∇B| ≤ G on [x_min, x_max] (4.10).
    pub fn gradient_bound(&self) -> f64 {
        let b2 = 2.0 * self.beta;
        (b2 / (self.max - self.desired)).max(b2 / (self.desired - self.min))
    }

    /// The set x converges to under a gain k and smoothing δ (Theorem 4.1): the
    /// Lyapunov derivative is ≤ −k ∇B² + k_p δ, so x ends where
    /// |∇B| ≤ √(k_p δ / k), i.e. x_d − (x_d − x_min)²/(2β) √(k_p δ/k) ≤ x ≤
    /// x_d + (x_max − x_d)²/(2β) √(k_p δ/k). (The proof prints "(∇B)² >" for this set.)
    pub fn convergence_set(&self, k: f64, delta: f64) -> (f64, f64) {
        let g = (K_P * delta / k).sqrt();
        let below = (self.desired - self.min).powi(2) / (2.0 * self.beta) * g;
        let above = (self.max - self.desired).powi(2) / (2.0 * self.beta) * g;
        (self.desired - below, self.desired + above)
    }
}

/// The parameters of (4.9) and the bounds (4.10) uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingGains {
    /// B_ρ (4.7): β_ρ, ρ_min, ρ_d, ρ_max.
    pub rho: Barrier,
    /// B_α (4.8), radians.
    pub alpha: Barrier,
    pub law: TrackingLaw,
}

/// The gains and speed bounds of (4.9), in the units `[leader_follower]` gives
/// them in (its keys are these fields); Table 4.1 by default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackingLaw {
    pub k_rho: f64,
    pub delta_rho: f64,
    pub k_alpha: f64,
    pub delta_alpha: f64,
    /// v̄_l (m/s): the leader's speed bound the law compensates; in a snake
    /// formation the same 0.5 for follower 2, whose leader is follower 1
    /// (docs/algorithms.md §4).
    pub v_bar_l_mps: f64,
    /// v̄_f (m/s), ω̄_f (rad/s): the follower's own bounds (every command is
    /// saturated to them, and to the robot's limits).
    pub v_bar_f_mps: f64,
    pub omega_bar_f_radps: f64,
}

impl Default for TrackingLaw {
    /// Table 4.1.
    fn default() -> Self {
        TrackingLaw {
            k_rho: 0.007,
            delta_rho: 0.1,
            k_alpha: 0.7,
            delta_alpha: 0.1,
            v_bar_l_mps: 0.5,
            v_bar_f_mps: 1.0,
            omega_bar_f_radps: 2.5,
        }
    }
}

/// (4.9) for a leader at range ρ and bearing α (follower frame):
/// v = (1/cos α)[k_ρ ∇B_ρ + v̄_l tanh(v̄_l ∇B_ρ/δ_ρ)], saturated to ±v̄_f;
/// ω = (v/ρ) sin α + (v̄_l/ρ) tanh(v̄_l ∇B_α/(ρ δ_α)) + k_α ∇B_α (not saturated: the
/// avoidance adds to it and the caller saturates).
pub fn tracking_law(rho: f64, alpha: f64, g: &TrackingGains) -> BodyVelocity {
    let rho = rho.max(1e-3);
    let grad_rho = g.rho.gradient(rho);
    let grad_alpha = g.alpha.gradient(alpha);
    let vl = g.law.v_bar_l_mps;
    let v = (g.law.k_rho * grad_rho + vl * (vl * grad_rho / g.law.delta_rho).tanh())
        / alpha.cos().max(COS_ALPHA_FLOOR);
    let v = v.clamp(-g.law.v_bar_f_mps, g.law.v_bar_f_mps);
    let omega = v / rho * alpha.sin()
        + vl / rho * (vl * grad_alpha / (rho * g.law.delta_alpha)).tanh()
        + g.law.k_alpha * grad_alpha;
    BodyVelocity {
        v_mps: v,
        omega_radps: omega,
    }
}

/// One bound of (4.10), (4.13) or Algorithm 4.1: `value ≤ bound` holds or not.
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    pub name: String,
    pub value: f64,
    pub bound: f64,
}

impl Condition {
    fn new(name: impl Into<String>, value: f64, bound: f64) -> Self {
        Self {
            name: name.into(),
            value,
            bound,
        }
    }

    pub fn holds(&self) -> bool {
        self.value <= self.bound
    }

    /// For a failing bound on a gain `gain`: the values that satisfy it, or
    /// that none does (a bound at or below 0: the limits and the (ρ, α)
    /// range leave nothing to the gain, `instead` says what to change).
    fn fix(&self, gain: &str, instead: &str) -> String {
        if self.bound > 0.0 {
            format!(
                "any {gain} ≤ {:.4} satisfies it (e.g. {gain} = {:.4})",
                self.bound,
                0.9 * self.bound
            )
        } else {
            format!(
                "no {gain} > 0 satisfies it (its bound is {:.4}): {instead}",
                self.bound
            )
        }
    }
}

/// The parameter conditions of chapter 4 for one follower, evaluated (docs/algorithms.md §4).
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionReport {
    /// ξ_α = min(sin α_min, sin α_max), as printed in (4.10).
    pub xi_alpha_printed: f64,
    /// ξ_α = max(|sin α_min|, |sin α_max|), what the bound on |ω_f| needs.
    pub xi_alpha_corrected: f64,
    /// k_ρ ≤ (v̄_f ξ_ρ − v̄_l)/G_ρ.
    pub k_rho: Condition,
    /// k_α ≤ (ω̄_f ρ_min − v̄_l − v̄_f ξ_α)/(G_α ρ_min), printed ξ_α.
    pub k_alpha_printed: Condition,
    /// The same with the corrected ξ_α.
    pub k_alpha_corrected: Condition,
    /// The convergence sets of Theorem 4.1 inside (min, max): ρ then α.
    pub rho_set: (f64, f64),
    pub alpha_set: (f64, f64),
    pub sets_inside: bool,
    /// (4.13): v_follow ≤ v̄_f and k₂ + θ_δ β_δ v + (2√3/9) γ v ≤ ω̄_f.
    pub v_follow: Condition,
    pub omega_follow: Condition,
    /// Algorithm 4.1: k_αo ≤ ω̄_f/G_αo.
    pub k_alpha_o: Condition,
}

impl ConditionReport {
    pub fn evaluate(t: &TrackingGains, f: &FollowingGains, a: &AvoidanceGains) -> Self {
        let (vf, wf, vl) = (
            t.law.v_bar_f_mps,
            t.law.omega_bar_f_radps,
            t.law.v_bar_l_mps,
        );
        let xi_rho = t.alpha.min.cos().min(t.alpha.max.cos());
        let xi_printed = t.alpha.min.sin().min(t.alpha.max.sin());
        let xi_corrected = t.alpha.min.sin().abs().max(t.alpha.max.sin().abs());
        let rho_min = t.rho.min;
        let k_alpha_bound =
            |xi: f64| (wf * rho_min - vl - vf * xi) / (t.alpha.gradient_bound() * rho_min);
        let rho_set = t.rho.convergence_set(t.law.k_rho, t.law.delta_rho);
        let alpha_set = t.alpha.convergence_set(t.law.k_alpha, t.law.delta_alpha);
        let inside = |(lo, hi): (f64, f64), b: &Barrier| lo > b.min && hi < b.max;
        Self {
            xi_alpha_printed: xi_printed,
            xi_alpha_corrected: xi_corrected,
            k_rho: Condition::new(
                "k_ρ ≤ (v̄_f ξ_ρ − v̄_l)/G_ρ",
                t.law.k_rho,
                (vf * xi_rho - vl) / t.rho.gradient_bound(),
            ),
            k_alpha_printed: Condition::new(
                "k_α ≤ (ω̄_f ρ_min − v̄_l − v̄_f ξ_α)/(G_α ρ_min), ξ_α = min(sin α_min, sin α_max) (as printed)",
                t.law.k_alpha,
                k_alpha_bound(xi_printed),
            ),
            k_alpha_corrected: Condition::new(
                "k_α ≤ (ω̄_f ρ_min − v̄_l − v̄_f ξ_α)/(G_α ρ_min), ξ_α = max(|sin α_min|, |sin α_max|) (corrected)",
                t.law.k_alpha,
                k_alpha_bound(xi_corrected),
            ),
            rho_set,
            alpha_set,
            sets_inside: inside(rho_set, &t.rho) && inside(alpha_set, &t.alpha),
            v_follow: Condition::new("(4.13) v_follow ≤ v̄_f", f.v_follow_mps, vf),
            omega_follow: Condition::new(
                "(4.13) k₂ + θ_δ β_δ v_follow + (2√3/9) γ v_follow ≤ ω̄_f",
                f.omega_bound(),
                wf,
            ),
            k_alpha_o: Condition::new("Algorithm 4.1 k_αo ≤ ω̄_f/G_αo", a.k_ao, wf / a.g_alpha_o()),
        }
    }

    /// Every condition as a line, with ✓ / ✗.
    pub fn lines(&self) -> Vec<String> {
        let mut out: Vec<String> = self
            .fixes()
            .into_iter()
            .map(|(c, fix)| {
                let verdict = match fix {
                    None => "ok".to_owned(),
                    Some(fix) => format!("FAILS: {fix}"),
                };
                format!("{}: {:.4} ≤ {:.4} {verdict}", c.name, c.value, c.bound)
            })
            .collect();
        out.push(format!(
            "ξ_α printed = {:.4}, corrected = {:.4}",
            self.xi_alpha_printed, self.xi_alpha_corrected
        ));
        out.push(format!(
            "Theorem 4.1 sets: ρ → ({:.3}, {:.3}) m, α → ({:.2}°, {:.2}°) {}",
            self.rho_set.0,
            self.rho_set.1,
            self.alpha_set.0.to_degrees(),
            self.alpha_set.1.to_degrees(),
            if self.sets_inside {
                "inside the constraints ok"
            } else {
                "NOT inside the constraints"
            }
        ));
        out
    }

    /// Every condition, with what would satisfy it when it fails.
    fn fixes(&self) -> [(&Condition, Option<String>); 6] {
        fn fix(c: &Condition, text: String) -> (&Condition, Option<String>) {
            (c, (!c.holds()).then_some(text))
        }
        let range = "raise v̄_f, or narrow [α_min, α_max] about 0 (ξ_ρ = min cos α grows)";
        let turn = "raise ω̄_f or ρ_min, or narrow [α_min, α_max] (ξ_α = max |sin α| shrinks)";
        [
            fix(&self.k_rho, self.k_rho.fix("k_ρ", range)),
            fix(&self.k_alpha_printed, self.k_alpha_printed.fix("k_α", turn)),
            fix(
                &self.k_alpha_corrected,
                self.k_alpha_corrected.fix("k_α", turn),
            ),
            fix(
                &self.v_follow,
                format!("v_follow ≤ {:.4} (v̄_f)", self.v_follow.bound),
            ),
            fix(
                &self.omega_follow,
                "lower k₂, θ_δ β_δ, γ or v_follow".to_owned(),
            ),
            fix(&self.k_alpha_o, self.k_alpha_o.fix("k_αo", "raise ω̄_f")),
        ]
    }

    /// What `echelon check` and the controller warn about (docs/algorithms.md §4: warn, do
    /// not reject, and saturate).
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let fixes = self.fixes();
        let fix = |i: usize| fixes[i].1.clone().unwrap_or_default();
        if !self.k_rho.holds() {
            out.push(format!(
                "(4.10) fails: {} ({:.4} > {:.4}): Theorem 4.1 does not apply; v saturates; {}",
                self.k_rho.name,
                self.k_rho.value,
                self.k_rho.bound,
                fix(0)
            ));
        }
        match (
            self.k_alpha_printed.holds(),
            self.k_alpha_corrected.holds(),
        ) {
            (true, true) => {}
            (true, false) => out.push(format!(
                "(4.10): k_α = {:.4} passes only the printed ξ_α = {:.4} (bound {:.4}), not the corrected ξ_α = {:.4} (bound {:.4}): |ω_f,t| can exceed ω̄_f; ω saturates; {}",
                self.k_alpha_printed.value,
                self.xi_alpha_printed,
                self.k_alpha_printed.bound,
                self.xi_alpha_corrected,
                self.k_alpha_corrected.bound,
                fix(2)
            )),
            _ => out.push(format!(
                "(4.10) fails: k_α = {:.4} > {:.4} even with the printed ξ_α: Theorem 4.1 does not apply; ω saturates; {}",
                self.k_alpha_printed.value,
                self.k_alpha_printed.bound,
                fix(2)
            )),
        }
        if !self.sets_inside {
            out.push(
                "(4.10): a Theorem 4.1 convergence set is not inside the constraints".to_owned(),
            );
        }
        for (c, fix) in &fixes[3..] {
            if let Some(fix) = fix {
                out.push(format!(
                    "{} fails: {:.4} > {:.4}; the command saturates; {fix}",
                    c.name, c.value, c.bound
                ));
            }
        }
        out
    }
}

/// Algorithm 4.2's timing (our design choices at the goal, module docs), as
/// `[leader_follower]` gives it (its keys are these fields).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SearchConfig {
    /// No detection for this long (s): the leader is lost.
    pub loss_after_s: f64,
    /// At the goal: hold the path's heading this long (s), then rotate in place.
    pub hold_s: f64,
    /// |ω| of the in-place search (rad/s).
    pub search_omega_radps: f64,
    /// From the loss: after this long (s) without a detection, stand still and
    /// report `leader_lost`.
    pub search_timeout_s: f64,
    /// The goal of the straight path is reached within this distance (m).
    pub goal_tolerance_m: f64,
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            loss_after_s: 0.3,
            hold_s: 1.0,
            search_omega_radps: 0.5,
            search_timeout_s: 20.0,
            goal_tolerance_m: 0.1,
        }
    }
}

/// Everything the strategy needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderFollowerConfig {
    pub tracking: TrackingGains,
    pub following: FollowingGains,
    pub avoidance: AvoidanceGains,
    pub search: SearchConfig,
}

/// What the follower is doing (Algorithm 4.2's states).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Not seen the leader yet: standing.
    Waiting,
    /// (4.9) under Algorithm 4.1.
    Tracking,
    /// The leader is lost: straight path to its last seen position (4.11, 4.12).
    Returning,
    /// At the goal: turning to and holding the path's heading.
    Holding,
    /// Rotating in place to find the leader again.
    Searching,
    /// The search timed out: standing still (`StopReason::LeaderLost`).
    Lost,
}

/// One tick's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Input<'a> {
    pub t_ns: u64,
    /// The follower's odometry pose (`{r}/base`).
    pub odom: Pose2,
    /// (ρ, α) of a detection of this tick, if the camera saw the leader.
    pub detection: Option<(f64, f64)>,
    /// The nearest laser obstacle point (body frame).
    pub obstacle: Option<&'a ObstaclePoint>,
    /// Until the next tick (s), for the virtual target of (4.11).
    pub dt_s: f64,
}

/// One tick's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Saturated to ±v̄_f, ±ω̄_f; the node saturates to the robot's limits as well.
    pub velocity: BodyVelocity,
    pub phase: Phase,
    pub region: ObstacleRegion,
    /// The (ρ, α) tracked this tick (measured or carried by odometry).
    pub rho_alpha: Option<(f64, f64)>,
}

/// The last detection, kept in the odometry frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Seen {
    t_ns: u64,
    leader_odom: [f64; 2],
    /// The side it was seen on (sign of α): where to search.
    bearing_sign: f64,
}

#[derive(Debug, Clone)]
enum State {
    Waiting {
        since_ns: u64,
    },
    Tracking,
    Returning {
        frame_t: Pose2,
        lost_ns: u64,
        follower: Box<PathFollower>,
    },
    Holding {
        heading_odom: f64,
        lost_ns: u64,
        since_ns: u64,
    },
    Searching {
        lost_ns: u64,
    },
    Lost,
}

/// The strategy's state (Algorithm 4.2 around (4.9)).
#[derive(Debug, Clone)]
pub struct LeaderFollower {
    config: LeaderFollowerConfig,
    seen: Option<Seen>,
    state: Option<State>,
}

fn seconds(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 * 1e-9
}

impl LeaderFollower {
    pub fn new(config: LeaderFollowerConfig) -> Self {
        Self {
            config,
            seen: None,
            state: None,
        }
    }

    pub fn config(&self) -> &LeaderFollowerConfig {
        &self.config
    }

    pub fn phase(&self) -> Phase {
        match &self.state {
            None | Some(State::Waiting { .. }) => Phase::Waiting,
            Some(State::Tracking) => Phase::Tracking,
            Some(State::Returning { .. }) => Phase::Returning,
            Some(State::Holding { .. }) => Phase::Holding,
            Some(State::Searching { .. }) => Phase::Searching,
            Some(State::Lost) => Phase::Lost,
        }
    }

    /// Where the tracked leader is now in the body frame (its last seen position
    /// carried by odometry), while tracking; `None` otherwise.
    pub fn leader_body(&self, odom: &Pose2) -> Option<[f64; 2]> {
        match (&self.state, self.seen) {
            (Some(State::Tracking), Some(seen)) => {
                Some(odom.inverse_transform_point(seen.leader_odom))
            }
            _ => None,
        }
    }

    fn saturate(&self, v: BodyVelocity) -> BodyVelocity {
        let t = &self.config.tracking;
        BodyVelocity {
            v_mps: v.v_mps.clamp(-t.law.v_bar_f_mps, t.law.v_bar_f_mps),
            omega_radps: v
                .omega_radps
                .clamp(-t.law.omega_bar_f_radps, t.law.omega_bar_f_radps),
        }
    }

    fn output(&self, velocity: BodyVelocity, region: ObstacleRegion) -> Step {
        Step {
            velocity: self.saturate(velocity),
            phase: self.phase(),
            region,
            rho_alpha: None,
        }
    }

    /// The state after losing the leader at `now` (Algorithm 4.2): freeze {t} at the
    /// current odometry pose, the goal is the last seen leader position in {t}.
    fn lose(&self, odom: &Pose2, now_ns: u64) -> State {
        let Some(seen) = self.seen else {
            return State::Searching { lost_ns: now_ns };
        };
        let goal_t = odom.inverse_transform_point(seen.leader_odom);
        let s = &self.config.search;
        match Path::new(&[[0.0, 0.0], goal_t], 0.0) {
            Ok(path) if goal_t[0].hypot(goal_t[1]) > s.goal_tolerance_m => State::Returning {
                frame_t: *odom,
                lost_ns: now_ns,
                follower: Box::new(PathFollower::new(
                    path,
                    self.config.following,
                    self.config.avoidance,
                    s.goal_tolerance_m,
                )),
            },
            _ => State::Holding {
                heading_odom: odom.theta + goal_t[1].atan2(goal_t[0]),
                lost_ns: now_ns,
                since_ns: now_ns,
            },
        }
    }

    /// One tick.
    pub fn step(&mut self, input: &Input<'_>) -> Step {
        let now = input.t_ns;
        let odom = input.odom;
        let s = self.config.search;
        let omega_bar = self.config.tracking.law.omega_bar_f_radps;

        // A detection of this tick: track (re-detection ends any search).
        if let Some((rho, alpha)) = input.detection {
            let body = [rho * alpha.cos(), rho * alpha.sin()];
            self.seen = Some(Seen {
                t_ns: now,
                leader_odom: odom.transform_point(body),
                bearing_sign: if alpha >= 0.0 { 1.0 } else { -1.0 },
            });
            self.state = Some(State::Tracking);
        }
        let state = self
            .state
            .take()
            .unwrap_or(State::Waiting { since_ns: now });
        // Transitions without a detection.
        let state = match state {
            State::Waiting { since_ns } if seconds(since_ns, now) >= s.loss_after_s => {
                self.lose(&odom, now)
            }
            State::Tracking
                if self
                    .seen
                    .is_none_or(|seen| seconds(seen.t_ns, now) >= s.loss_after_s) =>
            {
                self.lose(&odom, now)
            }
            other => other,
        };
        let state = match state {
            State::Returning { lost_ns, .. }
            | State::Holding { lost_ns, .. }
            | State::Searching { lost_ns }
                if seconds(lost_ns, now) >= s.search_timeout_s =>
            {
                State::Lost
            }
            other => other,
        };
        self.state = Some(state);
        let region = ObstacleRegion::of(input.obstacle, &self.config.avoidance);

        let Some(state) = self.state.as_mut() else {
            return self.output(BodyVelocity::default(), region);
        };
        match state {
            State::Waiting { .. } | State::Lost => self.output(BodyVelocity::default(), region),
            State::Tracking => {
                // Tracking implies a detection within loss_after_s.
                let Some(seen) = self.seen else {
                    return self.output(BodyVelocity::default(), region);
                };
                let body = odom.inverse_transform_point(seen.leader_odom);
                let (rho, alpha) = (body[0].hypot(body[1]), body[1].atan2(body[0]));
                let track = tracking_law(rho, alpha, &self.config.tracking);
                let (velocity, region) =
                    avoid(track, input.obstacle, &self.config.avoidance, omega_bar);
                Step {
                    rho_alpha: Some((rho, alpha)),
                    ..self.output(velocity, region)
                }
            }
            State::Returning {
                frame_t,
                lost_ns,
                follower,
            } => {
                // The follower's pose in {t}, from wheel odometry.
                let pose_t = frame_t.between(&odom);
                let step = follower.step(&pose_t, input.obstacle, input.dt_s, omega_bar);
                if step.finished {
                    let end = follower.path().at(follower.path().length());
                    let heading_odom = frame_t.theta + end.heading_rad;
                    let lost_ns = *lost_ns;
                    self.state = Some(State::Holding {
                        heading_odom,
                        lost_ns,
                        since_ns: now,
                    });
                    return self.step_holding(&odom, region);
                }
                self.output(step.velocity, step.region)
            }
            State::Holding {
                since_ns, lost_ns, ..
            } => {
                if seconds(*since_ns, now) >= s.hold_s {
                    let lost_ns = *lost_ns;
                    self.state = Some(State::Searching { lost_ns });
                    return self.step(&Input {
                        detection: None,
                        ..*input
                    });
                }
                self.step_holding(&odom, region)
            }
            State::Searching { .. } => {
                let side = self.seen.map_or(1.0, |seen| seen.bearing_sign);
                self.output(
                    BodyVelocity {
                        v_mps: 0.0,
                        omega_radps: side * s.search_omega_radps,
                    },
                    region,
                )
            }
        }
    }

    /// Turn in place to the held heading (k₂ of (4.12) as the gain), no translation.
    fn step_holding(&self, odom: &Pose2, region: ObstacleRegion) -> Step {
        let heading = match &self.state {
            Some(State::Holding { heading_odom, .. }) => *heading_odom,
            _ => odom.theta,
        };
        let error = wrap_angle(heading - odom.theta);
        let omega = self.config.following.k2 * error;
        self.output(
            BodyVelocity {
                v_mps: 0.0,
                omega_radps: omega,
            },
            region,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path::{b_alpha_o, grad_b_alpha_o};
    use core::f64::consts::PI;
    use interfaces::robot_model::unicycle_step;

    const TS: f64 = 1.0 / 30.0;
    const TS_NS: u64 = 33_333_333;

    /// Table 4.1 (docs/algorithms.md §4).
    fn table_4_1() -> LeaderFollowerConfig {
        let deg = f64::to_radians;
        LeaderFollowerConfig {
            tracking: TrackingGains {
                rho: Barrier::new("rho", 10.0, 1.0, 1.5, 3.0).unwrap(),
                alpha: Barrier::new("alpha", 1.0, deg(-35.0), 0.0, deg(35.0)).unwrap(),
                law: TrackingLaw::default(),
            },
            following: FollowingGains {
                v_follow_mps: 0.3,
                k1: 1.0,
                k2: 1.0,
                gamma: 1.0,
                theta_delta_rad: PI / 3.0,
                beta_delta: 1.0,
            },
            avoidance: AvoidanceGains {
                rho_safe_m: 0.5,
                rho_sen_m: 0.8,
                beta_ao: 6.0,
                k_ao: 1.0,
                alpha_od_rad: deg(99.0),
                v_avoid_mps: 0.3,
            },
            search: SearchConfig::default(),
        }
    }

    /// Table 4.2: the experiment's changes to Table 4.1.
    fn table_4_2() -> LeaderFollowerConfig {
        let mut c = table_4_1();
        let t = &mut c.tracking;
        (
            t.law.v_bar_l_mps,
            t.law.v_bar_f_mps,
            t.law.omega_bar_f_radps,
        ) = (0.3, 0.7, 2.0);
        (t.law.k_rho, t.law.delta_rho, t.law.k_alpha) = (0.0068, 0.35, 0.39);
        c.avoidance.rho_sen_m = 0.9;
        c.avoidance.beta_ao = 1.0;
        c.avoidance.alpha_od_rad = 120f64.to_radians();
        c.following.theta_delta_rad = PI / 2.0;
        c
    }

    fn central(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-6;
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    #[test]
    fn barrier_gradients_match_central_differences() {
        let t = table_4_1().tracking;
        for b in [t.rho, t.alpha] {
            // Both sides of x_d, inside and outside the constraint range, away from x_d.
            let span = b.max - b.min;
            for i in 0..=40 {
                let x = b.min - 0.2 * span + 1.4 * span * i as f64 / 40.0;
                if (x - b.desired).abs() < 1e-4 {
                    continue;
                }
                let fd = central(|x| b.value(x), x);
                assert!(
                    (b.gradient(x) - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                    "∇B at {x}: {} vs {fd}",
                    b.gradient(x)
                );
            }
        }
        let a = table_4_1().avoidance;
        for i in 0..=60 {
            let x = -3.0 + 6.0 * i as f64 / 60.0;
            // Not across the breakpoints 0, ±α_od, where ∇B_αo jumps (docs/algorithms.md §2).
            if x.abs() < 1e-4 || (x.abs() - a.alpha_od_rad).abs() < 1e-4 {
                continue;
            }
            let fd = central(|x| b_alpha_o(x, &a), x);
            assert!((grad_b_alpha_o(x, &a) - fd).abs() < 1e-5, "∇B_αo at {x}");
        }
    }

    #[test]
    fn barriers_are_continuous_at_their_breakpoints() {
        let t = table_4_1().tracking;
        let e = 1e-9;
        for b in [t.rho, t.alpha] {
            // At x_d: B and ∇B are 0 from both sides.
            assert!(b.value(b.desired - e) < 1e-12 && b.value(b.desired + e) < 1e-12);
            assert!(b.gradient(b.desired - e).abs() < 1e-6);
            assert!(b.gradient(b.desired + e).abs() < 1e-6);
            // B = β at both limits, and |∇B| ≤ G there (G attained on one side).
            assert!((b.value(b.min) - b.beta).abs() < 1e-12);
            assert!((b.value(b.max) - b.beta).abs() < 1e-12);
            let g = b.gradient_bound();
            assert!(b.gradient(b.min).abs() <= g + 1e-12 && b.gradient(b.max) <= g + 1e-12);
            assert!(((b.gradient(b.min).abs()).max(b.gradient(b.max)) - g).abs() < 1e-12);
        }
        // B_αo: continuous at 0 (β on both sides) and at ±α_od (0), where ∇B_αo is
        // continuous too (0); at 0 it jumps from +G_αo to −G_αo (it turns away).
        let a = table_4_1().avoidance;
        let od = a.alpha_od_rad;
        for x in [0.0, od, -od] {
            let (l, r) = (b_alpha_o(x - e, &a), b_alpha_o(x + e, &a));
            assert!((l - r).abs() < 1e-6, "B_αo jumps at {x}: {l} vs {r}");
        }
        assert!((b_alpha_o(0.0, &a) - a.beta_ao).abs() < 1e-12);
        assert!(grad_b_alpha_o(od - e, &a).abs() < 1e-6 && grad_b_alpha_o(od + e, &a) == 0.0);
        assert!((grad_b_alpha_o(-e, &a) - a.g_alpha_o()).abs() < 1e-6);
        assert!((grad_b_alpha_o(e, &a) + a.g_alpha_o()).abs() < 1e-6);
    }

    #[test]
    fn table_4_1_passes_4_10_only_with_the_printed_xi_alpha() {
        let c = table_4_1();
        let r = ConditionReport::evaluate(&c.tracking, &c.following, &c.avoidance);
        assert!(r.k_rho.holds(), "{:?}", r.k_rho);
        assert!((r.k_rho.bound - (35f64.to_radians().cos() - 0.5) / 40.0).abs() < 1e-12);
        assert!(r.xi_alpha_printed < 0.0 && r.xi_alpha_corrected > 0.0);
        assert!(r.k_alpha_printed.holds(), "{:?}", r.k_alpha_printed);
        assert!(!r.k_alpha_corrected.holds(), "{:?}", r.k_alpha_corrected);
        // docs/algorithms.md §4: 0.7 > 0.436.
        assert!((r.k_alpha_corrected.bound - 0.436).abs() < 5e-4);
        assert!(r.sets_inside);
        assert!(r.v_follow.holds() && r.omega_follow.holds());
        // k_αo = 1 > ω̄_f/G_αo ≈ 0.36.
        assert!(!r.k_alpha_o.holds());
        assert!((r.k_alpha_o.bound - 0.36).abs() < 5e-3);
        let w = r.warnings();
        assert_eq!(w.len(), 2, "{w:#?}");
        assert!(w[0].contains("only the printed"), "{}", w[0]);
        assert!(w[1].contains("k_αo"), "{}", w[1]);
    }

    #[test]
    fn table_4_2_passes_4_10_with_both_xi_alpha() {
        let c = table_4_2();
        let r = ConditionReport::evaluate(&c.tracking, &c.following, &c.avoidance);
        assert!(r.k_rho.holds(), "{:?}", r.k_rho);
        assert!(r.k_alpha_printed.holds() && r.k_alpha_corrected.holds());
        // docs/algorithms.md §4: 0.39 ≤ 0.397.
        assert!((r.k_alpha_corrected.bound - 0.397).abs() < 5e-4);
        assert!(r.sets_inside && r.v_follow.holds() && r.omega_follow.holds());
        assert!(r.k_alpha_o.holds());
        assert!(r.warnings().is_empty(), "{:#?}", r.warnings());
    }

    /// Theorem 4.1's sets, from the Lyapunov bound V̇ ≤ −k ∇B² + k_p δ: the set is
    /// where k ∇B² ≤ k_p δ. Found here by bisection on ∇B itself (not the closed form).
    #[test]
    fn theorem_4_1_sets_follow_from_the_lyapunov_bound() {
        let t = table_4_1().tracking;
        let edge = |b: &Barrier, k: f64, delta: f64, toward: f64| {
            let inside = |x: f64| k * b.gradient(x).powi(2) <= K_P * delta;
            let (mut lo, mut hi) = (b.desired, toward);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                if inside(mid) { lo = mid } else { hi = mid }
            }
            lo
        };
        let rho = t.rho.convergence_set(t.law.k_rho, t.law.delta_rho);
        let alpha = t.alpha.convergence_set(t.law.k_alpha, t.law.delta_alpha);
        assert!((rho.0 - edge(&t.rho, t.law.k_rho, t.law.delta_rho, t.rho.min)).abs() < 1e-9);
        assert!((rho.1 - edge(&t.rho, t.law.k_rho, t.law.delta_rho, t.rho.max)).abs() < 1e-9);
        assert!(
            (alpha.1 - edge(&t.alpha, t.law.k_alpha, t.law.delta_alpha, t.alpha.max)).abs() < 1e-9
        );
        assert!((alpha.0 + alpha.1).abs() < 1e-12);
        // What docs/algorithms.md §4 quotes: (ρ_d − 0.025, ρ_d + 0.224) m, ±2.1°.
        assert!((rho.0 - (1.5 - 0.025)).abs() < 5e-4, "{rho:?}");
        assert!((rho.1 - (1.5 + 0.224)).abs() < 5e-4, "{rho:?}");
        assert!((alpha.1.to_degrees() - 2.1).abs() < 0.05, "{alpha:?}");
    }

    fn vel(v_mps: f64, omega_radps: f64) -> BodyVelocity {
        BodyVelocity { v_mps, omega_radps }
    }

    /// The leader drives at `leader_velocity`; the follower sees it exactly.
    fn chase(
        lf: &mut LeaderFollower,
        leader: &mut Pose2,
        follower: &mut Pose2,
        seconds: f64,
        leader_velocity: BodyVelocity,
        visible: impl Fn(f64) -> bool,
        t0: f64,
    ) -> Vec<(f64, Step, Pose2, Pose2)> {
        let mut out = Vec::new();
        for k in 0..(seconds / TS) as usize {
            let t = t0 + k as f64 * TS;
            let rel = follower.between(leader);
            let detection = visible(t).then(|| (rel.x.hypot(rel.y), rel.y.atan2(rel.x)));
            let step = lf.step(&Input {
                t_ns: (t / TS).round() as u64 * TS_NS,
                odom: *follower,
                detection,
                obstacle: None,
                dt_s: TS,
            });
            *follower = unicycle_step(follower, step.velocity, TS);
            *leader = unicycle_step(leader, leader_velocity, TS);
            out.push((t, step, *leader, *follower));
        }
        out
    }

    #[test]
    fn tracking_converges_into_the_theorem_4_1_sets_within_the_bounds() {
        let c = table_4_1();
        let mut lf = LeaderFollower::new(c);
        let (mut l, mut f) = (Pose2::new(2.5, 0.6, 0.0), Pose2::IDENTITY);
        let run = chase(
            &mut lf,
            &mut l,
            &mut f,
            60.0,
            vel(0.45, 0.02),
            |_| true,
            0.0,
        );
        let rho_set = c
            .tracking
            .rho
            .convergence_set(c.tracking.law.k_rho, c.tracking.law.delta_rho);
        let alpha_set = c
            .tracking
            .alpha
            .convergence_set(c.tracking.law.k_alpha, c.tracking.law.delta_alpha);
        for (t, s, _, _) in &run {
            assert!(s.velocity.v_mps.abs() <= 1.0 && s.velocity.omega_radps.abs() <= 2.5);
            if *t > 30.0 {
                let (rho, alpha) = s.rho_alpha.unwrap();
                assert!(rho > rho_set.0 && rho < rho_set.1, "ρ = {rho} at {t}");
                assert!(
                    alpha > alpha_set.0 && alpha < alpha_set.1,
                    "α = {alpha} at {t}"
                );
            }
        }
        assert!(run.iter().all(|(_, s, _, _)| s.phase == Phase::Tracking));
    }

    #[test]
    fn algorithm_4_2_returns_holds_searches_and_gives_up() {
        let c = table_4_1();
        let mut lf = LeaderFollower::new(c);
        assert_eq!(lf.phase(), Phase::Waiting);
        let (mut l, mut f) = (Pose2::new(1.5, 0.0, 0.0), Pose2::IDENTITY);
        // Seen for 2 s, standing still: tracking.
        let run = chase(&mut lf, &mut l, &mut f, 2.0, vel(0.0, 0.0), |_| true, 0.0);
        assert_eq!(run.last().unwrap().1.phase, Phase::Tracking);
        let last_seen = l;
        // The leader drives off out of sight (blind camera from t = 2 s).
        let run = chase(&mut lf, &mut l, &mut f, 40.0, vel(0.5, 0.0), |_| false, 2.0);
        let phase_at = |t: f64| run.iter().find(|(s, ..)| *s >= t).unwrap().1.phase;
        // Within loss_after_s it keeps tracking the carried position; then it returns.
        assert_eq!(phase_at(2.1), Phase::Tracking);
        assert_eq!(phase_at(2.5), Phase::Returning);
        let first = |p: Phase| {
            run.iter()
                .find(|(_, s, ..)| s.phase == p)
                .map(|(t, s, _, f)| (*t, *s, *f))
        };
        let (t_hold, _, at_goal) = first(Phase::Holding).unwrap();
        // It got to the last seen position (straight path, v_follow = 0.3 m/s).
        let miss = (at_goal.x - last_seen.x).hypot(at_goal.y - last_seen.y);
        assert!(miss < 0.3, "held {miss} m from the last seen position");
        let (t_search, s, _) = first(Phase::Searching).unwrap();
        assert!((t_search - t_hold - c.search.hold_s).abs() < 2.0 * TS);
        assert!(s.velocity.v_mps == 0.0 && (s.velocity.omega_radps - 0.5).abs() < 1e-12);
        let (t_lost, s, _) = first(Phase::Lost).unwrap();
        // Lost search_timeout_s after the loss (at 2 + loss_after_s).
        assert!(
            (t_lost - (2.0 + 0.3 + 20.0)).abs() < 2.0 * TS,
            "lost at {t_lost}"
        );
        assert_eq!(s.velocity, BodyVelocity::default());
        assert!(
            run.iter()
                .skip_while(|(t, ..)| *t < t_lost)
                .all(|(_, s, ..)| s.phase == Phase::Lost)
        );
        // Re-detection resumes tracking, from any state.
        let run = chase(&mut lf, &mut l, &mut f, 0.1, vel(0.0, 0.0), |_| true, 42.0);
        assert_eq!(run[0].1.phase, Phase::Tracking);
    }

    #[test]
    fn re_detection_while_returning_resumes_tracking() {
        let mut lf = LeaderFollower::new(table_4_1());
        let (mut l, mut f) = (Pose2::new(1.5, 0.0, 0.0), Pose2::IDENTITY);
        chase(&mut lf, &mut l, &mut f, 1.0, vel(0.3, 0.0), |_| true, 0.0);
        let run = chase(
            &mut lf,
            &mut l,
            &mut f,
            4.0,
            vel(0.3, 0.0),
            |t| !(1.0..3.0).contains(&t),
            1.0,
        );
        let phases: Vec<Phase> = run.iter().map(|(_, s, ..)| s.phase).collect();
        assert!(phases.contains(&Phase::Returning));
        assert_eq!(*phases.last().unwrap(), Phase::Tracking);
    }

    #[test]
    fn never_seen_waits_then_searches_in_place() {
        let mut lf = LeaderFollower::new(table_4_1());
        let (mut l, mut f) = (Pose2::new(-5.0, 0.0, 0.0), Pose2::IDENTITY);
        let run = chase(&mut lf, &mut l, &mut f, 1.0, vel(0.0, 0.0), |_| false, 0.0);
        assert_eq!(run[0].1.phase, Phase::Waiting);
        assert_eq!(run[0].1.velocity, BodyVelocity::default());
        let last = run.last().unwrap().1;
        assert_eq!(last.phase, Phase::Searching);
        assert_eq!(last.velocity.v_mps, 0.0);
    }

    #[test]
    fn algorithm_4_1_stays_on_top_of_tracking() {
        let c = table_4_1();
        let mut lf = LeaderFollower::new(c);
        let mut at = |obstacle: ObstaclePoint| {
            lf.step(&Input {
                t_ns: 0,
                odom: Pose2::IDENTITY,
                detection: Some((2.0, 0.0)),
                obstacle: Some(&obstacle),
                dt_s: TS,
            })
        };
        // R_SF: an obstacle 0.4 m ahead, a little left: stop and turn right.
        let s = at(ObstaclePoint::from_position([0.4, 0.05]));
        assert_eq!(
            (s.phase, s.region),
            (Phase::Tracking, ObstacleRegion::SafeFront)
        );
        assert!(
            s.velocity.v_mps == 0.0 && s.velocity.omega_radps < 0.0,
            "{s:?}"
        );
        assert!(s.velocity.omega_radps >= -2.5);
        // R_TF: 0.7 m ahead on the right: keep v_f,t, turn left on top of ω_f,t.
        let s = at(ObstaclePoint::from_position([0.6, -0.36]));
        assert_eq!(s.region, ObstacleRegion::TrackFront);
        let track = tracking_law(2.0, 0.0, &c.tracking);
        assert_eq!(s.velocity.v_mps, track.v_mps);
        assert!(s.velocity.omega_radps > track.omega_radps);
        // R_SB: 0.4 m behind: drive away at v_avoid.
        let s = at(ObstaclePoint::from_position([-0.4, 0.0]));
        assert_eq!(s.region, ObstacleRegion::SafeBack);
        assert_eq!(s.velocity, vel(0.3, 0.0));
    }

    #[test]
    fn tracking_stays_inside_the_bounds_when_4_10_is_broken() {
        // Table 4.1's k_α can ask for |ω_f,t| > ω̄_f (docs/algorithms.md §4): saturated.
        let c = table_4_1();
        // At ρ_max and α_max: v = +v̄_f and every term of ω_f,t has the same sign.
        let raw = tracking_law(3.0, 35f64.to_radians(), &c.tracking);
        assert!(raw.omega_radps.abs() > 2.5, "{raw:?}");
        let mut lf = LeaderFollower::new(c);
        let s = lf.step(&Input {
            t_ns: 0,
            odom: Pose2::IDENTITY,
            detection: Some((3.0, 35f64.to_radians())),
            obstacle: None,
            dt_s: TS,
        });
        assert!(s.velocity.omega_radps.abs() <= 2.5 && s.velocity.v_mps.abs() <= 1.0);
        // A bearing near ±90° does not divide by 0.
        let v = tracking_law(3.0, PI / 2.0, &c.tracking);
        assert!(v.v_mps.is_finite() && v.omega_radps.is_finite());
    }
}
