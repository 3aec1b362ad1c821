//! The estimator node over real iceoryx2 ports, in lockstep: the test plays the
//! simulator (bases, detections, then the tick of each step) and reads
//! `{r}/leader_estimate`.

// Test helpers fail by panicking.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::mpsc;
use std::time::{Duration, Instant};

use estimator::Params;
use interfaces::geometry::Pose2;
use interfaces::msg::{BaseState, Header, LeaderDetection, RelativePoseEstimate, Tick};
use interfaces::robot_model::{BodyVelocity, WheelSpeeds};
use interfaces::runtime::{Domain, LoopExit, Mode, Placement};
use interfaces::testing::{robot, runtime};
use interfaces::topic::names;

const TS: u64 = 33_333_333;

fn base(t: u64) -> BaseState {
    BaseState::new(
        Header::new(t),
        WheelSpeeds {
            left_mps: 0.2,
            right_mps: 0.2,
        },
        Pose2::IDENTITY,
        BodyVelocity {
            v_mps: 0.2,
            omega_radps: 0.0,
        },
    )
}

#[test]
fn publishes_one_estimate_per_tick_stamped_with_the_tick() {
    let domain = Domain::new(&format!("est-{}", std::process::id())).unwrap();
    let params = Params {
        particles: 1000,
        resample_threshold: 500,
        ..Params::default()
    };
    let (handle_tx, handle_rx) = mpsc::channel();
    let node_domain = domain.clone();
    let node = std::thread::spawn(move || {
        let rt = runtime(&node_domain, "f1/estimator", Mode::Lockstep);
        handle_tx.send(rt.shutdown_handle()).unwrap();
        let placement = Placement {
            robot: robot("f1", 0.4),
            leader: Some(robot("leader", 0.4)),
            seed: 3,
        };
        estimator::node::run(&rt, &params, &placement)
    });
    let shutdown = handle_rx.recv_timeout(Duration::from_secs(20)).unwrap();

    let rt = runtime(&domain, "test", Mode::Realtime);
    let estimates = rt.subscribe(&names::LEADER_ESTIMATE.of("f1")).unwrap();
    let mut clock = rt.publish(&names::CLOCK.name()).unwrap();
    let mut detection = rt.publish(&names::LEADER_DETECTION.of("f1")).unwrap();
    let mut own = rt.publish(&names::BASE.of("f1")).unwrap();
    let mut leader = rt.publish(&names::BASE.of("leader")).unwrap();
    // The node opens its inputs before its output: once the output is there, every
    // input is connected.
    let deadline = Instant::now() + Duration::from_secs(20);
    while estimates.port_counts().0 == 0 {
        assert!(
            Instant::now() < deadline,
            "the estimator never opened its output"
        );
        std::thread::sleep(Duration::from_millis(5));
    }

    let mut received: Vec<RelativePoseEstimate> = Vec::new();
    for k in 0..30u64 {
        let t = k * TS;
        own.publish(&base(t)).unwrap();
        leader.publish(&base(t)).unwrap();
        let d = if k >= 10 {
            LeaderDetection::new(Header::new(t), Some(1.5), Some(0.2), Some(0.0), 1.0)
        } else {
            LeaderDetection::new(Header::new(t), None, None, None, 0.0)
        };
        detection.publish(&d).unwrap();
        clock
            .publish(&Tick {
                header: Header::new(t),
                step: k,
                period_ns: TS,
            })
            .unwrap();
        // Lockstep: wait for this tick's estimate before the next step.
        let deadline = Instant::now() + Duration::from_secs(20);
        while received.last().is_none_or(|e| e.header.stamp_ns != t) {
            assert!(Instant::now() < deadline, "no estimate for step {k}");
            estimates
                .wait_for_wakeup(Duration::from_millis(20))
                .unwrap();
            estimates.for_each(|e| received.push(*e)).unwrap();
        }
    }
    shutdown.request();
    let exit = node.join().unwrap().unwrap();
    assert_eq!(exit, LoopExit::Shutdown);
    let _ = domain.remove_resources();

    assert_eq!(received.len(), 30, "one estimate per tick");
    for (k, e) in received.iter().enumerate() {
        assert_eq!(e.header.stamp_ns, k as u64 * TS);
        assert_eq!(e.header.seq, k as u64);
        assert_eq!(e.header.source.as_str(), "f1/estimator");
        assert_eq!(e.particles, 1000);
        assert_eq!(e.is_valid(), k >= 10, "step {k}");
        assert_eq!(e.measurement_updated(), k >= 10, "step {k}");
        assert!(!e.leader_input_stale());
    }
    let last = received.last().unwrap();
    let want = Pose2::new(1.5 * 0.2f64.cos(), 1.5 * 0.2f64.sin(), 0.0);
    assert!(
        (last.pose.x - want.x).abs() < 0.05 && (last.pose.y - want.y).abs() < 0.05,
        "{:?}",
        last.pose
    );
}
