//! `echelon bench latency`: from a camera detection to a wheel command, through
//! the chapter 5 follower pipeline as its real processes (estimator →
//! reconstructor → reference → controller), in real time, beside the
//! transports' own costs measured in the same run:
//!
//! 1. the floor: one notification and one wake-up between two processes
//!    (`bench ipc`'s 64-byte ping-pong);
//! 2. the pipeline: a `latency_probe` process plays camera, bases, laser and
//!    control tick at a fixed rate and subscribes, beside the next stage, to
//!    every stage's output; it also times its own ticks (the tick jitter of
//!    the runtime's interval loop, under the pipeline's load);
//! 3. the same chain of message sizes through relay processes, over iceoryx2
//!    and over Unix sockets with per-message serialisation (transport only);
//! 4. a one-hop payload sweep, 96 B to 1 MiB, over both;
//! 5. allocations per loop cycle of every pipeline process, counted by the
//!    processes themselves ([`interfaces::runtime::alloc`]).
//!
//! Medians and tails on a shared machine, never asserted in tests.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use interfaces::runtime::Domain;
use interfaces::runtime::alloc::{AllocationReport, REPORT_DIR_ENV, WARMUP_MS_ENV};
use serde::Serialize;

use super::probe::{Hop, ProbeResult};
use super::stats::Percentiles;
use super::transport::{self, ChainTimes, PIPELINE_SIZES, SWEEP_SIZES, Transport};
use crate::manifest;
use crate::registry;
use crate::supervisor::{self, Outcome};

/// What `echelon bench latency` measures, and how long.
#[derive(Debug, Clone, clap::Args)]
pub struct LatencyArgs {
    /// Measured samples of every series (the sweep takes a tenth).
    #[arg(long, default_value_t = 100_000)]
    pub samples: usize,
    /// Rate of the synthetic source, Hz (the pipeline's control tick).
    #[arg(long, default_value_t = 2000.0)]
    pub rate_hz: f64,
    /// The estimator's particle count L: small isolates transport from compute.
    #[arg(long, default_value_t = 100)]
    pub particles: usize,
    /// Print JSON instead of the table.
    #[arg(long)]
    pub json: bool,
}

impl LatencyArgs {
    /// The latency bench of `bench all`: the defaults, `samples` of each series.
    pub fn all(samples: usize) -> LatencyArgs {
        LatencyArgs {
            samples,
            rate_hz: 2000.0,
            particles: 100,
            json: false,
        }
    }

    /// Seconds the pipeline's stack needs at its rate: warm-up and samples.
    fn pipeline_s(&self) -> f64 {
        WARMUP_S + self.samples as f64 / self.rate_hz
    }
}

/// The default overall timeout of the bench, s: the pipeline, the two relay
/// chains and the sweep take about four times the pipeline's time; allow
/// three times that, and start-up.
pub fn timeout_s(args: &LatencyArgs) -> f64 {
    120.0 + 12.0 * args.pipeline_s()
}

#[derive(Debug, Serialize)]
pub struct SweepRow {
    pub payload_bytes: usize,
    pub iceoryx2_us: Percentiles,
    pub uds_us: Percentiles,
}

#[derive(Debug, Serialize)]
pub struct ChainResult {
    pub transport: Transport,
    pub hops_us: Vec<Percentiles>,
    pub end_to_end_us: Percentiles,
    pub lost: u64,
}

/// The whole bench, as `--json` prints it.
#[derive(Debug, Serialize)]
pub struct LatencyBench {
    pub samples: usize,
    pub rate_hz: f64,
    pub particles: usize,
    /// The pipeline's hops: detection → estimate → track → reference → command.
    pub hops: Vec<Hop>,
    pub end_to_end_us: Percentiles,
    pub floor_wakeup_us: Percentiles,
    /// Transports a message crosses from the camera to the base.
    pub transports_end_to_end: usize,
    pub relay_iceoryx2_end_to_end_us: Percentiles,
    pub baseline_uds_end_to_end_us: Percentiles,
    pub relay_chains: Vec<ChainResult>,
    pub payload_sweep: Vec<SweepRow>,
    pub tick_jitter_us: Percentiles,
    pub allocations: Vec<AllocationReport>,
    pub lost: u64,
    pub goals: Goals,
}

/// The issue's goals, as ratios measured in this run.
#[derive(Debug, Serialize)]
pub struct Goals {
    /// Relay chain over iceoryx2, p99, / (floor p99 × transports); goal ≤ 3.
    pub transport_overhead_vs_floor: f64,
    /// Unix-socket chain p99 / iceoryx2 pipeline p99; goal ≥ 5.
    pub uds_over_pipeline_p99: f64,
    /// Unix-socket / iceoryx2 one-hop p99 at each sweep size; goal ≥ 5 at 6 KB
    /// and growing.
    pub sweep_uds_over_iceoryx2_p99: Vec<(usize, f64)>,
    /// Allocations per loop cycle, the most of any pipeline process (goal 0;
    /// iceoryx2 0.10's own one per sent sample included).
    pub allocations_per_cycle_max: Option<f64>,
    /// Allocations of all pipeline processes beyond iceoryx2's one per sent
    /// sample: echelon's own (goal 0).
    pub own_allocations_total: Option<u64>,
}

/// Transports from the camera to the base: source → estimator →
/// reconstructor → reference → controller → base.
const TRANSPORTS: usize = 5;
/// Unmeasured warm-up before the probe counts (the filter converges, the track
/// grows past the slot): seconds of the pipeline's run.
const WARMUP_S: f64 = 4.0;
/// The pipeline's stack ends after this many times the time it needs, with
/// an error, if the probe has not had its samples by then.
const PIPELINE_BOUND: f64 = 4.0;
/// The Pioneer 3-AT of the pipeline's manifest.
const P3AT_URDF: &str = include_str!("../../../robots/p3at.urdf");

pub fn run(args: &LatencyArgs) -> Result<LatencyBench> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 20_000.0) {
        bail!("--rate-hz must be in (0, 20000], got {}", args.rate_hz);
    }
    let progress = |what: &str| super::watchdog::progress("latency", what);
    progress("floor (two-process wake-up)");
    let mut floor = super::ipc::floor_wakeup_ns(args.samples.div_ceil(2).min(20_000))?;
    progress("pipeline (real processes)");
    let (probe, allocations) = pipeline(args)?;
    let warmup = (args.rate_hz * 0.5) as usize;
    let mut chains = Vec::new();
    for transport in [Transport::Iceoryx2, Transport::Uds] {
        progress(&format!("relay chain over {transport:?}"));
        let times = transport::chain(
            transport,
            &PIPELINE_SIZES,
            args.samples,
            warmup,
            args.rate_hz,
            false,
        )?;
        chains.push(chain_result(transport, times));
    }
    let sweep_samples = (args.samples / 10).max(1);
    let mut sweep = Vec::new();
    for size in SWEEP_SIZES {
        progress(&format!("payload sweep, {size} B"));
        let one_way = |transport| -> Result<Percentiles> {
            let mut times = transport::chain(
                transport,
                &[size, 96],
                sweep_samples,
                warmup,
                args.rate_hz,
                true,
            )?;
            Ok(Percentiles::of(&mut times.hops[0]))
        };
        sweep.push(SweepRow {
            payload_bytes: size,
            iceoryx2_us: one_way(Transport::Iceoryx2)?,
            uds_us: one_way(Transport::Uds)?,
        });
    }
    let floor = Percentiles::of(&mut floor);
    let relay_iox = chains[0].end_to_end_us.clone();
    let uds = chains[1].end_to_end_us.clone();
    let goals = Goals {
        transport_overhead_vs_floor: relay_iox.p99 / (floor.p99 * TRANSPORTS as f64),
        uds_over_pipeline_p99: uds.p99 / probe.end_to_end_us.p99,
        sweep_uds_over_iceoryx2_p99: sweep
            .iter()
            .map(|r| (r.payload_bytes, r.uds_us.p99 / r.iceoryx2_us.p99))
            .collect(),
        allocations_per_cycle_max: allocations
            .iter()
            .map(|a| a.allocations.map(|n| n as f64 / a.cycles.max(1) as f64))
            .try_fold(0.0f64, |m, a| a.map(|a| m.max(a))),
        own_allocations_total: allocations
            .iter()
            .map(|a| a.own_allocations)
            .try_fold(0u64, |sum, a| a.map(|a| sum + a)),
    };
    Ok(LatencyBench {
        samples: args.samples,
        rate_hz: args.rate_hz,
        particles: args.particles,
        hops: probe.hops,
        end_to_end_us: probe.end_to_end_us,
        floor_wakeup_us: floor,
        transports_end_to_end: TRANSPORTS,
        relay_iceoryx2_end_to_end_us: relay_iox,
        baseline_uds_end_to_end_us: uds,
        relay_chains: chains,
        payload_sweep: sweep,
        tick_jitter_us: probe.tick_jitter_us,
        allocations,
        lost: probe.lost,
        goals,
    })
}

fn chain_result(transport: Transport, mut times: ChainTimes) -> ChainResult {
    ChainResult {
        transport,
        hops_us: times.hops.iter_mut().map(|h| Percentiles::of(h)).collect(),
        end_to_end_us: Percentiles::of(&mut times.end_to_end),
        lost: times.lost,
    }
}

/// The pipeline's manifest: a leader and a follower, the follower's four
/// algorithm processes with Table 5.1's parameters (but L), and the probe.
fn pipeline_manifest(args: &LatencyArgs, output: &Path, urdf: &Path) -> String {
    format!(
        r#"name = "bench-latency"
mode = "realtime"
# A bound: a pipeline that stops answering ends here instead of hanging.
duration_s = {duration}

[robots.leader]
urdf = {urdf:?}
role = "leader"

[robots.f1]
urdf = {urdf:?}
leader = "leader"

[process.f1-estimator]
kind = "estimator"
robot = "f1"
params = {{ particles = {particles}, resample_threshold = {threshold} }}

[process.f1-reconstructor]
kind = "reconstructor"
robot = "f1"
after = ["f1-estimator"]
params = {{ min_spacing_m = 0.05, window_poses = 256 }}

[process.f1-reference]
kind = "reference"
robot = "f1"
after = ["f1-reconstructor"]
params = {{ slot_along_m = 1.5, slot_left_m = 0.5, curvature_fit_half_width_m = 0.3 }}

[process.f1-controller]
kind = "controller"
robot = "f1"
after = ["f1-reference"]
params = {{ strategy = "flexible" }}

[process.probe]
kind = "latency_probe"
robot = "f1"
after = ["f1-controller"]
ends_stack = true
params = {{ samples = {samples}, rate_hz = {rate}, warmup_s = {warmup}, output = {output:?} }}
"#,
        urdf = urdf.display().to_string(),
        duration = PIPELINE_BOUND * args.pipeline_s() + 30.0,
        particles = args.particles,
        threshold = args.particles / 2,
        samples = args.samples,
        rate = args.rate_hz,
        warmup = WARMUP_S,
        output = output.display().to_string(),
    )
}

/// Runs the pipeline with its probe; the probe's result and every process's
/// allocation report.
fn pipeline(args: &LatencyArgs) -> Result<(ProbeResult, Vec<AllocationReport>)> {
    let dir = std::env::temp_dir().join(format!("echelon-bench-latency-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    let result = (|| {
        let output = dir.join("probe.json");
        // The robot description ships inside the binary, which runs wherever
        // it is installed, away from the source tree.
        let urdf = dir.join("p3at.urdf");
        std::fs::write(&urdf, P3AT_URDF).with_context(|| format!("write {}", urdf.display()))?;
        let file = dir.join("pipeline.toml");
        std::fs::write(&file, pipeline_manifest(args, &output, &urdf))
            .with_context(|| format!("write {}", file.display()))?;
        let manifest = manifest::load(&file, &[], &registry::kind_specs())?;
        registry::check_stack(&manifest)?;
        let reports = dir.join("alloc");
        std::fs::create_dir_all(&reports)?;
        let env = vec![
            (REPORT_DIR_ENV.to_owned(), reports.display().to_string()),
            // Counting starts about when the probe starts measuring (the
            // nodes start a little before the probe).
            (
                WARMUP_MS_ENV.to_owned(),
                ((WARMUP_S * 1000.0) as u64).to_string(),
            ),
        ];
        let outcome = supervisor::run_stack_with_env(
            &manifest,
            Domain::generate("bench-latency"),
            Duration::from_secs(3),
            env,
        )?;
        if !matches!(outcome, Outcome::Finished(_)) {
            bail!(
                "the pipeline stack ended before the probe had its samples ({outcome:?}; \
                 its last progress line above says how far it got)"
            );
        }
        let probe: ProbeResult = serde_json::from_str(
            &std::fs::read_to_string(&output)
                .with_context(|| format!("read {}", output.display()))?,
        )
        .context("the probe's result")?;
        let mut allocations = Vec::new();
        for entry in std::fs::read_dir(&reports)? {
            let path = entry?.path();
            let report: AllocationReport = serde_json::from_str(&std::fs::read_to_string(&path)?)
                .with_context(|| format!("{}", path.display()))?;
            allocations.push(report);
        }
        allocations.sort_by(|a, b| a.process.cmp(&b.process));
        Ok((probe, allocations))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

// ---------------------------------------------------------------------------
// Printing
// ---------------------------------------------------------------------------

fn row(name: &str, p: &Percentiles) -> String {
    format!(
        "| {name} | {:.1} | {:.1} | {:.1} | {:.1} | {} |\n",
        p.p50, p.p99, p.p999, p.max, p.samples
    )
}

/// The bench as markdown tables.
pub fn table(b: &LatencyBench) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "Detection → command, chapter 5 follower pipeline, {} Hz, L = {}, {} samples\n\n",
        b.rate_hz, b.particles, b.samples
    ));
    out.push_str(
        "| series | p50 µs | p99 µs | p99.9 µs | max µs | samples |\n|---|---|---|---|---|---|\n",
    );
    out.push_str(&row(
        "**pipeline end to end (iceoryx2, real nodes)**",
        &b.end_to_end_us,
    ));
    for hop in &b.hops {
        out.push_str(&row(&format!("  hop: {}", hop.name), &hop.latency_us));
    }
    out.push_str(&row(
        "floor: one wake-up between two processes",
        &b.floor_wakeup_us,
    ));
    out.push_str(&row(
        "relay chain, same sizes, iceoryx2",
        &b.relay_iceoryx2_end_to_end_us,
    ));
    out.push_str(&row(
        "relay chain, same sizes, Unix sockets + serialisation",
        &b.baseline_uds_end_to_end_us,
    ));
    out.push_str(&row("control-tick jitter |Δt − T|", &b.tick_jitter_us));
    out.push_str("\nOne hop, by payload (p50 / p99 µs)\n\n| payload | iceoryx2 | Unix socket | p99 ratio |\n|---|---|---|---|\n");
    for r in &b.payload_sweep {
        out.push_str(&format!(
            "| {} B | {:.1} / {:.1} | {:.1} / {:.1} | {:.1}× |\n",
            r.payload_bytes,
            r.iceoryx2_us.p50,
            r.iceoryx2_us.p99,
            r.uds_us.p50,
            r.uds_us.p99,
            r.uds_us.p99 / r.iceoryx2_us.p99
        ));
    }
    out.push_str("\nAllocations after warm-up (iceoryx2 0.10 allocates one per sample it loans)\n\n| process | loop cycles | allocations | samples sent | echelon's own |\n|---|---|---|---|---|\n");
    let counted = |n: Option<u64>| n.map_or("not counted".to_owned(), |n| n.to_string());
    for a in &b.allocations {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            a.process,
            a.cycles,
            counted(a.allocations),
            a.samples_sent,
            counted(a.own_allocations)
        ));
    }
    let g = &b.goals;
    out.push_str(&format!(
        "\nGoals: relay p99 / (floor p99 × {} transports) = {:.2} (≤ 3); Unix-socket chain p99 / pipeline p99 = {:.2} (≥ 5); echelon's own allocations {}; lost commands {}\n",
        b.transports_end_to_end,
        g.transport_overhead_vs_floor,
        g.uds_over_pipeline_p99,
        counted(g.own_allocations_total),
        b.lost
    ));
    out
}

pub fn main(args: &LatencyArgs) -> Result<()> {
    super::stats::print_result(args.json, &run(args)?, table)
}
