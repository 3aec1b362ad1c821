//! `echelon bench bridge`: the one-way latency of a topic crossing between two
//! computers' stacks through their bridges (docs/architecture.md §9), on loopback: iceoryx2
//! in domain A → bridge A → Zenoh over TCP → bridge B → iceoryx2 in domain B.
//! The baseline, measured in the same run, is the same message on one
//! iceoryx2 hop in one domain.
//!
//! The bridges run as a real stack (`echelon launch` of a two-bridge manifest,
//! one bridge in a sub-domain); this process publishes `leader/base` in
//! domain A and receives it in domain B. One message in flight at a time, at a
//! fixed rate; the latency is CLOCK_MONOTONIC from before the publish to
//! after the receive, so it holds on one machine only.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use interfaces::msg::{BaseState, Header};
use interfaces::runtime::{Domain, Subscription, monotonic_ns};
use interfaces::topic::names;
use serde::Serialize;

use crate::bench::{Percentiles, runtime};

#[derive(Debug, Clone, clap::Args)]
pub struct BridgeArgs {
    /// Measured messages (each way of the comparison).
    #[arg(long, default_value_t = 5_000)]
    pub samples: usize,
    /// Messages per second.
    #[arg(long, default_value_t = 500.0)]
    pub rate_hz: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct BridgeBench {
    pub payload_bytes: usize,
    pub rate_hz: f64,
    /// leader/base from domain A to domain B through two bridges and Zenoh.
    pub bridged_one_way_us: Percentiles,
    /// The same message on one iceoryx2 hop in one domain.
    pub direct_one_way_us: Percentiles,
    /// Messages that did not arrive within 1 s.
    pub lost: usize,
}

const MESSAGE_TIMEOUT: Duration = Duration::from_secs(1);
const SETUP_TIMEOUT: Duration = Duration::from_secs(30);

fn manifest_text(port: u16) -> String {
    format!(
        r#"name = "bench-bridge"
mode = "realtime"

[process.bridge-a]
kind = "bridge"
[process.bridge-a.params]
name = "a"
listen = ["tcp/127.0.0.1:{port}"]
export = ["leader/base"]

[process.bridge-b]
kind = "bridge"
domain = "b"
after = ["bridge-a"]
[process.bridge-b.params]
name = "b"
connect = ["tcp/127.0.0.1:{port}"]
import = [{{ from = "a", topics = ["leader/base"] }}]
"#
    )
}

/// The stack of the two bridges, stopped (SIGINT, then reaped) when dropped.
struct Bridges(Child);

impl Drop for Bridges {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child's pid; no memory is involved.
        unsafe {
            libc::kill(self.0.id() as libc::pid_t, libc::SIGINT);
        }
        let _ = self.0.wait();
    }
}

pub fn run(args: &BridgeArgs) -> Result<BridgeBench> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0 && args.rate_hz <= 10_000.0) {
        bail!("--rate-hz must be in (0, 10000], got {}", args.rate_hz);
    }
    let dir = std::env::temp_dir().join(format!("echelon-bench-bridge-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    crate::bench_watchdog::progress(
        "bridge",
        &format!(
            "{} samples through two bridges at {} Hz",
            args.samples, args.rate_hz
        ),
    );
    let result = measure(args, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn measure(args: &BridgeArgs, dir: &Path) -> Result<BridgeBench> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .context("find a free loopback port")?
        .port();
    let file = dir.join("bridges.toml");
    std::fs::write(&file, manifest_text(port))
        .with_context(|| format!("write {}", file.display()))?;
    let log_path = dir.join("bridges.log");
    let log = std::fs::File::create(&log_path)
        .with_context(|| format!("create {}", log_path.display()))?;
    let domain = Domain::generate("bench-bridge");
    let far = domain.sub("b")?;
    let child = crate::bench_watchdog::spawn(
        Command::new(std::env::current_exe()?)
            .arg("launch")
            .arg(&file)
            .arg("--domain")
            .arg(domain.name())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log),
    )
    .context("start the bridges")?;
    let _bridges = Bridges(child);

    let near_rt = runtime(&domain, "bench-bridge-source")?;
    let far_rt = runtime(&far, "bench-bridge-sink")?;
    let topic = names::BASE.of("leader");
    let mut source = near_rt.publish(&topic)?;
    let direct = near_rt.subscribe(&topic)?;
    let bridged = far_rt.subscribe(&topic)?;

    // Wait until the far side has the bridge's publisher and a message crosses.
    let deadline = Instant::now() + SETUP_TIMEOUT;
    loop {
        let (seq, stamp) = (source.next_seq(), monotonic_ns());
        source.publish(&stamped(stamp))?;
        if receive(&bridged, seq, stamp)?.is_some() {
            break;
        }
        if Instant::now() >= deadline {
            let log = std::fs::read_to_string(&log_path).unwrap_or_default();
            bail!(
                "no message crossed the bridges within {} s; their log:\n{log}",
                SETUP_TIMEOUT.as_secs()
            );
        }
    }
    let _ = direct.for_each(|_| {})?;

    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let warmup = (args.rate_hz as usize / 2).max(10);
    let mut lost = 0;
    let mut series = |through: &Subscription<BaseState>, other: &Subscription<BaseState>| {
        let mut times = Vec::with_capacity(args.samples);
        let mut next = Instant::now();
        let mut sent = 0usize;
        while times.len() < args.samples {
            next += period;
            let (seq, stamp) = (source.next_seq(), monotonic_ns());
            source.publish(&stamped(stamp))?;
            match receive(through, seq, stamp)? {
                Some(ns) if sent >= warmup => times.push(ns),
                Some(_) => {}
                None => lost += 1,
            }
            other.for_each(|_| {})?;
            sent += 1;

            if let Some(pause) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(pause);
            }
        }
        Ok::<_, anyhow::Error>(times)
    };
    let mut direct_ns = series(&direct, &bridged)?;
    let mut bridged_ns = series(&bridged, &direct)?;
    Ok(BridgeBench {
        payload_bytes: size_of::<BaseState>(),
        rate_hz: args.rate_hz,
        bridged_one_way_us: Percentiles::of(&mut bridged_ns),
        direct_one_way_us: Percentiles::of(&mut direct_ns),
        lost,
    })
}

fn stamped(stamp_ns: u64) -> BaseState {
    let mut state = BaseState::default();
    state.header = Header::new(stamp_ns);
    state
}

/// Waits for message `seq` (sent at `stamp`) on `input`; its one-way latency,
/// ns. By sequence number: the header's seq travels unchanged.
fn receive(input: &Subscription<BaseState>, seq: u64, stamp: u64) -> Result<Option<u64>> {
    let start = Instant::now();
    loop {
        let mut arrived = None;
        input.for_each(|m| {
            if m.header.seq == seq {
                arrived = Some(monotonic_ns());
            }
        })?;
        if let Some(at) = arrived {
            return Ok(Some(at.saturating_sub(stamp)));
        }
        let left = MESSAGE_TIMEOUT.saturating_sub(start.elapsed());
        if left.is_zero() {
            return Ok(None);
        }
        input.wait_for_wakeup(left)?;
    }
}

pub fn table(b: &BridgeBench) -> String {
    let row = |name: &str, p: &Percentiles| {
        format!(
            "| {name} | {:.1} | {:.1} | {:.1} | {} |\n",
            p.p50, p.p99, p.max, p.samples
        )
    };
    let mut out = format!(
        "One-way latency of `leader/base` ({} B) at {} Hz, µs; {} lost.\n\n| path | p50 | p99 | max | samples |\n|---|---|---|---|---|\n",
        b.payload_bytes, b.rate_hz, b.lost
    );
    out += &row(
        "domain A → bridge → Zenoh (TCP loopback) → bridge → domain B",
        &b.bridged_one_way_us,
    );
    out += &row(
        "one iceoryx2 hop, one domain (baseline)",
        &b.direct_one_way_us,
    );
    out += &format!(
        "\nBridged over direct: p50 {:.1}×, p99 {:.1}×.\n",
        b.bridged_one_way_us.p50 / b.direct_one_way_us.p50,
        b.bridged_one_way_us.p99 / b.direct_one_way_us.p99
    );
    out
}

pub fn main(args: &BridgeArgs) -> Result<()> {
    crate::bench::print_result(args.json, &run(args)?, table)
}
