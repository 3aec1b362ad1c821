//! Table 4.1 as users run it: `echelon launch launch/sim/leader_follower.toml`,
//! the snake formation leader → f1 → f2 through the chapter 4 maze on the real
//! multi-process stack in lockstep, recorded, and asserted on the recording
//! against what the thesis reports (docs/algorithms.md §6, chapter 4), and run twice for
//! determinism.

use controller::leader_follower::ConditionReport;
use interfaces::geometry::Pose2;

use crate::scenario::{read_finished, run_recorded};
use crate::support;

/// Two camera outages [from, to) (s).
type Outages = [(f64, f64); 2];

/// The followers, their leaders, and their camera outages (Table 4.1).
const FOLLOWERS: [(&str, &str, Outages); 2] = [
    ("f1", "leader", [(30.0, 32.0), (120.0, 122.0)]),
    ("f2", "f1", [(50.0, 52.0), (100.0, 103.0)]),
];

/// "Free space" for the convergence sets: every robot of the pair this far from
/// every obstacle, and the leader's heading steady (not in a corner of its path).
const FREE_CLEARANCE_M: f64 = 1.2;

/// True (ρ, α) of follower `f` to its leader `l` (4.2), from the ground truth.
fn rho_alpha(f: &Pose2, l: &Pose2) -> (f64, f64) {
    let rel = f.between(l);
    (rel.x.hypot(rel.y), rel.y.atan2(rel.x))
}

#[test]
fn table_4_1_snake_keeps_its_leaders_safely_through_four_camera_outages() {
    let dir = std::env::temp_dir().join(format!("echelon-table41-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("leader_follower.mcap");
    let started = std::time::Instant::now();
    run_recorded("launch/sim/leader_follower.toml", "table41", &path);
    eprintln!(
        "table 4.1: 160 s ran in {:.1} s wall",
        started.elapsed().as_secs_f64()
    );

    let first = std::fs::read(&path).unwrap();
    let (recording, report) = read_finished(&path, 160.0);
    let manifest = recording.manifest.as_ref().unwrap();
    let names: Vec<&str> = manifest.robots.keys().map(String::as_str).collect();
    let index = |n: &str| names.iter().position(|x| *x == n).unwrap();
    let scene =
        sim::scene::Scene::new(&sim::world::load_world(manifest.world.as_ref().unwrap()).unwrap());

    // The Theorem 4.1 sets of the manifest's own parameters (the formula).
    let process = |robot: &str| {
        manifest
            .processes
            .iter()
            .find(|p| p.kind == "controller" && p.robot.as_deref() == Some(robot))
            .unwrap()
    };
    for (name, leader, outages) in FOLLOWERS {
        let params: controller::ControllerParams = toml::Value::Table(process(name).params.clone())
            .try_into()
            .unwrap();
        let lp = params.leader_follower_params();
        let c = lp.config().unwrap();
        let sets = ConditionReport::evaluate(&c.tracking, &c.following, &c.avoidance);
        let (rho_set, alpha_set) = (sets.rho_set, sets.alpha_set);

        // Safety: ρ_o,safe from every obstacle; the command inside v̄_f, ω̄_f.
        let r = &report.robots[name];
        assert_eq!(r.collisions, 0, "{name} collided");
        let obstacle = r.min_obstacle_distance_m.unwrap();
        assert!(
            obstacle >= lp.rho_safe_m,
            "{name} came {obstacle:.3} m from an obstacle"
        );
        let (v, w) = (r.max_abs_v.unwrap(), r.max_abs_omega.unwrap());
        assert!(v <= lp.law.v_bar_f_mps + 1e-9, "{name}: |v| up to {v}");
        assert!(
            w <= lp.law.omega_bar_f_radps + 1e-9,
            "{name}: |ω| up to {w}"
        );

        // (t, ρ, α, free) from the truth.
        let (fi, li) = (index(name), index(leader));
        let samples: Vec<(f64, f64, f64, bool)> = recording
            .truths
            .iter()
            .filter_map(|t| {
                let (f, l) = (t.robot(fi)?.pose, t.robot(li)?.pose);
                let (rho, alpha) = rho_alpha(&f, &l);
                let clear = |p: &Pose2| {
                    scene
                        .clearance([p.x, p.y])
                        .is_none_or(|(d, _)| d > FREE_CLEARANCE_M)
                };
                let s = (t.header.stamp_ns - recording.truths[0].header.stamp_ns) as f64 * 1e-9;
                Some((s, rho, alpha, clear(&f) && clear(&l)))
            })
            .collect();
        let inside = |&(_, rho, alpha, _): &(f64, f64, f64, bool)| {
            rho > rho_set.0 && rho < rho_set.1 && alpha > alpha_set.0 && alpha < alpha_set.1
        };
        // ρ and α enter the Theorem 4.1 sets in free space: first from the start,
        // then again after each outage.
        let enters = |from: f64| {
            samples
                .iter()
                .find(|s| s.0 >= from && s.3 && inside(s))
                .map(|s| s.0)
        };
        let first = enters(0.0).unwrap_or(f64::INFINITY);
        eprintln!(
            "{name}: sets ρ ({:.3}, {:.3}) m, α ±{:.2}°; entered at {first:.1} s; min obstacle {obstacle:.3} m, max |v| {v:.3}, |ω| {w:.3}",
            rho_set.0,
            rho_set.1,
            alpha_set.1.to_degrees()
        );
        // The start is outside them (an error to converge from, as in Table 4.1).
        assert!(!inside(&samples[0]), "{name} starts inside the sets");
        assert!(
            first < 30.0,
            "{name}: ρ, α never entered the Theorem 4.1 sets before the first outage"
        );
        let free: Vec<_> = samples.iter().filter(|s| s.3 && s.0 > first).collect();
        let share = free.iter().filter(|s| inside(s)).count() as f64 / free.len() as f64;
        eprintln!(
            "{name}: {:.0} % of free-space samples inside the sets",
            100.0 * share
        );
        // And they stay there in free space, outages and their recoveries aside.
        assert!(
            share >= 0.8,
            "{name}: only {share:.2} of free-space samples in the sets"
        );

        // Each outage: lost, re-detected after it, converged again.
        let detections = &recording.detections[name];
        let t0 = recording.truths[0].header.stamp_ns;
        let time = |ns: u64| ns.saturating_sub(t0) as f64 * 1e-9;
        for (from, to) in outages {
            assert!(
                detections
                    .iter()
                    .filter(|d| (from..to).contains(&time(d.header.stamp_ns)))
                    .all(|d| !d.has_position()),
                "{name} saw its leader during the outage {from}-{to} s"
            );
            let back = detections
                .iter()
                .find(|d| time(d.header.stamp_ns) >= to && d.has_position())
                .map(|d| time(d.header.stamp_ns))
                .unwrap_or(f64::INFINITY);
            let again = enters(back).unwrap_or(f64::INFINITY);
            // How far the outage took ρ from ρ_d.
            let worst = samples
                .iter()
                .filter(|s| (from..back).contains(&s.0))
                .map(|s| s.1 - lp.rho_d_m)
                .fold(0.0, f64::max);
            eprintln!(
                "{name}: outage {from}-{to} s: ρ − ρ_d up to {worst:.3} m; re-detected at {back:.2} s (+{:.2} s), in the sets again at {again:.1} s (+{:.1} s)",
                back - to,
                again - back
            );
            assert!(
                back - to < 1.0,
                "{name}: not re-detected within 1 s of the outage's end ({back} s)"
            );
            assert!(
                again - back < 25.0,
                "{name}: not converged again after the outage {from}-{to} s"
            );
        }
    }
    // The same seed and manifest: the same recording, byte for byte.
    run_recorded("launch/sim/leader_follower.toml", "table41", &path);
    assert!(
        first == std::fs::read(&path).unwrap(),
        "two runs of Table 4.1 with seed 1 recorded different bytes"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_reports_4_10_with_both_xi_alpha_and_warns_for_table_4_1() {
    let manifest = support::repo().join("launch/sim/leader_follower.toml");
    let out = std::process::Command::new(support::echelon())
        .arg("check")
        .arg(&manifest)
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stderr}");
    for process in ["f1-controller", "f2-controller"] {
        assert!(stdout.contains(&format!("{process}: k_α")), "{stdout}");
    }
    assert!(
        stdout.contains("(as printed)") && stdout.contains("(corrected)"),
        "{stdout}"
    );
    assert!(
        stdout.contains("ξ_α printed = -0.5736, corrected = 0.5736"),
        "{stdout}"
    );
    assert!(stderr.contains("passes only the printed"), "{stderr}");
    assert!(stderr.contains("k_αo"), "{stderr}");
    // Table 4.2's gains pass both forms: no (4.10) warning.
    let t42 = [
        "v_bar_l_mps=0.3",
        "v_bar_f_mps=0.7",
        "omega_bar_f_radps=2.0",
        "k_rho=0.0068",
        "delta_rho=0.35",
        "k_alpha=0.39",
        "rho_sen_m=0.9",
        "beta_ao=1.0",
        "alpha_od_deg=120.0",
        "theta_delta_deg=90.0",
    ];
    let mut command = std::process::Command::new(support::echelon());
    command.arg("check").arg(&manifest);
    for set in t42 {
        command.arg("--set").arg(format!(
            "process.f1-controller.params.leader_follower.{set}"
        ));
    }
    let out = command.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("f1-controller"), "{stderr}");
    assert!(stderr.contains("f2-controller: (4.10)"), "{stderr}");
}

/// Away from Table 4.1's ρ_d = 1.5 m, α_d = 0 (ρ_d = 2.2 m, α_d = 15°, where a
/// follower once lost its leader), `check` says which conditions fail with
/// the configured gains and suggests gains that satisfy them; with the
/// suggested gains, `check` has nothing left to warn about for that robot.
#[test]
fn check_suggests_gains_that_satisfy_theorem_4_1_away_from_table_4_1() {
    let manifest = support::repo().join("launch/sim/leader_follower.toml");
    let check = |extra: &[String]| {
        let mut command = std::process::Command::new(support::echelon());
        command.arg("check").arg(&manifest);
        for set in ["rho_d_m=2.2", "alpha_d_deg=15.0"]
            .iter()
            .map(|s| s.to_string())
            .chain(extra.iter().cloned())
        {
            command.arg("--set").arg(format!(
                "process.f1-controller.params.leader_follower.{set}"
            ));
        }
        let out = command.output().unwrap();
        assert!(out.status.success());
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    };
    let text = check(&[]);
    // The suggested value of `gain` on f1's line of condition `which`.
    let suggested = |which: &str, gain: &str| -> f64 {
        let line = text
            .lines()
            .find(|l| l.starts_with("f1-controller") && l.contains(which) && l.contains("FAILS"))
            .unwrap_or_else(|| panic!("no failing {which} for f1: {text}"));
        let marker = format!("e.g. {gain} = ");
        let at = line
            .find(&marker)
            .unwrap_or_else(|| panic!("no suggestion: {line}"))
            + marker.len();
        line[at..].trim_end_matches(')').parse().unwrap()
    };
    let k_alpha = suggested("(corrected)", "k_α");
    let k_ao = suggested("k_αo ≤", "k_αo");
    let fixed = check(&[format!("k_alpha={k_alpha}"), format!("k_ao={k_ao}")]);
    assert!(
        !fixed.lines().any(|l| l.contains("f1-controller")
            && (l.contains("FAILS") || l.contains("warning") || l.contains("NOT inside"))),
        "{fixed}"
    );
}

/// Algorithm 4.2 end to end: a camera that stays blind. f1 drives to where it last
/// saw the leader, holds, searches in place, and after `search_timeout_s` stands
/// still with `leader_lost` (logged from `{r}/control_status`'s stop reason).
#[test]
fn a_leader_lost_for_good_ends_in_leader_lost_standing_still() {
    let dir = std::env::temp_dir().join(format!("echelon-lost-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("lost.mcap");
    let domain = support::unique_domain("lost");
    let manifest = support::repo().join("launch/sim/leader_follower.toml");
    let record = path.display().to_string();
    let mut stack = support::LaunchedStack::launch(
        &manifest,
        &domain,
        &[
            "--record",
            &record,
            "--set",
            "duration_s=22.0",
            "--set",
            "process.sim.params.camera_outages=[{ robot = \"f1\", from_s = 2.0, to_s = 30.0 }]",
            "--set",
            "process.f1-controller.params.leader_follower.search_timeout_s=15.0",
        ],
    );
    let status = stack
        .wait_exit(std::time::Duration::from_secs(300))
        .expect("the run did not finish");
    assert!(status.success(), "{:#?}", stack.log);
    let log = stack.log.join("\n");
    for transition in [
        "f1: Tracking -> Returning",
        "f1: Returning -> Holding",
        "f1: Holding -> Searching",
        "f1: Searching -> Lost",
        "stopping: LeaderLost",
    ] {
        assert!(log.contains(transition), "no `{transition}` in\n{log}");
    }
    // Lost at 2 s + loss_after_s (0.3 s) + 15 s: from then on f1 commands a stop.
    let (recording, _) = read_finished(&path, 22.0);
    let t0 = recording.truths[0].header.stamp_ns;
    let after: Vec<_> = recording.commands["f1"]
        .iter()
        .filter(|c| (c.header.stamp_ns - t0) as f64 * 1e-9 > 17.4)
        .collect();
    assert!(after.len() > 100, "{} commands after 17.4 s", after.len());
    assert!(
        after.iter().all(|c| c.v_mps == 0.0 && c.omega_radps == 0.0),
        "f1 moved after it gave up"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_refuses_a_leader_follower_controller_whose_robot_follows_no_one() {
    let urdf = support::repo().join("robots/p3at.urdf");
    let manifest = support::write_manifest(
        "lf-no-leader",
        &format!(
            "name = \"lf-no-leader\"\n[robots.f1]\nurdf = \"{}\"\n[process.c]\nkind = \"controller\"\nrobot = \"f1\"\nparams = {{ strategy = \"leader_follower\" }}\n",
            urdf.display()
        ),
    );
    let out = std::process::Command::new(support::echelon())
        .arg("check")
        .arg(&manifest)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        // The file, the line of the process's table, the process and why.
        stderr.contains("lf-no-leader.toml:7: process.c") && stderr.contains("follows no robot"),
        "{stderr}"
    );
}
