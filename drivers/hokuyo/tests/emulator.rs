//! The driver against the UTM-30LX emulator, over a real pseudo-terminal and
//! a real TCP socket, for every fault the emulator can inject
//! (docs/protocols.md §1.14, §4.1; docs/architecture.md §7).
//!
//! Every test checks the same safety properties on what really went over the
//! wire (the emulator's record):
//! - every scan the driver handed out is a frame the emulator sent without a
//!   fault, value for value;
//! - device times and host stamps strictly increase;
//! - a scan's stamp is the emulator's true step-0 time within one scan period,
//!   and no scan is older than the stale bound when it is handed out;
//! - II was never sent while a stream ran;
//!
//! and then the fault-specific property (recovered, counted).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::{Duration, Instant};

use hokuyo::device::{Device, DeviceConfig, DeviceStats, Poll};
use hokuyo::emulator::{Emulator, EmulatorConfig, Fault, SentFrame, StartState};
use hokuyo::transport::Endpoint;
use interfaces::runtime::monotonic_ns;

/// A failure bound, never a waited-for time.
const TIMEOUT: Duration = Duration::from_secs(20);
const PERIOD_NS: i64 = 25_000_000;
/// Steps 0..=1080 at 25 ms / 1440 steps.
const ACQUISITION_NS: u64 = 1080 * 25_000_000 / 1440;

#[derive(Clone, Copy, Debug)]
enum Via {
    Pty,
    Tcp,
}

/// Deterministic ranges that differ per scan, with a "no object" code every
/// 100 steps.
fn fixture(k: u64, steps: &mut [u32]) {
    for (i, s) in steps.iter_mut().enumerate() {
        *s = if i % 100 == 7 {
            1
        } else {
            400 + ((k * 31 + i as u64 * 7) % 20_000) as u32
        };
    }
}

fn emulator(via: Via, config: EmulatorConfig) -> Emulator {
    match via {
        Via::Pty => Emulator::pty(config, Box::new(fixture)).unwrap(),
        Via::Tcp => Emulator::tcp(config, Box::new(fixture)).unwrap(),
    }
}

fn endpoint(emu: &Emulator) -> Endpoint {
    match (emu.path(), emu.address()) {
        (Some(path), _) => Endpoint::Serial {
            path: path.to_string_lossy().into_owned(),
            baud: 115_200,
        },
        (None, Some(addr)) => Endpoint::Tcp {
            address: addr.to_string(),
            connect_timeout: Duration::from_secs(1),
        },
        (None, None) => unreachable!(),
    }
}

fn config() -> DeviceConfig {
    DeviceConfig {
        backoff_min: Duration::from_millis(50),
        backoff_max: Duration::from_millis(400),
        ..DeviceConfig::default()
    }
}

/// A scan as the driver handed it out.
#[derive(Debug, Clone)]
struct Got {
    received_ns: u64,
    stamp_ns: u64,
    device_ms: u64,
    raw: u32,
    values: Vec<u32>,
}

struct Run {
    emu: Emulator,
    device: Device<Endpoint>,
    got: Vec<Got>,
}

impl Run {
    fn new(via: Via, emulator_config: EmulatorConfig) -> Run {
        let emu = emulator(via, emulator_config);
        let device = Device::new(endpoint(&emu), config(), monotonic_ns);
        Run {
            emu,
            device,
            got: Vec::new(),
        }
    }

    /// Polls the device until `done` holds (or the failure bound).
    fn until(&mut self, mut done: impl FnMut(&DeviceStats, &[Got]) -> bool) {
        let start = Instant::now();
        while !done(self.device.stats(), &self.got) {
            assert!(
                start.elapsed() < TIMEOUT,
                "condition not reached; stats {:?}, {} scans",
                self.device.stats(),
                self.got.len()
            );
            if self.device.poll(Duration::from_millis(20)) == Poll::Scan {
                let scan = self.device.scan();
                self.got.push(Got {
                    received_ns: monotonic_ns(),
                    stamp_ns: scan.stamp_ns,
                    device_ms: scan.device_ms,
                    raw: scan.raw_timestamp_ms,
                    values: scan.values.clone(),
                });
            }
        }
    }

    /// Scans until `n` more arrived.
    fn scans(&mut self, n: usize) {
        let target = self.got.len() + n;
        self.until(|_, got| got.len() >= target);
    }

    /// The properties every run must have (see the module docs).
    fn check(&self) {
        let frames = self.emu.frames();
        assert!(!self.got.is_empty());
        let mut errors = Vec::with_capacity(self.got.len());
        for pair in self.got.windows(2) {
            assert!(
                pair[1].device_ms > pair[0].device_ms,
                "device time not increasing: {:?} {:?}",
                self.device.stats(),
                (pair[0].raw, pair[1].raw)
            );
            assert!(pair[1].stamp_ns > pair[0].stamp_ns, "stamps not increasing");
        }
        for got in &self.got {
            let sent: Vec<&SentFrame> = frames
                .iter()
                .filter(|f| f.timestamp_ms == got.raw && f.values == got.values)
                .collect();
            assert!(
                !sent.is_empty(),
                "a scan the emulator never sent: {}",
                got.raw
            );
            assert!(
                sent.iter().any(|f| !f.faulty),
                "a faulty frame was published (time stamp {})",
                got.raw
            );
            // The stamp is never earlier than the truth (ms resolution of
            // the sensor clock) and never later than the data could have
            // been complete: beam 0 plus the acquisition of the window.
            let truth = sent.iter().find(|f| !f.faulty).unwrap();
            assert!(
                got.stamp_ns + 2_000_000 >= truth.step0_ns,
                "stamp {} ms before the true step-0 time",
                (truth.step0_ns - got.stamp_ns) as f64 / 1e6
            );
            assert!(got.stamp_ns + ACQUISITION_NS <= got.received_ns + 1_000_000);
            errors.push(got.stamp_ns as i64 - truth.step0_ns as i64);
            let age = got.received_ns.saturating_sub(truth.step0_ns);
            assert!(
                age < 200_000_000,
                "published {} ms after step 0: {got:?} sent {} ms after step 0, stamp {} ms after; {:?}",
                age / 1_000_000,
                (truth.sent_ns - truth.step0_ns) / 1_000_000,
                (got.stamp_ns as i64 - truth.step0_ns as i64) / 1_000_000,
                self.device.stats()
            );
        }
        // Accuracy: the median stamp error is within one scan period (the
        // minimum filter converges as soon as one frame arrives promptly).
        errors.sort_unstable();
        let median = errors[errors.len() / 2];
        assert!(
            median.abs() < PERIOD_NS,
            "median stamp error {} ms",
            median as f64 / 1e6
        );
        for command in self.emu.commands() {
            assert!(
                !(command.line == b"II" && command.while_streaming),
                "II sent while streaming"
            );
        }
    }
}

/// One test per link for each scenario.
macro_rules! over_pty_and_tcp {
    ($name:ident, $scenario:expr) => {
        mod $name {
            use super::*;
            #[test]
            fn pty() {
                ($scenario)(Via::Pty)
            }
            #[test]
            fn tcp() {
                ($scenario)(Via::Tcp)
            }
        }
    };
}

over_pty_and_tcp!(streams_genuine_scans_with_pp_read_at_connect, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(40);
    run.check();
    let params = run.device.params().unwrap();
    assert_eq!((params.dmin_mm, params.amax, params.afrt), (23, 1080, 540));
    assert_eq!(run.got[0].values.len(), 1081);
    let commands = run.emu.commands();
    let names: Vec<&[u8]> = commands.iter().map(|c| c.line.as_slice()).collect();
    assert!(names.starts_with(&[b"QT", b"PP"]), "{names:?}");
    assert!(names.contains(&&b"MD0000108001000"[..]));
    let stats = *run.device.stats();
    assert_eq!(
        (stats.bad_frames, stats.restarts, stats.connects),
        (0, 0, 1)
    );
});

over_pty_and_tcp!(bad_checksums_are_dropped_and_counted, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(10);
    run.emu.inject(Fault::BadChecksums(3));
    run.until(|s, _| s.bad_frames >= 3);
    run.scans(20);
    run.check();
    let faulty = run.emu.frames().iter().filter(|f| f.faulty).count();
    assert_eq!(faulty, 3);
});

over_pty_and_tcp!(truncated_lines_are_dropped_and_counted, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(10);
    run.emu.inject(Fault::TruncatedLines(2));
    run.until(|s, _| s.bad_frames >= 2);
    run.scans(20);
    run.check();
});

over_pty_and_tcp!(repeated_errors_restart_the_stream, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(10);
    run.emu.inject(Fault::BadChecksums(6));
    run.until(|s, _| s.restarts >= 1);
    run.scans(20);
    run.check();
    // The restart stopped the stream before it asked for the status.
    let commands = run.emu.commands();
    let after_first_md = commands
        .iter()
        .skip_while(|c| !c.line.starts_with(b"MD"))
        .skip(1);
    let lines: Vec<&[u8]> = after_first_md.map(|c| c.line.as_slice()).collect();
    let qt = lines.iter().position(|l| *l == b"QT").unwrap();
    assert!(lines[qt..].iter().any(|l| l.starts_with(b"MD")));
});

over_pty_and_tcp!(silence_restarts_then_reconnects_and_recovers, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(10);
    let before = run.got.len();
    run.emu.inject(Fault::Silence(Duration::from_millis(1500)));
    run.until(|s, _| s.timeouts >= 1 && s.connects >= 2);
    run.scans(20);
    run.check();
    // Nothing was published from the silent stretch: the emulator sent
    // nothing, so every scan after it is a frame sent after it.
    assert!(run.got.len() >= before + 20);
    assert!(run.device.stats().timeouts >= 1);
});

over_pty_and_tcp!(a_stuck_timestamp_is_never_published_twice, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(10);
    run.emu.inject(Fault::StuckTimestamp(3));
    run.until(|s, _| s.stuck_timestamps >= 3);
    run.scans(20);
    run.check();
});

over_pty_and_tcp!(time_stays_monotonic_across_the_24_bit_wrap, |via| {
    let config = EmulatorConfig {
        timer_start_ms: (1 << 24) - 600,
        ..EmulatorConfig::default()
    };
    let mut run = Run::new(via, config);
    run.until(|_, got| got.iter().any(|g| g.raw < 10_000) && got.len() >= 40);
    run.check();
    let first = &run.got[0];
    assert!(first.raw > (1 << 24) - 1000, "started before the wrap");
    for g in &run.got {
        // The unwrapped time counts on past 2^24.
        let unwrapped = first.device_ms + u64::from(g.raw.wrapping_sub(first.raw) & 0xFF_FFFF);
        assert_eq!(g.device_ms, unwrapped);
    }
    assert!(run.got.last().unwrap().device_ms >= 1 << 24);
    assert_eq!(run.device.stats().clock_warps, 0);
});

over_pty_and_tcp!(replies_while_streaming_are_ignored, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(10);
    run.emu.inject(Fault::RepliesWhileStreaming(5));
    run.until(|s, _| s.foreign_replies >= 5);
    run.scans(20);
    run.check();
    assert_eq!(run.device.stats().restarts, 0, "not errors");
});

over_pty_and_tcp!(a_disconnect_is_survived_with_pp_read_again, |via| {
    let mut run = Run::new(via, EmulatorConfig::default());
    run.scans(10);
    run.emu
        .inject(Fault::Disconnect(Duration::from_millis(700)));
    run.until(|s, _| s.connects >= 2);
    run.scans(20);
    run.check();
    let stats = *run.device.stats();
    assert!(stats.link_losses + stats.timeouts >= 1, "{stats:?}");
    assert!(run.emu.connections() >= 2);
    let pp = run
        .emu
        .commands()
        .iter()
        .filter(|c| c.line == b"PP")
        .count();
    assert!(pp as u64 >= stats.connects, "PP at every connect");
});

over_pty_and_tcp!(a_stream_left_running_is_stopped_by_the_probe, |via| {
    let config = EmulatorConfig {
        start: StartState::Streaming,
        ..EmulatorConfig::default()
    };
    let mut run = Run::new(via, config);
    run.scans(20);
    run.check();
    assert_eq!(run.device.stats().streams_found_running, 1);
});

over_pty_and_tcp!(time_adjust_mode_is_left_by_the_probe, |via| {
    let config = EmulatorConfig {
        start: StartState::TimeAdjust,
        ..EmulatorConfig::default()
    };
    let mut run = Run::new(via, config);
    run.scans(20);
    run.check();
    assert_eq!(run.device.stats().time_adjust_recoveries, 1);
    assert!(run.emu.commands().iter().any(|c| c.line == b"TM2"));
});

over_pty_and_tcp!(a_scip1_sensor_is_switched_to_scip2, |via| {
    let config = EmulatorConfig {
        start: StartState::Scip1,
        ..EmulatorConfig::default()
    };
    let mut run = Run::new(via, config);
    run.scans(20);
    run.check();
    assert_eq!(run.device.stats().scip1_recoveries, 1);
    assert!(run.emu.commands().iter().any(|c| c.line == b"SCIP2.0"));
});

/// The angle window from the URDF limits the MD request, and `stop` ends the
/// stream with QT.
#[test]
fn the_angle_window_limits_the_request_and_stop_sends_qt() {
    let emu = emulator(Via::Pty, EmulatorConfig::default());
    let config = DeviceConfig {
        angle_min_rad: Some(-90f64.to_radians()),
        angle_max_rad: Some(90f64.to_radians()),
        cluster: 2,
        ..config()
    };
    let mut device = Device::new(endpoint(&emu), config, monotonic_ns);
    let start = Instant::now();
    while device.poll(Duration::from_millis(20)) != Poll::Scan {
        assert!(start.elapsed() < TIMEOUT);
    }
    let request = device.request();
    assert_eq!((request.start, request.end, request.cluster), (180, 900, 2));
    assert_eq!(device.scan().values.len(), 361);
    assert_eq!(device.scan().first_step, 180);
    device.stop();
    assert!(!device.is_streaming());
    assert_eq!(emu.commands().last().unwrap().line, b"QT");
}
