//! Formation flexibility (Definition 5.1): the constant leader curvatures c at which
//! every robot of a formation can hold its slot within the limits (5.2), the leader
//! moving at a constant v_l > 0. Closed forms for the perfect-rigid, semi-perfect-
//! rigid (Theorem 5.1, eq. 5.16) and flexible (Theorem 5.2, eq. 5.17) formations,
//! and a brute force that derives each follower's steady motion from the kinematics
//! alone (finite differences of its position and heading), to check them against.
//!
//! A slot is (p, q): for the rigid formations the rectangular slot ˡp = (p_r, q_r) of
//! (5.4), p ahead of the leader; for the flexible one the curvilinear (p_f, q_f) of
//! (5.6, 5.7), p_f the arc length *behind* the leader (docs/algorithms.md §5), q left. The
//! theorems assume every robot has the same limits; the leader's own |v_l c| ≤ ω_max
//! is part of every set.
//!
//! Sets are unions of closed intervals. The one open end the theorem can produce
//! (B_j at c = 1/q when |v_min| > v_max and C_j does not admit that point) is moved
//! one ulp inwards.

use core::fmt;

use interfaces::robot_model::VelocityLimits;

/// Why the flexibility cannot be computed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum FlexibilityError {
    #[error("the leader speed must be finite and > 0 (Definition 5.1), got {0} m/s")]
    LeaderSpeed(f64),
    #[error("slot {0} is not finite")]
    Slot(usize),
}

/// A follower's slot (p, q) in metres (see the module docs for the two meanings).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slot {
    pub p_m: f64,
    pub q_m: f64,
}

/// A closed interval of curvatures [lo, hi] (1/m); `lo == hi` is a single point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    pub lo: f64,
    pub hi: f64,
}

/// A set of curvatures: sorted, disjoint, closed intervals.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CurvatureSet {
    intervals: Vec<Interval>,
}

impl CurvatureSet {
    pub fn empty() -> Self {
        Self::default()
    }

    /// Every curvature.
    pub fn all() -> Self {
        Self::interval(f64::NEG_INFINITY, f64::INFINITY)
    }

    /// [lo, hi]; empty if lo > hi or either is NaN.
    pub fn interval(lo: f64, hi: f64) -> Self {
        if lo <= hi {
            Self {
                intervals: vec![Interval { lo, hi }],
            }
        } else {
            Self::empty()
        }
    }

    pub fn point(c: f64) -> Self {
        Self::interval(c, c)
    }

    pub fn intervals(&self) -> &[Interval] {
        &self.intervals
    }

    pub fn is_empty(&self) -> bool {
        self.intervals.is_empty()
    }

    pub fn contains(&self, c: f64) -> bool {
        self.intervals.iter().any(|i| i.lo <= c && c <= i.hi)
    }

    /// True if every curvature of [lo, hi] is in the set.
    pub fn contains_interval(&self, lo: f64, hi: f64) -> bool {
        self.intervals.iter().any(|i| i.lo <= lo && hi <= i.hi)
    }

    pub fn union(&self, other: &CurvatureSet) -> CurvatureSet {
        let mut all: Vec<Interval> = self
            .intervals
            .iter()
            .chain(&other.intervals)
            .copied()
            .collect();
        all.sort_by(|a, b| a.lo.total_cmp(&b.lo));
        let mut out: Vec<Interval> = Vec::with_capacity(all.len());
        for i in all {
            match out.last_mut() {
                Some(last) if i.lo <= last.hi => last.hi = last.hi.max(i.hi),
                _ => out.push(i),
            }
        }
        CurvatureSet { intervals: out }
    }

    pub fn intersect(&self, other: &CurvatureSet) -> CurvatureSet {
        let mut out = Vec::new();
        for a in &self.intervals {
            for b in &other.intervals {
                let (lo, hi) = (a.lo.max(b.lo), a.hi.min(b.hi));
                if lo <= hi {
                    out.push(Interval { lo, hi });
                }
            }
        }
        CurvatureSet { intervals: out }.union(&CurvatureSet::empty())
    }

    /// True if `self ⊆ other`.
    pub fn is_subset_of(&self, other: &CurvatureSet) -> bool {
        self.intervals
            .iter()
            .all(|i| other.contains_interval(i.lo, i.hi))
    }

    /// The interval that contains straight-line motion (c = 0), if any.
    pub fn around_straight(&self) -> Option<Interval> {
        self.intervals
            .iter()
            .copied()
            .find(|i| i.lo <= 0.0 && 0.0 <= i.hi)
    }

    /// Every finite endpoint.
    pub fn endpoints(&self) -> impl Iterator<Item = f64> + '_ {
        self.intervals
            .iter()
            .flat_map(|i| [i.lo, i.hi])
            .filter(|c| c.is_finite())
    }
}

impl fmt::Display for CurvatureSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.intervals.is_empty() {
            return f.write_str("∅");
        }
        for (k, i) in self.intervals.iter().enumerate() {
            if k > 0 {
                f.write_str(" ∪ ")?;
            }
            if i.lo == i.hi {
                write!(f, "{{{:.4}}}", i.lo)?;
            } else {
                write!(f, "[{:.4}, {:.4}]", i.lo, i.hi)?;
            }
        }
        Ok(())
    }
}

fn check(slots: &[Slot], v_l: f64) -> Result<(), FlexibilityError> {
    if !(v_l.is_finite() && v_l > 0.0) {
        return Err(FlexibilityError::LeaderSpeed(v_l));
    }
    match slots
        .iter()
        .position(|s| !(s.p_m.is_finite() && s.q_m.is_finite()))
    {
        Some(i) => Err(FlexibilityError::Slot(i)),
        None => Ok(()),
    }
}

/// The leader's own admissible curvatures: |v_l c| ≤ ω_max, if v_l itself is within
/// (5.2) (else none). This is D_j of (5.16) and the |c| ≤ ω_max/v_l of (5.17).
pub fn leader_set(v_l: f64, limits: &VelocityLimits) -> CurvatureSet {
    if !(v_l > 0.0 && v_l <= limits.v_max_mps) {
        return CurvatureSet::empty();
    }
    let c = limits.omega_max_radps / v_l;
    CurvatureSet::interval(-c, c)
}

/// The real roots of (p² + q²) c² − 2 q c + 1 − v²/v_l² = 0, i.e. where
/// v_l √(p²c² + (1 − qc)²) = |v| (Theorem 5.1's c_{1,2}, or c'_{1,2} with v = v_min).
fn speed_roots(slot: Slot, v_l: f64, v: f64) -> Option<(f64, f64)> {
    let (p, q) = (slot.p_m, slot.q_m);
    let n = p * p + q * q;
    let disc = v_l * v_l * q * q - n * (v_l * v_l - v * v);
    if disc < 0.0 {
        return None;
    }
    let root = disc.sqrt();
    Some(((v_l * q - root) / (v_l * n), (v_l * q + root) / (v_l * n)))
}

/// A_j ∪ B_j ∪ C_j of Theorem 5.1 for one follower (D_j is the leader's set).
pub fn semi_rigid_slot(slot: Slot, v_l: f64, limits: &VelocityLimits) -> CurvatureSet {
    let (p, q) = (slot.p_m, slot.q_m);
    if p == 0.0 && q == 0.0 {
        // On the leader: v_f = v_l at every curvature.
        return if v_l >= limits.v_min_mps && v_l <= limits.v_max_mps {
            CurvatureSet::all()
        } else {
            CurvatureSet::empty()
        };
    }
    // C_j: c = 1/q, where v_f = v_l |p/q|.
    let c_admits = q != 0.0 && v_l * (p / q).abs() <= limits.v_max_mps;
    let c_set = if c_admits {
        CurvatureSet::point(1.0 / q)
    } else {
        CurvatureSet::empty()
    };
    // A_j: c_1 ≤ c ≤ c_2 with q c < 1 (forward, v_f > 0 ≥ v_min). Its closure at 1/q
    // is admissible exactly when C_j admits it (same speed), so close it there.
    let a = match speed_roots(slot, v_l, limits.v_max_mps) {
        None => CurvatureSet::empty(),
        Some((c1, c2)) => {
            if q > 0.0 {
                CurvatureSet::interval(c1, c2.min(1.0 / q))
            } else if q < 0.0 {
                CurvatureSet::interval(c1.max(1.0 / q), c2)
            } else {
                CurvatureSet::interval(c1, c2)
            }
        }
    };
    let a = if c_admits {
        a
    } else {
        // The point 1/q itself is excluded (q c < 1 is strict).
        a.intersect(&excluding(1.0 / q, q))
    };
    // B_j: c'_1 ≤ c ≤ c'_2 with q c > 1 (backward, v_f < 0 ≤ v_max).
    let b = match (q != 0.0, speed_roots(slot, v_l, limits.v_min_mps)) {
        (true, Some((c1, c2))) => {
            let edge = 1.0 / q;
            let (lo, hi) = if q > 0.0 {
                (c1.max(edge), c2)
            } else {
                (c1, c2.min(edge))
            };
            let b = CurvatureSet::interval(lo, hi);
            if c_admits {
                b
            } else {
                b.intersect(&excluding(edge, q))
            }
        }
        _ => CurvatureSet::empty(),
    };
    a.union(&b).union(&c_set)
}

/// ℝ without the point `edge` = 1/q on the side where the interval of q c < 1 or
/// q c > 1 would touch it: both sides, as two closed half-lines one ulp away.
fn excluding(edge: f64, q: f64) -> CurvatureSet {
    if q == 0.0 || !edge.is_finite() {
        return CurvatureSet::all();
    }
    CurvatureSet::interval(f64::NEG_INFINITY, edge.next_down())
        .union(&CurvatureSet::interval(edge.next_up(), f64::INFINITY))
}

/// The slot set of Theorem 5.2 for one follower: v_f = v_l (1 − q c) ∈ [v_min, v_max].
pub fn flexible_slot(slot: Slot, v_l: f64, limits: &VelocityLimits) -> CurvatureSet {
    let q = slot.q_m;
    let (v_min, v_max) = (limits.v_min_mps, limits.v_max_mps);
    if q > 0.0 {
        CurvatureSet::interval((v_l - v_max) / (v_l * q), (v_l - v_min) / (v_l * q))
    } else if q < 0.0 {
        CurvatureSet::interval((v_l - v_min) / (v_l * q), (v_l - v_max) / (v_l * q))
    } else if v_l >= v_min && v_l <= v_max {
        CurvatureSet::all()
    } else {
        CurvatureSet::empty()
    }
}

/// F_spr of Theorem 5.1, eq. (5.16).
pub fn semi_perfect_rigid(
    slots: &[Slot],
    v_l: f64,
    limits: &VelocityLimits,
) -> Result<CurvatureSet, FlexibilityError> {
    check(slots, v_l)?;
    Ok(slots.iter().fold(leader_set(v_l, limits), |set, s| {
        set.intersect(&semi_rigid_slot(*s, v_l, limits))
    }))
}

/// F_f of Theorem 5.2, eq. (5.17).
pub fn flexible(
    slots: &[Slot],
    v_l: f64,
    limits: &VelocityLimits,
) -> Result<CurvatureSet, FlexibilityError> {
    check(slots, v_l)?;
    Ok(slots.iter().fold(leader_set(v_l, limits), |set, s| {
        set.intersect(&flexible_slot(*s, v_l, limits))
    }))
}

/// F_pr: {0} (if straight motion is admissible) unless every p = 0, when holding the
/// leader's heading costs nothing and F_pr = F_spr (thesis §5.2.1).
pub fn perfect_rigid(
    slots: &[Slot],
    v_l: f64,
    limits: &VelocityLimits,
) -> Result<CurvatureSet, FlexibilityError> {
    let semi = semi_perfect_rigid(slots, v_l, limits)?;
    if slots.iter().all(|s| s.p_m == 0.0) {
        Ok(semi)
    } else {
        Ok(semi.intersect(&CurvatureSet::point(0.0)))
    }
}

/// Which formation a set or a brute-force check is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Formation {
    PerfectRigid,
    SemiPerfectRigid,
    Flexible,
}

impl Formation {
    pub const ALL: [Formation; 3] = [
        Formation::PerfectRigid,
        Formation::SemiPerfectRigid,
        Formation::Flexible,
    ];

    /// The closed form of this formation.
    pub fn closed_form(
        self,
        slots: &[Slot],
        v_l: f64,
        limits: &VelocityLimits,
    ) -> Result<CurvatureSet, FlexibilityError> {
        match self {
            Formation::PerfectRigid => perfect_rigid(slots, v_l, limits),
            Formation::SemiPerfectRigid => semi_perfect_rigid(slots, v_l, limits),
            Formation::Flexible => flexible(slots, v_l, limits),
        }
    }
}

/// A follower's steady motion while the leader drives a circle of curvature c at v_l,
/// from finite differences of the follower's position and heading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerMotion {
    /// Forward speed along its heading (m/s).
    pub v_mps: f64,
    /// Turn rate (rad/s).
    pub omega_radps: f64,
    /// Speed across its heading (m/s): 0 for a motion a unicycle can make.
    pub lateral_mps: f64,
    /// θ_f − θ_l (rad).
    pub relative_heading_rad: f64,
}

/// Position and heading of the leader after driving arc length `s` on a circle of
/// curvature `c` from the origin, heading +x.
fn on_circle(c: f64, s: f64) -> ([f64; 2], f64) {
    let th = c * s;
    if c == 0.0 {
        ([s, 0.0], 0.0)
    } else {
        ([th.sin() / c, (1.0 - th.cos()) / c], th)
    }
}

/// Forward, lateral and turn rates of a pose trajectory, by central differences at 0.
fn differentiate(pose_at: impl Fn(f64) -> ([f64; 2], f64)) -> (f64, f64, f64, f64) {
    const H: f64 = 1e-5;
    let (p1, th1) = pose_at(H);
    let (p0, th0) = pose_at(-H);
    let (_, th_now) = pose_at(0.0);
    let vel = [(p1[0] - p0[0]) / (2.0 * H), (p1[1] - p0[1]) / (2.0 * H)];
    let omega = interfaces::geometry::angle_diff(th1, th0) / (2.0 * H);
    let (s, c) = th_now.sin_cos();
    (
        vel[0] * c + vel[1] * s,
        -vel[0] * s + vel[1] * c,
        omega,
        th_now,
    )
}

/// The semi-perfect-rigid follower at rectangular slot (p, q), heading by (5.12):
/// θ_f = θ_l + arctan(p c/(1 − q c)) (arctan, not atan2; ±π/2 at q c = 1, 0 when
/// both vanish).
pub fn rigid_follower_motion(slot: Slot, c: f64, v_l: f64) -> FollowerMotion {
    let (p, q) = (slot.p_m, slot.q_m);
    let (num, den) = (p * c, 1.0 - q * c);
    let offset = if den != 0.0 {
        (num / den).atan()
    } else if num != 0.0 {
        num.signum() * core::f64::consts::FRAC_PI_2
    } else {
        0.0
    };
    let pose_at = |t: f64| {
        let (pl, th) = on_circle(c, v_l * t);
        let (s, co) = th.sin_cos();
        (
            [pl[0] + p * co - q * s, pl[1] + p * s + q * co],
            th + offset,
        )
    };
    let (v, lateral, omega, _) = differentiate(pose_at);
    FollowerMotion {
        v_mps: v,
        omega_radps: omega,
        lateral_mps: lateral,
        relative_heading_rad: offset,
    }
}

/// The flexible follower at curvilinear slot (p_f, q_f): on the leader's path p_f
/// behind, offset q_f to its left, with the path's heading there (Algorithm 5.3).
pub fn flexible_follower_motion(slot: Slot, c: f64, v_l: f64) -> FollowerMotion {
    let (p, q) = (slot.p_m, slot.q_m);
    let pose_at = |t: f64| {
        let (pl, th) = on_circle(c, v_l * t - p);
        let (s, co) = th.sin_cos();
        ([pl[0] - q * s, pl[1] + q * co], th)
    };
    let (v, lateral, omega, _) = differentiate(pose_at);
    FollowerMotion {
        v_mps: v,
        omega_radps: omega,
        lateral_mps: lateral,
        relative_heading_rad: 0.0,
    }
}

/// (5.2) for one motion, with a relative tolerance for the finite differences.
fn within(limits: &VelocityLimits, v: f64, omega: f64) -> bool {
    const TOL: f64 = 1e-7;
    v >= limits.v_min_mps - TOL
        && v <= limits.v_max_mps + TOL
        && omega.abs() <= limits.omega_max_radps + TOL
}

/// Brute force of Definition 5.1 at one curvature: every robot's steady motion from
/// the kinematics, checked against (5.2).
pub fn admissible_by_kinematics(
    formation: Formation,
    slots: &[Slot],
    c: f64,
    v_l: f64,
    limits: &VelocityLimits,
) -> bool {
    if !within(limits, v_l, v_l * c) {
        return false;
    }
    slots.iter().all(|s| {
        let m = match formation {
            Formation::PerfectRigid | Formation::SemiPerfectRigid => {
                rigid_follower_motion(*s, c, v_l)
            }
            Formation::Flexible => flexible_follower_motion(*s, c, v_l),
        };
        let heading_ok = formation != Formation::PerfectRigid || m.relative_heading_rad == 0.0;
        heading_ok && within(limits, m.v_mps, m.omega_radps)
    })
}

/// The outcome of comparing a closed form with the brute force on a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GridCheck {
    /// Grid points evaluated.
    pub points: usize,
    /// Points compared (those not within `margin` of an endpoint of the closed form).
    pub compared: usize,
    /// Curvatures where the two disagree.
    pub mismatches: Vec<f64>,
}

/// Compares `formation`'s closed form with [`admissible_by_kinematics`] at `n + 1`
/// evenly spaced curvatures over [−c_max, c_max], skipping points within `margin` of
/// an endpoint of the closed form (where rounding decides).
pub fn grid_check(
    formation: Formation,
    slots: &[Slot],
    v_l: f64,
    limits: &VelocityLimits,
    c_max: f64,
    n: usize,
    margin: f64,
) -> Result<GridCheck, FlexibilityError> {
    let set = formation.closed_form(slots, v_l, limits)?;
    let mut check = GridCheck {
        points: 0,
        compared: 0,
        mismatches: Vec::new(),
    };
    for i in 0..=n {
        let c = -c_max + 2.0 * c_max * i as f64 / n.max(1) as f64;
        check.points += 1;
        if set.endpoints().any(|e| (e - c).abs() <= margin) {
            continue;
        }
        check.compared += 1;
        if set.contains(c) != admissible_by_kinematics(formation, slots, c, v_l, limits) {
            check.mismatches.push(c);
        }
    }
    Ok(check)
}

/// What `echelon flexibility` prints: the three sets for one formation.
#[derive(Debug, Clone, PartialEq)]
pub struct FlexibilityReport {
    pub v_l_mps: f64,
    pub limits: VelocityLimits,
    pub slots: Vec<(String, Slot)>,
    pub perfect_rigid: CurvatureSet,
    pub semi_perfect_rigid: CurvatureSet,
    pub flexible: CurvatureSet,
}

impl FlexibilityReport {
    pub fn new(
        slots: Vec<(String, Slot)>,
        v_l_mps: f64,
        limits: VelocityLimits,
    ) -> Result<Self, FlexibilityError> {
        let plain: Vec<Slot> = slots.iter().map(|(_, s)| *s).collect();
        Ok(Self {
            perfect_rigid: perfect_rigid(&plain, v_l_mps, &limits)?,
            semi_perfect_rigid: semi_perfect_rigid(&plain, v_l_mps, &limits)?,
            flexible: flexible(&plain, v_l_mps, &limits)?,
            v_l_mps,
            limits,
            slots,
        })
    }
}

/// "left 1.140 m, right 1.015 m": the tightest turns reachable from straight motion.
fn radii(set: &CurvatureSet) -> String {
    let r = |c: f64| {
        if c == 0.0 {
            "none".to_owned()
        } else if c.is_infinite() {
            "0 m (on the spot)".to_owned()
        } else {
            format!("{:.3} m", 1.0 / c.abs())
        }
    };
    match set.around_straight() {
        Some(i) if i.lo == 0.0 && i.hi == 0.0 => "straight only".to_owned(),
        Some(i) => format!("left {}, right {}", r(i.hi), r(i.lo)),
        None => "straight motion not admissible".to_owned(),
    }
}

impl fmt::Display for FlexibilityReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "formation flexibility (Definition 5.1) at leader speed v_l = {:.3} m/s",
            self.v_l_mps
        )?;
        writeln!(
            f,
            "limits (5.2): v in [{:.3}, {:.3}] m/s, |omega| <= {:.3} rad/s",
            self.limits.v_min_mps, self.limits.v_max_mps, self.limits.omega_max_radps
        )?;
        let slots: Vec<String> = self
            .slots
            .iter()
            .map(|(n, s)| format!("{n} ({:.3}, {:.3})", s.p_m, s.q_m))
            .collect();
        writeln!(f, "slots (p, q) in m: {}", slots.join(", "))?;
        writeln!(
            f,
            "admissible constant leader curvature c (1/m), tightest turns:"
        )?;
        for (name, set) in [
            ("perfect rigid", &self.perfect_rigid),
            ("semi-perfect rigid (Thm 5.1)", &self.semi_perfect_rigid),
            ("flexible (Thm 5.2)", &self.flexible),
        ] {
            writeln!(f, "  {name:<29} {:<24} {}", set.to_string(), radii(set))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p3at() -> VelocityLimits {
        VelocityLimits::new(-1.2, 1.2, 5.235988).unwrap()
    }

    const V_L: f64 = 0.4;

    fn slot(p: f64, q: f64) -> Slot {
        Slot { p_m: p, q_m: q }
    }

    /// Closed form vs brute force over a grid wider than the leader's own limit, for
    /// every formation: no disagreement away from the endpoints, and the sets are
    /// neither empty nor everything (so the comparison means something).
    fn assert_grid_agrees(slots: &[Slot], limits: &VelocityLimits, v_l: f64) {
        let c_max = 1.2 * limits.omega_max_radps / v_l;
        for formation in Formation::ALL {
            let check = grid_check(formation, slots, v_l, limits, c_max, 20_000, 1e-6).unwrap();
            assert!(
                check.mismatches.is_empty(),
                "{formation:?} {slots:?}: closed form and brute force disagree at {:?}",
                &check.mismatches[..check.mismatches.len().min(5)]
            );
            assert!(check.compared > check.points / 2, "{check:?}");
        }
    }

    #[test]
    fn closed_forms_match_the_brute_force_for_every_kind_of_slot() {
        let limits = p3at();
        for slots in [
            vec![slot(1.5, 0.5)],                  // q > 0
            vec![slot(3.0, -0.5)],                 // q < 0
            vec![slot(2.0, 0.0)],                  // q = 0
            vec![slot(0.0, 1.0)],                  // p = 0
            vec![slot(0.0, -0.7)],                 // p = 0, q < 0
            vec![slot(-1.0, 0.8)],                 // p < 0
            vec![slot(0.3, 2.0)],                  // reaches c = 1/q with small p
            vec![slot(1.5, 0.5), slot(3.0, -0.5)], // Table 5.1
        ] {
            assert_grid_agrees(&slots, &limits, V_L);
        }
        // Asymmetric limits (slow reverse) and a faster leader.
        let slow_reverse = VelocityLimits::new(-0.3, 1.0, 2.0).unwrap();
        for slots in [
            vec![slot(0.5, 1.0)],
            vec![slot(0.0, 0.6)],
            vec![slot(1.0, -1.0)],
        ] {
            assert_grid_agrees(&slots, &slow_reverse, 0.7);
        }
        // |v_min| > v_max: B_j is open at 1/q where C_j does not admit it.
        let fast_reverse = VelocityLimits::new(-1.5, 0.8, 3.0).unwrap();
        for slots in [vec![slot(0.5, 1.0)], vec![slot(0.2, -0.5)]] {
            assert_grid_agrees(&slots, &fast_reverse, 0.5);
        }
    }

    #[test]
    fn the_rigid_heading_of_5_12_is_nonholonomic() {
        for s in [
            slot(1.5, 0.5),
            slot(3.0, -0.5),
            slot(0.0, 1.0),
            slot(2.0, 0.0),
        ] {
            for c in [-3.0, -0.5, 0.0, 0.7, 1.9, 2.5] {
                let m = rigid_follower_motion(s, c, V_L);
                assert!(m.lateral_mps.abs() < 1e-6, "{s:?} c = {c}: {m:?}");
                assert!((m.omega_radps - V_L * c).abs() < 1e-6);
                let m = flexible_follower_motion(s, c, V_L);
                assert!(m.lateral_mps.abs() < 1e-6, "{s:?} c = {c}: {m:?}");
                assert!((m.v_mps - V_L * (1.0 - s.q_m * c)).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn table_5_1_sets() {
        let slots = [slot(1.5, 0.5), slot(3.0, -0.5)];
        let limits = p3at();
        let flex = flexible(&slots, V_L, &limits).unwrap();
        // f1: [(0.4 − 1.2)/0.2, (0.4 + 1.2)/0.2] = [−4, 8]; f2: [−8, 4]; |c| ≤ 13.09.
        assert_eq!(flex.intervals().len(), 1);
        let i = flex.intervals()[0];
        assert!(
            (i.lo + 4.0).abs() < 1e-12 && (i.hi - 4.0).abs() < 1e-12,
            "{flex}"
        );
        let semi = semi_perfect_rigid(&slots, V_L, &limits).unwrap();
        // f2 binds: c = (−0.2 ∓ √11.88)/3.7.
        let root = 11.88f64.sqrt();
        let expected = CurvatureSet::interval((-0.2 - root) / 3.7, (-0.2 + root) / 3.7);
        assert_eq!(semi.intervals().len(), 1);
        let (i, e) = (semi.intervals()[0], expected.intervals()[0]);
        assert!(
            (i.lo - e.lo).abs() < 1e-12 && (i.hi - e.hi).abs() < 1e-12,
            "{semi}"
        );
        assert!(semi.is_subset_of(&flex));
        assert_eq!(
            perfect_rigid(&slots, V_L, &limits).unwrap(),
            CurvatureSet::point(0.0)
        );
        // f1 alone: A_1 = [−1.6, 2.0] ends exactly at 1/q = 2 where v_f = v_max.
        let f1 = semi_rigid_slot(slot(1.5, 0.5), V_L, &limits);
        assert_eq!(f1.intervals().len(), 1);
        assert!((f1.intervals()[0].lo + 1.6).abs() < 1e-12);
        assert!((f1.intervals()[0].hi - 2.0).abs() < 1e-12);
    }

    #[test]
    fn semi_rigid_is_within_flexible_and_equal_when_every_p_is_zero() {
        let limits = p3at();
        for slots in [
            vec![slot(1.5, 0.5), slot(3.0, -0.5)],
            vec![slot(0.5, 2.0), slot(4.0, 0.3), slot(-2.0, -1.0)],
            vec![slot(1.0, 0.0)],
        ] {
            let semi = semi_perfect_rigid(&slots, V_L, &limits).unwrap();
            let flex = flexible(&slots, V_L, &limits).unwrap();
            assert!(semi.is_subset_of(&flex), "{semi} ⊄ {flex}");
        }
        let zero_p = [slot(0.0, 0.5), slot(0.0, -1.0)];
        let semi = semi_perfect_rigid(&zero_p, V_L, &limits).unwrap();
        let flex = flexible(&zero_p, V_L, &limits).unwrap();
        assert_eq!(semi.intervals().len(), 1);
        let (a, b) = (semi.intervals()[0], flex.intervals()[0]);
        assert!((a.lo - b.lo).abs() < 1e-12 && (a.hi - b.hi).abs() < 1e-12);
        // With every p = 0 the perfect rigid formation is as flexible.
        assert_eq!(perfect_rigid(&zero_p, V_L, &limits).unwrap(), semi);
    }

    #[test]
    fn sets_combine_as_sets() {
        let a = CurvatureSet::interval(-1.0, 1.0).union(&CurvatureSet::point(3.0));
        let b = CurvatureSet::interval(0.5, 4.0);
        assert_eq!(
            a.intersect(&b).intervals(),
            &[Interval { lo: 0.5, hi: 1.0 }, Interval { lo: 3.0, hi: 3.0 }]
        );
        assert_eq!(
            CurvatureSet::interval(0.0, 1.0)
                .union(&CurvatureSet::interval(1.0, 2.0))
                .intervals(),
            &[Interval { lo: 0.0, hi: 2.0 }]
        );
        assert!(CurvatureSet::interval(2.0, 1.0).is_empty());
        assert_eq!(a.to_string(), "[-1.0000, 1.0000] ∪ {3.0000}");
        assert_eq!(CurvatureSet::empty().to_string(), "∅");
    }

    #[test]
    fn bad_inputs_are_refused_and_a_too_fast_leader_has_no_set() {
        let limits = p3at();
        assert_eq!(
            flexible(&[], 0.0, &limits),
            Err(FlexibilityError::LeaderSpeed(0.0))
        );
        assert_eq!(
            flexible(&[slot(f64::NAN, 0.0)], 0.4, &limits),
            Err(FlexibilityError::Slot(0))
        );
        assert!(
            flexible(&[slot(1.0, 0.5)], 1.3, &limits)
                .unwrap()
                .is_empty()
        );
        // No followers: the leader's own turn-rate limit.
        let alone = flexible(&[], 0.4, &limits).unwrap();
        assert!(alone.contains_interval(-13.0, 13.0) && !alone.contains(13.1));
    }

    #[test]
    fn the_report_prints_the_three_sets() {
        let report = FlexibilityReport::new(
            vec![
                ("f1".into(), slot(1.5, 0.5)),
                ("f2".into(), slot(3.0, -0.5)),
            ],
            V_L,
            p3at(),
        )
        .unwrap();
        let text = report.to_string();
        assert!(text.contains("[-4.0000, 4.0000]"), "{text}");
        assert!(text.contains("{0.0000}"), "{text}");
        assert!(text.contains("left 0.250 m, right 0.250 m"), "{text}");
        assert!(text.contains("straight only"), "{text}");
    }
}
