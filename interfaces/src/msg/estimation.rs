//! Estimation and reference messages: the particle filter's relative pose, the
//! reconstructed leader track, the reference of Algorithm 5.3, localisation, and the
//! virtual leader of chapter 3.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Serialize, Serializer};

use super::bits;
use super::{CapacityError, Covariance3, Header, message};
use crate::geometry::Pose2;

const ZERO_COV: Covariance3 = [[0.0; 3]; 3];

// ---------------------------------------------------------------------------------------
// RelativePoseEstimate
// ---------------------------------------------------------------------------------------

/// The estimated pose of the leader in the follower's body frame, ᶠx_l,
/// `{r}/leader_estimate`: published by the estimator (particle filter, Algorithm 5.1)
/// once per tick, with or without a detection (a detection gap is not an error).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/RelativePoseEstimate/v1")]
pub struct RelativePoseEstimate {
    pub header: Header,
    /// Weighted mean of the particles; heading by the circular mean (Alg. 5.1 step 5).
    pub pose: Pose2,
    /// Weighted covariance of the particles (heading deviations wrapped).
    pub covariance: Covariance3,
    /// N_eff = 1/Σ q_m² of this step, before any resampling (Alg. 5.1 step 4).
    pub n_eff: f64,
    /// The number of particles L.
    pub particles: u32,
    flags: u32,
}

message!(
    RelativePoseEstimate,
    "echelon/RelativePoseEstimate/v1",
    size = 160,
    fields = [header, pose, covariance, n_eff, particles, flags]
);

impl RelativePoseEstimate {
    /// The filter is initialised and `pose` is an estimate.
    pub const VALID: u32 = 1 << 0;
    /// The leader's wheel speeds (`{leader}/base`) were older than their staleness
    /// bound, so the time update of (5.19) used the last known ones.
    pub const LEADER_INPUT_STALE: u32 = 1 << 1;
    /// A detection was fused in this step (Alg. 5.1 step 3).
    pub const MEASUREMENT_UPDATED: u32 = 1 << 2;

    /// No estimate (e.g. before the first detection initialised the filter).
    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            pose: Pose2::IDENTITY,
            covariance: ZERO_COV,
            n_eff: 0.0,
            particles: 0,
            flags: 0,
        }
    }

    /// A valid estimate with the other flags clear.
    pub fn new(
        header: Header,
        pose: Pose2,
        covariance: Covariance3,
        n_eff: f64,
        particles: u32,
    ) -> Self {
        Self {
            header,
            pose,
            covariance,
            n_eff,
            particles,
            flags: Self::VALID,
        }
    }

    #[inline]
    pub fn flags(&self) -> u32 {
        self.flags
    }
    #[inline]
    pub fn is_valid(&self) -> bool {
        bits::get(self.flags, Self::VALID)
    }
    #[inline]
    pub fn leader_input_stale(&self) -> bool {
        bits::get(self.flags, Self::LEADER_INPUT_STALE)
    }
    #[inline]
    pub fn measurement_updated(&self) -> bool {
        bits::get(self.flags, Self::MEASUREMENT_UPDATED)
    }
    pub fn set_valid(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::VALID, on);
    }
    pub fn set_leader_input_stale(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::LEADER_INPUT_STALE, on);
    }
    pub fn set_measurement_updated(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::MEASUREMENT_UPDATED, on);
    }
}

impl Default for RelativePoseEstimate {
    fn default() -> Self {
        Self::empty()
    }
}

#[derive(Serialize)]
#[serde(rename = "RelativePoseEstimate")]
struct RelativePoseEstimateJson<'a> {
    header: &'a Header,
    valid: bool,
    pose: &'a Pose2,
    covariance: &'a Covariance3,
    n_eff: f64,
    particles: u32,
    leader_input_stale: bool,
    measurement_updated: bool,
}

/// Flags as named booleans.
impl Serialize for RelativePoseEstimate {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        RelativePoseEstimateJson {
            header: &self.header,
            valid: self.is_valid(),
            pose: &self.pose,
            covariance: &self.covariance,
            n_eff: self.n_eff,
            particles: self.particles,
            leader_input_stale: self.leader_input_stale(),
            measurement_updated: self.measurement_updated(),
        }
        .serialize(s)
    }
}

// ---------------------------------------------------------------------------------------
// LeaderTrack
// ---------------------------------------------------------------------------------------

/// The leader's recent path, all poses in the *current* follower frame,
/// `{r}/leader_track`: published by the reconstructor once per tick (Algorithm 5.2,
/// eq. 5.20), oldest pose first. Pose `i < len()` is the estimate of time
/// `stamps_ns()[i]`. Entries at and beyond `len()` are always zero.
///
/// v2: the poses come last, so the unused part of a track is one run of zero
/// bytes at the end of the message, which the recorder leaves out of the file
/// (v1 had the stamps last).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/LeaderTrack/v2")]
pub struct LeaderTrack {
    pub header: Header,
    count: u32,
    reserved: u32,
    stamps_ns: [u64; LeaderTrack::MAX_POSES],
    poses: [Pose2; LeaderTrack::MAX_POSES],
}

message!(
    LeaderTrack,
    "echelon/LeaderTrack/v2",
    size = 32824,
    fields = [header, count, reserved, stamps_ns, poses]
);

impl LeaderTrack {
    /// The window capacity k_w: 1024 poses (34 s at Ts = 33.3 ms).
    pub const MAX_POSES: usize = 1024;

    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            count: 0,
            reserved: 0,
            poses: [Pose2::IDENTITY; Self::MAX_POSES],
            stamps_ns: [0; Self::MAX_POSES],
        }
    }

    /// Number of poses (clamped to the capacity, whatever arrived).
    #[inline]
    pub fn len(&self) -> usize {
        (self.count as usize).min(Self::MAX_POSES)
    }

    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The poses, oldest first.
    #[inline]
    pub fn poses(&self) -> &[Pose2] {
        &self.poses[..self.len()]
    }

    /// The poses, for re-expressing them in place after a follower motion (5.20).
    #[inline]
    pub fn poses_mut(&mut self) -> &mut [Pose2] {
        let n = self.len();
        &mut self.poses[..n]
    }

    /// The time of validity of each pose (ns on the stack clock).
    #[inline]
    pub fn stamps_ns(&self) -> &[u64] {
        &self.stamps_ns[..self.len()]
    }

    /// `(stamp_ns, pose)` pairs, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = (u64, Pose2)> + '_ {
        self.stamps_ns()
            .iter()
            .copied()
            .zip(self.poses().iter().copied())
    }

    /// Appends the newest pose.
    pub fn push(&mut self, stamp_ns: u64, pose: Pose2) -> Result<(), CapacityError> {
        let n = self.len();
        if n == Self::MAX_POSES {
            return Err(CapacityError::TooMany {
                requested: n + 1,
                capacity: Self::MAX_POSES,
            });
        }
        self.poses[n] = pose;
        self.stamps_ns[n] = stamp_ns;
        self.count = n as u32 + 1;
        Ok(())
    }

    /// Drops the `k` oldest poses (all of them if `k ≥ len()`), the sliding window of
    /// Algorithm 5.2.
    pub fn drop_oldest(&mut self, k: usize) {
        let n = self.len();
        let k = k.min(n);
        self.poses.copy_within(k..n, 0);
        self.stamps_ns.copy_within(k..n, 0);
        self.poses[n - k..n].fill(Pose2::IDENTITY);
        self.stamps_ns[n - k..n].fill(0);
        self.count = (n - k) as u32;
    }

    /// Removes every pose.
    pub fn clear(&mut self) {
        self.drop_oldest(Self::MAX_POSES);
    }
}

impl Default for LeaderTrack {
    fn default() -> Self {
        Self::empty()
    }
}

struct Prefix<'a, T>(&'a [T]);

impl<T: Serialize> Serialize for Prefix<'_, T> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0)
    }
}

#[derive(Serialize)]
#[serde(rename = "LeaderTrack")]
struct LeaderTrackJson<'a> {
    header: &'a Header,
    count: usize,
    poses: Prefix<'a, Pose2>,
    stamps_ns: Prefix<'a, u64>,
}

/// Only the used prefix.
impl Serialize for LeaderTrack {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        LeaderTrackJson {
            header: &self.header,
            count: self.len(),
            poses: Prefix(self.poses()),
            stamps_ns: Prefix(self.stamps_ns()),
        }
        .serialize(s)
    }
}

// ---------------------------------------------------------------------------------------
// Reference
// ---------------------------------------------------------------------------------------

/// The follower's reference ᶠx_r in its own body frame with its feed-forward v_r, ω_r,
/// `{r}/reference`: published by the reference generator (Algorithm 5.3) once per tick.
/// Until the leader track is p_f long there is no reference, and the message says so
/// ([`Reference::is_valid`] false); the controller decides what to do.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/Reference/v1")]
pub struct Reference {
    pub header: Header,
    /// ᶠx_r: the reference pose in the follower frame (the error e of (5.21)).
    pub pose: Pose2,
    /// v_r = v_l (1 − q_f ĉ) (m/s).
    pub v_mps: f64,
    /// ω_r = v_l ĉ (rad/s; docs/algorithms.md §5 Note, not the printed v_r ĉ).
    pub omega_radps: f64,
    /// ĉ, the estimated curvature of the leader's path at the slot's arc point (1/m).
    pub curvature_per_m: f64,
    flags: u32,
    reserved: u32,
}

message!(
    Reference,
    "echelon/Reference/v1",
    size = 104,
    fields = [
        header,
        pose,
        v_mps,
        omega_radps,
        curvature_per_m,
        flags,
        reserved
    ]
);

impl Reference {
    /// The fields hold a reference.
    pub const VALID: u32 = 1 << 0;

    /// "No reference yet".
    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            pose: Pose2::IDENTITY,
            v_mps: 0.0,
            omega_radps: 0.0,
            curvature_per_m: 0.0,
            flags: 0,
            reserved: 0,
        }
    }

    /// "No reference yet", stamped.
    pub const fn none(header: Header) -> Self {
        let mut r = Self::empty();
        r.header = header;
        r
    }

    /// A valid reference.
    pub const fn new(
        header: Header,
        pose: Pose2,
        v_mps: f64,
        omega_radps: f64,
        curvature_per_m: f64,
    ) -> Self {
        Self {
            header,
            pose,
            v_mps,
            omega_radps,
            curvature_per_m,
            flags: Self::VALID,
            reserved: 0,
        }
    }

    #[inline]
    pub fn is_valid(&self) -> bool {
        bits::get(self.flags, Self::VALID)
    }

    #[inline]
    pub fn flags(&self) -> u32 {
        self.flags
    }
}

impl Default for Reference {
    fn default() -> Self {
        Self::empty()
    }
}

#[derive(Serialize)]
#[serde(rename = "Reference")]
struct ReferenceJson<'a> {
    header: &'a Header,
    valid: bool,
    pose: &'a Pose2,
    v_mps: f64,
    omega_radps: f64,
    curvature_per_m: f64,
}

impl Serialize for Reference {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        ReferenceJson {
            header: &self.header,
            valid: self.is_valid(),
            pose: &self.pose,
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
            curvature_per_m: self.curvature_per_m,
        }
        .serialize(s)
    }
}

// ---------------------------------------------------------------------------------------
// LocalisationPose
// ---------------------------------------------------------------------------------------

/// A robot's global pose with its covariance, `{r}/pose`: the localisation stand-in
/// (the AMCL of chapter 3's experiment), published by the simulator as truth plus noise
/// (docs/algorithms.md §3); the virtual-structure controller consumes it. Re-published for the
/// neighbours as `fleet/{n}/pose`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("echelon/LocalisationPose/v1")]
pub struct LocalisationPose {
    pub header: Header,
    /// The robot's pose in `{g}`.
    pub pose: Pose2,
    pub covariance: Covariance3,
}

message!(
    LocalisationPose,
    "echelon/LocalisationPose/v1",
    size = 144,
    fields = [header, pose, covariance]
);

// ---------------------------------------------------------------------------------------
// FormationReference
// ---------------------------------------------------------------------------------------

/// The virtual leader of chapter 3, `fleet/reference`: x_d = (x_d, y_d, θ_d) in `{g}`
/// moving as a unicycle with (v, ω), published by the virtual-leader process once per
/// tick. Each robot's slot is p_d,i = [x_d, y_d]ᵀ + R'(θ_d)ᵀ ˡp_i (docs/algorithms.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("echelon/FormationReference/v1")]
pub struct FormationReference {
    pub header: Header,
    /// x_d in `{g}`.
    pub pose: Pose2,
    /// Forward speed of the virtual leader (m/s).
    pub v_mps: f64,
    /// Yaw rate of the virtual leader (rad/s).
    pub omega_radps: f64,
    /// ṗ_d = v [cos θ_d, sin θ_d] in `{g}` (m/s), for convenience.
    pub position_rate_mps: [f64; 2],
}

message!(
    FormationReference,
    "echelon/FormationReference/v1",
    size = 104,
    fields = [header, pose, v_mps, omega_radps, position_rate_mps]
);

impl FormationReference {
    /// A reference moving as a unicycle with (v, ω); fills `position_rate_mps`.
    pub fn new(header: Header, pose: Pose2, v_mps: f64, omega_radps: f64) -> Self {
        let (s, c) = pose.theta.sin_cos();
        Self {
            header,
            pose,
            v_mps,
            omega_radps,
            position_rate_mps: [v_mps * c, v_mps * s],
        }
    }
}
