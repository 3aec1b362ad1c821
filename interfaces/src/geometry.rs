//! SE(2) geometry in the conventions of docs/algorithms.md §0.
//!
//! Frames: `{g}` global, `{i}` a robot's body frame (x forward, y left). A [`Pose2`]
//! `(x, y, θ)` is the pose of a frame in its parent frame; angles are radians and every
//! angle that leaves this module is wrapped to (−π, π] by [`wrap_angle`].
//!
//! Dependency-free on purpose: these few functions run in every estimator particle and
//! every simulator step, and need no matrix library.

use core::f64::consts::{PI, TAU};

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Wraps an angle to (−π, π] (docs/algorithms.md §0).
///
/// `+π` stays `+π` and `−π` maps to `+π`, so the result is unique for every direction.
/// Angles already in range are returned bit for bit, which makes the function exactly
/// idempotent. Non-finite input gives NaN.
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    // r ∈ [0, 2π] (rem_euclid may round up to exactly 2π for a tiny negative remainder).
    let r = a.rem_euclid(TAU);
    // For r ∈ (π, 2π] the subtraction is exact (Sterbenz), so the result is > −π.
    if r > PI { r - TAU } else { r }
}

/// `a − b` wrapped to (−π, π]: the signed rotation that takes direction `b` to `a`.
#[inline]
pub fn angle_diff(a: f64, b: f64) -> f64 {
    wrap_angle(a - b)
}

/// R(θ) of docs/algorithms.md §0: `[[cos θ, sin θ, 0], [−sin θ, cos θ, 0], [0, 0, 1]]`.
///
/// It *expresses* a `{g}` vector in a frame rotated by θ (the passive rotation; note the
/// sign), e.g. `ᶠx_l = R(θ_f)(x_l − x_f)` in eq. (5.19).
#[inline]
pub fn rotation(theta: f64) -> [[f64; 3]; 3] {
    let (s, c) = theta.sin_cos();
    [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// R'(θ), the 2×2 top-left block of [`rotation`]: `[[cos θ, sin θ], [−sin θ, cos θ]]`.
#[inline]
pub fn rotation2(theta: f64) -> [[f64; 2]; 2] {
    let (s, c) = theta.sin_cos();
    [[c, s], [-s, c]]
}

/// A planar pose `(x [m], y [m], θ [rad])` of a frame in its parent frame.
///
/// The fields are public for plain-data use (messages, serde); the operations below
/// always return `theta` wrapped to (−π, π]. [`Pose2::new`] wraps as well.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
#[type_name("echelon/Pose2/v1")]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

const _: () = assert!(size_of::<Pose2>() == 24);

impl Pose2 {
    /// The identity pose (the origin of the parent frame).
    pub const IDENTITY: Pose2 = Pose2 {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };

    /// A pose with `theta` wrapped to (−π, π].
    #[inline]
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Self {
            x,
            y,
            theta: wrap_angle(theta),
        }
    }

    /// The position `[x, y]`.
    #[inline]
    pub fn position(&self) -> [f64; 2] {
        [self.x, self.y]
    }

    /// True if all three components are finite.
    #[inline]
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }

    /// `self ⊕ other`: `other` is a pose in `self`'s frame; the result is the same pose
    /// in `self`'s parent frame (p = p_self + R'(θ_self)ᵀ p_other, θ = θ_self + θ_other).
    #[inline]
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let [x, y] = self.transform_point([other.x, other.y]);
        Pose2 {
            x,
            y,
            theta: wrap_angle(self.theta + other.theta),
        }
    }

    /// `self⁻¹`, so that `self ⊕ self⁻¹ = self⁻¹ ⊕ self = identity`.
    #[inline]
    pub fn inverse(&self) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: -(c * self.x + s * self.y),
            y: s * self.x - c * self.y,
            theta: wrap_angle(-self.theta),
        }
    }

    /// `self⁻¹ ⊕ other`: `other` expressed in `self`'s frame (both given in the same
    /// parent frame). This is `R(θ_self)(other − self)` with the heading difference
    /// wrapped, the form used in eqs. (5.19) and (5.20).
    #[inline]
    pub fn between(&self, other: &Pose2) -> Pose2 {
        let [x, y] = self.inverse_transform_point([other.x, other.y]);
        Pose2 {
            x,
            y,
            theta: angle_diff(other.theta, self.theta),
        }
    }

    /// Maps a point given in this pose's frame to the parent frame: `p + R'(θ)ᵀ q`.
    #[inline]
    pub fn transform_point(&self, q: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        [self.x + c * q[0] - s * q[1], self.y + s * q[0] + c * q[1]]
    }

    /// Maps a point given in the parent frame into this pose's frame: `R'(θ)(q − p)`.
    #[inline]
    pub fn inverse_transform_point(&self, q: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        let dx = q[0] - self.x;
        let dy = q[1] - self.y;
        [c * dx + s * dy, -s * dx + c * dy]
    }
}

/// Weighted circular mean of angles: `atan2(Σ wᵢ sin aᵢ, Σ wᵢ cos aᵢ)` (docs/algorithms.md §5,
/// step 5, the heading of the particle-filter estimate).
///
/// Takes any two iterables (slices via `.iter().copied()`), so it runs without
/// allocation. Weights are expected to be ≥ 0. Returns `None` when the input is empty,
/// the two inputs differ in length, or the resultant is too short for the mean to mean
/// anything (|Σ w e^{ia}| ≤ 1e-12 · Σ |w|, e.g. two opposite angles), or not finite.
pub fn circular_mean<A, W>(angles: A, weights: W) -> Option<f64>
where
    A: IntoIterator<Item = f64>,
    W: IntoIterator<Item = f64>,
{
    let mut angles = angles.into_iter();
    let mut weights = weights.into_iter();
    let (mut s, mut c, mut total) = (0.0_f64, 0.0_f64, 0.0_f64);
    loop {
        match (angles.next(), weights.next()) {
            (Some(a), Some(w)) => {
                let (sa, ca) = a.sin_cos();
                s += w * sa;
                c += w * ca;
                total += w.abs();
            }
            (None, None) => break,
            _ => return None, // lengths differ
        }
    }
    const MIN_RESULTANT: f64 = 1e-12;
    let resultant = s.hypot(c);
    if resultant.is_finite() && total.is_finite() && resultant > MIN_RESULTANT * total {
        Some(wrap_angle(s.atan2(c)))
    } else {
        None
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const EPS: f64 = 1e-9;

    fn assert_pose_close(a: &Pose2, b: &Pose2, tol: f64) {
        assert!(
            (a.x - b.x).abs() <= tol
                && (a.y - b.y).abs() <= tol
                && angle_diff(a.theta, b.theta).abs() <= tol,
            "{a:?} != {b:?} (tol {tol})"
        );
    }

    fn in_range(a: f64) -> bool {
        a > -PI && a <= PI
    }

    fn pose() -> impl Strategy<Value = Pose2> {
        (-100.0..100.0f64, -100.0..100.0f64, -10.0..10.0f64)
            .prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    fn mat_vec(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (o, row) in out.iter_mut().zip(r) {
            *o = row[0] * v[0] + row[1] * v[1] + row[2] * v[2];
        }
        out
    }

    #[test]
    fn wrap_angle_boundaries() {
        assert_eq!(wrap_angle(PI), PI);
        assert_eq!(wrap_angle(-PI), PI);
        assert_eq!(wrap_angle(3.0 * PI), PI);
        assert_eq!(wrap_angle(-3.0 * PI), PI);
        assert_eq!(wrap_angle(0.0), 0.0);
        assert!((wrap_angle(TAU + 0.5) - 0.5).abs() < 1e-15);
        assert!((wrap_angle(-TAU - 0.5) + 0.5).abs() < 1e-15);
        assert!((wrap_angle(PI + 0.1) - (-PI + 0.1)).abs() < 1e-15);
        assert!(wrap_angle(f64::NAN).is_nan());
        assert!(wrap_angle(f64::INFINITY).is_nan());
        // Just below −π: wraps to just below +π, never to −π.
        let below = -PI - 1e-15;
        assert!(in_range(wrap_angle(below)));
    }

    #[test]
    fn angle_diff_takes_the_short_way() {
        // From 170° to −170° is +20°, not −340°.
        let d = angle_diff(-170f64.to_radians(), 170f64.to_radians());
        assert!((d - 20f64.to_radians()).abs() < 1e-12, "{d}");
    }

    #[test]
    fn rotation_sign_convention() {
        // A {g} vector along heading θ is the x axis of the frame rotated by θ.
        let th = 0.7;
        let v = mat_vec(&rotation(th), [th.cos(), th.sin(), 0.3]);
        assert!((v[0] - 1.0).abs() < 1e-15 && v[1].abs() < 1e-15 && v[2] == 0.3);
        // In a frame rotated by +90° (its x axis is {g} y), {g} x is that frame's −y.
        let v = mat_vec(&rotation(PI / 2.0), [1.0, 0.0, 0.0]);
        assert!(v[0].abs() < 1e-15 && (v[1] + 1.0).abs() < 1e-15);
        let r2 = rotation2(th);
        let r3 = rotation(th);
        for i in 0..2 {
            for j in 0..2 {
                assert_eq!(r2[i][j], r3[i][j]);
            }
        }
    }

    #[test]
    fn compose_example() {
        // Robot at (1, 2) facing +y; a point 1 m ahead and 1 m to its left is at (0, 3).
        let a = Pose2::new(1.0, 2.0, PI / 2.0);
        let b = a.compose(&Pose2::new(1.0, 1.0, PI / 2.0));
        assert_pose_close(&b, &Pose2::new(0.0, 3.0, PI), 1e-12);
        assert_eq!(b.theta, PI); // wrapped into (−π, π], +π kept
    }

    #[test]
    fn circular_mean_edge_cases() {
        assert_eq!(circular_mean([], []), None);
        assert_eq!(circular_mean([0.0, PI], [1.0, 1.0]), None);
        assert_eq!(circular_mean([0.3], [0.0]), None);
        assert_eq!(circular_mean([0.3, 0.4], [1.0]), None);
        assert_eq!(circular_mean([0.3], [1.0, 1.0]), None);
        assert_eq!(circular_mean([f64::NAN], [1.0]), None);
        let m = circular_mean([0.0, PI / 2.0], [1.0, 1.0]).unwrap();
        assert!((m - PI / 4.0).abs() < 1e-12);
        // Slices without allocation.
        let a = [0.1, 0.2];
        let w = [1.0, 3.0];
        let m = circular_mean(a.iter().copied(), w.iter().copied()).unwrap();
        assert!(m > 0.15 && m < 0.2, "{m}");
    }

    proptest! {
        #[test]
        fn wrap_angle_range_idempotent_and_congruent(a in -1e6..1e6f64) {
            let w = wrap_angle(a);
            prop_assert!(in_range(w), "{a} -> {w}");
            prop_assert_eq!(wrap_angle(w), w);
            let k = (a - w) / TAU;
            prop_assert!((k - k.round()).abs() < 1e-6, "{a} - {w} not a multiple of 2π");
        }

        #[test]
        fn angle_diff_in_range_and_consistent(a in -20.0..20.0f64, b in -20.0..20.0f64) {
            let d = angle_diff(a, b);
            prop_assert!(in_range(d));
            prop_assert!(angle_diff(b + d, a).abs() < 1e-9);
        }

        #[test]
        fn compose_with_identity(p in pose()) {
            assert_pose_close(&p.compose(&Pose2::IDENTITY), &p, EPS);
            assert_pose_close(&Pose2::IDENTITY.compose(&p), &p, EPS);
        }

        #[test]
        fn compose_inverse_is_identity(p in pose()) {
            assert_pose_close(&p.compose(&p.inverse()), &Pose2::IDENTITY, EPS);
            assert_pose_close(&p.inverse().compose(&p), &Pose2::IDENTITY, EPS);
            assert_pose_close(&p.inverse().inverse(), &p, EPS);
            prop_assert!(in_range(p.inverse().theta));
        }

        #[test]
        fn compose_is_associative(a in pose(), b in pose(), c in pose()) {
            let l = a.compose(&b).compose(&c);
            let r = a.compose(&b.compose(&c));
            assert_pose_close(&l, &r, 1e-7);
            prop_assert!(in_range(l.theta));
        }

        #[test]
        fn between_inverts_compose(a in pose(), b in pose()) {
            let rel = a.between(&b);
            assert_pose_close(&rel, &a.inverse().compose(&b), 1e-8);
            assert_pose_close(&a.compose(&rel), &b, 1e-8);
            prop_assert!(in_range(rel.theta));
        }

        #[test]
        fn between_is_rotation_of_difference(a in pose(), b in pose()) {
            // eq. (5.19): ᶠx_l = R(θ_f)(x_l − x_f), heading wrapped.
            let d = mat_vec(&rotation(a.theta), [b.x - a.x, b.y - a.y, b.theta - a.theta]);
            let rel = a.between(&b);
            assert_pose_close(&rel, &Pose2 { x: d[0], y: d[1], theta: wrap_angle(d[2]) }, 1e-9);
        }

        #[test]
        fn transform_point_round_trip(p in pose(), qx in -50.0..50.0f64, qy in -50.0..50.0f64) {
            let g = p.transform_point([qx, qy]);
            let back = p.inverse_transform_point(g);
            prop_assert!((back[0] - qx).abs() < EPS && (back[1] - qy).abs() < EPS);
            // A point is a pose with any heading: compose agrees.
            let c = p.compose(&Pose2::new(qx, qy, 0.0));
            prop_assert!((c.x - g[0]).abs() < EPS && (c.y - g[1]).abs() < EPS);
        }

        #[test]
        fn rotation_is_orthonormal(t in -10.0..10.0f64) {
            let r = rotation(t);
            for i in 0..3 {
                for j in 0..3 {
                    let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                    let want = if i == j { 1.0 } else { 0.0 };
                    prop_assert!((dot - want).abs() < 1e-12);
                }
            }
        }

        #[test]
        fn circular_mean_of_identical_angles(a in -10.0..10.0f64, n in 1usize..20, w in 0.01..10.0f64) {
            let m = circular_mean(core::iter::repeat_n(a, n), core::iter::repeat_n(w, n)).unwrap();
            prop_assert!(in_range(m));
            prop_assert!(angle_diff(m, a).abs() < 1e-9, "{m} vs {a}");
        }

        #[test]
        fn circular_mean_across_the_seam(e in 1e-6..1.0f64, w in 0.1..10.0f64) {
            // π − e and −π + e are 2e apart across ±π: the mean is π, not 0.
            let m = circular_mean([PI - e, -PI + e], [w, w]).unwrap();
            prop_assert!(angle_diff(m, PI).abs() < 1e-9, "{m}");
            // Unequal weights pull towards the heavier one, still across the seam.
            let m = circular_mean([PI - e, -PI + e], [3.0 * w, w]).unwrap();
            let d = angle_diff(m, PI);
            prop_assert!(d < 0.0 && d > -e, "{m}");
        }

        #[test]
        fn circular_mean_is_rotation_equivariant(
            a in proptest::collection::vec(-1.0..1.0f64, 1..10),
            shift in -10.0..10.0f64,
        ) {
            // Angles within ±1 rad have a well-defined mean.
            let w: Vec<f64> = (0..a.len()).map(|i| 1.0 + i as f64).collect();
            let m0 = circular_mean(a.iter().copied(), w.iter().copied()).unwrap();
            let m1 = circular_mean(a.iter().map(|x| x + shift), w.iter().copied()).unwrap();
            prop_assert!(angle_diff(m1, m0 + shift).abs() < 1e-9);
        }
    }
}
