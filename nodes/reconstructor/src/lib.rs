//! Leader trajectory reconstruction, Algorithm 5.2 and eq. (5.20) (docs/algorithms.md §5).
//!
//! There is no global frame in chapter 5: the follower keeps the leader's recent
//! poses in its *own* body frame, and because that frame moves with the follower,
//! every stored pose is re-expressed each step with the follower's motion over the
//! step, x̃_f = f(0, û_w,f,k−1, 0), taken from its encoders without noise.
//!
//! - [`Odometry`] turns the `{r}/base` wheel speeds into x̃_f increments and hands
//!   over the motion between two estimates (or says it is unknown).
//! - [`TrackWindow`] is the window of k_w poses: re-express (5.20), drop the
//!   oldest, append the new estimate.
//!
//! `node.rs` is the glue; nothing here touches IPC or allocates after `new`.
//!
//! # Ports
//!
//! Node kind `reconstructor`, one per follower `{r}` (docs/architecture.md §2):
//!
//! | | topic | type |
//! |---|---|---|
//! | in, trigger | `{r}/leader_estimate` | [`RelativePoseEstimate`](interfaces::msg::RelativePoseEstimate) |
//! | in | `{r}/base` | [`BaseState`] |
//! | out | `{r}/leader_track`, once per estimate | [`LeaderTrack`] |

pub mod node;

use interfaces::geometry::Pose2;
use interfaces::msg::{BaseState, Header, LeaderTrack, SourceName};
use interfaces::robot_model::{DiffDrive, WheelSpeeds, diff_drive_step};
use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------------------------------
// Parameters
// ---------------------------------------------------------------------------------------

/// Parameters of the `reconstructor` node (`[process.<name>.params]`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// k_w, the number of poses kept (Algorithm 5.2), 2 ..= 1024
    /// ([`LeaderTrack::MAX_POSES`]). With `min_spacing_m` the window is at least
    /// k_w · min_spacing_m of path long, whatever the leader's speed.
    pub window_poses: usize,
    /// A new estimate closer than this to the pose before the newest replaces the
    /// newest instead of being appended, so a standing leader does not flood the
    /// window with duplicates (and the arc length with noise). 0 appends every one.
    pub min_spacing_m: f64,
    /// `{r}/base` samples further apart than this are a gap: its motion is the
    /// base's odometry across it if one run of the base's publisher sent both,
    /// else unknown (the window is cleared rather than re-expressed with a
    /// guess). A newest sample older than this at an estimate's stamp is a
    /// silent base: no track until it delivers again (see [`Odometry`]).
    pub max_odometry_gap_ms: u64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            window_poses: LeaderTrack::MAX_POSES,
            min_spacing_m: 0.005,
            max_odometry_gap_ms: 200,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("window_poses must be in 2..={max}, got {0}", max = LeaderTrack::MAX_POSES)]
    Window(usize),
    #[error("min_spacing_m must be finite and ≥ 0, got {0}")]
    Spacing(f64),
    #[error("max_odometry_gap_ms must be > 0")]
    Gap,
}

impl Params {
    pub fn validate(&self) -> Result<(), ParamsError> {
        if !(2..=LeaderTrack::MAX_POSES).contains(&self.window_poses) {
            return Err(ParamsError::Window(self.window_poses));
        }
        if !(self.min_spacing_m.is_finite() && self.min_spacing_m >= 0.0) {
            return Err(ParamsError::Spacing(self.min_spacing_m));
        }
        if self.max_odometry_gap_ms == 0 {
            return Err(ParamsError::Gap);
        }
        Ok(())
    }

    pub fn max_odometry_gap_ns(&self) -> u64 {
        self.max_odometry_gap_ms.saturating_mul(1_000_000)
    }
}

// ---------------------------------------------------------------------------------------
// The follower's own motion
// ---------------------------------------------------------------------------------------

/// x̃_f = f(0, û_w,f, 0) of eq. (5.20): the follower's body frame after `ts_s` with the
/// encoder wheel speeds held, as a pose in its body frame before (no noise: the
/// encoders are taken as they are).
#[inline]
pub fn follower_motion(drive: &DiffDrive, wheels: WheelSpeeds, ts_s: f64) -> Pose2 {
    diff_drive_step(
        &Pose2::IDENTITY,
        drive,
        wheels,
        WheelSpeeds::default(),
        ts_s,
    )
}

/// How many x̃_f increments wait for an estimate before the oldest are folded
/// together (only when estimates lag the base by this many samples).
const PENDING: usize = 64;

/// The follower's motion from its encoders, between the stamps at which the window
/// is re-expressed.
///
/// Each `{r}/base` sample carries the wheel speeds over the step that ends at its
/// stamp (the simulator and the driver both publish them so), so its increment is
/// `follower_motion(u_w, t_j − t_{j−1})` with t_{j−1} the stamp of the sample before.
/// [`Odometry::take_until`] composes the increments up to an estimate's stamp, oldest
/// first, and keeps any newer ones for the next estimate (in real time a base sample
/// of the next tick can arrive before this tick's estimate).
///
/// A gap between two samples longer than the bound (samples lost while this
/// process or the base's was stalled, a driver reconnecting, a simulator that
/// skipped steps) is bridged with the base's own integrated odometry,
/// `odom_{j−1}⁻¹ ⊕ odom_j`, when both samples come from one run of one publisher
/// (same source, sequence number increasing): that odometry is continuous
/// across the gap, so the leader's path stays valid in the follower's frame.
/// Otherwise the gap's motion is [`Motion::Unknown`] (so is the first sample's,
/// which has no predecessor), and the caller clears the window rather than
/// re-express it with a guess. While the newest sample is older than the bound
/// at the requested stamp the motion up to it is [`Motion::Late`]: nothing is
/// consumed, and the next call takes it whole once the base has delivered.
///
/// Limit: a base slower than the estimates (a real Pioneer's 10 Hz SIP against a
/// 30 Hz tick) has its motion applied when it arrives, up to one base period late.
/// In lockstep every base sample has the stamp of its tick, and the motion is exact.
#[derive(Debug, Clone)]
pub struct Odometry {
    drive: DiffDrive,
    max_gap_ns: u64,
    last: Option<LastBase>,
    /// Increments not yet taken, in stamp order: (stamp, x̃_f or unknown).
    ring: [(u64, Option<Pose2>); PENDING],
    head: usize,
    len: usize,
    /// The increments folded out of a full ring, composed in order.
    folded: Option<Pose2>,
    /// Base samples ignored because their stamp did not increase.
    out_of_order: u64,
    /// Gaps bridged with the base's odometry.
    bridged: u64,
}

/// What [`Odometry`] keeps of the newest base sample.
#[derive(Debug, Clone, Copy)]
struct LastBase {
    stamp_ns: u64,
    seq: u64,
    source: SourceName,
    odom: Pose2,
}

/// The follower's motion since the last [`Odometry::take_until`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Its body frame at the stamp, as a pose in its body frame at the last call.
    Known(Pose2),
    /// Not known: a gap the base's odometry does not bridge, or no sample
    /// before the first. The window must be cleared.
    Unknown,
    /// The newest base sample is older than the gap bound at the stamp: the
    /// base is late or silent. Nothing was taken; ask again when it delivers.
    Late,
}

impl Motion {
    /// The motion if known.
    pub fn known(self) -> Option<Pose2> {
        match self {
            Motion::Known(m) => Some(m),
            Motion::Unknown | Motion::Late => None,
        }
    }
}

impl Odometry {
    pub fn new(drive: DiffDrive, max_gap_ns: u64) -> Self {
        Self {
            drive,
            max_gap_ns,
            last: None,
            ring: [(0, None); PENDING],
            head: 0,
            len: 0,
            folded: Some(Pose2::IDENTITY),
            out_of_order: 0,
            bridged: 0,
        }
    }

    /// The stamp of the newest base sample received.
    pub fn newest_stamp(&self) -> Option<u64> {
        self.last.map(|l| l.stamp_ns)
    }

    /// Adds one `{r}/base` sample: the wheel speeds measured over the step ending
    /// at its stamp, and the base's odometry there. Returns false (and ignores
    /// it) if its stamp is not newer than the last one's.
    pub fn push(&mut self, base: &BaseState) -> bool {
        let stamp_ns = base.header.stamp_ns;
        let increment = match self.last {
            Some(last) if stamp_ns <= last.stamp_ns => {
                self.out_of_order += 1;
                return false;
            }
            Some(last) if stamp_ns - last.stamp_ns <= self.max_gap_ns => {
                let ts_s = (stamp_ns - last.stamp_ns) as f64 * 1e-9;
                Some(follower_motion(&self.drive, base.wheel_speeds, ts_s)).filter(Pose2::is_finite)
            }
            // A gap: bridged by the base's own odometry if it is the same run.
            Some(last) if last.source == base.header.source && base.header.seq > last.seq => {
                let across = last.odom.between(&base.odom);
                if across.is_finite() {
                    self.bridged += 1;
                }
                Some(across).filter(Pose2::is_finite)
            }
            // The first sample, or one of another run after a gap: over what
            // interval did it act, from where?
            _ => None,
        };
        self.last = Some(LastBase {
            stamp_ns,
            seq: base.header.seq,
            source: base.header.source,
            odom: base.odom,
        });
        if self.len == PENDING {
            let (_, oldest) = self.ring[self.head];
            self.folded = compose_known(self.folded, oldest);
            self.head = (self.head + 1) % PENDING;
            self.len -= 1;
        }
        self.ring[(self.head + self.len) % PENDING] = (stamp_ns, increment);
        self.len += 1;
        true
    }

    /// The follower's motion since the previous call, up to `stamp_ns`: the pose of
    /// its body frame at `stamp_ns` in its body frame at the previous call.
    /// Consumes the increments stamped ≤ `stamp_ns`, unless the motion is
    /// [`Motion::Late`].
    pub fn take_until(&mut self, stamp_ns: u64) -> Motion {
        let covered = self
            .last
            .is_some_and(|last| stamp_ns.saturating_sub(last.stamp_ns) <= self.max_gap_ns);
        if !covered {
            return Motion::Late;
        }
        let mut motion = self.folded;
        self.folded = Some(Pose2::IDENTITY);
        while self.len > 0 {
            let (stamp, increment) = self.ring[self.head];
            if stamp > stamp_ns {
                break;
            }
            motion = compose_known(motion, increment);
            self.head = (self.head + 1) % PENDING;
            self.len -= 1;
        }
        motion.map_or(Motion::Unknown, Motion::Known)
    }

    /// Stamp of the newest base sample seen.
    pub fn last_base_ns(&self) -> Option<u64> {
        self.newest_stamp()
    }

    /// Base samples ignored so far because their stamp did not increase.
    pub fn out_of_order(&self) -> u64 {
        self.out_of_order
    }

    /// Gaps between base samples bridged so far with the base's odometry.
    pub fn bridged(&self) -> u64 {
        self.bridged
    }
}

/// `a ⊕ b`, unknown if either is.
#[inline]
fn compose_known(a: Option<Pose2>, b: Option<Pose2>) -> Option<Pose2> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.compose(&b)),
        _ => None,
    }
}

// ---------------------------------------------------------------------------------------
// The window
// ---------------------------------------------------------------------------------------

/// What [`TrackWindow::step`] did with the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Appended {
    /// Appended as the newest pose (the oldest dropped if the window was full).
    Appended,
    /// Within `min_spacing_m` of the pose before the newest: replaced the newest.
    ReplacedNewest,
    /// Not stored: no valid estimate, a non-finite pose, or a stamp not newer than
    /// the newest pose's.
    Skipped,
}

/// What a [`TrackWindow::step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepOutcome {
    /// The follower's motion was unknown, so the window was cleared before the
    /// estimate was considered (it then holds at most that estimate).
    pub cleared: bool,
    pub appended: Appended,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WindowError {
    #[error(transparent)]
    Params(#[from] ParamsError),
}

/// The leader's last k_w poses in the current follower frame, oldest first
/// (Algorithm 5.2).
///
/// An invalid estimate (the filter not initialised, or a NaN) is not appended, but
/// the stored poses are still re-expressed: they remain the leader's past path, and
/// the reference generator can go on using it through a detection gap.
///
/// Storage is reserved for k_w poses in [`TrackWindow::new`] and never grows, so a
/// step does not allocate.
#[derive(Debug, Clone)]
pub struct TrackWindow {
    poses: Vec<Pose2>,
    stamps_ns: Vec<u64>,
    window: usize,
    min_spacing_m: f64,
}

impl TrackWindow {
    /// An empty window of `window` poses (k_w, 2 ..= [`LeaderTrack::MAX_POSES`]).
    pub fn new(window: usize, min_spacing_m: f64) -> Result<Self, WindowError> {
        Params {
            window_poses: window,
            min_spacing_m,
            ..Params::default()
        }
        .validate()?;
        Ok(Self {
            poses: Vec::with_capacity(window),
            stamps_ns: Vec::with_capacity(window),
            window,
            min_spacing_m,
        })
    }

    /// One step of Algorithm 5.2 at `stamp_ns`: re-express the stored poses with the
    /// follower's `motion` since the last step (eq. 5.20), or clear them if the
    /// motion is unknown (`None` or not finite); then append `estimate` (`None` =
    /// no valid estimate this step), dropping the oldest beyond k_w.
    pub fn step(
        &mut self,
        stamp_ns: u64,
        motion: Option<&Pose2>,
        estimate: Option<&Pose2>,
    ) -> StepOutcome {
        let cleared = match motion.filter(|m| m.is_finite()) {
            Some(m) => {
                self.reexpress(m);
                false
            }
            None => {
                let had = !self.is_empty();
                self.clear();
                had
            }
        };
        let appended = match estimate {
            Some(pose) => self.append(stamp_ns, pose),
            None => Appended::Skipped,
        };
        StepOutcome { cleared, appended }
    }

    /// eq. (5.20): x̂ ← R(θ̃_f)(x̂ − x̃_f) for every stored pose, where `motion` = x̃_f
    /// is the new follower frame in the old one. That is `x̃_f⁻¹ ⊕ x̂` =
    /// [`Pose2::between`], heading wrapped.
    pub fn reexpress(&mut self, motion: &Pose2) {
        for pose in &mut self.poses {
            *pose = motion.between(pose);
        }
    }

    /// Appends `pose` (the estimate of `stamp_ns`, in the current follower frame),
    /// dropping the oldest beyond k_w.
    ///
    /// Spacing rule: if the newest pose is closer than `min_spacing_m` to the one
    /// before it, it is provisional and `pose` replaces it; otherwise `pose` is
    /// appended. So every segment but the newest is at least `min_spacing_m` long,
    /// the newest pose is always the newest estimate (Algorithm 5.3 measures the arc
    /// from the leader's current pose), and a standing leader rewrites one entry.
    pub fn append(&mut self, stamp_ns: u64, pose: &Pose2) -> Appended {
        let newest_stamp = self.stamps_ns.last().copied();
        if !pose.is_finite() || newest_stamp.is_some_and(|s| stamp_ns <= s) {
            return Appended::Skipped;
        }
        let n = self.poses.len();
        if n >= 2 && distance(&self.poses[n - 1], &self.poses[n - 2]) < self.min_spacing_m {
            self.poses[n - 1] = *pose;
            self.stamps_ns[n - 1] = stamp_ns;
            return Appended::ReplacedNewest;
        }
        if n >= self.window {
            // Algorithm 5.2 step 1 (marginalisation); drain does not allocate.
            let k = n + 1 - self.window;
            self.poses.drain(..k);
            self.stamps_ns.drain(..k);
        }
        self.poses.push(*pose);
        self.stamps_ns.push(stamp_ns);
        Appended::Appended
    }

    /// Removes every pose.
    pub fn clear(&mut self) {
        self.poses.clear();
        self.stamps_ns.clear();
    }

    pub fn len(&self) -> usize {
        self.poses.len()
    }

    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// The poses, oldest first, in the current follower frame.
    pub fn poses(&self) -> &[Pose2] {
        &self.poses
    }

    /// The time of validity of each pose.
    pub fn stamps_ns(&self) -> &[u64] {
        &self.stamps_ns
    }

    /// k_w.
    pub fn capacity(&self) -> usize {
        self.window
    }

    /// Writes the window into `message` as a `{r}/leader_track` stamped `stamp_ns`
    /// (oldest first, the unused tail zero).
    pub fn fill_message(&self, stamp_ns: u64, message: &mut LeaderTrack) {
        message.clear();
        message.header = Header::new(stamp_ns);
        for (&stamp, pose) in self.stamps_ns.iter().zip(&self.poses) {
            // Cannot fail: len ≤ k_w ≤ MAX_POSES.
            let _ = message.push(stamp, *pose);
        }
    }
}

#[inline]
fn distance(a: &Pose2, b: &Pose2) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use interfaces::geometry::{angle_diff, rotation, wrap_angle};
    use interfaces::robot_model::BodyVelocity;
    use proptest::prelude::*;

    const TS_NS: u64 = 33_333_333;

    fn drive() -> DiffDrive {
        DiffDrive::new(0.4).unwrap()
    }

    fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
        (a.x - b.x).abs() <= tol
            && (a.y - b.y).abs() <= tol
            && angle_diff(a.theta, b.theta).abs() <= tol
    }

    fn assert_close(a: &Pose2, b: &Pose2, tol: f64, what: &str) {
        assert!(close(a, b, tol), "{what}: {a:?} != {b:?} (tol {tol})");
    }

    /// A `{r}/base` sample of the publisher "sim", its `seq`-th, with the
    /// odometry `odom` at `stamp`.
    fn base_at(stamp: u64, seq: u64, u: WheelSpeeds, odom: Pose2) -> BaseState {
        let header = Header {
            stamp_ns: stamp,
            seq,
            source: SourceName::new("sim").unwrap(),
        };
        BaseState::new(header, u, odom, BodyVelocity::default())
    }

    /// A `{r}/base` sample whose odometry is not used (no gap follows it).
    fn base(stamp: u64, u: WheelSpeeds) -> BaseState {
        base_at(stamp, stamp / 1000, u, Pose2::IDENTITY)
    }

    fn wheels(v: f64, omega: f64) -> WheelSpeeds {
        drive().wheels_from_body(BodyVelocity {
            v_mps: v,
            omega_radps: omega,
        })
    }

    #[test]
    fn follower_motion_is_f_of_the_origin() {
        let ts = 0.1;
        let straight = follower_motion(&drive(), wheels(0.5, 0.0), ts);
        assert_close(&straight, &Pose2::new(0.05, 0.0, 0.0), 1e-15, "straight");
        // A left turn on a circle of radius v/ω: chord of angle ωTs.
        let (v, w) = (0.4, 0.8);
        let turn = follower_motion(&drive(), wheels(v, w), ts);
        let r = v / w;
        let a = w * ts;
        assert_close(
            &turn,
            &Pose2::new(r * a.sin(), r * (1.0 - a.cos()), a),
            1e-12,
            "turn",
        );
    }

    #[test]
    fn reexpress_is_eq_5_20() {
        // x̂ ← R(θ̃_f)(x̂ − x̃_f), checked against the matrix of docs/algorithms.md §0.
        let motion = Pose2::new(0.03, -0.01, 0.05);
        let stored = [Pose2::new(1.0, 2.0, 3.1), Pose2::new(-0.5, 0.2, -3.1)];
        let mut w = TrackWindow::new(8, 0.0).unwrap();
        for (i, p) in stored.iter().enumerate() {
            w.append(i as u64 + 1, p);
        }
        w.reexpress(&motion);
        let r = rotation(motion.theta);
        for (got, x) in w.poses().iter().zip(&stored) {
            let d = [x.x - motion.x, x.y - motion.y, x.theta - motion.theta];
            let want = Pose2 {
                x: r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
                y: r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
                theta: wrap_angle(r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2]),
            };
            assert_close(got, &want, 1e-15, "eq. 5.20");
            assert!(got.theta > -core::f64::consts::PI && got.theta <= core::f64::consts::PI);
        }
    }

    /// Global truth of a leader and a follower driven by known, varying wheel speeds.
    struct Truth {
        leader: Vec<Pose2>,
        follower: Vec<Pose2>,
        /// The follower's wheel speeds over [t_{k−1}, t_k) (index 0: none, zero).
        follower_wheels: Vec<WheelSpeeds>,
    }

    fn simulate(steps: usize) -> Truth {
        let ts = TS_NS as f64 * 1e-9;
        let d = drive();
        let mut leader = vec![Pose2::new(1.0, 0.5, 0.3)];
        let mut follower = vec![Pose2::new(-1.0, -0.8, 1.2)];
        let mut follower_wheels = vec![WheelSpeeds::default()];
        for k in 1..steps {
            let t = k as f64;
            let ul = wheels(0.3 + 0.1 * (0.05 * t).sin(), 0.6 * (0.02 * t).sin());
            // The follower also reverses and spins in place for a while.
            let uf = if (100..130).contains(&k) {
                wheels(0.0, -0.9)
            } else if (200..220).contains(&k) {
                wheels(-0.2, 0.3)
            } else {
                wheels(0.25 + 0.1 * (0.03 * t).cos(), 0.5 * (0.04 * t).cos())
            };
            let l = diff_drive_step(&leader[k - 1], &d, ul, WheelSpeeds::default(), ts);
            let f = diff_drive_step(&follower[k - 1], &d, uf, WheelSpeeds::default(), ts);
            leader.push(l);
            follower.push(f);
            follower_wheels.push(uf);
        }
        Truth {
            leader,
            follower,
            follower_wheels,
        }
    }

    /// Runs the reconstruction on true relative poses and true encoder speeds; after
    /// every step, checks every stored pose against the true leader pose at its stamp
    /// expressed in the follower's *current* true frame.
    fn check_against_truth(window: usize, spacing: f64, valid: impl Fn(usize) -> bool) -> usize {
        let steps = 400;
        let truth = simulate(steps);
        let mut odometry = Odometry::new(drive(), 200_000_000);
        let mut w = TrackWindow::new(window, spacing).unwrap();
        let mut max_len = 0;
        for k in 0..steps {
            let t = k as u64 * TS_NS;
            assert!(odometry.push(&base(t, truth.follower_wheels[k])));
            let motion = odometry.take_until(t);
            // The first base sample has no interval: motion unknown, window empty anyway.
            assert_eq!(motion == Motion::Unknown, k == 0, "step {k}");
            let estimate = truth.follower[k].between(&truth.leader[k]);
            let out = w.step(t, motion.known().as_ref(), valid(k).then_some(&estimate));
            assert!(!out.cleared);
            assert!(w.len() <= window);
            max_len = max_len.max(w.len());
            let fk = &truth.follower[k];
            for (&stamp, pose) in w.stamps_ns().iter().zip(w.poses()) {
                let j = (stamp / TS_NS) as usize;
                assert_eq!(j as u64 * TS_NS, stamp);
                assert!(valid(j));
                let want = fk.between(&truth.leader[j]);
                assert_close(pose, &want, 1e-9, &format!("step {k}, pose of step {j}"));
            }
            if let Some(&newest) = w.stamps_ns().last()
                && valid(k)
            {
                assert_eq!(newest, t, "the newest pose is this step's estimate");
            }
            assert!(w.stamps_ns().windows(2).all(|s| s[0] < s[1]));
        }
        max_len
    }

    #[test]
    fn the_reconstructors_window_equals_a_direct_transform_of_the_true_track() {
        let len = check_against_truth(50, 0.0, |_| true);
        assert_eq!(len, 50, "the window fills to k_w and slides");
        // A full-size window, a detection gap of 40 steps and sporadic invalid
        // estimates: the stored poses are still exact, only the invalid ones missing.
        let len = check_against_truth(LeaderTrack::MAX_POSES, 0.0, |k| {
            !(150..190).contains(&k) && k % 7 != 3
        });
        assert!(len > 250, "{len}");
        // With a spacing rule the kept poses are still exact.
        check_against_truth(64, 0.02, |k| k % 5 != 0);
    }

    #[test]
    fn the_window_keeps_the_newest_k_w() {
        let mut w = TrackWindow::new(3, 0.0).unwrap();
        for k in 1..=5u64 {
            assert_eq!(
                w.append(k, &Pose2::new(k as f64, 0.0, 0.0)),
                Appended::Appended
            );
        }
        assert_eq!(w.stamps_ns(), &[3, 4, 5]);
        assert_eq!(w.poses()[0].x, 3.0);
        assert_eq!(w.capacity(), 3);
    }

    #[test]
    fn a_standing_leader_rewrites_the_newest_pose_only() {
        let mut w = TrackWindow::new(100, 0.01).unwrap();
        let mut x = 0.0;
        let mut stamp = 0;
        let mut next = |w: &mut TrackWindow, x: f64| {
            stamp += 1;
            w.append(stamp, &Pose2::new(x, 0.0, 0.0))
        };
        // Driving at 2 cm per step: every pose appended.
        for _ in 0..10 {
            x += 0.02;
            assert_eq!(next(&mut w, x), Appended::Appended);
        }
        // Standing (with a little jitter) for 200 steps: one pose is rewritten.
        assert_eq!(next(&mut w, x), Appended::Appended);
        for i in 0..200 {
            let jitter = if i % 2 == 0 { 0.001 } else { -0.001 };
            assert_eq!(next(&mut w, x + jitter), Appended::ReplacedNewest);
        }
        assert_eq!(w.len(), 11);
        assert_eq!(
            *w.stamps_ns().last().unwrap(),
            211,
            "the newest pose is the newest estimate"
        );
        // Moving on: appended again once the provisional pose is a spacing away.
        let mut appended = 0;
        for _ in 0..10 {
            x += 0.004;
            if next(&mut w, x) == Appended::Appended {
                appended += 1;
            }
        }
        assert!((3..=5).contains(&appended), "{appended}");
        let p = w.poses();
        for seg in p[..p.len() - 1].windows(2) {
            assert!(distance(&seg[0], &seg[1]) >= 0.01 - 1e-12, "{seg:?}");
        }
    }

    #[test]
    fn an_invalid_estimate_is_re_expressed_over_but_not_appended() {
        let mut w = TrackWindow::new(10, 0.0).unwrap();
        let motion = Pose2::new(0.1, 0.0, 0.0);
        w.step(1, Some(&Pose2::IDENTITY), Some(&Pose2::new(2.0, 0.0, 0.0)));
        let out = w.step(2, Some(&motion), None);
        assert_eq!(
            out,
            StepOutcome {
                cleared: false,
                appended: Appended::Skipped
            }
        );
        assert_eq!(w.len(), 1);
        assert_close(
            &w.poses()[0],
            &Pose2::new(1.9, 0.0, 0.0),
            1e-15,
            "re-expressed",
        );
        // NaN poses and stale stamps are not stored either.
        assert_eq!(
            w.append(3, &Pose2::new(f64::NAN, 0.0, 0.0)),
            Appended::Skipped
        );
        assert_eq!(w.append(1, &Pose2::new(1.0, 0.0, 0.0)), Appended::Skipped);
        assert_eq!(w.len(), 1);
    }

    #[test]
    fn unknown_motion_clears_the_window() {
        let mut w = TrackWindow::new(10, 0.0).unwrap();
        w.append(1, &Pose2::new(1.0, 0.0, 0.0));
        w.append(2, &Pose2::new(1.1, 0.0, 0.0));
        let out = w.step(3, None, Some(&Pose2::new(1.2, 0.0, 0.0)));
        assert!(out.cleared);
        assert_eq!(out.appended, Appended::Appended);
        assert_eq!(w.stamps_ns(), &[3]);
        let nan = Pose2::new(f64::NAN, 0.0, 0.0);
        assert!(w.step(4, Some(&nan), None).cleared);
        assert!(w.is_empty());
        assert!(!w.step(5, None, None).cleared, "nothing to clear");
    }

    #[test]
    fn the_message_holds_the_window_oldest_first() {
        let mut w = TrackWindow::new(4, 0.0).unwrap();
        let mut msg = LeaderTrack::empty();
        for k in 1..=6u64 {
            w.append(k * 10, &Pose2::new(k as f64, 1.0, 0.1));
        }
        w.fill_message(77, &mut msg);
        assert_eq!(msg.header.stamp_ns, 77);
        assert_eq!(msg.stamps_ns(), &[30, 40, 50, 60]);
        assert_eq!(msg.poses(), w.poses());
        // Refilling with a shorter window leaves the tail zero.
        w.clear();
        w.append(100, &Pose2::new(5.0, 5.0, 0.0));
        w.fill_message(100, &mut msg);
        assert_eq!(msg.len(), 1);
        assert_eq!(msg, {
            let mut m = LeaderTrack::empty();
            m.header = Header::new(100);
            m.push(100, Pose2::new(5.0, 5.0, 0.0)).unwrap();
            m
        });
    }

    #[test]
    fn odometry_composes_increments_up_to_the_stamp_and_keeps_later_ones() {
        let d = drive();
        let mut o = Odometry::new(d, 200_000_000);
        let ts = TS_NS as f64 * 1e-9;
        let u = [
            wheels(0.0, 0.0),
            wheels(0.3, 0.2),
            wheels(0.2, -0.5),
            wheels(0.4, 0.0),
        ];
        for (k, w) in u.iter().enumerate() {
            o.push(&base(k as u64 * TS_NS, *w));
        }
        assert_eq!(
            o.take_until(0),
            Motion::Unknown,
            "the first sample has no interval"
        );
        // Up to step 2: increments 1 and 2 composed in order; step 3 stays pending.
        let m = o.take_until(2 * TS_NS).known().unwrap();
        let want = follower_motion(&d, u[1], ts).compose(&follower_motion(&d, u[2], ts));
        assert_close(&m, &want, 1e-15, "composed");
        let m = o.take_until(3 * TS_NS).known().unwrap();
        assert_close(&m, &follower_motion(&d, u[3], ts), 1e-15, "kept for later");
        // Nothing new, still covered: no motion.
        assert_eq!(
            o.take_until(3 * TS_NS + 1000),
            Motion::Known(Pose2::IDENTITY)
        );
        // Out-of-order samples are ignored.
        assert!(!o.push(&base(3 * TS_NS, u[1])));
        assert_eq!(o.out_of_order(), 1);
        assert_eq!(o.last_base_ns(), Some(3 * TS_NS));
    }

    #[test]
    fn odometry_waits_through_silence_and_clears_over_a_gap_of_another_run() {
        let mut o = Odometry::new(drive(), 100_000_000);
        o.push(&base(0, wheels(0.1, 0.0)));
        o.push(&base(50_000_000, wheels(0.1, 0.0)));
        assert_eq!(
            o.take_until(50_000_000),
            Motion::Unknown,
            "the first sample is in there"
        );
        o.push(&base(100_000_000, wheels(0.1, 0.0)));
        assert!(o.take_until(100_000_000).known().is_some());
        // The base goes silent: at 250 ms the newest sample is 150 ms old. The
        // motion is late, not unknown, and nothing is lost by asking.
        assert!(o.take_until(200_000_000).known().is_some());
        assert_eq!(o.take_until(250_000_000), Motion::Late);
        // A restarted publisher (its sequence starts again) after the gap: over
        // what interval did its first sample act, from which origin?
        let restarted = base_at(300_000_000, 0, wheels(0.1, 0.0), Pose2::new(5.0, 0.0, 0.0));
        o.push(&restarted);
        assert_eq!(o.take_until(300_000_000), Motion::Unknown);
        o.push(&base_at(333_000_000, 1, wheels(0.1, 0.0), Pose2::IDENTITY));
        assert!(o.take_until(333_000_000).known().is_some());
        assert_eq!(o.bridged(), 0);
    }

    /// Issue 18: a stall (of this process, of the base's, of a simulator that
    /// skips steps) loses base samples; their motion is the base's odometry
    /// across the gap, and the window stays exact.
    #[test]
    fn a_gap_in_the_base_is_bridged_by_its_odometry_and_the_track_stays_exact() {
        let steps = 300;
        let truth = simulate(steps);
        // The base's odometry: the follower's true path in the frame it started in.
        let odom = |k: usize| truth.follower[0].between(&truth.follower[k]);
        let lost = 90..150; // 2 s of samples (and estimates) lost
        let mut odometry = Odometry::new(drive(), 200_000_000);
        let mut w = TrackWindow::new(LeaderTrack::MAX_POSES, 0.0).unwrap();
        for k in (0..steps).filter(|k| !lost.contains(k)) {
            let t = k as u64 * TS_NS;
            assert!(odometry.push(&base_at(t, k as u64, truth.follower_wheels[k], odom(k))));
            let motion = odometry.take_until(t);
            assert_eq!(motion == Motion::Unknown, k == 0, "step {k}");
            let estimate = truth.follower[k].between(&truth.leader[k]);
            assert!(!w.step(t, motion.known().as_ref(), Some(&estimate)).cleared);
            let fk = &truth.follower[k];
            for (&stamp, pose) in w.stamps_ns().iter().zip(w.poses()) {
                let j = (stamp / TS_NS) as usize;
                let want = fk.between(&truth.leader[j]);
                assert_close(pose, &want, 1e-9, &format!("step {k}, pose of step {j}"));
            }
        }
        assert_eq!(odometry.bridged(), 1);
        assert_eq!(w.len(), steps - lost.len());
    }

    #[test]
    fn odometry_folds_a_long_backlog_without_losing_motion() {
        let d = drive();
        let mut o = Odometry::new(d, 200_000_000);
        o.push(&base(0, WheelSpeeds::default()));
        o.take_until(0);
        let ts = TS_NS as f64 * 1e-9;
        let mut want = Pose2::IDENTITY;
        let n = 3 * PENDING + 5;
        for k in 1..=n {
            let u = wheels(0.3, 0.4 * (k as f64 * 0.1).sin());
            o.push(&base(k as u64 * TS_NS, u));
            want = want.compose(&follower_motion(&d, u, ts));
        }
        let got = o.take_until(n as u64 * TS_NS).known().unwrap();
        assert_close(&got, &want, 1e-12, "folded");
    }

    #[test]
    fn params_defaults_validate_and_reject_what_cannot_run() {
        let p: Params = toml::from_str("").unwrap();
        assert_eq!(p, Params::default());
        p.validate().unwrap();
        assert_eq!(p.max_odometry_gap_ns(), 200_000_000);
        let p: Params = toml::from_str("window_poses = 300\nmin_spacing_m = 0.0").unwrap();
        p.validate().unwrap();
        assert!(toml::from_str::<Params>("window = 3").is_err());
        for bad in [
            "window_poses = 1",
            "window_poses = 1025",
            "min_spacing_m = -0.1",
            "min_spacing_m = nan",
            "max_odometry_gap_ms = 0",
        ] {
            let p: Params = toml::from_str(bad).unwrap();
            assert!(p.validate().is_err(), "{bad}");
        }
        assert!(TrackWindow::new(0, 0.0).is_err());
    }

    proptest! {
        #[test]
        fn reexpressing_preserves_the_shape_of_the_track(
            pts in proptest::collection::vec((-5.0..5.0f64, -5.0..5.0f64, -4.0..4.0f64), 2..20),
            mx in -1.0..1.0f64, my in -1.0..1.0f64, mt in -3.0..3.0f64,
        ) {
            let mut w = TrackWindow::new(32, 0.0).unwrap();
            for (i, &(x, y, t)) in pts.iter().enumerate() {
                w.append(i as u64 + 1, &Pose2::new(x, y, t));
            }
            let before: Vec<Pose2> = w.poses().to_vec();
            let motion = Pose2::new(mx, my, mt);
            w.reexpress(&motion);
            // Rigid: relative poses between stored poses are unchanged, and composing
            // with the motion gives back the old frame's poses.
            for (a, b) in before.iter().zip(w.poses()) {
                prop_assert!(close(&motion.compose(b), a, 1e-9));
            }
            for i in 1..before.len() {
                let r0 = before[i - 1].between(&before[i]);
                let r1 = w.poses()[i - 1].between(&w.poses()[i]);
                prop_assert!(close(&r0, &r1, 1e-9));
            }
        }
    }
}
