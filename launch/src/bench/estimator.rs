//! `echelon bench estimator`: the particle filter's step time against the
//! particle count, on one core.

use anyhow::Result;
use serde::Serialize;

/// One particle count of `bench estimator`.
#[derive(Debug, Serialize)]
pub struct EstimatorRow {
    pub particles: usize,
    pub step_us_median: f64,
}

/// The particle filter's step time at each count, on one core.
pub fn estimator_rows(particles: &[usize], steps: usize) -> Vec<EstimatorRow> {
    estimator::bench(particles, steps)
        .into_iter()
        .map(|(particles, step_us_median)| EstimatorRow {
            particles,
            step_us_median,
        })
        .collect()
}

/// Measures and prints.
pub fn run(particles: &[usize], steps: usize, json: bool) -> Result<()> {
    super::watchdog::progress("estimator", &format!("{particles:?} particles"));
    let rows = estimator_rows(particles, steps);
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "{:>10} {:>16} {:>14}",
            "particles", "step µs (p50)", "ns/particle"
        );
        for r in &rows {
            println!(
                "{:>10} {:>16.1} {:>14.1}",
                r.particles,
                r.step_us_median,
                r.step_us_median * 1e3 / r.particles as f64
            );
        }
    }
    Ok(())
}
