//! `echelon bench KIND`: latency and cost measurements (docs/benchmarks.md). This
//! file is only the dispatcher: the arguments, each bench's overall timeout, and
//! which module runs it. One file per bench; [`stats`] is what they all report
//! with; [`watchdog`] guards every run; [`probe`] is the `latency_probe` node kind
//! the latency bench's stack runs (the registry takes it from there: it imports
//! nothing of the benches). Benches report medians and tails on a shared
//! machine; they are never asserted in tests.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Result, bail};

pub mod all;
pub mod bridge;
pub mod estimator;
pub mod ipc;
pub mod latency;
pub mod probe;
pub mod recorder;
pub mod sim;
pub mod stats;
pub mod transport;
pub mod watchdog;

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub which: BenchKind,
    /// Fail the bench if it has no result after this long, seconds (default:
    /// generous for the bench and its arguments; see `echelon bench KIND --help`).
    #[arg(long, global = true)]
    pub timeout_s: Option<f64>,
}

#[derive(Debug, clap::Subcommand)]
pub enum BenchKind {
    /// Two-process one-way latency: iceoryx2 with blocking wake-up vs Unix sockets.
    Ipc {
        /// Round trips per transport and payload (each gives two one-way samples).
        #[arg(long, default_value_t = 20_000)]
        samples: usize,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Real-time factor of the simulator (3 robots, lasers, chapter 5 world) and
    /// the laser's cost per scan against the number of obstacles.
    Sim {
        /// Stack seconds to simulate.
        #[arg(long, default_value_t = 160.0)]
        seconds: f64,
        #[arg(long)]
        json: bool,
    },
    /// What recording costs: a scenario in lockstep without and with its
    /// recorder, alternately; medians of wall and CPU time.
    Recorder {
        /// The scenario manifest (its recorder process must be named `recorder`).
        #[arg(long, default_value_os_t = recorder::default_manifest())]
        manifest: PathBuf,
        /// Runs of each side.
        #[arg(long, default_value_t = 3)]
        runs: usize,
        #[arg(long)]
        json: bool,
    },
    /// Particle-filter step time against the particle count (one core).
    Estimator {
        #[arg(long, value_delimiter = ',', default_value = "1000,6000,100000")]
        particles: Vec<usize>,
        #[arg(long, default_value_t = 200)]
        steps: usize,
        #[arg(long)]
        json: bool,
    },
    /// Detection → wheel command through the chapter 5 pipeline's processes,
    /// beside the wake-up floor, a Unix-socket baseline and a payload sweep.
    Latency(latency::LatencyArgs),
    /// One-way latency of a topic through two bridges and Zenoh on loopback
    /// (two computers' stacks on one machine), beside one iceoryx2 hop.
    Bridge(bridge::BridgeArgs),
    /// All of them: latency, bridge, estimator, sim; one markdown document.
    All {
        /// Write the markdown here too.
        #[arg(long)]
        output: Option<PathBuf>,
        /// Samples of the latency bench.
        #[arg(long, default_value_t = 100_000)]
        samples: usize,
    },
    /// (internal) one stage of a relay chain of `bench latency`.
    #[command(hide = true)]
    Stage(transport::StageArgs),
    /// (internal) the echoing peer of `bench ipc`.
    #[command(hide = true)]
    Peer {
        transport: String,
        #[arg(long)]
        size: usize,
        #[arg(long)]
        samples: usize,
        #[arg(long)]
        domain: Option<String>,
        #[arg(long)]
        socket: Option<PathBuf>,
    },
}

pub fn run(args: BenchArgs) -> Result<()> {
    if let Some((name, default)) = watched(&args.which) {
        let seconds = args.timeout_s.unwrap_or(default);
        if !(seconds.is_finite() && seconds > 0.0) {
            bail!("--timeout-s must be a positive number of seconds, got {seconds}");
        }
        watchdog::start(name, Duration::from_secs_f64(seconds))?;
    }
    let result = match args.which {
        BenchKind::Ipc { samples, json } => ipc::run(samples, json),
        BenchKind::Sim { seconds, json } => sim::run(seconds, json),
        BenchKind::Recorder {
            manifest,
            runs,
            json,
        } => recorder::run(&manifest, runs, json),
        BenchKind::Estimator {
            particles,
            steps,
            json,
        } => estimator::run(&particles, steps, json),
        BenchKind::Latency(args) => latency::main(&args),
        BenchKind::Bridge(args) => bridge::main(&args),
        BenchKind::All { output, samples } => all::run(samples, output.as_deref()),
        BenchKind::Stage(args) => transport::stage(args),
        BenchKind::Peer {
            transport,
            size,
            samples,
            domain,
            socket,
        } => ipc::peer(&transport, size, samples, domain, socket),
    };
    // Success or not, nothing of the bench outlives it.
    watchdog::finish();
    result
}

/// The name and default timeout (s) of a bench the watchdog guards; `None` for
/// the internal helper processes (they die with their bench). The defaults
/// are several times what each bench takes on a loaded 2-core machine.
fn watched(which: &BenchKind) -> Option<(&'static str, f64)> {
    // Nonsense arguments (a rate of 0) are the bench's to refuse, with its own
    // message: the timeout stays finite whatever they are.
    let finite = |s: f64| {
        if s.is_finite() {
            s.min(86_400.0)
        } else {
            600.0
        }
    };
    let (name, seconds) = match which {
        BenchKind::Ipc { samples, .. } => ("ipc", 120.0 + *samples as f64 * 0.01),
        BenchKind::Sim { seconds, .. } => ("sim", 120.0 + seconds),
        BenchKind::Recorder { runs, .. } => ("recorder", 120.0 + 120.0 * *runs as f64),
        BenchKind::Estimator {
            particles, steps, ..
        } => (
            "estimator",
            120.0 + particles.iter().sum::<usize>() as f64 * *steps as f64 * 1e-6,
        ),
        BenchKind::Latency(args) => ("latency", latency::timeout_s(args)),
        BenchKind::Bridge(args) => ("bridge", 120.0 + 20.0 * args.samples as f64 / args.rate_hz),
        BenchKind::All { samples, .. } => (
            "all",
            600.0 + latency::timeout_s(&latency::LatencyArgs::all(*samples)),
        ),
        BenchKind::Stage(_) | BenchKind::Peer { .. } => return None,
    };
    Some((name, finite(seconds)))
}
