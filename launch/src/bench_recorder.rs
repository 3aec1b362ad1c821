//! `echelon bench recorder`: what recording costs the stack. The same scenario
//! in lockstep, alternately without a recorder and with one, several times;
//! the medians of wall time and of the CPU time of every process, and their
//! ratios. Alternating runs in one process, so a machine that gets busier or
//! quieter during the bench affects both sides alike. The report that a
//! scenario launch prints afterwards is not part of the stack, so it is not
//! timed.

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
                eprintln!(
                    "echelon bench recorder: run {}/{runs} {}: {:.2} s wall, {:.2} s CPU",
                    i + 1,
                    if recorded {
                        "with recorder   "
                    } else {
                        "without recorder"
                    },
                    times.wall_s,
                    times.cpu_s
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
    let without = side(without);
    let with = side(with);
    let bench = RecorderBench {
        manifest: file.display().to_string(),
        stack_seconds,
        wall_overhead: with.wall_s_median / without.wall_s_median - 1.0,
        cpu_overhead: with.cpu_s_median / without.cpu_s_median - 1.0,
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
    out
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
        match std::fs::remove_file(path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).with_context(|| format!("remove {}", path.display())),
        }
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
