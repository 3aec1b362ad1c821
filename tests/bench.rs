//! `echelon bench latency` cannot rot: a short run (a few hundred samples)
//! must complete, measure every hop and every series, and have every pipeline
//! process report its allocations. No timing is asserted.

use std::process::Command;

use serde_json::Value;

use crate::support;

#[test]
fn a_short_latency_bench_measures_every_hop_and_every_series() {
    let output = Command::new(support::echelon())
        .args(["bench", "latency", "--samples", "300", "--json"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "bench failed: {stderr}");
    let bench: Value = serde_json::from_slice(&output.stdout).unwrap();

    assert_eq!(bench["samples"], 300);
    for series in [
        "end_to_end_us",
        "floor_wakeup_us",
        "baseline_uds_end_to_end_us",
        "relay_iceoryx2_end_to_end_us",
        "tick_jitter_us",
    ] {
        let s = &bench[series];
        for key in ["p50", "p99", "p999", "max"] {
            assert!(
                s[key].as_f64().is_some_and(|v| v >= 0.0),
                "{series}.{key}: {s}"
            );
        }
        assert!(
            s["samples"].as_u64().unwrap() > 0,
            "{series} has no samples"
        );
    }
    assert_eq!(bench["end_to_end_us"]["samples"], 300);

    // The source and the four stages of the pipeline, each measured for
    // every sample.
    let hops = bench["hops"].as_array().unwrap();
    assert_eq!(hops.len(), 5, "{hops:?}");
    for hop in hops {
        assert_eq!(hop["latency_us"]["samples"], 300, "{hop}");
    }
    // Both relay chains: five hops each, measured.
    for chain in bench["relay_chains"].as_array().unwrap() {
        let hops = chain["hops_us"].as_array().unwrap();
        assert_eq!(hops.len(), 5, "{chain}");
        assert!(
            hops.iter().all(|h| h["samples"].as_u64().unwrap() == 300),
            "{chain}"
        );
    }
    // The sweep: four sizes, both transports.
    let sweep = bench["payload_sweep"].as_array().unwrap();
    let sizes: Vec<u64> = sweep
        .iter()
        .map(|r| r["payload_bytes"].as_u64().unwrap())
        .collect();
    assert_eq!(sizes, [96, 6144, 65536, 1_048_576]);
    for row in sweep {
        assert!(row["iceoryx2_us"]["samples"].as_u64().unwrap() > 0, "{row}");
        assert!(row["uds_us"]["samples"].as_u64().unwrap() > 0, "{row}");
    }
    // Every pipeline process counted its allocations over measured cycles.
    let reports = bench["allocations"].as_array().unwrap();
    for process in [
        "f1-controller",
        "f1-estimator",
        "f1-reconstructor",
        "f1-reference",
        "probe",
    ] {
        let report = reports
            .iter()
            .find(|r| r["process"] == process)
            .unwrap_or_else(|| panic!("no allocation report of {process}: {reports:?}"));
        assert!(report["cycles"].as_u64().unwrap() > 0, "{report}");
        assert!(report["allocations"].is_u64(), "not counted: {report}");
    }
}

/// Every process of this machine whose environment or arguments name a domain
/// starting with `stem` (the launcher hands its domain to its children in the
/// environment, the benches to their helpers as an argument).
fn processes_in_domains(stem: &str) -> Vec<u32> {
    let needle = format!("ECHELON_DOMAIN={stem}");
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            let environ = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
            let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            environ
                .split(|b| *b == 0)
                .any(|var| var.starts_with(needle.as_bytes()))
                || cmdline
                    .split(|b| *b == 0)
                    .any(|arg| arg.starts_with(stem.as_bytes()))
        })
        .collect()
}

/// Files below `dir` whose name contains `part`.
fn files_containing(dir: &std::path::Path, part: &str) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        if path.is_dir() {
            found.extend(files_containing(&path, part));
        } else if entry.file_name().to_string_lossy().contains(part) {
            found.push(path);
        }
    }
    found
}

/// Issue 18 item 13: a bench that hung (a pipeline stage that stopped waking)
/// printed nothing for minutes. Now every bench has an overall timeout: past
/// it, the bench fails, says how long it ran and what it was doing, and leaves
/// no process and no shared memory behind.
/// Runs `echelon bench {bench} {args…} --timeout-s 3`, which cannot finish in
/// 3 s: it must fail saying how long it ran and what it was doing, print no
/// result, and leave no process or shared memory of its domains
/// (`{stem}-{pid:x}-…`, for each of `stems`) behind.
fn past_its_timeout(bench: &str, args: &[&str], stems: &[&str]) {
    let child = Command::new(support::echelon())
        .args(["bench", bench])
        .args(args)
        .args(["--timeout-s", "3"])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "the bench succeeded: {stderr}");
    assert!(
        stderr.contains(&format!("echelon bench {bench}: ran "))
            && stderr.contains("no result within its timeout of 3 s")
            && stderr.contains(&format!("last progress \"{bench}: ")),
        "the bench did not say where it stood:\n{stderr}"
    );
    assert!(output.stdout.is_empty(), "a result was printed");

    let tag = format!("-{pid:x}-");
    let mut left = Vec::new();
    let gone = support::wait_until(std::time::Duration::from_secs(20), || {
        left = stems
            .iter()
            .flat_map(|stem| processes_in_domains(&format!("{stem}{tag}")))
            .collect();
        left.is_empty()
    });
    assert!(gone, "processes of the bench still run: {left:?}");
    let files: Vec<_> = files_containing(std::path::Path::new("/dev/shm"), &tag)
        .into_iter()
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            stems.iter().any(|stem| name.starts_with(stem))
        })
        .collect();
    assert!(
        files.is_empty(),
        "the bench left shared memory: {files:?}\n{stderr}"
    );
}

#[test]
fn a_bench_past_its_timeout_fails_saying_where_it_stood_and_leaves_nothing() {
    // 100 000 samples take a minute or more.
    past_its_timeout(
        "latency",
        &["--samples", "100000"],
        &["benchlatency", "bench", "benchchain"],
    );
}

#[test]
fn a_bench_stopped_inside_its_own_loop_leaves_no_helper_and_no_shared_memory() {
    // The ipc bench's ping-pong runs in the bench process with a peer
    // process: the watchdog's SIGTERM ends its wait with an error, and the
    // bench returns early, past its own clean-up (the peer, killed only when
    // the bench exited, left its shared memory behind).
    past_its_timeout("ipc", &["--samples", "100000000"], &["bench"]);
}
