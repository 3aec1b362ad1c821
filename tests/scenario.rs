//! Table 5.1 as users run it: `echelon launch launch/sim/flexible.toml`, the
//! whole multi-process stack in lockstep, recorded; asserted on the recording
//! (docs/algorithms.md §6: what the thesis reports), and run twice for determinism.

use std::time::Duration;

use crate::support::{self, LaunchedStack, unique_domain};

const RUN_TIMEOUT: Duration = Duration::from_secs(600);

/// Runs the manifest with the recording at `path`; returns the launcher's log.
fn run(path: &std::path::Path) -> Vec<String> {
    run_recorded("launch/sim/flexible.toml", "table51", path)
}

/// The recording at `path` and its report, asserted finished and `duration_s` long.
pub fn read_finished(
    path: &std::path::Path,
    duration_s: f64,
) -> (echelon::report::Recording, echelon::report::Report) {
    let recording = echelon::report::read(path).unwrap();
    assert!(!recording.truncated, "the recording was not finished");
    let report = echelon::report::analyse(&recording);
    assert!(
        (report.duration_s - duration_s).abs() < 0.1,
        "ran {} s",
        report.duration_s
    );
    (recording, report)
}

/// Runs the shipped manifest `rel` (from the repository root) as a user would,
/// recording to `path`; returns the launcher's log.
pub fn run_recorded(rel: &str, tag: &str, path: &std::path::Path) -> Vec<String> {
    let domain = unique_domain(tag);
    let manifest = support::repo().join(rel);
    let record = path.display().to_string();
    let mut stack = LaunchedStack::launch(&manifest, &domain, &["--record", &record]);
    let status = stack
        .wait_exit(RUN_TIMEOUT)
        .expect("the scenario did not finish");
    assert!(status.success(), "the scenario failed: {:#?}", stack.log);
    stack.log.clone()
}

/// What the thesis reports for Table 5.1 (docs/algorithms.md §6), as bounds on a
/// run's report: no collision, clearances, the P3-AT's limits, convergence,
/// formation accuracy and the estimator's error. The distributed run must
/// meet them too.
pub fn assert_table_5_1_bounds(report: &echelon::report::Report) {
    support::assert_safe_run(report, "Table 5.1", 0.5, 0.5);
    for follower in ["f1", "f2"] {
        let r = &report.robots[follower];
        let converged = r.convergence_time_s.unwrap_or(f64::INFINITY);
        assert!(
            converged <= 20.0,
            "{follower} converged only at {converged} s"
        );
        let within = r.formation_within_0_2m_free.unwrap();
        assert!(
            within >= 0.8,
            "{follower}: only {:.0} % of free-space samples within 0.2 m",
            within * 100.0
        );
        let rmse = r.estimator_rmse_m.unwrap();
        assert!(rmse <= 0.1, "{follower}: estimator RMSE {rmse:.3} m");
    }
}

#[test]
fn table_5_1_holds_the_formation_safely_and_twice_the_same() {
    let dir = std::env::temp_dir().join(format!("echelon-table51-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("flexible.mcap");
    run(&path);
    let first = std::fs::read(&path).unwrap();

    let (_, report) = read_finished(&path, 160.0);
    assert_table_5_1_bounds(&report);

    // The same seed and manifest: the same recording, byte for byte.
    run(&path);
    let second = std::fs::read(&path).unwrap();
    assert!(first.len() > 1_000_000, "suspiciously small recording");
    assert!(
        first == second,
        "two runs of Table 5.1 with seed 1 recorded different bytes"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_warns_when_the_leader_path_is_tighter_than_the_formation_allows() {
    let manifest = support::repo().join("launch/sim/flexible.toml");
    let check = |sets: &[&str]| {
        let mut command = std::process::Command::new(support::echelon());
        command.arg("check").arg(&manifest);
        for set in sets {
            command.arg("--set").arg(set);
        }
        let out = command.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    // 1 m corners: curvature 1 1/m, inside the flexible range [-4, 4], and
    // every slot clear of the others.
    let shipped = check(&[]);
    assert!(!shipped.contains("Theorem 5.2"), "{shipped}");
    assert!(!shipped.contains("apart on the leader's path"), "{shipped}");
    // 0.3 m corners: inside the flexible range too, but f1's slot cuts in to
    // 0.80 m from the leader, inside f1's r_n (0.81 m): said, with where.
    let corner = check(&["process.leader-controller.params.path.corner_radius_m=0.3"]);
    assert!(!corner.contains("Theorem 5.2"), "{corner}");
    assert!(
        corner.contains("f1's slot and leader (r_n = 0.81 m) come 0.80 m apart")
            && corner.contains("of its arc length (near ("),
        "{corner}"
    );
    // 0.1 m corners: curvature 10 1/m, which f1 and f2 cannot hold.
    let tight = check(&["process.leader-controller.params.path.corner_radius_m=0.1"]);
    assert!(
        tight.contains("outside the formation's flexible range"),
        "{tight}"
    );
    let flex = std::process::Command::new(support::echelon())
        .arg("flexibility")
        .arg(&manifest)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&flex.stdout);
    assert!(
        text.contains("flexible (Thm 5.2)") && text.contains("[-4.0000, 4.0000]"),
        "{text}"
    );
}

/// Issue "recording": a recording replayed into a fresh estimator gives back
/// the recorded estimates bit for bit (same seed, same name, same inputs).
#[test]
fn a_replayed_recording_reproduces_the_estimator_bit_for_bit() {
    let dir = std::env::temp_dir().join(format!("echelon-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("short.mcap");
    let manifest = support::repo().join("launch/sim/flexible.toml");
    {
        let domain = unique_domain("rec");
        let record = path.display().to_string();
        let mut stack = LaunchedStack::launch(
            &manifest,
            &domain,
            &["--record", &record, "--set", "duration_s=8.0"],
        );
        let status = stack
            .wait_exit(RUN_TIMEOUT)
            .expect("the run did not finish");
        assert!(status.success(), "{:#?}", stack.log);
    }
    let domain = unique_domain("replay");
    let mut estimator = std::process::Command::new(support::echelon())
        // The manifest's own process: its kind, robot, name and params.
        .args([
            "node",
            "--process",
            "f1-estimator",
            "--domain",
            domain.name(),
        ])
        .arg("--manifest")
        .arg(&manifest)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let replay = std::process::Command::new(support::echelon())
        .arg("replay")
        .arg(&path)
        .args(["--domain", domain.name()])
        .args([
            "--topics",
            "sim/clock,f1/leader_detection,f1/base,leader/base",
        ])
        .args([
            "--wait-for",
            "f1/leader_estimate",
            "--compare",
            "f1/leader_estimate",
        ])
        .output()
        .unwrap();
    let _ = estimator.kill();
    let _ = estimator.wait();
    let stdout = String::from_utf8_lossy(&replay.stdout);
    assert!(
        replay.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    // "N of N recorded messages reproduced bit for bit", with N = 8 s / Ts.
    let words: Vec<&str> = stdout.split_whitespace().collect();
    let (same, total) = (
        words[1].parse::<usize>().unwrap(),
        words[3].parse::<usize>().unwrap(),
    );
    assert_eq!(same, total, "{stdout}");
    assert!(total >= 230, "only {total} estimates in 8 s: {stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Free space is where the controller says it is (its region is `Safe`: no
/// constraint active), not "nothing within 1.2 m": in a corridor 3.1 m wide
/// with the followers 0.4–0.5 m off its centre line, no sample used to
/// count, and the free-space metrics described the start only.
#[test]
fn free_space_counts_in_a_corridor() {
    let world = support::write_manifest(
        "corridor-world",
        "name = \"corridor\"\n\
         bounds = { min = [-6.0, -4.0], max = [60.0, 4.0] }\n\
         [[wall]]\nname = \"south\"\nfrom = [-5.0, -1.55]\nto = [58.0, -1.55]\n\
         [[wall]]\nname = \"north\"\nfrom = [-5.0, 1.55]\nto = [58.0, 1.55]\n",
    );
    let recording = support::run_lockstep(
        "launch/sim/flexible.toml",
        "corridor",
        &[
            "duration_s=40".to_owned(),
            format!("world=\"{}\"", world.display()),
            "robots.f1.start={ x_m = -2.3, y_m = 0.4, theta_deg = 0.0 }".to_owned(),
            "robots.f2.start={ x_m = -3.8, y_m = -0.4, theta_deg = 0.0 }".to_owned(),
        ],
    );
    let report = echelon::report::analyse(&recording);
    for follower in ["f1", "f2"] {
        let r = &report.robots[follower];
        assert_eq!(r.collisions, 0, "{follower} collided");
        let within = r
            .formation_within_0_2m_free
            .unwrap_or_else(|| panic!("{follower}: no free-space sample in the corridor"));
        assert!(
            within > 0.8,
            "{follower}: {within:.2} of free samples within 0.2 m"
        );
    }
}
