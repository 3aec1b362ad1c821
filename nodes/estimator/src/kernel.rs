//! The per-particle arithmetic of the hot loops.
//!
//! A step touches every particle four times (time update, likelihood, estimate,
//! resampling); at L = 6000 and 0.5 ms that is ~80 ns per particle for all of it,
//! which leaves no room for the eight libm calls per particle that the textbook form
//! costs. So the same equations are evaluated here in an equivalent form:
//!
//! - each particle carries cos θ and sin θ beside θ; the rotations by the half-step
//!   angle ωTs/2 of Lemma 5.3 and by θ̃_f of (5.19) are applied with the angle-sum
//!   identities, so neither the time update nor the circular mean calls sin/cos on θ;
//! - the half-step angles are small (|ωTs/2| ≲ 0.1 at the robots' speeds), where sin,
//!   cos and sinc are short Taylor series, accurate to ~1 ulp; larger angles (any Ts,
//!   any speed) fall back to libm;
//! - the bearing residual wrap(α − atan2(y, x)) is −atan2 of the particle's position
//!   rotated by −α, which for the particles that matter (within ~7° of the detection)
//!   is a short arctan series; the others fall back to `atan2`.
//!
//! The tests check every function here against its definition in
//! [`interfaces::robot_model`] / [`interfaces::geometry`] / libm.

use interfaces::geometry::wrap_angle;

/// Below this |h| the series are used. At 0.25, the first dropped term of the sinc
/// series (h¹⁴/15!) is ~3·10⁻²¹ and of the cosine series (h¹⁶/16!) ~10⁻²³.
pub(crate) const SERIES_BELOW: f64 = 0.25;

/// Taylor coefficients 1/n! (rounded once, at compile time; a division per term
/// would cost more than the whole series).
const F3: f64 = 1.0 / 6.0;
const F4: f64 = 1.0 / 24.0;
const F5: f64 = 1.0 / 120.0;
const F6: f64 = 1.0 / 720.0;
const F7: f64 = 1.0 / 5040.0;
const F8: f64 = 1.0 / 40320.0;
const F9: f64 = 1.0 / 362_880.0;
const F10: f64 = 1.0 / 3_628_800.0;
const F11: f64 = 1.0 / 39_916_800.0;
const F12: f64 = 1.0 / 479_001_600.0;
const F13: f64 = 1.0 / 6_227_020_800.0;
const F14: f64 = 1.0 / 87_178_291_200.0;

/// (sin h, cos h, sin h / h), with sinc(0) = 1.
#[inline(always)]
pub(crate) fn sin_cos_sinc(h: f64) -> (f64, f64, f64) {
    if h.abs() < SERIES_BELOW {
        series(h)
    } else {
        let (s, c) = h.sin_cos();
        (s, c, s / h)
    }
}

/// Series range of [`atan2_small`]: |w| ≤ u / 8 (≈ 7.1°).
const ATAN_SERIES_BELOW: f64 = 0.125;

/// atan2(w, u) in (−π, π]; a series when u > 0 and |w/u| ≤ 1/8, libm otherwise. At
/// |t| = 1/8 the first dropped term of arctan t = Σ (−1)ⁿ t²ⁿ⁺¹/(2n+1), n ≤ 9, is
/// t²¹/21 ≈ 5·10⁻²¹, far below an ulp of t.
#[inline(always)]
pub(crate) fn atan2_small(w: f64, u: f64) -> f64 {
    if u > 0.0 && w.abs() <= ATAN_SERIES_BELOW * u {
        atan_series(w / u)
    } else {
        w.atan2(u)
    }
}

/// The bearing residual wrap(α − atan2(y, x)) of eq. (5.3), with `(cos α, sin α)`
/// given: rotating the particle by −α gives (u, w) with atan2(w, u) = atan2(y, x) − α.
#[inline(always)]
pub(crate) fn bearing_residual(x: f64, y: f64, cos_a: f64, sin_a: f64) -> f64 {
    let u = x * cos_a + y * sin_a;
    let w = y * cos_a - x * sin_a;
    // −atan2(w, u) is in [−π, π); only w = 0, u < 0 gives −π, which wraps to π.
    wrap_angle(-atan2_small(w, u))
}

/// The branch-free form of [`bearing_residual`]: the series value and whether the
/// series covers this particle (u > 0, |w| ≤ u/8). When it does not, the value is
/// meaningless and the caller takes [`bearing_residual`].
#[inline(always)]
pub(crate) fn bearing_residual_series(x: f64, y: f64, cos_a: f64, sin_a: f64) -> (f64, bool) {
    let u = x * cos_a + y * sin_a;
    let w = y * cos_a - x * sin_a;
    let covered = u > 0.0 && w.abs() <= ATAN_SERIES_BELOW * u;
    (-atan_series(w / u), covered)
}

/// arctan t = Σ (−1)ⁿ t²ⁿ⁺¹/(2n+1), n ≤ 9, for |t| ≤ 1/8.
#[inline(always)]
fn atan_series(t: f64) -> f64 {
    let z = t * t;
    let p = 1.0 / 19.0;
    let p = 1.0 / 17.0 - z * p;
    let p = 1.0 / 15.0 - z * p;
    let p = 1.0 / 13.0 - z * p;
    let p = 1.0 / 11.0 - z * p;
    let p = 1.0 / 9.0 - z * p;
    let p = 1.0 / 7.0 - z * p;
    let p = 1.0 / 5.0 - z * p;
    let p = 1.0 / 3.0 - z * p;
    t * (1.0 - z * p)
}

/// wrap_angle for |a| < 3π (one conditional ±2π, the same values as
/// [`wrap_angle`] there), written as selects so that a loop over it vectorises.
#[inline(always)]
pub(crate) fn wrap_near(a: f64) -> f64 {
    use core::f64::consts::{PI, TAU};
    let a = if a > PI { a - TAU } else { a };
    if a <= -PI { a + TAU } else { a }
}

/// Below this, [`exp_nonpositive`] returns 0: e^x would be subnormal (< 2⁻¹⁰²²).
pub(crate) const EXP_ZERO_BELOW: f64 = -708.0;

/// e^x for x ≤ 0, branch-free (so that the weight loop vectorises, and the weights
/// do not depend on the platform's libm): x = k ln 2 + r, |r| ≤ ln 2 / 2, e^r by its
/// Taylor series to r¹³ (first dropped term < 4·10⁻¹⁸), times 2^k built in the
/// exponent bits. 0 for x < −708 and for NaN: a weight that small relative to the
/// heaviest particle is 0 for every use of the weights (its ln q stays exact).
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f64) -> f64 {
    const LOG2E: f64 = core::f64::consts::LOG2_E;
    // fdlibm's split of ln 2: k·LN2_HI is exact for |k| < 2²¹.
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // 1.5·2⁵²: adding it rounds to an integer held in the low mantissa bits.
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let xc = if x < EXP_ZERO_BELOW {
        EXP_ZERO_BELOW
    } else {
        x
    };
    let xc = if xc > 0.0 { 0.0 } else { xc };
    let t = xc * LOG2E + ROUND;
    let kf = t - ROUND;
    let k = t.to_bits().wrapping_sub(ROUND.to_bits()); // round(x/ln 2) as two's complement
    let r = (xc - kf * LN2_HI) - kf * LN2_LO;
    // e^r = Σ rⁿ/n!, n ≤ 13, by Horner's rule.
    let p = F13;
    let p = F12 + r * p;
    let p = F11 + r * p;
    let p = F10 + r * p;
    let p = F9 + r * p;
    let p = F8 + r * p;
    let p = F7 + r * p;
    let p = F6 + r * p;
    let p = F5 + r * p;
    let p = F4 + r * p;
    let p = F3 + r * p;
    let p = 0.5 + r * p;
    let p = 1.0 + r * p;
    let p = 1.0 + r * p;
    let scale = f64::from_bits(k.wrapping_add(1023) << 52);
    // `x >= …` is false for NaN as well.
    if x >= EXP_ZERO_BELOW { p * scale } else { 0.0 }
}

/// The bearing residual by its definition, for the tests.
#[cfg(test)]
pub(crate) fn bearing_residual_reference(x: f64, y: f64, alpha: f64) -> f64 {
    interfaces::geometry::angle_diff(alpha, y.atan2(x))
}

/// One particle: ᶠx_l = (x, y, θ) with cos θ and sin θ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Particle {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub cos: f64,
    pub sin: f64,
}

/// [v, ω] = B u of eq. (5.1) for noisy wheel speeds (u_w + w), returned as v and the
/// half-step angle h = ωTs/2 that Lemma 5.3 needs.
#[inline(always)]
pub(crate) fn body(left: f64, right: f64, inv_track: f64, ts: f64) -> (f64, f64) {
    (
        0.5 * (left + right),
        0.5 * ((right - left) * inv_track) * ts,
    )
}

/// Eq. (5.19) for one particle: the leader moves by (v_l, h_l) from the particle,
/// the follower by (v_f, h_f) from the origin, each by Lemma 5.3 in its
/// sum-to-product form (Δp = Ts v sinc h [cos, sin](θ + h), θ' = θ + 2h, as
/// `unicycle_step`); the result is R(θ̃_f)(x̃_l − x̃_f), with cos/sin of its heading and
/// the heading wrapped to (−π, π]. `SERIES`: every |h| < [`SERIES_BELOW`] (checked by
/// the caller), so the series alone serve and the body has no branch.
#[inline(always)]
fn step<const SERIES: bool>(
    p: Particle,
    v_l: f64,
    h_l: f64,
    v_f: f64,
    h_f: f64,
    ts: f64,
) -> Particle {
    let scs = |h: f64| if SERIES { series(h) } else { sin_cos_sinc(h) };
    // Leader: θ + h (mid-step direction), then θ + 2h = θ + ωTs (its new heading).
    let (s_hl, c_hl, sinc_l) = scs(h_l);
    let chord_l = v_l * ts * sinc_l;
    let c1 = p.cos * c_hl - p.sin * s_hl;
    let s1 = p.sin * c_hl + p.cos * s_hl;
    let xl = p.x + chord_l * c1;
    let yl = p.y + chord_l * s1;
    let c2 = c1 * c_hl - s1 * s_hl;
    let s2 = s1 * c_hl + c1 * s_hl;
    // Follower from the origin: x̃_f = chord_f [cos h_f, sin h_f], θ̃_f = 2 h_f.
    let (s_hf, c_hf, sinc_f) = scs(h_f);
    let chord_f = v_f * ts * sinc_f;
    let xf = chord_f * c_hf;
    let yf = chord_f * s_hf;
    let cf = c_hf * c_hf - s_hf * s_hf; // cos 2h_f
    let sf = 2.0 * s_hf * c_hf; // sin 2h_f
    // R(θ̃_f)(x̃_l − x̃_f).
    let dx = xl - xf;
    let dy = yl - yf;
    let x = cf * dx + sf * dy;
    let y = cf * dy - sf * dx;
    // Heading θ + 2h_l − 2h_f, and its cos/sin by one more rotation (by −θ̃_f),
    // renormalised (one Newton step towards |(c, s)| = 1) so that rounding never
    // accumulates over a long run.
    let t = p.theta + 2.0 * h_l - 2.0 * h_f;
    let theta = if SERIES { wrap_near(t) } else { wrap_angle(t) };
    let c = c2 * cf + s2 * sf;
    let s = s2 * cf - c2 * sf;
    let k = 1.5 - 0.5 * (c * c + s * s);
    Particle {
        x,
        y,
        theta,
        cos: c * k,
        sin: s * k,
    }
}

/// (sin h, cos h, sinc h) by the series alone, for |h| < [`SERIES_BELOW`].
#[inline(always)]
fn series(h: f64) -> (f64, f64, f64) {
    let z = h * h;
    // sinc h = Σ (−1)ⁿ h²ⁿ/(2n+1)!, n ≤ 6, by Horner's rule in z = h².
    let s = F13;
    let s = F11 - z * s;
    let s = F9 - z * s;
    let s = F7 - z * s;
    let s = F5 - z * s;
    let s = F3 - z * s;
    let sinc = 1.0 - z * s;
    // cos h = Σ (−1)ⁿ h²ⁿ/(2n)!, n ≤ 7.
    let c = F14;
    let c = F12 - z * c;
    let c = F10 - z * c;
    let c = F8 - z * c;
    let c = F6 - z * c;
    let c = F4 - z * c;
    let c = 0.5 - z * c;
    let cos = 1.0 - z * c;
    (h * sinc, cos, sinc)
}

/// Eq. (5.19) for one particle, any h (what [`time_update_all`] does per particle).
#[cfg(test)]
#[inline(always)]
pub(crate) fn time_update(
    p: Particle,
    v_l: f64,
    h_l: f64,
    v_f: f64,
    h_f: f64,
    ts: f64,
) -> Particle {
    step::<false>(p, v_l, h_l, v_f, h_f, ts)
}

/// The particle set, as the structure-of-arrays buffers of the filter.
pub(crate) struct ParticlesMut<'a> {
    pub x: &'a mut [f64],
    pub y: &'a mut [f64],
    pub theta: &'a mut [f64],
    pub cos: &'a mut [f64],
    pub sin: &'a mut [f64],
}

/// Each particle's noisy motion of one step: (v, h = ωTs/2) of leader and follower.
pub(crate) struct Motions<'a> {
    pub v_l: &'a [f64],
    pub h_l: &'a [f64],
    pub v_f: &'a [f64],
    pub h_f: &'a [f64],
}

/// Eq. (5.19) for every particle `i` with motion `i`. `max_abs_h`: the largest |h|
/// among the motions; below [`SERIES_BELOW`] the loop runs branch-free (and the
/// compiler vectorises it), otherwise every particle takes the general path.
pub(crate) fn time_update_all(p: ParticlesMut<'_>, m: &Motions<'_>, ts: f64, max_abs_h: f64) {
    let n = p.x.len();
    let (x, y, theta, cos, sin) = (
        p.x,
        &mut p.y[..n],
        &mut p.theta[..n],
        &mut p.cos[..n],
        &mut p.sin[..n],
    );
    let (v_l, h_l, v_f, h_f) = (&m.v_l[..n], &m.h_l[..n], &m.v_f[..n], &m.h_f[..n]);
    let apply = |i: usize,
                 q: Particle,
                 x: &mut [f64],
                 y: &mut [f64],
                 theta: &mut [f64],
                 cos: &mut [f64],
                 sin: &mut [f64]| {
        x[i] = q.x;
        y[i] = q.y;
        theta[i] = q.theta;
        cos[i] = q.cos;
        sin[i] = q.sin;
    };
    if max_abs_h < SERIES_BELOW {
        for i in 0..n {
            let p = Particle {
                x: x[i],
                y: y[i],
                theta: theta[i],
                cos: cos[i],
                sin: sin[i],
            };
            let q = step::<true>(p, v_l[i], h_l[i], v_f[i], h_f[i], ts);
            apply(i, q, x, y, theta, cos, sin);
        }
    } else {
        for i in 0..n {
            let p = Particle {
                x: x[i],
                y: y[i],
                theta: theta[i],
                cos: cos[i],
                sin: sin[i],
            };
            let q = step::<false>(p, v_l[i], h_l[i], v_f[i], h_f[i], ts);
            apply(i, q, x, y, theta, cos, sin);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time_update_one;
    use core::f64::consts::PI;
    use interfaces::geometry::Pose2;
    use interfaces::geometry::angle_diff;
    use interfaces::robot_model::{DiffDrive, WheelSpeeds};
    use rand::{RngExt, SeedableRng};
    use rand_xoshiro::Xoshiro256PlusPlus;

    fn rng() -> Xoshiro256PlusPlus {
        Xoshiro256PlusPlus::seed_from_u64(77)
    }

    fn uniform(r: &mut Xoshiro256PlusPlus, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * r.random::<f64>()
    }

    #[test]
    fn series_match_libm() {
        let mut r = rng();
        let mut hs: Vec<f64> = (0..20_000).map(|_| uniform(&mut r, -0.6, 0.6)).collect();
        hs.extend([
            0.0,
            -0.0,
            1e-300,
            SERIES_BELOW,
            -SERIES_BELOW,
            SERIES_BELOW * (1.0 - 1e-16),
            3.0,
            -7.0,
        ]);
        for h in hs {
            let (s, c, sinc) = sin_cos_sinc(h);
            assert!(
                (s - h.sin()).abs() <= 2.0 * f64::EPSILON * h.abs().max(1e-300),
                "sin {h}"
            );
            assert!((c - h.cos()).abs() <= 2.0 * f64::EPSILON, "cos {h}");
            let want = if h == 0.0 { 1.0 } else { h.sin() / h };
            assert!((sinc - want).abs() <= 2.0 * f64::EPSILON, "sinc {h}");
        }
        assert_eq!(sin_cos_sinc(0.0), (0.0, 1.0, 1.0));
    }

    #[test]
    fn exp_matches_libm() {
        let mut r = rng();
        let mut xs: Vec<f64> = (0..20_000).map(|_| uniform(&mut r, -710.0, 0.0)).collect();
        xs.extend((0..20_000).map(|_| uniform(&mut r, -5.0, 0.0)));
        xs.extend([
            0.0,
            -0.0,
            -1e-300,
            -0.5 * core::f64::consts::LN_2,
            -700.0,
            EXP_ZERO_BELOW,
            -708.0 + 1e-9,
        ]);
        for x in xs {
            let got = exp_nonpositive(x);
            if x >= EXP_ZERO_BELOW {
                let want = x.exp();
                assert!(
                    (got - want).abs() <= 2.0 * f64::EPSILON * want,
                    "{x}: {got} vs {want}"
                );
            } else {
                assert_eq!(got, 0.0, "{x}");
            }
        }
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(f64::NAN), 0.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp_nonpositive(-1e10), 0.0);
    }

    #[test]
    fn bearing_series_covers_the_near_particles_and_agrees() {
        let mut r = rng();
        let mut covered = 0;
        for _ in 0..20_000 {
            let alpha = uniform(&mut r, -PI, PI);
            let b = alpha + uniform(&mut r, -0.2, 0.2);
            let rho = uniform(&mut r, 0.1, 6.0);
            let (x, y) = (rho * b.cos(), rho * b.sin());
            let (v, ok) = bearing_residual_series(x, y, alpha.cos(), alpha.sin());
            let d = angle_diff(b, alpha).abs();
            // Covered exactly when |atan2(w, u)| ≤ atan(1/8), up to rounding at the edge.
            if (d - 0.125f64.atan()).abs() > 1e-9 {
                assert_eq!(ok, d < 0.125f64.atan(), "{d}");
            }
            if ok {
                covered += 1;
                assert!((v - bearing_residual_reference(x, y, alpha)).abs() < 1e-13);
            }
        }
        assert!(covered > 5_000);
    }

    #[test]
    fn wrap_near_is_wrap_angle_below_3_pi() {
        let mut r = rng();
        for _ in 0..20_000 {
            let a = uniform(&mut r, -3.0 * PI + 1e-9, 3.0 * PI - 1e-9);
            assert_eq!(wrap_near(a), wrap_angle(a), "{a}");
        }
        for a in [PI, -PI, 2.0 * PI, -2.0 * PI, 0.0, PI + 1e-15, -PI - 1e-15] {
            assert_eq!(wrap_near(a), wrap_angle(a), "{a}");
        }
    }

    #[test]
    fn atan2_series_matches_libm() {
        let mut r = rng();
        for _ in 0..20_000 {
            let u = uniform(&mut r, -5.0, 5.0);
            let w = uniform(&mut r, -1.0, 1.0) * if r.random::<bool>() { 0.2 } else { 5.0 };
            let got = atan2_small(w, u);
            let want = w.atan2(u);
            assert!(
                (got - want).abs() <= 2.0 * f64::EPSILON * want.abs().max(1e-300),
                "{w} {u}: {got} vs {want}"
            );
        }
        for (w, u) in [
            (0.0, 1.0),
            (-0.0, 1.0),
            (0.125, 1.0),
            (-0.125, 1.0),
            (0.0, -1.0),
            (1.0, 0.0),
            (0.0, 0.0),
        ] {
            let (got, want) = (atan2_small(w, u), w.atan2(u));
            assert!(
                (got - want).abs() <= 2.0 * f64::EPSILON,
                "{w} {u}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn bearing_residual_is_the_wrapped_difference() {
        let mut r = rng();
        for _ in 0..20_000 {
            let alpha = uniform(&mut r, -PI, PI);
            // Near the detection (the series branch) and anywhere (the fallback).
            let b = if r.random::<bool>() {
                alpha + uniform(&mut r, -0.1, 0.1)
            } else {
                uniform(&mut r, -PI, PI)
            };
            let rho = uniform(&mut r, 0.1, 6.0);
            let (x, y) = (rho * b.cos(), rho * b.sin());
            let got = bearing_residual(x, y, alpha.cos(), alpha.sin());
            let want = bearing_residual_reference(x, y, alpha);
            // Residuals near ±π may come out as +π − ε vs −π + ε: compare wrapped.
            assert!(
                angle_diff(got, want).abs() < 1e-12,
                "{x} {y} {alpha}: {got} vs {want}"
            );
            assert!(got > -PI && got <= PI);
        }
        // Straight behind the measured bearing: residual π (wrapped), not −π.
        assert_eq!(bearing_residual(-1.0, 0.0, 1.0, 0.0), PI);
    }

    #[test]
    fn time_update_kernel_is_eq_5_19() {
        let mut r = rng();
        for i in 0..20_000 {
            let dl = DiffDrive::new(uniform(&mut r, 0.2, 0.8)).unwrap();
            let df = DiffDrive::new(uniform(&mut r, 0.2, 0.8)).unwrap();
            let theta = uniform(&mut r, -PI, PI);
            let pose = Pose2::new(
                uniform(&mut r, -6.0, 6.0),
                uniform(&mut r, -6.0, 6.0),
                theta,
            );
            // Ordinary steps, and every tenth one with a long Ts (the libm branch).
            let ts = if i % 10 == 0 {
                uniform(&mut r, 0.2, 2.0)
            } else {
                uniform(&mut r, 0.0, 0.1)
            };
            let mut w = || WheelSpeeds {
                left_mps: uniform(&mut r, -1.5, 1.5),
                right_mps: uniform(&mut r, -1.5, 1.5),
            };
            let (ul, uf) = (w(), w());
            let zero = WheelSpeeds::default();
            let want = time_update_one(&pose, &dl, ul, zero, &df, uf, zero, ts);
            let p = Particle {
                x: pose.x,
                y: pose.y,
                theta: pose.theta,
                cos: theta.cos(),
                sin: theta.sin(),
            };
            let (v_l, h_l) = body(ul.left_mps, ul.right_mps, 1.0 / dl.track_m, ts);
            let (v_f, h_f) = body(uf.left_mps, uf.right_mps, 1.0 / df.track_m, ts);
            let tol = 1e-12;
            let check = |got: Particle| {
                assert!(
                    (got.x - want.x).abs() < tol
                        && (got.y - want.y).abs() < tol
                        && angle_diff(got.theta, want.theta).abs() < tol,
                    "{got:?} vs {want:?}"
                );
                assert!(got.theta > -PI && got.theta <= PI);
                assert!(
                    (got.cos - got.theta.cos()).abs() < tol
                        && (got.sin - got.theta.sin()).abs() < tol,
                    "{got:?}"
                );
            };
            check(time_update(p, v_l, h_l, v_f, h_f, ts));
            // The slice version, on either path.
            let one = |v: f64| [v];
            let (mut x, mut y, mut th, mut c, mut s) =
                (one(p.x), one(p.y), one(p.theta), one(p.cos), one(p.sin));
            let motions = Motions {
                v_l: &[v_l],
                h_l: &[h_l],
                v_f: &[v_f],
                h_f: &[h_f],
            };
            let max_h = h_l.abs().max(h_f.abs());
            time_update_all(
                ParticlesMut {
                    x: &mut x,
                    y: &mut y,
                    theta: &mut th,
                    cos: &mut c,
                    sin: &mut s,
                },
                &motions,
                ts,
                max_h,
            );
            check(Particle {
                x: x[0],
                y: y[0],
                theta: th[0],
                cos: c[0],
                sin: s[0],
            });
        }
    }

    #[test]
    fn carried_cos_sin_do_not_drift_over_a_long_run() {
        let mut r = rng();
        let ts = 0.0333;
        let mut p = Particle {
            x: 2.0,
            y: 0.0,
            theta: 0.0,
            cos: 1.0,
            sin: 0.0,
        };
        // One hour of steps at Ts = 33.3 ms with random wheel speeds.
        for _ in 0..108_000 {
            let mut w = || uniform(&mut r, -1.0, 1.0);
            let (a, b, c, d) = (w(), w(), w(), w());
            let (v_l, h_l) = body(a, b, 1.0 / 0.4, ts);
            let (v_f, h_f) = body(c, d, 1.0 / 0.4, ts);
            p = time_update(p, v_l, h_l, v_f, h_f, ts);
            // Keep the position bounded; only the heading matters here.
            p.x = p.x.clamp(-10.0, 10.0);
            p.y = p.y.clamp(-10.0, 10.0);
        }
        assert!(
            (p.cos - p.theta.cos()).abs() < 1e-11 && (p.sin - p.theta.sin()).abs() < 1e-11,
            "{p:?}"
        );
        assert!((p.cos.hypot(p.sin) - 1.0).abs() < 1e-15);
    }
}
