//! Reference generation, Algorithm 5.3 (docs/algorithms.md §5).
//!
//! The follower's slot is flexible: p_f > 0 of arc length *behind* the leader along
//! the leader's own path, q_f > 0 to the left of it. Given the leader's recent path
//! in the follower frame (the reconstructor's track, oldest first) and the leader's
//! speed v_l, [`reference()`] finds the point of the path p_f back from the leader,
//! the path's curvature ĉ there, and the reference
//!
//! - ᶠp_r = p̂_p + R'(θ̂_p)ᵀ [0, q_f]ᵀ, ᶠθ_r = θ̂_p,
//! - v_r = v_l (1 − q_f ĉ), ω_r = v_l ĉ (docs/algorithms.md §5 Note: the thesis prints
//!   ω_r = v_r ĉ; the offset curve's heading equals the leader's at the same arc
//!   point, which advances at v_l, so it turns at v_l ĉ).
//!
//! Until the track is p_f long there is no reference ([`reference()`] gives `None`),
//! and the node says so in the message. Nor is there one while the track's
//! newest pose is older than `max_leader_pose_age_ms` (stale input): the slot
//! behind it is where the follower should have been, not where it should be.
//!
//! `node.rs` is the glue; nothing here touches IPC or allocates.
//!
//! # Ports
//!
//! Node kind `reference`, one per follower `{r}` whose leader is `{leader}`
//! (docs/architecture.md §2):
//!
//! | | topic | type |
//! |---|---|---|
//! | in, trigger | `{r}/leader_track` | [`LeaderTrack`](interfaces::msg::LeaderTrack) |
//! | in | `{leader}/base` (v_l, possibly bridged) | [`BaseState`](interfaces::msg::BaseState) |
//! | out | `{r}/reference`, once per track | [`Reference`](interfaces::msg::Reference) |

pub mod node;

use interfaces::geometry::{Pose2, angle_diff, wrap_angle};
use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------------------------------
// The algorithm
// ---------------------------------------------------------------------------------------

/// The follower's flexible slot (5.6, 5.7) in curvilinear coordinates along the
/// leader's path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slot {
    /// p_f ≥ 0: arc length behind the leader (m).
    pub along_m: f64,
    /// q_f: lateral offset, > 0 to the left of the path (m).
    pub left_m: f64,
}

/// How ĉ is estimated: a least-squares line of heading against arc length over the
/// track samples within `half_width_m` of arc around the reference point, and at
/// least `min_samples` of them (the nearest in arc, where the track has them).
///
/// A fit rather than the thesis's two-sample difference wrap(θ̂_{p+1} − θ̂_p)/Δd_p,
/// which divides by Δd → 0 when the leader slows or two estimates coincide, and
/// amplifies the estimate's heading noise by 1/Δd.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvatureFit {
    pub half_width_m: f64,
    pub min_samples: usize,
}

/// The reference of Algorithm 5.3, all in the follower frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefPoint {
    /// ᶠx_r: the slot's pose (the error e of (5.21)).
    pub pose: Pose2,
    /// v_r = v_l (1 − q_f ĉ) (m/s).
    pub v_mps: f64,
    /// ω_r = v_l ĉ (rad/s).
    pub omega_radps: f64,
    /// ĉ, the curvature of the leader's path at arc p_f back (1/m, > 0 turning left).
    pub curvature_per_m: f64,
}

/// Spread of arc positions (m²·samples) below which the heading fit has no slope
/// to speak of (all samples at one point): ĉ = 0 then.
const MIN_ARC_SPREAD_M2: f64 = 1e-12;

/// Algorithm 5.3 on `track` (the leader's poses in the follower frame, oldest first,
/// the newest being the leader now), for `slot` and leader speed `v_l_mps`.
///
/// A negative p_f is taken as 0 (the node's parameters reject it).
///
/// 1. Arc length back from the newest pose, summing Δd_t = ‖p̂_{t+1} − p̂_t‖; the
///    reference point is where it reaches p_f. The thesis takes the sample that
///    minimises |Σ Δd − p_f|; this interpolates linearly (position and heading)
///    between the two samples that bracket p_f, the same point to within half a
///    sample spacing, but continuous as the leader moves.
/// 2. ĉ by the least-squares fit of [`CurvatureFit`] (heading unwrapped around the
///    reference heading; ĉ = dθ/ds with s forward along the path).
/// 3. ᶠp_r = p̂ + R'(θ̂)ᵀ [0, q_f]ᵀ, ᶠθ_r = θ̂, v_r = v_l (1 − q_f ĉ), ω_r = v_l ĉ.
///
/// `None` ("no reference yet") when the track is shorter than p_f of arc (or has
/// fewer than two poses), or when the input is not finite.
pub fn reference(
    track: &[Pose2],
    slot: &Slot,
    v_l_mps: f64,
    fit: &CurvatureFit,
) -> Option<RefPoint> {
    let n = track.len();
    if n < 2 || !slot.along_m.is_finite() || !slot.left_m.is_finite() || !v_l_mps.is_finite() {
        return None;
    }
    let p_f = slot.along_m.max(0.0);
    let at = locate(track, p_f)?;
    let base = Pose2::new(at.x, at.y, at.theta);
    let c = curvature(track, &at, fit);
    // Alg. 5.3 step 3: ᶠp_r = p̂_p + R'(θ̂_p)ᵀ [0, q_f]ᵀ, ᶠθ_r = θ̂_p.
    let [x, y] = base.transform_point([0.0, slot.left_m]);
    let point = RefPoint {
        pose: Pose2::new(x, y, base.theta),
        // Alg. 5.3 step 4: v_r = v_l (1 − q_f ĉ); ω_r = v_l ĉ per the docs/algorithms.md §5
        // Note (the thesis prints v_r ĉ, which is not the offset curve's turn rate).
        v_mps: v_l_mps * (1.0 - slot.left_m * c),
        omega_radps: v_l_mps * c,
        curvature_per_m: c,
    };
    let finite = point.pose.is_finite()
        && point.v_mps.is_finite()
        && point.omega_radps.is_finite()
        && point.curvature_per_m.is_finite();
    finite.then_some(point)
}

/// The point of the track p_f of arc back from its newest pose.
#[derive(Debug, Clone, Copy)]
struct ArcPoint {
    x: f64,
    y: f64,
    theta: f64,
    /// The bracketing samples: `older` = `newer` − 1.
    older: usize,
    newer: usize,
    /// Arc back from the newest pose to `newer` (≤ p_f ≤ that to `older`).
    arc_newer_m: f64,
    /// Δd between `older` and `newer`.
    segment_m: f64,
    /// p_f.
    arc_m: f64,
}

fn locate(track: &[Pose2], p_f: f64) -> Option<ArcPoint> {
    let mut arc = 0.0;
    for newer in (1..track.len()).rev() {
        let older = newer - 1;
        let (a, b) = (&track[older], &track[newer]);
        let d = distance(a, b);
        if !d.is_finite() {
            return None;
        }
        if arc + d >= p_f {
            // λ ∈ [0, 1] from `newer` towards `older`; a zero-length segment can only
            // end the walk when p_f = arc, i.e. at `newer` itself.
            let lambda = if d > 0.0 {
                ((p_f - arc) / d).clamp(0.0, 1.0)
            } else {
                0.0
            };
            return Some(ArcPoint {
                x: b.x + lambda * (a.x - b.x),
                y: b.y + lambda * (a.y - b.y),
                theta: wrap_angle(b.theta + lambda * angle_diff(a.theta, b.theta)),
                older,
                newer,
                arc_newer_m: arc,
                segment_m: d,
                arc_m: p_f,
            });
        }
        arc += d;
    }
    None
}

/// Running sums of the least-squares line y = a + b x.
#[derive(Debug, Default)]
struct LineFit {
    n: f64,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
}

impl LineFit {
    fn add(&mut self, x: f64, y: f64) {
        self.n += 1.0;
        self.sx += x;
        self.sy += y;
        self.sxx += x * x;
        self.sxy += x * y;
    }

    /// The slope b, or `None` if the x spread is degenerate.
    fn slope(&self) -> Option<f64> {
        if self.n < 2.0 {
            return None;
        }
        // x is centred on the reference point, so these sums are small and the
        // one-pass form loses nothing that matters.
        let sxx = self.sxx - self.sx * self.sx / self.n;
        let sxy = self.sxy - self.sx * self.sy / self.n;
        (sxx > MIN_ARC_SPREAD_M2).then(|| sxy / sxx)
    }
}

/// ĉ at `at`: the slope of heading against forward arc length over the samples
/// within the fit's half width of arc (at least `min_samples`, nearest first).
fn curvature(track: &[Pose2], at: &ArcPoint, fit: &CurvatureFit) -> f64 {
    let mut line = LineFit::default();
    // x = forward arc of a sample relative to the reference point (newer samples
    // are ahead, x > 0); y = its heading relative to the reference heading.
    let add = |line: &mut LineFit, i: usize, x: f64| {
        line.add(x, angle_diff(track[i].theta, at.theta));
    };
    // The two bracketing samples always count.
    let x_newer = at.arc_m - at.arc_newer_m;
    let x_older = x_newer - at.segment_m;
    add(&mut line, at.newer, x_newer);
    add(&mut line, at.older, x_older);
    let mut count = 2;
    // The next candidate on either side: (index, x).
    let mut ahead = next_ahead(track, at.newer, x_newer);
    let mut behind = next_behind(track, at.older, x_older);
    let half = fit.half_width_m;
    loop {
        let want_more = count < fit.min_samples;
        // Inside the half width on both sides: the nearer first, so the window
        // grows balanced; beyond it only while samples are missing.
        let take_ahead = match (ahead, behind) {
            (Some((_, xa)), Some((_, xb))) => match (xa <= half, -xb <= half) {
                (true, true) => Some(xa <= -xb),
                (true, false) => Some(true),
                (false, true) => Some(false),
                (false, false) => want_more.then_some(xa <= -xb),
            },
            (Some((_, xa)), None) => (xa <= half || want_more).then_some(true),
            (None, Some((_, xb))) => (-xb <= half || want_more).then_some(false),
            (None, None) => None,
        };
        match (take_ahead, ahead, behind) {
            (Some(true), Some((i, x)), _) => {
                add(&mut line, i, x);
                ahead = next_ahead(track, i, x);
            }
            (Some(false), _, Some((i, x))) => {
                add(&mut line, i, x);
                behind = next_behind(track, i, x);
            }
            _ => break,
        }
        count += 1;
    }
    line.slope().unwrap_or(0.0)
}

/// The sample after `i` (newer) and its forward arc x.
fn next_ahead(track: &[Pose2], i: usize, x: f64) -> Option<(usize, f64)> {
    let j = i + 1;
    (j < track.len()).then(|| (j, x + distance(&track[i], &track[j])))
}

/// The sample before `i` (older) and its forward arc x.
fn next_behind(track: &[Pose2], i: usize, x: f64) -> Option<(usize, f64)> {
    i.checked_sub(1)
        .map(|j| (j, x - distance(&track[i], &track[j])))
}

#[inline]
fn distance(a: &Pose2, b: &Pose2) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

// ---------------------------------------------------------------------------------------
// Parameters
// ---------------------------------------------------------------------------------------

/// Parameters of the `reference` node (`[process.<name>.params]`). The slot has no
/// default: every follower has its own.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// p_f ≥ 0: arc length behind the leader (m), e.g. 1.5 for f1 of Table 5.1.
    pub slot_along_m: f64,
    /// q_f: offset to the left of the leader's path (m), e.g. 0.5 for f1.
    pub slot_left_m: f64,
    /// Half width of the arc window of the curvature fit (m).
    #[serde(default = "defaults::curvature_fit_half_width_m")]
    pub curvature_fit_half_width_m: f64,
    /// The fit uses at least this many samples (≥ 2), where the track has them.
    #[serde(default = "defaults::curvature_fit_min_samples")]
    pub curvature_fit_min_samples: usize,
    /// `{leader}/base` older than this at the track's stamp is stale: it is still
    /// used (the last known v_l), and the node logs it.
    #[serde(default = "defaults::leader_base_timeout_ms")]
    pub leader_base_timeout_ms: u64,
    /// A track whose newest pose is older than this at the track's stamp gives
    /// no reference: that pose is the leader *now* for Algorithm 5.3, and the
    /// leader has since moved on by an unknown amount (the estimate was invalid
    /// meanwhile, e.g. the estimator starting over after a stall). In a running
    /// stack the newest pose is always the newest estimate.
    #[serde(default = "defaults::max_leader_pose_age_ms")]
    pub max_leader_pose_age_ms: u64,
}

/// The defaults, in one place.
mod defaults {
    /// ±0.15 m: about ±15 samples at 0.3 m/s and 30 Hz, enough to average the
    /// estimate's heading noise, short against the turn radii of chapter 5.
    pub fn curvature_fit_half_width_m() -> f64 {
        0.15
    }
    pub fn curvature_fit_min_samples() -> usize {
        5
    }
    pub fn leader_base_timeout_ms() -> u64 {
        500
    }
    pub fn max_leader_pose_age_ms() -> u64 {
        500
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("slot_along_m (p_f, arc length behind the leader) must be finite and ≥ 0, got {0}")]
    Along(f64),
    #[error("slot_left_m (q_f) must be finite, got {0}")]
    Left(f64),
    #[error("curvature_fit_half_width_m must be finite and ≥ 0, got {0}")]
    FitWidth(f64),
    #[error("curvature_fit_min_samples must be ≥ 2, got {0}")]
    FitSamples(usize),
    #[error("leader_base_timeout_ms must be > 0")]
    Timeout,
    #[error("max_leader_pose_age_ms must be > 0")]
    PoseAge,
}

impl Params {
    pub fn validate(&self) -> Result<(), ParamsError> {
        if !(self.slot_along_m.is_finite() && self.slot_along_m >= 0.0) {
            return Err(ParamsError::Along(self.slot_along_m));
        }
        if !self.slot_left_m.is_finite() {
            return Err(ParamsError::Left(self.slot_left_m));
        }
        let w = self.curvature_fit_half_width_m;
        if !(w.is_finite() && w >= 0.0) {
            return Err(ParamsError::FitWidth(w));
        }
        if self.curvature_fit_min_samples < 2 {
            return Err(ParamsError::FitSamples(self.curvature_fit_min_samples));
        }
        if self.leader_base_timeout_ms == 0 {
            return Err(ParamsError::Timeout);
        }
        if self.max_leader_pose_age_ms == 0 {
            return Err(ParamsError::PoseAge);
        }
        Ok(())
    }

    pub fn slot(&self) -> Slot {
        Slot {
            along_m: self.slot_along_m,
            left_m: self.slot_left_m,
        }
    }

    pub fn fit(&self) -> CurvatureFit {
        CurvatureFit {
            half_width_m: self.curvature_fit_half_width_m,
            min_samples: self.curvature_fit_min_samples,
        }
    }

    pub fn leader_base_timeout_ns(&self) -> u64 {
        self.leader_base_timeout_ms.saturating_mul(1_000_000)
    }

    pub fn max_leader_pose_age_ns(&self) -> u64 {
        self.max_leader_pose_age_ms.saturating_mul(1_000_000)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use core::f64::consts::{FRAC_PI_2, PI};
    use proptest::prelude::*;

    const TS: f64 = 1.0 / 30.0;

    fn fit() -> CurvatureFit {
        CurvatureFit {
            half_width_m: 0.15,
            min_samples: 5,
        }
    }

    fn assert_pose_close(a: &Pose2, b: &Pose2, tol: f64, what: &str) {
        assert!(
            (a.x - b.x).abs() <= tol
                && (a.y - b.y).abs() <= tol
                && angle_diff(a.theta, b.theta).abs() <= tol,
            "{what}: {a:?} != {b:?} (tol {tol})"
        );
    }

    fn assert_near(a: f64, b: f64, tol: f64, what: &str) {
        assert!((a - b).abs() <= tol, "{what}: {a} != {b} (tol {tol})");
    }

    /// A leader on a circle of radius `r` about the origin, at speed `v`, sampled at
    /// Ts for `seconds`; `left` = counter-clockwise. Pose at time t (t = 0 newest,
    /// negative = past), in {g}.
    fn circle_pose(r: f64, v: f64, left: bool, t: f64) -> Pose2 {
        let sign = if left { 1.0 } else { -1.0 };
        let phi = 0.4 + sign * v * t / r;
        Pose2::new(r * phi.cos(), r * phi.sin(), phi + sign * FRAC_PI_2)
    }

    fn circle_track(r: f64, v: f64, left: bool, seconds: f64, follower: &Pose2) -> Vec<Pose2> {
        let n = (seconds / TS).round() as usize;
        (0..=n)
            .map(|i| {
                let t = -((n - i) as f64) * TS;
                follower.between(&circle_pose(r, v, left, t))
            })
            .collect()
    }

    #[test]
    fn the_reference_generator_reproduces_the_offset_curve_of_a_circle() {
        let (v_l, r) = (0.3, 2.0);
        // An arbitrary follower frame: the result must not depend on it.
        let follower = Pose2::new(-0.7, 1.9, 2.5);
        for (p_f, q_f) in [(1.5, 0.5), (3.0, -0.5), (0.73, 0.0), (0.0, 0.4), (2.0, 1.0)] {
            let track = circle_track(r, v_l, true, 15.0, &follower);
            let slot = Slot {
                along_m: p_f,
                left_m: q_f,
            };
            let got = reference(&track, &slot, v_l, &fit()).unwrap();
            // The point p_f of arc behind the leader, q_f to its left: on the circle
            // of radius R − q_f, at the leader's heading there.
            let behind = circle_pose(r, v_l, true, -p_f / v_l);
            let phi = behind.theta - FRAC_PI_2;
            let want_g = Pose2::new((r - q_f) * phi.cos(), (r - q_f) * phi.sin(), behind.theta);
            let want = follower.between(&want_g);
            let what = format!("p_f {p_f}, q_f {q_f}");
            // Chord against arc at 1 cm spacing on R = 2 m: below 1e-5 m.
            assert_pose_close(&got.pose, &want, 1e-5, &what);
            assert_near(got.curvature_per_m, 1.0 / r, 1e-5, &what);
            assert_near(got.v_mps, v_l * (1.0 - q_f / r), 1e-5, &what);
            assert_near(got.omega_radps, v_l / r, 1e-5, &what);
        }
    }

    #[test]
    fn a_right_turn_has_negative_curvature() {
        let (v_l, r) = (0.4, 1.5);
        let follower = Pose2::new(0.3, -2.0, -0.4);
        let track = circle_track(r, v_l, false, 12.0, &follower);
        let (p_f, q_f) = (1.6, -0.5);
        let got = reference(
            &track,
            &Slot {
                along_m: p_f,
                left_m: q_f,
            },
            v_l,
            &fit(),
        )
        .unwrap();
        // Turning right, the left side is outside: radius R + q_f... with q_f < 0
        // (to the right) the slot is inside, on the circle of radius R + q_f.
        let behind = circle_pose(r, v_l, false, -p_f / v_l);
        let phi = behind.theta + FRAC_PI_2;
        let rr = r + q_f;
        let want = follower.between(&Pose2::new(rr * phi.cos(), rr * phi.sin(), behind.theta));
        assert_pose_close(&got.pose, &want, 1e-5, "pose");
        assert_near(got.curvature_per_m, -1.0 / r, 1e-5, "ĉ");
        assert_near(got.v_mps, v_l * (1.0 + q_f / r), 1e-5, "v_r");
        assert_near(got.omega_radps, -v_l / r, 1e-5, "ω_r");
        // And left of a right turn is outside: faster.
        let got = reference(
            &track,
            &Slot {
                along_m: p_f,
                left_m: 0.5,
            },
            v_l,
            &fit(),
        )
        .unwrap();
        assert_near(got.v_mps, v_l * (1.0 + 0.5 / r), 1e-5, "v_r outside");
    }

    #[test]
    fn a_straight_line_gives_the_slot_and_the_leaders_speed() {
        // The leader drove along a line at heading 0.3 in {g}, 1 cm per sample.
        let heading: f64 = 0.3;
        let (c, s) = (heading.cos(), heading.sin());
        let track: Vec<Pose2> = (0..400)
            .map(|i| {
                Pose2::new(
                    2.0 + 0.01 * i as f64 * c,
                    -1.0 + 0.01 * i as f64 * s,
                    heading,
                )
            })
            .collect();
        let newest = *track.last().unwrap();
        let slot = Slot {
            along_m: 1.234,
            left_m: -0.5,
        };
        let got = reference(&track, &slot, 0.3, &fit()).unwrap();
        let want = newest.compose(&Pose2::new(-1.234, -0.5, 0.0));
        assert_pose_close(&got.pose, &want, 1e-12, "pose");
        assert_near(got.curvature_per_m, 0.0, 1e-9, "ĉ");
        assert_near(got.v_mps, 0.3, 1e-9, "v_r");
        assert_near(got.omega_radps, 0.0, 1e-9, "ω_r");
    }

    #[test]
    fn a_short_track_gives_no_reference_yet() {
        let line = |n: usize| -> Vec<Pose2> {
            (0..n)
                .map(|i| Pose2::new(0.01 * i as f64, 0.0, 0.0))
                .collect()
        };
        let slot = Slot {
            along_m: 1.5,
            left_m: 0.5,
        };
        assert_eq!(reference(&[], &slot, 0.3, &fit()), None);
        assert_eq!(reference(&line(1), &slot, 0.3, &fit()), None);
        // 150 samples = 1.49 m of arc: not yet; 151 samples = 1.50 m: yes (the
        // oldest pose itself); from then on, always.
        assert_eq!(reference(&line(150), &slot, 0.3, &fit()), None);
        let edge = reference(&line(151), &slot, 0.3, &fit()).unwrap();
        assert_pose_close(&edge.pose, &Pose2::new(0.0, 0.5, 0.0), 1e-9, "oldest");
        assert!(reference(&line(152), &slot, 0.3, &fit()).is_some());
        // A leader that stands (every pose the same) never makes a track p_f long.
        let standing = vec![Pose2::new(1.0, 1.0, 0.2); 500];
        assert_eq!(reference(&standing, &slot, 0.0, &fit()), None);
        // … but p_f = 0 is the leader itself, with ĉ = 0 when nothing can be fitted.
        let beside = Slot {
            along_m: 0.0,
            left_m: 0.5,
        };
        let got = reference(&standing, &beside, 0.0, &fit()).unwrap();
        assert_eq!(got.curvature_per_m, 0.0);
        assert_pose_close(
            &got.pose,
            &Pose2::new(1.0, 1.0, 0.2).compose(&Pose2::new(0.0, 0.5, 0.0)),
            1e-12,
            "beside",
        );
    }

    #[test]
    fn non_finite_input_gives_no_reference() {
        let mut track: Vec<Pose2> = (0..300)
            .map(|i| Pose2::new(0.01 * i as f64, 0.0, 0.0))
            .collect();
        let slot = Slot {
            along_m: 1.0,
            left_m: 0.0,
        };
        assert_eq!(reference(&track, &slot, f64::NAN, &fit()), None);
        let bad = Slot {
            along_m: f64::INFINITY,
            left_m: 0.0,
        };
        assert_eq!(reference(&track, &bad, 0.3, &fit()), None);
        track[250].x = f64::NAN;
        assert_eq!(reference(&track, &slot, 0.3, &fit()), None);
    }

    #[test]
    fn duplicates_and_uneven_spacing_do_not_break_the_curvature() {
        // A circle sampled unevenly, with repeated poses (a leader that paused).
        let (v_l, r) = (0.3, 2.0);
        let mut track = Vec::new();
        let mut t = -10.0;
        let mut i = 0;
        while t <= 0.0 {
            let p = circle_pose(r, v_l, true, t);
            track.push(p);
            if i % 9 == 0 {
                track.push(p);
                track.push(p);
            }
            t += if i % 3 == 0 { 0.1 } else { 0.02 };
            i += 1;
        }
        let slot = Slot {
            along_m: 1.5,
            left_m: 0.5,
        };
        let got = reference(&track, &slot, v_l, &fit()).unwrap();
        assert_near(got.curvature_per_m, 1.0 / r, 1e-3, "ĉ");
        assert_near(got.omega_radps, v_l / r, 1e-3, "ω_r");
        // Two-sample fits at the ends of a coarse track still work.
        let coarse: Vec<Pose2> = (0..4)
            .map(|k| circle_pose(r, v_l, true, -(3 - k) as f64))
            .collect();
        let two = CurvatureFit {
            half_width_m: 0.0,
            min_samples: 2,
        };
        let got = reference(
            &coarse,
            &Slot {
                along_m: 0.45,
                left_m: 0.0,
            },
            v_l,
            &two,
        )
        .unwrap();
        assert_near(got.curvature_per_m, 1.0 / r, 2e-3, "two samples");
    }

    #[test]
    fn the_curvature_fit_averages_heading_noise() {
        // ±0.02 rad alternating heading error on a straight line at 1 cm spacing:
        // the thesis's two-sample difference would see ±4 1/m; the fit sees ~0.
        let track: Vec<Pose2> = (0..400)
            .map(|i| Pose2::new(0.01 * i as f64, 0.0, if i % 2 == 0 { 0.02 } else { -0.02 }))
            .collect();
        let got = reference(
            &track,
            &Slot {
                along_m: 1.5,
                left_m: 0.5,
            },
            0.3,
            &fit(),
        )
        .unwrap();
        assert!(got.curvature_per_m.abs() < 0.02, "{}", got.curvature_per_m);
    }

    #[test]
    fn headings_across_the_seam_are_unwrapped() {
        // A left circle whose headings pass through ±π at the reference point.
        let (v_l, r) = (0.3, 1.0);
        let follower = Pose2::IDENTITY;
        let n = 600;
        let track: Vec<Pose2> = (0..=n)
            .map(|i| {
                let s = (i as f64 - n as f64) * 0.01; // arc, newest at 0
                let phi = PI / 2.0 + 1.5 / r + s / r; // heading π at s = −1.5
                follower.between(&Pose2::new(r * phi.cos(), r * phi.sin(), phi + PI / 2.0))
            })
            .collect();
        let got = reference(
            &track,
            &Slot {
                along_m: 1.5,
                left_m: 0.0,
            },
            v_l,
            &fit(),
        )
        .unwrap();
        // Chords are shorter than arcs by Δs²/24R² (4e-6 here): 1.5 m of chords
        // reach 6e-6 m further back along the arc, so 6e-6 rad of heading.
        assert_near(angle_diff(got.pose.theta, PI), 0.0, 1e-5, "θ_r");
        assert_near(got.curvature_per_m, 1.0 / r, 1e-4, "ĉ");
    }

    #[test]
    fn the_reference_moves_continuously_with_the_leader() {
        // The leader on a line, 1 cm per sample, observed at several phases of a
        // sample: the reference point is exactly p_f behind each time.
        for k in 0..10 {
            let shift = 0.001 * k as f64;
            let mut track: Vec<Pose2> = (0..300)
                .map(|i| Pose2::new(0.01 * i as f64, 0.0, 0.0))
                .collect();
            track.push(Pose2::new(2.99 + shift + 0.001, 0.0, 0.0));
            let got = reference(
                &track,
                &Slot {
                    along_m: 1.0,
                    left_m: 0.0,
                },
                0.3,
                &fit(),
            )
            .unwrap();
            assert_near(got.pose.x, 1.99 + shift + 0.001, 1e-12, "x");
        }
    }

    #[test]
    fn params_parse_validate_and_reject_unknown_keys() {
        let p: Params = toml::from_str("slot_along_m = 1.5\nslot_left_m = 0.5").unwrap();
        p.validate().unwrap();
        assert_eq!(p.curvature_fit_half_width_m, 0.15);
        assert_eq!(p.curvature_fit_min_samples, 5);
        assert_eq!(p.leader_base_timeout_ns(), 500_000_000);
        assert_eq!(p.max_leader_pose_age_ns(), 500_000_000);
        assert_eq!(
            p.slot(),
            Slot {
                along_m: 1.5,
                left_m: 0.5
            }
        );
        assert!(
            toml::from_str::<Params>("slot_left_m = 0.5").is_err(),
            "p_f is required"
        );
        assert!(
            toml::from_str::<Params>("slot_along_m = 1.5\nslot_left_m = 0.5\np_f = 1").is_err()
        );
        for bad in [
            "slot_along_m = -0.1\nslot_left_m = 0.5",
            "slot_along_m = nan\nslot_left_m = 0.5",
            "slot_along_m = 1.0\nslot_left_m = inf",
            "slot_along_m = 1.0\nslot_left_m = 0.5\ncurvature_fit_half_width_m = -1.0",
            "slot_along_m = 1.0\nslot_left_m = 0.5\ncurvature_fit_min_samples = 1",
            "slot_along_m = 1.0\nslot_left_m = 0.5\nleader_base_timeout_ms = 0",
            "slot_along_m = 1.0\nslot_left_m = 0.5\nmax_leader_pose_age_ms = 0",
        ] {
            let p: Params = toml::from_str(bad).unwrap();
            assert!(p.validate().is_err(), "{bad}");
        }
    }

    proptest! {
        #[test]
        fn the_reference_is_frame_independent(
            tx in -5.0..5.0f64, ty in -5.0..5.0f64, tt in -3.2..3.2f64,
            p_f in 0.0..3.0f64, q_f in -1.0..1.0f64, r in 0.8..5.0f64, left: bool,
        ) {
            // The same path seen from another follower frame gives the same
            // reference, moved with it; v_r, ω_r and ĉ are unchanged.
            let a = Pose2::IDENTITY;
            let b = Pose2::new(tx, ty, tt);
            let ta = circle_track(r, 0.3, left, 12.0, &a);
            let tb = circle_track(r, 0.3, left, 12.0, &b);
            let slot = Slot { along_m: p_f, left_m: q_f };
            let ra = reference(&ta, &slot, 0.3, &fit()).unwrap();
            let rb = reference(&tb, &slot, 0.3, &fit()).unwrap();
            let moved = b.between(&ra.pose);
            prop_assert!((moved.x - rb.pose.x).abs() < 1e-9 && (moved.y - rb.pose.y).abs() < 1e-9);
            prop_assert!(angle_diff(moved.theta, rb.pose.theta).abs() < 1e-9);
            prop_assert!((ra.v_mps - rb.v_mps).abs() < 1e-8);
            prop_assert!((ra.omega_radps - rb.omega_radps).abs() < 1e-8);
            let sign = if left { 1.0 } else { -1.0 };
            prop_assert!((ra.curvature_per_m - sign / r).abs() < 1e-4, "{} vs {}", ra.curvature_per_m, sign / r);
        }
    }
}
