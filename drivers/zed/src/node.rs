//! The `zed` node: receives detection datagrams on a UDP socket and publishes
//! `{robot}/leader_detection`, one message per accepted camera frame.
//!
//! Deadlines and safe action (docs/architecture.md §3, docs/protocols.md §5 item 3): a camera that
//! sends no frame for `camera_timeout_ms` — silence, or only grab-error
//! heartbeats — is stale; the node logs it once and publishes an empty detection
//! ("leader not seen") at once and then every timeout until frames return. A
//! consumer therefore never holds a detection older than one timeout as the
//! newest: the controller of chapter 4 starts its leader-loss behaviour
//! (Algorithm 4.2), the estimator of chapter 5 predicts without correcting. On
//! shutdown the node publishes one last empty detection for the same reason.
//!
//! The loop is its own, not `Runtime::run_loop`: that loop waits on iceoryx2
//! listeners only, and this node's one input is a socket. It blocks in
//! `recv_from` with a timeout up to the next staleness report (at most 100 ms),
//! so a datagram is handled as it arrives, and SIGINT/SIGTERM (a flag registered
//! here, besides the runtime's) end it within that time. Real time only: a camera
//! cannot run in lockstep.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use interfaces::msg::{Header, LeaderDetection};
use interfaces::runtime::{LoopExit, Mode, Runtime, RuntimeError};
use interfaces::topic::names;

use crate::adapter::{Adapter, Event, Reason, Rejection, StaleWatch, Staleness};
use crate::datagram::MAX_LEN;
use crate::params::{CameraView, ParamsError, ZedParams};

#[derive(Debug, thiserror::Error)]
pub enum ZedNodeError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("UDP socket {addr}: {action}: {source}")]
    Socket {
        addr: String,
        action: &'static str,
        source: std::io::Error,
    },
    #[error("the zed adapter runs in real-time stacks only (a camera cannot be lockstepped)")]
    Lockstep,
}

/// The longest the loop blocks before it looks at the stop flag.
const HOUSEKEEPING: Duration = Duration::from_millis(100);
/// The same rejection reason (or event kind) is logged at most this often.
const LOG_EVERY_NS: u64 = 5_000_000_000;
/// How often the counters are logged while anything changes.
const STATS_EVERY_NS: u64 = 10_000_000_000;

/// Runs the adapter for `robot` until a signal.
pub fn run(
    rt: &Runtime,
    params: &ZedParams,
    urdf: Option<CameraView>,
    robot: &str,
) -> Result<LoopExit, ZedNodeError> {
    if rt.mode() == Mode::Lockstep {
        return Err(ZedNodeError::Lockstep);
    }
    let config = params.config(urdf)?;
    let addr = params.bind_addr()?;
    let socket_error = |action, source| ZedNodeError::Socket {
        addr: addr.to_string(),
        action,
        source,
    };
    let socket = UdpSocket::bind(addr).map_err(|e| socket_error("bind", e))?;
    let local = socket
        .local_addr()
        .map_err(|e| socket_error("local address", e))?;
    let mut port = rt.publish(&names::LEADER_DETECTION.of(robot))?;
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, stop.clone())
            .map_err(|e| RuntimeError::Loop(format!("install signal handler: {e}")))?;
    }
    if !local.ip().is_loopback() {
        tracing::warn!(
            "bound to {local}, not loopback: any host that reaches this port can send detections"
        );
    }
    tracing::info!(
        "listening for detection datagrams on udp://{local} -> {}; camera at ({:.3} m, {:.3} m, {:.1} deg), range {:.2}-{:.2} m, fov {:.1} deg; stale after {} ms",
        port.topic(),
        config.mount.x,
        config.mount.y,
        config.mount.theta.to_degrees(),
        config.range_min_m,
        config.range_max_m,
        config.hfov_rad.to_degrees(),
        params.camera_timeout_ms,
    );
    rt.ready();

    let mut adapter = Adapter::new(config);
    let timeout_ns = params.camera_timeout_ms.saturating_mul(1_000_000);
    let mut watch = StaleWatch::new(timeout_ns, rt.now_ns());
    let mut buf = [0u8; MAX_LEN + 1]; // one byte more: a longer datagram shows as oversized
    let mut log = Throttle::default();
    let mut stats_due_ns = rt.now_ns().saturating_add(STATS_EVERY_NS);
    let mut reported = *adapter.counters();

    let exit = loop {
        if stop.load(Ordering::Relaxed) {
            break LoopExit::Signal;
        }
        let now = rt.now_ns();
        let wait = Duration::from_nanos(watch.due_ns().saturating_sub(now))
            .clamp(Duration::from_millis(1), HOUSEKEEPING);
        socket
            .set_read_timeout(Some(wait))
            .map_err(|e| socket_error("set the read timeout", e))?;
        match socket.recv_from(&mut buf) {
            Ok((n, from)) => {
                let now = rt.now_ns();
                match adapter.on_datagram(&buf[..n], now) {
                    Ok(accepted) => {
                        if accepted.camera_ok {
                            if watch.frame(now) {
                                tracing::info!("camera back: frames arrive again from {from}");
                            }
                        } else if log.allow(Kind::GrabError, now) {
                            tracing::warn!(
                                "the camera side reports a grab error (no image; {} so far)",
                                adapter.counters().grab_errors
                            );
                        }
                        if let Some(event) = accepted.event {
                            log_event(&event, &mut log, now);
                        }
                        port.publish(&accepted.detection)?;
                    }
                    Err(rejection) => log_rejection(&rejection, from, &adapter, &mut log, now),
                }
            }
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) => {}
            // An ICMP error of an earlier send (none are sent) or a transient
            // kernel condition: never a reason to stop receiving.
            Err(e) if matches!(e.kind(), ErrorKind::ConnectionRefused) => {}
            Err(e) => return Err(socket_error("receive", e)),
        }
        let now = rt.now_ns();
        match watch.poll(now) {
            Staleness::WentStale(empty) => {
                tracing::warn!(
                    "camera stale: no frame for {} ms; publishing \"leader not seen\" every {} ms until frames return",
                    params.camera_timeout_ms,
                    params.camera_timeout_ms
                );
                port.publish(&empty)?;
            }
            Staleness::StillStale(empty) => {
                port.publish(&empty)?;
            }
            Staleness::Fresh | Staleness::Quiet => {}
        }
        if now >= stats_due_ns {
            stats_due_ns = now.saturating_add(STATS_EVERY_NS);
            let c = *adapter.counters();
            if c != reported {
                log_counters(&adapter);
                reported = c;
            }
        }
    };
    // Safe action: nobody keeps a last detection of a leader we no longer watch.
    port.publish(&LeaderDetection::new(
        Header::new(rt.now_ns()),
        None,
        None,
        None,
        0.0,
    ))?;
    log_counters(&adapter);
    Ok(exit)
}

fn log_counters(adapter: &Adapter) {
    let c = adapter.counters();
    let r = |reason| c.rejected(reason);
    tracing::info!(
        "frames accepted {} (leader seen in {}), rejected {} [oversized {}, malformed {}, bad_checksum {}, unsupported_version {}, non_finite {}, out_of_range {}, stale {}, reordered {}, duplicate {}]; missed {}, re-associations {}, sender restarts {}, clock steps {}, grab errors {}",
        c.accepted,
        c.leader_seen,
        c.rejected_total(),
        r(Reason::Oversized),
        r(Reason::Malformed),
        r(Reason::BadChecksum),
        r(Reason::UnsupportedVersion),
        r(Reason::NonFinite),
        r(Reason::OutOfRange),
        r(Reason::Stale),
        r(Reason::Reordered),
        r(Reason::Duplicate),
        c.frames_missed,
        c.reassociations,
        c.sender_restarts,
        c.clock_steps,
        c.grab_errors,
    );
}

fn log_rejection(
    rejection: &Rejection,
    from: SocketAddr,
    adapter: &Adapter,
    log: &mut Throttle,
    now: u64,
) {
    let reason = rejection.reason();
    if log.allow(Kind::Rejected(reason), now) {
        tracing::warn!(
            "refused a datagram from {from} ({}: {rejection}); {} refused for this reason so far",
            reason.name(),
            adapter.counters().rejected(reason)
        );
    }
}

fn log_event(event: &Event, log: &mut Throttle, now: u64) {
    match *event {
        Event::SenderRestarted { seq, previous } => {
            tracing::info!("the sender restarted (frame {seq} after {previous})")
        }
        Event::CameraClockStepped { back_ns } => tracing::warn!(
            "the camera clock stepped back {:.3} s: clock mapping reset",
            back_ns as f64 / 1e9
        ),
        Event::FramesMissed { lost } => {
            if log.allow(Kind::Missed, now) {
                tracing::warn!("{lost} camera frame(s) never arrived");
            }
        }
        Event::Reassociated {
            from,
            to,
            distance_m,
        } => tracing::info!(
            "the leader's SDK id changed {from} -> {to}: re-associated by position ({distance_m:.2} m from where it was)"
        ),
        Event::LeaderForgotten { id } => {
            tracing::info!("leader (id {id}) unseen too long: the next detection starts afresh")
        }
    }
}

/// What the throttle limits.
#[derive(Debug, Clone, Copy)]
enum Kind {
    Rejected(Reason),
    GrabError,
    Missed,
}

/// At most one log line per kind per [`LOG_EVERY_NS`]: a flood of bad datagrams
/// must not become a flood of log lines (the counters keep the totals).
#[derive(Debug, Default)]
struct Throttle {
    last_ns: [Option<u64>; Reason::COUNT + 2],
}

impl Throttle {
    fn allow(&mut self, kind: Kind, now: u64) -> bool {
        let slot = match kind {
            Kind::Rejected(r) => r as usize,
            Kind::GrabError => Reason::COUNT,
            Kind::Missed => Reason::COUNT + 1,
        };
        match self.last_ns[slot] {
            Some(t) if now.saturating_sub(t) < LOG_EVERY_NS => false,
            _ => {
                self.last_ns[slot] = Some(now);
                true
            }
        }
    }
}
