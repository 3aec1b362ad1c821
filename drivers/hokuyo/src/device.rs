//! The device state machine: connect, probe, read PP, stream MD, map time,
//! recover (docs/protocols.md §1.11, §1.14, §4.1, §5).
//!
//! ```text
//! Disconnected ──(back-off elapsed)──▶ connect: open link from scratch
//!     ▲                                  probe: LF, drain, QT
//!     │                                    · data frames first → a stream was left running: skip them
//!     │                                    · 0E → stuck in time-adjust mode: TM2, QT again
//!     │                                    · E  → SCIP 1.1: SCIP2.0, QT again
//!     │                                  PP (every connect), VV (once), II (idle only)
//!     │                                  MD → ack 00
//!     │                                        │
//!     │ restarts > limit in window,            ▼
//!     │ restart failed, link error      Streaming: frames → decode → time map → age check → Scan
//!     └──────────────────────────────── errors ≥ limit in window, or no frame within
//!                                       scan_timeout → restart: QT, drain, II, MD
//! ```
//!
//! Every read has a deadline; [`Device::poll`] blocks at most the time it is
//! given, except while (re)connecting, which is bounded by the reply
//! timeouts. Nothing that is not a decoded, checksummed, fresh frame of the
//! requested stream with an advancing time stamp ever becomes a [`Scan`].

use std::collections::VecDeque;
use std::time::Duration;

use crate::codec::{
    self, CodecError, Command, Framer, ScanRequest, SensorParams, Status, TimeAdjust,
};
use crate::timesync::{ClockSync, SyncConfig, SyncError};
use crate::transport::{Connector, Transport, TransportError};

/// Deadlines, limits and the scan window of a [`Device`].
#[derive(Debug, Clone, PartialEq)]
pub struct DeviceConfig {
    /// First and last beam angle in the laser frame (rad); `None`: the
    /// sensor's whole range (AMIN / AMAX of PP).
    pub angle_min_rad: Option<f64>,
    pub angle_max_rad: Option<f64>,
    /// Adjacent steps per value (the sensor reports their minimum, §1.8).
    pub cluster: u8,
    /// Reply to a command during connect (urg_library: 140 ms for QT, §1.11).
    pub reply_timeout: Duration,
    /// No data frame for this long: the stream is dead, restart it
    /// (urg_library ≈ 16 scan periods; §5 item 1).
    pub scan_timeout: Duration,
    /// A drain ends after this much silence (§1.14 item 2) …
    pub drain_quiet: Duration,
    /// … or after this long in any case (a sensor still streaming).
    pub drain_max: Duration,
    /// A scan whose beam 0 is older than this when it arrives is stale and
    /// never published.
    pub max_age: Duration,
    /// Sliding window of the error count (urg_node2 `error_reset_period`).
    pub error_window: Duration,
    /// Errors within the window that restart the stream (urg_node `error_limit`).
    pub error_limit: usize,
    /// Restarts within the window after which the link is re-opened.
    pub restart_limit: usize,
    /// Reconnect back-off: starts at `backoff_min`, doubles up to `backoff_max`.
    pub backoff_min: Duration,
    pub backoff_max: Duration,
    /// Transport delay not seen by the time sync (added to the stamp's age
    /// bound, subtracted from stamps), ns.
    pub latency: Duration,
    pub sync: SyncConfig,
}

impl Default for DeviceConfig {
    fn default() -> Self {
        DeviceConfig {
            angle_min_rad: None,
            angle_max_rad: None,
            cluster: 1,
            reply_timeout: Duration::from_millis(500),
            scan_timeout: Duration::from_millis(250),
            drain_quiet: Duration::from_millis(60),
            drain_max: Duration::from_millis(400),
            max_age: Duration::from_millis(100),
            error_window: Duration::from_secs(5),
            error_limit: 4,
            restart_limit: 2,
            backoff_min: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
            latency: Duration::ZERO,
            sync: SyncConfig::default(),
        }
    }
}

/// Why a connect or restart failed.
#[derive(Debug, thiserror::Error)]
pub enum DeviceError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("no reply to {command} within {timeout_ms} ms")]
    NoReply {
        command: &'static str,
        timeout_ms: u128,
    },
    #[error("{command} refused with status {status}")]
    Refused {
        command: &'static str,
        status: Status,
    },
    #[error("{command}: {source}")]
    Codec {
        command: &'static str,
        #[source]
        source: CodecError,
    },
    #[error("the PP range is empty for the configured angles")]
    EmptyWindow,
}

/// What the driver counted; every fault the sensor or link shows ends up here.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeviceStats {
    /// Scans handed out.
    pub scans: u64,
    /// Frames refused by the codec (sums, framing, counts).
    pub bad_frames: u64,
    /// Data frames with a status other than 99 (sensor trouble).
    pub bad_status: u64,
    /// Frames whose time stamp did not advance.
    pub stuck_timestamps: u64,
    pub clock_warps: u64,
    /// Decoded frames dropped because they were older than `max_age`.
    pub stale_dropped: u64,
    /// Replies that were not frames of our stream (while streaming).
    pub foreign_replies: u64,
    /// Streams left running by a previous user, found by the probe.
    pub streams_found_running: u64,
    /// Times the probe found the sensor in time-adjust mode or in SCIP 1.1.
    pub time_adjust_recoveries: u64,
    pub scip1_recoveries: u64,
    /// No frame within `scan_timeout`.
    pub timeouts: u64,
    pub restarts: u64,
    pub connects: u64,
    pub connect_failures: u64,
    pub link_losses: u64,
}

/// One decoded scan: raw values and times.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Scan {
    /// Beam 0 on the host's monotonic clock, ns.
    pub stamp_ns: u64,
    /// The sensor's time stamp (step 0), unwrapped, ms.
    pub device_ms: u64,
    /// The time stamp as sent (24 bits), ms.
    pub raw_timestamp_ms: u32,
    /// Wire index of beam 0, and steps per value.
    pub first_step: u32,
    pub cluster: u32,
    /// Scans skipped between sent ones + 1 (the publishing period in scans).
    pub every: u32,
    /// Raw values: mm, or error codes below DMIN (§1.9).
    pub values: Vec<u32>,
}

/// What one [`Device::poll`] gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Poll {
    /// A fresh scan is in [`Device::scan`].
    Scan,
    /// Nothing new (yet).
    Idle,
}

enum State {
    Disconnected { retry_at_ns: u64 },
    Streaming { last_frame_ns: u64 },
}

/// A UTM-30LX (or any SCIP 2.0 URG) behind a [`Connector`].
pub struct Device<C: Connector> {
    connector: C,
    config: DeviceConfig,
    clock: fn() -> u64,
    link: Option<C::Link>,
    state: State,
    framer: Framer,
    read_buf: Vec<u8>,
    params: Option<SensorParams>,
    request: ScanRequest,
    /// The echo prefix of our stream's data frames (`MDssssEEEEcci`).
    stream_echo: Vec<u8>,
    sync: ClockSync,
    scan: Scan,
    errors: VecDeque<u64>,
    restarts: VecDeque<u64>,
    backoff: Duration,
    identity_read: bool,
    sensor_state: String,
    stats: DeviceStats,
}

fn ns(d: Duration) -> u64 {
    d.as_nanos().min(u128::from(u64::MAX)) as u64
}

impl<C: Connector> Device<C> {
    /// A device that connects at the first [`Device::poll`]. `clock` is the
    /// host's monotonic clock in ns (the stack clock on a robot).
    pub fn new(connector: C, config: DeviceConfig, clock: fn() -> u64) -> Self {
        Device {
            connector,
            sync: ClockSync::new(config.sync),
            backoff: config.backoff_min,
            config,
            clock,
            link: None,
            state: State::Disconnected { retry_at_ns: 0 },
            framer: Framer::new(),
            read_buf: vec![0; 8192],
            params: None,
            request: ScanRequest {
                start: 0,
                end: 0,
                cluster: 1,
                skip: 0,
                scans: 0,
            },
            stream_echo: Vec::with_capacity(16),
            scan: Scan::default(),
            errors: VecDeque::with_capacity(64),
            restarts: VecDeque::with_capacity(64),
            identity_read: false,
            sensor_state: String::new(),
            stats: DeviceStats::default(),
        }
    }

    pub fn stats(&self) -> &DeviceStats {
        &self.stats
    }

    /// The newest scan (valid after [`Poll::Scan`]).
    pub fn scan(&self) -> &Scan {
        &self.scan
    }

    /// The PP values of the current (or last) connection.
    pub fn params(&self) -> Option<&SensorParams> {
        self.params.as_ref()
    }

    /// The request of the current stream.
    pub fn request(&self) -> ScanRequest {
        self.request
    }

    /// True while a stream is running.
    pub fn is_streaming(&self) -> bool {
        matches!(self.state, State::Streaming { .. })
    }

    /// The sensor's last II state (`STAT`), for diagnostics (§4.1, jsk_robot#873).
    pub fn sensor_state(&self) -> &str {
        &self.sensor_state
    }

    /// Works for at most `max_block` (longer only while connecting, bounded
    /// by the reply timeouts) and reports whether a fresh scan arrived.
    pub fn poll(&mut self, max_block: Duration) -> Poll {
        let now = (self.clock)();
        match self.state {
            State::Disconnected { retry_at_ns } => {
                if now < retry_at_ns {
                    std::thread::sleep(Duration::from_nanos(retry_at_ns - now).min(max_block));
                    return Poll::Idle;
                }
                match self.connect() {
                    Ok(()) => {
                        self.stats.connects += 1;
                        self.backoff = self.config.backoff_min;
                        self.state = State::Streaming {
                            last_frame_ns: (self.clock)(),
                        };
                        tracing::info!(
                            "streaming from {} (steps {}..={}, cluster {})",
                            self.connector.describe(),
                            self.request.start,
                            self.request.end,
                            self.request.cluster
                        );
                    }
                    Err(e) => {
                        self.stats.connect_failures += 1;
                        tracing::warn!(
                            "connect to {} failed: {e}; retrying in {} ms",
                            self.connector.describe(),
                            self.backoff.as_millis()
                        );
                        self.disconnect();
                    }
                }
                Poll::Idle
            }
            State::Streaming { .. } => self.poll_stream(max_block),
        }
    }

    /// Stops the stream (`QT`) and closes the link: the last action on exit
    /// (urg_library `urg_close`, §1.11).
    pub fn stop(&mut self) {
        if let Some(link) = self.link.as_mut() {
            let mut line = Vec::with_capacity(4);
            Command::Quit.encode(&mut line);
            if link.send(&line).is_ok() {
                let _ = self.drain();
            }
        }
        self.link = None;
        self.state = State::Disconnected { retry_at_ns: 0 };
    }

    // -- streaming -------------------------------------------------------------

    fn poll_stream(&mut self, max_block: Duration) -> Poll {
        if self.process_frames() {
            return Poll::Scan;
        }
        let State::Streaming { last_frame_ns } = self.state else {
            return Poll::Idle;
        };
        let now = (self.clock)();
        let deadline = last_frame_ns + ns(self.config.scan_timeout);
        if now >= deadline {
            self.stats.timeouts += 1;
            tracing::warn!(
                "no scan for {} ms: restarting the stream",
                (now - last_frame_ns) / 1_000_000
            );
            self.restart();
            return Poll::Idle;
        }
        let wait = Duration::from_nanos(deadline - now).min(max_block);
        match self.fill(wait) {
            Ok(_) => {
                if self.process_frames() {
                    Poll::Scan
                } else {
                    Poll::Idle
                }
            }
            Err(e) => {
                self.stats.link_losses += 1;
                tracing::warn!("link to {} lost: {e}", self.connector.describe());
                self.disconnect();
                Poll::Idle
            }
        }
    }

    /// Handles the complete frames received so far; true (and stops) at the
    /// first fresh scan.
    fn process_frames(&mut self) -> bool {
        loop {
            let outcome = match self.framer.next_frame() {
                None => return false,
                Some(Err(e)) => Outcome::Bad(e),
                Some(Ok(message)) => classify(
                    message,
                    &self.stream_echo,
                    self.request.values(),
                    &mut self.scan.values,
                ),
            };
            if !self.is_streaming() {
                return false;
            }
            match outcome {
                Outcome::Data(raw) => {
                    if self.accept(raw) {
                        return true;
                    }
                }
                Outcome::Bad(e) => {
                    self.stats.bad_frames += 1;
                    tracing::warn!("bad frame: {e}");
                    self.error();
                }
                Outcome::BadStatus(status) => {
                    self.stats.bad_status += 1;
                    tracing::warn!("sensor reports {status}");
                    self.error();
                }
                Outcome::Foreign => {
                    self.stats.foreign_replies += 1;
                    tracing::debug!("ignored a reply that is not a frame of the stream");
                }
            }
        }
    }

    /// A decoded frame with time stamp `raw`: map its time, check its age.
    fn accept(&mut self, raw: u32) -> bool {
        let Some(step_ns) = self.params.as_ref().map(SensorParams::step_ns) else {
            return false;
        };
        let now = (self.clock)();
        let acquisition = (f64::from(self.request.end) * step_ns) as u64;
        let beam0_offset = (f64::from(self.request.start) * step_ns) as u64;
        match self.sync.map(raw, now, acquisition) {
            Ok(mapped) => {
                let stamp =
                    (mapped.stamp_ns + beam0_offset).saturating_sub(ns(self.config.latency));
                let age = now.saturating_sub(stamp);
                if age > ns(self.config.max_age) + acquisition {
                    self.stats.stale_dropped += 1;
                    tracing::warn!(
                        "scan of device time {} ms is {} ms old on arrival: dropped as stale",
                        mapped.device_ms,
                        age / 1_000_000
                    );
                    // Not a sign of life: a link that only delivers old
                    // frames times out and is restarted (its backlog drained).
                    return false;
                }
                if let State::Streaming { last_frame_ns } = &mut self.state {
                    *last_frame_ns = now;
                }
                self.scan.stamp_ns = stamp;
                self.scan.device_ms = mapped.device_ms;
                self.scan.raw_timestamp_ms = raw;
                self.scan.first_step = u32::from(self.request.start);
                self.scan.cluster = u32::from(self.request.cluster.max(1));
                self.scan.every = u32::from(self.request.skip) + 1;
                self.stats.scans += 1;
                true
            }
            Err(SyncError::WarmingUp) => {
                if let State::Streaming { last_frame_ns } = &mut self.state {
                    *last_frame_ns = now;
                }
                false
            }
            Err(e @ SyncError::Repeated { .. }) => {
                self.stats.stuck_timestamps += 1;
                tracing::warn!("{e}: frame not published");
                self.error();
                false
            }
            Err(e) => {
                self.stats.clock_warps += 1;
                tracing::warn!("{e}: frame not published, time mapping re-seeded");
                false
            }
        }
    }

    /// Counts an error in the sliding window; too many restart the stream.
    fn error(&mut self) {
        let now = (self.clock)();
        prune(&mut self.errors, now, ns(self.config.error_window));
        self.errors.push_back(now);
        if self.errors.len() >= self.config.error_limit {
            tracing::warn!(
                "{} errors within {} s: restarting the stream",
                self.errors.len(),
                self.config.error_window.as_secs_f64()
            );
            self.restart();
        }
    }

    /// QT, drain, II (idle), MD; escalates to a reconnect when restarts keep
    /// coming or the restart itself fails.
    fn restart(&mut self) {
        let now = (self.clock)();
        self.errors.clear();
        self.stats.restarts += 1;
        prune(&mut self.restarts, now, ns(self.config.error_window));
        self.restarts.push_back(now);
        if self.restarts.len() > self.config.restart_limit {
            tracing::warn!(
                "{} restarts within {} s: reconnecting",
                self.restarts.len(),
                self.config.error_window.as_secs_f64()
            );
            self.restarts.clear();
            self.disconnect();
            return;
        }
        let result = (|| -> Result<(), DeviceError> {
            self.send(Command::Quit)?;
            self.drain()?;
            self.query_status();
            self.start_stream()
        })();
        match result {
            Ok(()) => {
                self.state = State::Streaming {
                    last_frame_ns: (self.clock)(),
                };
            }
            Err(e) => {
                tracing::warn!("restart failed: {e}; reconnecting");
                self.disconnect();
            }
        }
    }

    /// Drops the link and schedules a reconnect after the back-off.
    fn disconnect(&mut self) {
        self.link = None;
        self.framer.clear();
        self.errors.clear();
        let now = (self.clock)();
        self.state = State::Disconnected {
            retry_at_ns: now + ns(self.backoff),
        };
        self.backoff = (self.backoff * 2).min(self.config.backoff_max);
    }

    // -- connecting ------------------------------------------------------------

    fn connect(&mut self) -> Result<(), DeviceError> {
        self.link = None;
        self.framer.clear();
        self.link = Some(self.connector.connect()?);
        self.probe()?;
        let message = self.request_reply(Command::Parameters)?;
        let frame = codec::parse_frame(&message).map_err(|source| DeviceError::Codec {
            command: "PP",
            source,
        })?;
        if !frame.status.is_ok() {
            return Err(DeviceError::Refused {
                command: "PP",
                status: frame.status,
            });
        }
        let params = SensorParams::from_frame(&frame).map_err(|source| DeviceError::Codec {
            command: "PP",
            source,
        })?;
        if self.params.as_ref() != Some(&params) {
            tracing::info!(
                "{}: DMIN {} mm, DMAX {} mm, ARES {}, steps {}..={} (front {}), {} rpm",
                params.model,
                params.dmin_mm,
                params.dmax_mm,
                params.ares,
                params.amin,
                params.amax,
                params.afrt,
                params.scan_rpm
            );
        }
        self.request = self.window(&params)?;
        self.params = Some(params);
        if !self.identity_read {
            self.read_identity();
        }
        self.query_status();
        self.calibrate_time();
        self.start_stream()
    }

    /// TM0, TM1 × 3, TM2 with the sensor idle: the reading of the shortest
    /// round trip seeds the time mapping (§1.10 item 4, recommendation). A
    /// failure only costs the calibration (TM2 is sent in any case, so the
    /// sensor is never left in time-adjust mode).
    fn calibrate_time(&mut self) {
        let mut best: Option<(u64, u32, f64)> = None;
        if self
            .request_reply(Command::TimeAdjust(TimeAdjust::Enter))
            .is_ok()
        {
            for _ in 0..3 {
                let sent = (self.clock)();
                let Ok(message) = self.request_reply(Command::TimeAdjust(TimeAdjust::Read)) else {
                    break;
                };
                let received = (self.clock)();
                let reading = codec::parse_frame(&message).ok().and_then(|f| {
                    let line = f.lines().next()?;
                    codec::decode(codec::checked_line(line).ok()?).ok()
                });
                let round_trip = received - sent;
                if let Some(raw) = reading
                    && best.is_none_or(|(rt, _, _)| round_trip < rt)
                {
                    best = Some((round_trip, raw, (sent as f64 + received as f64) / 2.0));
                }
            }
        }
        if let Err(e) = self.request_reply(Command::TimeAdjust(TimeAdjust::Leave)) {
            tracing::warn!("TM2 failed: {e}");
        }
        match best {
            Some((round_trip, raw, host)) => {
                tracing::debug!("time calibration: round trip {} µs", round_trip / 1000);
                self.sync.calibrate(raw, host);
            }
            None => tracing::warn!("no time calibration (TM); stamps from frame arrival only"),
        }
    }

    /// LF, drain, QT; recovers a running stream, time-adjust mode and SCIP 1.1
    /// (§1.11 step 1, §1.14 item 7).
    fn probe(&mut self) -> Result<(), DeviceError> {
        self.send_raw(b"\n")?;
        // More than a reply's worth of bytes while draining: a stream is
        // still running (§1.11: urg_library's "echo mismatch" case).
        let mut running = self.drain()? > 64;
        for _attempt in 0..3 {
            self.send(Command::Quit)?;
            let (message, skipped) = self.await_reply(b"QT", "QT")?;
            if running || skipped > 0 {
                running = false;
                self.stats.streams_found_running += 1;
                tracing::info!("the sensor was still streaming: stopped it (QT)");
            }
            let status = codec::parse_frame(&message)
                .map(|f| f.status)
                .map_err(|source| DeviceError::Codec {
                    command: "QT",
                    source,
                })?;
            match status {
                s if s.is_ok() => return Ok(()),
                Status::TIME_ADJUST_MODE => {
                    self.stats.time_adjust_recoveries += 1;
                    tracing::info!("the sensor is in time-adjust mode: leaving it (TM2)");
                    self.request_reply(Command::TimeAdjust(TimeAdjust::Leave))?;
                }
                Status::Scip1(_) => {
                    self.stats.scip1_recoveries += 1;
                    tracing::info!("the sensor speaks SCIP 1.1: switching to SCIP 2.0");
                    self.request_reply(Command::Scip2)?;
                    self.drain()?;
                }
                other => {
                    return Err(DeviceError::Refused {
                        command: "QT",
                        status: other,
                    });
                }
            }
        }
        Err(DeviceError::NoReply {
            command: "QT (after recovery)",
            timeout_ms: self.config.reply_timeout.as_millis(),
        })
    }

    /// VV, once per process: logged, and a malformed reply is tolerated
    /// (§4.1 #3: a bad VV line must not abort the open; repeated VV can hang
    /// an URG-04LX).
    fn read_identity(&mut self) {
        self.identity_read = true;
        match self.request_reply(Command::Version) {
            Ok(message) => {
                let mut fields = Vec::new();
                if let Ok(frame) = codec::parse_frame(&message) {
                    for line in frame.lines() {
                        match codec::param_line(line) {
                            Ok((key, value)) => fields.push(format!(
                                "{}={}",
                                String::from_utf8_lossy(key),
                                String::from_utf8_lossy(value)
                            )),
                            Err(e) => tracing::warn!("VV: {e} (ignored)"),
                        }
                    }
                }
                tracing::info!("sensor identity: {}", fields.join(", "));
            }
            Err(e) => tracing::warn!("VV failed: {e} (ignored)"),
        }
    }

    /// II, only while not streaming (§4.1 #2: status queries during MD caused
    /// gaps and crashes in urg_node); its `STAT` is logged and kept.
    fn query_status(&mut self) {
        match self.request_reply(Command::Status) {
            Ok(message) => {
                if let Ok(frame) = codec::parse_frame(&message) {
                    for line in frame.lines() {
                        if let Ok((key, value)) = codec::param_line(line)
                            && key == b"STAT"
                        {
                            self.sensor_state = String::from_utf8_lossy(value).into_owned();
                        }
                    }
                }
                tracing::info!("sensor state: {}", self.sensor_state);
            }
            Err(e) => tracing::warn!("II failed: {e} (ignored)"),
        }
    }

    /// The MD request for the configured angles within PP's range.
    fn window(&self, params: &SensorParams) -> Result<ScanRequest, DeviceError> {
        let start = self
            .config
            .angle_min_rad
            .map_or(params.amin, |a| params.angle_step(a));
        let end = self
            .config
            .angle_max_rad
            .map_or(params.amax, |a| params.angle_step(a));
        if start >= end {
            return Err(DeviceError::EmptyWindow);
        }
        Ok(ScanRequest {
            start: start as u16,
            end: end as u16,
            cluster: self.config.cluster.clamp(1, 99),
            skip: 0,
            scans: 0,
        })
    }

    /// MD, then its acknowledgement (status 00, §1.5).
    fn start_stream(&mut self) -> Result<(), DeviceError> {
        let command = Command::StreamDistances(self.request);
        self.stream_echo.clear();
        command.encode(&mut self.stream_echo);
        // The echo of a data frame has the remaining scans instead of the
        // number of scans: match the part before them.
        self.stream_echo.truncate(13);
        self.send(command)?;
        let echo = self.stream_echo.clone();
        // Data frames of a stream that is still stopping share the echo:
        // the acknowledgement is the reply whose status is not 99.
        let status = loop {
            let (message, _) = self.await_reply(&echo, "MD")?;
            let status = codec::parse_frame(&message)
                .map(|f| f.status)
                .map_err(|source| DeviceError::Codec {
                    command: "MD",
                    source,
                })?;
            if status != Status::DATA {
                break status;
            }
        };
        if !status.is_ok() {
            return Err(DeviceError::Refused {
                command: "MD",
                status,
            });
        }
        // The time mapping is kept: the sensor's timer runs on through QT
        // and reconnects, and anything else (a power cycle, RS) shows as a
        // warp and re-seeds it (timesync).
        self.errors.clear();
        Ok(())
    }

    // -- I/O -------------------------------------------------------------------

    fn link(&mut self) -> Result<&mut C::Link, DeviceError> {
        self.link
            .as_mut()
            .ok_or(DeviceError::Transport(TransportError::Closed))
    }

    fn send_raw(&mut self, bytes: &[u8]) -> Result<(), DeviceError> {
        Ok(self.link()?.send(bytes)?)
    }

    fn send(&mut self, command: Command) -> Result<(), DeviceError> {
        let mut line = Vec::with_capacity(20);
        command.encode(&mut line);
        self.send_raw(&line)
    }

    /// Reads what arrives within `timeout` into the framer.
    fn fill(&mut self, timeout: Duration) -> Result<usize, DeviceError> {
        let Some(link) = self.link.as_mut() else {
            return Err(DeviceError::Transport(TransportError::Closed));
        };
        let n = link.receive(&mut self.read_buf, timeout)?;
        self.framer.push(&self.read_buf[..n]);
        Ok(n)
    }

    /// Discards input until `drain_quiet` of silence (or `drain_max`);
    /// returns how many bytes were discarded.
    fn drain(&mut self) -> Result<usize, DeviceError> {
        let start = (self.clock)();
        let end = start + ns(self.config.drain_max);
        let mut quiet_since = start;
        let mut discarded = 0;
        loop {
            let now = (self.clock)();
            if now >= end || now - quiet_since >= ns(self.config.drain_quiet) {
                break;
            }
            let wait = (ns(self.config.drain_quiet) - (now - quiet_since)).min(end - now);
            let n = self.fill(Duration::from_nanos(wait))?;
            if n > 0 {
                quiet_since = (self.clock)();
                discarded += n;
            }
            self.framer.clear();
        }
        self.framer.clear();
        Ok(discarded)
    }

    /// Sends `command` and waits for its reply (skipping other frames).
    fn request_reply(&mut self, command: Command) -> Result<Vec<u8>, DeviceError> {
        self.send(command)?;
        let label = std::str::from_utf8(command.name()).unwrap_or("command");
        let mut echo = Vec::with_capacity(8);
        command.encode(&mut echo);
        echo.pop();
        self.await_reply(&echo, label).map(|(m, _)| m)
    }

    /// The first reply whose echo starts with `echo`, within the reply
    /// timeout; returns it and how many other frames came first.
    fn await_reply(
        &mut self,
        echo: &[u8],
        label: &'static str,
    ) -> Result<(Vec<u8>, usize), DeviceError> {
        let deadline = (self.clock)() + ns(self.config.reply_timeout);
        let mut skipped = 0;
        loop {
            while let Some(frame) = self.framer.next_frame() {
                match frame {
                    Ok(message) if message.starts_with(echo) => {
                        return Ok((message.to_vec(), skipped));
                    }
                    _ => skipped += 1,
                }
            }
            let now = (self.clock)();
            if now >= deadline {
                return Err(DeviceError::NoReply {
                    command: label,
                    timeout_ms: self.config.reply_timeout.as_millis(),
                });
            }
            self.fill(Duration::from_nanos(deadline - now))?;
        }
    }
}

/// What one complete reply was, while streaming.
enum Outcome {
    /// A frame of our stream, decoded into the values; its time stamp.
    Data(u32),
    Bad(CodecError),
    BadStatus(Status),
    Foreign,
}

fn classify(message: &[u8], stream_echo: &[u8], expected: usize, values: &mut Vec<u32>) -> Outcome {
    let frame = match codec::parse_frame(message) {
        Ok(frame) => frame,
        Err(e) => return Outcome::Bad(e),
    };
    if stream_echo.is_empty() || !frame.echo.starts_with(stream_echo) {
        return Outcome::Foreign;
    }
    if frame.echo.len() != 15 {
        return Outcome::Bad(CodecError::BadCommand(
            String::from_utf8_lossy(frame.echo).into_owned(),
        ));
    }
    match frame.status {
        Status::DATA => match codec::decode_scan(&frame, 3, expected, values) {
            Ok(stamp) => Outcome::Data(stamp),
            Err(e) => Outcome::Bad(e),
        },
        // A late acknowledgement of our MD.
        s if s.is_ok() => Outcome::Foreign,
        other => Outcome::BadStatus(other),
    }
}

/// Drops window entries older than `window_ns` before `now`.
fn prune(window: &mut VecDeque<u64>, now: u64, window_ns: u64) {
    while window
        .front()
        .is_some_and(|&t| now.saturating_sub(t) > window_ns)
    {
        window.pop_front();
    }
}
