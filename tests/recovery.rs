//! A safety stop is not forever (issue: a follower stopped with an obstacle
//! inside r_o stood there for the rest of the run while its leader drove on).
//! A chapter 5 follower starts with a post 0.47 m from its centre, inside
//! r_o = 0.5 m: G = 0 from its first step. It must get itself out (turn away,
//! drive away, on the laser alone) and take its slot, touching nothing; with
//! `recovery.enabled = false` it stands as the thesis's law has it.

use interfaces::msg::{ControlStatus, StopReason};

use crate::support::{self, run_lockstep};

/// Table 5.1's world with a post beside f1's start ((-2.3, -0.4), heading +x).
fn world_with_a_post_beside_f1(tag: &str) -> std::path::PathBuf {
    let ch5 = std::fs::read_to_string(support::repo().join("launch/worlds/ch5.toml")).unwrap();
    let world =
        format!("{ch5}\n[[disk]]\nname = \"post\"\ncenter = [-2.3, -1.12]\nradius = 0.25\n");
    support::write_manifest(&format!("{tag}-world"), &world)
}

fn run(tag: &str, extra: &[String]) -> echelon::report::Recording {
    let mut sets = vec![format!(
        "world=\"{}\"",
        world_with_a_post_beside_f1(tag).display()
    )];
    sets.extend_from_slice(extra);
    run_lockstep("launch/sim/flexible.toml", tag, &sets)
}

fn infeasible(s: &ControlStatus) -> bool {
    s.stop_reason() == Some(StopReason::Infeasible)
}

#[test]
fn a_follower_stopped_inside_r_o_gets_itself_out_and_takes_its_slot() {
    let recording = run("recover-on", &[]);
    let statuses = &recording.statuses["f1"];
    assert!(
        statuses.iter().any(infeasible),
        "f1 never stopped: the case does not start inside r_o"
    );
    assert!(
        statuses
            .iter()
            .any(|s| s.flags() & ControlStatus::RECOVERING != 0),
        "f1 never recovered"
    );
    // Free: the last 5 s under its own law, not stopped.
    let t_end = recording.truths.last().unwrap().header.stamp_ns;
    let last: Vec<_> = statuses
        .iter()
        .filter(|s| s.header.stamp_ns + 5_000_000_000 > t_end)
        .collect();
    assert!(
        last.iter()
            .all(|s| s.stop_reason() == Some(StopReason::NotStopped)),
        "f1 is not free at the end: {:?}",
        last.iter().map(|s| s.stop_reason()).collect::<Vec<_>>()
    );
    let report = echelon::report::analyse(&recording);
    for (name, r) in &report.robots {
        assert_eq!(r.collisions, 0, "{name} collided");
    }
    let f1 = &report.robots["f1"];
    assert!(
        f1.min_obstacle_distance_m.unwrap() > 0.40,
        "f1 came {:?} m from an obstacle",
        f1.min_obstacle_distance_m
    );
    let longest = longest_stall_s(f1);
    assert!(longest < 10.0, "f1 stalled for {longest:.1} s");
}

fn longest_stall_s(r: &echelon::report::RobotReport) -> f64 {
    r.stalls
        .as_ref()
        .expect("a follower has stalls")
        .iter()
        .map(|s| s.to_s - s.from_s)
        .fold(0.0, f64::max)
}

/// The thesis's behaviour for the ablation: the stop lasts.
#[test]
fn without_recovery_the_follower_stands_inside_r_o() {
    let recording = run(
        "recover-off",
        &["process.f1-controller.params.recovery={ enabled = false }".to_owned()],
    );
    let statuses = &recording.statuses["f1"];
    let t_end = recording.truths.last().unwrap().header.stamp_ns;
    assert!(
        statuses
            .iter()
            .filter(|s| s.header.stamp_ns + 5_000_000_000 > t_end)
            .all(infeasible),
        "f1 moved without a recovery"
    );
    assert!(
        statuses
            .iter()
            .all(|s| s.flags() & ControlStatus::RECOVERING == 0)
    );
    // The report names it: one stall, to the end of the run.
    let report = echelon::report::analyse(&recording);
    let longest = longest_stall_s(&report.robots["f1"]);
    assert!(longest > 10.0, "f1's stall: {longest:.1} s");
}
