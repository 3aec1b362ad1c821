//! Recordings of synthetic stacks, read back with the `mcap` crate's readers.

use std::collections::BTreeMap;
use std::io::{BufReader, Cursor};

use interfaces::geometry::Pose2;
use interfaces::msg::{
    BaseCommand, BaseState, ControlStatus, GroundTruth, Header, LaserScan, LeaderDetection,
    LeaderTrack, LocalisationPose, Reference, Region, RelativePoseEstimate, SourceName, StopReason,
    Strategy, Tick,
};
use interfaces::robot_model::{BodyVelocity, WheelSpeeds};
use interfaces::world::{Obstacle, ObstacleShape};
use serde_json::Value;

use super::*;

type Mem = Cursor<Vec<u8>>;

const TS_NS: u64 = 33_333_333;

fn setup() -> RecordingSetup {
    RecordingSetup {
        manifest_toml: "mode = \"lockstep\"\nseed = 7\n".into(),
        seed: 7,
        software_version: "echelon 0.1.0-test".into(),
        robots: vec![
            RobotFrames {
                name: "leader".into(),
                laser_mount: Some(Pose2::new(0.13, 0.0, 0.0)),
                camera_mount: None,
                body_radius_m: Some(0.3),
            },
            RobotFrames {
                name: "f1".into(),
                laser_mount: Some(Pose2::new(0.13, 0.0, 0.0)),
                camera_mount: Some(Pose2::new(0.05, 0.0, 0.0)),
                body_radius_m: Some(0.3),
            },
        ],
        world_obstacles: vec![
            Obstacle {
                name: "post".into(),
                shape: ObstacleShape::Disk {
                    center: [3.0, 1.0],
                    radius: 0.2,
                },
            },
            Obstacle {
                name: "crate".into(),
                shape: ObstacleShape::Box {
                    center: [5.0, -1.0],
                    size: [1.0, 0.5],
                    yaw: 0.3,
                },
            },
            Obstacle {
                name: "north".into(),
                shape: ObstacleShape::Wall {
                    from: [0.0, 0.0],
                    to: [2.0, 2.0],
                    thickness: 0.1,
                },
            },
        ],
    }
}

fn header(stamp_ns: u64, seq: u64, source: &str) -> Header {
    Header {
        stamp_ns,
        seq,
        source: SourceName::new(source).unwrap(),
    }
}

// ---------------------------------------------------------------------------------------
// A synthetic stack: the messages of tick k
// ---------------------------------------------------------------------------------------

/// Any message of the stack, for the test queues (a test: size does not matter).
#[derive(Debug, Clone, Copy)]
#[allow(clippy::large_enum_variant)]
enum Msg {
    Scan(LaserScan),
    Detection(LeaderDetection),
    Base(BaseState),
    Cmd(BaseCommand),
    Pose(LocalisationPose),
    Estimate(RelativePoseEstimate),
    Track(LeaderTrack),
    Reference(Reference),
    Control(ControlStatus),
    Tick(Tick),
    Truth(GroundTruth),
}

impl Msg {
    fn stamp(&self) -> u64 {
        match self {
            Msg::Scan(m) => m.header.stamp_ns,
            Msg::Detection(m) => m.header.stamp_ns,
            Msg::Base(m) => m.header.stamp_ns,
            Msg::Cmd(m) => m.header.stamp_ns,
            Msg::Pose(m) => m.header.stamp_ns,
            Msg::Estimate(m) => m.header.stamp_ns,
            Msg::Track(m) => m.header.stamp_ns,
            Msg::Reference(m) => m.header.stamp_ns,
            Msg::Control(m) => m.header.stamp_ns,
            Msg::Tick(m) => m.header.stamp_ns,
            Msg::Truth(m) => m.header.stamp_ns,
        }
    }

    /// The raw bytes the recorder must store.
    fn bytes(&self) -> Vec<u8> {
        match self {
            Msg::Scan(m) => raw_bytes(m).to_vec(),
            Msg::Detection(m) => raw_bytes(m).to_vec(),
            Msg::Base(m) => raw_bytes(m).to_vec(),
            Msg::Cmd(m) => raw_bytes(m).to_vec(),
            Msg::Pose(m) => raw_bytes(m).to_vec(),
            Msg::Estimate(m) => raw_bytes(m).to_vec(),
            Msg::Track(m) => raw_bytes(m).to_vec(),
            Msg::Reference(m) => raw_bytes(m).to_vec(),
            Msg::Control(m) => raw_bytes(m).to_vec(),
            Msg::Tick(m) => raw_bytes(m).to_vec(),
            Msg::Truth(m) => raw_bytes(m).to_vec(),
        }
    }
}

/// A queue that takes its own type out of a [`Msg`].
trait TestQueue: Staging<Mem> {
    fn push_msg(&mut self, m: &Msg);
}

macro_rules! test_queue {
    ($($t:ty => $v:ident),*) => {$(
        impl TestQueue for TopicQueue<$t> {
            fn push_msg(&mut self, m: &Msg) {
                match m {
                    Msg::$v(x) => self.push(x),
                    other => panic!("{} got {other:?}", Staging::<Mem>::topic(self)),
                }
            }
        }
    )*};
}
test_queue!(
    LaserScan => Scan, LeaderDetection => Detection, BaseState => Base, BaseCommand => Cmd,
    LocalisationPose => Pose, RelativePoseEstimate => Estimate, LeaderTrack => Track,
    Reference => Reference, ControlStatus => Control, Tick => Tick, GroundTruth => Truth
);

fn queues() -> Vec<Box<dyn TestQueue>> {
    let mut q: Vec<Box<dyn TestQueue>> = Vec::new();
    for r in ["leader", "f1"] {
        q.push(Box::new(TopicQueue::<LaserScan>::new(
            format!("{r}/scan"),
            4,
        )));
        q.push(Box::new(TopicQueue::<BaseState>::new(
            format!("{r}/base"),
            4,
        )));
        q.push(Box::new(TopicQueue::<BaseCommand>::new(
            format!("{r}/cmd"),
            4,
        )));
        q.push(Box::new(TopicQueue::<LocalisationPose>::new(
            format!("{r}/pose"),
            4,
        )));
        q.push(Box::new(TopicQueue::<ControlStatus>::new(
            format!("{r}/control_status"),
            4,
        )));
    }
    q.push(Box::new(TopicQueue::<LeaderDetection>::new(
        "f1/leader_detection",
        4,
    )));
    q.push(Box::new(TopicQueue::<RelativePoseEstimate>::new(
        "f1/leader_estimate",
        4,
    )));
    q.push(Box::new(TopicQueue::<LeaderTrack>::new(
        "f1/leader_track",
        4,
    )));
    q.push(Box::new(TopicQueue::<Reference>::new("f1/reference", 4)));
    q.push(Box::new(TopicQueue::<Tick>::new("sim/clock", 4)));
    q.push(Box::new(TopicQueue::<GroundTruth>::new("sim/truth", 4)));
    q.sort_by(|a, b| a.topic().cmp(b.topic()));
    q
}

fn scan(t: u64, k: u64, source: &str) -> LaserScan {
    let mut s = LaserScan::empty();
    s.header = header(t, k, source);
    s.angle_min_rad = -2.0;
    s.angle_increment_rad = 0.01;
    s.range_min_m = 0.05;
    s.range_max_m = 30.0;
    s.scan_period_s = 0.025;
    s.set_len(401).unwrap();
    for i in 0..401 {
        // Every 50th beam has no echo.
        let valid = i % 50 != 7;
        s.set(i, 2.0 + 0.001 * (i as f32) + 0.01 * k as f32, valid)
            .unwrap();
    }
    s
}

/// Everything of tick k, as (topic, message, published by the simulator?).
/// Collision of f1 during ticks 10..20; f1 stops for lack of a reference until
/// tick 5.
fn tick_messages(k: u64) -> Vec<(String, Msg, bool)> {
    let t = k * TS_NS;
    let mut out = Vec::new();
    let x = 0.01 * k as f64;
    let poses = [
        Pose2::new(x + 1.0, 0.0, 0.01 * k as f64),
        Pose2::new(x, -0.5, 0.0),
    ];
    for (i, r) in ["leader", "f1"].iter().enumerate() {
        out.push((format!("{r}/scan"), Msg::Scan(scan(t, k, "sim")), true));
        out.push((
            format!("{r}/base"),
            Msg::Base(BaseState::new(
                header(t, k, "sim"),
                WheelSpeeds {
                    left_mps: 0.3,
                    right_mps: 0.31,
                },
                poses[i],
                BodyVelocity {
                    v_mps: 0.305,
                    omega_radps: 0.02,
                },
            )),
            true,
        ));
        out.push((
            format!("{r}/pose"),
            Msg::Pose(LocalisationPose {
                header: header(t, k, "sim"),
                pose: poses[i],
                covariance: [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.001]],
            }),
            true,
        ));
    }
    out.push((
        "f1/leader_detection".into(),
        Msg::Detection(if k % 7 == 3 {
            LeaderDetection::new(header(t, k, "sim"), None, None, None, 0.0)
        } else {
            LeaderDetection::new(header(t, k, "sim"), Some(1.1), Some(0.05), Some(0.01), 0.9)
        }),
        true,
    ));
    let mut truth = GroundTruth::empty();
    truth.header = header(t, k, "sim");
    for (i, p) in poses.iter().enumerate() {
        let collided = i == 1 && (10..20).contains(&k);
        truth
            .push(
                *p,
                BodyVelocity {
                    v_mps: 0.3,
                    omega_radps: 0.0,
                },
                collided,
            )
            .unwrap();
    }
    out.push(("sim/truth".into(), Msg::Truth(truth), true));
    out.push((
        "sim/clock".into(),
        Msg::Tick(Tick {
            header: header(t, k, "sim"),
            step: k,
            period_ns: TS_NS,
        }),
        true,
    ));
    // The stages of tick k, after the tick.
    let mut estimate = RelativePoseEstimate::new(
        header(t, k, "f1/estimator"),
        Pose2::new(1.0, 0.5, 0.01),
        [[0.04, 0.0, 0.0], [0.0, 0.09, 0.0], [0.0, 0.0, 0.0004]],
        2500.0,
        6000,
    );
    estimate.set_valid(k >= 2);
    estimate.set_measurement_updated(k % 7 != 3);
    out.push(("f1/leader_estimate".into(), Msg::Estimate(estimate), false));
    let mut track = LeaderTrack::empty();
    track.header = header(t, k, "f1/reconstructor");
    for j in 0..(k as usize).min(40) {
        track
            .push(
                j as u64 * TS_NS,
                Pose2::new(1.0 - 0.01 * j as f64, 0.5, 0.0),
            )
            .unwrap();
    }
    out.push(("f1/leader_track".into(), Msg::Track(track), false));
    let reference = if k >= 5 {
        Reference::new(
            header(t, k, "f1/reference"),
            Pose2::new(0.2, -0.1, 0.05),
            0.3,
            0.01,
            0.02,
        )
    } else {
        Reference::none(header(t, k, "f1/reference"))
    };
    out.push(("f1/reference".into(), Msg::Reference(reference), false));
    for r in ["leader", "f1"] {
        let source = format!("{r}/controller");
        out.push((
            format!("{r}/cmd"),
            Msg::Cmd(BaseCommand::new(
                header(t, k, &source),
                BodyVelocity {
                    v_mps: 0.3,
                    omega_radps: -0.01 * k as f64,
                },
            )),
            false,
        ));
        let mut status = ControlStatus::new(header(t, k, &source), Strategy::Flexible);
        if r == "f1" && k < 5 {
            status.set_stop_reason(StopReason::NoReference);
        }
        status.set_region(if k < 30 {
            Region::Safe
        } else {
            Region::Transition
        });
        status.set_constraints(Some((1.0, if k < 30 { 1.0 } else { 0.5 })));
        out.push((format!("{r}/control_status"), Msg::Control(status), false));
    }
    out
}

/// Writes `ticks` ticks through queues and a sequencer. `stage_delay` holds each
/// stage output back by that many ticks (0: right after its tick); `reverse`
/// reverses the order of messages within each burst.
fn record_stack(
    ticks: u64,
    stage_delay: u64,
    reverse: bool,
    options: &RecordingOptions,
) -> (Vec<u8>, u64) {
    let mut rec = Recording::new(Cursor::new(Vec::new()), &setup(), options).unwrap();
    let mut q = queues();
    for queue in &q {
        queue.declare(&mut rec).unwrap();
    }
    let mut sequencer = Sequencer::new(2);
    let mut held: Vec<(u64, String, Msg)> = Vec::new();
    for k in 0..ticks {
        let mut burst: Vec<(String, Msg)> = Vec::new();
        for (topic, msg, from_sim) in tick_messages(k) {
            if from_sim {
                burst.push((topic, msg));
            } else {
                held.push((k + stage_delay, topic, msg));
            }
        }
        // The stage outputs due now come after the simulator's messages.
        let (due, later): (Vec<_>, Vec<_>) = held.drain(..).partition(|(at, _, _)| *at <= k);
        held = later;
        let mut stages: Vec<(String, Msg)> = due.into_iter().map(|(_, t, m)| (t, m)).collect();
        if reverse {
            burst.reverse();
            stages.reverse();
        }
        if stage_delay > 0 {
            burst.splice(0..0, stages);
        } else {
            burst.extend(stages);
        }
        for (topic, msg) in &burst {
            let queue = q.iter_mut().find(|x| x.topic() == topic).unwrap();
            queue.push_msg(msg);
            if let Msg::Tick(t) = msg {
                sequencer.on_tick(t);
            }
        }
        sequencer.commit_ready(&mut q, &mut rec).unwrap();
    }
    for (_, topic, msg) in held {
        q.iter_mut()
            .find(|x| x.topic() == topic)
            .unwrap()
            .push_msg(&msg);
    }
    sequencer.commit_all(&mut q, &mut rec).unwrap();
    let late = sequencer.late();
    let (out, _) = rec.finish().unwrap();
    (out.into_inner(), late)
}

fn all_messages(bytes: &[u8]) -> Vec<mcap::Message<'_>> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .collect()
}

// ---------------------------------------------------------------------------------------
// A minimal JSON Schema checker (the subset the schemas use)
// ---------------------------------------------------------------------------------------

fn validate(schema: &Value, v: &Value, path: &str) -> Result<(), String> {
    if let Some(options) = schema.get("oneOf").and_then(Value::as_array) {
        return if options.iter().any(|o| o.get("const") == Some(v)) {
            Ok(())
        } else {
            Err(format!("{path}: {v} is none of the enum's values"))
        };
    }
    match schema.get("type").and_then(Value::as_str) {
        Some("object") => {
            let obj = v.as_object().ok_or(format!("{path}: not an object: {v}"))?;
            let props = schema["properties"].as_object().unwrap();
            for req in schema["required"].as_array().unwrap() {
                let req = req.as_str().unwrap();
                if !obj.contains_key(req) {
                    return Err(format!("{path}: missing required {req}"));
                }
            }
            for (k, value) in obj {
                let sub = props
                    .get(k)
                    .ok_or(format!("{path}: {k} is not in the schema"))?;
                validate(sub, value, &format!("{path}.{k}"))?;
            }
            Ok(())
        }
        Some("array") => {
            let items = v.as_array().ok_or(format!("{path}: not an array"))?;
            for (i, item) in items.iter().enumerate() {
                validate(&schema["items"], item, &format!("{path}[{i}]"))?;
            }
            Ok(())
        }
        Some("number") => v
            .is_number()
            .then_some(())
            .ok_or(format!("{path}: not a number: {v}")),
        Some("integer") => {
            let n = v.as_i64().ok_or(format!("{path}: not an integer: {v}"))?;
            let min = schema
                .get("minimum")
                .and_then(Value::as_i64)
                .unwrap_or(i64::MIN);
            let max = schema
                .get("maximum")
                .and_then(Value::as_i64)
                .unwrap_or(i64::MAX);
            (min..=max)
                .contains(&n)
                .then_some(())
                .ok_or(format!("{path}: {n} outside [{min}, {max}]"))
        }
        Some("string") => v
            .is_string()
            .then_some(())
            .ok_or(format!("{path}: not a string")),
        Some("boolean") => v
            .is_boolean()
            .then_some(())
            .ok_or(format!("{path}: not a boolean")),
        other => Err(format!("{path}: schema type {other:?} not handled")),
    }
}

// ---------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------

#[test]
fn round_trip_channels_counts_times_and_raw_payloads() {
    let ticks = 60;
    let (bytes, late) = record_stack(ticks, 0, false, &RecordingOptions::default());
    assert_eq!(late, 0);
    let messages = all_messages(&bytes);

    // What went in, per raw topic.
    let mut sent: BTreeMap<String, Vec<Msg>> = BTreeMap::new();
    for k in 0..ticks {
        for (topic, msg, _) in tick_messages(k) {
            sent.entry(topic).or_default().push(msg);
        }
    }
    let mut raw: BTreeMap<String, Vec<&mcap::Message<'_>>> = BTreeMap::new();
    let mut views: BTreeMap<String, usize> = BTreeMap::new();
    for m in &messages {
        let ch = &m.channel;
        if ch.message_encoding == RAW_ENCODING {
            raw.entry(ch.topic.clone()).or_default().push(m);
        } else {
            assert_eq!(ch.message_encoding, "json", "{}", ch.topic);
            *views.entry(ch.topic.clone()).or_default() += 1;
        }
    }
    assert_eq!(
        raw.keys().collect::<Vec<_>>(),
        sent.keys().collect::<Vec<_>>()
    );
    for (topic, msgs) in &sent {
        let got = &raw[topic];
        assert_eq!(got.len(), msgs.len(), "{topic}");
        for (m, original) in got.iter().zip(msgs) {
            let schema = m.channel.schema.as_ref().unwrap();
            assert_eq!(schema.encoding, RAW_ENCODING);
            assert_eq!(
                m.channel.metadata["size_of"],
                original.bytes().len().to_string()
            );
            assert_eq!(m.publish_time, original.stamp(), "{topic}");
            assert_eq!(m.log_time, original.stamp(), "{topic}");
            assert_eq!(
                unstored(&m.data, original.bytes().len()),
                original.bytes(),
                "{topic}: payload differs"
            );
        }
    }
    // Typed decoding, and refusal of the wrong type.
    let scan = raw["f1/scan"][3];
    assert_eq!(
        scan.channel.schema.as_ref().unwrap().name,
        "echelon/LaserScan/v1"
    );
    assert_eq!(
        decode::<LaserScan>(scan),
        Some(self::scan(3 * TS_NS, 3, "sim"))
    );
    assert_eq!(decode::<Tick>(scan), None);
    let truth = decode::<GroundTruth>(raw["sim/truth"][12]).unwrap();
    assert!(truth.collided(1) && !truth.collided(0));

    // The views and their schema names.
    let schema_of = |topic: &str| {
        messages
            .iter()
            .find(|m| m.channel.topic == topic)
            .unwrap_or_else(|| panic!("no {topic}"))
            .channel
            .schema
            .as_ref()
            .unwrap()
            .name
            .clone()
    };
    for (topic, schema) in [
        ("/f1/scan", "foxglove.LaserScan"),
        ("/leader/scan", "foxglove.LaserScan"),
        ("/f1/pose", "foxglove.PoseInFrame"),
        ("/f1/leader_estimate", "foxglove.PoseInFrame"),
        (
            "/f1/leader_estimate/status",
            "echelon.viz.RelativePoseEstimate",
        ),
        ("/f1/leader_track", "foxglove.PosesInFrame"),
        ("/f1/reference", "foxglove.PoseInFrame"),
        ("/f1/reference/status", "echelon.viz.Reference"),
        ("/f1/leader_detection", "echelon.viz.LeaderDetection"),
        ("/f1/leader_detection/pose", "foxglove.PoseInFrame"),
        ("/f1/cmd", "echelon.viz.BaseCommand"),
        ("/f1/base", "echelon.viz.BaseState"),
        ("/f1/control_status", "echelon.viz.ControlStatus"),
        ("/f1/truth", "foxglove.PoseInFrame"),
        ("/sim/truth", "echelon.viz.GroundTruth"),
        (TF_TOPIC, "foxglove.FrameTransforms"),
        (TF_STATIC_TOPIC, "foxglove.FrameTransforms"),
        (WORLD_TOPIC, "foxglove.SceneUpdate"),
        (LOG_TOPIC, "foxglove.Log"),
    ] {
        assert_eq!(schema_of(topic), schema, "{topic}");
    }
    let n = ticks as usize;
    // Scan views at most every 100 ms: three ticks are 99.99 ms, so every 4th.
    assert_eq!(views["/f1/scan"], n.div_ceil(4));
    assert_eq!(views[TF_TOPIC], n);
    assert_eq!(views["/leader/truth"], n);
    assert_eq!(views[WORLD_TOPIC], 1);
    assert_eq!(views[TF_STATIC_TOPIC], 1);
    // Valid from tick 2 on; the reference from tick 5 on; statuses always.
    assert_eq!(views["/f1/leader_estimate"], n - 2);
    assert_eq!(views["/f1/leader_estimate/status"], n);
    assert_eq!(views["/f1/reference"], n - 5);
    // Seen in all but every 7th frame.
    assert_eq!(
        views["/f1/leader_detection/pose"],
        (0..ticks).filter(|k| k % 7 != 3).count()
    );
    // The track view: every 500 ms of stack time (every 16th tick at 33.3 ms:
    // 0, 533.3, 1066.7 ms, ... since 15 ticks are 499.99 ms).
    assert_eq!(views["/f1/leader_track"], n.div_ceil(16));
    assert!(!views.contains_key("/sim/clock"));

    // Log times never decrease (file order = log-time order).
    assert!(messages.windows(2).all(|w| w[0].log_time <= w[1].log_time));

    // The log tells the story: start, estimate valid, moving, collision and back,
    // region change.
    let log: Vec<(u64, String, String)> = messages
        .iter()
        .filter(|m| m.channel.topic == LOG_TOPIC)
        .map(|m| {
            let v: Value = serde_json::from_slice(&m.data).unwrap();
            (
                v["level"].as_u64().unwrap(),
                v["name"].as_str().unwrap().to_owned(),
                v["message"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    let has = |name: &str, text: &str| log.iter().any(|(_, n, m)| n == name && m.contains(text));
    assert!(has("recorder", "recording 2 robot(s), seed 7"), "{log:?}");
    assert!(has("f1/estimator", "leader estimate valid"), "{log:?}");
    assert!(has("f1/controller", "stopping: NoReference"), "{log:?}");
    assert!(has("f1/controller", "moving"), "{log:?}");
    assert!(
        has("f1/controller", "region Some(Safe) -> Some(Transition)"),
        "{log:?}"
    );
    assert!(has("sim", "f1 collided"), "{log:?}");
    assert!(has("sim", "f1 free again"), "{log:?}");
    assert!(!log.iter().any(|(_, _, m)| m.contains("lost")), "{log:?}");

    // Summary and metadata.
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.as_ref().unwrap();
    assert_eq!(stats.message_count, messages.len() as u64);
    assert_eq!(stats.message_start_time, 0);
    assert_eq!(stats.message_end_time, (ticks - 1) * TS_NS);
    assert_eq!(summary.metadata_indexes.len(), 1);
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.name, METADATA_NAME);
    assert_eq!(meta.metadata["seed"], "7");
    assert_eq!(meta.metadata["manifest"], setup().manifest_toml);
    assert_eq!(meta.metadata["software_version"], "echelon 0.1.0-test");
    assert_eq!(meta.metadata["robots"], "leader,f1");
}

#[test]
fn every_json_view_matches_its_schema() {
    let (bytes, _) = record_stack(40, 0, false, &RecordingOptions::default());
    let mut checked = BTreeMap::<String, usize>::new();
    for m in all_messages(&bytes) {
        let Some(schema) = m.channel.schema.as_ref() else {
            panic!("{} has no schema", m.channel.topic);
        };
        if schema.encoding != "jsonschema" {
            continue;
        }
        let schema_json: Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(schema_json["title"], schema.name.as_str());
        let value: Value = serde_json::from_slice(&m.data).unwrap();
        if let Err(e) = validate(&schema_json, &value, &m.channel.topic) {
            panic!("{e}\n{value}");
        }
        *checked.entry(schema.name.clone()).or_default() += 1;
    }
    // Every schema was exercised.
    assert_eq!(checked.len(), 13, "{checked:?}"); // all but echelon.viz.FormationReference
}

#[test]
fn laser_scan_view_is_a_foxglove_laser_scan() {
    // The required fields of foxglove.LaserScan (docs.foxglove.dev, Message schemas).
    let foxglove_required = [
        "timestamp",
        "frame_id",
        "pose",
        "start_angle",
        "end_angle",
        "ranges",
        "intensities",
    ];
    let schema = SchemaKind::LaserScan.schema();
    let required: Vec<&str> = schema["required"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(required, foxglove_required);

    let every_scan = RecordingOptions {
        scan_view_interval_ns: 0,
        ..RecordingOptions::default()
    };
    let (bytes, _) = record_stack(3, 0, false, &every_scan);
    let m = all_messages(&bytes)
        .into_iter()
        .filter(|m| m.channel.topic == "/f1/scan")
        .nth(2)
        .unwrap();
    let v: Value = serde_json::from_slice(&m.data).unwrap();
    validate(&schema, &v, "/f1/scan").unwrap();
    for key in foxglove_required {
        assert!(v.get(key).is_some(), "{key}");
    }
    let original = scan(2 * TS_NS, 2, "sim");
    assert_eq!(v["frame_id"], "f1/laser");
    assert_eq!(v["timestamp"]["sec"], 0);
    assert_eq!(v["timestamp"]["nsec"], 2 * TS_NS);
    assert_eq!(v["start_angle"], -2.0);
    assert!((v["end_angle"].as_f64().unwrap() - (-2.0 + 400.0 * 0.01)).abs() < 1e-12);
    let ranges = v["ranges"].as_array().unwrap();
    let intensities = v["intensities"].as_array().unwrap();
    assert_eq!(ranges.len(), 401);
    assert_eq!(intensities.len(), 401);
    for i in 0..401 {
        match original.range_m(i) {
            Some(r) => {
                // To the millimetre, as the shortest decimal of that f32.
                let shown = ranges[i].as_f64().unwrap();
                assert!(
                    (shown - f64::from(r)).abs() <= 0.0005 + 1e-6,
                    "{shown} for {r}"
                );
                let mm = shown * 1000.0;
                assert!((mm - mm.round()).abs() < 1e-6, "{shown}");
                assert_eq!(intensities[i], 1.0);
            }
            None => {
                assert_eq!(ranges[i], 0.0);
                assert_eq!(intensities[i], 0.0);
            }
        }
    }
    assert_eq!(m.log_time, 2 * TS_NS);
}

#[test]
fn transforms_and_scene() {
    let (bytes, _) = record_stack(3, 0, false, &RecordingOptions::default());
    let messages = all_messages(&bytes);
    let json = |topic: &str| -> Vec<Value> {
        messages
            .iter()
            .filter(|m| m.channel.topic == topic)
            .map(|m| serde_json::from_slice(&m.data).unwrap())
            .collect()
    };
    // world -> base_link of both robots, from the truth of tick 2.
    let tf = &json(TF_TOPIC)[2]["transforms"];
    assert_eq!(tf[1]["parent_frame_id"], "world");
    assert_eq!(tf[1]["child_frame_id"], "f1/base_link");
    assert_eq!(tf[0]["child_frame_id"], "leader/base_link");
    assert!((tf[0]["translation"]["x"].as_f64().unwrap() - 1.02).abs() < 1e-12);
    let z = tf[0]["rotation"]["z"].as_f64().unwrap();
    let w = tf[0]["rotation"]["w"].as_f64().unwrap();
    assert!((2.0 * z.atan2(w) - 0.02).abs() < 1e-12);
    // The mounts, once: leader has a laser, f1 a laser and a camera.
    let statics = &json(TF_STATIC_TOPIC)[0]["transforms"];
    let pairs: Vec<(String, String)> = statics
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["parent_frame_id"].as_str().unwrap().to_owned(),
                t["child_frame_id"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    assert_eq!(
        pairs,
        [
            ("leader/base_link", "leader/laser"),
            ("f1/base_link", "f1/laser"),
            ("f1/base_link", "f1/camera")
        ]
        .map(|(a, b)| (a.to_owned(), b.to_owned()))
    );
    // The scene: three obstacles in world, two robot bodies on their base_links.
    let scene = &json(WORLD_TOPIC)[0]["entities"];
    let ids: Vec<&str> = scene
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert_eq!(
        ids,
        [
            "obstacle/post",
            "obstacle/crate",
            "obstacle/north",
            "robot/leader",
            "robot/f1"
        ]
    );
    let wall = &scene[2]["cubes"][0];
    assert_eq!(scene[2]["frame_id"], "world");
    assert!((wall["pose"]["position"]["x"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    assert!((wall["pose"]["position"]["y"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    assert!((wall["size"]["x"].as_f64().unwrap() - 8f64.sqrt()).abs() < 1e-12);
    assert_eq!(wall["size"]["y"], 0.1);
    assert_eq!(wall["size"]["z"], OBSTACLE_HEIGHT_M);
    let (z, w) = (
        wall["pose"]["orientation"]["z"].as_f64().unwrap(),
        wall["pose"]["orientation"]["w"].as_f64().unwrap(),
    );
    assert!((2.0 * z.atan2(w) - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    let post = &scene[0]["cylinders"][0];
    assert_eq!(post["size"]["x"], 0.4);
    assert_eq!(scene[4]["frame_id"], "f1/base_link");
    assert_eq!(scene[4]["frame_locked"], true);
    // Poses of the leader in the follower frame, and in world.
    let est = &json("/f1/leader_estimate")[0];
    assert_eq!(est["frame_id"], "f1/base_link");
    assert_eq!(json("/f1/pose")[0]["frame_id"], "world");
    assert_eq!(json("/f1/truth")[0]["frame_id"], "world");
    let track = &json("/f1/leader_track")[0];
    assert_eq!(track["frame_id"], "f1/base_link");
    assert_eq!(track["poses"].as_array().unwrap().len(), 0);
}

#[test]
fn same_messages_in_any_arrival_order_give_the_same_bytes() {
    let options = RecordingOptions::default();
    let (a, late_a) = record_stack(50, 0, false, &options);
    let (b, late_b) = record_stack(50, 0, false, &options);
    assert_eq!(a, b, "two identical runs differ");
    // Stage outputs of tick k arriving only after tick k + 1, every burst in
    // reverse order: still within the commit lag of 2, so the same file.
    let (c, late_c) = record_stack(50, 1, true, &options);
    assert_eq!((late_a, late_b, late_c), (0, 0, 0));
    assert!(a == c, "arrival order changed the file");
    // Beyond the lag, messages are late: logged, still recorded, never reordered
    // into the past.
    let (d, late_d) = record_stack(50, 3, false, &options);
    assert!(late_d > 0);
    assert_ne!(a, d);
    let messages = all_messages(&d);
    assert!(messages.windows(2).all(|w| w[0].log_time <= w[1].log_time));
    let raw_cmds = messages
        .iter()
        .filter(|m| m.channel.topic == "f1/cmd")
        .count();
    assert_eq!(raw_cmds, 50);
    assert!(messages.iter().any(|m| m.channel.topic == LOG_TOPIC
        && String::from_utf8_lossy(&m.data).contains("after its tick was written")));
}

#[test]
fn chunks_are_cut_at_every_second_of_stack_time() {
    let options = RecordingOptions {
        // Large chunks: only the flushes cut them.
        chunk_size_bytes: 64 * 1024 * 1024,
        ..RecordingOptions::default()
    };
    let ticks = 100; // 3.3 s
    let (bytes, _) = record_stack(ticks, 0, false, &options);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunks = &summary.chunk_indexes;
    assert_eq!(chunks.len(), 4, "{chunks:?}");
    for (i, c) in chunks.iter().enumerate() {
        let second = |t: u64| t / 1_000_000_000;
        assert_eq!(second(c.message_start_time), i as u64);
        assert_eq!(second(c.message_end_time), i as u64);
    }
    // Default chunk size: also cut by size, never across a second.
    let (bytes, _) = record_stack(ticks, 0, false, &RecordingOptions::default());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(summary.chunk_indexes.len() >= 4);
    for c in &summary.chunk_indexes {
        assert_eq!(
            c.message_start_time / 1_000_000_000,
            c.message_end_time / 1_000_000_000
        );
        assert_eq!(c.compression, "lz4");
    }
}

/// Messages read back through [`for_each_record`], and how it ended.
fn read_back(bytes: &[u8]) -> (usize, ReadEnd) {
    let mut messages = 0;
    let end = for_each_record(bytes, |record| {
        if matches!(record, mcap::records::Record::Message { .. }) {
            messages += 1;
        }
        Ok::<_, ()>(())
    })
    .unwrap();
    assert_eq!(end.messages as usize, messages);
    (messages, end)
}

/// A damaged chunk stops the reading with a reason, wherever the damage is.
/// The mcap crate's own readers either abort the process on it (a garbage
/// length inside the chunk asked for 2.5 EB) or read on without a word.
#[test]
fn a_damaged_chunk_stops_the_reading_with_a_reason_and_never_aborts() {
    let (bytes, _) = record_stack(30, 0, false, &RecordingOptions::default());
    let (all, end) = read_back(&bytes);
    assert!(
        end.stop.is_none(),
        "an undamaged file reads to its end: {end:?}"
    );
    assert!(end.finished && end.trailing_bytes == 0, "{end:?}");
    // Cut in half, as by a SIGKILL: it stops at the cut, and says it was cut.
    let (before_cut, end) = read_back(&bytes[..bytes.len() / 2]);
    assert!(end.stop.is_some_and(|stop| stop.cut_short) && before_cut < all);
    assert!(!end.finished);
    assert_eq!(all, all_messages(&bytes).len());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let chunk = &summary.chunk_indexes[0];
    assert_eq!(chunk.compression, "lz4");
    // The chunk record: opcode, length, start and end time, uncompressed size,
    // CRC, compression (u32 length + "lz4"), then the records' u64 length.
    let records_at = chunk.chunk_start_offset as usize + 1 + 8 * 4 + 4 + 4 + 3 + 8;
    let size = chunk.compressed_size as usize;
    // Last, a byte of the frame's last block (its final 8 bytes are the end
    // mark and a checksum that the reader, having every byte the chunk's CRC
    // vouches for, never needs).
    for at in [3, 9, 100, 1000, size / 2, size - 9] {
        let mut damaged = bytes.clone();
        damaged[records_at + at] ^= 0x10;
        let (messages, end) = read_back(&damaged);
        let stop = end
            .stop
            .unwrap_or_else(|| panic!("damage at byte {at} of the chunk went unnoticed"));
        assert!(
            !stop.cut_short,
            "a finished file is damaged, not cut short: {stop}"
        );
        assert_eq!(stop.at, chunk.chunk_start_offset, "{stop}");
        // Nothing of the damaged chunk is passed on.
        assert_eq!(messages, 0, "{stop}");
    }
}

/// Two whole chunks swapped: the reader stops at the first one out of place,
/// before any of its messages, with the summary's index (a finished file) or
/// the log times alone (a file without a summary, as a killed recorder leaves).
#[test]
fn chunks_out_of_order_stop_the_reading_before_their_messages() {
    let (bytes, _) = record_stack(120, 0, false, &RecordingOptions::default());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let index = &summary.chunk_indexes;
    assert!(index.len() >= 4, "{} chunks", index.len());
    let (all, _) = read_back(&bytes);
    let swapped = crate::testing::swap_chunks(&bytes, &index[1], &index[2]).unwrap();
    assert_eq!(swapped.len(), bytes.len());
    let before: usize = all_messages(&bytes)
        .iter()
        .filter(|m| m.log_time < index[1].message_start_time)
        .count();
    let (messages, end) = read_back(&swapped);
    let stop = end.stop.expect("swapped chunks went unnoticed");
    assert!(!stop.cut_short, "{stop}");
    assert!(matches!(stop.problem, Problem::NotIndexed(_)), "{stop}");
    assert_eq!(stop.at, index[1].chunk_start_offset, "{stop}");
    assert_eq!(messages, before, "{stop}");
    assert!(messages < all);
    // Without the summary: chunk 2, now first, still follows chunk 0; chunk 1
    // after it begins before chunk 2's end.
    let unfinished = &swapped[..index[3].chunk_start_offset as usize];
    let (messages, end) = read_back(unfinished);
    let stop = end
        .stop
        .expect("swapped chunks went unnoticed without a summary");
    assert!(
        matches!(stop.problem, Problem::ChunkOutOfOrder { .. }),
        "{stop}"
    );
    assert!(
        !stop.cut_short,
        "chunks out of order are damage, not a cut: {stop}"
    );
    let moved_at = index[2].chunk_start_offset + index[2].chunk_length - index[1].chunk_length;
    assert_eq!(stop.at, moved_at, "{stop}");
    let in_chunk_2 = all_messages(&bytes)
        .iter()
        .filter(|m| (index[2].message_start_time..=index[2].message_end_time).contains(&m.log_time))
        .count();
    assert_eq!(messages, before + in_chunk_2);
}

/// Bytes after the end magic are not the recording: every message is read,
/// the file counts as finished, and the extra bytes are counted.
#[test]
fn bytes_after_the_end_magic_are_counted_not_taken_for_a_cut() {
    let (bytes, _) = record_stack(30, 0, false, &RecordingOptions::default());
    let (all, _) = read_back(&bytes);
    let mut extended = bytes.clone();
    extended.extend_from_slice(b"appended by a copy gone wrong");
    let (messages, end) = read_back(&extended);
    assert!(end.stop.is_none(), "{:?}", end.stop);
    assert!(end.finished);
    assert_eq!(end.trailing_bytes, 29);
    assert_eq!(messages, all);
}

/// Damage no chunk CRC covers: the metadata (the recorded manifest), found by
/// the data section's CRC; a summary that lists more messages than the file
/// holds, found by its statistics.
#[test]
fn damage_outside_the_chunks_is_found_by_the_section_crcs() {
    let (bytes, _) = record_stack(30, 0, false, &RecordingOptions::default());
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let meta = &summary.metadata_indexes[0];
    let mut damaged = bytes.clone();
    // A byte of the manifest text, inside the metadata record.
    let text = b"mode = ";
    let at = damaged.windows(text.len()).position(|w| w == text).unwrap();
    assert!((meta.offset as usize..(meta.offset + meta.length) as usize).contains(&at));
    damaged[at] = b'M';
    let (_, end) = read_back(&damaged);
    let stop = end.stop.expect("damaged metadata went unnoticed");
    assert!(matches!(stop.problem, Problem::DataCrc { .. }), "{stop}");
}

#[test]
fn a_killed_recorder_leaves_a_file_readable_up_to_its_last_flush() {
    let dir = std::env::temp_dir().join(format!("echelon-recorder-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("killed.mcap");
    let mut rec = Recording::create(&path, &setup()).unwrap();
    let mut written_at_flush = 0;
    let mut originals: Vec<(String, Msg)> = Vec::new();
    for k in 0..75 {
        // 2.5 s of stack time: flushes at 1 s and 2 s.
        for (topic, msg, _) in tick_messages(k) {
            let t = msg.stamp();
            if t >= 2_000_000_000 && written_at_flush == 0 {
                // The flush at 2 s happens as this message is recorded: everything
                // before it is on disk.
                written_at_flush = rec.messages();
            }
            match &msg {
                Msg::Scan(m) => rec.record(&topic, m, t),
                Msg::Detection(m) => rec.record(&topic, m, t),
                Msg::Base(m) => rec.record(&topic, m, t),
                Msg::Cmd(m) => rec.record(&topic, m, t),
                Msg::Pose(m) => rec.record(&topic, m, t),
                Msg::Estimate(m) => rec.record(&topic, m, t),
                Msg::Track(m) => rec.record(&topic, m, t),
                Msg::Reference(m) => rec.record(&topic, m, t),
                Msg::Control(m) => rec.record(&topic, m, t),
                Msg::Tick(m) => rec.record(&topic, m, t),
                Msg::Truth(m) => rec.record(&topic, m, t),
            }
            .unwrap();
            originals.push((topic, msg));
        }
    }
    assert!(written_at_flush > 0 && rec.messages() > written_at_flush);
    // SIGKILL: no finish, no destructor, the write buffer is lost.
    std::mem::forget(rec);

    let bytes = std::fs::read(&path).unwrap();
    assert!(
        mcap::Summary::read(&bytes).is_err(),
        "the file should be unfinished"
    );
    let reader = mcap::io::MessageReader::new_with_options(
        BufReader::new(std::fs::File::open(&path).unwrap()),
        mcap::sans_io::LinearReaderOptions::default().with_skip_end_magic(true),
    );
    let mut recovered = Vec::new();
    for m in reader {
        match m {
            Ok(m) => recovered.push(m),
            Err(_) => break,
        }
    }
    assert_eq!(recovered.len() as u64, written_at_flush);
    assert!(recovered.iter().all(|m| m.log_time < 2_000_000_000));
    assert_eq!(recovered.last().unwrap().log_time, 60 * TS_NS); // last tick before 2 s
    // The raw payloads survived intact.
    let raw: Vec<_> = recovered
        .iter()
        .filter(|m| m.channel.message_encoding == RAW_ENCODING)
        .collect();
    for (m, (topic, original)) in raw.iter().zip(&originals) {
        assert_eq!(&m.channel.topic, topic);
        assert_eq!(unstored(&m.data, original.bytes().len()), original.bytes());
    }
    assert_eq!(
        raw.len(),
        originals
            .iter()
            .filter(|(_, m)| m.stamp() < 2_000_000_000)
            .count()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn finish_file_writes_a_complete_file() {
    let dir = std::env::temp_dir().join(format!("echelon-recorder-finish-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let path = dir.join("sub/finished.mcap");
    let mut rec = Recording::create(&path, &setup()).unwrap();
    for k in 0..10 {
        let t = k * TS_NS;
        rec.record(
            "sim/clock",
            &Tick {
                header: header(t, k, "sim"),
                step: k,
                period_ns: TS_NS,
            },
            t,
        )
        .unwrap();
    }
    let stats = rec.finish_file().unwrap();
    assert_eq!(stats.raw_messages, 10);
    assert_eq!(stats.end_ns, 9 * TS_NS);
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(summary.stats.unwrap().message_count, stats.messages);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn read_raw_checks_the_size_and_copes_with_any_alignment() {
    let cmd = BaseCommand::new(
        header(5, 1, "f1/controller"),
        BodyVelocity {
            v_mps: 0.25,
            omega_radps: f64::NAN,
        },
    );
    let bytes = raw_bytes(&cmd);
    assert_eq!(bytes.len(), size_of::<BaseCommand>());
    let mut shifted = vec![0u8; bytes.len() + 1];
    shifted[1..].copy_from_slice(bytes);
    let back: BaseCommand = read_raw(&shifted[1..]).unwrap();
    assert_eq!(raw_bytes(&back), bytes); // NaN and all
    assert_eq!(back.header, cmd.header);
    // More bytes than the type has: not this type.
    assert!(read_raw::<Tick>(&[bytes, &[1u8][..]].concat()).is_none());
    assert!(read_raw::<BaseCommand>(raw_bytes(&LeaderDetection::empty())).is_none());
    // Size alone cannot tell types apart (a Tick is 64 bytes too): `decode` also
    // checks the channel's schema name.
    assert_eq!(size_of::<Tick>(), size_of::<BaseCommand>());
}

/// A stored raw payload back to the message's `size` bytes (the trailing zeros
/// the file leaves out), after checking it is not longer.
fn unstored(data: &[u8], size: usize) -> Vec<u8> {
    assert!(
        data.len() <= size,
        "{} stored bytes of a {size}-byte message",
        data.len()
    );
    let mut full = data.to_vec();
    full.resize(size, 0);
    full
}

#[test]
fn stored_bytes_leave_out_exactly_the_trailing_zeros() {
    // A scan of 3 beams: ranges are last, so everything after beam 2 is zeros.
    let mut scan = LaserScan::empty();
    scan.header = header(7, 3, "sim");
    for r in [1.5f32, 0.0, 2.25] {
        scan.push(r, r > 0.0).unwrap();
    }
    let stored = stored_bytes(&scan);
    let full = raw_bytes(&scan);
    assert!(stored.len() < full.len() / 2);
    assert_eq!(stored, &full[..stored.len()]);
    assert!(full[stored.len()..].iter().all(|&b| b == 0));
    assert_ne!(stored.last(), Some(&0));
    let back: LaserScan = read_raw(stored).unwrap();
    assert_eq!(raw_bytes(&back), full);
    // Every length of trailing zero run, across the 32-byte blocks.
    let ones = [0xffu8; size_of::<BaseCommand>()];
    for n in 0..=size_of::<BaseCommand>() {
        let keep = ones.len() - n;
        let cmd: BaseCommand = read_raw(&ones[..keep]).unwrap();
        let stored = stored_bytes(&cmd);
        assert_eq!(stored.len(), keep, "n = {n}");
        let back: BaseCommand = read_raw(stored).unwrap();
        assert_eq!(raw_bytes(&back), raw_bytes(&cmd));
    }
}

#[test]
fn log_times_never_go_back_and_types_stay_put() {
    let mut rec = Recording::new(
        Cursor::new(Vec::new()),
        &setup(),
        &RecordingOptions::default(),
    )
    .unwrap();
    let tick = |t: u64| Tick {
        header: header(t, t, "sim"),
        step: t,
        period_ns: 1,
    };
    rec.record("sim/clock", &tick(100), 100).unwrap();
    rec.record("sim/clock", &tick(50), 50).unwrap();
    assert_eq!(rec.last_log_time_ns(), 100);
    let err = rec
        .record("sim/clock", &BaseCommand::default(), 200)
        .unwrap_err();
    assert!(matches!(err, RecordError::TypeMismatch { .. }), "{err}");
    let (out, _) = rec.finish().unwrap();
    let messages = all_messages(out.get_ref());
    let clock: Vec<(u64, u64)> = messages
        .iter()
        .filter(|m| m.channel.topic == "sim/clock")
        .map(|m| (m.log_time, m.publish_time))
        .collect();
    assert_eq!(clock, [(100, 100), (100, 50)]);
}

#[test]
fn sequence_gaps_are_logged() {
    let mut rec = Recording::new(
        Cursor::new(Vec::new()),
        &setup(),
        &RecordingOptions::default(),
    )
    .unwrap();
    let mut q = vec![Box::new(TopicQueue::<Tick>::new("sim/clock", 8)) as Box<dyn TestQueue>];
    let mut sequencer = Sequencer::new(1);
    for seq in [0u64, 1, 4, 5, 0] {
        let t = Tick {
            header: header((seq + 1) * 10, seq, "sim"),
            step: seq,
            period_ns: 10,
        };
        q[0].push_msg(&Msg::Tick(t));
    }
    sequencer.commit_all(&mut q, &mut rec).unwrap();
    let (out, _) = rec.finish().unwrap();
    let text: Vec<String> = all_messages(out.get_ref())
        .iter()
        .filter(|m| m.channel.topic == LOG_TOPIC)
        .map(|m| String::from_utf8_lossy(&m.data).into_owned())
        .collect();
    assert!(
        text.iter()
            .any(|t| t.contains("2 message(s) lost before seq 4")),
        "{text:?}"
    );
    assert!(
        text.iter().any(|t| t.contains("sequence restarted at 0")),
        "{text:?}"
    );
}

#[test]
fn sequencer_commits_a_tick_only_after_the_lag() {
    let mut s = Sequencer::new(2);
    let tick = |k: u64| Tick {
        header: header(k * 10, k, "sim"),
        step: k,
        period_ns: 10,
    };
    s.on_tick(&tick(0));
    s.on_tick(&tick(1));
    assert!(!s.ready());
    s.on_tick(&tick(1)); // a repeat is ignored
    assert_eq!(s.pending(), 2);
    s.on_tick(&tick(2));
    assert!(s.ready());
    let mut rec = Recording::new(
        Cursor::new(Vec::new()),
        &setup(),
        &RecordingOptions::default(),
    )
    .unwrap();
    let mut none: Vec<Box<dyn TestQueue>> = Vec::new();
    let committed = s.commit_ready(&mut none, &mut rec).unwrap();
    assert_eq!(committed.map(|t| t.step), Some(0));
    assert!(!s.ready());
    assert_eq!(
        s.commit_all(&mut none, &mut rec).unwrap().map(|t| t.step),
        Some(2)
    );
}

#[test]
fn topic_list_names_are_the_typed_constants_in_name_order() {
    let list = TopicList::stack(&["leader", "f1", "leader"]);
    let names: Vec<String> = list.by_name().into_iter().map(|(n, _)| n).collect();
    assert_eq!(names.len(), 2 * 9 + 2);
    assert!(names.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(names[0], "f1/base");
    assert!(names.contains(&"f1/leader_track".to_owned()));
    assert_eq!(names[names.len() - 2..], ["sim/clock", "sim/truth"]);
    assert_eq!(RecordedTopic::FleetReference.name(), "fleet/reference");
}

#[test]
fn params_defaults_validate_and_unknown_keys_are_refused() {
    let p = RecorderParams::default();
    p.validate().unwrap();
    assert_eq!(p.flush_interval_ms, 1000);
    let parsed: RecorderParams =
        toml::from_str("path = 'runs/a.mcap'\ncompression = 'none'\ncommit_lag_ticks = 3").unwrap();
    assert_eq!(parsed.compression, CompressionKind::None);
    assert!(
        parsed
            .recording_options(TfSource::GroundTruth)
            .compression
            .is_none()
    );
    assert!(toml::from_str::<RecorderParams>("flush_ms = 5").is_err());
    let bad = RecorderParams {
        commit_lag_ticks: 0,
        ..RecorderParams::default()
    };
    assert!(bad.validate().is_err());
    let bad = RecorderParams {
        path: "".into(),
        ..RecorderParams::default()
    };
    assert_eq!(bad.validate(), Err(ParamsError::EmptyPath));
}

#[test]
fn millimetre_arrays_print_the_numbers_the_shortest_form_of_the_rounded_range_reads() {
    // The array as a member: `,"v":[…]`, shown as the array.
    let show = |values: &[f32]| -> String {
        let mut out = Vec::new();
        views::push_millimetre_array(&mut out, "v", values.iter().copied()).unwrap();
        String::from_utf8(out)
            .unwrap()
            .strip_prefix(",\"v\":")
            .unwrap()
            .to_owned()
    };
    assert_eq!(
        show(&[
            0.0,
            1.0,
            1.234,
            0.05,
            12.5,
            29.999,
            0.0004,
            0.0006,
            -1.5,
            f32::NAN
        ]),
        "[0,1,1.234,0.05,12.5,29.999,0,0.001,-1.5,null]"
    );
    // Every range a UTM-30LX can report, and the roundings between millimetres:
    // the printed number is the one the shortest form of the rounded f32 gives.
    for mm in 0..60_000u32 {
        for offset in [0.0f32, 0.00049, -0.00049] {
            let range = mm as f32 / 1000.0 + offset;
            let printed: f64 = show(&[range]).trim_matches(['[', ']']).parse().unwrap();
            let shortest: f64 = serde_json::to_string(&round_to_mm(range))
                .unwrap()
                .parse()
                .unwrap();
            assert_eq!(printed, shortest, "{range}");
        }
    }
}

/// A range rounded to the millimetre in f32, as the scan views printed it
/// before they printed millimetres.
fn round_to_mm(range_m: f32) -> f32 {
    (range_m * 1000.0).round() / 1000.0
}

/// A record: opcode, length, body.
fn record_bytes(opcode: u8, body: &[u8]) -> Vec<u8> {
    [&[opcode][..], &(body.len() as u64).to_le_bytes(), body].concat()
}

/// An MCAP string: its length, then its bytes.
fn mcap_string(s: &str) -> Vec<u8> {
    [&(s.len() as u32).to_le_bytes()[..], s.as_bytes()].concat()
}

/// Found by the fuzz target: lengths inside a record that the mcap crate's
/// parser takes on trust, a string's (it reserved 4 GiB for a metadata
/// record's name) and an attachment's (it sliced its CRC past the end and
/// panicked). The reader refuses them before parsing, naming the field.
#[test]
fn lengths_inside_a_record_are_checked_before_it_is_parsed() {
    let header = record_bytes(
        mcap::records::op::HEADER,
        &[mcap_string(""), mcap_string("test")].concat(),
    );
    let file = |record: Vec<u8>| [mcap::MAGIC, &header[..], &record[..]].concat();
    // A metadata record whose name claims 0xFFFF_FF7F bytes.
    let metadata = record_bytes(
        mcap::records::op::METADATA,
        &[&0xFFFF_FF7Fu32.to_le_bytes()[..], b"echelon", &[0; 4]].concat(),
    );
    let (_, end) = read_back(&file(metadata));
    let stop = end.stop.expect("a garbage string length went unnoticed");
    assert!(
        matches!(stop.problem, Problem::BadLength("metadata name")),
        "{stop}"
    );
    assert!(!stop.cut_short, "{stop}");
    // An attachment whose data takes the bytes of its CRC.
    let attachment = record_bytes(
        mcap::records::op::ATTACHMENT,
        &[
            &[0u8; 16][..],
            &mcap_string("a"),
            &mcap_string("b"),
            &2u64.to_le_bytes(),
            &[1, 2],
        ]
        .concat(),
    );
    let (_, end) = read_back(&file(attachment));
    let stop = end
        .stop
        .expect("an attachment without its CRC went unnoticed");
    assert!(
        matches!(stop.problem, Problem::BadLength("attachment CRC")),
        "{stop}"
    );
}

/// A restart writes the next segment beside the first; a path that is a
/// directory is refused with the system's reason, never taken for an
/// earlier segment (and nothing is created beside it).
#[test]
fn segments_are_created_beside_the_first_and_a_directory_is_refused() {
    let dir =
        std::env::temp_dir().join(format!("echelon-recorder-segments-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let first = dir.join("run.mcap");
    let options = RecordingOptions::default();
    for expected in 0..3u32 {
        let (rec, segment, path) = Recording::create_segment(&first, &setup(), &options).unwrap();
        assert_eq!(segment, expected);
        assert_eq!(path, segment_path(&first, expected));
        rec.finish_file().unwrap();
    }
    assert_eq!(dir.join("run.2.mcap"), segment_path(&first, 2));
    assert_eq!(existing_segments(&first).len(), 3);
    // Segment 1's metadata says so.
    let bytes = std::fs::read(segment_path(&first, 1)).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let meta = mcap::read::metadata(&bytes, &summary.metadata_indexes[0]).unwrap();
    assert_eq!(meta.metadata[SEGMENT_KEY], "1");
    // An existing file is never truncated by `create`.
    let before = std::fs::read(&first).unwrap();
    assert!(matches!(
        Recording::create(&first, &setup()),
        Err(RecordError::Exists { .. })
    ));
    assert_eq!(std::fs::read(&first).unwrap(), before);

    let taken = dir.join("taken");
    std::fs::create_dir_all(&taken).unwrap();
    let Err(e) = Recording::create_segment(&taken, &setup(), &options) else {
        panic!("recorded onto a directory");
    };
    assert!(e.to_string().contains("Is a directory"), "{e}");
    assert!(existing_segments(&taken).is_empty());
    assert!(
        !segment_path(&taken, 1).exists(),
        "a segment beside a directory"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A real-time gap says which messages are missing by their stamps, not
/// by when they were logged: the killed recorder logged its last messages
/// 300 ms after their stamps (starved of CPU), and the next segment's first
/// ones were stamped before it began logging (queued while it started).
#[test]
fn a_gap_names_each_topics_missing_stamps_whatever_the_log_times() {
    const MS: u64 = 1_000_000;
    let tick = |t_ms: u64| Tick {
        header: header(t_ms * MS, t_ms, "sim"),
        step: t_ms,
        period_ns: MS,
    };
    let command = |t_ms: u64| BaseCommand {
        header: header(t_ms * MS, t_ms, "f1"),
        ..BaseCommand::default()
    };
    // (tick stamps, command stamps, lag of the log time behind each stamp)
    let segments = [
        ((0..=400).step_by(100), (0..=300).step_by(100), 300),
        ((900..=1200).step_by(100), (800..=1200).step_by(100), 0),
    ];
    let mut run = RunReader::new();
    for (i, (ticks, commands, lag_ms)) in segments.into_iter().enumerate() {
        let mut rec = Recording::new_segment(
            Cursor::new(Vec::new()),
            &setup(),
            &RecordingOptions::default(),
            i as u32,
        )
        .unwrap();
        // The second segment starts logging at 1000 ms: what it heard first
        // was stamped earlier.
        for t in commands.clone() {
            rec.record(
                "f1/cmd",
                &command(t),
                (t + lag_ms).max(1000 * i as u64) * MS,
            )
            .unwrap();
        }
        for t in ticks.clone() {
            rec.record(
                "sim/clock",
                &tick(t),
                (t + lag_ms).max(1000 * i as u64) * MS,
            )
            .unwrap();
        }
        let (out, _) = rec.finish().unwrap();
        let bytes = out.into_inner();
        run.read(&format!("seg{i}"), &bytes, |_, _| {
            Ok::<_, std::convert::Infallible>(())
        })
        .unwrap();
    }
    let run = run.finish();
    let [gap] = run.gaps.as_slice() else {
        panic!("gaps: {:?}", run.gaps);
    };
    // Log times: 700 ms (the last tick, 400 ms, logged 300 ms late) to 1000 ms.
    assert_eq!((gap.from_ns, gap.to_ns), (700 * MS, 1000 * MS));
    assert_eq!(gap.stamps_of("sim/clock"), Some((400 * MS, 900 * MS)));
    assert_eq!(gap.stamps_of("f1/cmd"), Some((300 * MS, 800 * MS)));
    assert_eq!(gap.stamps_of("f1/scan"), None);
}
