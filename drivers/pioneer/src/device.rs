//! The ARCOS connection state machine and its fail-safe (docs/protocols.md
//! §2.5, §2.8, §2.9, §4.2, §5).
//!
//! [`Device::poll`] is called often (every few ms) by the node and never blocks
//! for long: it opens the link, runs the handshake (SYNC0/1/2 with recovery from
//! a session left open, OPEN, CONFIG, optional HOSTBAUD, parameters, ENABLE),
//! then reads SIPs into [`Measurement`]s and sends VEL + RVEL (never VEL2,
//! docs/protocols.md §2.3) or PULSE.
//!
//! Safety, in order of precedence:
//! - a command older than `cmd_timeout` (0.5 s, shorter than the firmware
//!   watchdog read from CONFIG) is replaced by a stop, sent at once; stale
//!   velocities are never re-sent (docs/protocols.md §4.2 item 1);
//! - any fault (silence, a vanished device, a burst of bad checksums, a write
//!   error) first sends VEL 0 + RVEL 0, then drops the link and reconnects from
//!   scratch with back-off (docs/protocols.md §5 items 4 and 6);
//! - [`Device::shutdown`] sends VEL 0 + RVEL 0, ENABLE 0, then CLOSE, as ARIA's
//!   `disconnect()` does (docs/protocols.md §2.9).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use interfaces::geometry::{Pose2, wrap_angle};
use interfaces::robot_model::{BodyVelocity, WheelSpeeds};

use crate::codec::{
    Arg, Frame, Framer, Packet, RobotConfig, RobotIdentity, Sip, cmd, host_baud_index, packet_type,
    wrap15_delta,
};
use crate::transport::{self, Endpoint, Link, LinkError};

/// Command limits and accelerations (SI units; converted to ARCOS units here).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    pub v_max_mps: f64,
    pub omega_max_radps: f64,
    pub trans_accel_mps2: f64,
    pub trans_decel_mps2: f64,
    pub rot_accel_radps2: f64,
    pub rot_decel_radps2: f64,
}

/// Everything the state machine is configured with (from the node's params).
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceConfig {
    pub endpoint: Endpoint,
    pub switch_baud: Option<u32>,
    pub cmd_timeout: Duration,
    pub silence_timeout: Duration,
    pub reply_timeout: Duration,
    pub reconnect_backoff: Duration,
    pub reconnect_backoff_max: Duration,
    pub max_bad_checksums: u32,
    pub checksum_window: Duration,
    pub enable_motors: bool,
    pub limits: MotionLimits,
}

/// Conversion factors chosen by the robot's subtype (docs/protocols.md §2.7,
/// ARIA `params/<subtype>.p`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotParams {
    /// mm per position unit.
    pub dist_conv: f64,
    /// rad per heading unit.
    pub angle_conv: f64,
    /// (mm/s) per wheel-speed unit.
    pub vel_conv: f64,
    /// ω = (R − L)/2 × DiffConvFactor (rad/s from mm/s), when the SIP has no ROTVEL.
    pub diff_conv: f64,
    /// MaxVelocity (mm/s) and MaxRVelocity (°/s).
    pub max_vel_mmps: f64,
    pub max_rvel_degps: f64,
}

impl RobotParams {
    /// p3at-sh: the ARCOS/SH P3-AT that reports mm (DistConvFactor 1.0).
    pub const P3AT_SH: RobotParams = RobotParams {
        dist_conv: 1.0,
        angle_conv: 0.001534,
        vel_conv: 1.0,
        diff_conv: 0.0034,
        max_vel_mmps: 1200.0,
        max_rvel_degps: 300.0,
    };
    /// p3at: the older controller, DistConvFactor 0.465.
    pub const P3AT: RobotParams = RobotParams {
        dist_conv: 0.465,
        ..Self::P3AT_SH
    };

    /// The parameter set of a subtype (lower-cased), and whether it was known.
    pub fn for_subtype(subtype: &str) -> (RobotParams, bool) {
        match subtype {
            "p3at-sh" => (Self::P3AT_SH, true),
            "p3at" => (Self::P3AT, true),
            _ => (Self::P3AT_SH, false),
        }
    }
}

/// One SIP, converted: what goes into `{robot}/base`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    pub wheel_speeds: WheelSpeeds,
    /// Odometry, origin at the first SIP after the driver started; continuous
    /// across reconnects.
    pub odom: Pose2,
    pub velocity: BodyVelocity,
    pub battery_v: f32,
    pub motors_enabled: bool,
    pub estop: bool,
    pub stalled: bool,
}

/// Where the connection is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Disconnected,
    /// Waiting for the echo of SYNC`step`.
    Sync,
    /// OPEN sent, waiting for CONFIG.
    Config,
    /// HOSTBAUD sent, waiting for a packet at the new rate.
    SwitchingBaud,
    /// SIPs flowing, commands accepted.
    Running,
}

/// Counters for diagnostics and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeviceStats {
    pub connects: u64,
    pub faults: u64,
    pub stale_sessions_closed: u64,
    pub sips: u64,
    pub implausible_sips: u64,
    pub bad_checksums: u64,
    pub command_timeouts: u64,
    pub motion_commands: u64,
}

#[derive(Debug, Clone, Copy)]
enum State {
    Disconnected {
        retry_at: Instant,
    },
    Sync {
        step: u8,
        /// When SYNC`step` was sent (`None`: not yet, still draining).
        sent_at: Option<Instant>,
        misses: u32,
        /// Ignore packets until then (draining after a CLOSE).
        drain_until: Instant,
    },
    Config {
        requested_at: Instant,
        deadline: Instant,
    },
    SwitchingBaud {
        deadline: Instant,
        from: u32,
    },
    Running,
}

/// The raw odometry counters and their integration (ARIA's, docs/protocols.md §2.6).
#[derive(Debug, Clone, Copy)]
struct Odometry {
    /// The last raw counters of this session, if a SIP arrived.
    last: Option<(u16, u16, i16, Instant)>,
    /// Pose integrated in the firmware's frame this session (mm → m, rad).
    session: Pose2,
    /// The published odometry at the start of this session.
    offset: Pose2,
    /// The last published odometry.
    current: Pose2,
}

impl Odometry {
    fn new() -> Self {
        Odometry {
            last: None,
            session: Pose2::IDENTITY,
            offset: Pose2::IDENTITY,
            current: Pose2::IDENTITY,
        }
    }

    /// A new session (reconnect): the firmware's counters restart; odometry
    /// continues from where it was.
    fn new_session(&mut self) {
        self.last = None;
        self.session = Pose2::IDENTITY;
        self.offset = self.current;
    }

    /// Integrates one SIP; `false` if the step is implausible (then the counters
    /// are re-anchored and the pose is kept).
    fn update(&mut self, sip: &Sip, p: &RobotParams, now: Instant) -> bool {
        let Some((lx, ly, lth, lt)) = self.last else {
            self.last = Some((sip.x, sip.y, sip.th, now));
            return true;
        };
        self.last = Some((sip.x, sip.y, sip.th, now));
        let dx_mm = f64::from(wrap15_delta(sip.x, lx)) * p.dist_conv;
        let dy_mm = f64::from(wrap15_delta(sip.y, ly)) * p.dist_conv;
        let dth = wrap_angle((f64::from(sip.th) - f64::from(lth)) * p.angle_conv);
        // Plausibility gate (docs/protocols.md §2.6): no faster than twice
        // the robot's top speed over the time since the last SIP, plus slack.
        let dt = now.duration_since(lt).as_secs_f64().max(0.1);
        let max_step_mm = 2.0 * p.max_vel_mmps * dt + 50.0;
        let max_turn = 2.0 * p.max_rvel_degps.to_radians() * dt + 0.2;
        if dx_mm.hypot(dy_mm) > max_step_mm || dth.abs() > max_turn {
            return false;
        }
        // The firmware's x, y are in its own odometry frame; the heading is its
        // integrated heading. Work on deltas so a reconnect can re-anchor.
        let fw_heading_before = wrap_angle(f64::from(lth) * p.angle_conv);
        let step = Pose2::new(dx_mm / 1000.0, dy_mm / 1000.0, 0.0);
        // The translation in the frame of the previous pose.
        let local = Pose2::new(0.0, 0.0, fw_heading_before)
            .inverse()
            .compose(&step);
        let local = Pose2::new(local.x, local.y, dth);
        self.session = self.session.compose(&local);
        self.current = self.offset.compose(&self.session);
        true
    }
}

/// The Pioneer device: link, handshake state, odometry, command fail-safe.
pub struct Device {
    config: DeviceConfig,
    link: Option<Box<dyn Link>>,
    state: State,
    framer: Framer,
    backoff: Duration,
    identity: RobotIdentity,
    robot_params: RobotParams,
    robot_config: Option<RobotConfig>,
    odometry: Odometry,
    /// The newest command and when it arrived.
    command: Option<(BodyVelocity, Instant)>,
    /// What was last sent: (VEL mm/s, RVEL °/s) and when.
    sent: Option<((i32, i32), Instant)>,
    last_sip_at: Option<Instant>,
    last_tx_at: Option<Instant>,
    command_was_fresh: bool,
    motors_enabled: Option<bool>,
    estop: Option<bool>,
    bad_checksum_times: VecDeque<Instant>,
    /// Command caps in ARCOS units (mm/s, °/s), fixed at connect.
    limits_mm_deg: (f64, f64),
    pub stats: DeviceStats,
}

/// The keep-alive period: VEL/RVEL re-sent (while commands are fresh) or PULSE
/// sent at least this often, well inside any firmware watchdog (ARIA re-sends
/// every 500 ms, docs/protocols.md §2.8).
const KEEP_ALIVE: Duration = Duration::from_millis(200);
/// ARIA re-requests CONFIG every 200 ms (docs/protocols.md §2.5 step 4).
const CONFIG_REQUEST_PERIOD: Duration = Duration::from_millis(200);
/// ARIA reverts a baud switch if no packet arrives within ~900 ms (§2.1).
const BAUD_SWITCH_WAIT: Duration = Duration::from_millis(900);
/// ARIA gives up after 10 unanswered syncs (§2.5 step 2).
const MAX_SYNC_MISSES: u32 = 10;
/// How long to ignore packets after a CLOSE sent to end a stale session.
const CLOSE_DRAIN: Duration = Duration::from_millis(300);
/// ARIA waits 100 ms between ENABLE 0 and CLOSE (§2.9).
const DISABLE_TO_CLOSE: Duration = Duration::from_millis(100);
/// The bauds ARIA sends CLOSE at to dislodge an old session (§2.5 step 2).
const DISLODGE_BAUDS: [u32; 5] = [9600, 38400, 115200, 19200, 57600];

impl Device {
    pub fn new(config: DeviceConfig, now: Instant) -> Device {
        Device {
            backoff: config.reconnect_backoff,
            config,
            link: None,
            state: State::Disconnected { retry_at: now },
            framer: Framer::new(),
            identity: RobotIdentity::default(),
            robot_params: RobotParams::P3AT_SH,
            robot_config: None,
            odometry: Odometry::new(),
            command: None,
            sent: None,
            last_sip_at: None,
            last_tx_at: None,
            command_was_fresh: false,
            motors_enabled: None,
            estop: None,
            bad_checksum_times: VecDeque::with_capacity(64),
            limits_mm_deg: (0.0, 0.0),
            stats: DeviceStats::default(),
        }
    }

    pub fn phase(&self) -> Phase {
        match self.state {
            State::Disconnected { .. } => Phase::Disconnected,
            State::Sync { .. } => Phase::Sync,
            State::Config { .. } => Phase::Config,
            State::SwitchingBaud { .. } => Phase::SwitchingBaud,
            State::Running => Phase::Running,
        }
    }

    pub fn identity(&self) -> &RobotIdentity {
        &self.identity
    }

    pub fn robot_config(&self) -> Option<&RobotConfig> {
        self.robot_config.as_ref()
    }

    /// The link's current baud rate (serial), for diagnostics and tests.
    pub fn baud(&self) -> Option<u32> {
        self.link.as_ref().and_then(|l| l.baud())
    }

    /// A new velocity command (already finite-checked by the node). It counts
    /// as fresh for `cmd_timeout` from `now`.
    pub fn set_command(&mut self, velocity: BodyVelocity, now: Instant) {
        let finite = velocity.v_mps.is_finite() && velocity.omega_radps.is_finite();
        let velocity = if finite {
            velocity
        } else {
            BodyVelocity {
                v_mps: 0.0,
                omega_radps: 0.0,
            }
        };
        self.command = Some((velocity, now));
    }

    /// Advances the state machine: opens, handshakes, reads every available
    /// packet (each SIP becomes a [`Measurement`] handed to `on_measurement`),
    /// enforces the command timeout and keeps the robot's watchdog fed.
    pub fn poll(&mut self, now: Instant, mut on_measurement: impl FnMut(&Measurement)) {
        if let State::Disconnected { retry_at } = self.state {
            if now < retry_at {
                return;
            }
            self.connect(now);
            return;
        }
        // Read what is there (bounded: a few buffers per poll).
        let mut buf = [0u8; 256];
        for _ in 0..8 {
            let Some(link) = self.link.as_mut() else {
                return;
            };
            match link.read(&mut buf, Duration::from_millis(1)) {
                Ok(0) => break,
                Ok(n) => {
                    let mut at = 0;
                    while at < n {
                        at += self.framer.push(&buf[at..n]);
                        while let Some(frame) = self.framer.next_frame() {
                            self.on_frame(frame, now, &mut on_measurement);
                            if self.link.is_none() {
                                return;
                            }
                        }
                    }
                }
                Err(e) => {
                    self.fault(now, &format!("link: {e}"));
                    return;
                }
            }
        }
        self.on_time(now);
    }

    /// Orderly shutdown: stop, ENABLE 0, CLOSE (docs/protocols.md §2.9).
    pub fn shutdown(&mut self) {
        let opened = matches!(
            self.state,
            State::Config { .. } | State::SwitchingBaud { .. } | State::Running
        );
        if let Some(mut link) = self.link.take()
            && opened
        {
            let mut ok = send_stop(link.as_mut()).is_ok();
            ok &= link
                .write_all(Packet::command_int(cmd::ENABLE, 0).as_bytes())
                .is_ok();
            std::thread::sleep(DISABLE_TO_CLOSE);
            ok &= link
                .write_all(Packet::command_int(cmd::CLOSE, 1).as_bytes())
                .is_ok();
            if ok {
                tracing::info!("robot stopped, motors disabled, connection closed");
            } else {
                tracing::error!(
                    "could not send the shutdown sequence: the robot relies on its firmware watchdog"
                );
            }
        }
        self.state = State::Disconnected {
            retry_at: Instant::now(),
        };
    }

    fn connect(&mut self, now: Instant) {
        match transport::open(&self.config.endpoint, self.config.reply_timeout) {
            Ok(link) => {
                tracing::info!("opened {}", self.config.endpoint);
                self.link = Some(link);
                self.framer.clear();
                self.stats.connects += 1;
                self.start_sync(now, 0, now);
            }
            Err(e) => {
                tracing::warn!("{e}; retrying in {:.2} s", self.backoff.as_secs_f64());
                self.schedule_reconnect(now);
            }
        }
    }

    fn schedule_reconnect(&mut self, now: Instant) {
        self.link = None;
        self.state = State::Disconnected {
            retry_at: now + self.backoff,
        };
        self.backoff = (self.backoff * 2).min(self.config.reconnect_backoff_max);
        self.sent = None;
        self.last_sip_at = None;
        self.motors_enabled = None;
        self.estop = None;
        self.bad_checksum_times.clear();
    }

    fn write(&mut self, packet: &Packet, now: Instant) -> bool {
        let Some(link) = self.link.as_mut() else {
            return false;
        };
        match link.write_all(packet.as_bytes()) {
            Ok(()) => {
                self.last_tx_at = Some(now);
                true
            }
            Err(e) => {
                self.fault(now, &format!("write: {e}"));
                false
            }
        }
    }

    fn start_sync(&mut self, now: Instant, misses: u32, drain_until: Instant) {
        let send = now >= drain_until;
        self.state = State::Sync {
            step: 0,
            sent_at: send.then_some(now),
            misses,
            drain_until,
        };
        if send {
            self.write(&Packet::command(cmd::SYNC0, Arg::None), now);
        }
    }

    /// A fault: stop first, then drop the link and reconnect from scratch.
    fn fault(&mut self, now: Instant, reason: &str) {
        self.stats.faults += 1;
        let stopped = self
            .link
            .as_mut()
            .is_some_and(|link| send_stop(link.as_mut()).is_ok());
        tracing::error!(
            "{reason}: {}; reconnecting",
            if stopped {
                "stop sent"
            } else {
                "stop could not be sent (the firmware watchdog stops the robot)"
            }
        );
        self.schedule_reconnect(now);
    }

    fn on_frame(
        &mut self,
        frame: Frame,
        now: Instant,
        on_measurement: &mut impl FnMut(&Measurement),
    ) {
        let packet = match frame {
            Frame::Valid(p) => p,
            Frame::BadChecksum(p) => {
                self.stats.bad_checksums += 1;
                // CONFIG arrives with a wrong checksum on real robots: judged by
                // its fields (docs/protocols.md §2.11 item 4).
                if p.kind() == packet_type::CONFIG && matches!(self.state, State::Config { .. }) {
                    if let Ok(c) = RobotConfig::parse(p.payload()) {
                        tracing::info!(
                            "CONFIG accepted on its field ranges (its checksum is wrong, as on some real robots)"
                        );
                        self.on_config(Some(c), now);
                    }
                    return;
                }
                self.count_bad_checksum(now);
                return;
            }
        };
        match self.state {
            State::Disconnected { .. } => {}
            State::Sync {
                step,
                misses,
                drain_until,
                ..
            } => {
                if now < drain_until {
                    return;
                }
                let kind = packet.kind();
                if kind == step {
                    if step == 2 {
                        self.on_synced(&packet, now);
                    } else {
                        self.state = State::Sync {
                            step: step + 1,
                            sent_at: Some(now),
                            misses,
                            drain_until,
                        };
                        self.write(&Packet::command(step + 1, Arg::None), now);
                    }
                } else if kind == packet_type::SIP_STOPPED || kind == packet_type::SIP_MOVING {
                    // A SIP while syncing: a previous client left the session
                    // open. Close it, drain, sync again (docs/protocols.md §2.5).
                    self.stats.stale_sessions_closed += 1;
                    tracing::warn!(
                        "the robot is still open from a previous client: closing that session"
                    );
                    send_stop_quietly(self.link.as_deref_mut());
                    self.write(&Packet::command_int(cmd::CLOSE, 1), now);
                    self.start_sync(now, misses, now + CLOSE_DRAIN);
                } else {
                    // An echo of an earlier attempt (queued in a socket or a
                    // USB adapter) or noise: ignored, or the two ends chase each
                    // other's stale echoes forever. The reply timeout restarts.
                    tracing::debug!("reply {kind:#04x} while waiting for SYNC{step}: ignored");
                }
            }
            State::Config { .. } => {
                if packet.kind() == packet_type::CONFIG {
                    match RobotConfig::parse(packet.payload()) {
                        Ok(c) => self.on_config(Some(c), now),
                        Err(e) => tracing::warn!("CONFIG packet rejected: {e}"),
                    }
                }
            }
            State::SwitchingBaud { .. } => {
                tracing::info!(
                    "switched to {} baud",
                    self.baud().map_or_else(|| "?".into(), |b| b.to_string())
                );
                self.start_running(now);
                self.on_packet_running(&packet, now, on_measurement);
            }
            State::Running => self.on_packet_running(&packet, now, on_measurement),
        }
    }

    fn count_bad_checksum(&mut self, now: Instant) {
        self.bad_checksum_times.push_back(now);
        while let Some(&t) = self.bad_checksum_times.front() {
            if now.duration_since(t) > self.config.checksum_window
                || self.bad_checksum_times.len() > 64
            {
                self.bad_checksum_times.pop_front();
            } else {
                break;
            }
        }
        if self.bad_checksum_times.len() as u32 >= self.config.max_bad_checksums {
            self.fault(
                now,
                &format!(
                    "{} bad checksums within {:.1} s",
                    self.bad_checksum_times.len(),
                    self.config.checksum_window.as_secs_f64()
                ),
            );
        }
    }

    fn on_synced(&mut self, packet: &Packet, now: Instant) {
        self.identity = RobotIdentity::parse(packet.payload());
        let (params, known) = RobotParams::for_subtype(self.identity.subtype.as_str());
        self.robot_params = params;
        if known {
            tracing::info!(
                "connected to {:?} ({} {})",
                self.identity.name.as_str(),
                self.identity.robot_type,
                self.identity.subtype
            );
        } else {
            tracing::warn!(
                "unknown subtype {:?} of {:?}: using the p3at-sh conversion factors",
                self.identity.subtype.as_str(),
                self.identity.name.as_str()
            );
        }
        self.robot_config = None;
        if !self.write(&Packet::command_int(cmd::OPEN, 1), now) {
            return;
        }
        self.state = State::Config {
            requested_at: now,
            deadline: now + self.config.reply_timeout,
        };
        self.write(&Packet::command_int(cmd::CONFIG, 1), now);
    }

    fn on_config(&mut self, config: Option<RobotConfig>, now: Instant) {
        match &config {
            Some(c) => {
                tracing::info!(
                    "CONFIG: firmware watchdog {} ms, TransVelMax {} mm/s, RotVelMax {} °/s, SIP every {} ms",
                    c.watchdog_ms,
                    c.trans_vel_max,
                    c.rot_vel_max,
                    c.sip_cycle_ms
                );
                if c.watchdog_ms > 0
                    && Duration::from_millis(u64::from(c.watchdog_ms)) <= self.config.cmd_timeout
                {
                    tracing::warn!(
                        "the firmware watchdog ({} ms) is not longer than the command timeout ({} ms): the firmware stops first",
                        c.watchdog_ms,
                        self.config.cmd_timeout.as_millis()
                    );
                }
                if c.watchdog_ms == 0 {
                    tracing::warn!(
                        "the firmware watchdog is disabled: only the host-side command timeout stops the robot"
                    );
                }
            }
            None => tracing::warn!(
                "no valid CONFIG within {:.1} s: the firmware watchdog is unknown; using the parameter limits",
                self.config.reply_timeout.as_secs_f64()
            ),
        }
        self.robot_config = config;
        let switch = self.config.switch_baud.filter(|b| {
            Some(*b) != self.baud() && self.baud().is_some() && config.is_some_and(|c| c.reset_baud)
        });
        if let (Some(target), Some(from)) = (switch, self.baud())
            && let Some(index) = host_baud_index(target)
        {
            if !self.write(&Packet::command_int(cmd::HOSTBAUD, index), now) {
                return;
            }
            // Let the command leave at the old rate before changing ours.
            std::thread::sleep(Duration::from_millis(20));
            if let Some(link) = self.link.as_mut()
                && let Err(e) = link.set_baud(target)
            {
                tracing::warn!("{e}: staying at {from} baud");
                self.start_running(now);
                return;
            }
            self.framer.clear();
            self.state = State::SwitchingBaud {
                deadline: now + BAUD_SWITCH_WAIT,
                from,
            };
            return;
        }
        if self.config.switch_baud.is_some()
            && switch.is_none()
            && self.baud() != self.config.switch_baud
        {
            tracing::info!("not switching baud: the robot's CONFIG does not allow it (ResetBaud)");
        }
        self.start_running(now);
    }

    fn start_running(&mut self, now: Instant) {
        let l = self.config.limits;
        // Caps: parameters, then the robot's configured maxima and its subtype.
        let mut v_max_mm = l.v_max_mps * 1000.0;
        let mut w_max_deg = l.omega_max_radps.to_degrees();
        v_max_mm = v_max_mm.min(self.robot_params.max_vel_mmps);
        w_max_deg = w_max_deg.min(self.robot_params.max_rvel_degps);
        if let Some(c) = &self.robot_config {
            v_max_mm = v_max_mm.min(f64::from(c.trans_vel_top));
            w_max_deg = w_max_deg.min(f64::from(c.rot_vel_top));
        }
        let setup = [
            Packet::command_int(cmd::SONAR, 0),
            Packet::command_int(cmd::SETV, v_max_mm.round() as i32),
            Packet::command_int(cmd::SETRV, w_max_deg.round() as i32),
            Packet::command_int(cmd::SETA, (l.trans_accel_mps2 * 1000.0).round() as i32),
            Packet::command_int(cmd::SETA, -(l.trans_decel_mps2 * 1000.0).round() as i32),
            Packet::command_int(cmd::SETRA, l.rot_accel_radps2.to_degrees().round() as i32),
            Packet::command_int(cmd::SETRA, -l.rot_decel_radps2.to_degrees().round() as i32),
        ];
        for p in &setup {
            if !self.write(p, now) {
                return;
            }
        }
        self.limits_mm_deg = (v_max_mm, w_max_deg);
        if self.config.enable_motors {
            tracing::info!("enabling the motors");
            if !self.write(&Packet::command_int(cmd::ENABLE, 1), now) {
                return;
            }
        } else {
            tracing::warn!("motors not enabled (enable_motors = false): the robot will not move");
        }
        self.state = State::Running;
        self.backoff = self.config.reconnect_backoff;
        self.odometry.new_session();
        self.last_sip_at = Some(now);
        self.sent = None;
        // Start from a stop whatever the last command was.
        self.send_motion((0, 0), now);
    }
}

impl Device {
    fn on_packet_running(
        &mut self,
        packet: &Packet,
        now: Instant,
        on_measurement: &mut impl FnMut(&Measurement),
    ) {
        let kind = packet.kind();
        if kind != packet_type::SIP_STOPPED && kind != packet_type::SIP_MOVING {
            return; // CONFIG replies, encoder packets, echoes: not ours to act on
        }
        let sip = match Sip::parse(packet.payload()) {
            Ok(sip) => sip,
            Err(e) => {
                self.stats.implausible_sips += 1;
                tracing::debug!("SIP rejected: {e}");
                return;
            }
        };
        self.last_sip_at = Some(now);
        let p = self.robot_params;
        let left = f64::from(sip.left_vel) * p.vel_conv;
        let right = f64::from(sip.right_vel) * p.vel_conv;
        let wheel_limit = 2.0 * p.max_vel_mmps;
        if left.abs() > wheel_limit
            || right.abs() > wheel_limit
            || !self.odometry.update(&sip, &p, now)
        {
            self.stats.implausible_sips += 1;
            tracing::warn!(
                "implausible SIP (wheels {left} / {right} mm/s or an odometry jump): ignored"
            );
            return;
        }
        self.stats.sips += 1;
        let motors = sip.motors_enabled();
        if self.motors_enabled != Some(motors) {
            if motors {
                tracing::info!("motors enabled");
            } else {
                tracing::warn!("motors disabled (the robot will not move)");
            }
            self.motors_enabled = Some(motors);
        }
        let estop = sip.estop();
        if self.estop != Some(estop) {
            if estop {
                tracing::warn!("e-stop pressed");
            } else if self.estop.is_some() {
                tracing::info!("e-stop released");
            }
            self.estop = Some(estop);
        }
        let omega = match sip.tail.rot_vel_x10 {
            Some(rv) => (f64::from(rv) / 10.0).to_radians(),
            None => (right - left) / 2.0 * p.diff_conv,
        };
        let battery_v = match sip.tail.battery_x10 {
            Some(b) if b > 0 => f32::from(b) / 10.0,
            _ => f32::from(sip.battery_x10) / 10.0,
        };
        on_measurement(&Measurement {
            wheel_speeds: WheelSpeeds {
                left_mps: left / 1000.0,
                right_mps: right / 1000.0,
            },
            odom: self.odometry.current,
            velocity: BodyVelocity {
                v_mps: (left + right) / 2000.0,
                omega_radps: omega,
            },
            battery_v,
            motors_enabled: motors,
            estop,
            stalled: sip.stalled(),
        });
    }

    /// The time-driven part: handshake timeouts, silence, command timeout, keep-alive.
    fn on_time(&mut self, now: Instant) {
        match self.state {
            State::Disconnected { .. } => {}
            State::Sync {
                step,
                sent_at,
                misses,
                drain_until,
            } => {
                if now < drain_until {
                    return;
                }
                let Some(sent_at) = sent_at else {
                    // The drain after a CLOSE is over: sync again.
                    self.framer.clear();
                    self.start_sync(now, misses, now);
                    return;
                };
                if now.duration_since(sent_at) < self.config.reply_timeout {
                    return;
                }
                let misses = misses + 1;
                if misses >= MAX_SYNC_MISSES {
                    self.fault(now, "no robot responding to SYNC");
                    return;
                }
                tracing::debug!("no reply to SYNC{step} ({misses} misses)");
                if misses >= 2 {
                    self.dislodge(now, misses);
                }
                self.framer.clear();
                self.start_sync(now, misses, now);
            }
            State::Config {
                requested_at,
                deadline,
            } => {
                if now >= deadline {
                    self.on_config(None, now);
                } else if now.duration_since(requested_at) >= CONFIG_REQUEST_PERIOD {
                    self.state = State::Config {
                        requested_at: now,
                        deadline,
                    };
                    self.write(&Packet::command_int(cmd::CONFIG, 1), now);
                }
            }
            State::SwitchingBaud { deadline, from } => {
                if now >= deadline {
                    tracing::warn!("no packet after the baud switch: back to {from} baud");
                    if let Some(link) = self.link.as_mut()
                        && let Err(e) = link.set_baud(from)
                    {
                        self.fault(now, &format!("{e}"));
                        return;
                    }
                    self.framer.clear();
                    self.start_running(now);
                }
            }
            State::Running => self.on_time_running(now),
        }
    }

    /// Ends an old session the robot may still hold (ARIA's tryHarderToConnect,
    /// docs/protocols.md §2.5): CLOSE at every baud ARCOS uses, and after more
    /// than 3 misses an OPEN too ("connected but not open": its SIPs then show
    /// the stale session, which is closed properly).
    fn dislodge(&mut self, now: Instant, misses: u32) {
        let Some(link) = self.link.as_mut() else {
            return;
        };
        let close = Packet::command_int(cmd::CLOSE, 1);
        match link.baud() {
            Some(home) => {
                for baud in DISLODGE_BAUDS {
                    if link.set_baud(baud).is_ok() {
                        let _ = link.write_all(close.as_bytes());
                        std::thread::sleep(Duration::from_millis(3));
                    }
                }
                if let Err(e) = link.set_baud(home) {
                    self.fault(now, &format!("{e}"));
                    return;
                }
            }
            None => {
                let _ = link.write_all(close.as_bytes());
            }
        }
        if misses > 3
            && let Some(link) = self.link.as_mut()
        {
            let _ = link.write_all(Packet::command_int(cmd::OPEN, 1).as_bytes());
        }
    }

    fn on_time_running(&mut self, now: Instant) {
        if let Some(t) = self.last_sip_at
            && now.duration_since(t) > self.config.silence_timeout
        {
            self.fault(
                now,
                &format!("no SIP for {:.2} s", now.duration_since(t).as_secs_f64()),
            );
            return;
        }
        let fresh = self
            .command
            .filter(|(_, at)| now.duration_since(*at) <= self.config.cmd_timeout);
        let target = match fresh {
            Some((velocity, _)) => {
                let (v_max, w_max) = self.limits_mm_deg;
                (
                    (velocity.v_mps * 1000.0).clamp(-v_max, v_max).round() as i32,
                    velocity
                        .omega_radps
                        .to_degrees()
                        .clamp(-w_max, w_max)
                        .round() as i32,
                )
            }
            None => (0, 0),
        };
        if self.command_was_fresh && fresh.is_none() {
            self.stats.command_timeouts += 1;
            tracing::warn!(
                "no command for {} ms: stopping the robot",
                self.config.cmd_timeout.as_millis()
            );
        }
        self.command_was_fresh = fresh.is_some();
        let changed = self.sent.is_none_or(|(s, _)| s != target);
        let due = self
            .sent
            .is_none_or(|(_, at)| now.duration_since(at) >= KEEP_ALIVE);
        if changed || (due && target != (0, 0)) {
            // Fresh velocities are re-sent (as ARIA's state reflection does);
            // a stale one never is: it became a stop above.
            self.send_motion(target, now);
        } else if self
            .last_tx_at
            .is_none_or(|t| now.duration_since(t) >= KEEP_ALIVE)
        {
            self.write(&Packet::command(cmd::PULSE, Arg::None), now);
        }
    }

    fn send_motion(&mut self, (vel, rvel): (i32, i32), now: Instant) {
        self.stats.motion_commands += 1;
        if self.write(&Packet::command_int(cmd::VEL, vel), now)
            && self.write(&Packet::command_int(cmd::RVEL, rvel), now)
        {
            self.sent = Some(((vel, rvel), now));
        }
    }
}

/// Sends VEL 0 + RVEL 0: a controlled stop with the configured deceleration.
fn send_stop(link: &mut dyn Link) -> Result<(), LinkError> {
    link.write_all(Packet::command_int(cmd::VEL, 0).as_bytes())?;
    link.write_all(Packet::command_int(cmd::RVEL, 0).as_bytes())
}

fn send_stop_quietly(link: Option<&mut (dyn Link + '_)>) {
    if let Some(link) = link {
        let _ = send_stop(link);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn sip(x: u16, y: u16, th: i16) -> Sip {
        Sip {
            x,
            y,
            th,
            ..Sip::default()
        }
    }

    /// docs/protocols.md §2.6: y from 0x7FF0 to 0x0010 is +32 mm.
    #[test]
    fn odometry_unwraps_the_15_bit_counters() {
        let t0 = Instant::now();
        let mut odo = Odometry::new();
        let p = RobotParams::P3AT_SH;
        assert!(odo.update(&sip(1000, 0x7FF0, 0), &p, t0));
        assert!(odo.update(&sip(1000, 0x0010, 0), &p, t0 + Duration::from_millis(100)));
        assert!((odo.current.y - 0.032).abs() < 1e-12, "{:?}", odo.current);
        assert!(odo.current.x.abs() < 1e-12);
    }

    #[test]
    fn odometry_steps_are_taken_in_the_robot_frame_of_the_first_sip() {
        let t0 = Instant::now();
        let mut odo = Odometry::new();
        let p = RobotParams::P3AT_SH;
        // The firmware heading is 90° at the start: +y in its frame is ahead.
        let quarter = (core::f64::consts::FRAC_PI_2 / p.angle_conv).round() as i16;
        assert!(odo.update(&sip(0, 0, quarter), &p, t0));
        assert!(odo.update(&sip(0, 100, quarter), &p, t0 + Duration::from_millis(100)));
        assert!((odo.current.x - 0.1).abs() < 1e-3, "{:?}", odo.current);
        assert!(odo.current.y.abs() < 1e-3);
    }

    #[test]
    fn implausible_jumps_are_rejected_and_the_counters_re_anchored() {
        let t0 = Instant::now();
        let mut odo = Odometry::new();
        let p = RobotParams::P3AT_SH;
        let dt = Duration::from_millis(100);
        assert!(odo.update(&sip(100, 100, 0), &p, t0));
        // 3000 mm in 100 ms: beyond 2 × 1.2 m/s.
        assert!(!odo.update(&sip(3100, 100, 0), &p, t0 + dt));
        assert_eq!(odo.current, Pose2::IDENTITY);
        // The next step is measured from the re-anchored counters.
        assert!(odo.update(&sip(3150, 100, 0), &p, t0 + 2 * dt));
        assert!((odo.current.x - 0.05).abs() < 1e-12);
        // A heading jump beyond twice 300 °/s is rejected too.
        assert!(!odo.update(&sip(3150, 100, 1500), &p, t0 + 3 * dt));
    }

    #[test]
    fn a_reconnect_continues_the_odometry() {
        let t0 = Instant::now();
        let mut odo = Odometry::new();
        let p = RobotParams::P3AT_SH;
        let dt = Duration::from_millis(100);
        assert!(odo.update(&sip(0, 0, 0), &p, t0));
        assert!(odo.update(&sip(100, 0, 0), &p, t0 + dt));
        odo.new_session();
        // The firmware restarted its counters somewhere else.
        assert!(odo.update(&sip(5000, 7000, 0), &p, t0 + 2 * dt));
        assert!(odo.update(&sip(5050, 7000, 0), &p, t0 + 3 * dt));
        assert!((odo.current.x - 0.15).abs() < 1e-12, "{:?}", odo.current);
    }

    #[test]
    fn subtypes_choose_their_conversion_factors() {
        assert_eq!(RobotParams::for_subtype("p3at").0.dist_conv, 0.465);
        assert_eq!(
            RobotParams::for_subtype("p3at-sh"),
            (RobotParams::P3AT_SH, true)
        );
        assert!(!RobotParams::for_subtype("p3dx-sh").1);
    }
}
