//! The robot model of docs/algorithms.md §1 (eqs. 3.1, 4.1, 5.1, 5.2, Lemma 5.3).
//!
//! Unicycle kinematics ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω driven by a differential drive
//! `[v, ω]ᵀ = B (u_w + w)`. One step function, [`diff_drive_step`] = f(x, u_w, w), serves
//! the simulator, the particle filter, the trajectory reconstructor and odometry.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::geometry::{Pose2, wrap_angle};

/// Wheel rim speeds `u_w = [v_left, v_right]` (m/s, positive = forward).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("echelon/WheelSpeeds/v1")]
pub struct WheelSpeeds {
    pub left_mps: f64,
    pub right_mps: f64,
}

impl core::ops::Add for WheelSpeeds {
    type Output = WheelSpeeds;
    /// Component-wise sum, e.g. `u_w + w` (command plus wheel noise) in eq. (5.1).
    fn add(self, rhs: WheelSpeeds) -> WheelSpeeds {
        WheelSpeeds {
            left_mps: self.left_mps + rhs.left_mps,
            right_mps: self.right_mps + rhs.right_mps,
        }
    }
}

/// Body velocity `[v, ω]` of the unicycle: forward speed (m/s) and yaw rate (rad/s,
/// positive = counter-clockwise, i.e. turning left).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("echelon/BodyVelocity/v1")]
pub struct BodyVelocity {
    pub v_mps: f64,
    pub omega_radps: f64,
}

const _: () = assert!(size_of::<WheelSpeeds>() == 16);
const _: () = assert!(size_of::<BodyVelocity>() == 16);

/// Invalid robot-model parameters.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("track (axle length) must be finite and > 0 m, got {0}")]
    InvalidTrack(f64),
    #[error(
        "velocity limits need finite v_min ≤ 0 ≤ v_max and omega_max ≥ 0, got v ∈ [{v_min_mps}, {v_max_mps}] m/s, |ω| ≤ {omega_max_radps} rad/s"
    )]
    InvalidLimits {
        v_min_mps: f64,
        v_max_mps: f64,
        omega_max_radps: f64,
    },
}

/// A differential drive with axle length d = `track_m` (wheel centre to wheel centre).
/// Deserialising validates like [`DiffDrive::new`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, try_from = "DiffDriveUnchecked")]
pub struct DiffDrive {
    pub track_m: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DiffDriveUnchecked {
    track_m: f64,
}

impl TryFrom<DiffDriveUnchecked> for DiffDrive {
    type Error = ModelError;
    fn try_from(u: DiffDriveUnchecked) -> Result<Self, ModelError> {
        Self::new(u.track_m)
    }
}

impl DiffDrive {
    /// Checks that the track is finite and positive (B divides by it).
    pub fn new(track_m: f64) -> Result<Self, ModelError> {
        if track_m.is_finite() && track_m > 0.0 {
            Ok(Self { track_m })
        } else {
            Err(ModelError::InvalidTrack(track_m))
        }
    }

    /// `[v, ω]ᵀ = B u_w`, `B = [[1/2, 1/2], [−1/d, 1/d]]` (eq. 5.1).
    #[inline]
    pub fn body_from_wheels(&self, w: WheelSpeeds) -> BodyVelocity {
        BodyVelocity {
            v_mps: 0.5 * (w.left_mps + w.right_mps),
            omega_radps: (w.right_mps - w.left_mps) / self.track_m,
        }
    }

    /// `u_w = B⁻¹ [v, ω]ᵀ`: v_left = v − ωd/2, v_right = v + ωd/2 (docs/algorithms.md §1).
    #[inline]
    pub fn wheels_from_body(&self, b: BodyVelocity) -> WheelSpeeds {
        let half = 0.5 * b.omega_radps * self.track_m;
        WheelSpeeds {
            left_mps: b.v_mps - half,
            right_mps: b.v_mps + half,
        }
    }
}

/// Input limits of eq. (5.2): `v_min ≤ v ≤ v_max` (v_min < 0 allows reversing),
/// `|ω| ≤ ω_max`. Deserialising validates like [`VelocityLimits::new`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, try_from = "VelocityLimitsUnchecked")]
pub struct VelocityLimits {
    pub v_min_mps: f64,
    pub v_max_mps: f64,
    pub omega_max_radps: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct VelocityLimitsUnchecked {
    v_min_mps: f64,
    v_max_mps: f64,
    omega_max_radps: f64,
}

impl TryFrom<VelocityLimitsUnchecked> for VelocityLimits {
    type Error = ModelError;
    fn try_from(u: VelocityLimitsUnchecked) -> Result<Self, ModelError> {
        Self::new(u.v_min_mps, u.v_max_mps, u.omega_max_radps)
    }
}

impl VelocityLimits {
    /// Checks `v_min ≤ 0 ≤ v_max` and `ω_max ≥ 0`, all finite, so that a stop (0, 0) is
    /// always admissible and [`VelocityLimits::saturate`] is well defined.
    pub fn new(v_min_mps: f64, v_max_mps: f64, omega_max_radps: f64) -> Result<Self, ModelError> {
        let ok = v_min_mps.is_finite()
            && v_max_mps.is_finite()
            && omega_max_radps.is_finite()
            && v_min_mps <= 0.0
            && v_max_mps >= 0.0
            && omega_max_radps >= 0.0;
        if ok {
            Ok(Self {
                v_min_mps,
                v_max_mps,
                omega_max_radps,
            })
        } else {
            Err(ModelError::InvalidLimits {
                v_min_mps,
                v_max_mps,
                omega_max_radps,
            })
        }
    }

    /// Clamps each component to its limit (`sat` of docs/algorithms.md §0, per component: the
    /// heading of the command is not preserved, as in the thesis). A NaN component
    /// becomes 0 (stop) before clamping, so a broken controller output cannot pass
    /// through; ±∞ saturate like any large value.
    #[inline]
    pub fn saturate(&self, u: BodyVelocity) -> BodyVelocity {
        BodyVelocity {
            v_mps: clamp_nan_to_zero(u.v_mps, self.v_min_mps, self.v_max_mps),
            omega_radps: clamp_nan_to_zero(
                u.omega_radps,
                -self.omega_max_radps,
                self.omega_max_radps,
            ),
        }
    }

    /// True if `u` satisfies eq. (5.2).
    #[inline]
    pub fn contains(&self, u: BodyVelocity) -> bool {
        u.v_mps >= self.v_min_mps
            && u.v_mps <= self.v_max_mps
            && u.omega_radps.abs() <= self.omega_max_radps
    }
}

#[inline]
fn clamp_nan_to_zero(x: f64, lo: f64, hi: f64) -> f64 {
    // f64::clamp panics when lo > hi; max/min never do.
    let x = if x.is_nan() { 0.0 } else { x };
    x.max(lo).min(hi)
}

/// Below this |u| = |ω Ts / 2| [`sinc`] uses its Taylor series. At 1e-3 the dropped
/// term u⁶/5040 is ~2e-22 and sin(u)/u is still accurate to an ulp, so the two branches
/// agree to rounding at the switch.
pub(crate) const SINC_SERIES_BELOW: f64 = 1e-3;

/// sin(u)/u by its definition (0/0 at u = 0: only for |u| ≥ [`SINC_SERIES_BELOW`]).
#[inline]
pub(crate) fn sinc_exact(u: f64) -> f64 {
    u.sin() / u
}

/// The Taylor series 1 − u²/6 + u⁴/120 of sin(u)/u.
#[inline]
pub(crate) fn sinc_series(u: f64) -> f64 {
    let u2 = u * u;
    1.0 - u2 / 6.0 * (1.0 - u2 / 20.0)
}

#[inline]
pub(crate) fn sinc(u: f64) -> f64 {
    if u.abs() < SINC_SERIES_BELOW {
        sinc_series(u)
    } else {
        sinc_exact(u)
    }
}

/// One step of the unicycle with `vel` held over `[t_{k−1}, t_k)`, `Ts = ts_s`: the
/// exact discretisation of Lemma 5.3, eq. (5.8), with the Δy typo fixed as in
/// docs/algorithms.md §1:
///
/// - θ_k = θ_{k−1} + Ts ω
/// - ω ≠ 0: Δx = (v/ω)(sin θ_k − sin θ_{k−1}), Δy = (v/ω)(cos θ_{k−1} − cos θ_k)
/// - ω = 0: Δx = Ts v cos θ_{k−1}, Δy = Ts v sin θ_{k−1}
///
/// Computed in the equivalent sum-to-product form
/// `[Δx, Δy] = Ts v · sinc(ωTs/2) · [cos, sin](θ_{k−1} + ωTs/2)`: the same expression
/// without the 0/0 at ω = 0 and without the cancellation in sin θ_k − sin θ_{k−1} at
/// small ω. sinc switches to its series below |ωTs| = 2·10⁻³ (continuous with the exact
/// form to rounding) and equals 1 at ω = 0, which is the ω = 0 branch. The returned
/// heading is wrapped to (−π, π].
#[inline]
pub fn unicycle_step(pose: &Pose2, vel: BodyVelocity, ts_s: f64) -> Pose2 {
    // Lemma 5.3, eq. (5.8) (Δy typo fixed, docs/algorithms.md §1 Note), sum-to-product form.
    let half = 0.5 * vel.omega_radps * ts_s;
    let chord = vel.v_mps * ts_s * sinc(half);
    let (s, c) = (pose.theta + half).sin_cos();
    Pose2 {
        x: pose.x + chord * c,
        y: pose.y + chord * s,
        theta: wrap_angle(pose.theta + vel.omega_radps * ts_s),
    }
}

/// f(x, u_w, w) of docs/algorithms.md §1 / eq. (5.1): the wheel noise `noise` is added to the
/// wheel speeds *before* B, then the pose is stepped by [`unicycle_step`]. No
/// saturation here: this is the plant, limits belong to whoever issues commands.
#[inline]
pub fn diff_drive_step(
    pose: &Pose2,
    drive: &DiffDrive,
    wheels: WheelSpeeds,
    noise: WheelSpeeds,
    ts_s: f64,
) -> Pose2 {
    unicycle_step(pose, drive.body_from_wheels(wheels + noise), ts_s)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::geometry::angle_diff;
    use core::f64::consts::{PI, TAU};
    use proptest::prelude::*;

    fn assert_pose_close(a: &Pose2, b: &Pose2, tol: f64) {
        assert!(
            (a.x - b.x).abs() <= tol
                && (a.y - b.y).abs() <= tol
                && angle_diff(a.theta, b.theta).abs() <= tol,
            "{a:?} != {b:?} (tol {tol})"
        );
    }

    /// Lemma 5.3 exactly as printed in docs/algorithms.md §1 (typo fixed), for comparison.
    fn lemma_5_3_literal(p: &Pose2, v: f64, w: f64, ts: f64) -> Pose2 {
        let th1 = p.theta + ts * w;
        let (dx, dy) = if w == 0.0 {
            (ts * v * p.theta.cos(), ts * v * p.theta.sin())
        } else {
            (
                (v / w) * (th1.sin() - p.theta.sin()),
                (v / w) * (p.theta.cos() - th1.cos()),
            )
        };
        Pose2 {
            x: p.x + dx,
            y: p.y + dy,
            theta: wrap_angle(th1),
        }
    }

    /// Reference solution: RK4 on the unicycle ODE, `n` substeps.
    fn rk4(p: &Pose2, v: f64, w: f64, ts: f64, n: usize) -> Pose2 {
        let f = |s: [f64; 3]| [v * s[2].cos(), v * s[2].sin(), w];
        let h = ts / n as f64;
        // Integrate the displacement from 0, so that rounding does not scale with |p|.
        let mut s = [0.0, 0.0, p.theta];
        for _ in 0..n {
            let add = |a: [f64; 3], b: [f64; 3], k: f64| {
                [a[0] + k * b[0], a[1] + k * b[1], a[2] + k * b[2]]
            };
            let k1 = f(s);
            let k2 = f(add(s, k1, h / 2.0));
            let k3 = f(add(s, k2, h / 2.0));
            let k4 = f(add(s, k3, h));
            for i in 0..3 {
                s[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        Pose2::new(p.x + s[0], p.y + s[1], s[2])
    }

    fn pose() -> impl Strategy<Value = Pose2> {
        (-50.0..50.0f64, -50.0..50.0f64, -PI..PI).prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    #[test]
    fn model_parameters_are_validated() {
        assert!(DiffDrive::new(0.4).is_ok());
        assert_eq!(DiffDrive::new(0.0), Err(ModelError::InvalidTrack(0.0)));
        assert!(DiffDrive::new(-0.4).is_err());
        assert!(DiffDrive::new(f64::NAN).is_err());
        assert!(VelocityLimits::new(-0.2, 1.0, 2.5).is_ok());
        assert!(VelocityLimits::new(0.1, 1.0, 2.5).is_err());
        assert!(VelocityLimits::new(-0.2, -0.1, 2.5).is_err());
        assert!(VelocityLimits::new(-0.2, 1.0, -1.0).is_err());
        assert!(VelocityLimits::new(-0.2, f64::INFINITY, 1.0).is_err());
        // Deserialising checks the same conditions and rejects unknown keys.
        let d: DiffDrive = serde_json::from_str(r#"{"track_m": 0.4}"#).unwrap();
        assert_eq!(d.track_m, 0.4);
        let e = serde_json::from_str::<DiffDrive>(r#"{"track_m": -1.0}"#).unwrap_err();
        assert!(e.to_string().contains("track"), "{e}");
        assert!(serde_json::from_str::<DiffDrive>(r#"{"track_m": 0.4, "x": 1}"#).is_err());
        let l: VelocityLimits = serde_json::from_str(
            r#"{"v_min_mps": -0.2, "v_max_mps": 1.0, "omega_max_radps": 2.5}"#,
        )
        .unwrap();
        assert_eq!(l, VelocityLimits::new(-0.2, 1.0, 2.5).unwrap());
        assert!(
            serde_json::from_str::<VelocityLimits>(
                r#"{"v_min_mps": 0.5, "v_max_mps": 1.0, "omega_max_radps": 2.5}"#
            )
            .is_err()
        );
    }

    #[test]
    fn b_matrix_matches_its_definition() {
        // B = [[1/2, 1/2], [−1/d, 1/d]] applied to (1, 3) with d = 0.5: v = 2, ω = 4.
        let d = DiffDrive::new(0.5).unwrap();
        let b = d.body_from_wheels(WheelSpeeds {
            left_mps: 1.0,
            right_mps: 3.0,
        });
        assert_eq!(
            b,
            BodyVelocity {
                v_mps: 2.0,
                omega_radps: 4.0
            }
        );
        // Turning left (ω > 0) means the right wheel is faster.
        let w = d.wheels_from_body(BodyVelocity {
            v_mps: 0.0,
            omega_radps: 1.0,
        });
        assert!(w.right_mps > 0.0 && w.left_mps < 0.0);
    }

    #[test]
    fn saturate_clamps_and_stops_on_nan() {
        let l = VelocityLimits::new(-0.2, 1.0, 2.5).unwrap();
        let s = l.saturate(BodyVelocity {
            v_mps: 3.0,
            omega_radps: -9.0,
        });
        assert_eq!(
            s,
            BodyVelocity {
                v_mps: 1.0,
                omega_radps: -2.5
            }
        );
        let s = l.saturate(BodyVelocity {
            v_mps: -3.0,
            omega_radps: f64::INFINITY,
        });
        assert_eq!(
            s,
            BodyVelocity {
                v_mps: -0.2,
                omega_radps: 2.5
            }
        );
        let s = l.saturate(BodyVelocity {
            v_mps: f64::NAN,
            omega_radps: f64::NAN,
        });
        assert_eq!(s, BodyVelocity::default());
    }

    #[test]
    fn straight_line_at_zero_omega() {
        let p = Pose2::new(1.0, -2.0, 0.3);
        let q = unicycle_step(
            &p,
            BodyVelocity {
                v_mps: 0.5,
                omega_radps: 0.0,
            },
            2.0,
        );
        assert_eq!(q.theta, p.theta);
        assert!((q.x - (1.0 + 0.3f64.cos())).abs() < 1e-15);
        assert!((q.y - (-2.0 + 0.3f64.sin())).abs() < 1e-15);
        // −0.0 too.
        let q2 = unicycle_step(
            &p,
            BodyVelocity {
                v_mps: 0.5,
                omega_radps: -0.0,
            },
            2.0,
        );
        assert_eq!(q, q2);
    }

    #[test]
    fn left_turn_moves_left_the_typo_would_not() {
        // From the origin facing +x, v, ω > 0: Δy = (v/ω)(1 − cos ωTs) > 0. The printed
        // typo (cos θ_{k−1} − cos θ_{k−1}) would give Δy = 0.
        let v = 1.0;
        let w = 1.0;
        let ts = 0.5;
        let q = unicycle_step(
            &Pose2::IDENTITY,
            BodyVelocity {
                v_mps: v,
                omega_radps: w,
            },
            ts,
        );
        let want = (v / w) * (1.0 - (w * ts).cos());
        assert!(want > 0.1);
        assert!((q.y - want).abs() < 1e-15, "{q:?}");
        assert!((q.x - (v / w) * (w * ts).sin()).abs() < 1e-15);
    }

    #[test]
    fn full_circle_returns_to_start() {
        let p = Pose2::new(3.0, 4.0, 1.0);
        let v = BodyVelocity {
            v_mps: 0.7,
            omega_radps: 0.5,
        };
        // One step of exactly 2π.
        let q = unicycle_step(&p, v, TAU / v.omega_radps);
        assert_pose_close(&q, &p, 1e-12);
        // 300 steps adding up to 2π; a quarter of the way round we are off the start.
        let n = 300;
        let ts = TAU / v.omega_radps / n as f64;
        let mut q = p;
        for k in 0..n {
            q = unicycle_step(&q, v, ts);
            assert!((-PI..=PI).contains(&q.theta) && q.theta != -PI);
            if k + 1 == n / 4 {
                let r = v.v_mps / v.omega_radps;
                let dist = (q.x - p.x).hypot(q.y - p.y);
                assert!((dist - r * 2f64.sqrt()).abs() < 1e-2, "{dist}");
            }
        }
        assert_pose_close(&q, &p, 1e-10);
    }

    #[test]
    fn sinc_branches_agree_at_the_switch() {
        for &u in &[
            SINC_SERIES_BELOW,
            SINC_SERIES_BELOW * (1.0 - 1e-12),
            SINC_SERIES_BELOW * (1.0 + 1e-12),
            SINC_SERIES_BELOW * 0.5,
            SINC_SERIES_BELOW * 2.0,
            -SINC_SERIES_BELOW,
        ] {
            let e = sinc_exact(u);
            let s = sinc_series(u);
            assert!((e - s).abs() <= 2.0 * f64::EPSILON, "u = {u}: {e} vs {s}");
        }
        assert_eq!(sinc(0.0), 1.0);
        // The series is not used far from 0: it would be wrong there.
        assert!((sinc(1.0) - 1f64.sin()).abs() < 1e-16);
        assert!((sinc_series(1.0) - 1f64.sin()).abs() > 1e-5);
    }

    proptest! {
        #[test]
        fn b_times_b_inverse_is_identity(
            track in 0.05..2.0f64,
            v in -5.0..5.0f64,
            w in -10.0..10.0f64,
            l in -5.0..5.0f64,
            r in -5.0..5.0f64,
        ) {
            let d = DiffDrive::new(track).unwrap();
            let b = d.body_from_wheels(d.wheels_from_body(BodyVelocity { v_mps: v, omega_radps: w }));
            prop_assert!((b.v_mps - v).abs() < 1e-12 && (b.omega_radps - w).abs() < 1e-11);
            let u = d.wheels_from_body(d.body_from_wheels(WheelSpeeds { left_mps: l, right_mps: r }));
            prop_assert!((u.left_mps - l).abs() < 1e-12 && (u.right_mps - r).abs() < 1e-12);
        }

        #[test]
        fn saturate_is_within_limits_and_idempotent(
            vmin in -2.0..0.0f64, vmax in 0.0..2.0f64, wmax in 0.0..5.0f64,
            v in -10.0..10.0f64, w in -10.0..10.0f64,
        ) {
            let l = VelocityLimits::new(vmin, vmax, wmax).unwrap();
            let u = BodyVelocity { v_mps: v, omega_radps: w };
            let s = l.saturate(u);
            prop_assert!(l.contains(s));
            prop_assert_eq!(l.saturate(s), s);
            if l.contains(u) {
                prop_assert_eq!(s, u);
            }
        }

        #[test]
        fn unicycle_matches_fine_integration(
            p in pose(),
            v in -2.0..2.0f64,
            w in -3.0..3.0f64,
            ts in 0.001..1.0f64,
        ) {
            let exact = unicycle_step(&p, BodyVelocity { v_mps: v, omega_radps: w }, ts);
            let num = rk4(&p, v, w, ts, 10_000);
            assert_pose_close(&exact, &num, 1e-10);
        }

        #[test]
        fn unicycle_matches_lemma_5_3_as_printed(
            p in pose(),
            v in -2.0..2.0f64,
            w in prop_oneof![-3.0..-0.01f64, 0.01..3.0f64],
            ts in 0.01..1.0f64,
        ) {
            // Away from ω = 0 the literal form is well conditioned.
            let a = unicycle_step(&p, BodyVelocity { v_mps: v, omega_radps: w }, ts);
            let b = lemma_5_3_literal(&p, v, w, ts);
            assert_pose_close(&a, &b, 1e-12);
        }

        #[test]
        fn unicycle_is_continuous_across_the_series_switch(
            p in pose(),
            v in -2.0..2.0f64,
            ts in 0.01..1.0f64,
            rel in 1e-9..1e-3f64,
            sign in prop_oneof![Just(-1.0f64), Just(1.0f64)],
        ) {
            // |ω Ts / 2| just below and just above the switch.
            let w_switch = sign * 2.0 * SINC_SERIES_BELOW / ts;
            let below = unicycle_step(&p, BodyVelocity { v_mps: v, omega_radps: w_switch * (1.0 - rel) }, ts);
            let above = unicycle_step(&p, BodyVelocity { v_mps: v, omega_radps: w_switch * (1.0 + rel) }, ts);
            // Heading differs by exactly Δω Ts; position by at most |v| Ts · Δω Ts / 2
            // (d/dω of the step), allow twice that plus rounding.
            let dw_ts = 2.0 * rel * w_switch.abs() * ts;
            prop_assert!(angle_diff(above.theta, below.theta).abs() <= dw_ts * (1.0 + 1e-6) + 1e-15);
            let pos_tol = v.abs() * ts * dw_ts + 1e-14;
            prop_assert!((below.x - above.x).abs() <= pos_tol && (below.y - above.y).abs() <= pos_tol,
                "{below:?} vs {above:?}");
            // Both sides agree with the literal Lemma 5.3 form, whose cancellation
            // costs ~ε·|v/ω| here.
            for (step, w) in [(below, w_switch * (1.0 - rel)), (above, w_switch * (1.0 + rel))] {
                let lit = lemma_5_3_literal(&p, v, w, ts);
                let tol = 1e-14 + 4.0 * f64::EPSILON * ((v / w).abs() + p.x.abs() + p.y.abs());
                assert_pose_close(&step, &lit, tol);
                // And with a fine integration.
                assert_pose_close(&step, &rk4(&p, v, w, ts, 1000), 1e-10);
            }
        }

        #[test]
        fn unicycle_at_zero_omega_is_the_straight_branch(p in pose(), v in -2.0..2.0f64, ts in 0.0..1.0f64) {
            let a = unicycle_step(&p, BodyVelocity { v_mps: v, omega_radps: 0.0 }, ts);
            assert_pose_close(&a, &lemma_5_3_literal(&p, v, 0.0, ts), 1e-14);
            prop_assert_eq!(a.theta, p.theta);
        }

        #[test]
        fn diff_drive_step_adds_noise_before_b(
            p in pose(),
            l in -1.0..1.0f64, r in -1.0..1.0f64,
            nl in -0.1..0.1f64, nr in -0.1..0.1f64,
            ts in 0.01..0.1f64,
        ) {
            let d = DiffDrive::new(0.4).unwrap();
            let u = WheelSpeeds { left_mps: l, right_mps: r };
            let n = WheelSpeeds { left_mps: nl, right_mps: nr };
            let got = diff_drive_step(&p, &d, u, n, ts);
            let want = unicycle_step(&p, d.body_from_wheels(WheelSpeeds { left_mps: l + nl, right_mps: r + nr }), ts);
            prop_assert_eq!(got, want);
            if nl != 0.0 || nr != 0.0 {
                let clean = diff_drive_step(&p, &d, u, WheelSpeeds::default(), ts);
                prop_assert!(clean != got);
            }
        }
    }
}
