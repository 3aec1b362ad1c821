//! The recorder process over real iceoryx2 (in one test process, a thread per
//! runtime): a driver plays the simulator and the stages of a lockstep stack,
//! holding each tick until `recorder/progress` is within its window, then stops
//! the recorder as the launcher would; the file is complete, every message is in
//! it once, and two runs with different scheduling give the same bytes.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use interfaces::geometry::Pose2;
use interfaces::msg::{
    BaseCommand, BaseState, ControlStatus, GroundTruth, Header, LaserScan, LocalisationPose,
    Strategy, Tick,
};
use interfaces::robot_model::{BodyVelocity, WheelSpeeds};
use interfaces::runtime::{LoopExit, Mode};
use interfaces::testing::{runtime, unique_domain, wait_until};
use interfaces::topic::names;
use recorder::{RAW_ENCODING, RecorderParams, RecordingSetup, RobotFrames, TopicList};

const TIMEOUT: Duration = Duration::from_secs(20);
const TS_NS: u64 = 33_333_333;
/// The driver's window: it publishes tick k only once progress ≥ k − WINDOW
/// (must exceed the recorder's commit lag of 2).
const WINDOW: u64 = 3;

fn setup() -> RecordingSetup {
    RecordingSetup {
        manifest_toml: "# test".into(),
        seed: 1,
        software_version: "test".into(),
        robots: vec![RobotFrames {
            laser_mount: Some(Pose2::new(0.13, 0.0, 0.0)),
            ..RobotFrames::new("f1")
        }],
        world_obstacles: Vec::new(),
    }
}

fn temp_path(name: &str) -> PathBuf {
    std::env::temp_dir()
        .join(format!("echelon-recorder-node-{}", std::process::id()))
        .join(name)
}

/// Runs a recorder and a driver for `ticks` ticks; `jitter` makes the driver
/// sleep at some places (other scheduling, same messages). Returns the file.
fn run_stack(tag: &str, mode: Mode, ticks: u64, jitter: bool) -> Vec<u8> {
    let domain = unique_domain(tag);
    let path = temp_path(&format!("{tag}.mcap"));
    let params = RecorderParams {
        path: path.clone(),
        ..RecorderParams::default()
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let node_domain = domain.0.clone();
    let recorder = std::thread::spawn(move || {
        let rt = runtime(&node_domain, "recorder", mode);
        tx.send(rt.shutdown_handle()).unwrap();
        recorder::node::run(&rt, &params, setup(), &TopicList::stack(&["f1"])).unwrap()
    });
    let shutdown = rx.recv().unwrap();

    let rt = runtime(&domain.0, "driver", mode);
    let progress = rt.subscribe(&names::RECORDER_PROGRESS.name()).unwrap();
    // The recorder opens its progress port after all its subscriptions.
    assert!(
        wait_until(TIMEOUT, || progress.port_counts().0 == 1),
        "the recorder never came up"
    );
    let mut scan_port = rt.publish(&names::SCAN.of("f1")).unwrap();
    let mut base_port = rt.publish(&names::BASE.of("f1")).unwrap();
    let mut pose_port = rt.publish(&names::POSE.of("f1")).unwrap();
    let mut truth_port = rt.publish(&names::TRUTH.name()).unwrap();
    let mut clock_port = rt.publish(&names::CLOCK.name()).unwrap();
    let mut cmd_port = rt.publish(&names::CMD.of("f1")).unwrap();
    let mut status_port = rt.publish(&names::CONTROL_STATUS.of("f1")).unwrap();

    let mut done: Option<u64> = None;
    let mut scan = LaserScan::empty();
    for k in 0..ticks {
        let t = k * TS_NS;
        if mode == Mode::Lockstep && k >= WINDOW {
            let ok = wait_until(TIMEOUT, || {
                progress.for_each(|p| done = Some(p.step)).unwrap();
                done.is_some_and(|d| d + WINDOW >= k)
            });
            assert!(ok, "no progress for tick {k} (done: {done:?})");
        }
        // The simulator's step: sensors, truth, then the tick.
        scan.header = Header::new(t);
        scan.angle_min_rad = -1.0;
        scan.angle_increment_rad = 0.01;
        scan.set_len(201).unwrap();
        for i in 0..201 {
            scan.set(i, 1.0 + 0.001 * k as f32, i != 100).unwrap();
        }
        scan_port.publish(&scan).unwrap();
        let pose = Pose2::new(0.01 * k as f64, 0.0, 0.0);
        base_port
            .publish(&BaseState::new(
                Header::new(t),
                WheelSpeeds {
                    left_mps: 0.3,
                    right_mps: 0.3,
                },
                pose,
                BodyVelocity {
                    v_mps: 0.3,
                    omega_radps: 0.0,
                },
            ))
            .unwrap();
        pose_port
            .publish(&LocalisationPose {
                header: Header::new(t),
                pose,
                covariance: [[0.0; 3]; 3],
            })
            .unwrap();
        let mut truth = GroundTruth::empty();
        truth.header = Header::new(t);
        truth
            .push(
                pose,
                BodyVelocity {
                    v_mps: 0.3,
                    omega_radps: 0.0,
                },
                false,
            )
            .unwrap();
        truth_port.publish(&truth).unwrap();
        if jitter && k % 3 == 0 {
            std::thread::sleep(Duration::from_millis(2));
        }
        clock_port
            .publish(&Tick {
                header: Header::new(t),
                step: k,
                period_ns: TS_NS,
            })
            .unwrap();
        // The controller, after the tick: its status sometimes before, sometimes
        // after its command.
        let cmd = BaseCommand::new(
            Header::new(t),
            BodyVelocity {
                v_mps: 0.3,
                omega_radps: 0.0,
            },
        );
        let status = ControlStatus::new(Header::new(t), Strategy::Path);
        if jitter && k % 2 == 0 {
            status_port.publish(&status).unwrap();
            std::thread::sleep(Duration::from_micros(500));
            cmd_port.publish(&cmd).unwrap();
        } else {
            cmd_port.publish(&cmd).unwrap();
            status_port.publish(&status).unwrap();
        }
    }
    if mode == Mode::Lockstep {
        // Everything but the last commit-lag ticks is written before the stop.
        assert!(wait_until(TIMEOUT, || {
            progress.for_each(|p| done = Some(p.step)).unwrap();
            done == Some(ticks - 3)
        }));
    }
    shutdown.request();
    assert_eq!(recorder.join().unwrap(), LoopExit::Shutdown);
    let bytes = std::fs::read(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    bytes
}

fn raw_counts(bytes: &[u8]) -> BTreeMap<String, Vec<(u64, u64)>> {
    let mut out: BTreeMap<String, Vec<(u64, u64)>> = BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.message_encoding == RAW_ENCODING {
            out.entry(m.channel.topic.clone())
                .or_default()
                .push((m.log_time, m.publish_time));
        }
    }
    out
}

#[test]
fn lockstep_recording_is_complete_and_independent_of_scheduling() {
    let ticks = 90;
    let a = run_stack("a", Mode::Lockstep, ticks, false);
    let b = run_stack("b", Mode::Lockstep, ticks, true);
    let summary = mcap::Summary::read(&a).unwrap().expect("a finished file");
    // 11 raw channels (every listed topic, with or without messages) + views.
    assert_eq!(
        summary
            .channels
            .values()
            .filter(|c| c.message_encoding == RAW_ENCODING)
            .count(),
        11
    );
    let counts = raw_counts(&a);
    for topic in [
        "f1/scan",
        "f1/base",
        "f1/pose",
        "f1/cmd",
        "f1/control_status",
        "sim/clock",
        "sim/truth",
    ] {
        let times = &counts[topic];
        assert_eq!(times.len() as u64, ticks, "{topic}");
        for (k, (log, publish)) in times.iter().enumerate() {
            assert_eq!(
                (*log, *publish),
                (k as u64 * TS_NS, k as u64 * TS_NS),
                "{topic}"
            );
        }
    }
    assert!(a == b, "scheduling changed the recording");
    // One chunk per second of stack time (3 s).
    assert_eq!(summary.chunk_indexes.len(), 3);
}

#[test]
fn real_time_recording_logs_at_arrival() {
    let ticks = 30;
    let bytes = run_stack("rt", Mode::Realtime, ticks, false);
    assert!(mcap::Summary::read(&bytes).unwrap().is_some());
    let counts = raw_counts(&bytes);
    let clock = &counts["sim/clock"];
    assert_eq!(clock.len() as u64, ticks);
    // publish_time is the stamp; log_time the (monotonic) time of recording.
    assert!(
        clock
            .iter()
            .enumerate()
            .all(|(k, (_, p))| *p == k as u64 * TS_NS)
    );
    assert!(clock.iter().all(|(log, _)| *log > 0));
    let mut all: Vec<u64> = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        all.push(m.unwrap().log_time);
    }
    assert!(all.windows(2).all(|w| w[0] <= w[1]));
}

#[test]
fn an_unwritable_path_fails_before_ready() {
    let domain = unique_domain("bad");
    let rt = runtime(&domain.0, "recorder", Mode::Lockstep);
    let blocker = temp_path("blocker");
    std::fs::create_dir_all(blocker.parent().unwrap()).unwrap();
    std::fs::write(&blocker, b"a file, not a directory").unwrap();
    let params = RecorderParams {
        path: Path::new(&blocker).join("x.mcap"),
        ..RecorderParams::default()
    };
    let err = recorder::node::run(&rt, &params, setup(), &TopicList::stack(&["f1"])).unwrap_err();
    assert!(err.to_string().contains("cannot create"), "{err}");
    let _ = std::fs::remove_file(&blocker);
}
