//! The reference process over real iceoryx2: one reference per track, stamped like
//! it, "none" until the track is p_f long, v_l from the leader's base of the same
//! stamp through the *leader's* drive; and a steady-state loop that allocates
//! nothing beyond iceoryx2's one allocation per sent sample.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use interfaces::geometry::Pose2;
use interfaces::msg::{BaseState, Header, LeaderTrack, Reference};
use interfaces::robot_model::{BodyVelocity, DiffDrive};
use interfaces::runtime::alloc::{CountingAllocator, ThreadCounter, count_this_thread};
use interfaces::runtime::{Domain, Placement};
use interfaces::testing::{lockstep_runtime, robot, unique_domain, wait_until};
use interfaces::topic::names;
use reference::{CurvatureFit, Params, Slot};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

const TIMEOUT: Duration = Duration::from_secs(10);
const TS_NS: u64 = 33_333_333;

/// The reference node of `placement` on a thread of its own, its shutdown
/// handle and the count of that thread's allocations.
fn spawn_node(
    domain: &Domain,
    params: Params,
    placement: Placement,
) -> (
    std::thread::JoinHandle<interfaces::runtime::LoopExit>,
    interfaces::runtime::ShutdownHandle,
    ThreadCounter,
) {
    let (tx, rx) = std::sync::mpsc::channel();
    let node_domain = domain.clone();
    let node = std::thread::spawn(move || {
        let rt = lockstep_runtime(&node_domain, "f1/reference");
        tx.send((rt.shutdown_handle(), count_this_thread()))
            .unwrap();
        reference::node::run(&rt, &params, &placement).unwrap()
    });
    let (shutdown, counted) = rx.recv().unwrap();
    (node, shutdown, counted)
}

/// A `{leader}/base` sample of these wheel speeds at `stamp_ns`.
fn leader_base_at(stamp_ns: u64, wheels: interfaces::robot_model::WheelSpeeds) -> BaseState {
    BaseState::new(
        Header::new(stamp_ns),
        wheels,
        Pose2::IDENTITY,
        BodyVelocity::default(),
    )
}

#[test]
fn the_node_publishes_one_reference_per_track_from_the_leaders_speed() {
    let domain = unique_domain("ref");
    // v_l = (u_left + u_right)/2 (first row of B) does not depend on the axle.
    let leader_drive = DiffDrive::new(0.5).unwrap();
    let placement = Placement {
        robot: robot("f1", 0.38),
        leader: Some(robot("leader", 0.5)),
        seed: 7,
    };
    let params = Params {
        slot_along_m: 1.5,
        slot_left_m: 0.5,
        curvature_fit_half_width_m: 0.15,
        curvature_fit_min_samples: 5,
        leader_base_timeout_ms: 500,
        max_leader_pose_age_ms: 500,
    };
    let slot = Slot {
        along_m: 1.5,
        left_m: 0.5,
    };
    let fit = CurvatureFit {
        half_width_m: 0.15,
        min_samples: 5,
    };
    let (node, shutdown, counted) = spawn_node(&domain.0, params, placement);
    let rt = lockstep_runtime(&domain.0, "driver");
    let mut leader_base = rt.publish(&names::BASE.of("leader")).unwrap();
    let mut tracks = rt.publish(&names::LEADER_TRACK.of("f1")).unwrap();
    let refs = rt.subscribe(&names::REFERENCE.of("f1")).unwrap();
    assert!(
        wait_until(TIMEOUT, || refs.port_counts().0 == 1),
        "the node never opened its output"
    );

    // A leader on a left circle of R = 2 m at 0.3 m/s, seen from a fixed follower
    // frame; the track grows by one pose (1 cm) per step.
    let (r, v_l) = (2.0, 0.3);
    let wheels = leader_drive.wheels_from_body(BodyVelocity {
        v_mps: v_l,
        omega_radps: v_l / r,
    });
    let mut track = Box::new(LeaderTrack::empty());
    let steps = 400u64;
    let (mut before, mut after) = (0, 0);
    let mut first_valid = None;
    for k in 0..steps {
        let t = k * TS_NS;
        let phi = v_l * (k as f64 * TS_NS as f64 * 1e-9) / r;
        let pose = Pose2::new(
            r * phi.cos() - 1.0,
            r * phi.sin(),
            phi + core::f64::consts::FRAC_PI_2,
        );
        if track.len() == LeaderTrack::MAX_POSES {
            track.drop_oldest(1);
        }
        track.push(t, pose).unwrap();
        track.header = Header::new(t);
        // The leader's base of this stamp first (lockstep order).
        leader_base.publish(&leader_base_at(t, wheels)).unwrap();
        // From step 200 a base sample half a step *newer* than the track also
        // arrives first (as it can in real time), at a wrong speed: it must not be
        // used for this track, and is superseded by the next step's own sample.
        if k >= 200 {
            let fast = leader_drive.wheels_from_body(BodyVelocity {
                v_mps: 9.0,
                omega_radps: 0.0,
            });
            leader_base
                .publish(&leader_base_at(t + TS_NS / 2, fast))
                .unwrap();
        }
        if k == 100 {
            before = counted.allocations();
        }
        tracks.publish(&track).unwrap();
        let mut got: Option<Reference> = None;
        assert!(
            wait_until(TIMEOUT, || {
                refs.for_each(|m| {
                    assert!(got.is_none(), "two references for one track");
                    got = Some(*m);
                })
                .unwrap();
                got.is_some()
            }),
            "no reference for step {k}"
        );
        if k == steps - 1 {
            after = counted.allocations();
        }
        let got = got.unwrap();
        assert_eq!(got.header.stamp_ns, t, "stamped like the track");
        let want = reference::reference(track.poses(), &slot, v_l, &fit);
        match want {
            None => assert!(
                !got.is_valid(),
                "step {k}: a reference before the track is p_f long"
            ),
            Some(w) => {
                first_valid.get_or_insert(k);
                assert!(got.is_valid(), "step {k}");
                assert_eq!(got.pose, w.pose);
                assert!(
                    (got.v_mps - v_l * (1.0 - 0.5 / r)).abs() < 1e-4,
                    "{}",
                    got.v_mps
                );
                assert!(
                    (got.omega_radps - v_l / r).abs() < 1e-4,
                    "{}",
                    got.omega_radps
                );
                assert_eq!(
                    (got.v_mps, got.omega_radps, got.curvature_per_m),
                    (w.v_mps, w.omega_radps, w.curvature_per_m)
                );
            }
        }
    }
    // 1.5 m at just under 1 cm per step (Ts = 33 333 333 ns, chords): the first
    // reference comes with the 152nd pose.
    assert_eq!(first_valid, Some(151));
    shutdown.request();
    node.join().unwrap();
    let published = steps - 100;
    let allocations = after - before;
    eprintln!("{allocations} allocations in {published} steps");
    assert!(
        allocations <= published,
        "the reference node allocated {allocations} times in {published} steps (iceoryx2 makes one per sent sample)"
    );
}

/// Issue 18: the newest pose of a track is the leader *now* for Algorithm 5.3.
/// When the estimate has been invalid for a while (the estimator restarting
/// after a stall, no detection yet), the track is still re-expressed but its
/// newest pose grows old: the slot behind it is where the follower should
/// have been, not where it should be. Stale input: no reference, until a
/// current pose comes.
#[test]
fn a_track_whose_newest_pose_is_old_gives_no_reference() {
    let domain = unique_domain("ref-old");
    let drive = DiffDrive::new(0.5).unwrap();
    let placement = Placement {
        robot: robot("f1", 0.5),
        leader: Some(robot("leader", 0.5)),
        seed: 7,
    };
    let params: Params = toml::from_str("slot_along_m = 1.0\nslot_left_m = 0.0").unwrap();
    let (node, shutdown, _) = spawn_node(&domain.0, params, placement);
    let rt = lockstep_runtime(&domain.0, "driver");
    let mut leader_base = rt.publish(&names::BASE.of("leader")).unwrap();
    let mut tracks = rt.publish(&names::LEADER_TRACK.of("f1")).unwrap();
    let refs = rt.subscribe(&names::REFERENCE.of("f1")).unwrap();
    assert!(wait_until(TIMEOUT, || refs.port_counts().0 == 1));
    let wheels = drive.wheels_from_body(BodyVelocity {
        v_mps: 0.3,
        omega_radps: 0.0,
    });
    // A straight track 2 m long, its newest pose at stamp `newest`.
    let mut track = Box::new(LeaderTrack::empty());
    let mut step = |k: u64, newest: u64| -> Reference {
        let t = k * TS_NS;
        track.clear();
        for i in 0..=20u64 {
            let stamp = newest.saturating_sub((20 - i) * TS_NS);
            track
                .push(stamp, Pose2::new(0.1 * i as f64, 0.0, 0.0))
                .unwrap();
        }
        track.header = Header::new(t);
        leader_base.publish(&leader_base_at(t, wheels)).unwrap();
        tracks.publish(&track).unwrap();
        let mut got = None;
        assert!(
            wait_until(TIMEOUT, || {
                refs.for_each(|m| got = Some(*m)).unwrap();
                got.is_some()
            }),
            "no reference for step {k}"
        );
        got.unwrap()
    };
    let current = 100 * TS_NS;
    assert!(step(100, current).is_valid(), "a current track");
    // The estimate went invalid at step 100: the newest pose stays there.
    assert!(step(105, current).is_valid(), "0.17 s old: still current");
    assert!(
        !step(130, current).is_valid(),
        "a reference from a leader pose 1 s old"
    );
    assert!(step(131, 131 * TS_NS).is_valid(), "current again");
    shutdown.request();
    node.join().unwrap();
}

#[test]
fn without_a_leader_the_node_refuses_to_start() {
    let domain = unique_domain("ref-noleader");
    let rt = lockstep_runtime(&domain.0, "f1/reference");
    let placement = Placement {
        robot: robot("f1", 0.38),
        leader: None,
        seed: 0,
    };
    let params: Params = toml::from_str("slot_along_m = 1.0\nslot_left_m = 0.0").unwrap();
    let e = reference::node::run(&rt, &params, &placement).unwrap_err();
    assert!(e.to_string().contains("no leader"), "{e}");
}
