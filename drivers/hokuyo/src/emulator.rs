//! A UTM-30LX emulator on a pseudo-terminal (as the USB unit's
//! `/dev/ttyACM*`) or on TCP (as the -EW), speaking the real SCIP 2.0 bytes
//! (docs/protocols.md §1), with injectable faults (docs/architecture.md §7). For tests
//! only (feature `test-support`).
//!
//! The emulated sensor spins from the moment it is created: scan `k` starts
//! at `origin + k · 25 ms`, its time stamp is the 24-bit ms timer at that
//! instant, and its frame is sent when its last requested step has been
//! measured. Ranges come from a [`RangeSource`] (a fixture, or the
//! simulator's ray caster plugged in by a test). Everything it sends and
//! receives is recorded with host times, so tests assert on what really went
//! over the wire.
//!
//! The pseudo-terminal is reached through a symlink (like a
//! `/dev/serial/by-id/…` link): [`Fault::Disconnect`] closes the terminal
//! (the driver's reads fail, as on a USB unplug) and removes the link, and
//! later creates a new terminal behind the same link.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use interfaces::runtime::monotonic_ns;

use crate::codec::{self, Command, ScanRequest, Status, TimeAdjust};

/// Fills the ranges (mm, or error codes below DMIN) of every step
/// `0..=AMAX` of scan number `k`.
pub type RangeSource = Box<dyn FnMut(u64, &mut [u32]) + Send>;

/// The state the sensor is in when the emulator starts (what a previous user
/// may have left behind, §1.11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StartState {
    #[default]
    Idle,
    /// A full-range MD stream left running by a process that died.
    Streaming,
    /// Time-adjust mode (TM0) left on.
    TimeAdjust,
    /// SCIP 1.1 (an old URG's power-on protocol).
    Scip1,
}

/// What the emulated sensor is.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    pub model: String,
    pub dmin_mm: u32,
    pub dmax_mm: u32,
    pub ares: u32,
    pub amin: u32,
    pub amax: u32,
    pub afrt: u32,
    pub scan_rpm: u32,
    /// The 24-bit timer's value at creation, ms (near 2²⁴ to test the wrap).
    pub timer_start_ms: u32,
    pub start: StartState,
}

impl Default for EmulatorConfig {
    /// A UTM-30LX (docs/protocols.md §1.7; DMAX of the USB unit's 30 m).
    fn default() -> Self {
        EmulatorConfig {
            model: "UTM-30LX".into(),
            dmin_mm: 23,
            dmax_mm: 30_000,
            ares: 1440,
            amin: 0,
            amax: 1080,
            afrt: 540,
            scan_rpm: 2400,
            timer_start_ms: 1_000,
            start: StartState::Idle,
        }
    }
}

/// A fault to inject; counts are of the next data frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The sum of one data line is wrong.
    BadChecksums(u32),
    /// One data line is cut short (its tail and sum are lost).
    TruncatedLines(u32),
    /// Nothing is sent, and commands are ignored, for this long.
    Silence(Duration),
    /// The frames repeat the previous frame's time stamp.
    StuckTimestamp(u32),
    /// An unsolicited reply is sent before each of the next frames.
    RepliesWhileStreaming(u32),
    /// The link goes away for this long (pty closed and its link removed;
    /// TCP connection closed and new ones dropped), then comes back.
    Disconnect(Duration),
}

/// A data frame as it was sent.
#[derive(Debug, Clone, PartialEq)]
pub struct SentFrame {
    /// The time stamp on the wire (24 bits), ms.
    pub timestamp_ms: u32,
    /// Host monotonic time of step 0 of this scan (the truth), ns.
    pub step0_ns: u64,
    /// Host monotonic time the frame was handed to the link, ns.
    pub sent_ns: u64,
    /// First step of the request, and the values sent.
    pub first_step: u32,
    pub values: Vec<u32>,
    /// A fault made this frame wrong (bad sum, truncated, repeated stamp).
    pub faulty: bool,
}

/// A command line as it was received.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReceivedCommand {
    pub host_ns: u64,
    pub line: Vec<u8>,
    /// An MD stream was running when it arrived.
    pub while_streaming: bool,
}

#[derive(Default)]
struct Record {
    frames: Vec<SentFrame>,
    commands: Vec<ReceivedCommand>,
    connections: u32,
}

#[derive(Default)]
struct Pending {
    bad_checksums: u32,
    truncated: u32,
    stuck: u32,
    foreign: u32,
    silent_until_ns: u64,
    down_until_ns: u64,
    disconnect: bool,
}

struct Shared {
    record: Mutex<Record>,
    pending: Mutex<Pending>,
    stop: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

enum Kind {
    Pty { link: PathBuf, dir: PathBuf },
    Tcp { address: SocketAddr },
}

/// A running emulator; stops (and removes its link) when dropped.
pub struct Emulator {
    shared: Arc<Shared>,
    kind: Kind,
    thread: Option<JoinHandle<()>>,
}

impl Emulator {
    /// An emulator on a pseudo-terminal, reached through [`Emulator::path`].
    pub fn pty(config: EmulatorConfig, source: RangeSource) -> std::io::Result<Emulator> {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let dir = std::env::temp_dir().join(format!(
            "hokuyo-emulator-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir)?;
        let link = dir.join("ttyACM");
        let pty = Pty::open(&link)?;
        let shared = Arc::new(Shared {
            record: Mutex::new(Record::default()),
            pending: Mutex::new(Pending::default()),
            stop: AtomicBool::new(false),
        });
        let mut sensor = Sensor::new(config, source, shared.clone());
        let thread_link = link.clone();
        let thread = std::thread::Builder::new()
            .name("hokuyo-emulator".into())
            .spawn(move || sensor.run(Wire::Pty(Some(pty), thread_link)))?;
        Ok(Emulator {
            shared,
            kind: Kind::Pty { link, dir },
            thread: Some(thread),
        })
    }

    /// An emulator listening on `127.0.0.1` (an ephemeral port).
    pub fn tcp(config: EmulatorConfig, source: RangeSource) -> std::io::Result<Emulator> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        listener.set_nonblocking(true)?;
        let address = listener.local_addr()?;
        let shared = Arc::new(Shared {
            record: Mutex::new(Record::default()),
            pending: Mutex::new(Pending::default()),
            stop: AtomicBool::new(false),
        });
        let mut sensor = Sensor::new(config, source, shared.clone());
        let thread = std::thread::Builder::new()
            .name("hokuyo-emulator".into())
            .spawn(move || sensor.run(Wire::Tcp(listener, None)))?;
        Ok(Emulator {
            shared,
            kind: Kind::Tcp { address },
            thread: Some(thread),
        })
    }

    /// The serial device path (pty emulators).
    pub fn path(&self) -> Option<&Path> {
        match &self.kind {
            Kind::Pty { link, .. } => Some(link),
            Kind::Tcp { .. } => None,
        }
    }

    /// The TCP address (TCP emulators).
    pub fn address(&self) -> Option<SocketAddr> {
        match &self.kind {
            Kind::Tcp { address } => Some(*address),
            Kind::Pty { .. } => None,
        }
    }

    pub fn inject(&self, fault: Fault) {
        let mut p = lock(&self.shared.pending);
        let now = monotonic_ns();
        match fault {
            Fault::BadChecksums(n) => p.bad_checksums += n,
            Fault::TruncatedLines(n) => p.truncated += n,
            Fault::StuckTimestamp(n) => p.stuck += n,
            Fault::RepliesWhileStreaming(n) => p.foreign += n,
            Fault::Silence(d) => p.silent_until_ns = now + d.as_nanos() as u64,
            Fault::Disconnect(d) => {
                p.disconnect = true;
                p.down_until_ns = now + d.as_nanos() as u64;
            }
        }
    }

    /// Every data frame sent so far.
    pub fn frames(&self) -> Vec<SentFrame> {
        lock(&self.shared.record).frames.clone()
    }

    /// Every command received so far.
    pub fn commands(&self) -> Vec<ReceivedCommand> {
        lock(&self.shared.record).commands.clone()
    }

    /// Links opened so far (TCP connections accepted, or pseudo-terminals
    /// created).
    pub fn connections(&self) -> u32 {
        lock(&self.shared.record).connections
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
        if let Kind::Pty { dir, .. } = &self.kind {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

// -----------------------------------------------------------------------------
// The wire: a pseudo-terminal master, or a TCP connection
// -----------------------------------------------------------------------------

struct Pty {
    master: std::fs::File,
    /// Held open so the terminal exists (and keeps its settings) while no
    /// driver has it open.
    _slave: OwnedFd,
}

impl Pty {
    /// A new raw-mode pseudo-terminal, with `link` pointing at its slave.
    fn open(link: &Path) -> std::io::Result<Pty> {
        let mut master: libc::c_int = -1;
        let mut slave: libc::c_int = -1;
        // SAFETY: openpty writes two fds into the valid out-pointers; the
        // name, termios and winsize pointers may be null.
        let rc = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                std::ptr::null(),
            )
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: both fds were just returned by openpty and are owned here.
        let (master, slave) =
            unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
        set_raw(slave.as_raw_fd())?;
        set_nonblocking(master.as_raw_fd())?;
        let name = slave_name(slave.as_raw_fd())?;
        let _ = std::fs::remove_file(link);
        std::os::unix::fs::symlink(&name, link)?;
        Ok(Pty {
            master: std::fs::File::from(master),
            _slave: slave,
        })
    }
}

fn set_raw(fd: RawFd) -> std::io::Result<()> {
    // SAFETY: a zeroed termios is a valid out-buffer for tcgetattr; fd is open.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(fd, &mut t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        libc::cfmakeraw(&mut t);
        if libc::tcsetattr(fd, libc::TCSANOW, &t) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

fn set_nonblocking(fd: RawFd) -> std::io::Result<()> {
    // SAFETY: fcntl on an open fd with valid flags.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags < 0 || libc::fcntl(fd, libc::F_SETFL, flags | libc::O_NONBLOCK) < 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

fn slave_name(fd: RawFd) -> std::io::Result<PathBuf> {
    let mut buf = [0 as libc::c_char; 128];
    // SAFETY: buf is writable for its length; ttyname_r NUL-terminates on success.
    let rc = unsafe { libc::ttyname_r(fd, buf.as_mut_ptr(), buf.len()) };
    if rc != 0 {
        return Err(std::io::Error::from_raw_os_error(rc));
    }
    // SAFETY: NUL-terminated by ttyname_r.
    let name = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) };
    Ok(PathBuf::from(name.to_string_lossy().into_owned()))
}

enum Wire {
    /// The terminal (absent while disconnected) and the link to it.
    Pty(Option<Pty>, PathBuf),
    Tcp(TcpListener, Option<TcpStream>),
}

impl Wire {
    fn fd(&self) -> Option<RawFd> {
        match self {
            Wire::Pty(Some(pty), _) => Some(pty.master.as_raw_fd()),
            Wire::Pty(None, _) => None,
            Wire::Tcp(_, Some(stream)) => Some(stream.as_raw_fd()),
            Wire::Tcp(listener, None) => Some(listener.as_raw_fd()),
        }
    }

    fn connected(&self) -> bool {
        matches!(self, Wire::Pty(Some(_), _) | Wire::Tcp(_, Some(_)))
    }

    /// Non-blocking read; `Ok(None)` means the other end closed.
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<Option<usize>> {
        let result = match self {
            Wire::Pty(Some(pty), _) => pty.master.read(buf),
            Wire::Tcp(_, Some(stream)) => stream.read(buf),
            _ => return Ok(Some(0)),
        };
        match result {
            Ok(0) if matches!(self, Wire::Tcp(..)) => Ok(None),
            Ok(n) => Ok(Some(n)),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
                Ok(Some(0))
            }
            // The pty master reads EIO while no slave is open: not an end.
            Err(e) if e.raw_os_error() == Some(libc::EIO) => Ok(Some(0)),
            Err(e) => Err(e),
        }
    }

    /// Non-blocking write; how much was taken.
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        let result = match self {
            Wire::Pty(Some(pty), _) => pty.master.write(bytes),
            Wire::Tcp(_, Some(stream)) => stream.write(bytes),
            _ => return Ok(bytes.len()),
        };
        match result {
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => Ok(0),
            Err(e) => Err(e),
        }
    }
}

// -----------------------------------------------------------------------------
// The emulated sensor
// -----------------------------------------------------------------------------

/// The output the sensor holds back when the host does not read (a real one
/// stalls on its USB buffer; frames beyond this are dropped).
const MAX_PENDING_OUTPUT: usize = 8 * 1024;

struct Stream {
    request: ScanRequest,
    /// Echo prefix of data frames (`MDssssEEEEcci`), the remaining count follows.
    echo: Vec<u8>,
    remaining: Option<u32>,
    next_scan: u64,
    skipped: u32,
}

struct Sensor {
    config: EmulatorConfig,
    source: RangeSource,
    shared: Arc<Shared>,
    origin_ns: u64,
    scip2: bool,
    time_adjust: bool,
    laser_on: bool,
    stream: Option<Stream>,
    steps: Vec<u32>,
    values: Vec<u32>,
    input: Vec<u8>,
    output: Vec<u8>,
    last_stamp: Option<u32>,
    down_until_ns: u64,
}

impl Sensor {
    fn new(config: EmulatorConfig, source: RangeSource, shared: Arc<Shared>) -> Sensor {
        let steps = vec![0; config.amax as usize + 1];
        let mut sensor = Sensor {
            origin_ns: monotonic_ns(),
            scip2: config.start != StartState::Scip1,
            time_adjust: config.start == StartState::TimeAdjust,
            laser_on: false,
            stream: None,
            steps,
            values: Vec::new(),
            input: Vec::new(),
            output: Vec::new(),
            last_stamp: None,
            down_until_ns: 0,
            config,
            source,
            shared,
        };
        if sensor.config.start == StartState::Streaming {
            let request = ScanRequest {
                start: sensor.config.amin as u16,
                end: sensor.config.amax as u16,
                cluster: 1,
                skip: 0,
                scans: 0,
            };
            sensor.start_stream(request);
        }
        sensor
    }

    fn period_ns(&self) -> u64 {
        60_000_000_000 / u64::from(self.config.scan_rpm.max(1))
    }

    fn step_ns(&self) -> u64 {
        self.period_ns() / u64::from(self.config.ares.max(1))
    }

    /// The 24-bit timer at host time `t_ns`.
    fn timer_ms(&self, t_ns: u64) -> u32 {
        let elapsed = t_ns.saturating_sub(self.origin_ns) / 1_000_000;
        ((u64::from(self.config.timer_start_ms) + elapsed) & 0xFF_FFFF) as u32
    }

    fn run(&mut self, mut wire: Wire) {
        if wire.connected() {
            lock(&self.shared.record).connections += 1;
        }
        let mut buf = [0u8; 4096];
        while !self.shared.stop.load(Ordering::Relaxed) {
            let now = monotonic_ns();
            self.handle_disconnect(&mut wire, now);
            self.reconnect(&mut wire, now);
            let silent = lock(&self.shared.pending).silent_until_ns > now;
            let timeout_ms = if self.output.is_empty() { 2 } else { 1 };
            if let Some(fd) = wire.fd() {
                let mut pfd = libc::pollfd {
                    fd,
                    events: if self.output.is_empty() {
                        libc::POLLIN
                    } else {
                        libc::POLLIN | libc::POLLOUT
                    },
                    revents: 0,
                };
                // SAFETY: one valid pollfd.
                unsafe { libc::poll(&mut pfd, 1, timeout_ms) };
            } else {
                std::thread::sleep(Duration::from_millis(2));
            }
            match wire.read(&mut buf) {
                Ok(Some(n)) => {
                    if !silent {
                        self.input.extend_from_slice(&buf[..n]);
                        self.handle_input(monotonic_ns());
                    }
                }
                Ok(None) | Err(_) => {
                    // The host closed the connection: the sensor keeps its
                    // state (a stream keeps running) and waits for the next.
                    if let Wire::Tcp(_, stream) = &mut wire {
                        *stream = None;
                    }
                    self.output.clear();
                    self.input.clear();
                }
            }
            self.scan_due(monotonic_ns(), silent, wire.connected());
            self.flush(&mut wire);
        }
    }

    fn handle_disconnect(&mut self, wire: &mut Wire, now: u64) {
        let mut pending = lock(&self.shared.pending);
        if !pending.disconnect {
            return;
        }
        pending.disconnect = false;
        self.down_until_ns = pending.down_until_ns.max(now);
        drop(pending);
        match wire {
            Wire::Pty(pty, link) => {
                *pty = None;
                let _ = std::fs::remove_file(&*link);
            }
            Wire::Tcp(_, stream) => *stream = None,
        }
        self.output.clear();
        self.input.clear();
    }

    fn reconnect(&mut self, wire: &mut Wire, now: u64) {
        let up = now >= self.down_until_ns;
        match wire {
            Wire::Pty(pty, link) => {
                if pty.is_none()
                    && up
                    && let Ok(new) = Pty::open(link)
                {
                    *pty = Some(new);
                    lock(&self.shared.record).connections += 1;
                }
            }
            Wire::Tcp(listener, stream) => {
                if stream.is_none()
                    && let Ok((client, _)) = listener.accept()
                {
                    // While down, connections are taken and dropped at once.
                    if up && client.set_nonblocking(true).is_ok() {
                        let _ = client.set_nodelay(true);
                        *stream = Some(client);
                        lock(&self.shared.record).connections += 1;
                    }
                }
            }
        }
    }

    fn flush(&mut self, wire: &mut Wire) {
        if self.output.is_empty() || !wire.connected() {
            return;
        }
        let mut written = 0;
        while written < self.output.len() {
            match wire.write(&self.output[written..]) {
                Ok(0) => break,
                Ok(n) => written += n,
                Err(_) => {
                    written = self.output.len();
                    break;
                }
            }
        }
        self.output.drain(..written);
    }

    fn handle_input(&mut self, now: u64) {
        while let Some(end) = self.input.iter().position(|&b| b == b'\n' || b == b'\r') {
            let line: Vec<u8> = self.input.drain(..=end).take(end).collect();
            if line.is_empty() {
                continue;
            }
            lock(&self.shared.record).commands.push(ReceivedCommand {
                host_ns: now,
                line: line.clone(),
                while_streaming: self.stream.is_some(),
            });
            self.command(&line, now);
        }
    }

    fn reply(&mut self, echo: &[u8], status: Status, body: &[u8]) {
        self.output.extend_from_slice(echo);
        self.output.push(b'\n');
        status.encode(&mut self.output);
        self.output.push(b'\n');
        self.output.extend_from_slice(body);
        self.output.push(b'\n');
    }

    fn command(&mut self, line: &[u8], now: u64) {
        let (bare, _tag) = codec::split_tag(line);
        if !self.scip2 {
            // SCIP 1.1 answers SCIP 2.0 commands with `E`, except the switch.
            if bare == b"SCIP2.0" {
                self.scip2 = true;
                self.reply(line, Status::Scip1(b'0'), b"");
            } else {
                self.reply(line, Status::Scip1(b'E'), b"");
            }
            return;
        }
        let Ok(command) = Command::parse(bare) else {
            self.reply(line, Status::Scip2(*b"0D"), b"");
            return;
        };
        if self.time_adjust && !matches!(command, Command::TimeAdjust(_)) {
            self.reply(line, Status::TIME_ADJUST_MODE, b"");
            return;
        }
        match command {
            Command::Scip2 => self.reply(line, Status::OK, b""),
            Command::Quit => {
                self.stream = None;
                self.laser_on = false;
                self.reply(line, Status::OK, b"");
            }
            Command::Reset => {
                self.stream = None;
                self.laser_on = false;
                self.time_adjust = false;
                self.config.timer_start_ms = 0;
                self.origin_ns = now;
                self.reply(line, Status::OK, b"");
            }
            Command::LaserOn => {
                let status = if self.laser_on { *b"02" } else { *b"00" };
                self.laser_on = true;
                self.reply(line, Status::Scip2(status), b"");
            }
            Command::Parameters => {
                let c = &self.config;
                let body = param_body(&[
                    ("MODL", c.model.clone()),
                    ("DMIN", c.dmin_mm.to_string()),
                    ("DMAX", c.dmax_mm.to_string()),
                    ("ARES", c.ares.to_string()),
                    ("AMIN", c.amin.to_string()),
                    ("AMAX", c.amax.to_string()),
                    ("AFRT", c.afrt.to_string()),
                    ("SCAN", c.scan_rpm.to_string()),
                ]);
                self.reply(line, Status::OK, &body);
            }
            Command::Version => {
                let body = param_body(&[
                    ("VEND", "Hokuyo Automatic Co.,Ltd.".into()),
                    (
                        "PROD",
                        format!("SOKUIKI Sensor TOP-URG {}", self.config.model),
                    ),
                    ("FIRM", "1.20.00(emulated)".into()),
                    ("PROT", "SCIP 2.0".into()),
                    ("SERI", "H0000000".into()),
                ]);
                self.reply(line, Status::OK, &body);
            }
            Command::Status => {
                let body = param_body(&[
                    ("MODL", self.config.model.clone()),
                    ("LASR", if self.laser_on { "ON" } else { "OFF" }.into()),
                    ("SCSP", format!("Initial({})", self.config.scan_rpm)),
                    (
                        "MESM",
                        if self.stream.is_some() {
                            "Measuring"
                        } else {
                            "Idle"
                        }
                        .into(),
                    ),
                    ("SBPS", "USB only".into()),
                    ("TIME", {
                        let mut t = Vec::new();
                        codec::encode(self.timer_ms(now), 4, &mut t);
                        String::from_utf8_lossy(&t).into_owned()
                    }),
                    ("STAT", "Stable 000 no error.".into()),
                ]);
                self.reply(line, Status::OK, &body);
            }
            Command::TimeAdjust(TimeAdjust::Enter) => {
                let status = if self.time_adjust { *b"02" } else { *b"00" };
                self.time_adjust = true;
                self.stream = None;
                self.laser_on = false;
                self.reply(line, Status::Scip2(status), b"");
            }
            Command::TimeAdjust(TimeAdjust::Read) => {
                if self.time_adjust {
                    let mut body = Vec::new();
                    codec::encode(self.timer_ms(now), 4, &mut body);
                    body.push(codec::checksum(&body));
                    body.push(b'\n');
                    self.reply(line, Status::OK, &body);
                } else {
                    self.reply(line, Status::Scip2(*b"04"), b"");
                }
            }
            Command::TimeAdjust(TimeAdjust::Leave) => {
                let status = if self.time_adjust { *b"00" } else { *b"03" };
                self.time_adjust = false;
                self.reply(line, Status::Scip2(status), b"");
            }
            Command::StreamDistances(request) => match self.check_request(&request) {
                Some(code) => self.reply(line, Status::Scip2(code), b""),
                None => {
                    self.reply(line, Status::OK, b"");
                    self.start_stream(request);
                }
            },
            Command::GetDistances(request) => {
                if let Some(code) = self.check_request(&request) {
                    self.reply(line, Status::Scip2(code), b"");
                } else if !self.laser_on {
                    self.reply(line, Status::Scip2(*b"10"), b"");
                } else {
                    let k = self.scan_index(now);
                    let stamp = self.timer_ms(self.scan_start_ns(k));
                    self.measure(k, &request);
                    let mut body = Vec::new();
                    codec::encode_scan_body(stamp, &self.values, 3, &mut body);
                    self.reply(line, Status::OK, &body);
                }
            }
        }
    }

    /// MD/GD parameter checks (§1.6: 04 end out of range, 05 end < start).
    fn check_request(&self, r: &ScanRequest) -> Option<[u8; 2]> {
        if u32::from(r.end) > self.config.amax {
            Some(*b"04")
        } else if r.end < r.start || u32::from(r.start) < self.config.amin {
            Some(*b"05")
        } else {
            None
        }
    }

    fn start_stream(&mut self, request: ScanRequest) {
        let mut echo = Vec::new();
        Command::StreamDistances(request).encode(&mut echo);
        echo.truncate(13);
        let now = monotonic_ns();
        self.laser_on = true;
        self.stream = Some(Stream {
            request,
            echo,
            remaining: (request.scans > 0).then_some(u32::from(request.scans)),
            next_scan: self.scan_index(now) + 1,
            skipped: 0,
        });
    }

    fn scan_index(&self, t_ns: u64) -> u64 {
        t_ns.saturating_sub(self.origin_ns) / self.period_ns()
    }

    fn scan_start_ns(&self, k: u64) -> u64 {
        self.origin_ns + k * self.period_ns()
    }

    /// The values of scan `k` for `request`: the minimum of each cluster's
    /// valid steps (an error code if none is valid, §1.8).
    fn measure(&mut self, k: u64, request: &ScanRequest) {
        self.steps.fill(0);
        (self.source)(k, &mut self.steps);
        self.values.clear();
        let cluster = usize::from(request.cluster.max(1));
        let range = usize::from(request.start)..=usize::from(request.end).min(self.steps.len() - 1);
        let steps = &self.steps[range];
        for group in steps.chunks(cluster) {
            let valid = group
                .iter()
                .copied()
                .filter(|&v| v >= self.config.dmin_mm)
                .min();
            self.values.push(valid.unwrap_or(group[0]));
        }
    }

    /// Sends the frame of every scan whose last requested step is measured.
    fn scan_due(&mut self, now: u64, silent: bool, connected: bool) {
        let Some(stream) = self.stream.as_ref() else {
            return;
        };
        let request = stream.request;
        let k = stream.next_scan;
        let ready_ns = self.scan_start_ns(k) + u64::from(request.end) * self.step_ns();
        if now < ready_ns {
            return;
        }
        // The motor does not wait: scans missed by a stalled loop are gone.
        let newest = self.scan_index(now.saturating_sub(u64::from(request.end) * self.step_ns()));
        let k = k.max(newest);
        if let Some(stream) = self.stream.as_mut() {
            stream.next_scan = k + 1;
            if stream.skipped < u32::from(request.skip) {
                stream.skipped += 1;
                return;
            }
            stream.skipped = 0;
        }
        if silent || !connected || self.output.len() > MAX_PENDING_OUTPUT {
            return;
        }
        self.send_frame(k, now);
    }

    fn send_frame(&mut self, k: u64, now: u64) {
        let Some(stream) = self.stream.as_ref() else {
            return;
        };
        let request = stream.request;
        let mut echo = stream.echo.clone();
        let remaining = stream.remaining;
        let step0_ns = self.scan_start_ns(k);
        let mut stamp = self.timer_ms(step0_ns);
        let (bad_sum, truncate, stuck, foreign) = {
            let mut p = lock(&self.shared.pending);
            let take = |n: &mut u32| {
                let t = *n > 0;
                *n = n.saturating_sub(1);
                t
            };
            (
                take(&mut p.bad_checksums),
                take(&mut p.truncated),
                take(&mut p.stuck),
                take(&mut p.foreign),
            )
        };
        if foreign {
            // An unsolicited reply, as a sensor that answers a command late
            // (here: a BM "already on") interleaves with its data frames.
            self.reply(b"BM", Status::Scip2(*b"02"), b"");
        }
        if stuck && let Some(last) = self.last_stamp {
            stamp = last;
        }
        self.last_stamp = Some(stamp);
        self.measure(k, &request);
        let mut body = Vec::new();
        codec::encode_scan_body(stamp, &self.values, 3, &mut body);
        if bad_sum || truncate {
            corrupt(&mut body, bad_sum, truncate);
        }
        let mut count = Vec::new();
        let _ = write!(count, "{:02}", remaining.unwrap_or(0).min(99));
        echo.extend_from_slice(&count);
        self.reply(&echo, Status::DATA, &body);
        lock(&self.shared.record).frames.push(SentFrame {
            timestamp_ms: stamp,
            step0_ns,
            sent_ns: now,
            first_step: u32::from(request.start),
            values: self.values.clone(),
            faulty: bad_sum || truncate || stuck,
        });
        if let Some(stream) = self.stream.as_mut()
            && let Some(left) = stream.remaining.as_mut()
        {
            *left = left.saturating_sub(1);
            if *left == 0 {
                self.stream = None;
            }
        }
    }
}

/// `KEY:VALUE;<sum>` lines with the sum over the part before `;` (§1.2).
fn param_body(fields: &[(&str, String)]) -> Vec<u8> {
    let mut body = Vec::new();
    for (key, value) in fields {
        let text = format!("{key}:{value}");
        body.extend_from_slice(text.as_bytes());
        body.push(b';');
        body.push(codec::checksum(text.as_bytes()));
        body.push(b'\n');
    }
    body
}

/// Breaks the 11th line of a scan body (a data line): its sum, or its tail.
fn corrupt(body: &mut Vec<u8>, bad_sum: bool, truncate: bool) {
    let mut starts = vec![0usize];
    starts.extend(
        body.iter()
            .enumerate()
            .filter(|(_, b)| **b == b'\n')
            .map(|(i, _)| i + 1),
    );
    let line = 10.min(starts.len().saturating_sub(3)).max(1);
    let (Some(&from), Some(&next)) = (starts.get(line), starts.get(line + 1)) else {
        return;
    };
    let end = next - 1; // the LF
    if truncate {
        let keep = from + (end - from) / 2;
        body.drain(keep..end);
    } else if bad_sum && end > from {
        body[end - 1] = if body[end - 1] == b'0' { b'1' } else { b'0' };
    }
}
