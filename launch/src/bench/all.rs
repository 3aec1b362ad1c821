//! `echelon bench all`: the latency, bridge, estimator and simulator benches in one
//! run, as one markdown document (what the README's Performance section shows).

use std::path::Path;

use anyhow::{Context, Result};

use super::latency::{self, LatencyArgs};
use super::watchdog::progress;

pub fn run(samples: usize, output: Option<&Path>) -> Result<()> {
    let latency = latency::run(&LatencyArgs::all(samples))?;
    progress("all", "bridge");
    let bridge = super::bridge::run(&super::bridge::BridgeArgs {
        samples: (samples / 20).max(100),
        rate_hz: 500.0,
        json: false,
    })?;
    progress("all", "estimator");
    let estimator = super::estimator::estimator_rows(&[1000, 6000, 100_000], 200);
    progress("all", "simulator");
    let sim = super::sim::measure(160.0)?;

    let mut md = String::from("## echelon bench all\n\n### Latency\n\n");
    md.push_str(&latency::table(&latency));
    md.push_str("\n### Between computers (the bridge, on loopback)\n\n");
    md.push_str(&super::bridge::table(&bridge));
    md.push_str("\n### Particle filter (one core)\n\n| L | step µs (p50) | ns / particle |\n|---|---|---|\n");
    for r in &estimator {
        md.push_str(&format!(
            "| {} | {:.1} | {:.1} |\n",
            r.particles,
            r.step_us_median,
            r.step_us_median * 1e3 / r.particles as f64
        ));
    }
    md.push_str(&format!(
        "\n### Simulator alone\n\n{} robots with lasers, chapter 5 world: {:.0} s simulated in {:.2} s, **{:.0}× real time**\n\n| obstacles | beams | scan µs (p50) | p99 |\n|---|---|---|---|\n",
        sim.robots, sim.sim_seconds, sim.wall_seconds, sim.real_time_factor
    ));
    for c in &sim.laser_scan_us {
        md.push_str(&format!(
            "| {} | {} | {:.1} | {:.1} |\n",
            c.obstacles, c.beams, c.per_scan_us.p50, c.per_scan_us.p99
        ));
    }
    print!("{md}");
    if let Some(path) = output {
        std::fs::write(path, &md).with_context(|| format!("write {}", path.display()))?;
    }
    Ok(())
}
