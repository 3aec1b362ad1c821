//! The virtual leader of chapter 3 (thesis §3.1.1, §3.3.1): the formation reference
//! x_d = (x_d, y_d, θ_d), a unicycle (3.1) driven by a (v, ω) profile of time, which
//! every robot of the virtual structure turns into its own slot (docs/algorithms.md §3).
//!
//! Time is the tick count: the pose for step k is the start pose integrated over k
//! steps of Ts with the exact discretisation of Lemma 5.3, the inputs of step j
//! being the profile at t_j = j Ts held over [t_j, t_j+1). This is the same
//! discretisation the controllers use to predict x_d(t + Ts) for p̂̇_d (3.12), so that
//! forward difference is exact. A leader that starts late, or misses ticks,
//! catches up to the tick's step and publishes the same reference it would have.
//!
//! Pure: no IPC ([`node`] is the glue).
//!
//! # Ports
//!
//! Node kind `virtual_leader`, one per stack (docs/architecture.md §2):
//!
//! | | topic | type |
//! |---|---|---|
//! | in, trigger | `sim/clock` | [`Tick`](interfaces::msg::Tick) |
//! | out | `fleet/reference`, once per tick | [`FormationReference`](interfaces::msg::FormationReference) |

pub mod node;
pub mod params;

use interfaces::geometry::Pose2;
use interfaces::robot_model::{BodyVelocity, unicycle_step};

pub use params::{Params, ParamsError, Sinusoid};

/// v(t) and ω(t) of the virtual leader.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Profile {
    pub v_mps: Sinusoid,
    pub omega_radps: Sinusoid,
}

impl Profile {
    /// (v(t), ω(t)).
    pub fn at(&self, t_s: f64) -> BodyVelocity {
        BodyVelocity {
            v_mps: self.v_mps.at(t_s),
            omega_radps: self.omega_radps.at(t_s),
        }
    }
}

/// More steps than this between two ticks is not a late start but a clock that
/// is not ours (a stamp of a different run): refused rather than integrated.
pub const MAX_CATCH_UP_STEPS: u64 = 100_000_000;

/// The reference at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceState {
    pub step: u64,
    /// t = step · Ts (s).
    pub t_s: f64,
    /// x_d.
    pub pose: Pose2,
    /// (v, ω) of the profile at t, held over the next step.
    pub velocity: BodyVelocity,
}

/// Why a tick cannot be answered.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LeaderError {
    #[error("the tick has no period (period_ns = 0)")]
    NoPeriod,
    #[error("step {to} is {} steps after step {from}: refused", to - from)]
    TooFar { from: u64, to: u64 },
}

/// The virtual leader's state: the pose of its current step.
#[derive(Debug, Clone)]
pub struct VirtualLeader {
    profile: Profile,
    start: Pose2,
    step: u64,
    pose: Pose2,
}

impl VirtualLeader {
    pub fn new(profile: Profile, start: Pose2) -> Self {
        Self {
            profile,
            start,
            step: 0,
            pose: start,
        }
    }

    /// The reference at step `step` of period `ts_s`, integrating forward from the
    /// current step (or from the start if the clock went back, e.g. restarted).
    pub fn at_step(&mut self, step: u64, ts_s: f64) -> Result<ReferenceState, LeaderError> {
        if !(ts_s.is_finite() && ts_s > 0.0) {
            return Err(LeaderError::NoPeriod);
        }
        if step < self.step {
            self.step = 0;
            self.pose = self.start;
        }
        if step - self.step > MAX_CATCH_UP_STEPS {
            return Err(LeaderError::TooFar {
                from: self.step,
                to: step,
            });
        }
        while self.step < step {
            let u = self.profile.at(self.step as f64 * ts_s);
            self.pose = unicycle_step(&self.pose, u, ts_s);
            self.step += 1;
        }
        let t_s = step as f64 * ts_s;
        Ok(ReferenceState {
            step,
            t_s,
            pose: self.pose,
            velocity: self.profile.at(t_s),
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use core::f64::consts::FRAC_PI_2;

    fn table_3_1() -> VirtualLeader {
        let p = Params::default();
        VirtualLeader::new(p.profile(), p.start_pose())
    }

    #[test]
    fn table_3_1_profile_and_start() {
        let p = Params::default();
        let prof = p.profile();
        // v = 0.5 + 0.1 sin(0.1 t), ω = 0.01 cos(0.1 t).
        for t in [0.0, 3.0, 15.7, 42.0, 60.0] {
            let u = prof.at(t);
            assert!((u.v_mps - (0.5 + 0.1 * (0.1 * t).sin())).abs() < 1e-12);
            assert!((u.omega_radps - 0.01 * (0.1 * t).cos()).abs() < 1e-12);
        }
        assert_eq!(p.start_pose(), Pose2::new(0.0, 0.0, FRAC_PI_2));
    }

    #[test]
    fn the_pose_integrates_the_profile_and_matches_the_continuous_path() {
        let mut leader = table_3_1();
        let ts = 0.0333;
        let s0 = leader.at_step(0, ts).unwrap();
        assert_eq!(s0.pose, Pose2::new(0.0, 0.0, FRAC_PI_2));
        // θ(t) = π/2 + ∫ω = π/2 + 0.1 sin(0.1 t); distance = ∫v = 0.5t + 1 − cos(0.1t).
        let k = 1800; // 59.94 s
        let s = leader.at_step(k, ts).unwrap();
        let t = k as f64 * ts;
        let theta = FRAC_PI_2 + 0.1 * (0.1 * t).sin();
        // Held inputs: first order in Ts.
        assert!(
            (s.pose.theta - theta).abs() < 1e-3,
            "{} vs {theta}",
            s.pose.theta
        );
        // Euler-free check of the path length against a fine integration.
        let mut fine = Pose2::new(0.0, 0.0, FRAC_PI_2);
        let n = 20;
        for j in 0..k * n {
            let tj = j as f64 * ts / n as f64;
            fine = unicycle_step(&fine, Params::default().profile().at(tj), ts / n as f64);
        }
        assert!(
            (s.pose.x - fine.x).abs() < 0.05 && (s.pose.y - fine.y).abs() < 0.05,
            "{:?} vs {fine:?}",
            s.pose
        );
        // About 30 m ahead, drifted left (ω > 0 first): docs/algorithms.md §3 / worlds/ch3.toml.
        assert!((s.pose.y - 29.6).abs() < 0.5, "{:?}", s.pose);
    }

    #[test]
    fn a_late_start_catches_up_to_the_same_reference() {
        let ts = 0.0333;
        let mut stepwise = table_3_1();
        for k in 0..=300 {
            stepwise.at_step(k, ts).unwrap();
        }
        let a = stepwise.at_step(300, ts).unwrap();
        let b = table_3_1().at_step(300, ts).unwrap();
        assert_eq!(a, b);
        // The clock went back (a restarted simulator): start over, same answer.
        assert_eq!(
            stepwise.at_step(10, ts).unwrap(),
            table_3_1().at_step(10, ts).unwrap()
        );
        assert_eq!(stepwise.at_step(1, 0.0), Err(LeaderError::NoPeriod));
        assert!(matches!(
            table_3_1().at_step(MAX_CATCH_UP_STEPS + 1, ts),
            Err(LeaderError::TooFar { .. })
        ));
    }
}
