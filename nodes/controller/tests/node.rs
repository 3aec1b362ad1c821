//! The controller process over real iceoryx2, in lockstep: every input subscribed
//! before `{r}/cmd` appears; one status and one command per trigger, stamped like it;
//! the stop contract (no reference, stale input, end of path, shutdown); samples
//! newer than the tick held back; and a steady-state loop that allocates nothing
//! beyond iceoryx2's one allocation per sent sample.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use controller::flexible::{TrackingGains, tracking_law};
use controller::{ControllerParams, run};
use interfaces::geometry::Pose2;
use interfaces::msg::{
    BaseCommand, BaseState, ControlStatus, Header, LaserScan, LocalisationPose, Reference, Region,
    RelativePoseEstimate, StopReason, Strategy, Tick,
};
use interfaces::robot_model::{BodyVelocity, DiffDrive, VelocityLimits, unicycle_step};
use interfaces::runtime::alloc::{CountingAllocator, count_this_thread};
use interfaces::runtime::{Mode, Placement, RobotInfo, Subscription};
use interfaces::testing::{lockstep_runtime, runtime, unique_domain, wait_until};
use interfaces::topic::names;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

fn p3at() -> VelocityLimits {
    VelocityLimits::new(-1.2, 1.2, 5.235988).unwrap()
}
fn robot(name: &str) -> RobotInfo {
    RobotInfo {
        name: name.to_owned(),
        drive: DiffDrive::new(0.394).unwrap(),
        limits: p3at(),
        radius_m: 0.4,
    }
}
const TIMEOUT: Duration = Duration::from_secs(10);
const TS_NS: u64 = 33_333_333;

/// 271 beams 1° apart over [−135°, 135°] from a laser at the P3-AT mount, all at
/// 20 m except `points` (body-frame points, each put on its nearest beam).
fn scan(t: u64, points: &[[f64; 2]]) -> Box<LaserScan> {
    let mut s = Box::new(LaserScan::empty());
    s.header = Header::new(t);
    s.angle_min_rad = -135f64.to_radians();
    s.angle_increment_rad = 1f64.to_radians();
    s.range_min_m = 0.02;
    s.range_max_m = 30.0;
    for _ in 0..271 {
        s.push(20.0, true).unwrap();
    }
    for p in points {
        let (x, y) = (p[0] - 0.13, p[1]);
        let i = (y.atan2(x).to_degrees() + 135.0).round() as usize;
        s.set(i, x.hypot(y) as f32, true).unwrap();
    }
    s
}

/// The status and the command of stamp `t` (exactly one of each).
fn answer(
    status: &Subscription<ControlStatus>,
    cmd: &Subscription<BaseCommand>,
    t: u64,
) -> (ControlStatus, BaseCommand) {
    let (mut s, mut c) = (None, None);
    let ok = wait_until(TIMEOUT, || {
        status
            .for_each(|m| {
                assert!(s.is_none(), "two statuses for one trigger");
                s = Some(*m);
            })
            .unwrap();
        cmd.for_each(|m| {
            assert!(c.is_none(), "two commands for one trigger");
            c = Some(*m);
        })
        .unwrap();
        c.is_some() && s.is_some()
    });
    assert!(ok, "no status and command for t = {t}");
    let (s, c) = (s.unwrap(), c.unwrap());
    assert_eq!(
        c.header.stamp_ns, t,
        "the command is stamped with the trigger"
    );
    assert_eq!(
        s.header.stamp_ns, t,
        "the status is stamped with the trigger"
    );
    (s, c)
}

fn flexible_params() -> ControllerParams {
    toml::from_str("strategy = 'flexible'\ninput_timeout_s = 0.1").unwrap()
}

#[test]
fn the_flexible_controller_answers_every_reference_and_stops_by_contract() {
    let domain = unique_domain("ctl-flex");
    let placement = Placement {
        robot: robot("f1"),
        leader: Some(robot("leader")),
        seed: 1,
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let node_domain = domain.0.clone();
    let node = std::thread::spawn(move || {
        let rt = lockstep_runtime(&node_domain, "f1/controller");
        tx.send((rt.shutdown_handle(), count_this_thread()))
            .unwrap();
        run(&rt, &flexible_params(), &placement).unwrap()
    });
    let (shutdown, counted) = rx.recv().unwrap();

    let rt = lockstep_runtime(&domain.0, "driver");
    let status = rt.subscribe(&names::CONTROL_STATUS.of("f1")).unwrap();
    let cmd = rt.subscribe(&names::CMD.of("f1")).unwrap();
    let mut base = rt.publish(&names::BASE.of("f1")).unwrap();
    let mut estimate = rt.publish(&names::LEADER_ESTIMATE.of("f1")).unwrap();
    let mut scans = rt.publish(&names::SCAN.of("f1")).unwrap();
    let mut reference = rt.publish(&names::REFERENCE.of("f1")).unwrap();
    let watch_base = rt.subscribe(&names::BASE.of("f1")).unwrap();
    let watch_estimate = rt.subscribe(&names::LEADER_ESTIMATE.of("f1")).unwrap();
    let watch_scan = rt.subscribe(&names::SCAN.of("f1")).unwrap();
    let watch_reference = rt.subscribe(&names::REFERENCE.of("f1")).unwrap();
    assert!(
        wait_until(TIMEOUT, || cmd.port_counts().0 == 1),
        "no command publisher"
    );
    // When the command publisher exists, every input already has the controller's
    // subscriber (beside ours): the simulator may start stepping.
    for (topic, (_, subscribers)) in [
        ("base", watch_base.port_counts()),
        ("leader_estimate", watch_estimate.port_counts()),
        ("scan", watch_scan.port_counts()),
        ("reference", watch_reference.port_counts()),
    ] {
        assert_eq!(
            subscribers, 2,
            "{topic} had no subscriber when cmd appeared"
        );
    }

    let leader = Pose2::new(1.5, -0.5, 0.0);
    let gains = TrackingGains { zeta: 0.9, b: 1.0 };
    let mut odom = Pose2::IDENTITY;
    let steps = 200u64;
    let (mut before, mut after) = (0, 0);
    let mut seen = Vec::new();
    for k in 0..steps {
        let t = 1_000_000_000 + k * TS_NS;
        let mut b = BaseState::new(
            Header::new(t),
            Default::default(),
            odom,
            BodyVelocity::default(),
        );
        base.publish(&b).unwrap();
        if k == 150 {
            // A base sample from half a step later arrives early, with its e-stop set:
            // it is not this tick's, and the next tick's own sample supersedes it.
            b.header = Header::new(t + TS_NS / 2);
            b.set_estop(true);
            base.publish(&b).unwrap();
        }
        let e = RelativePoseEstimate::new(Header::new(t), leader, [[0.0; 3]; 3], 100.0, 100);
        estimate.publish(&e).unwrap();
        // Steps 120..=124 without a scan: stale from 123 on (4 steps > 0.1 s).
        if !(120..=124).contains(&k) {
            let points: &[[f64; 2]] = match k {
                // The leader's own body, 0.3 m in front of its estimated position.
                60..=79 => &[[1.2, -0.5], [1.25, -0.45]],
                // A wall point 0.7 m to the left: transition band.
                80..=99 => &[[0.0, 0.7]],
                _ => &[],
            };
            scans.publish(&*scan(t, points)).unwrap();
        }
        let pose = Pose2::new(1.0, 0.2, 0.1);
        let r = if k < 5 {
            Reference::none(Header::new(t))
        } else {
            Reference::new(Header::new(t), pose, 0.4, 0.0, 0.0)
        };
        if k == 20 {
            before = counted.allocations();
        }
        reference.publish(&r).unwrap();
        let (s, c) = answer(&status, &cmd, t);
        if k == steps - 1 {
            after = counted.allocations();
        }
        assert_eq!(s.strategy(), Some(Strategy::Flexible));
        let reason = s.stop_reason().unwrap();
        seen.push(reason);
        match k {
            0..=4 => {
                assert_eq!(reason, StopReason::NoReference, "step {k}");
                assert_eq!((c.v_mps, c.omega_radps), (0.0, 0.0));
                assert!(s.constraint_g().is_some());
            }
            123 | 124 => {
                assert_eq!(reason, StopReason::InputDeadlineMissed, "step {k}");
                assert_eq!((c.v_mps, c.omega_radps), (0.0, 0.0));
            }
            80..=99 => {
                assert_eq!(reason, StopReason::NotStopped, "step {k}");
                assert_eq!(s.region(), Some(Region::Transition), "step {k}");
                let w = s.weight_w().unwrap();
                assert!(w > 0.0 && w < 1.0, "W = {w}");
                let o = s.nearest_obstacle().unwrap();
                assert!((o.distance_m - 0.7).abs() < 0.02, "{o:?}");
            }
            _ => {
                assert_eq!(reason, StopReason::NotStopped, "step {k}");
                assert_eq!(s.region(), Some(Region::Safe), "step {k}");
                // The leader's body is masked: no obstacle at all.
                assert_eq!(s.nearest_obstacle(), None, "step {k}");
                let want = p3at().saturate(tracking_law(&pose, 0.4, 0.0, &gains));
                assert_eq!((c.v_mps, c.omega_radps), (want.v_mps, want.omega_radps));
                assert_eq!(s.saturated(), want != tracking_law(&pose, 0.4, 0.0, &gains));
            }
        }
        // The follower creeps forward on its odometry (only re-expression uses it).
        odom = unicycle_step(&odom, c.velocity(), TS_NS as f64 * 1e-9);
    }
    assert!(!seen.contains(&StopReason::EmergencyStop));
    shutdown.request();
    node.join().unwrap();
    // In lockstep nothing follows the last answer (the simulator stops the robot).
    assert_eq!(cmd.for_each(|_| {}).unwrap(), 0);
    // Steps 20..=199, a status and a command each.
    let published = 2 * (steps - 20);
    let allocations = after - before;
    eprintln!("{allocations} allocations in {} steps", steps - 20);
    assert!(
        allocations <= published,
        "the controller allocated {allocations} times for {published} sent samples (iceoryx2 makes one per sent sample)"
    );
}

#[test]
fn the_path_controller_drives_to_the_end_on_the_clock_and_stands() {
    let domain = unique_domain("ctl-path");
    let placement = Placement {
        robot: robot("leader"),
        leader: None,
        seed: 1,
    };
    let params: ControllerParams = toml::from_str(
        "strategy = 'path'\n[path]\nwaypoints = [[0, 0], [3, 0], [3, 2]]\ncruise_speed_mps = 0.4",
    )
    .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let node_domain = domain.0.clone();
    let node = std::thread::spawn(move || {
        let rt = lockstep_runtime(&node_domain, "leader/controller");
        tx.send(rt.shutdown_handle()).unwrap();
        run(&rt, &params, &placement).unwrap()
    });
    let shutdown = rx.recv().unwrap();
    let rt = lockstep_runtime(&domain.0, "driver");
    let status = rt.subscribe(&names::CONTROL_STATUS.of("leader")).unwrap();
    let cmd = rt.subscribe(&names::CMD.of("leader")).unwrap();
    let mut pose_out = rt.publish(&names::POSE.of("leader")).unwrap();
    let mut scans = rt.publish(&names::SCAN.of("leader")).unwrap();
    let mut clock = rt.publish(&names::CLOCK.name()).unwrap();
    assert!(
        wait_until(TIMEOUT, || cmd.port_counts().0 == 1),
        "no command publisher"
    );

    let mut pose = Pose2::new(0.0, 0.2, 0.0);
    let mut arrived = None;
    for k in 0..600u64 {
        let t = k * TS_NS;
        if k != 10 {
            pose_out
                .publish(&LocalisationPose {
                    header: Header::new(t),
                    pose,
                    covariance: [[0.0; 3]; 3],
                })
                .unwrap();
        }
        scans.publish(&*scan(t, &[])).unwrap();
        clock
            .publish(&Tick {
                header: Header::new(t),
                step: k,
                period_ns: TS_NS,
            })
            .unwrap();
        let (s, c) = answer(&status, &cmd, t);
        assert_eq!(s.strategy(), Some(Strategy::Path));
        let reason = s.stop_reason().unwrap();
        if k == 10 {
            // No pose of this tick: the previous one is fresh enough (33 ms < 0.1 s).
            assert_eq!(reason, StopReason::NotStopped);
        }
        if reason == StopReason::Commanded {
            arrived.get_or_insert(k);
            assert_eq!((c.v_mps, c.omega_radps), (0.0, 0.0));
        } else {
            assert_eq!(reason, StopReason::NotStopped, "step {k}");
            assert!(arrived.is_none(), "moved again after arriving");
            assert!(p3at().contains(c.velocity()));
        }
        pose = unicycle_step(&pose, c.velocity(), TS_NS as f64 * 1e-9);
    }
    let arrived = arrived.expect("never arrived") as f64 * TS_NS as f64 * 1e-9;
    // 5 m less the rounded corner, at 0.4 m/s: about 12 s.
    assert!((10.0..15.0).contains(&arrived), "arrived after {arrived} s");
    assert!(
        (pose.x - 3.0).hypot(pose.y - 2.0) < 0.15,
        "stood at {pose:?}"
    );
    shutdown.request();
    node.join().unwrap();
}

/// Real time: a silent trigger is a stop at every deadline, stamped on the
/// monotonic clock; and the last word on shutdown is a stop too.
#[test]
fn in_real_time_a_silent_trigger_stops_the_robot() {
    let domain = unique_domain("ctl-rt");
    let placement = Placement {
        robot: robot("f1"),
        leader: Some(robot("leader")),
        seed: 1,
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let node_domain = domain.0.clone();
    let node = std::thread::spawn(move || {
        let rt = runtime(&node_domain, "f1/controller", Mode::Realtime);
        tx.send(rt.shutdown_handle()).unwrap();
        run(&rt, &flexible_params(), &placement).unwrap()
    });
    let shutdown = rx.recv().unwrap();
    let rt = lockstep_runtime(&domain.0, "driver");
    let status = rt.subscribe(&names::CONTROL_STATUS.of("f1")).unwrap();
    let cmd = rt.subscribe(&names::CMD.of("f1")).unwrap();
    let started = interfaces::runtime::monotonic_ns();
    let mut stops = Vec::new();
    assert!(wait_until(TIMEOUT, || {
        status.for_each(|m| stops.push(*m)).unwrap();
        stops.len() >= 2
    }));
    for s in &stops {
        assert_eq!(s.stop_reason(), Some(StopReason::InputDeadlineMissed));
        assert!(
            s.header.stamp_ns >= started,
            "stamped on the monotonic clock"
        );
    }
    let mut commands = Vec::new();
    cmd.for_each(|c| commands.push(*c)).unwrap();
    assert!(
        commands
            .iter()
            .all(|c| (c.v_mps, c.omega_radps) == (0.0, 0.0))
    );
    shutdown.request();
    node.join().unwrap();
    let mut last = None;
    assert!(wait_until(TIMEOUT, || {
        status.for_each(|m| last = Some(*m)).unwrap();
        last.is_some_and(|m: ControlStatus| m.stop_reason() == Some(StopReason::Shutdown))
    }));
}

#[test]
fn a_path_strategy_without_waypoints_does_not_start() {
    let domain = unique_domain("ctl-bad");
    let rt = lockstep_runtime(&domain.0, "leader/controller");
    let placement = Placement {
        robot: robot("leader"),
        leader: None,
        seed: 0,
    };
    let params: ControllerParams = toml::from_str("strategy = 'path'").unwrap();
    let e = run(&rt, &params, &placement).unwrap_err();
    assert!(e.to_string().contains("waypoints"), "{e}");
}
