//! An ARCOS robot for tests (feature `test-support`): the firmware side of the
//! protocol on a real pseudo-terminal (openpty) or a real TCP socket, a
//! kinematic P3-AT behind it, SIPs every 100 ms, the firmware watchdog, and
//! injectable faults (docs/protocols.md §4.2, §5): bursts of bad checksums,
//! garbage bytes as from a poor USB-serial adapter, silence, the device
//! disappearing and coming back, a session left open by a previous client.
//!
//! The emulator records when it received each motion command and the wheel
//! speeds of every kinematic step, on its own clock, so tests assert on what
//! the robot did rather than on sleeps.
//!
//! This is the only mock: it sits at the device edge (RULES), and the driver
//! talks to it through the same serial and TCP code it uses on a robot.

use std::ffi::CStr;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::codec::{
    Arg, Frame, Framer, Name, Packet, RobotConfig, RobotIdentity, Sip, SipTail, cmd,
};

/// The firmware's settings.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub subtype: &'static str,
    /// Firmware watchdog, ms (reported in CONFIG).
    pub watchdog_ms: u16,
    pub sip_period: Duration,
    /// Reproduce real robots whose CONFIG checksum is always wrong (AriaCoda#15).
    pub config_checksum_wrong: bool,
    /// Send the optional SIP tail (battery ×10, charge state, ROTVEL).
    pub sip_tail: bool,
    /// CONFIG allows HOSTBAUD.
    pub reset_baud: bool,
    /// After HOSTBAUD the robot is not heard for 1.2 s, as when the new rate
    /// does not work over the cable (the driver must fall back).
    pub hostbaud_unanswered: bool,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            subtype: "p3at-sh",
            watchdog_ms: 2000,
            sip_period: Duration::from_millis(100),
            config_checksum_wrong: true,
            sip_tail: false,
            reset_baud: true,
            hostbaud_unanswered: false,
        }
    }
}

/// A fault to inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The next `n` SIPs go out with a corrupted checksum.
    BadChecksums(u32),
    /// `n` bytes of seeded garbage, now.
    Garbage(usize),
    /// Neither send nor receive for this long (the firmware keeps running).
    Silence(Duration),
    /// The device vanishes (pty closed / TCP dropped and refused) for this long.
    Disappear(Duration),
    /// A previous client opened the robot and died: the robot is open, SIPs flow.
    SessionLeftOpen,
    /// The e-stop button.
    EStop(bool),
}

/// One motion-related command the firmware received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionEvent {
    pub at: Instant,
    pub command: u8,
    pub value: i32,
}

/// One kinematic step's wheel speeds (mm/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelSample {
    pub at: Instant,
    pub left_mmps: f64,
    pub right_mmps: f64,
}

/// What the emulated robot is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotSnapshot {
    pub open: bool,
    pub motors_enabled: bool,
    pub v_mmps: f64,
    pub omega_degps: f64,
    pub x_mm: f64,
    pub y_mm: f64,
    pub th_rad: f64,
    pub host_baud: Option<i32>,
    pub watchdog_trips: u64,
    pub closes: u64,
    pub sips_sent: u64,
    pub connections: u64,
}

/// The emulated robot's track (mm): ω = (R − L)/2 × DiffConvFactor with the
/// p3at-sh DiffConvFactor 0.0034 (docs/protocols.md §2.7).
const TRACK_MM: f64 = 2.0 / 0.0034;
const STEP: Duration = Duration::from_millis(10);
const ANGLE_CONV: f64 = 0.001534;

struct Firmware {
    config: EmulatorConfig,
    sync_step: u8,
    open: bool,
    motors: bool,
    estop: bool,
    target_v: f64,
    target_w: f64,
    v: f64,
    w: f64,
    v_max: f64,
    w_max: f64,
    accel: f64,
    decel: f64,
    raccel: f64,
    rdecel: f64,
    x: f64,
    y: f64,
    th: f64,
    last_command: Instant,
    bad_checksums: u32,
    silent_until: Option<Instant>,
    absent_until: Option<Instant>,
    garbage: usize,
    rng: u64,
    host_baud: Option<i32>,
    watchdog_trips: u64,
    closes: u64,
    sips_sent: u64,
    connections: u64,
    motion: Vec<MotionEvent>,
    wheels: Vec<WheelSample>,
    out: Vec<u8>,
}

const LOG_CAPACITY: usize = 200_000;

impl Firmware {
    fn new(config: EmulatorConfig, now: Instant) -> Firmware {
        Firmware {
            config,
            sync_step: 0,
            open: false,
            motors: false,
            estop: false,
            target_v: 0.0,
            target_w: 0.0,
            v: 0.0,
            w: 0.0,
            v_max: 1200.0,
            w_max: 300.0,
            accel: 300.0,
            decel: 300.0,
            raccel: 100.0,
            rdecel: 100.0,
            x: 0.0,
            y: 0.0,
            th: 0.0,
            last_command: now,
            bad_checksums: 0,
            silent_until: None,
            absent_until: None,
            garbage: 0,
            rng: 0x9E37_79B9_7F4A_7C15,
            host_baud: None,
            watchdog_trips: 0,
            closes: 0,
            sips_sent: 0,
            connections: 0,
            motion: Vec::new(),
            wheels: Vec::new(),
            out: Vec::with_capacity(4096),
        }
    }

    fn send(&mut self, packet: &Packet) {
        self.out.extend_from_slice(packet.as_bytes());
    }

    fn robot_config(&self) -> RobotConfig {
        RobotConfig {
            robot_type: Name::new(b"Pioneer"),
            subtype: Name::new(self.config.subtype.as_bytes()),
            serial: Name::new(b"EMU0001"),
            rot_vel_top: 300,
            trans_vel_top: 1200,
            rot_accel_top: 300,
            trans_accel_top: 2000,
            pwm_max: 1000,
            name: Name::new(b"emulator"),
            sip_cycle_ms: self.config.sip_period.as_millis().clamp(10, 250) as u8,
            watchdog_ms: self.config.watchdog_ms,
            rot_vel_max: self.w_max.round() as u16,
            trans_vel_max: self.v_max.round() as u16,
            rot_accel: self.raccel.round() as u16,
            rot_decel: self.rdecel.round() as u16,
            trans_accel: self.accel.min(2000.0).round() as u16,
            trans_decel: self.decel.min(2000.0).round() as u16,
            front_bumps: Some(5),
            rear_bumps: Some(5),
            has_charger: Some(0),
            sonar_cycle: Some(40),
            reset_baud: self.config.reset_baud,
            ..RobotConfig::default()
        }
    }

    fn handle(&mut self, packet: &Packet, now: Instant) {
        let payload = packet.payload();
        let number = payload[0];
        let value = match Arg::decode(&payload[1..]) {
            Some((Arg::Int(v), _)) => Some(v),
            _ => None,
        };
        if !self.open {
            // Before OPEN only the syncs (and OPEN itself) mean anything.
            match number {
                cmd::SYNC0 => {
                    self.sync_step = 1;
                    self.send(&Packet::command(cmd::SYNC0, Arg::None));
                }
                cmd::SYNC1 if self.sync_step == 1 => {
                    self.sync_step = 2;
                    self.send(&Packet::command(cmd::SYNC1, Arg::None));
                }
                cmd::SYNC2 if self.sync_step == 2 => {
                    self.sync_step = 3;
                    let id = RobotIdentity {
                        name: Name::new(b"emulator"),
                        robot_type: Name::new(b"Pioneer"),
                        subtype: Name::new(self.config.subtype.as_bytes()),
                    };
                    self.send(&id.encode());
                }
                cmd::OPEN if self.sync_step == 3 => self.open_session(now),
                _ => {}
            }
            return;
        }
        self.last_command = now;
        let motion = |this: &mut Firmware, v: i32| {
            if this.motion.len() < LOG_CAPACITY {
                this.motion.push(MotionEvent {
                    at: now,
                    command: number,
                    value: v,
                });
            }
        };
        match (number, value) {
            (cmd::CLOSE, _) => {
                self.open = false;
                self.sync_step = 0;
                self.motors = false;
                self.target_v = 0.0;
                self.target_w = 0.0;
                self.closes += 1;
            }
            (cmd::ENABLE, Some(v)) => self.motors = v != 0,
            (cmd::SETV, Some(v)) => self.v_max = f64::from(v.clamp(0, 1200)),
            (cmd::SETRV, Some(v)) => self.w_max = f64::from(v.clamp(0, 300)),
            (cmd::SETA, Some(v)) if v > 0 => self.accel = f64::from(v),
            (cmd::SETA, Some(v)) if v < 0 => self.decel = f64::from(-v),
            (cmd::SETRA, Some(v)) if v > 0 => self.raccel = f64::from(v),
            (cmd::SETRA, Some(v)) if v < 0 => self.rdecel = f64::from(-v),
            (cmd::VEL, Some(v)) => {
                motion(self, v);
                self.target_v = f64::from(v);
            }
            (cmd::RVEL, Some(v)) => {
                motion(self, v);
                self.target_w = f64::from(v);
            }
            (cmd::STOP, _) | (cmd::E_STOP, _) => {
                motion(self, 0);
                self.target_v = 0.0;
                self.target_w = 0.0;
                if number == cmd::E_STOP {
                    self.v = 0.0;
                    self.w = 0.0;
                }
            }
            (cmd::CONFIG, _) => {
                let packet = self
                    .robot_config()
                    .encode(self.config.config_checksum_wrong);
                self.send(&packet);
            }
            (cmd::HOSTBAUD, Some(v)) => {
                self.host_baud = Some(v);
                if self.config.hostbaud_unanswered {
                    self.silent_until = Some(now + Duration::from_millis(1200));
                }
            }
            _ => {} // PULSE, SONAR, OPEN again, …: accepted, no effect
        }
    }

    fn open_session(&mut self, now: Instant) {
        self.open = true;
        self.sync_step = 0;
        self.motors = false;
        self.target_v = 0.0;
        self.target_w = 0.0;
        self.last_command = now;
    }

    /// One kinematic step: acceleration-limited approach to the targets, the
    /// watchdog, odometry.
    fn step(&mut self, now: Instant, dt: f64) {
        let watchdog = Duration::from_millis(u64::from(self.config.watchdog_ms));
        if self.open
            && self.config.watchdog_ms > 0
            && now.duration_since(self.last_command) > watchdog
            && (self.target_v != 0.0 || self.target_w != 0.0)
        {
            self.target_v = 0.0;
            self.target_w = 0.0;
            self.watchdog_trips += 1;
        }
        let live = self.open && self.motors && !self.estop;
        let (tv, tw) = if live {
            (
                self.target_v.clamp(-self.v_max, self.v_max),
                self.target_w.clamp(-self.w_max, self.w_max),
            )
        } else {
            (0.0, 0.0)
        };
        if self.estop {
            self.v = 0.0;
            self.w = 0.0;
        }
        let approach = |cur: f64, target: f64, acc: f64, dec: f64| {
            let speeding_up =
                target.abs() > cur.abs() && target.signum() == cur.signum() || cur == 0.0;
            let rate = if speeding_up { acc } else { dec } * dt;
            if (target - cur).abs() <= rate {
                target
            } else {
                cur + rate * (target - cur).signum()
            }
        };
        self.v = approach(self.v, tv, self.accel, self.decel);
        self.w = approach(self.w, tw, self.raccel, self.rdecel);
        let w_rad = self.w.to_radians();
        self.x += self.v * self.th.cos() * dt;
        self.y += self.v * self.th.sin() * dt;
        self.th = interfaces::geometry::wrap_angle(self.th + w_rad * dt);
        let half = w_rad * TRACK_MM / 2.0;
        if self.wheels.len() < LOG_CAPACITY {
            self.wheels.push(WheelSample {
                at: now,
                left_mmps: self.v - half,
                right_mmps: self.v + half,
            });
        }
    }

    fn sip(&mut self) -> Packet {
        let half = self.w.to_radians() * TRACK_MM / 2.0;
        let counter = |mm: f64| (mm.round() as i64).rem_euclid(0x8000) as u16;
        let mut sip = Sip {
            moving: self.v != 0.0 || self.w != 0.0,
            x: counter(self.x),
            y: counter(self.y),
            th: (self.th / ANGLE_CONV).round() as i16,
            left_vel: (self.v - half).round() as i16,
            right_vel: (self.v + half).round() as i16,
            battery_x10: 130,
            flags: u16::from(self.motors) | if self.estop { Sip::FLAG_ESTOP } else { 0 },
            ..Sip::default()
        };
        if self.config.sip_tail {
            sip.tail = SipTail {
                battery_x10: Some(131),
                charge_state: Some(0),
                rot_vel_x10: Some((self.w * 10.0).round() as i16),
                ..SipTail::default()
            };
        }
        let mut packet = sip.encode();
        if self.bad_checksums > 0 {
            self.bad_checksums -= 1;
            packet = packet.corrupted();
        }
        self.sips_sent += 1;
        packet
    }

    fn next_random(&mut self) -> u8 {
        // xorshift64, fixed seed: the same garbage every run.
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        (self.rng >> 24) as u8
    }
}

/// The byte channel to the driver.
enum Port {
    Pty {
        master: OwnedFd,
        _slave: OwnedFd,
        link: PathBuf,
    },
    /// The pty is gone; `link` dangles until the device returns.
    PtyAbsent { link: PathBuf },
    Tcp {
        listener: TcpListener,
        client: Option<TcpStream>,
        /// The device is away: connections are accepted and dropped at once.
        refusing: bool,
    },
}

impl Port {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        match self {
            Port::Pty { master, .. } => {
                // SAFETY: a valid, open descriptor and a buffer of buf.len() bytes.
                let n =
                    unsafe { libc::read(master.as_raw_fd(), buf.as_mut_ptr().cast(), buf.len()) };
                n.max(0) as usize
            }
            Port::PtyAbsent { .. } => 0,
            Port::Tcp {
                listener,
                client,
                refusing,
            } => {
                if let Ok((stream, _)) = listener.accept() {
                    if *refusing {
                        drop(stream);
                        return 0;
                    }
                    let _ = stream.set_nonblocking(true);
                    let _ = stream.set_nodelay(true);
                    *client = Some(stream);
                }
                let Some(stream) = client.as_mut() else {
                    return 0;
                };
                match stream.read(buf) {
                    Ok(0) => {
                        *client = None;
                        0
                    }
                    Ok(n) => n,
                    Err(e) if e.kind() == ErrorKind::WouldBlock => 0,
                    Err(_) => {
                        *client = None;
                        0
                    }
                }
            }
        }
    }

    fn write(&mut self, bytes: &[u8]) {
        match self {
            Port::Pty { master, .. } => {
                let mut at = 0;
                let mut tries = 0;
                while at < bytes.len() && tries < 100 {
                    // SAFETY: valid descriptor, in-bounds slice.
                    let n = unsafe {
                        libc::write(
                            master.as_raw_fd(),
                            bytes[at..].as_ptr().cast(),
                            bytes.len() - at,
                        )
                    };
                    if n > 0 {
                        at += n as usize;
                    } else {
                        tries += 1;
                        std::thread::sleep(Duration::from_micros(200));
                    }
                }
            }
            Port::PtyAbsent { .. } => {}
            Port::Tcp { client, .. } => {
                if let Some(stream) = client.as_mut() {
                    let _ = stream.set_nonblocking(false);
                    if stream.write_all(bytes).is_err() {
                        *client = None;
                    } else {
                        let _ = stream.set_nonblocking(true);
                    }
                }
            }
        }
    }
}

/// Opens a pseudo-terminal in raw mode; returns (master, slave, slave path).
fn open_pty() -> std::io::Result<(OwnedFd, OwnedFd, PathBuf)> {
    let mut master = 0;
    let mut slave = 0;
    // SAFETY: openpty writes two descriptors; null name/termios/winsize are allowed.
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
    // SAFETY: both descriptors were just returned by openpty and are ours.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    // SAFETY: termios is plain data; the calls get valid descriptors and pointers.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(slave.as_raw_fd(), &mut t) == 0 {
            libc::cfmakeraw(&mut t);
            libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &t);
        }
        let flags = libc::fcntl(master.as_raw_fd(), libc::F_GETFL);
        libc::fcntl(master.as_raw_fd(), libc::F_SETFL, flags | libc::O_NONBLOCK);
    }
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: the buffer is 128 bytes and ptsname_r NUL-terminates within it.
    let rc = unsafe { libc::ptsname_r(master.as_raw_fd(), name.as_mut_ptr(), name.len()) };
    if rc != 0 {
        return Err(std::io::Error::from_raw_os_error(rc));
    }
    // SAFETY: NUL-terminated by ptsname_r.
    let path = unsafe { CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    Ok((master, slave, PathBuf::from(path)))
}

/// Points `link` at `target`, atomically (as udev's /dev/serial/by-id links).
fn point_link(link: &Path, target: &Path) -> std::io::Result<()> {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}

/// A running emulated robot; stopped when dropped.
pub struct Emulator {
    shared: Arc<Mutex<Firmware>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    address: String,
}

impl Emulator {
    /// A robot on a pseudo-terminal. The driver opens [`Emulator::address`], a
    /// stable symlink to the current pty (re-pointed when the device returns).
    pub fn pty(config: EmulatorConfig) -> std::io::Result<Emulator> {
        static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let dir = std::env::temp_dir().join(format!("pioneer-emu-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let link = dir.join(format!("tty{}", NEXT.fetch_add(1, Ordering::Relaxed)));
        let (master, slave, path) = open_pty()?;
        point_link(&link, &path)?;
        let address = link.to_string_lossy().into_owned();
        Ok(Self::spawn(
            config,
            Port::Pty {
                master,
                _slave: slave,
                link,
            },
            address,
        ))
    }

    /// A robot on a TCP socket on the loopback (as MobileSim serves port 8101).
    pub fn tcp(config: EmulatorConfig) -> std::io::Result<Emulator> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        listener.set_nonblocking(true)?;
        let address = listener.local_addr()?.to_string();
        Ok(Self::spawn(
            config,
            Port::Tcp {
                listener,
                client: None,
                refusing: false,
            },
            address,
        ))
    }

    fn spawn(config: EmulatorConfig, port: Port, address: String) -> Emulator {
        let now = Instant::now();
        let shared = Arc::new(Mutex::new(Firmware::new(config, now)));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let shared = shared.clone();
            let stop = stop.clone();
            std::thread::spawn(move || run(port, &shared, &stop))
        };
        Emulator {
            shared,
            stop,
            thread: Some(thread),
            address,
        }
    }

    /// The serial device path (pty) or `host:port` (TCP) to give the driver.
    pub fn address(&self) -> &str {
        &self.address
    }

    fn firmware(&self) -> MutexGuard<'_, Firmware> {
        match self.shared.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        }
    }

    pub fn inject(&self, fault: Fault) {
        let now = Instant::now();
        let mut fw = self.firmware();
        match fault {
            Fault::BadChecksums(n) => fw.bad_checksums += n,
            Fault::Garbage(n) => fw.garbage += n,
            Fault::Silence(d) => fw.silent_until = Some(now + d),
            Fault::Disappear(d) => fw.absent_until = Some(now + d),
            Fault::SessionLeftOpen => fw.open_session(now),
            Fault::EStop(on) => fw.estop = on,
        }
    }

    pub fn snapshot(&self) -> RobotSnapshot {
        let fw = self.firmware();
        RobotSnapshot {
            open: fw.open,
            motors_enabled: fw.motors,
            v_mmps: fw.v,
            omega_degps: fw.w,
            x_mm: fw.x,
            y_mm: fw.y,
            th_rad: fw.th,
            host_baud: fw.host_baud,
            watchdog_trips: fw.watchdog_trips,
            closes: fw.closes,
            sips_sent: fw.sips_sent,
            connections: fw.connections,
        }
    }

    /// Every motion command received (VEL, RVEL, STOP, E_STOP), in order.
    pub fn motion_log(&self) -> Vec<MotionEvent> {
        self.firmware().motion.clone()
    }

    /// The wheel speeds of every kinematic step (10 ms), in order.
    pub fn wheel_log(&self) -> Vec<WheelSample> {
        self.firmware().wheels.clone()
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn run(mut port: Port, shared: &Mutex<Firmware>, stop: &AtomicBool) {
    let mut framer = Framer::new();
    let mut buf = [0u8; 512];
    let mut next_step = Instant::now() + STEP;
    let mut next_sip = Instant::now();
    let mut present = true;
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        let mut fw = match shared.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        // The device vanishing and returning.
        let absent = fw.absent_until.is_some_and(|t| now < t);
        if absent && present {
            present = false;
            port = vanish(port);
            framer.clear();
        } else if !absent && !present {
            match reappear(port) {
                Ok(p) => {
                    port = p;
                    present = true;
                    fw.absent_until = None;
                }
                Err(p) => port = p,
            }
        }
        let silent = fw.silent_until.is_some_and(|t| now < t);
        if present {
            let had_client = matches!(
                &port,
                Port::Tcp {
                    client: Some(_),
                    ..
                }
            );
            let n = port.read(&mut buf);
            if !had_client
                && matches!(
                    &port,
                    Port::Tcp {
                        client: Some(_),
                        ..
                    }
                )
            {
                fw.connections += 1;
            }
            if !silent {
                let mut at = 0;
                while at < n {
                    at += framer.push(&buf[at..n]);
                    while let Some(frame) = framer.next_frame() {
                        if let Frame::Valid(p) = frame {
                            fw.handle(&p, now);
                        }
                    }
                }
            }
        }
        while now >= next_step {
            let dt = STEP.as_secs_f64();
            fw.step(next_step, dt);
            next_step += STEP;
        }
        if now >= next_sip {
            next_sip = now + fw.config.sip_period;
            if fw.open && !silent {
                let sip = fw.sip();
                fw.send(&sip);
            }
        }
        while fw.garbage > 0 && !silent {
            fw.garbage -= 1;
            let b = fw.next_random();
            fw.out.push(b);
        }
        if present && !silent && !fw.out.is_empty() {
            let out = std::mem::take(&mut fw.out);
            port.write(&out);
            fw.out = out;
            fw.out.clear();
        } else if !present || silent {
            fw.out.clear();
        }
        drop(fw);
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The device goes away: the pty is closed (its node disappears, the driver's
/// reads fail), or the TCP client is dropped and new ones refused.
fn vanish(port: Port) -> Port {
    match port {
        Port::Pty { link, .. } | Port::PtyAbsent { link } => {
            // master and slave are closed here.
            let _ = std::fs::remove_file(&link);
            Port::PtyAbsent { link }
        }
        Port::Tcp { listener, .. } => Port::Tcp {
            listener,
            client: None,
            refusing: true,
        },
    }
}

/// The device returns: a new pty behind the same link path, or TCP accepting again.
fn reappear(port: Port) -> Result<Port, Port> {
    match port {
        Port::PtyAbsent { link } => match open_pty() {
            Ok((master, slave, path)) if point_link(&link, &path).is_ok() => Ok(Port::Pty {
                master,
                _slave: slave,
                link,
            }),
            _ => Err(Port::PtyAbsent { link }),
        },
        Port::Tcp {
            listener, client, ..
        } => Ok(Port::Tcp {
            listener,
            client,
            refusing: false,
        }),
        other => Ok(other),
    }
}
