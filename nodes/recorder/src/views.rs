//! The Foxglove views of each message type, and the once-per-file scene.
//!
//! Every view is a borrowed, `Serialize` struct written straight into the
//! recording's reused JSON buffer: no allocation per message (arrays are
//! serialised from iterators, names are computed when a channel is registered).

use std::io::{Seek, Write};

use interfaces::geometry::Pose2;
use interfaces::msg::{
    BaseCommand, BaseState, ControlStatus, FormationReference, GroundTruth, LaserScan,
    LeaderDetection, LeaderTrack, LocalisationPose, Message, Reference, Region,
    RelativePoseEstimate, StopReason, Strategy, Tick,
};
use interfaces::world::ObstacleShape;
use serde::{Serialize, Serializer};

use crate::{
    LOG_TOPIC, Meta, OBSTACLE_HEIGHT_M, Output, RawMessage, RecordError, Registry, SchemaKind,
    TF_STATIC_TOPIC, TF_TOPIC, TfSource, TopicEntry, ViewState, WORLD_FRAME, WORLD_TOPIC,
};

/// `foxglove.Log` levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum LogLevel {
    Debug = 1,
    Info = 2,
    Warning = 3,
    Error = 4,
}

mod sealed {
    pub trait Sealed {}
}

/// A message type the recorder knows: its raw channel plus its Foxglove views.
/// Implemented for every message of `interfaces::msg` (sealed).
pub trait Recordable: RawMessage + sealed::Sealed {
    #[doc(hidden)]
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError>;

    /// The tick, if this is one (the sequencer is driven by `sim/clock`).
    #[doc(hidden)]
    fn as_tick(&self) -> Option<&Tick> {
        None
    }
}

/// What a message's views are written with: the recording and the topic.
pub struct ViewCx<'a, W: Write + Seek> {
    out: &'a mut Output<W>,
    reg: &'a mut Registry,
    topic: &'a str,
    meta: Meta,
}

impl<'a, W: Write + Seek> ViewCx<'a, W> {
    pub(crate) fn new(
        out: &'a mut Output<W>,
        reg: &'a mut Registry,
        topic: &'a str,
        meta: Meta,
    ) -> Self {
        ViewCx {
            out,
            reg,
            topic,
            meta,
        }
    }

    fn entry(&mut self) -> Result<&mut TopicEntry, RecordError> {
        self.reg
            .topics
            .get_mut(self.topic)
            .ok_or_else(|| RecordError::Options(format!("topic {} is not registered", self.topic)))
    }

    fn state(&mut self) -> Result<&mut ViewState, RecordError> {
        Ok(&mut self.entry()?.state)
    }

    /// Whether a throttled view is due at `stamp_ns`: the first message, then the
    /// first at least `interval_ns` of stack time after the last one written
    /// (0: every message). Stack time, so the choice is deterministic.
    fn view_due(&mut self, stamp_ns: u64, interval_ns: u64) -> Result<bool, RecordError> {
        let state = self.state()?;
        if state
            .last_view_ns
            .is_some_and(|last| stamp_ns < last.saturating_add(interval_ns))
        {
            return Ok(false);
        }
        state.last_view_ns = Some(stamp_ns);
        Ok(true)
    }

    /// View channel `slot` of this topic (`/{topic}{suffix}`), registered on first use.
    fn view(&mut self, slot: usize, suffix: &str, kind: SchemaKind) -> Result<u16, RecordError> {
        let entry = self.reg.topics.get_mut(self.topic).ok_or_else(|| {
            RecordError::Options(format!("topic {} is not registered", self.topic))
        })?;
        if let Some(id) = entry.views[slot] {
            return Ok(id);
        }
        let name = format!("{}{suffix}", entry.view_prefix);
        let id = self.out.json_channel(kind, &name)?;
        entry.views[slot] = Some(id);
        Ok(id)
    }

    /// Writes on `channel` what `write` builds from the registry and the topic (a
    /// callback rather than a returned value, so the value may borrow them).
    fn emit(
        &mut self,
        channel: u16,
        write: impl FnOnce(&Registry, &TopicEntry, &mut JsonOut<'_, W>) -> Result<(), RecordError>,
    ) -> Result<(), RecordError> {
        let reg: &Registry = self.reg;
        let entry = reg.topics.get(self.topic).ok_or_else(|| {
            RecordError::Options(format!("topic {} is not registered", self.topic))
        })?;
        let mut out = JsonOut {
            out: self.out,
            channel,
            meta: self.meta,
        };
        write(reg, entry, &mut out)
    }

    fn fixed(&mut self, topic: &'static str, kind: SchemaKind) -> Result<u16, RecordError> {
        self.reg.fixed(self.out, topic, kind)
    }

    fn log(&mut self, level: LogLevel, name: &str, message: &str) -> Result<(), RecordError> {
        write_log(self.out, self.reg, &self.meta, level, name, message)
    }

    fn stamp(&self) -> Time {
        Time::from_ns(self.meta.publish_time)
    }
}

/// One JSON channel being written to.
pub(crate) struct JsonOut<'a, W: Write + Seek> {
    out: &'a mut Output<W>,
    channel: u16,
    meta: Meta,
}

impl<W: Write + Seek> JsonOut<'_, W> {
    fn json<S: Serialize>(&mut self, value: &S) -> Result<(), RecordError> {
        self.out.json(self.channel, &self.meta, value)
    }

    /// [`Self::json`] of the struct `head` with more members after its own:
    /// `tail` appends `,"name":value` pairs (see [`Output::json_extended`]).
    fn json_extended<S: Serialize>(
        &mut self,
        head: &S,
        tail: impl FnOnce(&mut Vec<u8>) -> Result<(), RecordError>,
    ) -> Result<(), RecordError> {
        self.out.json_extended(self.channel, &self.meta, head, tail)
    }
}

/// Appends `,"name":[…]` (`name` a key that needs no escaping), each value in
/// metres printed rounded to the millimetre, as a fixed-point decimal straight
/// from the integer number of millimetres (`1.234`, `0.05`, `2`; `null` if not
/// finite, as serde_json prints it). The same numbers as the shortest
/// round-trip form of the rounded value, at a fraction of its cost: the scan
/// views' 2 × 1081 numbers, one serde call each, were a tenth of the
/// recorder's CPU time.
pub(crate) fn push_millimetre_array(
    out: &mut Vec<u8>,
    name: &'static str,
    values: impl ExactSizeIterator<Item = f32>,
) -> Result<(), serde_json::Error> {
    // `,"name":[` and, per value, at most 21 bytes and a comma, `]`.
    out.reserve(name.len() + 5 + 22 * values.len());
    out.extend_from_slice(b",\"");
    out.extend_from_slice(name.as_bytes());
    out.extend_from_slice(b"\":[");
    for (i, value) in values.enumerate() {
        if i > 0 {
            out.push(b',');
        }
        push_millimetres(out, value)?;
    }
    out.push(b']');
    Ok(())
}

fn push_millimetres(out: &mut Vec<u8>, value: f32) -> Result<(), serde_json::Error> {
    if !value.is_finite() {
        out.extend_from_slice(b"null");
        return Ok(());
    }
    // Exact in f64 (24 + 10 significant bits), so adding ½ and truncating is
    // `round` (half away from zero) without its libm call.
    let scaled = f64::from(value) * 1000.0;
    if scaled.abs() >= 1e15 {
        // Beyond any range: serde_json's shortest form.
        return serde_json::to_writer(out, &value);
    }
    let mm = (scaled + 0.5f64.copysign(scaled)) as i64;
    // Digits right to left, then pushed in order: one byte at a time beats a
    // `memcpy` call for a handful of bytes.
    let mut digits = [0u8; 24];
    let mut at = digits.len();
    let magnitude = mm.unsigned_abs();
    let mut fraction = magnitude % 1000;
    if fraction != 0 {
        let mut places = 3;
        while fraction.is_multiple_of(10) {
            fraction /= 10;
            places -= 1;
        }
        for _ in 0..places {
            at -= 1;
            digits[at] = b'0' + (fraction % 10) as u8;
            fraction /= 10;
        }
        at -= 1;
        digits[at] = b'.';
    }
    let mut whole = magnitude / 1000;
    loop {
        at -= 1;
        digits[at] = b'0' + (whole % 10) as u8;
        whole /= 10;
        if whole == 0 {
            break;
        }
    }
    if mm < 0 {
        at -= 1;
        digits[at] = b'-';
    }
    for &b in &digits[at..] {
        out.push(b);
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Foxglove building blocks
// ---------------------------------------------------------------------------------------

/// `time`: seconds and nanoseconds of a stack-time stamp.
#[derive(Debug, Clone, Copy, Serialize)]
pub(crate) struct Time {
    sec: u64,
    nsec: u32,
}

impl Time {
    pub(crate) fn from_ns(ns: u64) -> Time {
        Time {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

/// The rotation by `yaw` about +z.
fn yaw_quaternion(yaw: f64) -> Quaternion {
    let (s, c) = (0.5 * yaw).sin_cos();
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Pose {
    position: Vector3,
    orientation: Quaternion,
}

impl Pose {
    const IDENTITY: Pose = Pose {
        position: Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        },
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    };

    fn at(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
        Pose {
            position: Vector3 { x, y, z },
            orientation: yaw_quaternion(yaw),
        }
    }

    fn planar(p: &Pose2) -> Pose {
        Pose::at(p.x, p.y, 0.0, p.theta)
    }
}

#[derive(Serialize)]
struct PoseInFrame<'a> {
    timestamp: Time,
    frame_id: &'a str,
    pose: Pose,
}

#[derive(Serialize)]
struct PosesInFrame<'a, P: Serialize> {
    timestamp: Time,
    frame_id: &'a str,
    poses: P,
}

#[derive(Serialize)]
struct FrameTransform<'a> {
    timestamp: Time,
    parent_frame_id: &'a str,
    child_frame_id: &'a str,
    translation: Vector3,
    rotation: Quaternion,
}

impl<'a> FrameTransform<'a> {
    fn planar(timestamp: Time, parent: &'a str, child: &'a str, p: &Pose2) -> Self {
        FrameTransform {
            timestamp,
            parent_frame_id: parent,
            child_frame_id: child,
            translation: Vector3 {
                x: p.x,
                y: p.y,
                z: 0.0,
            },
            rotation: yaw_quaternion(p.theta),
        }
    }
}

#[derive(Serialize)]
struct FrameTransforms<T: Serialize> {
    transforms: T,
}

/// A JSON array produced by an iterator, made anew each time it is serialised.
struct SeqOf<F>(F);

impl<F, I> Serialize for SeqOf<F>
where
    F: Fn() -> I,
    I: Iterator,
    I::Item: Serialize,
{
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq((self.0)())
    }
}

/// `[]`.
struct Empty;

impl Serialize for Empty {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(std::iter::empty::<u8>())
    }
}

/// An enum code's name, or `"unknown"` for a code this build does not know.
fn name_of<T: Serialize>(value: Option<T>) -> NameOr<T> {
    match value {
        Some(v) => NameOr::Known(v),
        None => NameOr::Unknown("unknown"),
    }
}

#[derive(Serialize)]
#[serde(untagged)]
enum NameOr<T> {
    Known(T),
    Unknown(&'static str),
}

/// The publisher's name for log lines, or the topic if it has none.
fn source_or<'a>(msg: &'a impl Message, topic: &'a str) -> &'a str {
    let source = msg.header().source.as_str();
    if source.is_empty() { topic } else { source }
}

// ---------------------------------------------------------------------------------------
// Per-message views
// ---------------------------------------------------------------------------------------

macro_rules! sealed {
    ($($t:ty),*) => { $(impl sealed::Sealed for $t {})* };
}
sealed!(
    LaserScan,
    LeaderDetection,
    BaseState,
    BaseCommand,
    LocalisationPose,
    RelativePoseEstimate,
    LeaderTrack,
    Reference,
    ControlStatus,
    Tick,
    GroundTruth,
    FormationReference
);

/// A `foxglove.LaserScan` but for its `ranges` and `intensities`, which
/// follow it ([`push_millimetre_array`]).
#[derive(Serialize)]
struct LaserScanHead<'a> {
    timestamp: Time,
    frame_id: &'a str,
    pose: Pose,
    start_angle: f64,
    end_angle: f64,
}

/// `/{r}/scan`, `foxglove.LaserScan` in `{r}/laser` (in `{r}/base_link` for a
/// robot of the setup without a laser mount). Foxglove's LaserScan has no range
/// limits or validity (its renderer draws every range) and JSON has no NaN, so an
/// invalid beam is range 0 (a point at the sensor) and intensity 0; valid beams
/// have intensity 1 (colour by intensity to tell them apart). At most every
/// [`crate::RecordingOptions::scan_view_interval_ns`] of stack time, ranges
/// rounded to the millimetre (the UTM-30LX's resolution): a view to look at,
/// the raw channel keeps every scan exactly.
impl Recordable for LaserScan {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let interval = cx.reg.options.scan_view_interval_ns;
        if !cx.view_due(self.header.stamp_ns, interval)? {
            return Ok(());
        }
        let ch = cx.view(0, "", SchemaKind::LaserScan)?;
        let n = self.len();
        let timestamp = cx.stamp();
        cx.emit(ch, |reg, entry, w| {
            let mounted = entry
                .robot
                .is_none_or(|i| reg.robots[i].setup.laser_mount.is_some());
            let head = LaserScanHead {
                timestamp,
                frame_id: if mounted {
                    &entry.frames.laser
                } else {
                    &entry.frames.base_link
                },
                pose: Pose::IDENTITY,
                start_angle: self.angle_min_rad,
                end_angle: self.angle_rad(n.saturating_sub(1)),
            };
            w.json_extended(&head, |out| {
                let ranges = (0..n).map(|i| self.range_m(i).unwrap_or(0.0));
                push_millimetre_array(out, "ranges", ranges)?;
                let validity = (0..n).map(|i| if self.is_valid(i) { 1.0f32 } else { 0.0 });
                Ok(push_millimetre_array(out, "intensities", validity)?)
            })
        })
    }
}

#[derive(Serialize)]
struct DetectionView {
    stamp_ns: u64,
    detected: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    range_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    bearing_rad: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    relative_heading_rad: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    x_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    y_m: Option<f64>,
    confidence: f32,
}

/// `/{r}/leader_detection` (values, absent ones left out) and, when the leader
/// was seen, `/{r}/leader_detection/pose` in `{r}/base_link`.
impl Recordable for LeaderDetection {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let ch = cx.view(0, "", SchemaKind::Detection)?;
        let position = match (self.range_m(), self.bearing_rad()) {
            (Some(r), Some(a)) => Some((r * a.cos(), r * a.sin())),
            _ => None,
        };
        let view = DetectionView {
            stamp_ns: self.header.stamp_ns,
            detected: position.is_some(),
            range_m: self.range_m(),
            bearing_rad: self.bearing_rad(),
            relative_heading_rad: self.relative_heading_rad(),
            x_m: position.map(|p| p.0),
            y_m: position.map(|p| p.1),
            confidence: self.confidence(),
        };
        cx.emit(ch, |_, _, w| w.json(&view))?;
        if let Some((x, y)) = position {
            let ch = cx.view(1, "/pose", SchemaKind::PoseInFrame)?;
            let heading = self
                .relative_heading_rad()
                .or(self.bearing_rad())
                .unwrap_or(0.0);
            let timestamp = cx.stamp();
            cx.emit(ch, |_, entry, w| {
                w.json(&PoseInFrame {
                    timestamp,
                    frame_id: &entry.frames.base_link,
                    pose: Pose::at(x, y, 0.0, heading),
                })
            })?;
        }
        Ok(())
    }
}

#[derive(Serialize)]
struct BaseView {
    stamp_ns: u64,
    v_mps: f64,
    omega_radps: f64,
    wheel_left_mps: f64,
    wheel_right_mps: f64,
    odom_x_m: f64,
    odom_y_m: f64,
    odom_theta_rad: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    battery_v: Option<f32>,
    motors_enabled: bool,
    estop: bool,
    stalled: bool,
}

/// `/{r}/base`: body and wheel speeds, odometry, status.
impl Recordable for BaseState {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let ch = cx.view(0, "", SchemaKind::Base)?;
        let view = BaseView {
            stamp_ns: self.header.stamp_ns,
            v_mps: self.velocity.v_mps,
            omega_radps: self.velocity.omega_radps,
            wheel_left_mps: self.wheel_speeds.left_mps,
            wheel_right_mps: self.wheel_speeds.right_mps,
            odom_x_m: self.odom.x,
            odom_y_m: self.odom.y,
            odom_theta_rad: self.odom.theta,
            battery_v: self.battery_v(),
            motors_enabled: self.motors_enabled(),
            estop: self.estop(),
            stalled: self.stalled(),
        };
        cx.emit(ch, |_, _, w| w.json(&view))
    }
}

#[derive(Serialize)]
struct CommandView {
    stamp_ns: u64,
    v_mps: f64,
    omega_radps: f64,
}

/// `/{r}/cmd`: v and ω.
impl Recordable for BaseCommand {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let ch = cx.view(0, "", SchemaKind::Command)?;
        let view = CommandView {
            stamp_ns: self.header.stamp_ns,
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
        };
        cx.emit(ch, |_, _, w| w.json(&view))
    }
}

/// `/{r}/pose`, `foxglove.PoseInFrame` in `world`; with [`TfSource::Localisation`]
/// also the world → `{r}/base_link` transform on `/tf`.
impl Recordable for LocalisationPose {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let ch = cx.view(0, "", SchemaKind::PoseInFrame)?;
        let timestamp = cx.stamp();
        cx.emit(ch, |_, _, w| {
            w.json(&PoseInFrame {
                timestamp,
                frame_id: WORLD_FRAME,
                pose: Pose::planar(&self.pose),
            })
        })?;
        let known = cx.entry()?.robot.is_some();
        if cx.reg.options.tf_source == TfSource::Localisation && known {
            let tf = cx.fixed(TF_TOPIC, SchemaKind::FrameTransforms)?;
            cx.emit(tf, |_, entry, w| {
                w.json(&FrameTransforms {
                    transforms: [FrameTransform::planar(
                        timestamp,
                        WORLD_FRAME,
                        &entry.frames.base_link,
                        &self.pose,
                    )],
                })
            })?;
        }
        Ok(())
    }
}

#[derive(Serialize)]
struct EstimateView {
    stamp_ns: u64,
    valid: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    x_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    y_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    theta_rad: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sigma_x_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sigma_y_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    sigma_theta_rad: Option<f64>,
    n_eff: f64,
    particles: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    n_eff_ratio: Option<f64>,
    measurement_updated: bool,
    leader_input_stale: bool,
}

/// `/{r}/leader_estimate`, `foxglove.PoseInFrame` of the leader in
/// `{r}/base_link` (while valid), and `/{r}/leader_estimate/status` (N_eff, σ, flags).
impl Recordable for RelativePoseEstimate {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let valid = self.is_valid();
        if valid {
            let ch = cx.view(0, "", SchemaKind::PoseInFrame)?;
            let timestamp = cx.stamp();
            cx.emit(ch, |_, entry, w| {
                w.json(&PoseInFrame {
                    timestamp,
                    frame_id: &entry.frames.base_link,
                    pose: Pose::planar(&self.pose),
                })
            })?;
        }
        let ch = cx.view(1, "/status", SchemaKind::Estimate)?;
        let sigma = |i: usize| self.covariance[i][i].max(0.0).sqrt();
        let view = EstimateView {
            stamp_ns: self.header.stamp_ns,
            valid,
            x_m: valid.then_some(self.pose.x),
            y_m: valid.then_some(self.pose.y),
            theta_rad: valid.then_some(self.pose.theta),
            sigma_x_m: valid.then(|| sigma(0)),
            sigma_y_m: valid.then(|| sigma(1)),
            sigma_theta_rad: valid.then(|| sigma(2)),
            n_eff: self.n_eff,
            particles: self.particles,
            n_eff_ratio: (self.particles > 0).then(|| self.n_eff / f64::from(self.particles)),
            measurement_updated: self.measurement_updated(),
            leader_input_stale: self.leader_input_stale(),
        };
        cx.emit(ch, |_, _, w| w.json(&view))?;
        let previous = cx.state()?.flag.replace(valid);
        let event = match (previous, valid) {
            (None | Some(false), true) => Some((LogLevel::Info, "leader estimate valid")),
            (Some(true), false) => Some((LogLevel::Warning, "leader estimate lost")),
            _ => None,
        };
        if let Some((level, text)) = event {
            let topic = cx.topic;
            cx.log(level, source_or(self, topic), text)?;
        }
        Ok(())
    }
}

/// `/{r}/leader_track`, `foxglove.PosesInFrame` in `{r}/base_link`, at most every
/// [`crate::RecordingOptions::track_view_interval_ns`] of stack time (up to 1024
/// poses a message: every tick would dominate the file).
impl Recordable for LeaderTrack {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let interval = cx.reg.options.track_view_interval_ns;
        if !cx.view_due(self.header.stamp_ns, interval)? {
            return Ok(());
        }
        let ch = cx.view(0, "", SchemaKind::PosesInFrame)?;
        let timestamp = cx.stamp();
        cx.emit(ch, |_, entry, w| {
            w.json(&PosesInFrame {
                timestamp,
                frame_id: &entry.frames.base_link,
                poses: SeqOf(|| self.poses().iter().map(Pose::planar)),
            })
        })
    }
}

#[derive(Serialize)]
struct ReferenceView {
    stamp_ns: u64,
    valid: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    e_x_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    e_y_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    e_theta_rad: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    e_norm_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    v_mps: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    omega_radps: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    curvature_per_m: Option<f64>,
}

/// `/{r}/reference`, the reference pose in `{r}/base_link` (= the tracking error
/// e of (5.21)) while valid, and `/{r}/reference/status` with e, ‖e‖, v_r, ω_r, ĉ.
impl Recordable for Reference {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let valid = self.is_valid();
        if valid {
            let ch = cx.view(0, "", SchemaKind::PoseInFrame)?;
            let timestamp = cx.stamp();
            cx.emit(ch, |_, entry, w| {
                w.json(&PoseInFrame {
                    timestamp,
                    frame_id: &entry.frames.base_link,
                    pose: Pose::planar(&self.pose),
                })
            })?;
        }
        let ch = cx.view(1, "/status", SchemaKind::Reference)?;
        let view = ReferenceView {
            stamp_ns: self.header.stamp_ns,
            valid,
            e_x_m: valid.then_some(self.pose.x),
            e_y_m: valid.then_some(self.pose.y),
            e_theta_rad: valid.then_some(self.pose.theta),
            e_norm_m: valid.then(|| self.pose.x.hypot(self.pose.y)),
            v_mps: valid.then_some(self.v_mps),
            omega_radps: valid.then_some(self.omega_radps),
            curvature_per_m: valid.then_some(self.curvature_per_m),
        };
        cx.emit(ch, |_, _, w| w.json(&view))
    }
}

#[derive(Serialize)]
struct ControlView {
    stamp_ns: u64,
    strategy: NameOr<Strategy>,
    #[serde(skip_serializing_if = "Option::is_none")]
    strategy_code: Option<u8>,
    region: NameOr<Region>,
    #[serde(skip_serializing_if = "Option::is_none")]
    region_code: Option<u8>,
    stop_reason: NameOr<StopReason>,
    #[serde(skip_serializing_if = "Option::is_none")]
    stop_reason_code: Option<u16>,
    stopped: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    constraint_g: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    weight_w: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    obstacle_distance_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    obstacle_bearing_rad: Option<f64>,
    saturated: bool,
}

/// `/{r}/control_status`: strategy, region, stop reason (names and codes, the
/// codes for the Plot panel), G, W, nearest obstacle. Stop-reason and region
/// changes go to `/log`.
impl Recordable for ControlStatus {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let ch = cx.view(0, "", SchemaKind::Control)?;
        let stop = self.stop_reason();
        let stopped = stop != Some(StopReason::NotStopped);
        let obstacle = self.nearest_obstacle();
        let view = ControlView {
            stamp_ns: self.header.stamp_ns,
            strategy: name_of(self.strategy()),
            strategy_code: self.strategy().map(Strategy::code),
            region: name_of(self.region()),
            region_code: self.region().map(Region::code),
            stop_reason: name_of(stop),
            stop_reason_code: stop.map(StopReason::code),
            stopped,
            constraint_g: self.constraint_g(),
            weight_w: self.weight_w(),
            obstacle_distance_m: obstacle.map(|o| o.distance_m),
            obstacle_bearing_rad: obstacle.map(|o| o.bearing_rad),
            saturated: self.saturated(),
        };
        cx.emit(ch, |_, _, w| w.json(&view))?;

        const UNKNOWN: u32 = u32::MAX;
        let codes = [
            self.region().map_or(UNKNOWN, |r| u32::from(r.code())),
            stop.map_or(UNKNOWN, |s| u32::from(s.code())),
        ];
        let previous = cx.state()?.codes.replace(codes);
        if previous == Some(codes) {
            return Ok(());
        }
        let topic = cx.topic;
        let name = source_or(self, topic);
        let (region_was, stop_was) = match previous {
            Some([r, s]) => (Some(r), Some(s)),
            None => (None, None),
        };
        if stop_was != Some(codes[1]) && (stop_was.is_some() || stopped) {
            let text = match stop {
                Some(StopReason::NotStopped) => "moving".to_owned(),
                Some(reason) => format!("stopping: {reason:?}"),
                None => "stopping: unknown reason".to_owned(),
            };
            let level = if stopped {
                LogLevel::Warning
            } else {
                LogLevel::Info
            };
            cx.log(level, name, &text)?;
        }
        if let Some(was) = region_was
            && was != codes[0]
        {
            let was = u8::try_from(was).ok().and_then(Region::from_code);
            let text = format!("region {was:?} -> {:?}", self.region());
            cx.log(LogLevel::Info, name, &text)?;
        }
        Ok(())
    }
}

/// `sim/clock`: raw only.
impl Recordable for Tick {
    fn write_views<W: Write + Seek>(&self, _cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        Ok(())
    }

    fn as_tick(&self) -> Option<&Tick> {
        Some(self)
    }
}

#[derive(Serialize)]
struct TruthRobot<'a> {
    name: &'a str,
    x_m: f64,
    y_m: f64,
    theta_rad: f64,
    v_mps: f64,
    omega_radps: f64,
    collided: bool,
}

#[derive(Serialize)]
struct TruthView<R: Serialize> {
    stamp_ns: u64,
    any_collision: bool,
    robots: R,
}

/// `sim/truth`: `/sim/truth` (every robot's pose, velocity, collision), with
/// [`TfSource::GroundTruth`] the world → `{r}/base_link` transforms on `/tf`, and
/// `/{r}/truth` (`foxglove.PoseInFrame` in `world`) per robot of the setup.
/// Collisions starting and ending go to `/log`.
impl Recordable for GroundTruth {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let timestamp = cx.stamp();
        let ch = cx.view(0, "", SchemaKind::Truth)?;
        cx.emit(ch, |reg, _, w| {
            w.json(&TruthView {
                stamp_ns: self.header.stamp_ns,
                any_collision: self.any_collision(),
                robots: SeqOf(|| {
                    self.robots().enumerate().map(|(i, r)| TruthRobot {
                        name: reg
                            .robots
                            .get(i)
                            .map_or("unknown", |e| e.setup.name.as_str()),
                        x_m: r.pose.x,
                        y_m: r.pose.y,
                        theta_rad: r.pose.theta,
                        v_mps: r.velocity.v_mps,
                        omega_radps: r.velocity.omega_radps,
                        collided: r.collided,
                    })
                }),
            })
        })?;
        let known = self.len().min(cx.reg.robots.len());
        if cx.reg.options.tf_source == TfSource::GroundTruth && known > 0 {
            let tf = cx.fixed(TF_TOPIC, SchemaKind::FrameTransforms)?;
            cx.emit(tf, |reg, _, w| {
                w.json(&FrameTransforms {
                    transforms: SeqOf(|| {
                        self.poses().iter().zip(&reg.robots).map(|(p, r)| {
                            FrameTransform::planar(timestamp, WORLD_FRAME, &r.frames.base_link, p)
                        })
                    }),
                })
            })?;
        }
        for (i, pose) in self.poses().iter().enumerate().take(known) {
            let ch = match cx.reg.robots[i].truth_channel {
                Some(ch) => ch,
                None => {
                    let name = format!("/{}/truth", cx.reg.robots[i].setup.name);
                    let ch = cx.out.json_channel(SchemaKind::PoseInFrame, &name)?;
                    cx.reg.robots[i].truth_channel = Some(ch);
                    ch
                }
            };
            cx.emit(ch, |_, _, w| {
                w.json(&PoseInFrame {
                    timestamp,
                    frame_id: WORLD_FRAME,
                    pose: Pose::planar(pose),
                })
            })?;
        }
        let bits: u32 = (0..self.len())
            .filter(|&i| self.collided(i))
            .fold(0, |b, i| b | (1 << i));
        let state = cx.state()?;
        let was = std::mem::replace(&mut state.bits, bits);
        for i in (0..self.len()).filter(|i| (was ^ bits) & (1 << i) != 0) {
            let robot = cx
                .reg
                .robots
                .get(i)
                .map_or("unknown", |r| r.setup.name.as_str());
            let (level, text) = if bits & (1 << i) != 0 {
                (LogLevel::Warning, format!("{robot} collided"))
            } else {
                (LogLevel::Info, format!("{robot} free again"))
            };
            cx.log(level, "sim", &text)?;
        }
        Ok(())
    }
}

#[derive(Serialize)]
struct FleetView {
    stamp_ns: u64,
    x_m: f64,
    y_m: f64,
    theta_rad: f64,
    v_mps: f64,
    omega_radps: f64,
}

/// `fleet/reference`: the virtual leader as `foxglove.PoseInFrame` in `world`, and
/// `/fleet/reference/status` with its speeds.
impl Recordable for FormationReference {
    fn write_views<W: Write + Seek>(&self, cx: &mut ViewCx<'_, W>) -> Result<(), RecordError> {
        let ch = cx.view(0, "", SchemaKind::PoseInFrame)?;
        let timestamp = cx.stamp();
        cx.emit(ch, |_, _, w| {
            w.json(&PoseInFrame {
                timestamp,
                frame_id: WORLD_FRAME,
                pose: Pose::planar(&self.pose),
            })
        })?;
        let ch = cx.view(1, "/status", SchemaKind::Fleet)?;
        let view = FleetView {
            stamp_ns: self.header.stamp_ns,
            x_m: self.pose.x,
            y_m: self.pose.y,
            theta_rad: self.pose.theta,
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
        };
        cx.emit(ch, |_, _, w| w.json(&view))
    }
}

// ---------------------------------------------------------------------------------------
// Log and the once-per-file scene
// ---------------------------------------------------------------------------------------

#[derive(Serialize)]
struct LogView<'a> {
    timestamp: Time,
    level: u8,
    message: &'a str,
    name: &'a str,
    file: &'a str,
    line: u32,
}

pub(crate) fn write_log<W: Write + Seek>(
    out: &mut Output<W>,
    reg: &mut Registry,
    meta: &Meta,
    level: LogLevel,
    name: &str,
    message: &str,
) -> Result<(), RecordError> {
    let ch = reg.fixed(out, LOG_TOPIC, SchemaKind::Log)?;
    out.json(
        ch,
        meta,
        &LogView {
            timestamp: Time::from_ns(meta.publish_time),
            level: level as u8,
            message,
            name,
            file: "",
            line: 0,
        },
    )
}

#[derive(Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

const OBSTACLE_COLOR: Color = Color {
    r: 0.55,
    g: 0.57,
    b: 0.62,
    a: 0.9,
};

/// Robot colours, by manifest index.
const ROBOT_COLORS: [[f64; 3]; 6] = [
    [0.90, 0.30, 0.20],
    [0.20, 0.55, 0.90],
    [0.25, 0.75, 0.35],
    [0.95, 0.70, 0.15],
    [0.65, 0.35, 0.85],
    [0.20, 0.80, 0.80],
];

#[derive(Serialize)]
struct Duration {
    sec: i64,
    nsec: u32,
}

#[derive(Serialize)]
struct KeyValue<'a> {
    key: &'a str,
    value: &'a str,
}

#[derive(Serialize)]
struct Cube {
    pose: Pose,
    size: Vector3,
    color: Color,
}

#[derive(Serialize)]
struct Cylinder {
    pose: Pose,
    size: Vector3,
    bottom_scale: f64,
    top_scale: f64,
    color: Color,
}

#[derive(Serialize)]
struct Arrow {
    pose: Pose,
    shaft_length: f64,
    shaft_diameter: f64,
    head_length: f64,
    head_diameter: f64,
    color: Color,
}

#[derive(Serialize)]
struct Text<'a> {
    pose: Pose,
    billboard: bool,
    font_size: f64,
    scale_invariant: bool,
    color: Color,
    text: &'a str,
}

#[derive(Serialize)]
struct Entity<'a> {
    timestamp: Time,
    frame_id: &'a str,
    id: String,
    lifetime: Duration,
    frame_locked: bool,
    metadata: Vec<KeyValue<'a>>,
    arrows: Vec<Arrow>,
    cubes: Vec<Cube>,
    spheres: Empty,
    cylinders: Vec<Cylinder>,
    lines: Empty,
    triangles: Empty,
    texts: Vec<Text<'a>>,
    models: Empty,
}

impl<'a> Entity<'a> {
    fn new(timestamp: Time, frame_id: &'a str, id: String, frame_locked: bool) -> Self {
        Entity {
            timestamp,
            frame_id,
            id,
            lifetime: Duration { sec: 0, nsec: 0 },
            frame_locked,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Empty,
            cylinders: Vec::new(),
            lines: Empty,
            triangles: Empty,
            texts: Vec::new(),
            models: Empty,
        }
    }
}

#[derive(Serialize)]
struct SceneUpdate<'a> {
    deletions: Empty,
    entities: Vec<Entity<'a>>,
}

/// `/world` (obstacles in `world`, a body per robot locked to its base_link) and
/// `/tf_static` (the sensor mounts).
pub(crate) fn write_preamble<W: Write + Seek>(
    out: &mut Output<W>,
    reg: &mut Registry,
    meta: &Meta,
) -> Result<(), RecordError> {
    let timestamp = Time::from_ns(meta.publish_time);
    let h = OBSTACLE_HEIGHT_M;
    // Channels first: the entities below borrow the registry's names.
    let drawn =
        !reg.obstacles.is_empty() || reg.robots.iter().any(|r| r.setup.body_radius_m.is_some());
    let mounted = reg
        .robots
        .iter()
        .any(|r| r.setup.laser_mount.is_some() || r.setup.camera_mount.is_some());
    let world_ch = if drawn {
        Some(reg.fixed(out, WORLD_TOPIC, SchemaKind::SceneUpdate)?)
    } else {
        None
    };
    let tf_ch = if mounted {
        Some(reg.fixed(out, TF_STATIC_TOPIC, SchemaKind::FrameTransforms)?)
    } else {
        None
    };
    let mut entities = Vec::with_capacity(reg.obstacles.len() + reg.robots.len());
    for obstacle in &reg.obstacles {
        let mut e = Entity::new(
            timestamp,
            WORLD_FRAME,
            format!("obstacle/{}", obstacle.name),
            false,
        );
        let kind = match obstacle.shape {
            ObstacleShape::Disk { center, radius } => {
                e.cylinders.push(Cylinder {
                    pose: Pose::at(center[0], center[1], 0.5 * h, 0.0),
                    size: Vector3 {
                        x: 2.0 * radius,
                        y: 2.0 * radius,
                        z: h,
                    },
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color: OBSTACLE_COLOR,
                });
                "disk"
            }
            ObstacleShape::Box { center, size, yaw } => {
                e.cubes.push(Cube {
                    pose: Pose::at(center[0], center[1], 0.5 * h, yaw),
                    size: Vector3 {
                        x: size[0],
                        y: size[1],
                        z: h,
                    },
                    color: OBSTACLE_COLOR,
                });
                "box"
            }
            ObstacleShape::Wall {
                from,
                to,
                thickness,
            } => {
                let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
                e.cubes.push(Cube {
                    pose: Pose::at(
                        0.5 * (from[0] + to[0]),
                        0.5 * (from[1] + to[1]),
                        0.5 * h,
                        dy.atan2(dx),
                    ),
                    size: Vector3 {
                        x: dx.hypot(dy),
                        y: thickness,
                        z: h,
                    },
                    color: OBSTACLE_COLOR,
                });
                "wall"
            }
        };
        e.metadata.push(KeyValue {
            key: "kind",
            value: kind,
        });
        e.metadata.push(KeyValue {
            key: "name",
            value: &obstacle.name,
        });
        entities.push(e);
    }
    for (i, robot) in reg.robots.iter().enumerate() {
        let Some(radius) = robot.setup.body_radius_m else {
            continue;
        };
        let [r, g, b] = ROBOT_COLORS[i % ROBOT_COLORS.len()];
        let color = |a| Color { r, g, b, a };
        let body_h = 0.25;
        let mut e = Entity::new(
            timestamp,
            &robot.frames.base_link,
            format!("robot/{}", robot.setup.name),
            true,
        );
        e.cylinders.push(Cylinder {
            pose: Pose::at(0.0, 0.0, 0.5 * body_h, 0.0),
            size: Vector3 {
                x: 2.0 * radius,
                y: 2.0 * radius,
                z: body_h,
            },
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: color(0.6),
        });
        e.arrows.push(Arrow {
            pose: Pose::at(0.0, 0.0, body_h + 0.02, 0.0),
            shaft_length: radius,
            shaft_diameter: 0.04,
            head_length: 0.12,
            head_diameter: 0.12,
            color: color(1.0),
        });
        e.texts.push(Text {
            pose: Pose::at(0.0, 0.0, body_h + 0.35, 0.0),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: Color {
                r: 1.0,
                g: 1.0,
                b: 1.0,
                a: 1.0,
            },
            text: &robot.setup.name,
        });
        entities.push(e);
    }
    if let Some(ch) = world_ch {
        out.json(
            ch,
            meta,
            &SceneUpdate {
                deletions: Empty,
                entities,
            },
        )?;
    }
    if let Some(ch) = tf_ch {
        let transforms: Vec<FrameTransform<'_>> = reg
            .robots
            .iter()
            .flat_map(|r| {
                let f = &r.frames;
                let laser = r
                    .setup
                    .laser_mount
                    .map(|m| FrameTransform::planar(timestamp, &f.base_link, &f.laser, &m));
                let camera = r
                    .setup
                    .camera_mount
                    .map(|m| FrameTransform::planar(timestamp, &f.base_link, &f.camera, &m));
                laser.into_iter().chain(camera)
            })
            .collect();
        out.json(ch, meta, &FrameTransforms { transforms })?;
    }
    Ok(())
}
