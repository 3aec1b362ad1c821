//! `echelon bench ipc`: one-way latency of a message between two processes that
//! block until woken (no busy polling), over iceoryx2 (publish + notify, WaitSet
//! wake-up, zero-copy receive) beside a Unix-domain-socket ping-pong, in the same
//! run, for a 64-byte and a 6 KB (one laser scan) payload.
//!
//! Both processes stamp `CLOCK_MONOTONIC`, which is one clock for the whole
//! machine, so every sample is a true one-way latency (send call → data in the
//! receiver's hands), not half a round trip. Benchmarks report medians and tails
//! on a shared machine; they are never asserted in tests.

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use interfaces::ZeroCopySend;
use interfaces::runtime::{Domain, Mode, RealtimeSettings, Runtime, RuntimeConfig, monotonic_ns};
use interfaces::topic::TopicName;
use serde::Serialize;

use crate::bench_transport::{StampedMessage, stamped_message};

// Pings: `stamps[0]` is when the peer received the previous message; when a
// message was handed to the transport is its `header.stamp_ns`. Round-trip
// number `id`, 0 while warming up.
stamped_message!(Ping64, 64, 1, "echelon/bench/Ping64/v1");
stamped_message!(Ping6k, 6144, 1, "echelon/bench/Ping6k/v1");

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
        #[arg(long, default_value_os_t = crate::bench_recorder::default_manifest())]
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
    Latency(crate::bench_latency::LatencyArgs),
    /// One-way latency of a topic through two bridges and Zenoh on loopback
    /// (two computers' stacks on one machine), beside one iceoryx2 hop.
    Bridge(crate::bench_bridge::BridgeArgs),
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
    Stage(crate::bench_transport::StageArgs),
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

/// Prints `value` as pretty JSON, or as its `table`.
pub(crate) fn print_result<T: Serialize>(
    json: bool,
    value: &T,
    table: fn(&T) -> String,
) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(value)?);
    } else {
        print!("{}", table(value));
    }
    Ok(())
}

/// Latency percentiles of one series, µs.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
    pub samples: usize,
}

impl Percentiles {
    pub fn of(samples_ns: &mut [u64]) -> Percentiles {
        samples_ns.sort_unstable();
        let at = |q: f64| -> f64 {
            if samples_ns.is_empty() {
                return f64::NAN;
            }
            let i = ((samples_ns.len() as f64 - 1.0) * q).round() as usize;
            samples_ns[i.min(samples_ns.len() - 1)] as f64 / 1000.0
        };
        Percentiles {
            p50: at(0.5),
            p99: at(0.99),
            p999: at(0.999),
            max: at(1.0),
            samples: samples_ns.len(),
        }
    }
}

#[derive(Debug, Serialize)]
struct IpcRow {
    transport: &'static str,
    payload_bytes: usize,
    one_way_us: Percentiles,
}

pub fn run(args: BenchArgs) -> Result<()> {
    if let Some((name, default)) = watched(&args.which) {
        let seconds = args.timeout_s.unwrap_or(default);
        if !(seconds.is_finite() && seconds > 0.0) {
            bail!("--timeout-s must be a positive number of seconds, got {seconds}");
        }
        crate::bench_watchdog::start(name, Duration::from_secs_f64(seconds))?;
    }
    match args.which {
        BenchKind::Ipc { samples, json } => ipc(samples, json),
        BenchKind::Sim { seconds, json } => crate::bench_sim::run(seconds, json),
        BenchKind::Recorder {
            manifest,
            runs,
            json,
        } => crate::bench_recorder::run(&manifest, runs, json),
        BenchKind::Estimator {
            particles,
            steps,
            json,
        } => {
            crate::bench_watchdog::progress("estimator", &format!("{particles:?} particles"));
            let rows = estimator_rows(&particles, steps);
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
        BenchKind::Latency(args) => crate::bench_latency::main(&args),
        BenchKind::Bridge(args) => crate::bench_bridge::main(&args),
        BenchKind::All { output, samples } => crate::bench_all::run(samples, output.as_deref()),
        BenchKind::Stage(args) => crate::bench_transport::stage(args),
        BenchKind::Peer {
            transport,
            size,
            samples,
            domain,
            socket,
        } => peer(&transport, size, samples, domain, socket),
    }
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
        BenchKind::Latency(args) => ("latency", crate::bench_latency::timeout_s(args)),
        BenchKind::Bridge(args) => ("bridge", 120.0 + 20.0 * args.samples as f64 / args.rate_hz),
        BenchKind::All { samples, .. } => (
            "all",
            600.0
                + crate::bench_latency::timeout_s(&crate::bench_latency::LatencyArgs::all(
                    *samples,
                )),
        ),
        BenchKind::Stage(_) | BenchKind::Peer { .. } => return None,
    };
    Some((name, finite(seconds)))
}

fn ipc(samples: usize, json: bool) -> Result<()> {
    if samples == 0 {
        bail!("--samples must be at least 1");
    }
    let mut rows = Vec::new();
    for size in [Ping64::SIZE, Ping6k::SIZE] {
        crate::bench_watchdog::progress(
            "ipc",
            &format!("{size} B over iceoryx2, then a Unix socket"),
        );
        let mut iox = match size {
            64 => iceoryx_pingpong::<Ping64>(samples)?,
            _ => iceoryx_pingpong::<Ping6k>(samples)?,
        };
        rows.push(IpcRow {
            transport: "iceoryx2",
            payload_bytes: size,
            one_way_us: Percentiles::of(&mut iox),
        });
        let mut uds = uds_pingpong(size, samples)?;
        rows.push(IpcRow {
            transport: "unix-socket",
            payload_bytes: size,
            one_way_us: Percentiles::of(&mut uds),
        });
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!(
            "one-way latency between two processes, blocking wake-up, {samples} round trips each"
        );
        println!(
            "{:<12} {:>8} {:>10} {:>10} {:>10} {:>10}",
            "transport", "bytes", "p50 µs", "p99 µs", "p99.9 µs", "max µs"
        );
        for r in &rows {
            let p = &r.one_way_us;
            println!(
                "{:<12} {:>8} {:>10.1} {:>10.1} {:>10.1} {:>10.1}",
                r.transport, r.payload_bytes, p.p50, p.p99, p.p999, p.max
            );
        }
        for pair in rows.chunks(2) {
            if let [iox, uds] = pair {
                println!(
                    "{} B: unix-socket p50 / iceoryx2 p50 = {:.2}",
                    iox.payload_bytes,
                    uds.one_way_us.p50 / iox.one_way_us.p50
                );
            }
        }
    }
    Ok(())
}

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

/// The wake-up floor: one-way latencies of a 64-byte ping-pong (notify, wake,
/// receive; nothing else), ns.
pub(crate) fn floor_wakeup_ns(round_trips: usize) -> Result<Vec<u64>> {
    iceoryx_pingpong::<Ping64>(round_trips)
}

fn spawn_peer(args: &[String]) -> Result<Child> {
    crate::bench_watchdog::spawn(
        Command::new(std::env::current_exe()?)
            .arg("bench")
            .arg("peer")
            .args(args)
            .stdin(Stdio::null()),
    )
    .context("start the bench peer")
}

fn iceoryx_pingpong<T: StampedMessage<1>>(samples: usize) -> Result<Vec<u64>> {
    let domain = Domain::generate("bench");
    let rt = runtime(&domain, "bench")?;
    let ping_topic = TopicName::<T>::new("bench/ping");
    let pong_topic = TopicName::<T>::new("bench/pong");
    let mut ping = rt.publish(&ping_topic)?;
    let pong = rt.subscribe(&pong_topic)?;
    let mut peer = spawn_peer(&[
        "iceoryx2".into(),
        "--size".into(),
        T::SIZE.to_string(),
        "--samples".into(),
        samples.to_string(),
        "--domain".into(),
        domain.name().into(),
    ])?;
    // The peer is ready when it answers; ping until it does.
    let mut message = T::zeroed();
    loop {
        ping.publish(&message)?;
        if pong.wait_for_wakeup(Duration::from_millis(50))? && pong.latest()?.is_some() {
            break;
        }
        if peer.try_wait()?.is_some() {
            bail!("the bench peer exited early");
        }
    }
    let mut latencies = Vec::with_capacity(samples * 2);
    for id in 1..=samples as u64 {
        message.set_id(id);
        message.stamps_mut()[0] = 0;
        message.header_mut().stamp_ns = monotonic_ns();
        ping.publish(&message)?;
        let reply = loop {
            if !pong.wait_for_wakeup(Duration::from_secs(5))? {
                bail!("the bench peer stopped answering");
            }
            // Late answers to warm-up pings are skipped by their id.
            if let Some(reply) = pong.latest()?.filter(|r| r.id() == id) {
                break reply;
            }
        };
        let now = monotonic_ns();
        let (peer_received, peer_sent) = (reply.stamps()[0], reply.header().stamp_ns);
        latencies.push(peer_received.saturating_sub(message.header().stamp_ns));
        latencies.push(now.saturating_sub(peer_sent));
    }
    let _ = peer.wait();
    drop((ping, pong, rt));
    let _ = domain.remove_resources();
    Ok(latencies)
}

fn uds_pingpong(size: usize, samples: usize) -> Result<Vec<u64>> {
    let path = std::env::temp_dir().join(format!("echelon-bench-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).context("bind the bench socket")?;
    let mut peer = spawn_peer(&[
        "uds".into(),
        "--size".into(),
        size.to_string(),
        "--samples".into(),
        samples.to_string(),
        "--socket".into(),
        path.display().to_string(),
    ])?;
    let (mut stream, _) = listener.accept().context("accept the bench peer")?;
    let mut buf = vec![0u8; size];
    let mut latencies = Vec::with_capacity(samples * 2);
    for _ in 0..samples {
        let sent = monotonic_ns();
        buf[8..16].copy_from_slice(&sent.to_le_bytes());
        stream.write_all(&buf)?;
        stream.read_exact(&mut buf)?;
        let now = monotonic_ns();
        let peer_received = u64::from_le_bytes(buf[0..8].try_into()?);
        let peer_sent = u64::from_le_bytes(buf[8..16].try_into()?);
        latencies.push(peer_received.saturating_sub(sent));
        latencies.push(now.saturating_sub(peer_sent));
    }
    let _ = peer.wait();
    let _ = std::fs::remove_file(&path);
    Ok(latencies)
}

/// A bench process's membership of `domain`, in real time.
pub(crate) fn runtime(domain: &Domain, name: &str) -> Result<Runtime> {
    crate::bench_watchdog::register_domain(domain);
    Ok(Runtime::start(RuntimeConfig {
        name: name.to_owned(),
        domain: domain.clone(),
        mode: Mode::Realtime,
        realtime: RealtimeSettings::default(),
    })?)
}

fn peer(
    transport: &str,
    size: usize,
    samples: usize,
    domain: Option<String>,
    socket: Option<PathBuf>,
) -> Result<()> {
    match transport {
        "iceoryx2" => {
            let domain = Domain::new(domain.as_deref().unwrap_or_default())?;
            match size {
                64 => iceoryx_peer::<Ping64>(&domain, samples),
                _ => iceoryx_peer::<Ping6k>(&domain, samples),
            }
        }
        "uds" => {
            let path = socket.context("--socket is required for uds")?;
            let mut stream = UnixStream::connect(&path).context("connect to the bench socket")?;
            let mut buf = vec![0u8; size];
            for _ in 0..samples {
                stream.read_exact(&mut buf)?;
                let received = monotonic_ns();
                buf[0..8].copy_from_slice(&received.to_le_bytes());
                buf[8..16].copy_from_slice(&monotonic_ns().to_le_bytes());
                stream.write_all(&buf)?;
            }
            Ok(())
        }
        other => bail!("unknown transport {other:?}"),
    }
}

fn iceoryx_peer<T: StampedMessage<1>>(domain: &Domain, samples: usize) -> Result<()> {
    let rt = runtime(domain, "bench-peer")?;
    let ping = rt.subscribe(&TopicName::<T>::new("bench/ping"))?;
    let mut pong = rt.publish(&TopicName::<T>::new("bench/pong"))?;
    // Warm-up pings (id 0) are answered too, but only real ones count.
    let mut answered = 0;
    while answered < samples {
        ping.wait_for_wakeup(Duration::from_secs(10))?;
        let mut latest = None;
        ping.for_each(|m| latest = Some(*m))?;
        let Some(mut message) = latest else { continue };
        let received = monotonic_ns();
        let real = message.id() != 0;
        message.stamps_mut()[0] = received;
        message.header_mut().stamp_ns = monotonic_ns();
        pong.publish(&message)?;
        if real {
            answered += 1;
        }
    }
    Ok(())
}
