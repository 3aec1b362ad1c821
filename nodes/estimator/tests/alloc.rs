//! The steady-state step does not allocate (docs/architecture.md §4): a counting allocator over
//! every path of `ParticleFilter::step` and of the node's per-tick logic.

// Test helpers fail by panicking.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use estimator::node::{Estimator, TickInputs};
use estimator::synthetic::{Motion, TS_NS, Track};
use estimator::{Measurement, Params, ParticleFilter};
use interfaces::geometry::Pose2;
use interfaces::msg::{BaseState, Header, LeaderDetection, Tick};
use interfaces::robot_model::{BodyVelocity, DiffDrive, VelocityLimits, WheelSpeeds};
use interfaces::runtime::alloc::{CountingAllocator, count_this_thread};
use interfaces::runtime::{Placement, RobotInfo};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn filter_steps_do_not_allocate() {
    let drive = DiffDrive::new(0.4).unwrap();
    let params = Params {
        particles: 2000,
        resample_threshold: 1000,
        ..Params::default()
    };
    let mut f = ParticleFilter::new(&params, drive, drive, 3).unwrap();
    let mut track = Track::new(1, Motion::Weave);
    // Gaps of 1 s and 6 s: prediction only, then a re-initialisation after the long one.
    track.visible = |t| !(5.0..6.0).contains(&t) && !(10.0..16.0).contains(&t);
    let counted = count_this_thread();
    let before = counted.allocations();
    let mut resampled = 0;
    let mut events = 0;
    for k in 0..600 {
        let s = track.advance();
        let stale = (200..260).contains(&k);
        let e = f.step(
            s.leader_wheels,
            s.follower_wheels,
            stale,
            s.detection,
            TS_NS,
        );
        resampled += usize::from(e.resampled);
        events += usize::from(e.event.is_some());
    }
    // A detection far from every particle, one without a position, non-finite input.
    let z = WheelSpeeds::default();
    f.step(
        z,
        z,
        false,
        Some(Measurement::new(Some(40.0), Some(2.0), None)),
        TS_NS,
    );
    f.step(
        z,
        z,
        false,
        Some(Measurement::new(None, None, Some(1.0))),
        TS_NS,
    );
    let nan = WheelSpeeds {
        left_mps: f64::NAN,
        right_mps: 0.0,
    };
    f.step(nan, nan, false, None, TS_NS);
    std::hint::black_box(f.estimate());
    assert_eq!(counted.allocations() - before, 0, "allocations in step");
    assert!(resampled > 100 && events == 2, "{resampled} {events}");
}

fn robot(name: &str) -> RobotInfo {
    RobotInfo {
        name: name.to_owned(),
        drive: DiffDrive::new(0.4).unwrap(),
        limits: VelocityLimits::new(-0.5, 1.0, 2.0).unwrap(),
        radius_m: 0.3,
    }
}

#[test]
fn node_ticks_do_not_allocate() {
    let placement = Placement {
        robot: robot("f1"),
        leader: Some(robot("leader")),
        seed: 9,
    };
    let params = Params {
        particles: 1000,
        resample_threshold: 500,
        ..Params::default()
    };
    let mut e = Estimator::new(&params, &placement).unwrap();
    let base = |t: u64| {
        BaseState::new(
            Header::new(t),
            WheelSpeeds {
                left_mps: 0.3,
                right_mps: 0.35,
            },
            Pose2::IDENTITY,
            BodyVelocity::default(),
        )
    };
    let mut leader = base(0);
    let counted = count_this_thread();
    let before = counted.allocations();
    for k in 0..300u64 {
        let t = k * TS_NS;
        let own = base(t);
        // The leader's base goes silent for a while (stale), then returns.
        if !(100..150).contains(&k) {
            leader = base(t);
        }
        let seen = k % 3 != 0;
        let d = if seen {
            LeaderDetection::new(Header::new(t), Some(2.0), Some(0.1), Some(0.05), 1.0)
        } else {
            LeaderDetection::new(Header::new(t), None, None, None, 0.0)
        };
        let tick = Tick {
            header: Header::new(t),
            step: k,
            period_ns: TS_NS,
        };
        let out = e.on_tick(
            &tick,
            &TickInputs {
                detection: Some(&d),
                own_base: Some(&own),
                leader_base: Some(&leader),
            },
        );
        std::hint::black_box(out.to_message(Header::new(t)));
    }
    assert_eq!(counted.allocations() - before, 0, "allocations per tick");
}
