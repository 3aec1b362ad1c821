//! `echelon bench recorder`: what recording costs the stack. The same scenario
//! in lockstep, alternately without a recorder and with one, several times;
//! the medians of wall time and of the CPU time of every process, and their
//! ratios. Alternating runs in one process, so a machine that gets busier or
//! quieter during the bench affects both sides alike. The two runs of a round
//! are a pair: the median of the pairs' ratios comes with a distribution-free
//! confidence interval ([`MedianInterval`]), so a bench says how sure it is of
//! its overhead, not just what it saw once. The report that a scenario launch
//! prints afterwards is not part of the stack, so it is not timed.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use interfaces::runtime::Domain;
use serde::Serialize;

use crate::manifest;
use crate::registry;
use crate::supervisor::{self, Outcome};

/// Wall and CPU time of one run.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RunTimes {
    pub wall_s: f64,
    /// User + system time of every process of the stack.
    pub cpu_s: f64,
}

#[derive(Debug, Serialize)]
pub struct Side {
    pub runs: Vec<RunTimes>,
    pub wall_s_median: f64,
    pub cpu_s_median: f64,
}

#[derive(Debug, Serialize)]
pub struct RecorderBench {
    pub manifest: String,
    pub stack_seconds: Option<f64>,
    pub without_recorder: Side,
    pub with_recorder: Side,
    /// Median wall time with / without, minus one (the goal: ≤ 0.10).
    pub wall_overhead: f64,
    pub cpu_overhead: f64,
    /// Wall time with / without, minus one, of each round's two runs: their
    /// median and its confidence interval.
    pub paired_wall_overhead: MedianInterval,
    pub recording_bytes: u64,
}

pub fn run(file: &Path, runs: usize, json: bool) -> Result<()> {
    if runs == 0 {
        bail!("--runs must be at least 1");
    }
    let file = std::path::absolute(file).with_context(|| format!("{}", file.display()))?;
    let dir = std::env::temp_dir().join(format!("echelon-bench-recorder-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    let recording = dir.join("run.mcap");
    let mut without = Vec::with_capacity(runs);
    let mut with = Vec::with_capacity(runs);
    let mut stack_seconds = None;
    let mut recording_bytes = 0;
    let result = (|| -> Result<()> {
        for i in 0..runs {
            // Alternate which side goes first, so neither always runs on a
            // warmer (or busier) machine.
            for recorded in if i % 2 == 0 {
                [false, true]
            } else {
                [true, false]
            } {
                let (times, seconds) = one_run(&file, recorded.then_some(recording.as_path()))?;
                stack_seconds = seconds;
                super::watchdog::progress(
                    "recorder",
                    &format!(
                        "run {}/{runs} {}: {:.2} s wall, {:.2} s CPU",
                        i + 1,
                        if recorded {
                            "with recorder   "
                        } else {
                            "without recorder"
                        },
                        times.wall_s,
                        times.cpu_s
                    ),
                );
                if recorded {
                    recording_bytes = std::fs::metadata(&recording).map(|m| m.len()).unwrap_or(0);
                    with.push(times);
                } else {
                    without.push(times);
                }
            }
        }
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result?;
    let mut paired: Vec<f64> = without
        .iter()
        .zip(&with)
        .map(|(a, b)| b.wall_s / a.wall_s - 1.0)
        .collect();
    let paired_wall_overhead = MedianInterval::of(&mut paired);
    let without = side(without);
    let with = side(with);
    let bench = RecorderBench {
        manifest: file.display().to_string(),
        stack_seconds,
        wall_overhead: with.wall_s_median / without.wall_s_median - 1.0,
        cpu_overhead: with.cpu_s_median / without.cpu_s_median - 1.0,
        paired_wall_overhead,
        without_recorder: without,
        with_recorder: with,
        recording_bytes,
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&bench)?);
    } else {
        print!("{}", table(&bench));
    }
    Ok(())
}

pub fn table(b: &RecorderBench) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "{:<18} {:>12} {:>12} {:>6}\n",
        "stack", "wall s p50", "CPU s p50", "runs"
    ));
    for (name, s) in [
        ("without recorder", &b.without_recorder),
        ("with recorder", &b.with_recorder),
    ] {
        out.push_str(&format!(
            "{:<18} {:>12.2} {:>12.2} {:>6}\n",
            name,
            s.wall_s_median,
            s.cpu_s_median,
            s.runs.len()
        ));
    }
    out.push_str(&format!(
        "recorder overhead: {:+.1} % wall, {:+.1} % CPU; recording {:.1} MB\n",
        b.wall_overhead * 100.0,
        b.cpu_overhead * 100.0,
        b.recording_bytes as f64 / 1e6
    ));
    let p = &b.paired_wall_overhead;
    out.push_str(&format!(
        "paired runs: median {:+.1} % wall, {:.0} % confidence interval {:+.1} % to {:+.1} % ({} pairs)\n",
        p.median * 100.0,
        p.coverage * 100.0,
        p.low * 100.0,
        p.high * 100.0,
        p.samples
    ));
    out
}

/// The median of a sample and a confidence interval for the median of what it
/// was drawn from, assuming nothing of its distribution: the order statistics
/// x₍ₖ₎ and x₍ₙ₊₁₋ₖ₎, which hold the median with probability
/// 1 − 2·P(Binomial(n, ½) < k). `k` is the largest whose coverage is still at
/// least 95 %; below 6 samples none is, and the interval is the whole range
/// with the coverage it has (5 samples: 93.75 %).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MedianInterval {
    pub median: f64,
    pub low: f64,
    pub high: f64,
    /// The probability that the interval holds the true median.
    pub coverage: f64,
    pub samples: usize,
}

impl MedianInterval {
    pub fn of(values: &mut [f64]) -> MedianInterval {
        let n = values.len();
        let median = median(values);
        if n == 0 {
            return MedianInterval {
                median,
                low: f64::NAN,
                high: f64::NAN,
                coverage: 0.0,
                samples: 0,
            };
        }
        // P(B < k) for k = 1, 2, …: the interval [x(k), x(n+1-k)] covers 1 - 2 P(B < k).
        let mut k = 1;
        let mut below = binomial_half_pmf(n, 0);
        let mut coverage = 1.0 - 2.0 * below;
        while k < n.div_ceil(2) {
            let next_below = below + binomial_half_pmf(n, k);
            let next_coverage = 1.0 - 2.0 * next_below;
            if next_coverage < 0.95 {
                break;
            }
            below = next_below;
            coverage = next_coverage;
            k += 1;
        }
        MedianInterval {
            median,
            low: values[k - 1],
            high: values[n - k],
            coverage,
            samples: n,
        }
    }
}

/// P(Binomial(n, ½) = k), in logarithms so that large `n` neither overflows nor underflows.
fn binomial_half_pmf(n: usize, k: usize) -> f64 {
    let ln_choose: f64 = (0..k).map(|i| ((n - i) as f64 / (i + 1) as f64).ln()).sum();
    (ln_choose - n as f64 * std::f64::consts::LN_2).exp()
}

fn side(runs: Vec<RunTimes>) -> Side {
    let mut wall: Vec<f64> = runs.iter().map(|r| r.wall_s).collect();
    let mut cpu: Vec<f64> = runs.iter().map(|r| r.cpu_s).collect();
    Side {
        wall_s_median: median(&mut wall),
        cpu_s_median: median(&mut cpu),
        runs,
    }
}

/// The median; sorts `v`.
fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// One launch of `file`, recorded to `recording` or with its recorder disabled.
fn one_run(file: &Path, recording: Option<&Path>) -> Result<(RunTimes, Option<f64>)> {
    let sets: Vec<String> = if recording.is_some() {
        Vec::new()
    } else {
        vec!["process.recorder.enabled=false".to_owned()]
    };
    let mut manifest = manifest::load(file, &sets, &registry::kind_specs())?;
    registry::check_stack(&manifest)?;
    let has_recorder = manifest
        .processes
        .iter()
        .any(|p| p.kind == crate::recording::RECORDER_KIND);
    if recording.is_none() && has_recorder {
        bail!(
            "{}: its recorder process must be named `recorder`",
            file.display()
        );
    }
    let planned = crate::recording::plan(&mut manifest, recording);
    if recording.is_some() && planned.is_none() {
        bail!("{}: nothing records this stack", file.display());
    }
    let stack_seconds = manifest.duration.map(|d| d.as_secs_f64());
    // Each recorded run writes a new file, as a launch does (runs/<name>-<time>):
    // overwriting the last run's would time the kernel dropping its 170 MB of
    // page cache (about 80 ms here, inside the recorder's start-up).
    if let Some(path) = recording {
        crate::recording::replace_earlier(path)?;
    }
    let domain = Domain::generate(&manifest.name);
    let cpu_before = children_cpu_s();
    let start = Instant::now();
    let outcome = supervisor::run_stack(&manifest, domain, Duration::from_secs(3))?;
    let wall_s = start.elapsed().as_secs_f64();
    let cpu_s = children_cpu_s() - cpu_before;
    if let Outcome::Failed(why) = outcome {
        bail!("the stack failed: {why}");
    }
    Ok((RunTimes { wall_s, cpu_s }, stack_seconds))
}

/// User + system time of every reaped child so far (s).
fn children_cpu_s() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: RUSAGE_CHILDREN with a valid pointer.
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) } != 0 {
        return f64::NAN;
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(usage.ru_utime) + secs(usage.ru_stime)
}

/// The scenario the bench runs by default: chapter 5, Table 5.1.
pub fn default_manifest() -> PathBuf {
    PathBuf::from("launch/sim/flexible.toml")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nine_pairs_give_the_second_and_eighth_of_them_with_96_percent_coverage() {
        // Shuffled, so that the interval must come from the sorted order.
        let mut v = [0.09, 0.02, 0.07, 0.01, 0.05, 0.08, 0.03, 0.06, 0.04];
        let ci = MedianInterval::of(&mut v);
        assert_eq!(ci.median, 0.05);
        assert_eq!((ci.low, ci.high), (0.02, 0.08));
        // 1 - 2 (1 + 9) / 512
        assert!((ci.coverage - (1.0 - 20.0 / 512.0)).abs() < 1e-12);
        assert_eq!(ci.samples, 9);
    }

    #[test]
    fn too_few_pairs_for_95_percent_give_the_whole_range_and_say_how_sure_it_is() {
        let mut v = [0.3, 0.1, 0.2, 0.5, 0.4];
        let ci = MedianInterval::of(&mut v);
        assert_eq!((ci.low, ci.median, ci.high), (0.1, 0.3, 0.5));
        assert!((ci.coverage - 0.9375).abs() < 1e-12);
        let ci = MedianInterval::of(&mut [0.25]);
        assert_eq!((ci.low, ci.median, ci.high), (0.25, 0.25, 0.25));
        assert!(MedianInterval::of(&mut []).low.is_nan());
    }

    #[test]
    fn the_interval_narrows_with_more_pairs_and_keeps_95_percent() {
        let mut v: Vec<f64> = (0..100).map(f64::from).collect();
        let ci = MedianInterval::of(&mut v);
        // The textbook interval for n = 100: x(40) to x(61), 96.5 %.
        assert_eq!((ci.low, ci.high), (39.0, 60.0));
        assert!(ci.coverage >= 0.95 && ci.coverage < 0.97, "{}", ci.coverage);
        let total: f64 = (0..=2000).map(|k| binomial_half_pmf(2000, k)).sum();
        assert!((total - 1.0).abs() < 1e-9, "{total}");
    }
}
