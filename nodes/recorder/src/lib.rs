//! The recorder: every topic of the stack into one MCAP file that opens in
//! Foxglove and can be replayed into the stack (docs/architecture.md §8).
//!
//! # What the file holds
//!
//! For every recorded topic `t` (e.g. `f1/scan`), two kinds of channel:
//!
//! - **raw**, topic `t` exactly, message encoding [`RAW_ENCODING`]: the message's
//!   bytes as they were in shared memory (`#[repr(C)]`, little-endian, no padding),
//!   with a schema named by the message's versioned type name
//!   (`echelon/LaserScan/v1`) and the size in the channel metadata (`size_of`).
//!   Trailing zero bytes are left out (a payload may be shorter than `size_of`;
//!   the missing end is zeros): the unused capacity of a scan or a leader track
//!   is zeros by the messages' own contract, and most of their bytes. This is
//!   what replay and `echelon report` read back ([`decode`], [`read_raw`]); it
//!   loses nothing, NaN and all.
//! - **views**, topic `/t` (and `/t/status`, `/t/pose`), JSON with a JSON Schema:
//!   what Foxglove draws. Laser scans as `foxglove.LaserScan` in frame
//!   `{r}/laser`; the leader estimate, reference and detection as
//!   `foxglove.PoseInFrame` and the reconstructed leader track as
//!   `foxglove.PosesInFrame`, all in `{r}/base_link`; localisation, ground truth
//!   and the virtual leader as `foxglove.PoseInFrame` in `world`; scalars (commands,
//!   wheel speeds, N_eff, G, W, region, …) as `echelon.viz.*` objects for the Plot
//!   panel.
//!
//! Plus `/tf` (`foxglove.FrameTransforms`, world → `{r}/base_link` of every robot
//! at every ground-truth step, or from `{r}/pose` on a robot), `/tf_static`
//! (`{r}/base_link` → `{r}/laser`, `{r}/camera`, once), `/world`
//! (`foxglove.SceneUpdate`: obstacles, and a body per robot that follows its
//! base_link, once) and `/log` (`foxglove.Log`: recording start, collisions, stop
//! reasons, region changes, lost and late messages). A metadata record `echelon`
//! carries the manifest, seed and software version.
//!
//! # Why hand-written JSON Schemas and not the `foxglove` crate
//!
//! Foxglove picks its panels by schema *name*, so `foxglove.LaserScan` as JSON
//! draws exactly like the protobuf one. JSON keeps the recorder to `mcap` +
//! `serde_json` (the `foxglove` crate brings prost and ~75 crates, a global
//! context and wall-clock log times by default), stays readable with `mcap cat`
//! and `jq`, and any JSON Schema validator (Python's mcap tools, the tests here)
//! checks the views against their schemas. JSON has no NaN/∞: the views say so
//! where it matters (an invalid laser beam is range 0 with intensity 0), and the
//! raw channel keeps the exact values.
//!
//! # Times, order, determinism
//!
//! `publish_time` is the message's time of validity (`header.stamp_ns`);
//! `log_time` is when it was recorded: the stamp itself in lockstep (stack time),
//! the monotonic "now" in real time. Log times never decrease (an earlier one is
//! raised to the latest, which MCAP readers and Foxglove expect). Nothing reads
//! the wall clock, channel ids come from an ordered map, compression runs on one thread:
//! the same messages in the same order give the same bytes. In lockstep the
//! [`Sequencer`] makes the order independent of arrival: per tick, by stamp, then
//! by topic name.
//!
//! # Crash safety
//!
//! The file is chunked and compressed. [`Recording`] closes the chunk and flushes
//! the file at every whole second of log time ([`RecordingOptions::flush_interval_ns`]),
//! so a crash loses at most the last second; [`Recording::finish`] writes the
//! summary and index (the node calls it on SIGINT/SIGTERM). An unfinished file is
//! still readable up to its last flush with a reader that skips the end magic
//! (`mcap::sans_io::LinearReaderOptions::with_skip_end_magic`), or repairable with
//! `mcap recover`.
//!
//! # Restarts: segments, never an overwrite
//!
//! A file is always created new ([`Recording::create_segment`]). A recorder
//! that finds its path taken is a restarted one (the launcher clears a path
//! when a launch starts): it records the run's next segment beside it,
//! `run.1.mcap`, `run.2.mcap`, … ([`segment_path`]), each with its number in
//! the metadata (`segment`). [`RunReader`] reads a run's segments as one
//! recording and names the stretch between two as a [`Gap`]; in lockstep a
//! restarted recorder leaves out the step it joined in, so that every step in
//! a segment is whole.
//!
//! # Reading back
//!
//! [`for_each_record`] reads a file checking what a standard reader takes on
//! trust: lengths, CRCs (chunks, data and summary sections), chunks against
//! the summary's index, log times never going backwards, the statistics; it
//! stops at the first damage and says what and at which byte, tells a file
//! cut short (a killed writer) from a damaged one, and counts bytes after the
//! end of the recording (see `readback`).
//!
//! # Ports
//!
//! Node kind `recorder`, one per stack (docs/architecture.md §8):
//!
//! | | topic | type |
//! |---|---|---|
//! | in | every topic the stack's processes publish, `sim/truth` included | each its own |
//! | out | `recorder/progress`: the newest tick written completely | [`Tick`](interfaces::msg::Tick) |
//! | out | the MCAP file (`--record PATH`, or `runs/<name>-<UTC time>.mcap`) | — |

pub mod node;
pub mod params;
mod readback;
mod schema;
mod sequencer;
mod sink;
mod topics;
mod views;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{Seek, Write};
use std::path::{Path, PathBuf};

use interfaces::geometry::Pose2;
use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;

pub use params::{CompressionKind, ParamsError, RecorderParams};
pub use readback::{
    Channels, Gap, MAX_RECORD_BYTES, Problem, ReadEnd, ReadStop, RecordedChannel, RunEnd, RunError,
    RunReader, SEGMENT_KEY, SegmentEnd, for_each_record, read_run,
};
pub use schema::SchemaKind;
pub use sequencer::{Sequencer, Staging, TopicQueue};
pub use sink::FileSink;
pub use topics::{RecordedTopic, TopicList};
#[doc(hidden)]
pub use views::ViewCx;
pub use views::{LogLevel, Recordable};

/// Message encoding (and schema encoding) of the raw channels.
pub const RAW_ENCODING: &str = "echelon-raw";
/// Name of the metadata record with the manifest, seed and versions.
pub const METADATA_NAME: &str = "echelon";
/// The fixed frame of every robot's transform.
pub const WORLD_FRAME: &str = "world";
/// `foxglove.FrameTransforms`: world → `{r}/base_link`.
pub const TF_TOPIC: &str = "/tf";
/// `foxglove.FrameTransforms`: the sensor mounts, once.
pub const TF_STATIC_TOPIC: &str = "/tf_static";
/// `foxglove.SceneUpdate`: obstacles and robot bodies, once.
pub const WORLD_TOPIC: &str = "/world";
/// `foxglove.Log`: what happened, for the Log panel.
pub const LOG_TOPIC: &str = "/log";
/// Height the 2-D obstacles are drawn with (m).
pub const OBSTACLE_HEIGHT_M: f64 = 0.5;

/// The Foxglove view topic of stack topic `topic`: `f1/scan` → `/f1/scan`.
pub fn view_topic(topic: &str) -> String {
    format!("/{topic}")
}

// ---------------------------------------------------------------------------------------
// Raw payloads
// ---------------------------------------------------------------------------------------

pub use interfaces::msg::{RawMessage, raw_bytes};

/// The bytes of `msg` the file stores: all but its trailing zeros.
pub fn stored_bytes<T: RawMessage>(msg: &T) -> &[u8] {
    let bytes = raw_bytes(msg);
    // Whole 32-byte blocks first (the OR of a block vectorises), then bytes.
    let mut end = bytes.len();
    while end >= 32 && bytes[end - 32..end].iter().fold(0, |acc, &b| acc | b) == 0 {
        end -= 32;
    }
    let end = bytes[..end]
        .iter()
        .rposition(|&b| b != 0)
        .map_or(0, |i| i + 1);
    &bytes[..end]
}

/// A message back from its stored bytes (see [`stored_bytes`]: the end that is
/// missing is zeros); `None` if there are more than `size_of::<T>()`. The bytes
/// may sit at any alignment (MCAP payloads are plain byte slices).
pub fn read_raw<T: RawMessage>(bytes: &[u8]) -> Option<T> {
    if bytes.len() > size_of::<T>() {
        return None;
    }
    let mut value = std::mem::MaybeUninit::<T>::zeroed();
    // SAFETY: `value` has room for `size_of::<T>()` ≥ `bytes.len()` bytes and does
    // not overlap `bytes`; a `u8` copy needs no alignment. Every byte of `value`
    // is then initialised (zeroed, then overwritten), and `T: RawMessage` makes
    // every bit pattern a valid `T`.
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), value.as_mut_ptr().cast::<u8>(), bytes.len());
        Some(value.assume_init())
    }
}

/// A message of a recording as a `T`, if it is one: a raw channel whose schema is
/// `T::TYPE_NAME` and whose payload has `T`'s size. For replay and the report.
pub fn decode<T: RawMessage>(message: &mcap::Message<'_>) -> Option<T> {
    let channel = &message.channel;
    let schema = channel.schema.as_ref()?;
    if channel.message_encoding != RAW_ENCODING || schema.name != T::TYPE_NAME {
        return None;
    }
    read_raw(&message.data)
}

// ---------------------------------------------------------------------------------------
// Setup and options
// ---------------------------------------------------------------------------------------

/// What the recorder needs to know of one robot to draw it.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotFrames {
    pub name: String,
    /// The laser's pose in `{r}/base_link` (from the URDF): `{r}/laser`.
    pub laser_mount: Option<Pose2>,
    /// The camera's pose in `{r}/base_link`: `{r}/camera`.
    pub camera_mount: Option<Pose2>,
    /// Radius of the body drawn around base_link (m); `None`: no body.
    pub body_radius_m: Option<f64>,
}

impl RobotFrames {
    /// A robot with no sensors and no body drawn.
    pub fn new(name: impl Into<String>) -> Self {
        RobotFrames {
            name: name.into(),
            laser_mount: None,
            camera_mount: None,
            body_radius_m: None,
        }
    }
}

/// Obstacle geometry in the world frame, metres and radians (the world file's
/// shapes, copied so that the recorder does not depend on the simulator).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObstacleShape {
    Disk {
        center: [f64; 2],
        radius: f64,
    },
    /// `size[0]` along its own x axis, `size[1]` along y, rotated by `yaw`.
    Box {
        center: [f64; 2],
        size: [f64; 2],
        yaw: f64,
    },
    /// A rectangle of `thickness` centred on the segment `from`–`to`.
    Wall {
        from: [f64; 2],
        to: [f64; 2],
        thickness: f64,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub struct WorldObstacle {
    pub name: String,
    pub shape: ObstacleShape,
}

/// Everything about the stack that goes into the file besides messages.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RecordingSetup {
    /// The resolved manifest, stored verbatim in the metadata.
    pub manifest_toml: String,
    pub seed: u64,
    pub software_version: String,
    /// In manifest order: robot `i` of `sim/truth` is `robots[i]`.
    pub robots: Vec<RobotFrames>,
    pub world_obstacles: Vec<WorldObstacle>,
}

/// Where the world → `{r}/base_link` transforms come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TfSource {
    /// `sim/truth` (the viewer may see the truth; no algorithm reads it).
    GroundTruth,
    /// `{r}/pose` (a robot has no truth).
    Localisation,
}

/// How the file is written.
#[derive(Debug, Clone, Copy)]
pub struct RecordingOptions {
    /// `None`: uncompressed chunks.
    pub compression: Option<mcap::Compression>,
    /// Target uncompressed chunk size (bytes).
    pub chunk_size_bytes: u64,
    /// Close the chunk and flush the file at every multiple of this log time (ns).
    pub flush_interval_ns: u64,
    /// The leader-track view (up to 1024 poses) is written at most this often in
    /// stack time (ns; 0 = every message). The raw channel keeps every message.
    pub track_view_interval_ns: u64,
    /// The laser-scan views are written at most this often in stack time (ns;
    /// 0 = every scan). The raw channel keeps every scan.
    pub scan_view_interval_ns: u64,
    pub tf_source: TfSource,
}

impl Default for RecordingOptions {
    fn default() -> Self {
        RecordingOptions {
            compression: Some(mcap::Compression::Lz4),
            chunk_size_bytes: 1024 * 1024,
            flush_interval_ns: 1_000_000_000,
            track_view_interval_ns: 500_000_000,
            scan_view_interval_ns: 100_000_000,
            tf_source: TfSource::GroundTruth,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("MCAP: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("{path} exists: a recording is never overwritten")]
    Exists { path: String },
    #[error("cannot create {path}: {source}")]
    Create {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("topic {topic} was first recorded as {first}, now as {now}")]
    TypeMismatch {
        topic: String,
        first: &'static str,
        now: &'static str,
    },
    #[error("invalid options: {0}")]
    Options(String),
}

/// What a finished recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordingStats {
    /// Messages on every channel, views included.
    pub messages: u64,
    /// Messages on raw channels (one per recorded stack message).
    pub raw_messages: u64,
    pub channels: usize,
    pub chunks: usize,
    /// Log times of the first and last message (0, 0 when empty).
    pub start_ns: u64,
    pub end_ns: u64,
}

// ---------------------------------------------------------------------------------------
// The recording
// ---------------------------------------------------------------------------------------

/// One MCAP file being written.
pub struct Recording<W: Write + Seek = FileSink> {
    out: Output<W>,
    reg: Registry,
}

/// Times of one written message.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Meta {
    pub log_time: u64,
    pub publish_time: u64,
    pub sequence: u32,
}

/// The MCAP writer and the per-file write state.
pub(crate) struct Output<W: Write + Seek> {
    writer: mcap::Writer<W>,
    /// Reused for every JSON view (no allocation per message once grown).
    json: Vec<u8>,
    last_log_time: u64,
    next_flush_ns: Option<u64>,
    flush_interval_ns: u64,
    messages: u64,
    raw_messages: u64,
}

/// Frame names of one robot (or of a topic's robot), computed once.
#[derive(Debug, Clone)]
pub(crate) struct Frames {
    pub base_link: String,
    pub laser: String,
    pub camera: String,
}

impl Frames {
    fn of(robot: &str) -> Frames {
        Frames {
            base_link: format!("{robot}/base_link"),
            laser: format!("{robot}/laser"),
            camera: format!("{robot}/camera"),
        }
    }
}

pub(crate) struct RobotEntry {
    pub setup: RobotFrames,
    pub frames: Frames,
    /// `/{r}/truth`, registered on first use.
    pub truth_channel: Option<u16>,
}

/// What the views of one stack topic need.
pub(crate) struct TopicEntry {
    pub type_name: &'static str,
    pub raw: u16,
    /// `/{topic}`.
    pub view_prefix: String,
    /// The robot in front of the topic name, if it is one of the setup's.
    pub robot: Option<usize>,
    pub frames: Frames,
    /// View channels by slot, registered on first use.
    pub views: [Option<u16>; 3],
    pub state: ViewState,
}

/// What a topic's views remember between messages (for throttling and events).
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct ViewState {
    pub last_view_ns: Option<u64>,
    pub codes: Option<[u32; 2]>,
    pub flag: Option<bool>,
    pub bits: u32,
}

pub(crate) struct Registry {
    pub options: RecordingOptions,
    pub robots: Vec<RobotEntry>,
    obstacles: Vec<WorldObstacle>,
    pub topics: BTreeMap<String, TopicEntry>,
    /// `/tf`, `/log`, … by topic.
    fixed: BTreeMap<&'static str, u16>,
    preamble_done: bool,
    seed: u64,
    software_version: String,
}

impl Recording<FileSink> {
    /// Creates the file at `path` (never an existing one), with default options.
    pub fn create(path: impl AsRef<Path>, setup: &RecordingSetup) -> Result<Self, RecordError> {
        Self::create_with(path, setup, &RecordingOptions::default())
    }

    /// Creates the file at `path`, creating its directory; an existing file
    /// is an error ([`RecordError::Exists`]), never truncated.
    pub fn create_with(
        path: impl AsRef<Path>,
        setup: &RecordingSetup,
        options: &RecordingOptions,
    ) -> Result<Self, RecordError> {
        let file = create_new(path.as_ref())?;
        Self::on_file(path.as_ref(), file, setup, options, 0)
    }

    /// Creates the first segment of the run at `first` that does not exist
    /// yet ([`segment_path`]): `first` itself for a fresh run, the next
    /// segment when an earlier recorder of the run left its own (a restart).
    /// Returns the recording, its segment number and its path.
    pub fn create_segment(
        first: impl AsRef<Path>,
        setup: &RecordingSetup,
        options: &RecordingOptions,
    ) -> Result<(Self, u32, PathBuf), RecordError> {
        let first = first.as_ref();
        for segment in 0..MAX_SEGMENTS {
            let path = segment_path(first, segment);
            match create_new(&path) {
                Ok(file) => {
                    let rec = Self::on_file(&path, file, setup, options, segment)?;
                    return Ok((rec, segment, path));
                }
                // An earlier recorder's segment (`create_new` says so of a
                // regular file only): the next one is ours.
                Err(RecordError::Exists { .. }) => continue,
                Err(e) => return Err(e),
            }
        }
        Err(RecordError::Options(format!(
            "{}: {MAX_SEGMENTS} segments exist already",
            first.display()
        )))
    }

    fn on_file(
        path: &Path,
        file: File,
        setup: &RecordingSetup,
        options: &RecordingOptions,
        segment: u32,
    ) -> Result<Self, RecordError> {
        let sink = FileSink::new(256 * 1024, file).map_err(|source| RecordError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Recording::new_segment(sink, setup, options, segment)
    }

    /// [`Recording::finish`], then the file's buffers are flushed and synced to disk.
    pub fn finish_file(self) -> Result<RecordingStats, RecordError> {
        let (out, stats) = self.finish()?;
        let file = out.into_file()?;
        file.sync_all()?;
        Ok(stats)
    }
}

impl<W: Write + Seek> Recording<W> {
    /// Starts a recording on `w`: MCAP header and the `echelon` metadata record.
    pub fn new(
        w: W,
        setup: &RecordingSetup,
        options: &RecordingOptions,
    ) -> Result<Self, RecordError> {
        Self::new_segment(w, setup, options, 0)
    }

    /// [`Recording::new`] for segment `segment` of its run: the metadata
    /// says which (`segment`), so a reader can tell the run's files apart.
    pub fn new_segment(
        w: W,
        setup: &RecordingSetup,
        options: &RecordingOptions,
        segment: u32,
    ) -> Result<Self, RecordError> {
        if options.flush_interval_ns == 0 {
            return Err(RecordError::Options("flush_interval_ns must be > 0".into()));
        }
        if options.chunk_size_bytes == 0 {
            return Err(RecordError::Options("chunk_size_bytes must be > 0".into()));
        }
        let mut writer = mcap::WriteOptions::new()
            .compression(options.compression)
            .chunk_size(Some(options.chunk_size_bytes))
            // One thread: deterministic output, and no worker pool on a 2-core box.
            .compression_threads(0)
            .profile("")
            .library(concat!(
                "echelon-recorder/",
                env!("CARGO_PKG_VERSION"),
                " (mcap-rust)"
            ))
            .create(w)?;
        let robots_list: Vec<&str> = setup.robots.iter().map(|r| r.name.as_str()).collect();
        let metadata = BTreeMap::from([
            ("manifest".to_owned(), setup.manifest_toml.clone()),
            ("seed".to_owned(), setup.seed.to_string()),
            (
                "software_version".to_owned(),
                setup.software_version.clone(),
            ),
            (
                "recorder_version".to_owned(),
                env!("CARGO_PKG_VERSION").to_owned(),
            ),
            ("robots".to_owned(), robots_list.join(",")),
            ("raw_encoding".to_owned(), RAW_ENCODING.to_owned()),
            ("raw_endianness".to_owned(), ENDIANNESS.to_owned()),
            ("world_frame".to_owned(), WORLD_FRAME.to_owned()),
            (SEGMENT_KEY.to_owned(), segment.to_string()),
        ]);
        writer.write_metadata(&Metadata {
            name: METADATA_NAME.to_owned(),
            metadata,
        })?;
        let robots = setup
            .robots
            .iter()
            .map(|r| RobotEntry {
                setup: r.clone(),
                frames: Frames::of(&r.name),
                truth_channel: None,
            })
            .collect();
        Ok(Recording {
            out: Output {
                writer,
                json: Vec::with_capacity(64 * 1024),
                last_log_time: 0,
                next_flush_ns: None,
                flush_interval_ns: options.flush_interval_ns,
                messages: 0,
                raw_messages: 0,
            },
            reg: Registry {
                options: *options,
                robots,
                obstacles: setup.world_obstacles.clone(),
                topics: BTreeMap::new(),
                fixed: BTreeMap::new(),
                preamble_done: false,
                seed: setup.seed,
                software_version: setup.software_version.clone(),
            },
        })
    }

    /// Registers the raw channel of `topic` before any message arrives, so that the
    /// file lists every subscribed topic, in the caller's order.
    pub fn declare<T: Recordable>(&mut self, topic: &str) -> Result<(), RecordError> {
        self.reg
            .topic_entry::<T, W>(&mut self.out, topic)
            .map(|_| ())
    }

    /// Records `msg` of `topic`: its raw payload, then its Foxglove views.
    /// `publish_time` is its stamp; `log_time_ns` is raised to the latest log time
    /// if it is earlier.
    pub fn record<T: Recordable>(
        &mut self,
        topic: &str,
        msg: &T,
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        let log_time = self.out.begin(log_time_ns)?;
        self.preamble(log_time)?;
        let header = msg.header();
        let meta = Meta {
            log_time,
            publish_time: header.stamp_ns,
            // MCAP sequence numbers are 32-bit; the header's is the publisher's.
            sequence: header.seq as u32,
        };
        let raw = self.reg.topic_entry::<T, W>(&mut self.out, topic)?.raw;
        self.out.write(raw, &meta, stored_bytes(msg))?;
        self.out.raw_messages += 1;
        let mut cx = ViewCx::new(&mut self.out, &mut self.reg, topic, meta);
        msg.write_views(&mut cx)
    }

    /// Writes a `foxglove.Log` message on `/log`.
    pub fn log(
        &mut self,
        time_ns: u64,
        level: LogLevel,
        name: &str,
        message: &str,
    ) -> Result<(), RecordError> {
        let log_time = self.out.begin(time_ns)?;
        self.preamble(log_time)?;
        let meta = Meta {
            log_time,
            publish_time: time_ns,
            sequence: 0,
        };
        views::write_log(&mut self.out, &mut self.reg, &meta, level, name, message)
    }

    /// Closes the current chunk and flushes the file now.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.out.writer.flush()?;
        Ok(())
    }

    /// Flushes if `now_ns` has passed the next flush point (for a real-time stack
    /// that has gone quiet: normally flushes happen as messages are recorded).
    pub fn flush_if_due(&mut self, now_ns: u64) -> Result<bool, RecordError> {
        match self.out.next_flush_ns {
            Some(due) if now_ns >= due => {
                self.out.writer.flush()?;
                self.out.next_flush_ns = Some(next_boundary(now_ns, self.out.flush_interval_ns));
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    /// The latest log time written.
    pub fn last_log_time_ns(&self) -> u64 {
        self.out.last_log_time
    }

    /// Messages written so far (views included).
    pub fn messages(&self) -> u64 {
        self.out.messages
    }

    /// Writes the summary section, index and footer, and hands back the writer.
    pub fn finish(self) -> Result<(W, RecordingStats), RecordError> {
        let Recording { mut out, .. } = self;
        let summary = out.writer.finish()?;
        let (start_ns, end_ns) = summary
            .stats
            .as_ref()
            .map_or((0, 0), |s| (s.message_start_time, s.message_end_time));
        let stats = RecordingStats {
            messages: out.messages,
            raw_messages: out.raw_messages,
            channels: summary.channels.len(),
            chunks: summary.chunk_indexes.len(),
            start_ns,
            end_ns,
        };
        Ok((out.writer.into_inner(), stats))
    }

    /// What is written once, at the first message's log time (so that it sits at
    /// the start of the timeline in real time too): the scene, the sensor mounts
    /// and a first log line.
    fn preamble(&mut self, log_time: u64) -> Result<(), RecordError> {
        if self.reg.preamble_done {
            return Ok(());
        }
        self.reg.preamble_done = true;
        let meta = Meta {
            log_time,
            publish_time: log_time,
            sequence: 0,
        };
        views::write_preamble(&mut self.out, &mut self.reg, &meta)?;
        let text = format!(
            "recording {} robot(s), seed {}, software {}",
            self.reg.robots.len(),
            self.reg.seed,
            self.reg.software_version
        );
        views::write_log(
            &mut self.out,
            &mut self.reg,
            &meta,
            LogLevel::Info,
            "recorder",
            &text,
        )
    }
}

/// Damage that reads as a valid file record by record, for the reader's tests
/// and the fuzz target's seeds.
#[doc(hidden)]
pub mod testing {
    use mcap::records::ChunkIndex;

    /// `bytes` with the records of chunks `a` and `b` (a before b, as the
    /// summary's index gives them) swapped: every chunk's own CRC holds.
    pub fn swap_chunks(bytes: &[u8], a: &ChunkIndex, b: &ChunkIndex) -> Option<Vec<u8>> {
        let range = |c: &ChunkIndex| {
            let start = usize::try_from(c.chunk_start_offset).ok()?;
            let end = start.checked_add(usize::try_from(c.chunk_length).ok()?)?;
            (end <= bytes.len()).then_some(start..end)
        };
        let (a, b) = (range(a)?, range(b)?);
        if a.end > b.start {
            return None;
        }
        Some(
            [
                &bytes[..a.start],
                &bytes[b.clone()],
                &bytes[a.end..b.start],
                &bytes[a],
                &bytes[b.end..],
            ]
            .concat(),
        )
    }
}

/// How many segments a run may have (a restart each).
pub const MAX_SEGMENTS: u32 = 10_000;

/// The path of segment `segment` of the run recorded at `first`: `first`
/// itself for segment 0, then `run.1.mcap`, `run.2.mcap`, … beside it (the
/// number before the extension). A restarted recorder writes the next one.
pub fn segment_path(first: &Path, segment: u32) -> PathBuf {
    if segment == 0 {
        return first.to_path_buf();
    }
    let stem = first.file_stem().unwrap_or_default().to_string_lossy();
    let name = match first.extension() {
        Some(ext) => format!("{stem}.{segment}.{}", ext.to_string_lossy()),
        None => format!("{stem}.{segment}"),
    };
    first.with_file_name(name)
}

/// The segments of the run at `first` on disk, in order: from `first` up to
/// the first number missing (only files: a directory is no segment).
pub fn existing_segments(first: &Path) -> Vec<PathBuf> {
    (0..MAX_SEGMENTS)
        .map(|n| segment_path(first, n))
        .take_while(|p| p.is_file())
        .collect()
}

/// Opens a new file at `path` (creating its directory), refusing an
/// existing one: a recording is never truncated.
fn create_new(path: &Path) -> Result<File, RecordError> {
    let fail = |source| RecordError::Create {
        path: path.display().to_string(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(fail)?;
    }
    match File::options().write(true).create_new(true).open(path) {
        Ok(file) => Ok(file),
        // Only an earlier segment (a regular file) means a restart: a
        // directory or a device there is the wrong path, said as such.
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => match std::fs::metadata(path) {
            // Opening a directory for writing fails in the system's own words.
            Ok(meta) if meta.is_dir() => Err(fail(
                File::options()
                    .write(true)
                    .open(path)
                    .err()
                    .unwrap_or_else(|| std::io::Error::from(std::io::ErrorKind::IsADirectory)),
            )),
            Ok(meta) if !meta.is_file() => Err(fail(std::io::Error::other("not a regular file"))),
            _ => Err(RecordError::Exists {
                path: path.display().to_string(),
            }),
        },
        Err(e) => Err(fail(e)),
    }
}

const ENDIANNESS: &str = if cfg!(target_endian = "little") {
    "little"
} else {
    "big"
};

/// The first multiple of `interval` after `t`.
fn next_boundary(t: u64, interval: u64) -> u64 {
    (t / interval).saturating_add(1).saturating_mul(interval)
}

impl<W: Write + Seek> Output<W> {
    /// The log time to use for a message logged at `log_time` (never earlier than
    /// the last), after flushing if a flush point was crossed: every chunk then
    /// holds the messages of one flush interval, at deterministic places.
    fn begin(&mut self, log_time: u64) -> Result<u64, RecordError> {
        let t = log_time.max(self.last_log_time);
        match self.next_flush_ns {
            None => self.next_flush_ns = Some(next_boundary(t, self.flush_interval_ns)),
            Some(due) if t >= due => {
                self.writer.flush()?;
                self.next_flush_ns = Some(next_boundary(t, self.flush_interval_ns));
            }
            Some(_) => {}
        }
        self.last_log_time = t;
        Ok(t)
    }

    pub(crate) fn write(
        &mut self,
        channel: u16,
        meta: &Meta,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let header = MessageHeader {
            channel_id: channel,
            sequence: meta.sequence,
            log_time: meta.log_time,
            publish_time: meta.publish_time,
        };
        self.writer.write_to_known_channel(&header, data)?;
        self.messages += 1;
        Ok(())
    }

    pub(crate) fn json<S: Serialize + ?Sized>(
        &mut self,
        channel: u16,
        meta: &Meta,
        value: &S,
    ) -> Result<(), RecordError> {
        self.json.clear();
        serde_json::to_writer(&mut self.json, value)?;
        self.write_json(channel, meta)
    }

    /// [`Self::json`] of the struct `head`, its closing brace held back while
    /// `tail` appends further `,"name":value` members: for arrays too long to
    /// write through serde one number at a time.
    pub(crate) fn json_extended<S: Serialize + ?Sized>(
        &mut self,
        channel: u16,
        meta: &Meta,
        head: &S,
        tail: impl FnOnce(&mut Vec<u8>) -> Result<(), RecordError>,
    ) -> Result<(), RecordError> {
        self.json.clear();
        serde_json::to_writer(&mut self.json, head)?;
        if self.json.pop() != Some(b'}') {
            return Err(RecordError::Options(
                "a view extended with members must be a struct".into(),
            ));
        }
        tail(&mut self.json)?;
        self.json.push(b'}');
        self.write_json(channel, meta)
    }

    /// Writes the JSON buffer as a message.
    fn write_json(&mut self, channel: u16, meta: &Meta) -> Result<(), RecordError> {
        let json = std::mem::take(&mut self.json);
        let written = self.write(channel, meta, &json);
        self.json = json;
        written
    }

    /// A JSON channel with its schema (the writer reuses a schema of equal content).
    pub(crate) fn json_channel(
        &mut self,
        kind: SchemaKind,
        topic: &str,
    ) -> Result<u16, RecordError> {
        let schema = self
            .writer
            .add_schema(kind.name(), "jsonschema", &kind.bytes())?;
        Ok(self
            .writer
            .add_channel(schema, topic, "json", &BTreeMap::new())?)
    }
}

impl Registry {
    /// The entry of `topic`, registering its raw channel on first use.
    fn topic_entry<T: Recordable, W: Write + Seek>(
        &mut self,
        out: &mut Output<W>,
        topic: &str,
    ) -> Result<&mut TopicEntry, RecordError> {
        if !self.topics.contains_key(topic) {
            let layout = format!(
                "{}: #[repr(C)] interfaces::msg struct, {} bytes, align {}, {ENDIANNESS}-endian, no padding",
                T::TYPE_NAME,
                size_of::<T>(),
                align_of::<T>()
            );
            let schema = out
                .writer
                .add_schema(T::TYPE_NAME, RAW_ENCODING, layout.as_bytes())?;
            let metadata = BTreeMap::from([
                ("type_name".to_owned(), T::TYPE_NAME.to_owned()),
                ("size_of".to_owned(), size_of::<T>().to_string()),
                ("align_of".to_owned(), align_of::<T>().to_string()),
                ("endianness".to_owned(), ENDIANNESS.to_owned()),
            ]);
            let raw = out
                .writer
                .add_channel(schema, topic, RAW_ENCODING, &metadata)?;
            let robot_name = topic.rsplit_once('/').map_or("", |(r, _)| r);
            let robot = self.robots.iter().position(|r| r.setup.name == robot_name);
            self.topics.insert(
                topic.to_owned(),
                TopicEntry {
                    type_name: T::TYPE_NAME,
                    raw,
                    view_prefix: view_topic(topic),
                    robot,
                    frames: Frames::of(robot_name),
                    views: [None; 3],
                    state: ViewState::default(),
                },
            );
        }
        let entry = self
            .topics
            .get_mut(topic)
            .ok_or_else(|| RecordError::Options(format!("topic {topic} vanished")))?;
        if entry.type_name != T::TYPE_NAME {
            return Err(RecordError::TypeMismatch {
                topic: topic.to_owned(),
                first: entry.type_name,
                now: T::TYPE_NAME,
            });
        }
        Ok(entry)
    }

    /// A stack-wide JSON channel (`/tf`, `/log`, …), registered on first use.
    pub(crate) fn fixed<W: Write + Seek>(
        &mut self,
        out: &mut Output<W>,
        topic: &'static str,
        kind: SchemaKind,
    ) -> Result<u16, RecordError> {
        if let Some(&id) = self.fixed.get(topic) {
            return Ok(id);
        }
        let id = out.json_channel(kind, topic)?;
        self.fixed.insert(topic, id);
        Ok(id)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests;
