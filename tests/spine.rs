//! The spine, proven on the demo nodes: supervision (restart after SIGKILL,
//! SIGKILL after an ignored SIGINT), isolation of stacks, refusal of bad
//! manifests, and an allocation-free steady-state loop.

use std::process::Command;
use std::time::Duration;

use demo::{RelayParams, Stamp};
use interfaces::runtime::{Domain, Runtime};
use interfaces::topic::TopicName;

use crate::support::{self, LaunchedStack, pid_alive, unique_domain, wait_until};

const TIMEOUT: Duration = Duration::from_secs(20);

/// ticker → relay_a → relay_b, every process restarted on failure.
fn chain_manifest(name: &str, label: u32, extra: &str) -> std::path::PathBuf {
    support::write_manifest(
        name,
        &format!(
            r#"
name = "{name}"
[process.ticker]
kind = "ticker"
restart = {{ policy = "on-failure", max_restarts = 5, backoff_ms = 50 }}
[process.ticker.params]
rate_hz = 100.0
output = "demo/ticks"
label = {label}
{extra}
[process.relay_a]
kind = "relay"
after = ["ticker"]
restart = {{ policy = "on-failure", max_restarts = 5, backoff_ms = 50 }}
params = {{ input = "demo/ticks", output = "demo/hop1" }}

[process.relay_b]
kind = "relay"
after = ["relay_a"]
restart = {{ policy = "on-failure", max_restarts = 5, backoff_ms = 50 }}
params = {{ input = "demo/hop1", output = "demo/out" }}
"#
        ),
    )
}

/// Waits for a stamp on `topic` that satisfies `pred`; returns it.
fn wait_for_stamp(
    rt: &Runtime,
    sub: &interfaces::runtime::Subscription<Stamp>,
    mut pred: impl FnMut(&Stamp) -> bool,
) -> Option<Stamp> {
    let _ = rt;
    let mut found = None;
    wait_until(TIMEOUT, || {
        let _ = sub.wait_for_wakeup(Duration::from_millis(50));
        sub.for_each(|s| {
            if found.is_none() && pred(s) {
                found = Some(*s);
            }
        })
        .unwrap();
        found.is_some()
    });
    found
}

fn sigkill(pid: u32) {
    assert!(pid > 0);
    unsafe { libc::kill(pid as i32, libc::SIGKILL) };
}

#[test]
fn a_child_killed_with_sigkill_is_restarted_and_data_flows_again() {
    let domain = unique_domain("restart");
    let manifest = chain_manifest("restart", 7, "");
    let _stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let rt = support::test_runtime(&domain, "probe");
    let out = rt.subscribe(&TopicName::<Stamp>::new("demo/out")).unwrap();

    let first = wait_for_stamp(&rt, &out, |s| s.hops == 2).expect("no stamp through the chain");
    let [ticker, relay_a, relay_b, ..] = first.path_pids;
    assert!(pid_alive(ticker) && pid_alive(relay_a) && pid_alive(relay_b));

    // Kill the middle of the chain: a new relay_a must carry stamps again, and
    // the rest of the stack must not have been touched.
    sigkill(relay_a);
    let after_relay = wait_for_stamp(&rt, &out, |s| s.path_pids[1] != relay_a)
        .expect("relay_a was not restarted, or data did not flow again");
    assert_eq!(
        after_relay.path_pids[0], ticker,
        "the ticker was restarted too"
    );
    assert_eq!(
        after_relay.path_pids[2], relay_b,
        "relay_b was restarted too"
    );
    assert!(!pid_alive(relay_a));

    // Kill the source, a publisher: its stale port must not stop its restart.
    sigkill(ticker);
    let after_ticker = wait_for_stamp(&rt, &out, |s| s.path_pids[0] != ticker)
        .expect("the ticker was not restarted, or data did not flow again");
    assert_eq!(after_ticker.label, 7);
    assert_eq!(after_ticker.path_pids[2], relay_b);
}

#[test]
fn a_child_that_ignores_sigint_is_killed_after_the_grace_period() {
    let domain = unique_domain("stubborn");
    let manifest = chain_manifest("stubborn", 1, "ignore_sigint = true");
    let mut stack = LaunchedStack::launch(&manifest, &domain, &["--grace-ms", "200"]);
    let rt = support::test_runtime(&domain, "probe");
    let out = rt.subscribe(&TopicName::<Stamp>::new("demo/out")).unwrap();
    let first = wait_for_stamp(&rt, &out, |s| s.hops == 2).expect("stack did not come up");
    let ticker = first.path_pids[0];
    drop(out);
    drop(rt);

    stack.interrupt();
    let status = stack
        .wait_exit(TIMEOUT)
        .expect("the launcher hung on a child that ignores SIGINT");
    assert!(status.success(), "launcher failed: {:?}", stack.log);
    assert!(
        !pid_alive(ticker),
        "the stubborn ticker survived the launcher"
    );
    assert!(
        stack
            .log
            .iter()
            .any(|l| l.contains("ticker ignored SIGINT")),
        "no escalation was logged: {:?}",
        stack.log
    );
}

#[test]
fn two_stacks_launched_at_once_never_see_each_other() {
    // No --domain: each launch must pick a fresh one by itself.
    let manifest = chain_manifest("twins", 0, "");
    let launch = |label: u32| {
        let mut command = Command::new(support::echelon());
        command
            .arg("launch")
            .arg(&manifest)
            .arg("--set")
            .arg(format!("process.ticker.params.label={label}"));
        LaunchedStack::spawn(command)
    };
    let mut stacks = [launch(1), launch(2)];
    let mut domains = Vec::new();
    for stack in &mut stacks {
        let mut domain = None;
        assert!(wait_until(TIMEOUT, || {
            domain = stack
                .drain_log()
                .iter()
                .find_map(|l| l.split("in domain ").nth(1).map(str::to_owned));
            domain.is_some()
        }));
        domains.push(Domain::new(domain.unwrap().trim()).unwrap());
    }
    assert_ne!(domains[0], domains[1]);

    for (i, domain) in domains.iter().enumerate() {
        let rt = support::test_runtime(domain, "probe");
        let out = rt.subscribe(&TopicName::<Stamp>::new("demo/out")).unwrap();
        let mut labels = std::collections::BTreeSet::new();
        let mut seen = 0;
        wait_until(TIMEOUT, || {
            let _ = out.wait_for_wakeup(Duration::from_millis(50));
            seen += out
                .for_each(|s| {
                    labels.insert(s.label);
                })
                .unwrap();
            seen >= 20
        });
        assert!(seen >= 20, "stack {i} delivered only {seen} stamps");
        assert_eq!(labels.into_iter().collect::<Vec<_>>(), vec![i as u32 + 1]);
    }
}

#[test]
fn the_demo_manifest_runs_to_the_end_of_its_duration_and_exits_zero() {
    let domain = unique_domain("demo");
    let manifest = support::repo().join("launch/demo.toml");
    let mut stack = LaunchedStack::launch(&manifest, &domain, &["--set", "duration_s=1.0"]);
    let rt = support::test_runtime(&domain, "probe");
    let out = rt.subscribe(&TopicName::<Stamp>::new("demo/out")).unwrap();
    assert!(wait_for_stamp(&rt, &out, |s| s.hops == 2).is_some());
    let status = stack
        .wait_exit(TIMEOUT)
        .expect("the stack did not end by itself");
    assert!(status.success(), "{:?}", stack.log);
    assert!(
        stack.log.iter().any(|l| l.contains("DurationElapsed")),
        "{:?}",
        stack.log
    );
}

/// Every manifest the repository ships (the demo, the simulation scenarios, the
/// robot manifests that include the shared algorithm blocks) passes `check`, so a
/// renamed parameter or node kind cannot leave one of them broken.
#[test]
fn every_shipped_manifest_passes_check() {
    let launch = support::repo().join("launch");
    let mut manifests = vec![launch.join("demo.toml")];
    for dir in ["sim", "robot"] {
        let mut found: Vec<_> = std::fs::read_dir(launch.join(dir))
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        assert!(!found.is_empty(), "no manifest in launch/{dir}");
        found.sort();
        manifests.extend(found);
    }
    for manifest in &manifests {
        let out = std::process::Command::new(support::echelon())
            .arg("check")
            .arg(manifest)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}: {}",
            manifest.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// Every `invalid-*.toml` fixture starts with `# expect: FILE:LINE KEY KIND`; both `check`
/// and `launch` must name the file, that line and that key, exit 2, and start
/// nothing (the stack's domain stays empty).
#[test]
fn bad_manifests_are_rejected_naming_file_line_and_key() {
    let dir = support::fixture("manifests");
    let mut fixtures: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("invalid-") && n.ends_with(".toml"))
        })
        .collect();
    fixtures.sort();
    assert!(
        fixtures.len() >= 6,
        "expected the invalid-* fixtures in {dir:?}"
    );
    for path in fixtures {
        // Lossy: one fixture is invalid UTF-8 on purpose (its first line is not).
        let text = String::from_utf8_lossy(&std::fs::read(&path).unwrap()).into_owned();
        let expect = text
            .lines()
            .next()
            .unwrap()
            .trim_start_matches("# expect:")
            .trim()
            .to_owned();
        let (file, line, key) = parse_expectation(&expect, &path);
        for sub in ["check", "launch"] {
            let domain = unique_domain("bad");
            let mut command = Command::new(support::echelon());
            command.arg(sub).arg(&path);
            if sub == "launch" {
                command.arg("--domain").arg(domain.name());
            }
            let output = command.output().unwrap();
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert_eq!(output.status.code(), Some(2), "{sub} {path:?}: {stderr}");
            let located = format!("{file}:{line}:");
            assert!(
                stderr.contains(&located),
                "{sub} {path:?}: wanted {located:?} in {stderr:?}"
            );
            assert!(
                stderr.contains(&key),
                "{sub} {path:?}: wanted key {key:?} in {stderr:?}"
            );
            assert_eq!(
                count_services(&domain),
                0,
                "{sub} {path:?} started something"
            );
        }
    }
}

/// `# expect: [FILE:]LINE KEY KIND`: FILE defaults to the fixture itself.
fn parse_expectation(expect: &str, path: &std::path::Path) -> (String, String, String) {
    let mut words = expect.split_whitespace();
    let location = words.next().unwrap_or_default();
    let key = words.next().unwrap_or_default().to_owned();
    let (file, line) = match location.rsplit_once(':') {
        Some((file, line)) => (file.to_owned(), line.to_owned()),
        None => (
            path.file_name().unwrap().to_string_lossy().into_owned(),
            location.to_owned(),
        ),
    };
    (file, line, key)
}

fn count_services(domain: &Domain) -> usize {
    use iceoryx2::prelude::*;
    let config = domain.iceoryx_config().unwrap();
    let mut n = 0;
    ipc::Service::list(&config, |_| {
        n += 1;
        CallbackProgression::Continue
    })
    .unwrap();
    n
}

/// The relay's whole loop (wake in ppoll, drain the listener, receive, stamp,
/// publish, notify) runs in a thread whose allocations are counted. After
/// warm-up, 2000 cycles may allocate exactly once each, and only for the one
/// allocation iceoryx2 0.10 itself makes per sent sample: `loan_uninit` →
/// `SampleMutUninit::new` → `ChunkMutSharedState::new` → `Rc::new` (a small,
/// fixed-size block that glibc serves from its thread cache; see the README's
/// notes). Anything echelon's runtime or the node adds shows up as more.
#[test]
fn the_relay_loop_allocates_nothing_but_iceoryx2s_one_rc_per_sent_sample() {
    let domain = unique_domain("alloc");
    let (tx, rx) = std::sync::mpsc::channel();
    let relay_domain: Domain = (*domain).clone();
    let relay = std::thread::spawn(move || {
        let rt = support::test_runtime(&relay_domain, "relay");
        tx.send(rt.shutdown_handle()).unwrap();
        crate::support::alloc::count_this_thread();
        let params = RelayParams {
            input: "alloc/in".into(),
            output: "alloc/out".into(),
            deadline_ms: 10_000,
        };
        demo::node::run_relay(&rt, &params).unwrap()
    });
    let shutdown = rx.recv().unwrap();
    let rt = support::test_runtime(&domain, "driver");
    let mut input = rt.publish(&TopicName::<Stamp>::new("alloc/in")).unwrap();
    let output = rt.subscribe(&TopicName::<Stamp>::new("alloc/out")).unwrap();
    // The relay subscribes to its input before it opens its output: once its
    // publisher is there, a stamp sent now cannot miss it (and be lost).
    assert!(
        wait_until(TIMEOUT, || output.port_counts().0 >= 1),
        "the relay never opened its output"
    );

    let mut cycle = |seq: u64| {
        input.publish(&Stamp::originate(0, 1, seq, seq)).unwrap();
        let mut got = false;
        assert!(
            wait_until(TIMEOUT, || {
                let _ = output.wait_for_wakeup(Duration::from_millis(20));
                output.for_each(|s| got |= s.origin_seq == seq).unwrap();
                got
            }),
            "relay did not forward stamp {seq}"
        );
    };
    for seq in 0..200 {
        cycle(seq);
    }
    let before = crate::support::alloc::counted();
    for seq in 200..2200 {
        cycle(seq);
    }
    let after = crate::support::alloc::counted();
    shutdown.request();
    relay.join().unwrap();
    let published = 2000;
    assert_eq!(
        after - before,
        published,
        "the relay allocated {} times in {published} cycles (expected one per sent sample)",
        after - before
    );
}

#[test]
fn a_required_process_that_keeps_failing_fails_the_stack_after_its_restarts() {
    let domain = unique_domain("fail");
    let manifest = support::write_manifest(
        "fail",
        r#"
name = "fail"
[process.ticker]
kind = "ticker"
restart = { policy = "on-failure", max_restarts = 2, backoff_ms = 20 }
params = { rate_hz = 200.0, output = "fail/ticks", fail_after_stamps = 40 }
"#,
    );
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let rt = support::test_runtime(&domain, "probe");
    let ticks = rt
        .subscribe(&TopicName::<Stamp>::new("fail/ticks"))
        .unwrap();
    let mut pids = std::collections::BTreeSet::new();
    let mut status = None;
    wait_until(TIMEOUT, || {
        let _ = ticks.wait_for_wakeup(Duration::from_millis(20));
        ticks
            .for_each(|s| {
                pids.insert(s.path_pids[0]);
            })
            .unwrap();
        status = stack.child.try_wait().unwrap();
        status.is_some()
    });
    let status = status.expect("the launcher did not give up on a failing process");
    stack.drain_log();
    assert_eq!(status.code(), Some(1), "{:?}", stack.log);
    // One start and two restarts; the subscriber may miss the very first run.
    assert!(pids.len() >= 2, "saw stamps from {pids:?} only");
    assert!(
        stack.log.iter().any(|l| l.contains("restart 2 of 2")),
        "{:?}",
        stack.log
    );
}

#[test]
fn a_process_that_never_becomes_ready_fails_the_stack_and_its_dependants_never_start() {
    let domain = unique_domain("unready");
    let manifest = support::write_manifest(
        "unready",
        r#"
name = "unready"
[process.ticker]
kind = "ticker"
ready_timeout_s = 0.5
params = { rate_hz = 50.0, output = "unready/ticks", never_ready = true }
[process.relay]
kind = "relay"
after = ["ticker"]
params = { input = "unready/ticks", output = "unready/out" }
"#,
    );
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let status = stack.wait_exit(TIMEOUT).expect("the launcher hung");
    assert_eq!(status.code(), Some(1), "{:?}", stack.log);
    assert!(
        stack
            .log
            .iter()
            .any(|l| l.contains("not ready after 0.5 s")),
        "{:?}",
        stack.log
    );
    assert!(
        !stack.log.iter().any(|l| l.contains("[relay]")),
        "relay started: {:?}",
        stack.log
    );
    assert_eq!(
        count_services(&domain),
        0,
        "the failed stack left services behind"
    );
}

#[test]
fn topics_and_echo_show_a_running_stack() {
    let domain = unique_domain("intro");
    let manifest = chain_manifest("intro", 3, "");
    let _stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let rt = support::test_runtime(&domain, "probe");
    let out = rt.subscribe(&TopicName::<Stamp>::new("demo/out")).unwrap();
    assert!(wait_for_stamp(&rt, &out, |s| s.hops == 2).is_some());

    let echo = Command::new(support::echelon())
        .args([
            "echo",
            "demo/out",
            "--json",
            "-n",
            "3",
            "--domain",
            domain.name(),
        ])
        .output()
        .unwrap();
    assert!(
        echo.status.success(),
        "{}",
        String::from_utf8_lossy(&echo.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&echo.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    for line in &lines {
        assert_eq!(line["hops"], 2);
        assert_eq!(line["label"], 3);
        assert_eq!(line["header"]["source"], "relay_b");
    }

    let topics = Command::new(support::echelon())
        .args(["topics", "--window-ms", "300", "--domain", domain.name()])
        .output()
        .unwrap();
    let table = String::from_utf8_lossy(&topics.stdout);
    assert!(
        topics.status.success(),
        "{}",
        String::from_utf8_lossy(&topics.stderr)
    );
    for topic in ["demo/ticks", "demo/hop1", "demo/out"] {
        let row = table
            .lines()
            .find(|l| l.starts_with(topic))
            .unwrap_or_else(|| panic!("{topic} missing from:\n{table}"));
        let cols: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(cols[1], "echelon/demo/Stamp/v1", "{row}");
        assert_eq!(cols[2], "1", "one publisher: {row}");
        let rate: f64 = cols[4].parse().unwrap();
        assert!(
            rate > 10.0,
            "the 100 Hz ticker measured at {rate} Hz: {row}"
        );
    }

    let missing = Command::new(support::echelon())
        .args([
            "echo",
            "demo/nope",
            "--wait-ms",
            "200",
            "--domain",
            domain.name(),
        ])
        .output()
        .unwrap();
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no topic \"demo/nope\""));
}

/// docs/architecture.md §1: the simulator's ground truth reaches the recorder and the report
/// only; no controller, estimator or driver may read it (or it would cheat).
/// Checked on the sources: nothing outside `drivers/sim` and `nodes/recorder`
/// names the truth topic or its type.
#[test]
fn no_algorithm_or_driver_reads_the_ground_truth() {
    fn sources(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                sources(&path, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    let repo = support::repo();
    let mut files = Vec::new();
    for group in ["nodes", "drivers"] {
        for krate in std::fs::read_dir(repo.join(group)).unwrap().flatten() {
            let name = krate.file_name().to_string_lossy().into_owned();
            if name == "sim" || name == "recorder" {
                continue;
            }
            sources(&krate.path().join("src"), &mut files);
        }
    }
    assert!(files.len() > 10, "found only {} sources", files.len());
    for file in files {
        let text = std::fs::read_to_string(&file).unwrap();
        for forbidden in ["names::TRUTH", "\"sim/truth\"", "GroundTruth"] {
            assert!(
                !text.contains(forbidden),
                "{} reads the ground truth ({forbidden})",
                file.display()
            );
        }
    }
}

/// The files a domain has on this machine: its shared memory under
/// `/dev/shm`, iceoryx2's node and service files below it.
fn domain_files(domain: &Domain) -> Vec<std::path::PathBuf> {
    fn walk(dir: &std::path::Path, prefix: &str, found: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = entry.path();
            if path.is_dir() {
                walk(&path, prefix, found);
            } else if entry.file_name().to_string_lossy().starts_with(prefix) {
                found.push(path);
            }
        }
    }
    let mut found = Vec::new();
    walk(
        std::path::Path::new("/dev/shm"),
        &domain.prefix(),
        &mut found,
    );
    found
}

/// Issue 18 item 12: `echelon node` started by hand left iceoryx2's
/// management segment (`…global_mgmt`) behind on every run. The last process
/// of a domain to exit cleanly now removes what the domain left.
#[test]
fn a_node_started_by_hand_leaves_no_shared_memory_after_a_clean_exit() {
    let domain = unique_domain("byhand");
    let manifest = chain_manifest("byhand", 3, "");
    let mut node = Command::new(support::echelon())
        .args(["node", "--process", "ticker", "--domain", domain.name()])
        .arg("--manifest")
        .arg(&manifest)
        .stdin(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Its topic's service exists once it runs (its signal handling is set up
    // before it opens a port).
    assert!(
        wait_until(TIMEOUT, || domain_files(&domain)
            .iter()
            .any(|f| f.to_string_lossy().ends_with(".service"))),
        "the node never opened its topic"
    );
    unsafe { libc::kill(node.id() as i32, libc::SIGINT) };
    let mut status = None;
    assert!(wait_until(TIMEOUT, || {
        status = node.try_wait().unwrap();
        status.is_some()
    }));
    assert!(status.unwrap().success(), "{status:?}");
    let left = domain_files(&domain);
    assert!(left.is_empty(), "a clean exit left {left:?}");
}

/// Issue 18 item 12: a SIGKILLed launcher cannot clean up; its children stop
/// (they get SIGTERM when it dies), and the last of them removes the domain.
#[test]
fn the_children_of_a_killed_launcher_leave_no_shared_memory() {
    let domain = unique_domain("orphans");
    let manifest = chain_manifest("orphans", 4, "");
    let stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let pids = {
        let rt = support::test_runtime(&domain, "probe");
        let out = rt.subscribe(&TopicName::<Stamp>::new("demo/out")).unwrap();
        let first = wait_for_stamp(&rt, &out, |s| s.hops == 2).expect("stack did not come up");
        first.path_pids
    };
    sigkill(stack.child.id());
    let children: Vec<u32> = pids.into_iter().filter(|p| *p > 0).collect();
    assert!(
        wait_until(TIMEOUT, || children.iter().all(|p| !pid_alive(*p))),
        "the children outlived their launcher"
    );
    let mut left = Vec::new();
    assert!(
        wait_until(TIMEOUT, || {
            left = domain_files(&domain);
            left.is_empty()
        }),
        "the stack left {left:?}"
    );
    drop(stack);
}
