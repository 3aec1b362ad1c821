//! The reconstructor process over real iceoryx2: one track per estimate, stamped
//! like it, paired with the base of the same stamp, equal to the true track; and
//! a steady-state loop that allocates nothing beyond iceoryx2's one allocation per
//! sent sample (see tests/spine.rs of the workspace).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use interfaces::geometry::{Pose2, angle_diff};
use interfaces::msg::{BaseState, Header, LeaderTrack, RelativePoseEstimate};
use interfaces::robot_model::{BodyVelocity, DiffDrive, WheelSpeeds, diff_drive_step};
use interfaces::runtime::Placement;
use interfaces::runtime::alloc::{CountingAllocator, count_this_thread};
use interfaces::testing::{lockstep_runtime, robot, unique_domain, wait_until};
use interfaces::topic::names;
use reconstructor::Params;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

const TIMEOUT: Duration = Duration::from_secs(10);
const TS_NS: u64 = 33_333_333;

#[test]
fn the_node_publishes_the_true_track_once_per_estimate_without_allocating() {
    let domain = unique_domain("recon");
    let follower_drive = DiffDrive::new(0.38).unwrap();
    let placement = Placement {
        robot: robot("f1", 0.38),
        leader: Some(robot("leader", 0.5)),
        seed: 7,
    };
    let params = Params {
        window_poses: 100,
        ..Params::default()
    };
    let (tx, rx) = std::sync::mpsc::channel();
    let node_domain = domain.0.clone();
    let node = std::thread::spawn(move || {
        let rt = lockstep_runtime(&node_domain, "f1/reconstructor");
        tx.send((rt.shutdown_handle(), count_this_thread()))
            .unwrap();
        reconstructor::node::run(&rt, &params, &placement).unwrap()
    });
    let (shutdown, counted) = rx.recv().unwrap();
    let rt = lockstep_runtime(&domain.0, "driver");
    let mut base = rt.publish(&names::BASE.of("f1")).unwrap();
    let mut estimate = rt.publish(&names::LEADER_ESTIMATE.of("f1")).unwrap();
    let tracks = rt.subscribe(&names::LEADER_TRACK.of("f1")).unwrap();
    assert!(
        wait_until(TIMEOUT, || tracks.port_counts().0 == 1),
        "the node never opened its output"
    );

    // The truth: a leader and a follower driving known wheel speeds.
    let ts = TS_NS as f64 * 1e-9;
    let mut leader = Pose2::new(1.5, 0.2, 0.1);
    let mut follower = Pose2::new(0.0, 0.0, 0.0);
    let mut leader_history = Vec::new();
    let steps = 700;
    let (mut before, mut after) = (0, 0);
    let mut received = 0;
    for k in 0..steps as u64 {
        let t = k * TS_NS;
        let uf = if k == 0 {
            WheelSpeeds::default()
        } else {
            follower_drive.wheels_from_body(BodyVelocity {
                v_mps: 0.3,
                omega_radps: 0.5 * (k as f64 * 0.02).sin(),
            })
        };
        if k > 0 {
            let ul = BodyVelocity {
                v_mps: 0.3,
                omega_radps: 0.4 * (k as f64 * 0.015).cos(),
            };
            leader = interfaces::robot_model::unicycle_step(&leader, ul, ts);
            follower = diff_drive_step(&follower, &follower_drive, uf, WheelSpeeds::default(), ts);
        }
        leader_history.push(leader);
        // Lockstep order: base first, then the estimate that triggers the node.
        base.publish(&BaseState::new(
            Header::new(t),
            uf,
            Pose2::IDENTITY,
            BodyVelocity::default(),
        ))
        .unwrap();
        let mut e = RelativePoseEstimate::new(
            Header::new(t),
            follower.between(&leader),
            [[0.0; 3]; 3],
            1.0,
            1,
        );
        // A detection-less, uninitialised stretch: re-expressed, not appended.
        e.set_valid(!(300..320).contains(&k));
        if k == 100 {
            before = counted.allocations();
        }
        estimate.publish(&e).unwrap();
        let mut got: Option<Box<LeaderTrack>> = None;
        assert!(
            wait_until(TIMEOUT, || {
                tracks
                    .for_each(|m| {
                        assert!(got.is_none(), "two tracks for one estimate");
                        got = Some(Box::new(*m));
                    })
                    .unwrap();
                got.is_some()
            }),
            "no track for step {k}"
        );
        if k == steps as u64 - 1 {
            after = counted.allocations();
        }
        let track = got.unwrap();
        received += 1;
        assert_eq!(track.header.stamp_ns, t, "stamped like the estimate");
        assert!(track.len() <= 100);
        for (stamp, pose) in track.iter() {
            let j = (stamp / TS_NS) as usize;
            assert!(!(300..320).contains(&j));
            let want = follower.between(&leader_history[j]);
            assert!(
                (pose.x - want.x).abs() < 1e-9
                    && (pose.y - want.y).abs() < 1e-9
                    && angle_diff(pose.theta, want.theta).abs() < 1e-9,
                "step {k}, pose of step {j}: {pose:?} != {want:?}"
            );
        }
        if k >= 120 && !(300..420).contains(&k) {
            assert_eq!(track.len(), 100, "full window at step {k}");
        }
    }
    shutdown.request();
    node.join().unwrap();
    assert_eq!(received, steps);
    let published = steps as u64 - 100;
    let allocations = after - before;
    eprintln!("{allocations} allocations in {published} steps");
    assert!(
        allocations <= published,
        "the reconstructor allocated {allocations} times in {published} steps (iceoryx2 makes one per sent sample)"
    );
}
