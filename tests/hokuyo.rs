//! The real `hokuyo` process, launched from a manifest, against the UTM-30LX
//! emulator on a pseudo-terminal: `{robot}/scan` arrives over iceoryx2 with
//! the URDF's beam window and plausible ranges, and a silent sensor makes the
//! process report staleness and publish nothing fresh (docs/protocols.md
//! §4.1 #1).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use hokuyo::emulator::{Emulator, EmulatorConfig, Fault};
use interfaces::geometry::Pose2;
use interfaces::msg::LaserScan;
use interfaces::runtime::monotonic_ns;
use interfaces::topic::names;

use crate::support::{self, LaunchedStack, unique_domain, wait_until};

const TIMEOUT: Duration = Duration::from_secs(30);

/// A wall 2 m in front of the laser across ±60°, open space (no echo,
/// error code 1) beyond: steps 0..=1080, front step 540, 0.25° per step.
fn wall(_scan: u64, steps: &mut [u32]) {
    for (i, s) in steps.iter_mut().enumerate() {
        let angle = (i as f64 - 540.0).to_radians() / 4.0;
        *s = if angle.abs() < 60f64.to_radians() {
            (2000.0 / angle.cos()).round() as u32
        } else {
            1
        };
    }
}

/// A manifest with one robot (the P3-AT URDF) and the hokuyo process with
/// `endpoint` (`device = …` or `tcp = …`).
fn hokuyo_manifest(name: &str, endpoint: &str) -> std::path::PathBuf {
    let urdf = support::repo().join("robots/p3at.urdf");
    support::write_manifest(
        name,
        &format!(
            "name = \"{name}\"\n\
             [robots.r1]\nurdf = \"{}\"\nstart = {{ x_m = 0.0, y_m = 0.0 }}\n\
             [process.laser]\nkind = \"hokuyo\"\nrobot = \"r1\"\n\
             [process.laser.params]\n{endpoint}\n",
            urdf.display(),
        ),
    )
}

/// The simulator's ray caster plugged into the emulator, over TCP (the -EW):
/// the process publishes the simulator's ranges of the chapter 5 corridor,
/// to the millimetre, with the same beams invalid.
#[test]
fn the_simulators_ray_caster_through_the_emulator_over_tcp() {
    let domain = unique_domain("hokuyo-sim");
    let repo = support::repo();
    let world = sim::world::load_world(&repo.join("launch/worlds/ch5.toml")).unwrap();
    let model = sim::robot::load_robot(&repo.join("robots/p3at.urdf")).unwrap();
    let setup = sim::simulation::RobotSetup {
        name: "r1".into(),
        model,
        start: Pose2::new(0.0, 0.0, 0.0),
        leader: None,
    };
    let mut simulation =
        sim::simulation::Simulation::new(&world, vec![setup], Default::default(), 7).unwrap();
    let cast: Arc<Mutex<Vec<Vec<u32>>>> = Arc::default();
    let record = cast.clone();
    let mut ray_scan = Box::new(LaserScan::empty());
    let source = move |_k: u64, steps: &mut [u32]| {
        while !simulation.scan(0, &mut ray_scan) {
            simulation.advance(&[None]);
        }
        for (i, step) in steps.iter_mut().enumerate() {
            *step = match ray_scan.range_m(i) {
                Some(r) => (f64::from(r) * 1000.0).round() as u32,
                None => 1, // no object
            };
        }
        record.lock().unwrap().push(steps.to_vec());
    };
    let emulator = Emulator::tcp(EmulatorConfig::default(), Box::new(source)).unwrap();
    let address = emulator.address().unwrap();
    let manifest = hokuyo_manifest("hokuyo-sim", &format!("tcp = \"{address}\""));
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let rt = support::test_runtime(&domain, "consumer");
    let scans = rt.subscribe_buffered(&names::SCAN.of("r1"), 32).unwrap();
    let mut got = Vec::new();
    assert!(
        wait_until(TIMEOUT, || {
            let _ = scans.wait_for_wakeup(Duration::from_millis(20));
            scans.for_each(|scan| got.push(*scan)).unwrap();
            got.len() >= 10
        }),
        "no scans: {:?}",
        stack.drain_log()
    );
    let cast = cast.lock().unwrap();
    for scan in &got {
        assert_eq!(scan.len(), 1081);
        // The corridor's walls 2.5 m to either side are seen.
        assert!(scan.valid_beams().count() > 500);
        let matches = |steps: &Vec<u32>| {
            (0..1081).all(|i| match scan.range_m(i) {
                Some(r) => {
                    steps[i] >= 23 && (f64::from(r) * 1000.0 - f64::from(steps[i])).abs() < 0.01
                }
                None => steps[i] < 23 || steps[i] > 30_000,
            })
        };
        assert!(
            cast.iter().any(matches),
            "a scan the ray caster never produced"
        );
    }
}

#[test]
fn the_hokuyo_process_publishes_scans_from_the_emulator_and_reports_silence_as_stale() {
    let domain = unique_domain("hokuyo");
    let emulator = Emulator::pty(EmulatorConfig::default(), Box::new(wall)).unwrap();
    let device = emulator.path().unwrap().display().to_string();
    let manifest = hokuyo_manifest("hokuyo", &format!("device = \"{device}\""));
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let rt = support::test_runtime(&domain, "consumer");
    let scans = rt.subscribe_buffered(&names::SCAN.of("r1"), 32).unwrap();

    let mut got: Vec<(u64, LaserScan)> = Vec::new();
    let receive = |got: &mut Vec<(u64, LaserScan)>| {
        let _ = scans.wait_for_wakeup(Duration::from_millis(20));
        scans
            .for_each(|scan| got.push((monotonic_ns(), *scan)))
            .unwrap();
    };
    assert!(
        wait_until(TIMEOUT, || {
            receive(&mut got);
            got.len() >= 20
        }),
        "no scans: {:?}",
        stack.drain_log()
    );
    for (received_ns, scan) in &got {
        // The URDF's ±135° window at 0.25°: 1081 beams.
        assert_eq!(scan.len(), 1081);
        assert!((scan.angle_min_rad + 135f64.to_radians()).abs() < 1e-9);
        assert!((scan.angle_increment_rad - 0.25f64.to_radians()).abs() < 1e-12);
        assert!((scan.range_min_m - 0.023).abs() < 1e-12);
        // The wall: 2 m straight ahead, 2/cos(30°) at 30° left.
        assert_eq!(scan.range_m(540), Some(2.0));
        let left = scan.range_m(660).unwrap();
        assert!((f64::from(left) - 2.0 / 30f64.to_radians().cos()).abs() < 0.001);
        // Error code 1 (no object) is never a range.
        assert_eq!(scan.range_m(0), None);
        assert_eq!(scan.valid_beams().count(), 479);
        // Stamped on this host's monotonic clock, before it arrived.
        assert!(scan.header.stamp_ns < *received_ns);
        assert!(received_ns - scan.header.stamp_ns < 200_000_000);
    }
    assert!(
        got.windows(2)
            .all(|w| w[1].1.header.stamp_ns > w[0].1.header.stamp_ns)
    );

    // The sensor falls silent: nothing stale is published, the process says
    // the laser is stale, and scans come back afterwards.
    emulator.inject(Fault::Silence(Duration::from_millis(1500)));
    let before = got.len();
    assert!(
        wait_until(TIMEOUT, || {
            receive(&mut got);
            stack.drain_log().iter().any(|l| l.contains("laser stale")) && got.len() >= before + 20
        }),
        "no stale report or no recovery: {:?}",
        stack.log
    );
    for (received_ns, scan) in &got[before..] {
        assert!(
            received_ns - scan.header.stamp_ns < 200_000_000,
            "stale scan published"
        );
    }
    assert!(
        got.windows(2)
            .all(|w| w[1].1.header.stamp_ns > w[0].1.header.stamp_ns)
    );
}
