use super::*;
use crate::geometry::Pose2;
use crate::robot_model::{BodyVelocity, DiffDrive, WheelSpeeds};
use serde_json::{Value, json};

/// `TYPE_NAME`, the derive's type name, size and alignment of `T`.
fn describe<T: Message>() -> (&'static str, &'static str, usize, usize) {
    // SAFETY: `type_name` is unsafe only because implementing it wrongly breaks the
    // layout contract; calling it is harmless.
    let derived = unsafe { <T as ZeroCopySend>::type_name() };
    (T::TYPE_NAME, derived, size_of::<T>(), align_of::<T>())
}

fn short_rust_name<T>() -> &'static str {
    let full = core::any::type_name::<T>();
    full.rsplit("::").next().unwrap_or(full)
}

macro_rules! all_messages {
    ($m:ident) => {
        [
            $m::<LaserScan>(),
            $m::<LeaderDetection>(),
            $m::<BaseState>(),
            $m::<BaseCommand>(),
            $m::<RelativePoseEstimate>(),
            $m::<LeaderTrack>(),
            $m::<Reference>(),
            $m::<LocalisationPose>(),
            $m::<FormationReference>(),
            $m::<Tick>(),
            $m::<ControlStatus>(),
            $m::<GroundTruth>(),
        ]
    };
}

#[test]
fn type_names_match_the_derive_and_the_convention() {
    let descs = all_messages!(describe);
    let names = all_messages!(short_rust_name);
    for ((type_name, derived, _, _), rust) in descs.iter().zip(names) {
        assert_eq!(
            type_name, derived,
            "TYPE_NAME and #[type_name] differ for {rust}"
        );
        // echelon/<Rust name>/v<N>, N ≥ 1 (bumped when the layout changes).
        let version = type_name
            .strip_prefix(&format!("echelon/{rust}/v"))
            .unwrap_or_else(|| panic!("{type_name} is not echelon/{rust}/vN"));
        assert!(version.parse::<u32>().is_ok_and(|v| v >= 1), "{type_name}");
    }
    let mut unique: Vec<_> = descs.iter().map(|d| d.0).collect();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), descs.len());
}

#[test]
fn sizes_and_alignment() {
    let got: Vec<(&str, usize, usize)> = all_messages!(describe)
        .iter()
        .map(|&(n, _, s, a)| (n, s, a))
        .collect();
    let want = [
        ("echelon/LaserScan/v1", 6040, 8),
        ("echelon/LeaderDetection/v1", 80, 8),
        ("echelon/BaseState/v1", 112, 8),
        ("echelon/BaseCommand/v1", 64, 8),
        ("echelon/RelativePoseEstimate/v1", 160, 8),
        ("echelon/LeaderTrack/v2", 32824, 8),
        ("echelon/Reference/v1", 104, 8),
        ("echelon/LocalisationPose/v1", 144, 8),
        ("echelon/FormationReference/v1", 104, 8),
        ("echelon/Tick/v1", 64, 8),
        ("echelon/ControlStatus/v1", 88, 8),
        ("echelon/GroundTruth/v1", 696, 8),
    ];
    assert_eq!(got, want);
    // The header is first in every message (the runtime stamps it in place).
    assert_eq!(core::mem::offset_of!(LaserScan, header), 0);
    assert_eq!(core::mem::offset_of!(GroundTruth, header), 0);
    assert_eq!(core::mem::offset_of!(Header, source), 16);
}

#[test]
fn header_is_reachable_through_the_trait() {
    fn stamp<T: Message>(m: &mut T, ns: u64) -> u64 {
        m.header_mut().stamp_ns = ns;
        m.header().stamp_ns
    }
    let mut scan = LaserScan::empty();
    assert_eq!(stamp(&mut scan, 42), 42);
    assert_eq!(scan.header.stamp_ns, 42);
    let mut tick = Tick::default();
    assert_eq!(stamp(&mut tick, 7), 7);
    assert_eq!(tick.header, Header::new(7));
}

#[test]
fn source_name_round_trip_and_errors() {
    let n = SourceName::new("leader/estimator").unwrap();
    assert_eq!(n.as_str(), "leader/estimator");
    assert_eq!(format!("{n}"), "leader/estimator");
    assert_eq!(format!("{n:?}"), "\"leader/estimator\"");
    assert!(!n.is_empty());
    let full = "a".repeat(SourceName::CAPACITY);
    assert_eq!(SourceName::new(&full).unwrap().as_str(), full);
    assert_eq!(
        SourceName::new(&"a".repeat(33)),
        Err(SourceNameError::TooLong { len: 33, max: 32 })
    );
    assert_eq!(
        SourceName::new("föllower"),
        Err(SourceNameError::NotAscii {
            index: 1,
            byte: 0xc3
        })
    );
    assert_eq!(
        SourceName::new("a b"),
        Err(SourceNameError::NotPrintable {
            index: 1,
            byte: b' '
        })
    );
    assert_eq!(
        SourceName::new("a\0b"),
        Err(SourceNameError::NotPrintable { index: 1, byte: 0 })
    );
    assert_eq!(SourceName::new("").unwrap(), SourceName::EMPTY);
    assert!(SourceName::EMPTY.is_empty());
    assert_eq!(SourceName::try_from("sim").unwrap().as_str(), "sim");
    // The error message names the problem.
    let e = SourceName::new(&"x".repeat(40)).unwrap_err().to_string();
    assert!(e.contains("40") && e.contains("32"), "{e}");
}

#[test]
fn source_name_from_foreign_bytes_never_panics() {
    // Bytes written by another process need not be ours: a non-UTF-8 tail is cut.
    let mut n = SourceName::new("abc").unwrap();
    let bytes: &mut [u8; 32] = unsafe { &mut *(&raw mut n).cast::<[u8; 32]>() };
    bytes[3] = 0xff;
    bytes[4] = b'z';
    assert_eq!(n.as_str(), "abc");
    let mut m = SourceName::EMPTY;
    let bytes: &mut [u8; 32] = unsafe { &mut *(&raw mut m).cast::<[u8; 32]>() };
    bytes.fill(b'q');
    assert_eq!(m.as_str().len(), 32);
}

#[test]
fn laser_scan_set_and_is_valid() {
    let mut s = LaserScan::empty();
    assert!(s.is_empty());
    assert!(!s.is_valid(0));
    assert_eq!(
        s.set(0, 1.0, true),
        Err(CapacityError::IndexOutOfRange { index: 0, len: 0 })
    );
    s.set_len(70).unwrap();
    assert_eq!(s.len(), 70);
    assert!((0..70).all(|i| !s.is_valid(i)));
    s.set(0, 1.5, true).unwrap();
    s.set(33, 2.5, true).unwrap();
    s.set(34, 3.5, false).unwrap();
    s.set(35, f32::NAN, true).unwrap(); // not finite: never valid
    s.set(69, 4.5, true).unwrap();
    assert!(s.is_valid(0) && s.is_valid(33) && s.is_valid(69));
    assert!(!s.is_valid(1) && !s.is_valid(34) && !s.is_valid(35) && !s.is_valid(70));
    assert_eq!(s.range_m(33), Some(2.5));
    assert_eq!(s.range_m(34), None);
    assert_eq!(s.ranges_m()[34], 3.5);
    // Overwrite a valid beam as invalid.
    s.set(33, 2.5, false).unwrap();
    assert!(!s.is_valid(33));
    assert_eq!(
        s.set(70, 1.0, true),
        Err(CapacityError::IndexOutOfRange { index: 70, len: 70 })
    );
    // Shrinking clears what is cut off; growing again does not resurrect it.
    s.set_len(40).unwrap();
    s.set_len(70).unwrap();
    assert!(!s.is_valid(69));
    assert_eq!(s.ranges_m()[69], 0.0);
    assert!(s.is_valid(0));
    assert_eq!(
        s.set_len(LaserScan::MAX_BEAMS + 1),
        Err(CapacityError::TooMany {
            requested: 1441,
            capacity: 1440
        })
    );
    s.clear();
    let mut e = LaserScan::empty();
    e.header = s.header;
    assert_eq!(s, e);
}

#[test]
fn laser_scan_push_to_capacity_and_iterate() {
    let mut s = LaserScan::empty();
    s.angle_min_rad = -1.0;
    s.angle_increment_rad = 0.5;
    for i in 0..LaserScan::MAX_BEAMS {
        s.push(i as f32, i % 3 == 0).unwrap();
    }
    assert!(s.push(0.0, true).is_err());
    assert_eq!(s.len(), 1440);
    assert!(s.is_valid(1437) && !s.is_valid(1439));
    let beams: Vec<Beam> = s.valid_beams().collect();
    assert_eq!(beams.len(), 480);
    assert_eq!(
        beams[1],
        Beam {
            index: 3,
            angle_rad: 0.5,
            range_m: 3.0
        }
    );
    // Clearing a single partial word at a word boundary.
    s.set_len(64).unwrap();
    assert!(s.is_valid(63));
    s.set_len(63).unwrap();
    assert!(!s.is_valid(63) && s.is_valid(60));
}

#[test]
fn laser_scan_json_shows_only_the_used_beams() {
    let mut s = LaserScan::empty();
    s.header = Header {
        stamp_ns: 5,
        seq: 2,
        source: SourceName::new("leader/hokuyo").unwrap(),
    };
    s.range_max_m = 30.0;
    s.push(1.25, true).unwrap();
    s.push(9.0, false).unwrap();
    s.push(2.5, true).unwrap();
    let v: Value = serde_json::to_value(s).unwrap();
    assert_eq!(v["ranges_m"], json!([1.25, null, 2.5]));
    assert_eq!(v["count"], json!(3));
    assert_eq!(v["range_max_m"], json!(30.0));
    assert_eq!(
        v["header"],
        json!({"stamp_ns": 5, "seq": 2, "source": "leader/hokuyo"})
    );
    let text = serde_json::to_string(&s).unwrap();
    assert!(text.len() < 400, "{text}");
}

#[test]
fn leader_detection_presence() {
    let d = LeaderDetection::new(Header::new(1), Some(2.0), Some(0.1), None, 1.7);
    assert_eq!(d.range_m(), Some(2.0));
    assert_eq!(d.bearing_rad(), Some(0.1));
    assert_eq!(d.relative_heading_rad(), None);
    assert_eq!(d.confidence(), 1.0);
    assert!(d.has_position());
    assert_eq!(
        d.present(),
        LeaderDetection::RANGE | LeaderDetection::BEARING
    );
    let mut e = d;
    e.set_range_m(Some(f64::INFINITY));
    assert_eq!(e.range_m(), None);
    assert!(!e.has_position());
    // An absent value is stored as 0, so equal content means equal bytes.
    assert_eq!(
        e,
        LeaderDetection::new(Header::new(1), None, Some(0.1), None, 1.0)
    );
    let v = serde_json::to_value(d).unwrap();
    assert_eq!(v["range_m"], json!(2.0));
    assert_eq!(v["relative_heading_rad"], Value::Null);
    assert!(!LeaderDetection::empty().has_position());
}

#[test]
fn base_state_flags() {
    let mut b = BaseState::new(
        Header::new(3),
        WheelSpeeds {
            left_mps: 0.1,
            right_mps: 0.2,
        },
        Pose2::new(1.0, 2.0, 0.5),
        BodyVelocity {
            v_mps: 0.15,
            omega_radps: 0.25,
        },
    );
    assert!(!b.motors_enabled() && !b.estop() && !b.stalled());
    assert_eq!(b.battery_v(), None);
    b.set_motors_enabled(true);
    b.set_stalled(true);
    b.set_battery_v(Some(12.5));
    assert!(b.motors_enabled() && !b.estop() && b.stalled());
    assert_eq!(
        b.flags(),
        BaseState::MOTORS_ENABLED | BaseState::STALLED | BaseState::BATTERY_PRESENT
    );
    b.set_stalled(false);
    b.set_estop(true);
    assert!(!b.stalled() && b.estop() && b.motors_enabled());
    assert_eq!(b.battery_v(), Some(12.5));
    let v = serde_json::to_value(b).unwrap();
    assert_eq!(v["estop"], json!(true));
    assert_eq!(v["stalled"], json!(false));
    assert_eq!(v["battery_v"], json!(12.5));
    assert_eq!(v["odom"]["x"], json!(1.0));
    b.set_battery_v(None);
    assert_eq!(serde_json::to_value(b).unwrap()["battery_v"], Value::Null);
}

#[test]
fn base_command_wheels_round_trip() {
    let d = DiffDrive::new(0.4).unwrap();
    let c = BaseCommand::new(
        Header::new(0),
        BodyVelocity {
            v_mps: 0.5,
            omega_radps: 1.0,
        },
    );
    let w = c.to_wheels(&d);
    assert!((w.left_mps - 0.3).abs() < 1e-12 && (w.right_mps - 0.7).abs() < 1e-12);
    let back = BaseCommand::from_wheels(Header::new(0), &d, w);
    assert!((back.v_mps - 0.5).abs() < 1e-12 && (back.omega_radps - 1.0).abs() < 1e-12);
    assert_eq!(
        BaseCommand::stop(Header::new(9)).velocity(),
        BodyVelocity::default()
    );
    let v = serde_json::to_value(c).unwrap();
    assert_eq!(v["omega_radps"], json!(1.0));
}

#[test]
fn estimate_and_reference_flags() {
    let mut e = RelativePoseEstimate::new(
        Header::new(1),
        Pose2::new(1.0, 0.0, 0.0),
        [[0.0; 3]; 3],
        10.0,
        100,
    );
    assert!(e.is_valid() && !e.leader_input_stale() && !e.measurement_updated());
    e.set_leader_input_stale(true);
    assert!(e.is_valid() && e.leader_input_stale());
    e.set_valid(false);
    assert!(!e.is_valid() && e.leader_input_stale());
    assert!(!RelativePoseEstimate::empty().is_valid());
    let v = serde_json::to_value(e).unwrap();
    assert_eq!(v["valid"], json!(false));
    assert_eq!(v["leader_input_stale"], json!(true));

    let r = Reference::none(Header::new(4));
    assert!(!r.is_valid());
    assert_eq!(r.header.stamp_ns, 4);
    let r = Reference::new(Header::new(4), Pose2::new(1.0, 2.0, 0.0), 0.5, 0.1, 0.2);
    assert!(r.is_valid());
    assert_eq!(serde_json::to_value(r).unwrap()["valid"], json!(true));
}

#[test]
fn leader_track_window() {
    let mut t = LeaderTrack::empty();
    for k in 0..5u64 {
        t.push(k * 10, Pose2::new(k as f64, 0.0, 0.0)).unwrap();
    }
    assert_eq!(t.len(), 5);
    t.drop_oldest(2);
    assert_eq!(t.stamps_ns(), &[20, 30, 40]);
    assert_eq!(t.poses()[0].x, 2.0);
    assert_eq!(t.iter().last(), Some((40, Pose2::new(4.0, 0.0, 0.0))));
    for p in t.poses_mut() {
        p.y = 1.0;
    }
    assert!(t.poses().iter().all(|p| p.y == 1.0));
    // The freed tail is zero again: equal content, equal bytes.
    let mut u = LeaderTrack::empty();
    for (s, p) in t.iter() {
        u.push(s, p).unwrap();
    }
    assert_eq!(t, u);
    let v = serde_json::to_value(t).unwrap();
    assert_eq!(v["stamps_ns"], json!([20, 30, 40]));
    assert_eq!(v["poses"].as_array().map(Vec::len), Some(3));
    t.clear();
    assert!(t.is_empty());
    assert_eq!(t, LeaderTrack::empty());
    let mut full = LeaderTrack::empty();
    for k in 0..LeaderTrack::MAX_POSES as u64 {
        full.push(k, Pose2::IDENTITY).unwrap();
    }
    assert_eq!(
        full.push(0, Pose2::IDENTITY),
        Err(CapacityError::TooMany {
            requested: 1025,
            capacity: 1024
        })
    );
}

#[test]
fn control_status_codes() {
    let mut s = ControlStatus::new(Header::new(1), Strategy::Flexible);
    assert_eq!(s.strategy(), Some(Strategy::Flexible));
    assert_eq!(s.region(), Some(Region::NotApplicable));
    assert_eq!(s.nearest_obstacle(), None);
    assert_eq!(s.constraint_g(), None);
    s.set_region(Region::Transition);
    s.set_stop_reason(StopReason::InputDeadlineMissed);
    s.set_constraints(Some((0.8, 0.4)));
    s.set_nearest_obstacle(Some(Obstacle {
        distance_m: 0.7,
        bearing_rad: -0.3,
    }));
    assert_eq!(s.weight_w(), Some(0.4));
    assert_eq!(s.nearest_obstacle().map(|o| o.distance_m), Some(0.7));
    let v = serde_json::to_value(s).unwrap();
    assert_eq!(v["strategy"], json!("flexible"));
    assert_eq!(v["region"], json!("transition"));
    assert_eq!(v["stop_reason"], json!("input_deadline_missed"));
    assert_eq!(
        v["nearest_obstacle"],
        json!({"distance_m": 0.7, "bearing_rad": -0.3})
    );
    s.set_nearest_obstacle(None);
    assert_eq!(s.nearest_obstacle(), None);
    // Codes round-trip, unknown codes decode to None and print as numbers.
    for &st in Strategy::ALL {
        assert_eq!(Strategy::from_code(st.code()), Some(st));
    }
    for &r in StopReason::ALL {
        assert_eq!(StopReason::from_code(r.code()), Some(r));
    }
    assert_eq!(Strategy::from_code(200), None);
    assert_eq!(Region::from_code(4), None);
}

#[test]
fn ground_truth_robots() {
    let mut g = GroundTruth::empty();
    g.push(Pose2::new(1.0, 0.0, 0.0), BodyVelocity::default(), false)
        .unwrap();
    g.push(
        Pose2::new(2.0, 0.0, 0.0),
        BodyVelocity {
            v_mps: 0.5,
            omega_radps: 0.0,
        },
        true,
    )
    .unwrap();
    assert_eq!(g.len(), 2);
    assert!(!g.collided(0) && g.collided(1) && !g.collided(2));
    assert!(g.any_collision());
    g.set_collided(1, false).unwrap();
    assert!(!g.any_collision());
    assert!(g.set_collided(2, true).is_err());
    assert_eq!(g.robot(1).map(|r| r.pose.x), Some(2.0));
    assert_eq!(g.robot(2), None);
    let v = serde_json::to_value(g).unwrap();
    assert_eq!(v["robots"].as_array().map(Vec::len), Some(2));
    assert_eq!(v["robots"][1]["velocity"]["v_mps"], json!(0.5));
    for _ in 2..GroundTruth::MAX_ROBOTS {
        g.push(Pose2::IDENTITY, BodyVelocity::default(), true)
            .unwrap();
    }
    assert!(g.collided(15));
    assert!(
        g.push(Pose2::IDENTITY, BodyVelocity::default(), false)
            .is_err()
    );
    g.clear();
    assert_eq!(g, GroundTruth::empty());
}

#[test]
fn formation_reference_rate() {
    let f = FormationReference::new(
        Header::new(0),
        Pose2::new(0.0, 0.0, core::f64::consts::FRAC_PI_2),
        0.5,
        0.01,
    );
    assert!(f.position_rate_mps[0].abs() < 1e-15 && (f.position_rate_mps[1] - 0.5).abs() < 1e-15);
    let v = serde_json::to_value(f).unwrap();
    assert_eq!(v["v_mps"], json!(0.5));
}

#[test]
fn empty_messages_are_all_zero_bytes() {
    // What makes `empty()` cheap to build in place, and the claim of the module docs.
    fn zero<T: Message>(m: &T) -> bool {
        // SAFETY: messages have no padding (asserted by `message!`), so every byte is
        // initialised.
        let bytes =
            unsafe { core::slice::from_raw_parts((m as *const T).cast::<u8>(), size_of::<T>()) };
        bytes.iter().all(|&b| b == 0)
    }
    assert!(zero(&LaserScan::empty()));
    assert!(zero(&LeaderDetection::empty()));
    assert!(zero(&BaseState::empty()));
    assert!(zero(&BaseCommand::default()));
    assert!(zero(&RelativePoseEstimate::empty()));
    assert!(zero(&LeaderTrack::empty()));
    assert!(zero(&Reference::empty()));
    assert!(zero(&LocalisationPose::default()));
    assert!(zero(&FormationReference::default()));
    assert!(zero(&Tick::default()));
    assert!(zero(&ControlStatus::empty()));
    assert!(zero(&GroundTruth::empty()));
    let mut s = LaserScan::empty();
    s.push(1.0, true).unwrap();
    assert!(!zero(&s));
}
