//! Table 3.1 as users run it: `echelon launch launch/sim/virtual_structure.toml`,
//! five virtual-structure controllers, the virtual leader, the simulator and the
//! recorder as separate processes in lockstep; asserted on the recording
//! (docs/algorithms.md §6, chapter 3). The Fig. 3.7 ablation
//! (`virtual_structure_no_bands.toml`) runs beside it in a domain of its own, so
//! the two cost the wall time of one; Table 3.1 runs twice, for determinism.

use std::path::{Path, PathBuf};
use std::time::Duration;

use echelon::report::{self, Recording, Report};

use crate::support::{self, LaunchedStack, unique_domain};

const RUN_TIMEOUT: Duration = Duration::from_secs(600);

/// The manifest's safety distances r_o (Table 3.1) and r_n (0.65 m, not the
/// table's 0.5: two P3-AT bodies touch at 0.5 m between centres; see the
/// manifest's header).
const R_O: f64 = 0.5;
const R_N: f64 = 0.65;

/// Runs `manifest` (under launch/sim/) recorded to `path`; the recording and
/// its report.
fn run(manifest: &str, path: &Path) -> (Recording, Report) {
    let domain = unique_domain("table31");
    let manifest = support::repo().join("launch/sim").join(manifest);
    let record = path.display().to_string();
    let mut stack = LaunchedStack::launch(&manifest, &domain, &["--record", &record]);
    let status = stack
        .wait_exit(RUN_TIMEOUT)
        .expect("the scenario did not finish");
    assert!(status.success(), "the scenario failed: {:#?}", stack.log);
    let missed: Vec<&String> = stack
        .log
        .iter()
        .filter(|l| l.contains("no command from"))
        .collect();
    assert!(missed.is_empty(), "lockstep misses: {missed:#?}");
    let recording = report::read(path).unwrap();
    assert!(!recording.truncated, "the recording was not finished");
    let report = report::analyse(&recording);
    (recording, report)
}

fn dir() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("echelon-table31-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// (time s, tracking error m, in free space) per truth sample.
type Track = Vec<(f64, f64, bool)>;

/// Every robot's tracking error against its slot of the recorded virtual leader.
fn tracking(recording: &Recording) -> Vec<(String, Track)> {
    let manifest = recording.manifest.as_ref().unwrap();
    let structure = report::virtual_structure(manifest).unwrap();
    let world = sim::world::load_world(manifest.world.as_ref().unwrap()).unwrap();
    let scene = sim::scene::Scene::new(&world);
    let t0 = recording.truths[0].header.stamp_ns;
    let time = |s: u64| (s - t0) as f64 * 1e-9;
    manifest
        .robots
        .keys()
        .enumerate()
        .map(|(i, name)| {
            let slot = structure.slots[name];
            let samples = report::tracking_samples(recording, Some(&scene), i, slot, &time);
            (name.clone(), samples)
        })
        .collect()
}

fn assert_safe(report: &Report, what: &str) {
    let limits = (1.2 + 1e-9, 5.236 + 1e-6); // the P3-AT's, robots/p3at.urdf
    for (name, r) in &report.robots {
        assert_eq!(r.collisions, 0, "{what}: {name} collided");
        let obstacle = r.min_obstacle_distance_m.unwrap();
        let robot = r.min_robot_distance_m.unwrap();
        assert!(
            obstacle > R_O,
            "{what}: {name} came {obstacle:.3} m from an obstacle"
        );
        assert!(robot > R_N, "{what}: {name} came {robot:.3} m from a robot");
        assert!(
            r.max_abs_v.unwrap() <= limits.0,
            "{what}: {name} |v| {:?}",
            r.max_abs_v
        );
        assert!(
            r.max_abs_omega.unwrap() <= limits.1,
            "{what}: {name} |ω| {:?}",
            r.max_abs_omega
        );
    }
    let l2 = report.lambda2_min.unwrap();
    assert!(
        l2 > 0.0,
        "{what}: the communication graph came apart (λ₂ = {l2})"
    );
}

/// Tracking error below this counts as on the slot (m): a tenth of the
/// formation's smallest spacing.
const ON_SLOT_M: f64 = 0.15;
/// The error must be back on the slot this long after the robot leaves an
/// obstacle's surroundings (s).
const RECOVERY_S: f64 = 8.0;

#[test]
fn table_3_1_keeps_the_structure_safely_and_its_bands_stop_the_chattering() {
    let dir = dir();
    let (with, without) = std::thread::scope(|s| {
        let with = s.spawn(|| {
            // Twice, for determinism: the same seed and manifest record the same
            // bytes, although every controller now also waits, by stamp, on the
            // others' fleet poses.
            let path = dir.join("bands.mcap");
            let first = run("virtual_structure.toml", &path);
            let bytes = std::fs::read(&path).unwrap();
            run("virtual_structure.toml", &path);
            assert!(
                bytes == std::fs::read(&path).unwrap(),
                "two runs of Table 3.1 with seed 1 recorded different bytes"
            );
            first
        });
        let without = s.spawn(|| {
            run(
                "virtual_structure_no_bands.toml",
                &dir.join("no_bands.mcap"),
            )
        });
        (with.join().unwrap(), without.join().unwrap())
    });
    let (recording, report) = with;
    assert!(
        (report.duration_s - 60.0).abs() < 0.1,
        "ran {} s",
        report.duration_s
    );
    assert_eq!(report.robots.len(), 5);
    assert_safe(&report, "Table 3.1");
    for (name, r) in &report.robots {
        eprintln!(
            "Table 3.1 {name}: min obstacle {:.3} m, min robot {:.3} m, error p50 {:.3} m, free p95 {:.3} m, TV u {:.1}",
            r.min_obstacle_distance_m.unwrap(),
            r.min_robot_distance_m.unwrap(),
            r.formation_error_m.unwrap().p50,
            r.formation_error_free_m.unwrap().p95,
            r.input_total_variation.unwrap()
        );
    }
    eprintln!("Table 3.1: λ₂ min {:.3}", report.lambda2_min.unwrap());

    // Tracking: the robots start up to 2 m behind their slots; once on them, the
    // error stays small in free space, and every excursion caused by an obstacle
    // shrinks back onto the slot within RECOVERY_S of leaving it.
    for (name, samples) in tracking(&recording) {
        assert!(samples.len() > 1700, "{name}: {} samples", samples.len());
        let reached = samples
            .iter()
            .find(|s| s.1 <= ON_SLOT_M)
            .map(|s| s.0)
            .unwrap_or_else(|| panic!("{name} never reached its slot"));
        assert!(
            reached <= 10.0,
            "{name} reached its slot only at {reached:.1} s"
        );
        // Free-space samples at least RECOVERY_S after the last non-free one.
        let mut last_near = f64::NEG_INFINITY;
        let mut worst_settled = 0.0f64;
        let mut excursions = 0;
        let mut peak = 0.0f64;
        for &(t, e, free) in &samples {
            if !free {
                last_near = t;
                peak = peak.max(e);
                continue;
            }
            if peak > 0.0 && t - last_near >= RECOVERY_S {
                // An excursion is over: it has shrunk back.
                excursions += 1;
                assert!(
                    e <= ON_SLOT_M,
                    "{name}: {e:.3} m off its slot {RECOVERY_S} s after an obstacle (peak {peak:.3} m) at {t:.1} s"
                );
                peak = 0.0;
            }
            if t >= reached && t - last_near >= RECOVERY_S {
                worst_settled = worst_settled.max(e);
            }
        }
        eprintln!(
            "Table 3.1 {name}: reached its slot at {reached:.1} s, worst settled free-space error {worst_settled:.3} m, {excursions} obstacle excursions"
        );
        assert!(
            worst_settled <= ON_SLOT_M,
            "{name}: free-space error {worst_settled:.3} m"
        );
    }

    // The ablation: as safe, but its inputs chatter (Fig. 3.7).
    let (_, ablation) = without;
    assert_safe(&ablation, "no transition bands");
    let tv = |r: &Report| -> f64 {
        r.robots
            .values()
            .map(|x| x.input_total_variation.unwrap())
            .sum()
    };
    let (smooth, chatter) = (tv(&report), tv(&ablation));
    let ratio = chatter / smooth;
    eprintln!(
        "Fig. 3.7 ablation: total variation of u {chatter:.1} without bands vs {smooth:.1} with them: ratio {ratio:.2}"
    );
    assert!(
        ratio > 1.1,
        "without transition bands TV(u) = {chatter:.1}, with them {smooth:.1}"
    );
    // r1 meets the first obstacle first: without the bands its input jumps
    // between tracking and (almost) nothing at the buffer's edge.
    let r1 = |r: &Report| r.robots["r1"].input_total_variation.unwrap();
    let r1_ratio = r1(&ablation) / r1(&report);
    eprintln!(
        "Fig. 3.7 ablation: r1's TV(u) {:.1} without bands vs {:.1} with them: ratio {r1_ratio:.2}",
        r1(&ablation),
        r1(&report)
    );
    assert!(
        r1_ratio > 2.0,
        "r1 chatters only {r1_ratio:.2} times as much"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// docs/architecture.md §3, stale input means stop: robot r5's controller never runs, so r3,
/// whose desired link r3–r5 can no longer be checked, stands still; r1, linked
/// to r2 and r3 only, goes on (and so do the others).
#[test]
fn a_silent_linked_neighbour_stops_its_robot_and_no_other() {
    let domain = unique_domain("table31-silent");
    let dir = dir();
    let path = dir.join("silent.mcap");
    let manifest = support::repo().join("launch/sim/virtual_structure.toml");
    let record = path.display().to_string();
    let mut stack = LaunchedStack::launch(
        &manifest,
        &domain,
        &[
            "--record",
            &record,
            "--set",
            "duration_s=4.0",
            "--set",
            "process.r5-controller.enabled=false",
            "--set",
            "process.sim.params.controlled=['r1', 'r2', 'r3', 'r4']",
        ],
    );
    let status = stack
        .wait_exit(RUN_TIMEOUT)
        .expect("the run did not finish");
    assert!(status.success(), "{:#?}", stack.log);
    let recording = report::read(&path).unwrap();
    let moving = |robot: &str| {
        recording.commands[robot]
            .iter()
            .filter(|c| c.v_mps != 0.0 || c.omega_radps != 0.0)
            .count()
    };
    assert!(
        recording.commands["r3"].len() >= 115,
        "r3 sent {} commands",
        recording.commands["r3"].len()
    );
    assert_eq!(moving("r3"), 0, "r3 moved without its link to r5");
    for robot in ["r1", "r2", "r4"] {
        assert!(
            moving(robot) >= 115,
            "{robot} moved in only {} ticks",
            moving(robot)
        );
    }
    assert!(!recording.commands.contains_key("r5"));
    assert!(
        stack
            .log
            .iter()
            .any(|l| l.contains("[r3-controller]") && l.contains("InputDeadlineMissed")),
        "r3 did not say why it stopped"
    );
}
