//! The fault suite: every kind of process of Table 5.1 (the simulator, the
//! recorder, a follower's estimator, reconstructor, reference and controller,
//! the leader's controller, a bridge of the distributed stack) is SIGKILLed
//! and, in other runs, SIGSTOPped for 2 s, in lockstep and in real time. Each
//! run's recording is checked against the outcome the README's "What survives
//! what" table documents:
//!
//! - the simulator killed: the stack ends with exit code 1 and a finished
//!   recording (the world cannot be restored, so it is never restarted);
//! - the simulator paused: in lockstep nothing changes (the recording is
//!   byte-identical to an unpaused run); in real time the robots stop on
//!   stale input and move again when it resumes;
//! - the recorder killed: it is restarted and records on in the run's next
//!   segment; the report names the gap, and nothing else is missing;
//! - the recorder paused: nothing is lost in lockstep (the simulator waits);
//! - any pipeline process or bridge killed (restarted by its policy) or
//!   paused: the run finishes, no robot collides, every robot moves again
//!   and the followers are back in formation.
//!
//! Runs are short stretches (the fault at 16 s, after the followers have
//! converged), and the lockstep half runs in parallel. A real-time case has
//! the machine to itself while its stack runs (`support::machine::alone`): on
//! a 2-core machine a lockstep stack beside it takes a core's worth of time,
//! and the real-time stack then misses deadlines for reasons that are not the
//! fault's (one case failed so under a load average of 9 and passed alone).
//! The simulator's, the reconstructor's and the estimator's real-time stalls
//! are measured more closely in `tests/stall.rs`.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Duration;

use interfaces::topic::names;

use crate::distributed::{endpoints, free_ports, messages, scratch_dir};
use crate::support::{self, LaunchedStack, machine, pid_alive, unique_domain, wait_until};

/// When the fault strikes, s of stack time: the followers converge in about
/// 9 and 14 s.
const FAULT_AT_S: f64 = 16.0;
/// How long a paused process stays stopped.
const PAUSE: Duration = Duration::from_secs(2);
/// Stack time after the fault (and the pause) that the followers get to be
/// back in formation, s.
const RECOVERY_S: f64 = 10.0;
/// Free-space samples a recovered follower must have after [`RECOVERY_S`]
/// (about 3 s at 30 Hz).
const MIN_FREE_SAMPLES: usize = 90;
/// How much worse than a run without the fault a recovered follower may be
/// (free-space median), m, where that run itself is above 0.2 m.
const RECOVERED_MARGIN_M: f64 = 0.1;
/// The length of a run, s of stack time.
/// The run ends in the free stretch between the first obstacle and the first
/// turn of the chapter 5 world (the leader turns at 50 s).
const RUN_S: f64 = 46.0;
const RUN_TIMEOUT: Duration = Duration::from_secs(600);
const FLEXIBLE: &str = "launch/sim/flexible.toml";
const DISTRIBUTED: &str = "launch/sim/flexible_distributed.toml";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fault {
    Kill,
    Pause,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Lockstep,
    Realtime,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Lockstep => "lockstep",
            Mode::Realtime => "realtime",
        }
    }
}

/// What a faulted run left: the launcher's exit and log, and the recording.
struct Run {
    success: bool,
    code: Option<i32>,
    log: Vec<String>,
    recording: PathBuf,
    /// Where the fault began, s of stack time (the newest tick seen then).
    fault_at_s: f64,
    _dir: Scratch,
}

/// A scratch directory removed at the end of the test.
struct Scratch(PathBuf);

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The manifest a process kind is faulted in.
fn manifest_of(process: &str) -> &'static str {
    if process.contains("bridge") {
        DISTRIBUTED
    } else {
        FLEXIBLE
    }
}

/// Runs Table 5.1 for [`RUN_S`] in `mode` with `process` restarted on failure
/// (except the simulator), applies `fault` to it at [`FAULT_AT_S`], and waits
/// for the stack to end.
fn run(process: &str, fault: Fault, mode: Mode) -> Run {
    let tag = format!(
        "fault-{}-{}",
        &process[..process.len().min(8)],
        if fault == Fault::Kill { "k" } else { "s" }
    );
    let dir = scratch_dir(&format!("{tag}-{mode:?}"));
    let recording = dir.join("run.mcap");
    let manifest = manifest_of(process);
    let mut sets = vec![
        format!("duration_s={RUN_S}"),
        format!("mode={}", mode.name()),
    ];
    if process != "sim" {
        sets.push(format!(
            "process.{process}.restart={{ policy = \"on-failure\", max_restarts = 3, backoff_ms = 100 }}"
        ));
    }
    if manifest == DISTRIBUTED {
        let (sim_port, leader_port) = free_ports();
        sets.extend(endpoints(sim_port, leader_port));
    }
    let record = recording.display().to_string();
    let mut args: Vec<&str> = vec!["--record", &record];
    for set in &sets {
        args.push("--set");
        args.push(set);
    }
    let domain = unique_domain(&tag);
    let mut stack = LaunchedStack::launch(&support::repo().join(manifest), &domain, &args);

    // Stack time from the simulator's ticks.
    let rt = support::test_runtime(&domain, "fault-watch");
    let clock = rt.subscribe(&names::CLOCK.name()).unwrap();
    let mut newest_s = 0.0;
    let reached = wait_until(RUN_TIMEOUT, || {
        let _ = clock.wait_for_wakeup(Duration::from_millis(20));
        let _ = clock.for_each(|tick| {
            newest_s = f64::max(newest_s, tick.step as f64 * tick.period_ns as f64 * 1e-9);
        });
        newest_s >= FAULT_AT_S || stack.child.try_wait().unwrap().is_some()
    });
    assert!(
        reached && newest_s >= FAULT_AT_S,
        "the run did not reach {FAULT_AT_S} s: {:#?}",
        stack.drain_log()
    );
    drop(clock);
    drop(rt);
    let pid = ready_pid(stack.drain_log(), process)
        .unwrap_or_else(|| panic!("no `{process} ready (pid N)` line: {:#?}", stack.log));
    match fault {
        Fault::Kill => {
            assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
            assert!(
                wait_until(RUN_TIMEOUT, || !pid_alive(pid as u32)),
                "{process} survived SIGKILL"
            );
        }
        Fault::Pause => {
            assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0);
            // The fault itself lasts this long: nothing is waited for here.
            std::thread::sleep(PAUSE);
            assert_eq!(unsafe { libc::kill(pid, libc::SIGCONT) }, 0);
        }
    }
    let status = stack
        .wait_exit(RUN_TIMEOUT)
        .unwrap_or_else(|| panic!("the stack did not end: {:#?}", stack.drain_log()));
    Run {
        success: status.success(),
        code: status.code(),
        log: stack.log.clone(),
        recording,
        fault_at_s: newest_s,
        _dir: Scratch(dir),
    }
}

/// The pid of the newest start of `process`, from the launcher's
/// `[…] PROCESS ready (pid N)` lines.
fn ready_pid(log: &[String], process: &str) -> Option<i32> {
    let needle = format!("{process} ready (pid ");
    log.iter().rev().find_map(|line| {
        let (_, rest) = line.split_once(&needle)?;
        rest.split(')').next()?.parse().ok()
    })
}

/// The recording, read; it must be finished (the recorder stopped cleanly).
fn read(run: &Run) -> echelon::report::Recording {
    let recording = echelon::report::read(&run.recording)
        .unwrap_or_else(|e| panic!("{}: {e:#}", run.recording.display()));
    assert!(
        !recording.truncated,
        "the recording was not finished: {:#?}",
        run.log
    );
    assert!(
        recording.damage.is_none(),
        "damaged: {:?}",
        recording.damage
    );
    recording
}

/// No robot collided over the whole run, fault included.
fn assert_no_collision(run: &Run, report: &echelon::report::Report) {
    for (name, r) in &report.robots {
        assert_eq!(r.collisions, 0, "{name} collided: {:#?}", run.log);
    }
}

/// The same run with no fault, made once per mode: lockstep runs are
/// deterministic, a real-time one is a fair sample of the same stack.
struct Baseline {
    /// Every message as recorded.
    messages: Vec<(String, u64, Vec<u8>)>,
    /// Each follower's formation-error samples.
    formation: BTreeMap<String, Vec<(f64, f64, bool)>>,
}

fn baseline(mode: Mode, manifest: &'static str) -> &'static Baseline {
    static RUNS: [OnceLock<Baseline>; 4] = [const { OnceLock::new() }; 4];
    let index = usize::from(mode == Mode::Realtime) * 2 + usize::from(manifest == DISTRIBUTED);
    RUNS[index].get_or_init(|| {
        let dir = Scratch(scratch_dir(&format!("fault-baseline-{index}")));
        let path = dir.0.join("baseline.mcap");
        let domain = unique_domain("fault-base");
        let mut sets = vec![
            format!("duration_s={RUN_S}"),
            format!("mode={}", mode.name()),
        ];
        if manifest == DISTRIBUTED {
            let (sim_port, leader_port) = free_ports();
            sets.extend(endpoints(sim_port, leader_port));
        }
        let record = path.display().to_string();
        let mut args: Vec<&str> = vec!["--record", &record];
        for set in &sets {
            args.push("--set");
            args.push(set);
        }
        let mut stack = LaunchedStack::launch(&support::repo().join(manifest), &domain, &args);
        let status = stack.wait_exit(RUN_TIMEOUT).expect("the baseline hung");
        assert!(status.success(), "the baseline failed: {:#?}", stack.log);
        Baseline {
            messages: messages(&path),
            formation: echelon::report::formation_series(&echelon::report::read(&path).unwrap()),
        }
    })
}

/// The median of `follower`'s free-space formation error from `from_s` on,
/// and the number of samples.
fn free_error_p50(
    series: &BTreeMap<String, Vec<(f64, f64, bool)>>,
    follower: &str,
    from_s: f64,
) -> (f64, usize) {
    let mut free: Vec<f64> = series[follower]
        .iter()
        .filter(|(t, _, is_free)| *t >= from_s && *is_free)
        .map(|(_, e, _)| *e)
        .collect();
    free.sort_by(f64::total_cmp);
    (
        free.get(free.len() / 2).copied().unwrap_or(f64::INFINITY),
        free.len(),
    )
}

/// After the fault, every robot moves again and the followers are back in
/// formation: from [`RECOVERY_S`] after the fault ended to the end of the
/// run, each robot's speed reaches 0.1 m/s, and each follower's formation
/// error in free space (away from obstacles and bends, where fluctuations
/// are expected) has a median under the report's 0.2 m, or, where the world
/// keeps even an unfaulted run from that, within [`RECOVERED_MARGIN_M`] of
/// the same stretch of a run without the fault.
fn assert_recovered(
    run: &Run,
    recording: &echelon::report::Recording,
    mode: Mode,
    manifest: &'static str,
) {
    let from_s = run.fault_at_s + PAUSE.as_secs_f64() + RECOVERY_S;
    let after = echelon::report::analyse(&recording.window(from_s, f64::INFINITY));
    for (name, r) in &after.robots {
        let v = r.max_abs_v.unwrap_or(0.0);
        assert!(
            v >= 0.1,
            "{name} did not move again after the fault (|v| max {v:.2} m/s from {from_s:.1} s): {:#?}",
            run.log
        );
    }
    let series = echelon::report::formation_series(recording);
    let normal = &baseline(mode, manifest).formation;
    for follower in ["f1", "f2"] {
        let (p50, samples) = free_error_p50(&series, follower, from_s);
        let (unfaulted, _) = free_error_p50(normal, follower, from_s);
        eprintln!(
            "{follower}: free-space formation error p50 from {from_s:.1} s: {p50:.3} m ({samples} samples); without the fault {unfaulted:.3} m"
        );
        assert!(
            samples >= MIN_FREE_SAMPLES,
            "{follower}: only {samples} free-space samples from {from_s:.1} s"
        );
        let bound = echelon::report::CONVERGED_M.max(unfaulted + RECOVERED_MARGIN_M);
        assert!(
            p50 < bound,
            "{follower} is not back in formation {RECOVERY_S} s after the fault: free-space error p50 {p50:.3} m from {from_s:.1} s (bound {bound:.3} m): {:#?}",
            run.log
        );
    }
}

/// The fault of an algorithm process or a bridge: restarted (or resumed),
/// the run finishes, nobody collides, and the formation recovers.
fn survives(process: &str, fault: Fault, mode: Mode) {
    let _alone = (mode == Mode::Realtime).then(machine::alone);
    let run = run(process, fault, mode);
    assert!(run.success, "the stack failed: {:#?}", run.log);
    if fault == Fault::Kill {
        let starts = run
            .log
            .iter()
            .filter(|l| l.contains(&format!("{process} ready (pid ")))
            .count();
        assert!(starts >= 2, "{process} was not restarted: {:#?}", run.log);
    }
    let recording = read(&run);
    let report = echelon::report::analyse(&recording);
    assert!(
        (report.duration_s - RUN_S).abs() < 0.5,
        "ran {} s of {RUN_S}",
        report.duration_s
    );
    assert_no_collision(&run, &report);
    assert_recovered(&run, &recording, mode, manifest_of(process));
}

/// The simulator killed: the stack ends, exit code 1, the recording finished
/// and ending where the simulator died.
fn simulator_killed(mode: Mode) {
    let _alone = (mode == Mode::Realtime).then(machine::alone);
    let run = run("sim", Fault::Kill, mode);
    assert_eq!(run.code, Some(1), "{:#?}", run.log);
    let recording = read(&run);
    let report = echelon::report::analyse(&recording);
    assert!(
        report.duration_s >= FAULT_AT_S - 1.0 && report.duration_s <= run.fault_at_s + 3.0,
        "the recording holds {} s; the simulator died at {:.1} s",
        report.duration_s,
        run.fault_at_s
    );
    assert_no_collision(&run, &report);
}

#[test]
fn lockstep_simulator_killed_ends_the_stack_with_a_finished_recording() {
    simulator_killed(Mode::Lockstep);
}

#[test]
fn realtime_simulator_killed_ends_the_stack_with_a_finished_recording() {
    simulator_killed(Mode::Realtime);
}

#[test]
fn lockstep_simulator_paused_changes_nothing_in_the_recording() {
    let paused = run("sim", Fault::Pause, Mode::Lockstep);
    assert!(paused.success, "{:#?}", paused.log);
    let blamed: Vec<&String> = paused
        .log
        .iter()
        .filter(|l| l.contains("no command from"))
        .collect();
    assert!(blamed.is_empty(), "a paused simulator blamed: {blamed:#?}");
    // The same run, never paused.
    let (a, b) = (
        messages(&paused.recording),
        &baseline(Mode::Lockstep, FLEXIBLE).messages,
    );
    assert_eq!(a.len(), b.len(), "message counts differ");
    if let Some(i) = (0..a.len()).find(|&i| a[i] != b[i]) {
        panic!(
            "message {i} differs: {} at {} ns (paused) vs {} at {} ns (baseline)",
            a[i].0, a[i].1, b[i].0, b[i].1
        );
    }
}

/// Every stretch of `recording` between two ground truths that lost
/// something and that the report names neither as a gap (between segments)
/// nor as lost (the recorder could not keep up): what was lost unsaid. A loss is
/// a jump in the simulator's sequence numbers (a message published and not
/// recorded); in lockstep also a step missing (every step has its truth). In
/// real time a simulator that did not run in time (a loaded machine) skips
/// its steps, publishing nothing for them and logging it: a hole in time
/// with consecutive sequence numbers lost nothing.
fn unnamed_holes(recording: &echelon::report::Recording, mode: Mode) -> Vec<(u64, u64)> {
    let step_ns = 33_300_000u64;
    let t0 = recording.truths.first().map_or(0, |t| t.header.stamp_ns);
    let ns = |s: f64| t0 + (s * 1e9).round() as u64;
    let lost: Vec<(u64, u64)> = echelon::report::analyse(recording)
        .lost
        .iter()
        .map(|l| (ns(l.from_s), ns(l.to_s)))
        .collect();
    recording
        .truths
        .windows(2)
        .filter(|w| {
            w[1].header.seq != w[0].header.seq + 1
                || (mode == Mode::Lockstep
                    && w[1].header.stamp_ns - w[0].header.stamp_ns > step_ns * 3 / 2)
        })
        .map(|w| (w[0].header.stamp_ns, w[1].header.stamp_ns))
        .filter(|(a, b)| {
            !recording
                .gaps_ns
                .iter()
                .any(|(from, to)| from <= a && to >= b)
                && !lost
                    .iter()
                    .any(|(from, to)| from.abs_diff(*a) <= 1 && to.abs_diff(*b) <= 1)
        })
        .collect()
}

/// The gaps the report names that are not exactly a stretch between two
/// consecutive ground truths of the recording (a gap that overstates or
/// misplaces what is missing).
fn inexact_gaps(recording: &echelon::report::Recording) -> Vec<(u64, u64)> {
    recording
        .gaps_ns
        .iter()
        .copied()
        .filter(|&(from, to)| {
            !recording
                .truths
                .windows(2)
                .any(|w| (w[0].header.stamp_ns, w[1].header.stamp_ns) == (from, to))
        })
        .collect()
}

/// The recorder killed: restarted, it records on in the run's next segment;
/// the report names the gap between the segments, and nothing else of the
/// run is missing, from its first step to its last.
fn recorder_killed(mode: Mode) {
    let _alone = (mode == Mode::Realtime).then(machine::alone);
    let run = run("recorder", Fault::Kill, mode);
    assert!(run.success, "the stack failed: {:#?}", run.log);
    let recording = read(&run);
    assert!(
        recording.segments.len() >= 2,
        "the restarted recorder wrote no second segment: {:#?}",
        run.log
    );
    assert!(
        !recording.gaps_ns.is_empty() && recording.gaps_ns.len() < recording.segments.len(),
        "gaps {:?} for {} segments",
        recording.gaps_ns,
        recording.segments.len()
    );
    let holes = unnamed_holes(&recording, mode);
    assert!(
        holes.is_empty(),
        "lost and not named: {holes:?} (gaps {:?})",
        recording.gaps_ns
    );
    let inexact = inexact_gaps(&recording);
    assert!(
        inexact.is_empty(),
        "gaps not between two truths: {inexact:?}"
    );
    let report = echelon::report::analyse(&recording);
    assert!(
        (report.duration_s - RUN_S).abs() < 0.5,
        "the run's recording holds {} s of {RUN_S}",
        report.duration_s
    );
    assert_no_collision(&run, &report);
}

#[test]
fn lockstep_recorder_killed_records_on_in_a_named_next_segment() {
    recorder_killed(Mode::Lockstep);
}

#[test]
fn realtime_recorder_killed_records_on_in_a_named_next_segment() {
    recorder_killed(Mode::Realtime);
}

/// The recorder paused in lockstep: the simulator waits for it, so nothing
/// is lost, and the recording is the unpaused run's, byte for byte.
#[test]
fn lockstep_recorder_paused_loses_nothing() {
    let run = run("recorder", Fault::Pause, Mode::Lockstep);
    assert!(run.success, "the stack failed: {:#?}", run.log);
    let recording = read(&run);
    assert!(recording.gaps_ns.is_empty(), "gaps {:?}", recording.gaps_ns);
    let (a, b) = (
        messages(&run.recording),
        &baseline(Mode::Lockstep, FLEXIBLE).messages,
    );
    assert_eq!(a.len(), b.len(), "message counts differ");
    assert!(
        a == *b,
        "the paused recorder's recording differs from the unpaused run's"
    );
}

/// The recorder paused in real time: the stack does not wait for it; what
/// its queues could not hold is lost, and must be named.
#[test]
fn realtime_recorder_paused_loses_nothing_unnamed() {
    let _alone = machine::alone();
    let run = run("recorder", Fault::Pause, Mode::Realtime);
    assert!(run.success, "the stack failed: {:#?}", run.log);
    let recording = read(&run);
    let holes = unnamed_holes(&recording, Mode::Realtime);
    assert!(
        holes.is_empty(),
        "lost and not named: {holes:?}: {:#?}",
        run.log
    );
    assert_no_collision(&run, &echelon::report::analyse(&recording));
}

#[test]
fn realtime_simulator_paused_every_robot_moves_again() {
    survives("sim", Fault::Pause, Mode::Realtime);
}

/// One test per faulted process, fault and mode.
macro_rules! survival {
    ($($(#[$attr:meta])* $name:ident: $process:literal, $fault:ident, $mode:ident;)*) => {
        $(
            #[test]
            $(#[$attr])*
            fn $name() {
                survives($process, Fault::$fault, Mode::$mode);
            }
        )*
    };
}

survival! {
    lockstep_estimator_killed_is_restarted_and_recovers: "f1-estimator", Kill, Lockstep;
    lockstep_estimator_paused_recovers: "f1-estimator", Pause, Lockstep;
    realtime_estimator_killed_is_restarted_and_recovers: "f1-estimator", Kill, Realtime;
    realtime_estimator_paused_recovers: "f1-estimator", Pause, Realtime;
    lockstep_reconstructor_killed_is_restarted_and_recovers: "f1-reconstructor", Kill, Lockstep;
    lockstep_reconstructor_paused_recovers: "f1-reconstructor", Pause, Lockstep;
    realtime_reconstructor_killed_is_restarted_and_recovers: "f1-reconstructor", Kill, Realtime;
    realtime_reconstructor_paused_recovers: "f1-reconstructor", Pause, Realtime;
    lockstep_reference_killed_is_restarted_and_recovers: "f1-reference", Kill, Lockstep;
    lockstep_reference_paused_recovers: "f1-reference", Pause, Lockstep;
    realtime_reference_killed_is_restarted_and_recovers: "f1-reference", Kill, Realtime;
    realtime_reference_paused_recovers: "f1-reference", Pause, Realtime;
    lockstep_follower_controller_killed_is_restarted_and_recovers: "f1-controller", Kill, Lockstep;
    lockstep_follower_controller_paused_recovers: "f1-controller", Pause, Lockstep;
    realtime_follower_controller_killed_is_restarted_and_recovers: "f1-controller", Kill, Realtime;
    realtime_follower_controller_paused_recovers: "f1-controller", Pause, Realtime;
    lockstep_leader_controller_killed_is_restarted_and_recovers: "leader-controller", Kill, Lockstep;
    lockstep_leader_controller_paused_recovers: "leader-controller", Pause, Lockstep;
    realtime_leader_controller_killed_is_restarted_and_recovers: "leader-controller", Kill, Realtime;
    realtime_leader_controller_paused_recovers: "leader-controller", Pause, Realtime;
    lockstep_bridge_killed_is_restarted_and_recovers: "f1-bridge", Kill, Lockstep;
    lockstep_bridge_paused_recovers: "f1-bridge", Pause, Lockstep;
    realtime_bridge_killed_is_restarted_and_recovers: "f1-bridge", Kill, Realtime;
    realtime_bridge_paused_recovers: "f1-bridge", Pause, Realtime;
}
