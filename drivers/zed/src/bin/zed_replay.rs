//! `zed-replay [ADDR] [RATE_HZ] [SECONDS]`: sends a leader driving a circle 2.5 m
//! in front of the camera to a `zed` adapter at ADDR (default 127.0.0.1:5560),
//! at RATE_HZ (default 30) for SECONDS (default: until interrupted), one
//! datagram per frame as the camera-side sender would. For trying the adapter
//! without a camera:
//!
//!   cargo run -p zed --features test-support --bin zed-replay -- 127.0.0.1:5560

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use anyhow::Context;
use zed::datagram::Frame;
use zed::replay::{CircleTrajectory, ReplaySender, camera_clock_ns};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let to: SocketAddr = args
        .next()
        .unwrap_or_else(|| "127.0.0.1:5560".to_owned())
        .parse()
        .context("ADDR: expected IP:PORT")?;
    let rate_hz: f64 = match args.next() {
        Some(r) => r.parse().context("RATE_HZ: expected a number")?,
        None => 30.0,
    };
    anyhow::ensure!(rate_hz > 0.0 && rate_hz <= 1000.0, "RATE_HZ in (0, 1000]");
    let seconds: Option<f64> = args
        .next()
        .map(|s| s.parse().context("SECONDS: expected a number"))
        .transpose()?;
    let mut sender = ReplaySender::new(to).with_context(|| format!("a socket towards {to}"))?;
    let trajectory = CircleTrajectory {
        center_m: [2.5, 0.0],
        radius_m: 0.5,
        rate_radps: 0.3,
        z_m: 0.0,
        id: 1,
    };
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let start = Instant::now();
    let mut next = start;
    for seq in 0u32.. {
        let t_s = start.elapsed().as_secs_f64();
        if seconds.is_some_and(|end| t_s >= end) {
            break;
        }
        let stamp = camera_clock_ns();
        let mut frame = Frame::new(seq, stamp, camera_clock_ns());
        frame
            .push(trajectory.object_at(t_s))
            .context("one object always fits")?;
        sender.send_frame(&frame).context("send")?;
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    Ok(())
}
