//! Issue 18, "faults the stack must survive": a process of the stack that
//! stalls (SIGSTOP, as a CPU hiccup or a USB reset stalls one on a robot) and
//! resumes (SIGCONT). Real time: Table 5.1 recovers, judged on the recording;
//! lockstep: a paused simulator changes nothing in the recording.

use std::path::{Path, PathBuf};
use std::time::Duration;

use echelon::report::{Recording, Slot};
use interfaces::msg::Tick;
use interfaces::runtime::{Domain, Subscription, monotonic_ns};
use interfaces::topic::names;

use crate::support::{self, LaunchedStack, machine, test_runtime, unique_domain, wait_until};

/// A failure bound only.
const TIMEOUT: Duration = Duration::from_secs(180);
/// How long a process is stopped: the 2 s.
const STALL: Duration = Duration::from_secs(2);
/// When (stack time) the process is stopped: both followers have converged
/// (in lockstep f2 does at 13.8 s, in real time about as late).
const STALL_AT_S: f64 = 20.0;
/// The recovery the issue requires: the formation error back under
/// [`RECOVERED_M`] within [`RECOVERY_S`] of the resume.
const RECOVERY_S: f64 = 10.0;
const RECOVERED_M: f64 = 0.2;
/// Long enough to see the recovery window whole, and 2 s more.
const DURATION_S: f64 = STALL_AT_S + 2.0 + RECOVERY_S + 2.0;
/// Table 5.1's slots (launch/blocks/chapter5.toml).
const SLOTS: [(&str, Slot); 2] = [
    (
        "f1",
        Slot {
            along_m: 1.5,
            left_m: 0.5,
        },
    ),
    (
        "f2",
        Slot {
            along_m: 3.0,
            left_m: -0.5,
        },
    ),
];
/// An estimate farther than this from the truth after a stall is stale (the
/// estimator's error in formation is about 0.01 m; Table 5.1's RMSE bound is
/// 0.1 m).
const STALE_ESTIMATE_M: f64 = 0.3;
/// A follower "moves" when it is commanded faster than this.
const MOVING_MPS: f64 = 0.05;

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("echelon-stall-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The pid of `process` once the launcher logs it ready (None: the stack
/// ended first).
fn pid_of(stack: &mut LaunchedStack, process: &str) -> Option<i32> {
    let needle = format!("{process} ready (pid ");
    let mut pid = None;
    wait_until(TIMEOUT, || {
        pid = stack.drain_log().iter().find_map(|line| {
            let (_, rest) = line.split_once(&needle)?;
            rest.split(')').next()?.parse::<i32>().ok()
        });
        pid.is_some() || stack.child.try_wait().unwrap().is_some()
    });
    pid
}

/// The newest stack time (s since step 0) on `sim/clock`, if a tick came.
fn stack_time_s(clock: &Subscription<Tick>, newest: &mut Option<f64>) -> Option<f64> {
    clock
        .for_each(|t| *newest = Some(t.step as f64 * t.period_ns as f64 * 1e-9))
        .unwrap();
    *newest
}

/// What a stalled real-time run left: its recording and, on the stack's clock
/// (CLOCK_MONOTONIC, the real-time stamps' clock), when the stall began and
/// ended.
struct Stalled {
    recording: Recording,
    /// Every follower's `{r}/leader_track` as (stamp, poses), in order.
    tracks: Vec<(String, u64, usize)>,
    stopped_ns: u64,
    resumed_ns: u64,
    log: Vec<String>,
}

/// Launches Table 5.1 recorded to `path`, with `--set` overrides `sets`.
fn launch_table_5_1(path: &Path, domain: &Domain, sets: &[&str]) -> LaunchedStack {
    let manifest = support::repo().join("launch/sim/flexible.toml");
    let mut args = vec!["--record", path.to_str().unwrap()];
    for set in sets {
        args.extend(["--set", set]);
    }
    LaunchedStack::launch(&manifest, domain, &args)
}

/// Waits until the stack's clock (`sim/clock`, read by a probe of our own)
/// passes `t_s`, or the stack ends; false if it never did.
fn wait_for_stack_time(stack: &mut LaunchedStack, domain: &Domain, t_s: f64) -> bool {
    let rt = test_runtime(domain, "stall-probe");
    let clock = rt.subscribe(&names::CLOCK.name()).unwrap();
    let mut newest = None;
    wait_until(TIMEOUT, || {
        stack_time_s(&clock, &mut newest).is_some_and(|t| t >= t_s)
            || stack.child.try_wait().unwrap().is_some()
    }) && newest.is_some_and(|t| t >= t_s)
}

/// Runs Table 5.1 in real time, recorded, and stops `process` for [`STALL`]
/// once the stack's clock passes [`STALL_AT_S`].
fn realtime_stall(process: &str, tag: &str) -> Stalled {
    // Timing is what is asserted: no other stack of the suite runs beside it.
    let _alone = machine::alone();
    let dir = scratch(tag);
    let path = dir.join("run.mcap");
    let domain = unique_domain(tag);
    let duration = format!("duration_s={DURATION_S}");
    let mut stack = launch_table_5_1(&path, &domain, &["mode=realtime", &duration]);
    let pid = pid_of(&mut stack, process).expect("the stack ended before the process was ready");
    assert!(
        wait_for_stack_time(&mut stack, &domain, STALL_AT_S),
        "the stack's clock never reached {STALL_AT_S} s: {:#?}",
        stack.drain_log()
    );
    let stopped_ns = monotonic_ns();
    assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0);
    // The stall is the disturbance, not a wait for anything.
    std::thread::sleep(STALL);
    let resumed_ns = monotonic_ns();
    assert_eq!(unsafe { libc::kill(pid, libc::SIGCONT) }, 0);
    let status = stack.wait_exit(TIMEOUT).expect("the stalled run hung");
    assert!(status.success(), "{status:?}: {:#?}", stack.log);
    let recording = echelon::report::read(&path).unwrap();
    assert!(!recording.truncated, "the recording was not finished");
    let tracks = leader_tracks(&path);
    let _ = std::fs::remove_dir_all(&dir);
    Stalled {
        recording,
        tracks,
        stopped_ns,
        resumed_ns,
        log: stack.log.clone(),
    }
}

/// The `{r}/leader_track` messages of a recording: (robot, stamp, poses).
fn leader_tracks(path: &Path) -> Vec<(String, u64, usize)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map_while(Result::ok)
        .filter_map(|m| {
            let track = recorder::decode::<interfaces::msg::LeaderTrack>(&m)?;
            let robot = m.channel.topic.strip_suffix("/leader_track")?.to_owned();
            Some((robot, track.header.stamp_ns, track.len()))
        })
        .collect()
}

/// The recording's time (s after its first truth) of a monotonic stamp.
fn rec_time_s(rec: &Recording, stamp_ns: u64) -> f64 {
    let t0 = rec.truths.first().map_or(0, |t| t.header.stamp_ns);
    (stamp_ns as f64 - t0 as f64) * 1e-9
}

/// Follower `name`'s formation error samples (time s, error m), against its
/// slot on the leader's true path (docs/algorithms.md §6, as `echelon report` does).
fn formation_error(rec: &Recording, name: &str, slot: Slot) -> Vec<(f64, f64)> {
    let manifest = rec.manifest.as_ref().expect("no manifest in the recording");
    let index = |n: &str| manifest.robots.keys().position(|k| k == n).unwrap();
    let t0 = rec.truths.first().map_or(0, |t| t.header.stamp_ns);
    let time = |stamp: u64| stamp.saturating_sub(t0) as f64 * 1e-9;
    echelon::report::formation_samples(rec, None, index(name), index("leader"), slot, &time)
        .into_iter()
        .map(|(t, e, _)| (t, e))
        .collect()
}

/// Follower `name`'s leader track was kept across the stall: no track
/// stamped after the stall began holds fewer poses than the last one before
/// it (the window only shrinks when it is cleared, and a cleared track must be
/// rebuilt over p_f of the leader's path, seconds in which the follower stands).
fn assert_track_kept(run: &Stalled, name: &str) {
    let of = |f: &dyn Fn(u64) -> bool| {
        run.tracks
            .iter()
            .filter(|(r, s, _)| r == name && f(*s))
            .map(|t| t.2)
            .collect::<Vec<_>>()
    };
    let before = of(&|s| s < run.stopped_ns).last().copied();
    let after = of(&|s| s >= run.stopped_ns).into_iter().min();
    let (Some(before), Some(after)) = (before, after) else {
        panic!("{name}: no leader track before or after the stall ({before:?}, {after:?})");
    };
    assert!(
        after >= before && before > 10,
        "{name}'s leader track went from {before} poses before the stall to {after} after it: cleared"
    );
}

/// What every stalled real-time run must show: no collision; each follower
/// was in formation before the stall, moves again after it, and is back
/// under [`RECOVERED_M`] within [`RECOVERY_S`] of the resume.
fn assert_recovers(run: &Stalled) {
    let rec = &run.recording;
    let report = echelon::report::analyse(rec);
    for (name, r) in &report.robots {
        assert_eq!(r.collisions, 0, "{name} collided: {:#?}", run.log);
    }
    let (stopped, resumed) = (
        rec_time_s(rec, run.stopped_ns),
        rec_time_s(rec, run.resumed_ns),
    );
    for (name, slot) in SLOTS {
        let errors = formation_error(rec, name, slot);
        let before = errors
            .iter()
            .filter(|(t, _)| *t > stopped - 2.0 && *t < stopped)
            .map(|e| e.1)
            .fold(f64::NAN, f64::min);
        assert!(
            before < RECOVERED_M,
            "{name} was not in formation before the stall (best {before:.3} m): the test proves nothing"
        );
        let moving_again = rec.commands[name]
            .iter()
            .any(|c| c.header.stamp_ns > run.resumed_ns && c.v_mps.abs() > MOVING_MPS);
        assert!(
            moving_again,
            "{name} never moved again after the stall: {:#?}",
            run.log
        );
        let after: Vec<&(f64, f64)> = errors
            .iter()
            .filter(|(t, _)| *t > resumed && *t <= resumed + RECOVERY_S)
            .collect();
        let best = after.iter().map(|e| e.1).fold(f64::NAN, f64::min);
        let worst = after.iter().map(|e| e.1).fold(f64::NAN, f64::max);
        let back = after
            .iter()
            .find(|e| e.1 < RECOVERED_M)
            .map(|e| e.0 - resumed);
        let moving = rec.commands[name]
            .iter()
            .find(|c| c.header.stamp_ns > run.resumed_ns && c.v_mps.abs() > MOVING_MPS)
            .map(|c| rec_time_s(rec, c.header.stamp_ns) - resumed);
        // The numbers, for the record (shown with --nocapture).
        println!(
            "{name}: before the stall {before:.3} m; after the resume moving at +{moving:.2?} s, \
             worst {worst:.3} m, under {RECOVERED_M} m at +{back:.2?} s"
        );
        assert!(
            best < RECOVERED_M,
            "{name}: formation error not back under {RECOVERED_M} m within {RECOVERY_S} s of the resume \
             (best {best:.3} m over {} samples; stall {stopped:.2}–{resumed:.2} s): {:#?}",
            after.len(),
            run.log
        );
    }
}

/// Issue 18 item 4: a real-time simulator stopped for 2 s resumes on the
/// wall clock (it skips the steps it missed, it does not replay them late),
/// and the followers move again and recover their slots.
#[test]
fn a_stalled_realtime_simulator_keeps_to_the_wall_clock_and_the_formation_recovers() {
    let run = realtime_stall("sim", "stallsim");
    let rec = &run.recording;
    let step_ns = 33_300_000;
    // Nothing stamped inside the stall: a simulator that ran behind the wall
    // clock would fill it with steps published after the resume.
    let inside: Vec<f64> = rec
        .truths
        .iter()
        .map(|t| t.header.stamp_ns)
        .filter(|&s| s > run.stopped_ns + 3 * step_ns && s + 3 * step_ns < run.resumed_ns)
        .map(|s| rec_time_s(rec, s))
        .collect();
    assert!(
        inside.is_empty(),
        "{} steps stamped inside the stall ({:?} …): the simulator's clock fell behind the wall clock",
        inside.len(),
        inside.first()
    );
    let last = rec.truths.last().unwrap().header.stamp_ns;
    assert!(
        last > run.resumed_ns,
        "no step after the resume was recorded"
    );
    for (name, _) in SLOTS {
        assert_track_kept(&run, name);
    }
    assert_recovers(&run);
}

/// Issue 18 item 4: f1's reconstructor stopped for 2 s keeps f1's leader
/// track across the stall (the follower's motion over it is known from its
/// odometry), and f1 recovers its slot (before: track cleared, 2.19 m off).
#[test]
fn a_stalled_reconstructor_keeps_the_track_and_its_follower_recovers() {
    let run = realtime_stall("f1-reconstructor", "stallrec");
    assert_track_kept(&run, "f1");
    assert_recovers(&run);
}

/// The lockstep run is paused from this stack time on: the followers drive
/// by then (their track is p_f long).
const PAUSE_FROM_S: f64 = 8.0;

/// What disturbs a lockstep run: called with the stack, the simulator's pid
/// and the stack's domain once the simulator is ready.
type Disturbance<'a> = &'a dyn Fn(&mut LaunchedStack, i32, &Domain);

/// The lockstep run these tests pause, recorded to `path`.
fn lockstep_run(path: &Path, tag: &str, pause: Option<Disturbance<'_>>) -> Vec<String> {
    let domain = unique_domain(tag);
    let mut stack = launch_table_5_1(path, &domain, &["duration_s=30.0"]);
    if let Some(pause) = pause {
        let pid =
            pid_of(&mut stack, "sim").expect("the stack ended before the simulator was ready");
        pause(&mut stack, pid, &domain);
    }
    let status = stack.wait_exit(TIMEOUT).expect("the lockstep run hung");
    assert!(status.success(), "{status:?}: {:#?}", stack.log);
    stack.log.clone()
}

/// Issue 18 item 6: the lockstep simulator stopped for longer than its
/// command deadline (1 s), several times while it waits for the commands of a
/// step, blames no controller and records the same bytes as an undisturbed
/// run: its deadline counts only the time it was running.
#[test]
fn a_paused_lockstep_simulator_records_the_same_bytes() {
    let dir = scratch("lockpause");
    let path = dir.join("run.mcap");
    lockstep_run(&path, "lockcalm", None);
    let calm = std::fs::read(&path).unwrap();
    std::fs::rename(&path, dir.join("calm.mcap")).unwrap();

    let pauses = std::sync::atomic::AtomicU32::new(0);
    let pause = |stack: &mut LaunchedStack, pid: i32, domain: &Domain| {
        // Once the followers drive (before, they are told to stand, and a
        // robot stopped for a missed command would stand all the same),
        // pause the simulator, which spends most of a step waiting for the
        // commands.
        assert!(
            wait_for_stack_time(stack, domain, PAUSE_FROM_S),
            "the lockstep run never reached {PAUSE_FROM_S} s"
        );
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        for _ in 0..4 {
            if stack.child.try_wait().unwrap().is_some() {
                break;
            }
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            // Running for 0–50 ms between pauses, so that pauses fall at
            // different points of a step. A disturbance, not a wait.
            std::thread::sleep(Duration::from_micros(x % 50_000));
            if unsafe { libc::kill(pid, libc::SIGSTOP) } != 0 {
                break;
            }
            std::thread::sleep(Duration::from_millis(1500));
            unsafe { libc::kill(pid, libc::SIGCONT) };
            pauses.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
    };
    let log = lockstep_run(&path, "lockpause", Some(&pause));
    let paused = std::fs::read(&path).unwrap();
    let pauses = pauses.load(std::sync::atomic::Ordering::Relaxed);
    assert!(pauses >= 2, "only {pauses} pauses: the run ended first");
    assert!(calm.len() > 1_000_000, "suspiciously small recording");
    // What went differently if the files differ: the simulator's misses.
    let blamed: Vec<&String> = log
        .iter()
        .filter(|l| l.contains("no command from"))
        .collect();
    assert!(
        calm == paused,
        "a run whose simulator was paused {pauses} times recorded other bytes than an \
         undisturbed one; its simulator's misses: {blamed:#?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// f1's estimator error (m) against the truth, per valid estimate stamped
/// after `from_ns`: (time s, error).
fn estimator_errors(rec: &Recording, from_ns: u64) -> Vec<(f64, f64)> {
    let manifest = rec.manifest.as_ref().expect("no manifest in the recording");
    let index = |n: &str| manifest.robots.keys().position(|k| k == n).unwrap();
    let (f, l) = (index("f1"), index("leader"));
    let truth_at: std::collections::BTreeMap<u64, &interfaces::msg::GroundTruth> =
        rec.truths.iter().map(|t| (t.header.stamp_ns, t)).collect();
    rec.estimates["f1"]
        .iter()
        .filter(|e| e.is_valid() && e.header.stamp_ns > from_ns)
        .filter_map(|e| {
            let truth = truth_at.get(&e.header.stamp_ns)?;
            let rel = truth.robot(f)?.pose.between(&truth.robot(l)?.pose);
            let error = (e.pose.x - rel.x).hypot(e.pose.y - rel.y);
            Some((rec_time_s(rec, e.header.stamp_ns), error))
        })
        .collect()
}

/// Issue 18 item 4: f1's estimator stopped for 2 s lost the ticks of the
/// stall, so nothing predicted the leader over them; its cloud was 0.6 m off
/// when it resumed and took 7 s to be fused back. It starts over from the
/// next detection instead: no estimate it publishes after the stall is stale.
#[test]
fn a_stalled_estimator_starts_over_from_a_detection_and_its_follower_recovers() {
    let run = realtime_stall("f1-estimator", "stallest");
    let errors = estimator_errors(&run.recording, run.stopped_ns);
    let worst = errors.iter().map(|e| e.1).fold(0.0, f64::max);
    println!(
        "f1's estimator after the stall: {} valid estimates, worst error {worst:.3} m",
        errors.len()
    );
    assert!(errors.len() > 100, "f1's estimator did not come back");
    assert!(
        worst < STALE_ESTIMATE_M,
        "f1's estimator published an estimate {worst:.3} m off after the stall"
    );
    for (name, _) in SLOTS {
        assert_track_kept(&run, name);
    }
    assert_recovers(&run);
}

/// A process stopped and continued while it waits for a message carries on:
/// on the continue the kernel fails a socket wait that has a timeout with
/// EINTR (signal(7)), even without a handler, and that is no error (the
/// lockstep simulator, stopped in its wait for the recorder, died of it).
/// `echelon echo` spends its life in that wait. A termination signal still
/// ends it.
#[test]
fn a_process_stopped_and_continued_in_a_wait_carries_on() {
    let domain = unique_domain("stopwait");
    let rt = test_runtime(&domain, "stopwait-driver");
    let mut ticks = rt.publish(&names::CLOCK.name()).unwrap();
    let probe = rt.subscribe(&names::CLOCK.name()).unwrap();
    let mut echo = std::process::Command::new(support::echelon())
        .args(["echo", "sim/clock", "--json", "--domain", domain.name()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, lines) = std::sync::mpsc::channel::<String>();
    let stdout = echo.stdout.take().unwrap();
    std::thread::spawn(move || {
        use std::io::BufRead;
        for line in std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
        {
            let _ = tx.send(line);
        }
    });
    assert!(
        wait_until(TIMEOUT, || probe.port_counts().1 >= 2),
        "echo never subscribed"
    );
    let pid = echo.id() as i32;
    for _ in 0..5 {
        assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0);
        // The stop and the run between are the disturbance, not waits.
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(unsafe { libc::kill(pid, libc::SIGCONT) }, 0);
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut step = 0;
    let printed = wait_until(TIMEOUT, || {
        step += 1;
        let tick = Tick {
            header: interfaces::msg::Header::new(step),
            step,
            period_ns: 1,
        };
        ticks.publish(&tick).unwrap();
        lines.try_iter().next().is_some() || echo.try_wait().unwrap().is_some()
    });
    let alive = echo.try_wait().unwrap().is_none();
    let mut stderr = String::new();
    if !alive {
        use std::io::Read;
        let _ = echo.stderr.take().unwrap().read_to_string(&mut stderr);
    }
    assert!(
        alive && printed,
        "echo did not carry on after a stop and a continue: {stderr}"
    );
    assert_eq!(unsafe { libc::kill(pid, libc::SIGINT) }, 0);
    assert!(
        wait_until(TIMEOUT, || echo.try_wait().unwrap().is_some()),
        "echo did not end on SIGINT"
    );
}
