//! Recording as its users meet it: `echelon launch --record`, the MCAP file read
//! back with the standard readers (the Rust `mcap` crate and, when installed,
//! Python's `mcap`), a recorder killed mid-run and one restarted, `echelon
//! report` and `replay` on good, cut, reordered, extended and bad files, and the
//! Foxglove layout checked against what the recorder writes.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use interfaces::geometry::Pose2;
use interfaces::msg::{
    BaseCommand, BaseState, ControlStatus, FormationReference, GroundTruth, Header, LaserScan,
    LeaderDetection, LeaderTrack, LocalisationPose, Message, Reference, RelativePoseEstimate,
    Strategy, Tick,
};
use interfaces::robot_model::BodyVelocity;
use interfaces::topic::names;
use mcap::read::Options;

use crate::support::{self, LaunchedStack, pid_alive, unique_domain, wait_until};

/// A failure bound only: a 5 s lockstep run takes well under a second here.
const TIMEOUT: Duration = Duration::from_secs(120);
/// The simulator's default step (Ts), which these manifests keep.
const STEP_S: f64 = 0.0333;
const STEP_NS: u64 = 33_300_000;

/// A fresh, empty directory for one test's files.
fn scratch(tag: &str) -> PathBuf {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("echelon-record-{}-{tag}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The chapter 5 world with the leader driving its waypoint path and f1 standing
/// 2 m behind it (no pipeline: an uncontrolled robot whose sensors still run, so
/// that its camera's detections are recorded).
pub(crate) fn lockstep_manifest(name: &str, duration_s: f64, seed: u64) -> PathBuf {
    support::write_manifest(name, &lockstep_manifest_text(name, duration_s, seed))
}

fn lockstep_manifest_text(name: &str, duration_s: f64, seed: u64) -> String {
    let repo = support::repo();
    let urdf = repo.join("robots/p3at.urdf");
    let world = repo.join("launch/worlds/ch5.toml");
    format!(
        r#"name = "{name}"
mode = "lockstep"
seed = {seed}
duration_s = {duration_s:?}
world = "{world}"

[robots.leader]
urdf = "{urdf}"
[robots.f1]
urdf = "{urdf}"
leader = "leader"
start = {{ x_m = -2.0, y_m = 0.0 }}

[process.sim]
kind = "sim"
ends_stack = true
[process.sim.params]
controlled = ["leader"]
wheel_noise_stddev_mps = 0.02

[process.leader-controller]
kind = "controller"
robot = "leader"
[process.leader-controller.params]
strategy = "path"
[process.leader-controller.params.path]
waypoints = [[0.0, 0.0], [20.0, 0.0], [20.0, 24.0], [0.0, 24.0]]
cruise_speed_mps = 0.4
"#,
        world = world.display(),
        urdf = urdf.display(),
    )
}

/// Launches `manifest` recording to `path` and waits for it to end by itself.
fn record_run(manifest: &Path, path: &Path, tag: &str) -> LaunchedStack {
    let domain = unique_domain(tag);
    let mut stack = LaunchedStack::launch(manifest, &domain, &["--record", path.to_str().unwrap()]);
    let status = stack.wait_exit(TIMEOUT).expect("the recorded run hung");
    assert!(status.success(), "{status:?}: {:#?}", stack.log);
    stack
}

/// The number of steps the simulator publishes in `duration_s`: step k (stamp
/// k·Ts) is published while k·Ts is short of the end (its `done` test, half a
/// nanosecond of slack included).
fn expected_steps(duration_s: f64) -> u64 {
    let end_ns = Duration::from_secs_f64(duration_s).as_nanos() as f64;
    (1..)
        .find(|n: &u64| (n * STEP_NS) as f64 * 1e-9 * 1e9 >= end_ns - 0.5)
        .unwrap()
}

/// Every message the slice reader gives, up to the first error (returned too).
fn read_messages(bytes: &[u8], options: Options) -> (Vec<mcap::Message<'static>>, Option<String>) {
    let mut out = Vec::new();
    for message in mcap::MessageStream::new_with_options(bytes, options.into()).unwrap() {
        match message {
            Ok(m) => out.push(m),
            Err(e) => return (out, Some(e.to_string())),
        }
    }
    (out, None)
}

fn counts(messages: &[mcap::Message<'_>]) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    for m in messages {
        *counts.entry(m.channel.topic.clone()).or_default() += 1;
    }
    counts
}

/// The header stamp of a raw message, decoded as the type its schema names;
/// `None` if it is not one of the stack's messages (or has the wrong size).
fn raw_stamp(m: &mcap::Message<'_>) -> Option<u64> {
    macro_rules! first_of {
        ($($t:ty),*) => {
            $( if let Some(msg) = recorder::decode::<$t>(m) {
                return Some(msg.header().stamp_ns);
            } )*
        };
    }
    first_of!(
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
    None
}

/// `echelon report ARGS…`: exit code, stdout, stderr.
fn report(args: &[&std::ffi::OsStr]) -> (Option<i32>, String, String) {
    let output = Command::new(support::echelon())
        .arg("report")
        .args(args)
        .output()
        .unwrap();
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stdout).into_owned(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

fn report_json(path: &Path) -> serde_json::Value {
    let (code, stdout, stderr) = report(&[path.as_os_str(), "--json".as_ref()]);
    assert_eq!(code, Some(0), "report on {}: {stderr}", path.display());
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"))
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[test]
fn a_recorded_run_holds_every_topic_with_its_schema_once_per_step() {
    let dir = scratch("read");
    let duration_s = 5.0;
    let manifest = lockstep_manifest("record-read", duration_s, 5);
    let path = dir.join("run.mcap");
    record_run(&manifest, &path, "recread");
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.starts_with(mcap::MAGIC) && bytes.ends_with(mcap::MAGIC));
    let summary = mcap::Summary::read(&bytes).unwrap().expect("no summary");
    let (messages, error) = read_messages(&bytes, Options::ValidateChunkCrcs);
    assert_eq!(error, None, "a finished file reads to its end");
    let stats = summary.stats.as_ref().expect("no statistics");
    assert_eq!(stats.message_count as usize, messages.len());

    // Channels by topic, from the summary (declared-but-silent ones included).
    let channels: BTreeMap<&str, &mcap::Channel<'_>> = summary
        .channels
        .values()
        .map(|c| (c.topic.as_str(), c.as_ref()))
        .collect();
    assert_eq!(
        channels.len(),
        summary.channels.len(),
        "one channel per topic"
    );

    // Raw: every topic the stack has, as the recorder declares them.
    let mut raw: Vec<(String, &str, usize)> = Vec::new();
    for r in ["leader", "f1"] {
        raw.extend([
            (
                names::SCAN.of(r).to_string(),
                LaserScan::TYPE_NAME,
                size_of::<LaserScan>(),
            ),
            (
                names::LEADER_DETECTION.of(r).to_string(),
                LeaderDetection::TYPE_NAME,
                size_of::<LeaderDetection>(),
            ),
            (
                names::BASE.of(r).to_string(),
                BaseState::TYPE_NAME,
                size_of::<BaseState>(),
            ),
            (
                names::CMD.of(r).to_string(),
                BaseCommand::TYPE_NAME,
                size_of::<BaseCommand>(),
            ),
            (
                names::POSE.of(r).to_string(),
                LocalisationPose::TYPE_NAME,
                size_of::<LocalisationPose>(),
            ),
            (
                names::LEADER_ESTIMATE.of(r).to_string(),
                RelativePoseEstimate::TYPE_NAME,
                size_of::<RelativePoseEstimate>(),
            ),
            (
                names::LEADER_TRACK.of(r).to_string(),
                LeaderTrack::TYPE_NAME,
                size_of::<LeaderTrack>(),
            ),
            (
                names::REFERENCE.of(r).to_string(),
                Reference::TYPE_NAME,
                size_of::<Reference>(),
            ),
            (
                names::CONTROL_STATUS.of(r).to_string(),
                ControlStatus::TYPE_NAME,
                size_of::<ControlStatus>(),
            ),
        ]);
    }
    raw.push((
        names::CLOCK.name().to_string(),
        Tick::TYPE_NAME,
        size_of::<Tick>(),
    ));
    raw.push((
        names::TRUTH.name().to_string(),
        GroundTruth::TYPE_NAME,
        size_of::<GroundTruth>(),
    ));
    for (topic, type_name, size) in &raw {
        let channel = channels
            .get(topic.as_str())
            .unwrap_or_else(|| panic!("no raw channel {topic}: {:?}", channels.keys()));
        assert_eq!(channel.message_encoding, recorder::RAW_ENCODING, "{topic}");
        let schema = channel.schema.as_ref().expect("raw channel without schema");
        assert_eq!(schema.name, *type_name, "{topic}");
        assert_eq!(schema.encoding, recorder::RAW_ENCODING, "{topic}");
        assert_eq!(
            channel.metadata.get("size_of"),
            Some(&size.to_string()),
            "{topic}"
        );
    }

    // Views: what Foxglove draws, by schema name.
    let views = [
        ("/leader/scan", "foxglove.LaserScan"),
        ("/f1/scan", "foxglove.LaserScan"),
        ("/leader/pose", "foxglove.PoseInFrame"),
        ("/leader/truth", "foxglove.PoseInFrame"),
        ("/f1/truth", "foxglove.PoseInFrame"),
        ("/f1/leader_detection/pose", "foxglove.PoseInFrame"),
        ("/tf", "foxglove.FrameTransforms"),
        ("/tf_static", "foxglove.FrameTransforms"),
        ("/world", "foxglove.SceneUpdate"),
        ("/log", "foxglove.Log"),
        ("/leader/cmd", "echelon.viz.BaseCommand"),
        ("/leader/base", "echelon.viz.BaseState"),
        ("/leader/control_status", "echelon.viz.ControlStatus"),
        ("/f1/leader_detection", "echelon.viz.LeaderDetection"),
        ("/sim/truth", "echelon.viz.GroundTruth"),
    ];
    for (topic, schema_name) in views {
        let channel = channels
            .get(topic)
            .unwrap_or_else(|| panic!("no view {topic}: {:?}", channels.keys()));
        assert_eq!(channel.message_encoding, "json", "{topic}");
        let schema = channel.schema.as_ref().unwrap();
        assert_eq!(schema.name, schema_name, "{topic}");
        assert_eq!(schema.encoding, "jsonschema", "{topic}");
        let _: serde_json::Value = serde_json::from_slice(&schema.data)
            .unwrap_or_else(|e| panic!("{topic}: the JSON Schema is not JSON: {e}"));
    }
    for channel in channels.values() {
        assert!(
            channel.message_encoding == recorder::RAW_ENCODING
                || (channel.message_encoding == "json" && channel.topic.starts_with('/')),
            "unexpected channel {} ({})",
            channel.topic,
            channel.message_encoding
        );
    }

    // One message per step on everything the simulator publishes every step, and
    // on the leader's command (lockstep: one per tick).
    let steps = expected_steps(duration_s) as usize;
    assert_eq!(steps, (duration_s / STEP_S).ceil() as usize);
    let counts = counts(&messages);
    let every_step = [
        "sim/clock",
        "sim/truth",
        "leader/cmd",
        "leader/control_status",
        "leader/scan",
        "leader/base",
        "leader/pose",
        "f1/scan",
        "f1/base",
        "f1/pose",
        "/leader/cmd",
        "/sim/truth",
        "/tf",
        "/leader/truth",
        "/f1/truth",
    ];
    for topic in every_step {
        assert_eq!(counts.get(topic), Some(&steps), "{topic}: {counts:?}");
    }
    // The scan views at most every 100 ms of stack time (the recorder's
    // default): the first scan, then each first one 100 ms after the last shown.
    let scan_stamps = messages
        .iter()
        .filter(|m| m.channel.topic == "leader/scan")
        .map(|m| m.publish_time);
    let mut shown = Vec::new();
    for t in scan_stamps {
        if shown
            .last()
            .is_none_or(|&last: &u64| t >= last + 100_000_000)
        {
            shown.push(t);
        }
    }
    assert!(shown.len() < steps / 2, "{} of {steps}", shown.len());
    let view_stamps: Vec<u64> = messages
        .iter()
        .filter(|m| m.channel.topic == "/leader/scan")
        .map(|m| m.publish_time)
        .collect();
    assert_eq!(view_stamps, shown);
    // The camera runs at its own rate (slightly slower than Ts) and f1 sees the
    // leader 2 m ahead: nearly every step has a detection.
    let detections = counts["f1/leader_detection"];
    assert!(
        detections <= steps && detections + steps / 10 >= steps,
        "f1/leader_detection: {detections} of {steps}"
    );
    assert_eq!(counts["/f1/leader_detection"], detections);
    for once in ["/world", "/tf_static"] {
        assert_eq!(counts.get(once), Some(&1), "{once}");
    }
    for silent in [
        "leader/leader_detection",
        "f1/cmd",
        "f1/leader_estimate",
        "leader/reference",
    ] {
        assert_eq!(counts.get(silent), None, "{silent} has no publisher");
    }
    assert!(counts["/log"] >= 1);

    // Times: raw publish_time = the message's stamp (= log_time in lockstep), log
    // times never decrease, and the ticks are 0, 1, 2, … at k·Ts.
    let mut last_log = 0;
    let mut ticks = Vec::new();
    for m in &messages {
        assert!(
            m.log_time >= last_log,
            "{}: log time went back",
            m.channel.topic
        );
        last_log = m.log_time;
        if m.channel.message_encoding == recorder::RAW_ENCODING {
            let stamp = raw_stamp(m)
                .unwrap_or_else(|| panic!("{}: raw payload does not decode", m.channel.topic));
            assert_eq!(m.publish_time, stamp, "{}", m.channel.topic);
            assert_eq!(
                m.log_time, stamp,
                "{}: lockstep logs at the stamp",
                m.channel.topic
            );
        } else {
            let _: serde_json::Value = serde_json::from_slice(&m.data)
                .unwrap_or_else(|e| panic!("{}: view is not JSON: {e}", m.channel.topic));
        }
        if let Some(tick) = recorder::decode::<Tick>(m) {
            ticks.push(tick);
        }
    }
    for (k, tick) in ticks.iter().enumerate() {
        assert_eq!(tick.step, k as u64);
        assert_eq!(tick.header.stamp_ns, k as u64 * STEP_NS);
    }
    let scan = messages
        .iter()
        .find(|m| m.channel.topic == "/leader/scan")
        .unwrap();
    let scan: serde_json::Value = serde_json::from_slice(&scan.data).unwrap();
    assert_eq!(scan["frame_id"], "leader/laser");
    assert_eq!(scan["ranges"].as_array().unwrap().len(), 1081);

    // The metadata: the resolved manifest, seed and robots.
    let metadata: Vec<mcap::records::Metadata> = summary
        .metadata_indexes
        .iter()
        .map(|index| mcap::read::metadata(&bytes, index).unwrap())
        .collect();
    let echelon = metadata
        .iter()
        .find(|m| m.name == recorder::METADATA_NAME)
        .expect("no `echelon` metadata record");
    assert_eq!(echelon.metadata["seed"], "5");
    assert_eq!(echelon.metadata["robots"], "f1,leader");
    assert_eq!(echelon.metadata["raw_encoding"], recorder::RAW_ENCODING);
    let recorded: toml::Table = toml::from_str(&echelon.metadata["manifest"]).unwrap();
    assert_eq!(recorded["name"].as_str(), Some("record-read"));
    assert_eq!(recorded["seed"].as_integer(), Some(5));
    assert_eq!(recorded["duration_s"].as_float(), Some(duration_s));
    let robots = recorded["robots"].as_table().unwrap();
    assert_eq!(robots["f1"]["leader"].as_str(), Some("leader"));
    assert!(
        recorded["process"]
            .as_table()
            .unwrap()
            .contains_key("leader-controller")
    );

    // And the report reads it whole.
    let json = report_json(&path);
    assert_eq!(json["truncated"], false, "{json}");
    assert_eq!(json["scenario"], "record-read");
    let duration = json["duration_s"].as_f64().unwrap();
    assert!(
        (duration - (steps - 1) as f64 * STEP_S).abs() < 1e-6,
        "report duration {duration}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The recorded manifest carries the recorder's output path, so the two runs
/// write the same path (the first file is moved away in between): what must be
/// identical is everything the run itself decides.
#[test]
fn the_same_seed_records_byte_identical_files() {
    let dir = scratch("det");
    let path = dir.join("run.mcap");
    let mut hashes = Vec::new();
    let mut warnings = Vec::new();
    for (i, seed) in [7, 7, 8].into_iter().enumerate() {
        let manifest = lockstep_manifest("record-det", 3.0, seed);
        let stack = record_run(&manifest, &path, "recdet");
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.len() > 100_000, "{} bytes", bytes.len());
        hashes.push((fnv1a(&bytes), bytes.len()));
        std::fs::rename(&path, dir.join(format!("run{i}.mcap"))).unwrap();
        // What went differently if the files differ: the runs' warnings.
        warnings.push(
            stack
                .log
                .iter()
                .filter(|l| l.contains("WARN") || l.contains("late") || l.contains("lost"))
                .cloned()
                .collect::<Vec<_>>(),
        );
    }
    assert_eq!(
        hashes[0], hashes[1],
        "two runs with seed 7 differ; first run: {:#?}, second run: {:#?}",
        warnings[0], warnings[1]
    );
    let (a, b) = (
        std::fs::read(dir.join("run0.mcap")).unwrap(),
        std::fs::read(dir.join("run1.mcap")).unwrap(),
    );
    assert!(a == b);
    assert_ne!(
        hashes[0], hashes[2],
        "the seed does not reach the recording"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The recorder's last log line: "recorded N messages (L lost, K late) …".
fn recorder_summary(log: &[String]) -> String {
    log.iter()
        .find(|l| l.contains("[recorder]") && l.contains(" late)"))
        .cloned()
        .unwrap_or_else(|| "no summary line from the recorder".into())
}

/// Runs `manifest` recording to `path` while pausing and resuming its recorder
/// at random (SIGSTOP for 0–20 ms, running for 0–0.5 ms, as a loaded machine
/// would; `seed` picks the times). The pauses are the disturbance, not a wait
/// for anything. Returns the recorder's summary line and the number of pauses.
fn record_paused(manifest: &Path, path: &Path, seed: u64) -> (String, u32) {
    let domain = unique_domain("recpause");
    let mut stack = LaunchedStack::launch(manifest, &domain, &["--record", path.to_str().unwrap()]);
    let mut pid = None;
    assert!(
        wait_until(TIMEOUT, || {
            pid = stack.drain_log().iter().find_map(|line| {
                let (_, rest) = line.split_once("recorder ready (pid ")?;
                rest.split(')').next()?.parse::<i32>().ok()
            });
            pid.is_some() || stack.child.try_wait().unwrap().is_some()
        }),
        "no `recorder ready (pid N)` line"
    );
    let pid = pid.expect("the stack ended before its recorder was ready");
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let pauser = {
        let done = done.clone();
        std::thread::spawn(move || {
            let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
            let mut next = |max_us: u64| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                Duration::from_micros(x % max_us)
            };
            let mut pauses = 0u32;
            while !done.load(Ordering::Relaxed) {
                if unsafe { libc::kill(pid, libc::SIGSTOP) } != 0 {
                    break;
                }
                std::thread::sleep(next(20_000));
                unsafe { libc::kill(pid, libc::SIGCONT) };
                pauses += 1;
                std::thread::sleep(next(500));
            }
            pauses
        })
    };
    let status = stack.wait_exit(TIMEOUT);
    done.store(true, Ordering::Relaxed);
    let pauses = pauser.join().unwrap();
    unsafe { libc::kill(pid, libc::SIGCONT) };
    let status = status.expect("the paused run hung");
    assert!(status.success(), "{status:?}: {:#?}", stack.log);
    (recorder_summary(&stack.log), pauses)
}

/// The lockstep file must not depend on scheduling (recorder/src/sequencer.rs):
/// runs whose recorder is paused at random write the same bytes as an
/// undisturbed one. A pause only matters if it falls at the wrong instant, so
/// there are several paused runs.
#[test]

fn a_recorder_paused_at_random_writes_the_same_bytes() {
    let dir = scratch("pause");
    let path = dir.join("run.mcap");
    let manifest = lockstep_manifest("record-pause", 10.0, 4);
    let calm = record_run(&manifest, &path, "reccalm");
    let calm_bytes = std::fs::read(&path).unwrap();
    let calm_summary = recorder_summary(&calm.log);
    let mut differ = Vec::new();
    let mut total = 0;
    for seed in 1..=6 {
        let (summary, pauses) = record_paused(&manifest, &path, seed);
        total += pauses;
        if std::fs::read(&path).unwrap() != calm_bytes {
            differ.push(format!("{pauses} pauses: {summary}"));
        }
    }
    assert!(total > 200, "only {total} pauses in all");
    assert!(
        differ.is_empty(),
        "the recording depends on scheduling: undisturbed {calm_summary:?}; \
         {} of 6 paused runs differ: {differ:#?}",
        differ.len()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn python_mcap_reads_the_recording_as_the_rust_reader_does() {
    let probe = Command::new("python3").args(["-c", "import mcap"]).output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        eprintln!(
            "note: python3 with the `mcap` package is not available here \
             (`python3 -m pip install mcap`; .ci/run installs it): skipping the independent reader"
        );
        return;
    }
    let dir = scratch("python");
    let path = dir.join("run.mcap");
    record_run(&lockstep_manifest("record-python", 5.0, 3), &path, "recpy");
    let output = Command::new("python3")
        .arg(support::fixture("read_mcap.py"))
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "read_mcap.py: {stderr}");
    let python: serde_json::Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|e| panic!("read_mcap.py printed no JSON ({e}): {stderr}"));

    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let (messages, error) = read_messages(&bytes, Options::ValidateChunkCrcs);
    assert_eq!(error, None);
    let ours = counts(&messages);
    let theirs: BTreeMap<String, usize> = serde_json::from_value(python["topics"].clone()).unwrap();
    assert_eq!(theirs, ours, "per-topic message counts differ");
    assert_eq!(python["messages"].as_u64(), Some(messages.len() as u64));
    assert_eq!(
        python["channels"].as_u64(),
        Some(summary.channels.len() as u64)
    );
    assert_eq!(
        python["schemas"].as_u64(),
        Some(summary.schemas.len() as u64)
    );
    let json = messages
        .iter()
        .filter(|m| m.channel.message_encoding == "json")
        .count();
    assert_eq!(python["json_messages"].as_u64(), Some(json as u64));
    assert!(json > 0 && json < messages.len());
    let schema_names: BTreeMap<String, String> =
        serde_json::from_value(python["schema_names"].clone()).unwrap();
    for channel in summary.channels.values() {
        assert_eq!(
            schema_names.get(&channel.topic),
            channel.schema.as_ref().map(|s| &s.name),
            "{}",
            channel.topic
        );
    }
    let manifest = python["manifest"].as_str().expect("python saw no manifest");
    assert!(manifest.contains("name = \"record-python\""), "{manifest}");
    assert!(
        python["library"]
            .as_str()
            .is_some_and(|l| l.starts_with("echelon-recorder/")),
        "{python}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Follows `sim/clock` until the run reaches `stamp_ns` of stack time; returns
/// the newest stamp seen.
fn run_until(
    stack: &mut LaunchedStack,
    clock: &interfaces::runtime::Subscription<Tick>,
    stamp_ns: u64,
) -> u64 {
    let mut newest = 0;
    let ran = wait_until(TIMEOUT, || {
        let _ = clock.wait_for_wakeup(Duration::from_millis(20));
        if let Some(tick) = clock.latest().unwrap() {
            newest = newest.max(tick.header.stamp_ns);
        }
        newest >= stamp_ns || stack.child.try_wait().unwrap().is_some()
    });
    assert!(
        ran && newest >= stamp_ns,
        "the run did not reach {:.1} s: {:#?}",
        stamp_ns as f64 * 1e-9,
        stack.drain_log()
    );
    newest
}

/// The pids of the recorder's `recorder ready (pid N)` lines so far, in order.
fn recorder_pids(stack: &mut LaunchedStack) -> Vec<i32> {
    stack
        .drain_log()
        .iter()
        .filter_map(|line| {
            let (_, rest) = line.split_once("recorder ready (pid ")?;
            rest.split(')').next()?.parse().ok()
        })
        .collect()
}

/// SIGKILLs the recorder that is up and waits until it is gone.
fn kill_recorder(stack: &mut LaunchedStack) {
    let pid = *recorder_pids(stack)
        .last()
        .unwrap_or_else(|| panic!("no `recorder ready (pid N)` line: {:#?}", stack.log));
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    assert!(
        wait_until(TIMEOUT, || !pid_alive(pid as u32)),
        "the recorder survived SIGKILL"
    );
}

/// SIGKILL leaves no summary, index or end magic: what was flushed (every whole
/// second of stack time) must still read with the standard reader, and the
/// report must say the file was cut short rather than fail.
#[test]
fn a_recorder_killed_mid_run_leaves_a_file_readable_to_its_last_flush() {
    let domain = unique_domain("reckill");
    let dir = scratch("kill");
    let path = dir.join("run.mcap");
    // Long enough that the run is still going when the recorder is killed.
    let manifest = lockstep_manifest("record-kill", 600.0, 9);
    let mut stack =
        LaunchedStack::launch(&manifest, &domain, &["--record", path.to_str().unwrap()]);
    let rt = support::test_runtime(&domain, "watcher");
    let clock = rt.subscribe(&names::CLOCK.name()).unwrap();
    // At 5 s the file holds at least 2 s: the recorder may be the simulator's
    // window behind (56 steps, 1.9 s here) and flushes once a second.
    let mut newest = run_until(&mut stack, &clock, 5_000_000_000);
    kill_recorder(&mut stack);
    stack.interrupt();
    let status = stack
        .wait_exit(TIMEOUT)
        .expect("the launcher hung after the recorder died");
    let _ = clock.for_each(|t| newest = newest.max(t.header.stamp_ns));

    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.starts_with(mcap::MAGIC));
    assert!(
        !bytes.ends_with(mcap::MAGIC),
        "a killed recorder wrote the end magic"
    );
    assert!(mcap::Summary::read(&bytes).is_err() || mcap::Summary::read(&bytes).unwrap().is_none());
    // The streaming reader, as a user would point it at a crashed run.
    let mut read = Vec::new();
    let reader = mcap::io::MessageReader::new_with_options(
        std::io::BufReader::new(std::fs::File::open(&path).unwrap()),
        mcap::sans_io::LinearReaderOptions::default().with_skip_end_magic(true),
    );
    for message in reader {
        match message {
            Ok(m) => read.push(m),
            Err(_) => break,
        }
    }
    let (sliced, _) = read_messages(&bytes, Options::IgnoreEndMagic);
    assert_eq!(sliced.len(), read.len(), "the two readers disagree");
    let ticks: Vec<Tick> = read.iter().filter_map(recorder::decode::<Tick>).collect();
    let truths: Vec<GroundTruth> = read
        .iter()
        .filter_map(recorder::decode::<GroundTruth>)
        .collect();
    let last = ticks.last().expect("no tick survived").header.stamp_ns;
    assert!(
        last >= 2_000_000_000,
        "only {:.3} s of sim/clock survived (the run was at {:.3} s; {status:?})",
        last as f64 * 1e-9,
        newest as f64 * 1e-9
    );
    assert!(
        last <= newest,
        "recorded a tick the simulator never published"
    );
    for (k, tick) in ticks.iter().enumerate() {
        assert_eq!(tick.step, k as u64, "a tick is missing before the cut");
    }
    // Chunks hold whole runs of messages: at most the tick at the cut is partial.
    let c = counts(&read);
    for topic in ["sim/truth", "leader/cmd", "leader/scan", "f1/scan"] {
        assert!(
            c[topic].abs_diff(ticks.len()) <= 1,
            "{topic}: {} vs {} ticks",
            c[topic],
            ticks.len()
        );
    }

    eprintln!(
        "recorder killed with the run at {:.3} s: {} messages, sim/clock up to {:.3} s readable; launcher: {status:?}",
        newest as f64 * 1e-9,
        read.len(),
        last as f64 * 1e-9
    );
    let json = report_json(&path);
    assert_eq!(json["truncated"], true, "{json}");
    let duration = json["duration_s"].as_f64().unwrap();
    let last_truth = truths.last().unwrap().header.stamp_ns as f64 * 1e-9;
    assert!(duration > 0.0, "{json}");
    assert!(
        (duration - last_truth).abs() < 1e-6,
        "report says {duration} s, the file holds truth up to {last_truth} s"
    );
    let (code, table, stderr) = report(&[path.as_os_str()]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(table.contains("cut short"), "{table}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A recorder that is restarted when it fails (and a 50 ms back-off).
const RESTARTED_RECORDER: &str = r#"
[process.recorder]
kind = "recorder"
restart = { policy = "on-failure", max_restarts = 2, backoff_ms = 50 }
"#;

/// The ticks of a recording file (one segment), up to where it can be read.
fn ticks_of(bytes: &[u8]) -> (Vec<Tick>, BTreeMap<String, usize>) {
    let (messages, _) = read_messages(bytes, Options::IgnoreEndMagic);
    let ticks = messages
        .iter()
        .filter_map(recorder::decode::<Tick>)
        .collect();
    (ticks, counts(&messages))
}

/// Issue 18, "a restarted recorder overwrites its recording": the recorder is
/// SIGKILLed mid-run with a restart policy. The first file must stay as it was
/// cut (from step 0), the restarted recorder must write the run's next segment
/// beside it, and the two together must hold every tick from 0 to the end
/// except exactly the stretch `report --json` names in `gaps`.
#[test]
fn a_restarted_recorder_writes_the_next_segment_and_the_report_names_the_gap() {
    let domain = unique_domain("recrestart");
    let dir = scratch("restart");
    let path = dir.join("run.mcap");
    // Long enough to be going when the restarted recorder is up; ended by SIGINT.
    let manifest = support::write_manifest(
        "record-restart",
        &format!(
            "{}{RESTARTED_RECORDER}",
            lockstep_manifest_text("record-restart", 600.0, 3)
        ),
    );
    let mut stack =
        LaunchedStack::launch(&manifest, &domain, &["--record", path.to_str().unwrap()]);
    let rt = support::test_runtime(&domain, "watcher");
    let clock = rt.subscribe(&names::CLOCK.name()).unwrap();
    let progress = rt.subscribe(&names::RECORDER_PROGRESS.name()).unwrap();
    let mut newest = run_until(&mut stack, &clock, 5_000_000_000);
    kill_recorder(&mut stack);
    // The restarted recorder is up, then has written a second's worth of
    // steps the simulator published after it was.
    assert!(
        wait_until(TIMEOUT, || recorder_pids(&mut stack).len() >= 2
            || stack.child.try_wait().unwrap().is_some()),
        "the recorder was not restarted: {:#?}",
        stack.log
    );
    let follow = |stamp_ns: &mut u64| {
        let _ = clock.for_each(|t| *stamp_ns = (*stamp_ns).max(t.header.stamp_ns));
    };
    follow(&mut newest);
    let wanted = newest + 1_000_000_000;
    let mut written = 0;
    assert!(
        wait_until(TIMEOUT, || {
            let _ = progress.wait_for_wakeup(Duration::from_millis(20));
            let _ = progress.for_each(|t| written = written.max(t.header.stamp_ns));
            written >= wanted || stack.child.try_wait().unwrap().is_some()
        }),
        "the restarted recorder did not get to {:.1} s: {:#?}",
        wanted as f64 * 1e-9,
        stack.drain_log()
    );
    stack.interrupt();
    let status = stack.wait_exit(TIMEOUT).expect("the restarted run hung");
    assert!(status.success(), "{status:?}: {:#?}", stack.log);
    assert_eq!(
        recorder_pids(&mut stack).len(),
        2,
        "the recorder was not restarted once: {:#?}",
        stack.log
    );
    follow(&mut newest);
    let steps = newest / STEP_NS + 1;

    let second = recorder::segment_path(&path, 1);
    assert_eq!(second, dir.join("run.1.mcap"));
    assert!(!recorder::segment_path(&path, 2).exists());
    let (first_bytes, second_bytes) = (
        std::fs::read(&path).unwrap(),
        std::fs::read(&second).unwrap(),
    );
    assert!(
        !first_bytes.ends_with(mcap::MAGIC),
        "the first segment was finished (or rewritten) after its recorder was killed"
    );
    let (_, error) = read_messages(&second_bytes, Options::ValidateChunkCrcs);
    assert_eq!(error, None, "the restarted recorder's segment is not whole");
    let (ticks0, counts0) = ticks_of(&first_bytes);
    let (ticks1, counts1) = ticks_of(&second_bytes);
    assert_eq!(
        ticks0.first().map(|t| t.step),
        Some(0),
        "the first segment does not start at step 0: it was overwritten"
    );
    // Whole steps: the restarted recorder left out the step it joined in;
    // the cut one may end inside its last step.
    assert!(
        !ticks1.is_empty(),
        "the restarted recorder wrote no tick: {:#?}",
        stack.log
    );
    for topic in [
        "sim/truth",
        "leader/scan",
        "f1/scan",
        "leader/base",
        "leader/cmd",
    ] {
        let (n0, n1) = (counts0.get(topic), counts1.get(topic));
        assert_eq!(n1, Some(&ticks1.len()), "segment 1, {topic}: {counts1:?}");
        assert!(
            n0.is_some_and(|n| n.abs_diff(ticks0.len()) <= 1),
            "segment 0, {topic}: {n0:?} vs {} ticks",
            ticks0.len()
        );
    }

    let json = report_json(&path);
    assert_eq!(json["truncated"], false, "{json}");
    assert!(json["damage"].is_null(), "{json}");
    assert_eq!(json["trailing_bytes"], 0, "{json}");
    let gaps = json["gaps"].as_array().unwrap();
    assert_eq!(gaps.len(), 1, "{json}");
    let (from_s, to_s) = (
        gaps[0]["from_s"].as_f64().unwrap(),
        gaps[0]["to_s"].as_f64().unwrap(),
    );
    let ended: Vec<&str> = json["segments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["ended"].as_str().unwrap())
        .collect();
    assert_eq!(ended, ["cut_short", "finished"], "{json}");
    // Every tick from 0 to the end, except exactly those strictly inside the gap.
    let present: BTreeSet<u64> = ticks0.iter().chain(&ticks1).map(|t| t.step).collect();
    assert_eq!(
        present.len(),
        ticks0.len() + ticks1.len(),
        "a tick is in both segments"
    );
    assert_eq!(
        ticks1.last().map(|t| t.step),
        Some(steps - 1),
        "the recording does not reach the run's last step"
    );
    let mut missing = 0;
    for k in 0..steps {
        let t = (k * STEP_NS) as f64 * 1e-9;
        let inside = t > from_s + 1e-6 && t < to_s - 1e-6;
        assert_eq!(
            present.contains(&k),
            !inside,
            "step {k} at {t:.4} s; the report's gap is {from_s:.4}..{to_s:.4} s"
        );
        missing += usize::from(inside);
    }
    assert!(missing > 0, "no tick is missing: the gap is empty");
    let s = |t: &Tick| t.header.stamp_ns as f64 * 1e-9;
    assert!(
        (s(ticks0.last().unwrap()) - from_s).abs() < 1e-6,
        "{from_s}"
    );
    assert!((s(&ticks1[0]) - to_s).abs() < 1e-6, "{to_s}");
    let duration = json["duration_s"].as_f64().unwrap();
    assert!(
        (duration - (steps - 1) as f64 * STEP_S).abs() < 1e-6,
        "report duration {duration}"
    );
    let (code, table, stderr) = report(&[path.as_os_str()]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(table.contains("gap: nothing recorded between"), "{table}");
    eprintln!(
        "recorder restarted: segment 0 to {from_s:.3} s, segment 1 from {to_s:.3} s, {missing} of {steps} steps missing"
    );

    // A new launch is a new run: the old segments go, none is read with it.
    record_run(
        &lockstep_manifest("record-restart-2", 2.0, 3),
        &path,
        "recrestart2",
    );
    assert!(!second.exists(), "a stale segment survived a new launch");
    let json = report_json(&path);
    assert_eq!(json["scenario"], "record-restart-2", "{json}");
    assert!(json["gaps"].as_array().unwrap().is_empty(), "{json}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `echelon replay ARGS…` into a fresh domain with no node: exit code, stderr.
fn replay(path: &Path) -> (Option<i32>, String) {
    let domain = unique_domain("recreplay");
    let output = Command::new(support::echelon())
        .arg("replay")
        .arg(path)
        .args(["--domain", domain.name()])
        .output()
        .unwrap();
    (
        output.status.code(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

/// The byte range of a chunk record, from its index entry.
fn chunk_range(chunk: &mcap::records::ChunkIndex) -> std::ops::Range<usize> {
    chunk.chunk_start_offset as usize..(chunk.chunk_start_offset + chunk.chunk_length) as usize
}

/// Issue 18, "reordered chunks silently change the results": two whole, valid
/// chunk records swapped. The report must say the recording is damaged where
/// the first chunk is out of place (and report only what comes before it),
/// with the summary's chunk index or, in a file without a summary, the log
/// times alone; replay must fail on it.
#[test]
fn report_and_replay_refuse_a_recording_with_chunks_swapped() {
    let dir = scratch("swapped");
    let path = dir.join("run.mcap");
    record_run(
        &lockstep_manifest("record-swapped", 5.0, 4),
        &path,
        "recswap",
    );
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let index = &summary.chunk_indexes;
    assert!(index.len() >= 4, "{} chunks", index.len());
    let (a, b) = (chunk_range(&index[1]), chunk_range(&index[2]));
    let swapped = recorder::testing::swap_chunks(&bytes, &index[1], &index[2]).unwrap();
    let swapped_path = dir.join("swapped.mcap");
    std::fs::write(&swapped_path, &swapped).unwrap();
    // As a killed recorder leaves a file: no summary (cut before chunk 3).
    let unfinished_path = dir.join("swapped-unfinished.mcap");
    std::fs::write(
        &unfinished_path,
        &swapped[..index[3].chunk_start_offset as usize],
    )
    .unwrap();

    let whole = report_json(&path);
    assert!(whole["damage"].is_null(), "{whole}");
    // With the index, the reading stops at the first chunk out of place; by the
    // log times alone, at the first that goes back (chunk 1, after chunk 2).
    let s = |ns: u64| ns as f64 * 1e-9;
    for (file, at, reported_to_s) in [
        (&swapped_path, a.start, s(index[1].message_start_time)),
        (
            &unfinished_path,
            a.start + (b.end - b.start) + (b.start - a.end),
            s(index[2].message_end_time),
        ),
    ] {
        let json = report_json(file);
        let damage = json["damage"]
            .as_str()
            .unwrap_or_else(|| panic!("{}: no damage: {json}", file.display()));
        assert!(
            damage.contains("chunk") && damage.contains(&format!("at byte {at} ")),
            "{}: {damage}",
            file.display()
        );
        assert_eq!(json["truncated"], true, "{json}");
        let duration = json["duration_s"].as_f64().unwrap();
        assert!(
            duration <= reported_to_s,
            "{}: {duration} s reported, past the damage",
            file.display()
        );
        let (code, stderr) = replay(file);
        assert!(
            code.is_some_and(|c| c != 0),
            "{}: replay exit {code:?}",
            file.display()
        );
        assert!(
            stderr.contains("damaged") && stderr.contains(&format!("at byte {at} ")),
            "{}: {stderr}",
            file.display()
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 18, "honest claims": garbage after the footer is not a cut (every
/// message was read: `trailing_bytes`, the same metrics); damage in the first
/// chunk still gives the report's JSON, with the damage; replay of a damaged
/// recording fails and says where.
#[test]
fn report_tells_trailing_bytes_from_a_cut_and_damage_from_nothing() {
    let dir = scratch("honest");
    let path = dir.join("run.mcap");
    record_run(
        &lockstep_manifest("record-honest", 5.0, 6),
        &path,
        "rechonest",
    );
    let bytes = std::fs::read(&path).unwrap();
    let whole = report_json(&path);

    let extended = dir.join("extended.mcap");
    let garbage = b"appended after the footer by a copy gone wrong";
    std::fs::write(&extended, [&bytes[..], garbage].concat()).unwrap();
    let json = report_json(&extended);
    assert_eq!(json["truncated"], false, "{json}");
    assert!(json["damage"].is_null(), "{json}");
    assert_eq!(json["trailing_bytes"], garbage.len(), "{json}");
    assert_eq!(json["robots"], whole["robots"], "the metrics changed");
    assert_eq!(json["duration_s"], whole["duration_s"]);
    let (code, table, stderr) = report(&[extended.as_os_str()]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        table.contains("after the end of the recording") && !table.contains("cut short"),
        "{table}"
    );
    let (code, stderr) = replay(&extended);
    assert_eq!(code, Some(0), "replay of a whole recording: {stderr}");

    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let first = &summary.chunk_indexes[0];
    let mut damaged = bytes.clone();
    let middle = (first.chunk_start_offset + first.chunk_length / 2) as usize;
    damaged[middle] ^= 0x10;
    let damaged_path = dir.join("first-chunk.mcap");
    std::fs::write(&damaged_path, &damaged).unwrap();
    let (code, stdout, stderr) = report(&[damaged_path.as_os_str(), "--json".as_ref()]);
    assert_eq!(code, Some(0), "{stderr}");
    let json: serde_json::Value =
        serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"));
    let damage = json["damage"].as_str().unwrap_or_else(|| panic!("{json}"));
    let at = format!("at byte {} ", first.chunk_start_offset);
    assert!(damage.contains(&at), "{damage}");
    assert_eq!(json["truncated"], true, "{json}");
    let (code, stderr) = replay(&damaged_path);
    assert!(
        code.is_some_and(|c| c != 0),
        "replay exit {code:?}: {stderr}"
    );
    assert!(
        stderr.contains("damaged") && stderr.contains(&at),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 18, "honest claims": `replay --compare` on a recording that lacks
/// some of the node's inputs (here two camera detections the recorder never
/// got) must not count the outputs from there as the node's differences: it
/// reports them apart, and the estimates before them must reproduce.
#[test]
fn replay_counts_outputs_after_inputs_the_recording_lacks_apart() {
    let dir = scratch("lostinput");
    let full = dir.join("full.mcap");
    let manifest = support::repo().join("launch/sim/flexible.toml");
    {
        let domain = unique_domain("reclost");
        let mut stack = LaunchedStack::launch(
            &manifest,
            &domain,
            &[
                "--record",
                full.to_str().unwrap(),
                "--set",
                "duration_s=6.0",
            ],
        );
        let status = stack.wait_exit(TIMEOUT).expect("the run did not finish");
        assert!(status.success(), "{:#?}", stack.log);
    }
    // The same recording without two of f1's detections after 3 s, as if the
    // recorder had lost them: the estimator's filter goes another way.
    let bytes = std::fs::read(&full).unwrap();
    let lost = dir.join("lost.mcap");
    let cut_from = 3_000_000_000;
    let mut dropped = Vec::new();
    {
        let mut writer = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&lost).unwrap(),
        ))
        .unwrap();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == "f1/leader_detection"
                && m.publish_time >= cut_from
                && dropped.len() < 2
            {
                dropped.push(m.publish_time);
                continue;
            }
            writer.write(&m).unwrap();
        }
        writer.finish().unwrap();
    }
    assert_eq!(dropped.len(), 2);
    let domain = unique_domain("reclostreplay");
    let mut estimator = Command::new(support::echelon())
        .args([
            "node",
            "--process",
            "f1-estimator",
            "--domain",
            domain.name(),
        ])
        .arg("--manifest")
        .arg(&manifest)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let output = Command::new(support::echelon())
        .arg("replay")
        .arg(&lost)
        .args(["--domain", domain.name()])
        .args([
            "--topics",
            "sim/clock,f1/leader_detection,f1/base,leader/base",
        ])
        .args([
            "--wait-for",
            "f1/leader_estimate",
            "--compare",
            "f1/leader_estimate",
        ])
        .args(["--deadline-ms", "1000"])
        .output()
        .unwrap();
    let _ = estimator.kill();
    let _ = estimator.wait();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stdout}{stderr}");
    // Every estimate up to the first lost input reproduces, and those after it
    // are reported apart.
    let line = stdout
        .lines()
        .find(|l| l.contains("not counted"))
        .unwrap_or_else(|| panic!("outputs after the lost inputs not reported apart: {stdout}"));
    let before = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == "f1/leader_estimate" && m.publish_time < dropped[0])
        .count();
    let words: Vec<&str> = stdout.split_whitespace().collect();
    let total: usize = words[3].parse().unwrap();
    let after: usize = line
        .split_once(": ")
        .and_then(|(_, rest)| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{line}"));
    assert_eq!(after, total - before, "{stdout}");
    assert!(
        line.ends_with(" not") && !line.ends_with(" 0 not"),
        "every estimate reproduced without the lost detections: the test shows nothing: {line}"
    );
    eprintln!("{line}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A finished recording with a damaged chunk (one flipped byte, as a bad disk
/// or a copy gone wrong leaves it): the report says where it stopped and why,
/// reports the part before the damage, and exits 0. The mcap crate's own
/// reader aborted the process on this (a garbage length inside the chunk).
#[test]
fn report_on_a_damaged_recording_says_so_and_reports_the_part_before_it() {
    let dir = scratch("damaged");
    let path = dir.join("run.mcap");
    record_run(
        &lockstep_manifest("record-damaged", 5.0, 4),
        &path,
        "recdmg",
    );
    let mut bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert!(
        summary.chunk_indexes.len() >= 4,
        "{}",
        summary.chunk_indexes.len()
    );
    let chunk = &summary.chunk_indexes[2];
    // Opcode, length, two times, uncompressed size, CRC, "lz4", records' length.
    let records_at = chunk.chunk_start_offset as usize + 1 + 8 * 4 + 4 + 4 + 3 + 8;
    bytes[records_at + chunk.compressed_size as usize / 2] ^= 0x10;
    let damaged = dir.join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();

    let whole = report_json(&path);
    assert_eq!(whole["truncated"], false, "{whole}");
    assert!(whole["damage"].is_null(), "{whole}");
    let json = report_json(&damaged);
    assert_eq!(json["truncated"], true, "{json}");
    let damage = json["damage"]
        .as_str()
        .unwrap_or_else(|| panic!("no damage: {json}"));
    assert!(damage.contains("at byte"), "{damage}");
    let (duration, full) = (
        json["duration_s"].as_f64().unwrap(),
        whole["duration_s"].as_f64().unwrap(),
    );
    // Chunks are cut every second of stack time: the damage is in the third.
    assert!(duration > 1.0 && duration < 3.1, "{duration} s of {full} s");
    let (code, table, stderr) = report(&[damaged.as_os_str()]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(table.contains("recording damaged"), "{table}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn report_refuses_what_is_not_a_recording_and_lists_what_a_recording_lacks() {
    let dir = scratch("badfiles");
    let text = dir.join("notes.mcap");
    std::fs::write(&text, "a shopping list, not a recording\n").unwrap();
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let missing = dir.join("missing.mcap");
    for (file, why) in [
        (&text, "not an MCAP file"),
        (&empty, "is empty"),
        (&missing, "No such file"),
    ] {
        let (code, stdout, stderr) = report(&[file.as_os_str(), "--json".as_ref()]);
        assert!(
            code.is_some_and(|c| c != 0),
            "{}: exit {code:?}",
            file.display()
        );
        assert!(
            stderr.contains(why) && stderr.contains(&*file.to_string_lossy()),
            "{}: wanted {why:?} and the file's name in {stderr:?}",
            file.display()
        );
        assert!(stdout.is_empty(), "{stdout}");
    }

    // A real-time stack without the simulator (as on the robots): no sim/truth.
    // The test plays the robot: commands on leader/cmd and ticks on sim/clock,
    // until the recorder says (recorder/progress) it has written the last tick.
    let domain = unique_domain("recnotruth");
    let urdf = support::repo().join("robots/p3at.urdf");
    let manifest = support::write_manifest(
        "record-notruth",
        &format!(
            "name = \"record-notruth\"\nmode = \"realtime\"\nduration_s = 120.0\n\
             [robots.leader]\nurdf = \"{}\"\n\
             [process.ticker]\nkind = \"ticker\"\n[process.ticker.params]\nrate_hz = 5.0\n\
             output = \"demo/ticks\"\n",
            urdf.display()
        ),
    );
    let path = dir.join("robot.mcap");
    let mut stack =
        LaunchedStack::launch(&manifest, &domain, &["--record", path.to_str().unwrap()]);
    assert!(
        wait_until(TIMEOUT, || {
            stack
                .drain_log()
                .iter()
                .any(|l| l.contains("stack \"record-notruth\" up"))
                || stack.child.try_wait().unwrap().is_some()
        }),
        "the stack did not come up"
    );
    let rt = support::test_runtime(&domain, "robot");
    let progress = rt.subscribe(&names::RECORDER_PROGRESS.name()).unwrap();
    let mut cmd = rt.publish(&names::CMD.of("leader")).unwrap();
    let mut clock = rt.publish(&names::CLOCK.name()).unwrap();
    let n = 20u64;
    for k in 0..n {
        let header = Header {
            stamp_ns: k * 100_000_000,
            ..Header::EMPTY
        };
        let v = if k == 7 { 0.35 } else { 0.2 };
        cmd.publish(&BaseCommand::new(
            header,
            BodyVelocity {
                v_mps: v,
                omega_radps: -0.1,
            },
        ))
        .unwrap();
        clock
            .publish(&Tick {
                header,
                step: k,
                period_ns: 100_000_000,
            })
            .unwrap();
    }
    let mut written = None;
    assert!(
        wait_until(TIMEOUT, || {
            let _ = progress.wait_for_wakeup(Duration::from_millis(20));
            progress
                .for_each(|t| written = Some(t.step.max(written.unwrap_or(0))))
                .unwrap();
            written == Some(n - 1)
        }),
        "the recorder did not write the last tick: {written:?}: {:#?}",
        stack.drain_log()
    );
    stack.interrupt();
    let status = stack.wait_exit(TIMEOUT).expect("the stack did not stop");
    assert!(status.success(), "{status:?}: {:#?}", stack.log);
    let json = report_json(&path);
    let missing: Vec<&str> = json["missing"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|m| m.as_str())
        .collect();
    assert!(
        missing.iter().any(|m| m.contains("sim/truth")),
        "missing = {missing:?}"
    );
    assert_eq!(json["truncated"], false);
    let leader = &json["robots"]["leader"];
    assert_eq!(leader["max_abs_v"].as_f64(), Some(0.35), "{json}");
    assert_eq!(leader["max_abs_omega"].as_f64(), Some(0.1), "{json}");
    let (code, table, stderr) = report(&[path.as_os_str()]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(table.contains("note: no sim/truth"), "{table}");

    // The same recording cut right after its header: MCAP, but no message.
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..64]).unwrap();
    let (code, _, stderr) = report(&[cut.as_os_str()]);
    assert!(code.is_some_and(|c| c != 0), "cut file: exit {code:?}");
    assert!(stderr.contains("holds no messages"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}

// ---------------------------------------------------------------------------------------
// The Foxglove layout
// ---------------------------------------------------------------------------------------

/// What the recorder writes for the chapter 5 robots: one message of every type
/// on every topic (valid where a view depends on it), written by the recorder
/// library into memory. Topic → (schema name, the JSON Schema's properties).
fn recorder_topics(robots: &[&str]) -> BTreeMap<String, (String, BTreeSet<String>)> {
    let setup = recorder::RecordingSetup {
        manifest_toml: String::new(),
        seed: 0,
        software_version: "test".into(),
        robots: robots
            .iter()
            .map(|r| recorder::RobotFrames {
                laser_mount: Some(Pose2::new(0.2, 0.0, 0.0)),
                camera_mount: Some(Pose2::new(0.1, 0.0, 0.0)),
                body_radius_m: Some(0.35),
                ..recorder::RobotFrames::new(*r)
            })
            .collect(),
        world_obstacles: Vec::new(),
    };
    let mut rec = recorder::Recording::new(
        Cursor::new(Vec::new()),
        &setup,
        &recorder::RecordingOptions::default(),
    )
    .unwrap();
    let header = Header {
        stamp_ns: 1_000_000,
        ..Header::EMPTY
    };
    let pose = Pose2::new(1.0, 0.5, 0.1);
    let t = header.stamp_ns;
    for r in robots {
        let mut scan = LaserScan::empty();
        scan.header = header;
        scan.push(2.0, true).unwrap();
        rec.record(&names::SCAN.of(r).to_string(), &scan, t)
            .unwrap();
        let detection = LeaderDetection::new(header, Some(2.0), Some(0.1), Some(0.0), 1.0);
        rec.record(&names::LEADER_DETECTION.of(r).to_string(), &detection, t)
            .unwrap();
        let mut base = BaseState::empty();
        base.header = header;
        rec.record(&names::BASE.of(r).to_string(), &base, t)
            .unwrap();
        let velocity = BodyVelocity {
            v_mps: 0.3,
            omega_radps: 0.1,
        };
        rec.record(
            &names::CMD.of(r).to_string(),
            &BaseCommand::new(header, velocity),
            t,
        )
        .unwrap();
        let localisation = LocalisationPose {
            header,
            pose,
            ..LocalisationPose::default()
        };
        rec.record(&names::POSE.of(r).to_string(), &localisation, t)
            .unwrap();
        let estimate = RelativePoseEstimate::new(
            header,
            pose,
            [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.01]],
            3000.0,
            6000,
        );
        rec.record(&names::LEADER_ESTIMATE.of(r).to_string(), &estimate, t)
            .unwrap();
        let mut track = LeaderTrack::empty();
        track.header = header;
        track.push(t, pose).unwrap();
        rec.record(&names::LEADER_TRACK.of(r).to_string(), &track, t)
            .unwrap();
        let reference = Reference::new(header, pose, 0.4, 0.0, 0.0);
        rec.record(&names::REFERENCE.of(r).to_string(), &reference, t)
            .unwrap();
        let status = ControlStatus::new(header, Strategy::Flexible);
        rec.record(&names::CONTROL_STATUS.of(r).to_string(), &status, t)
            .unwrap();
    }
    let mut truth = GroundTruth::empty();
    truth.header = header;
    for _ in robots {
        truth.push(pose, BodyVelocity::default(), false).unwrap();
    }
    rec.record(&names::TRUTH.name().to_string(), &truth, t)
        .unwrap();
    let tick = Tick {
        header,
        step: 0,
        period_ns: STEP_NS,
    };
    rec.record(&names::CLOCK.name().to_string(), &tick, t)
        .unwrap();
    let fleet = FormationReference::new(header, pose, 0.4, 0.0);
    rec.record(&names::FLEET_REFERENCE.name().to_string(), &fleet, t)
        .unwrap();
    let (out, _) = rec.finish().unwrap();
    let bytes = out.into_inner();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().unwrap();
            let properties = if schema.encoding == "jsonschema" {
                let json: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
                json["properties"]
                    .as_object()
                    .map(|p| p.keys().cloned().collect())
                    .unwrap_or_default()
            } else {
                BTreeSet::new()
            };
            (c.topic.clone(), (schema.name.clone(), properties))
        })
        .collect()
}

/// Every panel id a layout tree names (a leaf is a panel id; a split has
/// `first` and `second`).
fn layout_panels(node: &serde_json::Value, out: &mut BTreeSet<String>) {
    match node {
        serde_json::Value::String(id) => {
            out.insert(id.clone());
        }
        serde_json::Value::Object(split) => {
            assert!(
                matches!(split["direction"].as_str(), Some("row" | "column")),
                "bad split {split:?}"
            );
            layout_panels(&split["first"], out);
            layout_panels(&split["second"], out);
        }
        other => panic!("bad layout node {other}"),
    }
}

#[test]
fn the_foxglove_layout_names_only_what_the_recorder_writes() {
    let path = support::repo().join("launch/foxglove/echelon.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).unwrap();
    let configs = layout["configById"].as_object().expect("no configById");
    let mut panels = BTreeSet::new();
    layout_panels(&layout["layout"], &mut panels);
    let configured: BTreeSet<String> = configs.keys().cloned().collect();
    assert_eq!(
        panels, configured,
        "panels in the tree vs configured panels"
    );

    let written = recorder_topics(&["leader", "f1", "f2"]);
    // A topic the recorder writes, optionally with a field of its JSON Schema.
    let check = |panel: &str, path: &str| {
        let (topic, field) = match path.split_once('.') {
            Some((t, f)) => (t, Some(f)),
            None => (path, None),
        };
        let (schema, properties) = written
            .get(topic)
            .unwrap_or_else(|| panic!("{panel}: the recorder writes no {topic}"));
        if let Some(field) = field {
            let first = field.split(['.', '[']).next().unwrap();
            assert!(
                properties.contains(first),
                "{panel}: {topic} ({schema}) has no field {first}: {properties:?}"
            );
        }
        schema.clone()
    };
    let mut kinds = BTreeSet::new();
    let mut named = 0;
    for (id, config) in configs {
        let kind = id.split('!').next().unwrap();
        kinds.insert(kind.to_owned());
        match kind {
            "3D" => {
                assert_eq!(config["followTf"], recorder::WORLD_FRAME);
                let topics = config["topics"]
                    .as_object()
                    .expect("3D panel without topics");
                for topic in topics.keys() {
                    let schema = check(id, topic);
                    assert!(schema.starts_with("foxglove."), "{id}: {topic} is {schema}");
                    named += 1;
                }
                for needed in ["/world", "/leader/scan", "/f1/scan", "/f2/scan"] {
                    assert!(topics.contains_key(needed), "{id} does not show {needed}");
                }
            }
            "Plot" | "StateTransitions" => {
                let paths = config["paths"].as_array().expect("no paths");
                assert!(!paths.is_empty(), "{id}");
                for p in paths {
                    let value = p["value"].as_str().expect("path without value");
                    assert!(value.contains('.'), "{id}: {value} names no field");
                    let schema = check(id, value);
                    assert!(
                        schema.starts_with("echelon.viz."),
                        "{id}: {value} is {schema}"
                    );
                    named += 1;
                }
            }
            "RosOut" => {
                let topic = config["topicToRender"].as_str().expect("no topicToRender");
                assert_eq!(check(id, topic), "foxglove.Log");
                named += 1;
            }
            other => panic!("unexpected panel kind {other}"),
        }
    }
    assert_eq!(
        kinds,
        ["3D", "Plot", "RosOut", "StateTransitions"]
            .map(String::from)
            .into(),
    );
    assert!(named >= 20, "only {named} topics named");
    // The plots the scenarios are read by.
    for needed in [
        "/leader/cmd.v_mps",
        "/f1/cmd.omega_radps",
        "/f1/leader_estimate/status.n_eff",
        "/f1/reference/status.e_norm_m",
        "/f1/control_status.region",
    ] {
        assert!(
            text.contains(&format!("\"{needed}\"")),
            "the layout has no {needed}"
        );
    }
}
