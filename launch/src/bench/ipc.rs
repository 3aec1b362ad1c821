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
use interfaces::runtime::{Domain, monotonic_ns};
use interfaces::topic::TopicName;
use serde::Serialize;

use super::stats::Percentiles;
use super::transport::{StampedMessage, stamped_message};
use super::watchdog::runtime;

// Pings: `stamps[0]` is when the peer received the previous message; when a
// message was handed to the transport is its `header.stamp_ns`. Round-trip
// number `id`, 0 while warming up.
stamped_message!(Ping64, 64, 1, "echelon/bench/Ping64/v1");
stamped_message!(Ping6k, 6144, 1, "echelon/bench/Ping6k/v1");

#[derive(Debug, Serialize)]
struct IpcRow {
    transport: &'static str,
    payload_bytes: usize,
    one_way_us: Percentiles,
}

pub fn run(samples: usize, json: bool) -> Result<()> {
    if samples == 0 {
        bail!("--samples must be at least 1");
    }
    let mut rows = Vec::new();
    for size in [Ping64::SIZE, Ping6k::SIZE] {
        super::watchdog::progress(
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

/// The wake-up floor: one-way latencies of a 64-byte ping-pong (notify, wake,
/// receive; nothing else), ns.
pub(crate) fn floor_wakeup_ns(round_trips: usize) -> Result<Vec<u64>> {
    iceoryx_pingpong::<Ping64>(round_trips)
}

fn spawn_peer(args: &[String]) -> Result<Child> {
    super::watchdog::spawn(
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

/// `echelon bench peer`: the echoing side of a ping-pong.
pub fn peer(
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
