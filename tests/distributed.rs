//! Table 5.1 with every robot in its own iceoryx2 domain, as on robots with
//! their own computers: `launch/sim/flexible_distributed.toml`, the domains
//! meeting only through Zenoh bridges on loopback (docs/architecture.md §9). Asserted on
//! the recordings.

use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::scenario::{assert_table_5_1_bounds, read_finished, run_recorded};
use crate::support::{self, LaunchedStack, unique_domain};

const RUN_TIMEOUT: Duration = Duration::from_secs(900);
const MANIFEST: &str = "launch/sim/flexible_distributed.toml";

/// Two free loopback ports (the shipped manifest's fixed ones would collide
/// between tests running at once).
pub(crate) fn free_ports() -> (u16, u16) {
    let a = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let b = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    (
        a.local_addr().unwrap().port(),
        b.local_addr().unwrap().port(),
    )
}

/// `--set`s that move the bridges' endpoints to `sim_port` (the simulator's
/// bridge) and `leader_port` (the leader's bridge to its followers).
pub(crate) fn endpoints(sim_port: u16, leader_port: u16) -> Vec<String> {
    let at = |port: u16| format!("[\"tcp/127.0.0.1:{port}\"]");
    let mut sets = vec![
        format!("process.sim-bridge.params.listen={}", at(sim_port)),
        format!("process.leader-bridge.params.listen={}", at(leader_port)),
    ];
    for hw in ["leader-hw-bridge", "f1-hw-bridge", "f2-hw-bridge"] {
        sets.push(format!("process.{hw}.params.connect={}", at(sim_port)));
    }
    for follower in ["f1-bridge", "f2-bridge"] {
        sets.push(format!(
            "process.{follower}.params.connect={}",
            at(leader_port)
        ));
    }
    sets
}

/// Runs the distributed manifest with `extra` `--set`s, recording to `path`.
fn run_distributed(tag: &str, path: &Path, extra: &[String]) {
    let (sim_port, leader_port) = free_ports();
    let mut sets = endpoints(sim_port, leader_port);
    sets.extend_from_slice(extra);
    let record = path.display().to_string();
    let mut args: Vec<&str> = vec!["--record", &record];
    for set in &sets {
        args.push("--set");
        args.push(set);
    }
    let domain = unique_domain(tag);
    let manifest = support::repo().join(MANIFEST);
    let mut stack = LaunchedStack::launch(&manifest, &domain, &args);
    let status = stack
        .wait_exit(RUN_TIMEOUT)
        .expect("the distributed scenario did not finish");
    assert!(
        status.success(),
        "the distributed scenario failed: {:#?}",
        stack.log
    );
}

/// Every message of a recording, in file order: (topic, log time, bytes).
pub(crate) fn messages(path: &Path) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.channel.topic.clone(), m.log_time, m.data.into_owned())
        })
        .collect()
}

pub(crate) fn scratch_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("echelon-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn table_5_1_across_domains_meets_the_bounds_and_records_what_one_domain_records() {
    let dir = scratch_dir("dist");
    let distributed = dir.join("distributed.mcap");
    run_distributed("dist", &distributed, &[]);
    let (_, report) = read_finished(&distributed, 160.0);
    assert_table_5_1_bounds(&report);

    // The bridges keep every message, its header and its order: the run
    // records exactly what the single-domain run records.
    let single = dir.join("single.mcap");
    run_recorded("launch/sim/flexible.toml", "dist1", &single);
    let (a, b) = (messages(&distributed), messages(&single));
    assert!(a.len() > 10_000, "only {} messages", a.len());
    assert_eq!(a.len(), b.len(), "message counts differ");
    if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
        panic!(
            "message {i} differs: {} at {} ns (distributed) vs {} at {} ns (one domain)",
            a[i].0, a[i].1, b[i].0, b[i].1
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_two_second_cut_between_leader_and_follower_is_reported_survived_and_recovered() {
    const CUT_AT_S: f64 = 60.0;
    const CUT_FOR_S: f64 = 2.0;
    let dir = scratch_dir("cut");
    let path = dir.join("cut.mcap");
    let drill =
        format!("process.f1-bridge.params.outage={{ at_s = {CUT_AT_S}, for_s = {CUT_FOR_S} }}");
    run_distributed("cut", &path, &[drill]);
    let (recording, report) = read_finished(&path, 160.0);

    // Safety over the whole run, cut included.
    for (name, r) in &report.robots {
        assert_eq!(r.collisions, 0, "{name} collided");
        let robot = r.min_robot_distance_m.unwrap();
        let obstacle = r.min_obstacle_distance_m.unwrap();
        assert!(robot > 0.5, "{name} came {robot:.3} m from a robot");
        assert!(
            obstacle > 0.5,
            "{name} came {obstacle:.3} m from an obstacle"
        );
    }

    // f1's estimator reports the leader's wheel speeds missing during the cut
    // (they go stale after leader_input_timeout_s = 0.5 s), and only then.
    let t0 = recording.truths[0].header.stamp_ns;
    let stale_times = |robot: &str| -> Vec<f64> {
        recording.estimates[robot]
            .iter()
            .filter(|e| e.leader_input_stale())
            .map(|e| e.header.stamp_ns.saturating_sub(t0) as f64 * 1e-9)
            .filter(|&t| t > 5.0) // before the first leader/base, it is stale too
            .collect()
    };
    let f1_stale = stale_times("f1");
    assert!(
        f1_stale.len() >= 30,
        "f1 reported the leader input stale on only {} ticks",
        f1_stale.len()
    );
    let (first, last) = (f1_stale[0], f1_stale[f1_stale.len() - 1]);
    eprintln!(
        "cut at {CUT_AT_S} s for {CUT_FOR_S} s: f1's leader input stale on {} ticks, {first:.2} s to {last:.2} s",
        f1_stale.len()
    );
    assert!(
        (CUT_AT_S..=CUT_AT_S + 1.0).contains(&first),
        "f1's leader input went stale at {first:.2} s, the cut began at {CUT_AT_S} s"
    );
    // The drill reopens the bridge's Zenoh session when the cut ends; when the
    // first reconnect attempt fails, the next comes a wall-clock back-off
    // later, during which the lockstep stack steps on without f1's leader input
    // (it no longer waits for an input that came in vain): 0.1–0.3 s of stack
    // time stale after the cut, or 3–5 s (seen in 7 of 21 runs, before and
    // after this bound was set). Either way the input returns.
    const RECONNECT_S: f64 = 8.0;
    assert!(
        last <= CUT_AT_S + CUT_FOR_S + RECONNECT_S,
        "f1's leader input was still stale at {last:.2} s, the link returned at {} s",
        CUT_AT_S + CUT_FOR_S
    );
    assert!(
        stale_times("f2").is_empty(),
        "f2's link was never cut, yet its leader input went stale"
    );

    // Once its leader input is back, f1 holds its slot as in an uncut run.
    let after = recording.window(last.max(CUT_AT_S + CUT_FOR_S) + 2.0, 160.0);
    let recovered = echelon::report::analyse(&after);
    let f1 = &recovered.robots["f1"];
    let within = f1.formation_within_0_2m_free.unwrap();
    eprintln!(
        "after the cut: f1 within 0.2 m on {:.1} % of free-space samples, error p50 {:?}",
        within * 100.0,
        f1.formation_error_m.as_ref().map(|e| e.p50)
    );
    assert!(
        within >= 0.8,
        "after the cut, only {:.0} % of f1's free-space samples are within 0.2 m",
        within * 100.0
    );
    let _ = std::fs::remove_dir_all(&dir);
}
