//! `echelon`: launch, check, run and inspect a stack of echelon processes.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};
use echelon::{bench, introspect, manifest, node, registry, supervisor};
use interfaces::runtime::Domain;

/// Exit code for a manifest or argument the command refused (nothing started).
const EXIT_BAD_INPUT: u8 = 2;

#[derive(Debug, Parser)]
#[command(
    name = "echelon",
    version,
    about = "Multi-robot formation control: launch, check and inspect a stack"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Start every process of a manifest, supervise them, stop them in reverse order.
    Launch {
        /// The launch manifest (TOML).
        file: PathBuf,
        /// Record the stack to this MCAP file.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Override the manifest's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Override a manifest value, e.g. `--set process.ticker.params.rate_hz=5`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Run in this iceoryx2 domain instead of a fresh one.
        #[arg(long)]
        domain: Option<String>,
        /// Grace period between SIGINT and SIGKILL when stopping a process, ms.
        #[arg(long, default_value_t = 3000)]
        grace_ms: u64,
    },
    /// Validate a manifest without running anything.
    Check {
        file: PathBuf,
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Also print the topic graph: per domain and topic, who publishes and
        /// who subscribes.
        #[arg(long)]
        graph: bool,
    },
    /// Run one process of a stack (what `launch` does for each child).
    Node(node::NodeArgs),
    /// List the live topics of a running stack: type, publishers, subscribers, rate.
    Topics(introspect::TopicsArgs),
    /// Print the messages of a topic as they arrive.
    Echo(introspect::EchoArgs),
    /// Measure latency (medians and tails, beside a baseline, in one run).
    Bench(bench::BenchArgs),
    /// The leader curvatures the manifest's formation can hold (Theorems 5.1, 5.2).
    Flexibility {
        file: PathBuf,
        /// Leader speed, m/s [default: the leader's path cruise speed].
        #[arg(long)]
        leader_speed: Option<f64>,
    },
    /// Republish a recording into a stack, in lockstep; re-run a node on it.
    Replay(echelon::replay::ReplayArgs),
    /// The thesis's metrics and figures from a recording.
    Report {
        /// The recording (MCAP).
        run: PathBuf,
        /// Print JSON instead of the table.
        #[arg(long)]
        json: bool,
        /// Write the SVG figures into this folder.
        #[arg(long)]
        plots: Option<PathBuf>,
    },
}

/// Counts allocations, so every node can report its allocations per cycle
/// (`echelon bench latency`; docs/architecture.md §4).
#[global_allocator]
static ALLOCATOR: interfaces::runtime::alloc::CountingAllocator =
    interfaces::runtime::alloc::CountingAllocator;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Launch {
            file,
            record,
            seed,
            sets,
            domain,
            grace_ms,
        } => {
            let _span = interfaces::runtime::logging::init("launch");
            let mut sets = sets;
            if let Some(seed) = seed {
                sets.push(format!("seed={seed}"));
            }
            // First with the path as given, so errors name the file as the
            // user wrote it.
            if let Err(code) = load_checked(&file, &sets) {
                return code;
            }
            // Children get the resolved manifest as a file elsewhere: resolve
            // its paths against an absolute root first.
            let manifest = match std::path::absolute(&file)
                .map_err(|e| e.to_string())
                .and_then(|abs| {
                    manifest::load(&abs, &sets, &registry::kind_specs()).map_err(|e| e.to_string())
                }) {
                Ok(m) => m,
                Err(e) => {
                    eprintln!("echelon: {e}");
                    return ExitCode::from(EXIT_BAD_INPUT);
                }
            };
            let mut manifest = manifest;
            let recording = echelon::recording::plan(&mut manifest, record.as_deref());
            if let Some(path) = &recording
                && let Err(e) = check_record_path(path)
            {
                eprintln!("echelon: cannot record to {}: {e}", path.display());
                return ExitCode::from(EXIT_BAD_INPUT);
            }
            // Again as it will run: `--record` may have added a recorder.
            if let Err(e) = registry::check_stack(&manifest) {
                eprintln!("echelon: {e}");
                return ExitCode::from(EXIT_BAD_INPUT);
            }
            if let Some(path) = &recording
                && let Err(e) = echelon::recording::replace_earlier(path)
            {
                eprintln!("echelon: {e:#}");
                return ExitCode::FAILURE;
            }
            exit(launch(&manifest, domain, grace_ms, recording.as_deref()))
        }
        Command::Check { file, sets, graph } => {
            let m = match load_checked(&file, &sets) {
                Ok(m) => m,
                Err(code) => return code,
            };
            match echelon::flexibility::path_warning(&m) {
                Ok(Some(warning)) => {
                    eprintln!("echelon: warning: {}: {warning}", file.display())
                }
                Ok(None) => {}
                Err(e) => eprintln!(
                    "echelon: warning: {}: flexibility not checked: {}",
                    file.display(),
                    manifest::chain_text(&e)
                ),
            }
            match echelon::flexibility::slot_clearance_warnings(&m) {
                Ok(warnings) => {
                    for warning in warnings {
                        eprintln!("echelon: warning: {}: {warning}", file.display());
                    }
                }
                Err(e) => eprintln!(
                    "echelon: warning: {}: slot clearances not checked: {}",
                    file.display(),
                    manifest::chain_text(&e)
                ),
            }
            // Chapter 4: (4.10), (4.13), k_αo per leader_follower controller.
            for (process, report) in echelon::chapter4::conditions(&m) {
                for line in report.lines() {
                    println!("{process}: {line}");
                }
                for warning in report.warnings() {
                    eprintln!("echelon: warning: {}: {process}: {warning}", file.display());
                }
            }
            let nodes = match registry::stack_nodes(&m) {
                Ok(nodes) => nodes,
                Err(e) => {
                    eprintln!("echelon: {e}");
                    return ExitCode::from(EXIT_BAD_INPUT);
                }
            };
            if graph {
                print!("{}", manifest::stack::graph_text(&nodes));
            }
            println!(
                "{}: ok: stack {:?}, {} process(es) in start order: {}; shared memory: about {:.1} MiB",
                file.display(),
                m.name,
                m.processes.len(),
                m.processes
                    .iter()
                    .map(|p| p.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                manifest::stack::shared_memory_bytes(&nodes) as f64 / (1024.0 * 1024.0)
            );
            ExitCode::SUCCESS
        }
        Command::Node(args) => exit(node::run(args)),
        Command::Topics(args) => exit(introspect::topics(args)),
        Command::Echo(args) => exit(introspect::echo(args)),
        Command::Bench(args) => exit(bench::run(args)),
        Command::Replay(args) => exit(echelon::replay::run(args)),
        Command::Flexibility { file, leader_speed } => {
            match manifest::load(&file, &[], &registry::kind_specs()) {
                Ok(m) => exit(match echelon::flexibility::report(&m, leader_speed) {
                    Ok(Some(report)) => {
                        println!("{report}");
                        Ok(())
                    }
                    Ok(None) => Err(anyhow::anyhow!(
                        "{}: no follower has a `reference` slot",
                        file.display()
                    )),
                    Err(e) => Err(e),
                }),
                Err(e) => {
                    eprintln!("echelon: {e}");
                    ExitCode::from(EXIT_BAD_INPUT)
                }
            }
        }
        Command::Report { run, json, plots } => exit(report(&run, json, plots.as_deref())),
    }
}

/// Loads `file` with `sets` and checks the stack as a whole (`registry::check_stack`),
/// printing its warnings; on an error, prints it and gives the exit code.
fn load_checked(file: &std::path::Path, sets: &[String]) -> Result<manifest::Manifest, ExitCode> {
    let refuse = |e: &manifest::ManifestError| {
        eprintln!("echelon: {e}");
        ExitCode::from(EXIT_BAD_INPUT)
    };
    let m = manifest::load(file, sets, &registry::kind_specs()).map_err(|e| refuse(&e))?;
    let warnings = registry::check_stack(&m).map_err(|e| refuse(&e))?;
    for warning in warnings {
        eprintln!("echelon: warning: {warning}");
    }
    Ok(m)
}

/// The recording's path (`--record`, the recorder's `path`, or `runs/…`) must
/// be a file that can be created: not a directory or a device, below a
/// directory (the recorder creates the missing ones, as it does `runs/`), not
/// below a file. Checked before anything starts: a recorder that cannot open
/// its file fails only once the stack is up.
fn check_record_path(path: &std::path::Path) -> Result<()> {
    if let Ok(metadata) = std::fs::metadata(path) {
        anyhow::ensure!(
            metadata.is_file(),
            "it is {} (give the path of a file to record to, e.g. {}/run.mcap)",
            if metadata.is_dir() {
                "a directory"
            } else {
                "not a regular file"
            },
            path.display()
        );
    }
    let mut parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    while let Some(dir) = parent {
        match std::fs::metadata(dir) {
            Ok(metadata) if metadata.is_dir() => return Ok(()),
            Ok(_) => anyhow::bail!("{} is not a directory", dir.display()),
            Err(_) => parent = dir.parent().filter(|p| !p.as_os_str().is_empty()),
        }
    }
    Ok(())
}

fn launch(
    manifest: &manifest::Manifest,
    domain: Option<String>,
    grace_ms: u64,
    recording: Option<&std::path::Path>,
) -> Result<()> {
    let domain = match domain {
        Some(d) => Domain::new(&d)?,
        None => Domain::generate(&manifest.name),
    };
    // Said on stderr, first, so that tools (and tests) can find the stack.
    eprintln!("echelon: stack {:?} in domain {}", manifest.name, domain);
    if let Some(path) = recording {
        eprintln!("echelon: recording to {}", path.display());
    }
    let outcome =
        supervisor::run_stack(manifest, domain, std::time::Duration::from_millis(grace_ms))?;
    if let Some(path) = recording {
        summarise(path);
    }
    match outcome {
        supervisor::Outcome::Failed(why) => anyhow::bail!("stack failed: {why}"),
        other => {
            tracing::info!("stack ended: {other:?}");
            Ok(())
        }
    }
}

/// The end of a recorded run: the report's table, and the figures beside the
/// recording. A report that cannot be made is said, not fatal.
fn summarise(path: &std::path::Path) {
    match echelon::report::read(path) {
        Ok(recording) => {
            let summary = echelon::report::analyse(&recording);
            print!("{}", echelon::report::table(&summary));
            let dir = path.with_extension("plots");
            match echelon::report::plots(&recording, &summary, &dir) {
                Ok(_) => eprintln!(
                    "echelon: recording {}, figures in {}",
                    path.display(),
                    dir.display()
                ),
                Err(e) => eprintln!(
                    "echelon: could not write the figures: {}",
                    manifest::chain_text(&e)
                ),
            }
        }
        Err(e) => eprintln!("echelon: no report: {}", manifest::chain_text(&e)),
    }
}

fn report(run: &std::path::Path, json: bool, plots: Option<&std::path::Path>) -> Result<()> {
    let recording = echelon::report::read(run)?;
    let summary = echelon::report::analyse(&recording);
    if json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print!("{}", echelon::report::table(&summary));
    }
    if let Some(dir) = plots {
        for path in echelon::report::plots(&recording, &summary, dir)? {
            eprintln!("echelon: wrote {}", path.display());
        }
    }
    Ok(())
}

fn exit(result: Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("echelon: {}", manifest::chain_text(&e));
            ExitCode::FAILURE
        }
    }
}
