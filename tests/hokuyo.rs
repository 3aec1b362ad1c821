//! The real `hokuyo` process, launched from a manifest, against the UTM-30LX
//! emulator on a pseudo-terminal: `{robot}/scan` arrives over iceoryx2 with
//! the URDF's beam window and plausible ranges, and a silent sensor makes the
//! process report staleness and publish nothing fresh (research/drivers.md
//! §4.1 #1).

use std::time::Duration;

use hokuyo::emulator::{Emulator, EmulatorConfig, Fault};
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

#[test]
fn the_hokuyo_process_publishes_scans_from_the_emulator_and_reports_silence_as_stale() {
    let domain = unique_domain("hokuyo");
    let emulator = Emulator::pty(EmulatorConfig::default(), Box::new(wall)).unwrap();
    let urdf = support::repo().join("robots/p3at.urdf");
    let manifest = support::write_manifest(
        "hokuyo",
        &format!(
            "name = \"hokuyo\"\n\
             [robots.r1]\nurdf = \"{}\"\nstart = {{ x_m = 0.0, y_m = 0.0 }}\n\
             [process.laser]\nkind = \"hokuyo\"\nrobot = \"r1\"\n\
             [process.laser.params]\ndevice = \"{}\"\n",
            urdf.display(),
            emulator.path().unwrap().display()
        ),
    );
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
