//! A blind laser is not free space (issue: a scan of failed beams once read as
//! "no obstacle" and the followers drove into obstacles). Every strategy —
//! chapter 5's flexible followers and its `path` leader, chapter 4's
//! leader-follower, chapter 3's virtual structure — is run in lockstep with
//! one robot's laser failing completely for a stretch, and judged on the
//! recording: the robot stands as `laser_blind` while blind, moves again
//! when its beams return, and nothing collides.

use interfaces::msg::StopReason;

use crate::support::run_lockstep;

/// The laser fails completely over [FROM, TO) of stack time (s).
const FAULT: (f64, f64) = (8.0, 12.0);

/// Runs `manifest` with `robot`'s laser failing over [`FAULT`].
fn blind_run(manifest: &str, robot: &str) -> echelon::report::Recording {
    let stem = std::path::Path::new(manifest)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("run");
    let tag = format!(
        "blind-{}-{robot}",
        &stem[..stem.len().min(6)].replace('_', "-")
    );
    let fault = format!(
        "process.sim.params.laser_faults=[{{ robot = \"{robot}\", from_s = {}, to_s = {} }}]",
        FAULT.0, FAULT.1
    );
    run_lockstep(manifest, &tag, &[fault])
}

fn assert_blind_stops_and_recovers(manifest: &str, robot: &str) {
    let recording = blind_run(manifest, robot);
    let t0 = recording.truths.first().unwrap().header.stamp_ns;
    let time = |stamp: u64| stamp.saturating_sub(t0) as f64 * 1e-9;
    let statuses = &recording.statuses[robot];
    // Blind over the whole fault, a tick of margin either side (the scan of
    // a step is the one taken at its start).
    let during: Vec<_> = statuses
        .iter()
        .filter(|s| (FAULT.0 + 0.1..FAULT.1 - 0.1).contains(&time(s.header.stamp_ns)))
        .collect();
    assert!(!during.is_empty(), "{robot}: no status during the fault");
    for s in &during {
        assert_eq!(
            s.stop_reason(),
            Some(StopReason::LaserBlind),
            "{robot} at {:.2} s",
            time(s.header.stamp_ns)
        );
    }
    for c in &recording.commands[robot] {
        if (FAULT.0 + 0.1..FAULT.1 - 0.1).contains(&time(c.header.stamp_ns)) {
            assert_eq!(c.v_mps, 0.0, "{robot} drove blind");
            assert_eq!(c.omega_radps, 0.0, "{robot} turned blind");
        }
    }
    // Sees again: never blind after the fault, and moving.
    let after = |s: u64| time(s) > FAULT.1 + 0.1;
    assert!(
        statuses
            .iter()
            .filter(|s| after(s.header.stamp_ns))
            .all(|s| s.stop_reason() != Some(StopReason::LaserBlind)),
        "{robot} still blind after the fault"
    );
    let moved = recording.commands[robot]
        .iter()
        .filter(|c| after(c.header.stamp_ns))
        .any(|c| c.v_mps.abs() > 0.05);
    assert!(moved, "{robot} never moved again");
    let report = echelon::report::analyse(&recording);
    for (name, r) in &report.robots {
        assert_eq!(r.collisions, 0, "{manifest}: {name} collided");
    }
    let blind_s = report.robots[robot].stopped_by["laser_blind"];
    let fault_s = FAULT.1 - FAULT.0;
    assert!(
        (blind_s - fault_s).abs() < 0.3,
        "{robot} stood blind for {blind_s:.2} s of a {fault_s} s fault"
    );
}

#[test]
fn a_blind_flexible_follower_stops_and_resumes() {
    assert_blind_stops_and_recovers("launch/sim/flexible.toml", "f1");
}

#[test]
fn a_blind_path_leader_stops_and_resumes() {
    assert_blind_stops_and_recovers("launch/sim/flexible.toml", "leader");
}

#[test]
fn a_blind_leader_follower_stops_and_resumes() {
    assert_blind_stops_and_recovers("launch/sim/leader_follower.toml", "f1");
}

#[test]
fn a_blind_virtual_structure_robot_stops_and_resumes() {
    assert_blind_stops_and_recovers("launch/sim/virtual_structure.toml", "r1");
}
