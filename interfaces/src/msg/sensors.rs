//! Driver-level messages: what the hokuyo, zed and pioneer drivers (or the simulator in
//! their place) publish, and the command the base driver consumes.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Serialize, Serializer};

use super::bits;
use super::{CapacityError, Header, message};
use crate::geometry::Pose2;
use crate::robot_model::{BodyVelocity, DiffDrive, WheelSpeeds};

// ---------------------------------------------------------------------------------------
// LaserScan
// ---------------------------------------------------------------------------------------

const VALID_WORDS: usize = LaserScan::MAX_BEAMS.div_ceil(32);

/// One planar laser scan, `{r}/scan`. Published by the hokuyo driver (UTM-30LX: 1081
/// beams over 270°) or by the simulator.
///
/// Beam `i < len()` points at `angle_min_rad + i · angle_increment_rad` in the laser
/// frame (x forward, counter-clockwise positive) and was measured at
/// `header.stamp_ns + i · time_increment_s`: the header stamp is the time of beam 0.
/// A beam is either valid with a finite range, or invalid. An invalid beam is
/// *clear* when its range is +∞: it saw no echo within `range_max_m`, so nothing
/// is there out to that range (REP 117's convention); any other invalid beam (an
/// error code, a failed beam) says nothing about what is there. Beams at and
/// beyond `len()` are always zero and invalid, so the bytes of a message depend
/// only on its content.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/LaserScan/v1")]
pub struct LaserScan {
    pub header: Header,
    /// Angle of beam 0 in the laser frame (rad).
    pub angle_min_rad: f64,
    /// Angle between consecutive beams (rad, > 0 for counter-clockwise scanning).
    pub angle_increment_rad: f64,
    /// Shortest range the sensor reports (m).
    pub range_min_m: f64,
    /// Longest range the sensor reports (m).
    pub range_max_m: f64,
    /// Time between consecutive beams (s).
    pub time_increment_s: f64,
    /// Time between consecutive scans (s).
    pub scan_period_s: f64,
    count: u32,
    valid_bits: [u32; VALID_WORDS],
    ranges_m: [f32; LaserScan::MAX_BEAMS],
}

message!(
    LaserScan,
    "echelon/LaserScan/v1",
    size = 6040,
    fields = [
        header,
        angle_min_rad,
        angle_increment_rad,
        range_min_m,
        range_max_m,
        time_increment_s,
        scan_period_s,
        count,
        valid_bits,
        ranges_m,
    ]
);

/// A valid beam of a [`LaserScan`], as yielded by [`LaserScan::valid_beams`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beam {
    pub index: usize,
    pub angle_rad: f64,
    pub range_m: f64,
}

impl LaserScan {
    /// The capacity: 1440 beams (the UTM-30LX needs 1081).
    pub const MAX_BEAMS: usize = 1440;

    /// An empty scan (no beams, all zero).
    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            angle_min_rad: 0.0,
            angle_increment_rad: 0.0,
            range_min_m: 0.0,
            range_max_m: 0.0,
            time_increment_s: 0.0,
            scan_period_s: 0.0,
            count: 0,
            valid_bits: [0; VALID_WORDS],
            ranges_m: [0.0; Self::MAX_BEAMS],
        }
    }

    /// Number of beams (clamped to the capacity, whatever arrived).
    #[inline]
    pub fn len(&self) -> usize {
        (self.count as usize).min(Self::MAX_BEAMS)
    }

    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sets the number of beams. New beams start invalid with range 0; beams beyond
    /// `n` are cleared.
    pub fn set_len(&mut self, n: usize) -> Result<(), CapacityError> {
        if n > Self::MAX_BEAMS {
            return Err(CapacityError::TooMany {
                requested: n,
                capacity: Self::MAX_BEAMS,
            });
        }
        self.ranges_m[n..].fill(0.0);
        let (word, bit) = (n / 32, n % 32);
        if word < VALID_WORDS {
            self.valid_bits[word] &= (1u32 << bit) - 1;
            self.valid_bits[word + 1..].fill(0);
        }
        self.count = n as u32; // n ≤ 1440
        Ok(())
    }

    /// Removes every beam (keeps the metadata).
    pub fn clear(&mut self) {
        self.ranges_m.fill(0.0);
        self.valid_bits.fill(0);
        self.count = 0;
    }

    /// Sets beam `i < len()`. The beam is valid only if `valid` and `range_m` is finite.
    pub fn set(&mut self, i: usize, range_m: f32, valid: bool) -> Result<(), CapacityError> {
        let len = self.len();
        if i >= len {
            return Err(CapacityError::IndexOutOfRange { index: i, len });
        }
        self.ranges_m[i] = range_m;
        let mask = 1u32 << (i % 32);
        if valid && range_m.is_finite() {
            self.valid_bits[i / 32] |= mask;
        } else {
            self.valid_bits[i / 32] &= !mask;
        }
        Ok(())
    }

    /// Appends a beam (see [`LaserScan::set`]).
    pub fn push(&mut self, range_m: f32, valid: bool) -> Result<(), CapacityError> {
        let len = self.len();
        if len == Self::MAX_BEAMS {
            return Err(CapacityError::TooMany {
                requested: len + 1,
                capacity: Self::MAX_BEAMS,
            });
        }
        self.count = len as u32 + 1;
        self.set(len, range_m, valid)
    }

    /// True if beam `i` exists and is valid.
    #[inline]
    pub fn is_valid(&self, i: usize) -> bool {
        i < self.len() && self.valid_bits[i / 32] & (1u32 << (i % 32)) != 0
    }

    /// Marks beam `i < len()` clear: no echo within `range_max_m`.
    pub fn set_clear(&mut self, i: usize) -> Result<(), CapacityError> {
        self.set(i, f32::INFINITY, false)
    }

    /// True if beam `i` exists and saw no echo within range (see the type's docs).
    #[inline]
    pub fn is_clear(&self, i: usize) -> bool {
        i < self.len() && !self.is_valid(i) && self.ranges_m[i] == f32::INFINITY
    }

    /// True if beam `i` exists and says what is in its direction: an echo, or
    /// none within range. A failed beam or an error code does not.
    #[inline]
    pub fn sees(&self, i: usize) -> bool {
        self.is_valid(i) || self.is_clear(i)
    }

    /// The range of beam `i` if it exists and is valid.
    #[inline]
    pub fn range_m(&self, i: usize) -> Option<f32> {
        if self.is_valid(i) {
            Some(self.ranges_m[i])
        } else {
            None
        }
    }

    /// The raw ranges of the beams, valid or not (check [`LaserScan::is_valid`]).
    #[inline]
    pub fn ranges_m(&self) -> &[f32] {
        &self.ranges_m[..self.len()]
    }

    /// The angle of beam `i` in the laser frame (rad, not wrapped).
    #[inline]
    pub fn angle_rad(&self, i: usize) -> f64 {
        self.angle_min_rad + i as f64 * self.angle_increment_rad
    }

    /// The valid beams, in order.
    pub fn valid_beams(&self) -> impl Iterator<Item = Beam> + '_ {
        (0..self.len()).filter_map(move |i| {
            self.range_m(i).map(|r| Beam {
                index: i,
                angle_rad: self.angle_rad(i),
                range_m: f64::from(r),
            })
        })
    }
}

impl Default for LaserScan {
    fn default() -> Self {
        Self::empty()
    }
}

/// The used beams as a JSON array, `null` for an invalid beam.
struct BeamRanges<'a>(&'a LaserScan);

impl Serialize for BeamRanges<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq((0..self.0.len()).map(|i| self.0.range_m(i)))
    }
}

#[derive(Serialize)]
#[serde(rename = "LaserScan")]
struct LaserScanJson<'a> {
    header: &'a Header,
    angle_min_rad: f64,
    angle_increment_rad: f64,
    range_min_m: f64,
    range_max_m: f64,
    time_increment_s: f64,
    scan_period_s: f64,
    count: usize,
    ranges_m: BeamRanges<'a>,
}

/// Only the used beams, invalid ones as `null`.
impl Serialize for LaserScan {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        LaserScanJson {
            header: &self.header,
            angle_min_rad: self.angle_min_rad,
            angle_increment_rad: self.angle_increment_rad,
            range_min_m: self.range_min_m,
            range_max_m: self.range_max_m,
            time_increment_s: self.time_increment_s,
            scan_period_s: self.scan_period_s,
            count: self.len(),
            ranges_m: BeamRanges(self),
        }
        .serialize(s)
    }
}

// ---------------------------------------------------------------------------------------
// LeaderDetection
// ---------------------------------------------------------------------------------------

/// The leader as seen by the camera, in the follower's body frame: `{r}/leader_detection`,
/// published by the zed adapter (or the simulator) once per camera frame, also when
/// nothing was seen (then every field is absent). Measurement y of eq. (5.3):
/// ρ (4.2), α = atan2(ỹ, x̃) (4.2), ᶠθ_l = θ_l − θ_f.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/LeaderDetection/v1")]
pub struct LeaderDetection {
    pub header: Header,
    range_m: f64,
    bearing_rad: f64,
    relative_heading_rad: f64,
    confidence: f32,
    present: u32,
}

message!(
    LeaderDetection,
    "echelon/LeaderDetection/v1",
    size = 80,
    fields = [
        header,
        range_m,
        bearing_rad,
        relative_heading_rad,
        confidence,
        present
    ]
);

impl LeaderDetection {
    /// Presence bit of the range ρ.
    pub const RANGE: u32 = 1 << 0;
    /// Presence bit of the bearing α.
    pub const BEARING: u32 = 1 << 1;
    /// Presence bit of the relative heading ᶠθ_l.
    pub const HEADING: u32 = 1 << 2;

    /// A frame without a detection.
    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            range_m: 0.0,
            bearing_rad: 0.0,
            relative_heading_rad: 0.0,
            confidence: 0.0,
            present: 0,
        }
    }

    /// A detection; each value is present only if `Some` and finite. `confidence` is
    /// clamped to [0, 1] (NaN → 0).
    pub fn new(
        header: Header,
        range_m: Option<f64>,
        bearing_rad: Option<f64>,
        relative_heading_rad: Option<f64>,
        confidence: f32,
    ) -> Self {
        let mut d = Self::empty();
        d.header = header;
        d.set_range_m(range_m);
        d.set_bearing_rad(bearing_rad);
        d.set_relative_heading_rad(relative_heading_rad);
        d.set_confidence(confidence);
        d
    }

    fn put(value: &mut f64, present: &mut u32, bit: u32, v: Option<f64>) {
        match v {
            Some(x) if x.is_finite() => {
                *value = x;
                bits::set(present, bit, true);
            }
            _ => {
                *value = 0.0;
                bits::set(present, bit, false);
            }
        }
    }

    /// ρ = ‖ᶠp_l‖ (m).
    #[inline]
    pub fn range_m(&self) -> Option<f64> {
        bits::opt(self.present, Self::RANGE, self.range_m)
    }
    /// α = atan2(ᶠy_l, ᶠx_l) (rad).
    #[inline]
    pub fn bearing_rad(&self) -> Option<f64> {
        bits::opt(self.present, Self::BEARING, self.bearing_rad)
    }
    /// ᶠθ_l = θ_l − θ_f (rad).
    #[inline]
    pub fn relative_heading_rad(&self) -> Option<f64> {
        bits::opt(self.present, Self::HEADING, self.relative_heading_rad)
    }
    /// Detector confidence in [0, 1] (0 when nothing was seen).
    #[inline]
    pub fn confidence(&self) -> f32 {
        self.confidence
    }
    /// The raw presence bits.
    #[inline]
    pub fn present(&self) -> u32 {
        self.present
    }
    /// True if range and bearing are present (a position fix, what chapter 4 needs).
    #[inline]
    pub fn has_position(&self) -> bool {
        self.range_m().is_some() && self.bearing_rad().is_some()
    }

    pub fn set_range_m(&mut self, v: Option<f64>) {
        Self::put(&mut self.range_m, &mut self.present, Self::RANGE, v);
    }
    pub fn set_bearing_rad(&mut self, v: Option<f64>) {
        Self::put(&mut self.bearing_rad, &mut self.present, Self::BEARING, v);
    }
    pub fn set_relative_heading_rad(&mut self, v: Option<f64>) {
        Self::put(
            &mut self.relative_heading_rad,
            &mut self.present,
            Self::HEADING,
            v,
        );
    }
    pub fn set_confidence(&mut self, c: f32) {
        self.confidence = if c.is_nan() { 0.0 } else { c.clamp(0.0, 1.0) };
    }
}

impl Default for LeaderDetection {
    fn default() -> Self {
        Self::empty()
    }
}

#[derive(Serialize)]
#[serde(rename = "LeaderDetection")]
struct LeaderDetectionJson<'a> {
    header: &'a Header,
    range_m: Option<f64>,
    bearing_rad: Option<f64>,
    relative_heading_rad: Option<f64>,
    confidence: f32,
}

/// Absent values as `null`.
impl Serialize for LeaderDetection {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        LeaderDetectionJson {
            header: &self.header,
            range_m: self.range_m(),
            bearing_rad: self.bearing_rad(),
            relative_heading_rad: self.relative_heading_rad(),
            confidence: self.confidence,
        }
        .serialize(s)
    }
}

// ---------------------------------------------------------------------------------------
// BaseState
// ---------------------------------------------------------------------------------------

/// The state of a mobile base, `{r}/base`: published by the pioneer driver once per SIP
/// (or the simulator once per step). Also read across robots: the estimator of a
/// follower takes the leader's measured wheel speeds u_w,l from `{leader}/base` (5.19).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/BaseState/v1")]
pub struct BaseState {
    pub header: Header,
    /// Measured wheel rim speeds (encoders).
    pub wheel_speeds: WheelSpeeds,
    /// Integrated wheel odometry: the base's pose in its odometry frame (the pose at
    /// driver start is the origin). Drifts; never a global pose.
    pub odom: Pose2,
    /// Body velocity as reported by the base (B · wheel_speeds on the simulator).
    pub velocity: BodyVelocity,
    battery_v: f32,
    flags: u32,
}

message!(
    BaseState,
    "echelon/BaseState/v1",
    size = 112,
    fields = [header, wheel_speeds, odom, velocity, battery_v, flags]
);

impl BaseState {
    /// The motors are powered and accept commands.
    pub const MOTORS_ENABLED: u32 = 1 << 0;
    /// An emergency stop is active.
    pub const ESTOP: u32 = 1 << 1;
    /// A wheel is stalled.
    pub const STALLED: u32 = 1 << 2;
    /// `battery_v` holds a reading.
    pub const BATTERY_PRESENT: u32 = 1 << 3;

    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            wheel_speeds: WheelSpeeds {
                left_mps: 0.0,
                right_mps: 0.0,
            },
            odom: Pose2::IDENTITY,
            velocity: BodyVelocity {
                v_mps: 0.0,
                omega_radps: 0.0,
            },
            battery_v: 0.0,
            flags: 0,
        }
    }

    /// A state with all flags clear and no battery reading.
    pub fn new(
        header: Header,
        wheel_speeds: WheelSpeeds,
        odom: Pose2,
        velocity: BodyVelocity,
    ) -> Self {
        Self {
            header,
            wheel_speeds,
            odom,
            velocity,
            ..Self::empty()
        }
    }

    /// The raw flag bits.
    #[inline]
    pub fn flags(&self) -> u32 {
        self.flags
    }
    #[inline]
    pub fn motors_enabled(&self) -> bool {
        bits::get(self.flags, Self::MOTORS_ENABLED)
    }
    #[inline]
    pub fn estop(&self) -> bool {
        bits::get(self.flags, Self::ESTOP)
    }
    #[inline]
    pub fn stalled(&self) -> bool {
        bits::get(self.flags, Self::STALLED)
    }
    /// Battery voltage (V), if the base reports one (the simulator does not).
    #[inline]
    pub fn battery_v(&self) -> Option<f32> {
        bits::opt(self.flags, Self::BATTERY_PRESENT, self.battery_v)
    }

    pub fn set_motors_enabled(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::MOTORS_ENABLED, on);
    }
    pub fn set_estop(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::ESTOP, on);
    }
    pub fn set_stalled(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::STALLED, on);
    }
    /// Present only if `Some` and finite.
    pub fn set_battery_v(&mut self, v: Option<f32>) {
        match v {
            Some(x) if x.is_finite() => {
                self.battery_v = x;
                bits::set(&mut self.flags, Self::BATTERY_PRESENT, true);
            }
            _ => {
                self.battery_v = 0.0;
                bits::set(&mut self.flags, Self::BATTERY_PRESENT, false);
            }
        }
    }
}

impl Default for BaseState {
    fn default() -> Self {
        Self::empty()
    }
}

#[derive(Serialize)]
#[serde(rename = "BaseState")]
struct BaseStateJson<'a> {
    header: &'a Header,
    wheel_speeds: &'a WheelSpeeds,
    odom: &'a Pose2,
    velocity: &'a BodyVelocity,
    battery_v: Option<f32>,
    motors_enabled: bool,
    estop: bool,
    stalled: bool,
}

/// Flags as named booleans, a missing battery reading as `null`.
impl Serialize for BaseState {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        BaseStateJson {
            header: &self.header,
            wheel_speeds: &self.wheel_speeds,
            odom: &self.odom,
            velocity: &self.velocity,
            battery_v: self.battery_v(),
            motors_enabled: self.motors_enabled(),
            estop: self.estop(),
            stalled: self.stalled(),
        }
        .serialize(s)
    }
}

// ---------------------------------------------------------------------------------------
// BaseCommand
// ---------------------------------------------------------------------------------------

/// A velocity command for a base, `{r}/cmd`: published by the controller once per tick
/// (already saturated to the robot's limits), consumed by the pioneer driver or the
/// simulator. A stop is `v = ω = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("echelon/BaseCommand/v1")]
pub struct BaseCommand {
    pub header: Header,
    /// Forward speed (m/s).
    pub v_mps: f64,
    /// Yaw rate (rad/s, counter-clockwise positive).
    pub omega_radps: f64,
}

message!(
    BaseCommand,
    "echelon/BaseCommand/v1",
    size = 64,
    fields = [header, v_mps, omega_radps]
);

impl BaseCommand {
    pub const fn new(header: Header, velocity: BodyVelocity) -> Self {
        Self {
            header,
            v_mps: velocity.v_mps,
            omega_radps: velocity.omega_radps,
        }
    }

    /// The stop command.
    pub const fn stop(header: Header) -> Self {
        Self {
            header,
            v_mps: 0.0,
            omega_radps: 0.0,
        }
    }

    /// From wheel speeds: `[v, ω] = B u_w` (eq. 5.1).
    pub fn from_wheels(header: Header, drive: &DiffDrive, wheels: WheelSpeeds) -> Self {
        Self::new(header, drive.body_from_wheels(wheels))
    }

    #[inline]
    pub fn velocity(&self) -> BodyVelocity {
        BodyVelocity {
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
        }
    }

    /// The wheel speeds `u_w = B⁻¹ [v, ω]` that realise this command.
    #[inline]
    pub fn to_wheels(&self, drive: &DiffDrive) -> WheelSpeeds {
        drive.wheels_from_body(self.velocity())
    }
}
