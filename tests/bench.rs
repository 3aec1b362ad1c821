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
