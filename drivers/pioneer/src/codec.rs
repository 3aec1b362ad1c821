//! The ARCOS / P2OS wire format, pure: framing and checksum, argument types,
//! client commands, and the server packets a driver reads (the SYNC2 reply, the
//! standard SIP, the CONFIG packet). No I/O and no clock here.
//!
//! Every fact is from docs/protocols.md §2 (ARIA `reedhedges/AriaCoda` and
//! `allenh1/p2os`, cited there).

/// First two bytes of every packet (docs/protocols.md §2.2).
pub const HEADER: [u8; 2] = [0xFA, 0xFB];
/// "spec says packet max size is 200" (ARIA, docs/protocols.md §2.2): header
/// (3 bytes) + payload + checksum (2 bytes).
pub const MAX_PACKET: usize = 200;
/// The largest COUNT byte: payload + checksum of a 200-byte packet.
pub const MAX_COUNT: usize = MAX_PACKET - 3;
/// The smallest COUNT: a 1-byte payload (the command or type byte) + checksum.
pub const MIN_COUNT: usize = 3;

/// Argument type bytes (docs/protocols.md §2.2).
pub const ARG_INT: u8 = 0x3B;
pub const ARG_NEG_INT: u8 = 0x1B;
pub const ARG_STR: u8 = 0x2B;

/// Client command numbers used by the driver (docs/protocols.md §2.3).
pub mod cmd {
    pub const SYNC0: u8 = 0;
    pub const PULSE: u8 = 0;
    pub const SYNC1: u8 = 1;
    pub const OPEN: u8 = 1;
    pub const SYNC2: u8 = 2;
    pub const CLOSE: u8 = 2;
    pub const ENABLE: u8 = 4;
    pub const SETA: u8 = 5;
    pub const SETV: u8 = 6;
    pub const SETRV: u8 = 10;
    pub const VEL: u8 = 11;
    pub const CONFIG: u8 = 18;
    pub const ENCODER: u8 = 19;
    pub const RVEL: u8 = 21;
    pub const SETRA: u8 = 23;
    pub const SONAR: u8 = 28;
    pub const STOP: u8 = 29;
    pub const HOSTBAUD: u8 = 50;
    pub const E_STOP: u8 = 55;
}

/// Server packet type bytes (docs/protocols.md §2.4).
pub mod packet_type {
    /// Standard SIP, robot stopped.
    pub const SIP_STOPPED: u8 = 0x32;
    /// Standard SIP, robot moving.
    pub const SIP_MOVING: u8 = 0x33;
    /// Reply to CONFIG.
    pub const CONFIG: u8 = 0x20;
}

/// The 16-bit ARCOS checksum of a payload: the sum of big-endian byte pairs,
/// and the last byte of an odd payload XORed in — not added (docs/protocols.md §2.2).
pub fn checksum(payload: &[u8]) -> u16 {
    let mut pairs = payload.chunks_exact(2);
    let mut c: u16 = 0;
    for pair in pairs.by_ref() {
        c = c.wrapping_add(u16::from_be_bytes([pair[0], pair[1]]));
    }
    if let [last] = pairs.remainder() {
        c ^= u16::from(*last);
    }
    c
}

/// One encoded packet, in a fixed buffer (no heap in the steady-state loop).
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct Packet {
    bytes: [u8; MAX_PACKET],
    len: usize,
}

impl core::fmt::Debug for Packet {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Packet(")?;
        for (i, b) in self.as_bytes().iter().enumerate() {
            if i > 0 {
                write!(f, " ")?;
            }
            write!(f, "{b:02X}")?;
        }
        write!(f, ")")
    }
}

/// Why a packet could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("payload of {0} bytes does not fit a packet (at most {max})", max = MAX_COUNT - 2)]
    TooLong(usize),
    #[error("empty payload: a packet needs a command or type byte")]
    Empty,
}

impl Packet {
    /// Frames `payload`: header, COUNT = payload + 2, payload, checksum high then low.
    pub fn from_payload(payload: &[u8]) -> Result<Packet, EncodeError> {
        if payload.is_empty() {
            return Err(EncodeError::Empty);
        }
        if payload.len() + 2 > MAX_COUNT {
            return Err(EncodeError::TooLong(payload.len()));
        }
        let mut bytes = [0u8; MAX_PACKET];
        bytes[..2].copy_from_slice(&HEADER);
        bytes[2] = (payload.len() + 2) as u8;
        bytes[3..3 + payload.len()].copy_from_slice(payload);
        let c = checksum(payload).to_be_bytes();
        bytes[3 + payload.len()..5 + payload.len()].copy_from_slice(&c);
        Ok(Packet {
            bytes,
            len: payload.len() + 5,
        })
    }

    /// A client command with its argument.
    pub fn command(number: u8, arg: Arg<'_>) -> Packet {
        let mut payload = [0u8; MAX_COUNT - 2];
        payload[0] = number;
        let n = 1 + arg.encode(&mut payload[1..]);
        // Every argument fits: ints are 3 bytes, strings are cut to fit.
        Packet::from_payload(&payload[..n]).unwrap_or(Packet::EMPTY_PULSE)
    }

    /// A command with an integer argument, clamped to what the wire carries.
    pub fn command_int(number: u8, value: i32) -> Packet {
        Packet::command(number, Arg::Int(value))
    }

    /// PULSE (SYNC0): `FA FB 03 00 00 00`, the fallback of [`Packet::command`].
    const EMPTY_PULSE: Packet = {
        let mut bytes = [0u8; MAX_PACKET];
        bytes[0] = 0xFA;
        bytes[1] = 0xFB;
        bytes[2] = 3;
        Packet { bytes, len: 6 }
    };

    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }

    /// The same packet with its checksum broken (fault injection, tests).
    pub fn corrupted(mut self) -> Packet {
        self.bytes[self.len - 1] ^= 0xFF;
        self
    }

    /// The payload: command number or packet type, then its data.
    pub fn payload(&self) -> &[u8] {
        &self.bytes[3..self.len - 2]
    }

    /// The command number or packet type.
    pub fn kind(&self) -> u8 {
        self.bytes[3]
    }
}

/// A command argument (docs/protocols.md §2.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arg<'a> {
    /// No argument: a 1-byte payload (SYNC0, PULSE, STOP, E_STOP).
    None,
    /// An integer: positive as `0x3B` + u16 LE, negative as `0x1B` + the
    /// magnitude as u16 LE (sign–magnitude). Clamped to ±32767.
    Int(i32),
    /// A string: `0x2B`, a length byte, the bytes (cut to fit a packet).
    Str(&'a [u8]),
}

impl Arg<'_> {
    /// The largest integer magnitude an argument carries.
    pub const INT_MAX: i32 = 32767;

    fn encode(&self, out: &mut [u8]) -> usize {
        match *self {
            Arg::None => 0,
            Arg::Int(v) => {
                let v = v.clamp(-Self::INT_MAX, Self::INT_MAX);
                out[0] = if v < 0 { ARG_NEG_INT } else { ARG_INT };
                out[1..3].copy_from_slice(&(v.unsigned_abs() as u16).to_le_bytes());
                3
            }
            Arg::Str(s) => {
                let n = s.len().min(out.len() - 2).min(255);
                out[0] = ARG_STR;
                out[1] = n as u8;
                out[2..2 + n].copy_from_slice(&s[..n]);
                2 + n
            }
        }
    }

    /// Decodes an argument (the emulator's side of the wire). Returns the
    /// argument and the bytes it took.
    pub fn decode(bytes: &[u8]) -> Option<(Arg<'_>, usize)> {
        match bytes {
            [] => Some((Arg::None, 0)),
            [ARG_INT, lo, hi, ..] => Some((Arg::Int(i32::from(u16::from_le_bytes([*lo, *hi]))), 3)),
            [ARG_NEG_INT, lo, hi, ..] => {
                Some((Arg::Int(-i32::from(u16::from_le_bytes([*lo, *hi]))), 3))
            }
            [ARG_STR, len, rest @ ..] if rest.len() >= usize::from(*len) => {
                let n = usize::from(*len);
                Some((Arg::Str(&rest[..n]), 2 + n))
            }
            _ => None,
        }
    }
}

// ---------------------------------------------------------------------------------------
// Receiving: byte-level framing with resynchronisation
// ---------------------------------------------------------------------------------------

/// What the framer found in the byte stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// A packet whose checksum matched.
    Valid(Packet),
    /// A complete packet whose checksum did not match. Kept because one packet,
    /// CONFIG, arrives with a wrong checksum on real robots and is validated by
    /// its fields instead (docs/protocols.md §2.11 item 4); the framer has
    /// already resynchronised past its first byte.
    BadChecksum(Packet),
}

/// Byte-level framing: hunts for `FA FB`, takes COUNT, waits for the whole
/// packet, verifies the full 16-bit checksum (unlike p2os, docs/protocols.md
/// §2.11 item 1). On a bad checksum or an impossible COUNT it drops one byte
/// and hunts again, so a packet that started inside the garbage is still found
/// (docs/protocols.md §2.11 item 5, §5 item 2).
#[derive(Debug, Clone)]
pub struct Framer {
    buf: [u8; Framer::CAPACITY],
    len: usize,
    /// Counters since creation, for diagnostics.
    pub stats: FramerStats,
}

/// What the framer has thrown away.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FramerStats {
    pub bad_checksums: u64,
    pub bad_counts: u64,
    pub skipped_bytes: u64,
    pub packets: u64,
}

impl Default for Framer {
    fn default() -> Self {
        Framer::new()
    }
}

impl Framer {
    /// Two maximal packets: room to hold one while the next is hunted.
    const CAPACITY: usize = 2 * MAX_PACKET;

    pub fn new() -> Framer {
        Framer {
            buf: [0; Self::CAPACITY],
            len: 0,
            stats: FramerStats::default(),
        }
    }

    /// Forgets any partial packet (after a reconnect or a baud change).
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Bytes waiting for the rest of their packet.
    pub fn pending(&self) -> usize {
        self.len
    }

    /// Takes as many bytes of `input` as fit; returns how many. Call
    /// [`Framer::next_frame`] until `None` before pushing again.
    pub fn push(&mut self, input: &[u8]) -> usize {
        let room = Self::CAPACITY - self.len;
        let n = room.min(input.len());
        self.buf[self.len..self.len + n].copy_from_slice(&input[..n]);
        self.len += n;
        n
    }

    fn drop_front(&mut self, n: usize) {
        let n = n.min(self.len);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    /// The next packet in the buffered bytes, or `None` if more bytes are needed.
    pub fn next_frame(&mut self) -> Option<Frame> {
        loop {
            // Hunt for FA FB.
            let start = self.buf[..self.len]
                .windows(2)
                .position(|w| w == HEADER)
                .unwrap_or(self.len.saturating_sub(usize::from(
                    self.len > 0 && self.buf[self.len - 1] == HEADER[0],
                )));
            if start > 0 {
                self.stats.skipped_bytes += start as u64;
                self.drop_front(start);
            }
            if self.len < 3 {
                return None;
            }
            let count = usize::from(self.buf[2]);
            if !(MIN_COUNT..=MAX_COUNT).contains(&count) {
                self.stats.bad_counts += 1;
                self.stats.skipped_bytes += 1;
                self.drop_front(1);
                continue;
            }
            let total = 3 + count;
            if self.len < total {
                return None;
            }
            let mut bytes = [0u8; MAX_PACKET];
            bytes[..total].copy_from_slice(&self.buf[..total]);
            let packet = Packet { bytes, len: total };
            let sent = u16::from_be_bytes([self.buf[total - 2], self.buf[total - 1]]);
            if checksum(packet.payload()) == sent {
                self.stats.packets += 1;
                self.drop_front(total);
                return Some(Frame::Valid(packet));
            }
            self.stats.bad_checksums += 1;
            self.stats.skipped_bytes += 1;
            self.drop_front(1);
            return Some(Frame::BadChecksum(packet));
        }
    }
}

// ---------------------------------------------------------------------------------------
// Server packets
// ---------------------------------------------------------------------------------------

/// Why a server packet was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    #[error("packet type {0:#04x} is not the one expected")]
    WrongType(u8),
    #[error("packet ends at byte {0} inside a field")]
    Truncated(usize),
    #[error("field {field} = {value} is outside its range {min}..={max}")]
    OutOfRange {
        field: &'static str,
        value: i64,
        min: i64,
        max: i64,
    },
    #[error("a string field has no terminating NUL")]
    Unterminated,
}

/// Reads little-endian fields off a payload ("P2OS uses little endian",
/// docs/protocols.md §2.2).
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Reader { bytes, at: 0 }
    }
    fn remaining(&self) -> usize {
        self.bytes.len() - self.at
    }
    fn take<const N: usize>(&mut self) -> Result<[u8; N], ParseError> {
        let end = self.at + N;
        let slice = self
            .bytes
            .get(self.at..end)
            .ok_or(ParseError::Truncated(self.bytes.len()))?;
        let mut out = [0u8; N];
        out.copy_from_slice(slice);
        self.at = end;
        Ok(out)
    }
    fn u8(&mut self) -> Result<u8, ParseError> {
        Ok(self.take::<1>()?[0])
    }
    fn u16(&mut self) -> Result<u16, ParseError> {
        Ok(u16::from_le_bytes(self.take()?))
    }
    fn i16(&mut self) -> Result<i16, ParseError> {
        Ok(i16::from_le_bytes(self.take()?))
    }
    fn u32(&mut self) -> Result<u32, ParseError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
    fn opt_u8(&mut self) -> Option<u8> {
        (self.remaining() >= 1).then(|| self.u8().ok()).flatten()
    }
    fn opt_u16(&mut self) -> Option<u16> {
        (self.remaining() >= 2).then(|| self.u16().ok()).flatten()
    }
    fn opt_i16(&mut self) -> Option<i16> {
        (self.remaining() >= 2).then(|| self.i16().ok()).flatten()
    }
    fn opt_u32(&mut self) -> Option<u32> {
        (self.remaining() >= 4).then(|| self.u32().ok()).flatten()
    }
    /// A NUL-terminated string (SYNC2 reply, CONFIG).
    fn cstr(&mut self) -> Result<&'a [u8], ParseError> {
        let rest = &self.bytes[self.at..];
        let n = rest
            .iter()
            .position(|&b| b == 0)
            .ok_or(ParseError::Unterminated)?;
        self.at += n + 1;
        Ok(&rest[..n])
    }
}

/// A short ASCII name from the robot (name, type, subtype), NUL-free.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct Name {
    bytes: [u8; Name::CAPACITY],
    len: u8,
}

impl Name {
    pub const CAPACITY: usize = 32;

    pub fn new(raw: &[u8]) -> Name {
        let mut bytes = [0u8; Self::CAPACITY];
        let mut len = 0;
        for &b in raw.iter().filter(|b| b.is_ascii_graphic() || **b == b' ') {
            if len == Self::CAPACITY {
                break;
            }
            bytes[len] = b;
            len += 1;
        }
        Name {
            bytes,
            len: len as u8,
        }
    }

    pub fn as_str(&self) -> &str {
        core::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }
}

impl core::fmt::Debug for Name {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        core::fmt::Debug::fmt(self.as_str(), f)
    }
}

impl core::fmt::Display for Name {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The SYNC2 reply: three NUL-terminated strings name, type, subtype
/// (docs/protocols.md §2.5 step 3). A reply without them still counts as a
/// SYNC2 echo; the names are then empty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RobotIdentity {
    pub name: Name,
    pub robot_type: Name,
    /// Lower-cased, as ARIA does, to choose the parameter set.
    pub subtype: Name,
}

impl RobotIdentity {
    /// From the payload of a type-2 packet.
    pub fn parse(payload: &[u8]) -> RobotIdentity {
        let mut r = Reader::new(payload.get(1..).unwrap_or(&[]));
        let mut next = || r.cstr().map(Name::new).unwrap_or_default();
        let name = next();
        let robot_type = next();
        let subtype_raw = next();
        let mut lower = [0u8; Name::CAPACITY];
        let s = subtype_raw.as_str().as_bytes();
        for (d, c) in lower.iter_mut().zip(s) {
            *d = c.to_ascii_lowercase();
        }
        RobotIdentity {
            name,
            robot_type,
            subtype: Name::new(&lower[..s.len()]),
        }
    }

    /// The SYNC2 reply bytes a robot sends (the emulator's side).
    pub fn encode(&self) -> Packet {
        let mut payload = [0u8; 1 + 3 * (Name::CAPACITY + 1)];
        payload[0] = cmd::SYNC2;
        let mut at = 1;
        for name in [&self.name, &self.robot_type, &self.subtype] {
            let s = name.as_str().as_bytes();
            payload[at..at + s.len()].copy_from_slice(s);
            at += s.len() + 1;
        }
        Packet::from_payload(&payload[..at]).unwrap_or(Packet::EMPTY_PULSE)
    }
}

/// One sonar reading of a SIP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SonarReading {
    pub index: u8,
    /// Raw range (× RangeConvFactor → mm).
    pub range: u16,
}

/// The optional tail of a SIP that ARIA reads only if bytes remain
/// (docs/protocols.md §2.6); each field is present only if it fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SipTail {
    /// Battery voltage × 10 (more precise than the byte of the fixed part).
    pub battery_x10: Option<u16>,
    pub charge_state: Option<u8>,
    /// Rotational velocity × 10 °/s, computed by the firmware.
    pub rot_vel_x10: Option<i16>,
    pub fault_flags: Option<u16>,
    pub lat_vel: Option<i16>,
    pub temperature_c: Option<i8>,
    pub state_of_charge_pct: Option<i8>,
    pub micro_time_us: Option<u32>,
    pub flags3: Option<u32>,
}

impl SipTail {
    /// Reads the tail in order; the first field that does not fit ends it.
    fn parse(r: &mut Reader<'_>) -> SipTail {
        let mut t = SipTail::default();
        let _ = (|| -> Option<()> {
            t.battery_x10 = Some(r.opt_u16()?);
            t.charge_state = Some(r.opt_u8()?);
            t.rot_vel_x10 = Some(r.opt_i16()?);
            t.fault_flags = Some(r.opt_u16()?);
            t.lat_vel = Some(r.opt_i16()?);
            t.temperature_c = Some(r.opt_u8()? as i8);
            t.state_of_charge_pct = Some(r.opt_u8()? as i8);
            t.micro_time_us = Some(r.opt_u32()?);
            t.flags3 = Some(r.opt_u32()?);
            Some(())
        })();
        t
    }
}

/// The standard SIP, type 0x32 / 0x33, raw (unconverted) fields, in the order of
/// ARIA's `processMotorPacket` (docs/protocols.md §2.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sip {
    /// The robot reports it is moving (type 0x33).
    pub moving: bool,
    /// 15-bit position counters (masked `& 0x7FFF`, as ARIA does).
    pub x: u16,
    pub y: u16,
    /// Heading, × AngleConvFactor → rad.
    pub th: i16,
    /// Wheel speeds, × VelConvFactor → mm/s.
    pub left_vel: i16,
    pub right_vel: i16,
    /// Battery × 0.1 V.
    pub battery_x10: u8,
    /// Low byte bit 0 left stall, bits 1–7 rear bumpers; high byte bit 0 right
    /// stall, bits 1–7 front bumpers.
    pub stall_bumpers: u16,
    pub control: i16,
    /// Bit 0 motors enabled, bit 5 e-stop pressed.
    pub flags: u16,
    pub compass: u8,
    pub sonar_count: u8,
    /// The first [`Sip::MAX_SONARS`] readings (a P3-AT has 16).
    pub sonars: [SonarReading; Sip::MAX_SONARS],
    pub grip_state: u16,
    pub analog: u8,
    pub digin: u8,
    pub digout: u8,
    pub tail: SipTail,
}

impl Sip {
    pub const MAX_SONARS: usize = 32;
    pub const FLAG_MOTORS_ENABLED: u16 = 1 << 0;
    pub const FLAG_ESTOP: u16 = 1 << 5;
    pub const LEFT_STALL: u16 = 1 << 0;
    pub const RIGHT_STALL: u16 = 1 << 8;

    /// Parses the payload (type byte first) of a standard SIP. Total: every
    /// input gives a SIP or an error, never a panic (fuzzed).
    pub fn parse(payload: &[u8]) -> Result<Sip, ParseError> {
        let mut r = Reader::new(payload);
        let kind = r.u8()?;
        if kind != packet_type::SIP_STOPPED && kind != packet_type::SIP_MOVING {
            return Err(ParseError::WrongType(kind));
        }
        let mut sip = Sip {
            moving: kind == packet_type::SIP_MOVING,
            x: r.u16()? & 0x7FFF,
            y: r.u16()? & 0x7FFF,
            th: r.i16()?,
            left_vel: r.i16()?,
            right_vel: r.i16()?,
            battery_x10: r.u8()?,
            stall_bumpers: r.u16()?,
            control: r.i16()?,
            flags: r.u16()?,
            compass: r.u8()?,
            sonar_count: r.u8()?,
            ..Sip::default()
        };
        for i in 0..usize::from(sip.sonar_count) {
            let reading = SonarReading {
                index: r.u8()?,
                range: r.u16()?,
            };
            if let Some(slot) = sip.sonars.get_mut(i) {
                *slot = reading;
            }
        }
        sip.grip_state = r.u16()?;
        sip.analog = r.u8()?;
        sip.digin = r.u8()?;
        sip.digout = r.u8()?;
        sip.tail = SipTail::parse(&mut r);
        Ok(sip)
    }

    /// Encodes the SIP (the emulator's side), with the tail fields that are
    /// present up to the first absent one.
    pub fn encode(&self) -> Packet {
        let mut p = [0u8; MAX_COUNT];
        let mut at = 0;
        let mut put = |bytes: &[u8]| {
            let end = (at + bytes.len()).min(p.len());
            p[at..end].copy_from_slice(&bytes[..end - at]);
            at = end;
        };
        put(&[if self.moving {
            packet_type::SIP_MOVING
        } else {
            packet_type::SIP_STOPPED
        }]);
        put(&self.x.to_le_bytes());
        put(&self.y.to_le_bytes());
        put(&self.th.to_le_bytes());
        put(&self.left_vel.to_le_bytes());
        put(&self.right_vel.to_le_bytes());
        put(&[self.battery_x10]);
        put(&self.stall_bumpers.to_le_bytes());
        put(&self.control.to_le_bytes());
        put(&self.flags.to_le_bytes());
        put(&[self.compass]);
        let n = usize::from(self.sonar_count).min(Self::MAX_SONARS);
        put(&[n as u8]);
        for s in &self.sonars[..n] {
            put(&[s.index]);
            put(&s.range.to_le_bytes());
        }
        put(&self.grip_state.to_le_bytes());
        put(&[self.analog, self.digin, self.digout]);
        let t = &self.tail;
        'tail: {
            let Some(b) = t.battery_x10 else { break 'tail };
            put(&b.to_le_bytes());
            let Some(c) = t.charge_state else { break 'tail };
            put(&[c]);
            let Some(rv) = t.rot_vel_x10 else { break 'tail };
            put(&rv.to_le_bytes());
            let Some(ff) = t.fault_flags else { break 'tail };
            put(&ff.to_le_bytes());
            let Some(lv) = t.lat_vel else { break 'tail };
            put(&lv.to_le_bytes());
            let Some(temp) = t.temperature_c else {
                break 'tail;
            };
            put(&[temp as u8]);
            let Some(soc) = t.state_of_charge_pct else {
                break 'tail;
            };
            put(&[soc as u8]);
            let Some(us) = t.micro_time_us else {
                break 'tail;
            };
            put(&us.to_le_bytes());
            let Some(f3) = t.flags3 else { break 'tail };
            put(&f3.to_le_bytes());
        }
        Packet::from_payload(&p[..at]).unwrap_or(Packet::EMPTY_PULSE)
    }

    pub fn motors_enabled(&self) -> bool {
        self.flags & Self::FLAG_MOTORS_ENABLED != 0
    }
    pub fn estop(&self) -> bool {
        self.flags & Self::FLAG_ESTOP != 0
    }
    pub fn stalled(&self) -> bool {
        self.stall_bumpers & (Self::LEFT_STALL | Self::RIGHT_STALL) != 0
    }
}

/// The fields of the CONFIG packet (type 0x20) the driver uses, in ARIA's order
/// (`ArRobotConfigPacketReader::packetHandler`, AriaCoda
/// src/ArRobotConfigPacketReader.cpp). Its checksum is wrong on some real
/// robots (docs/protocols.md §2.11 item 4), so it is accepted on its field
/// ranges instead.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RobotConfig {
    pub robot_type: Name,
    pub subtype: Name,
    pub serial: Name,
    /// Intrinsic maxima, mm/s, °/s, °/s², mm/s².
    pub rot_vel_top: u16,
    pub trans_vel_top: u16,
    pub rot_accel_top: u16,
    pub trans_accel_top: u16,
    pub pwm_max: u16,
    pub name: Name,
    /// Period of the SIPs, ms.
    pub sip_cycle_ms: u8,
    pub host_baud: u8,
    pub aux1_baud: u8,
    pub has_gripper: bool,
    pub front_sonar: bool,
    pub rear_sonar: bool,
    pub low_battery: u16,
    pub rev_count: u16,
    /// The firmware watchdog: ms without a command after which the robot stops
    /// (docs/protocols.md §2.8). 0 = disabled.
    pub watchdog_ms: u16,
    pub normal_motor_packets: bool,
    pub stall_val: u16,
    pub stall_count: u16,
    pub joy_vel: u16,
    pub joy_rot_vel: u16,
    /// Current settable maxima and accelerations.
    pub rot_vel_max: u16,
    pub trans_vel_max: u16,
    pub rot_accel: u16,
    pub rot_decel: u16,
    pub rot_kp: u16,
    pub rot_kv: u16,
    pub rot_ki: u16,
    pub trans_accel: u16,
    pub trans_decel: u16,
    pub trans_kp: u16,
    pub trans_kv: u16,
    pub trans_ki: u16,
    /// Optional tail (older firmware stops earlier).
    pub front_bumps: Option<u8>,
    pub rear_bumps: Option<u8>,
    pub has_charger: Option<u8>,
    pub sonar_cycle: Option<u8>,
    /// The firmware allows HOSTBAUD (`ResetBaud` byte == 2).
    pub reset_baud: bool,
}

impl RobotConfig {
    /// Parses and range-checks a CONFIG payload (type byte first).
    pub fn parse(payload: &[u8]) -> Result<RobotConfig, ParseError> {
        let mut r = Reader::new(payload);
        let kind = r.u8()?;
        if kind != packet_type::CONFIG {
            return Err(ParseError::WrongType(kind));
        }
        let robot_type = Name::new(r.cstr()?);
        let subtype = Name::new(r.cstr()?);
        let serial = Name::new(r.cstr()?);
        let _four_mot = r.u8()?;
        let rot_vel_top = r.u16()?;
        let trans_vel_top = r.u16()?;
        let rot_accel_top = r.u16()?;
        let trans_accel_top = r.u16()?;
        let pwm_max = r.u16()?;
        let name = Name::new(r.cstr()?);
        let mut c = RobotConfig {
            robot_type,
            subtype,
            serial,
            rot_vel_top,
            trans_vel_top,
            rot_accel_top,
            trans_accel_top,
            pwm_max,
            name,
            sip_cycle_ms: r.u8()?,
            host_baud: r.u8()?,
            aux1_baud: r.u8()?,
            has_gripper: r.u16()? != 0,
            front_sonar: r.u16()? != 0,
            rear_sonar: r.u8()? != 0,
            low_battery: r.u16()?,
            rev_count: r.u16()?,
            watchdog_ms: r.u16()?,
            normal_motor_packets: r.u8()? != 0,
            stall_val: r.u16()?,
            stall_count: r.u16()?,
            joy_vel: r.u16()?,
            joy_rot_vel: r.u16()?,
            rot_vel_max: r.u16()?,
            trans_vel_max: r.u16()?,
            rot_accel: r.u16()?,
            rot_decel: r.u16()?,
            rot_kp: r.u16()?,
            rot_kv: r.u16()?,
            rot_ki: r.u16()?,
            trans_accel: r.u16()?,
            trans_decel: r.u16()?,
            trans_kp: r.u16()?,
            trans_kv: r.u16()?,
            trans_ki: r.u16()?,
            ..RobotConfig::default()
        };
        c.front_bumps = r.opt_u8();
        c.rear_bumps = r.opt_u8();
        c.has_charger = r.opt_u8();
        c.sonar_cycle = r.opt_u8();
        c.reset_baud = r.opt_u8() == Some(2);
        c.validate()?;
        Ok(c)
    }

    /// The ranges a real Pioneer's configuration lies in; a corrupted packet
    /// (the checksum cannot be trusted) fails one of them with high probability.
    fn validate(&self) -> Result<(), ParseError> {
        let checks: [(&'static str, u16, u16, u16); 12] = [
            ("TransVelTop", self.trans_vel_top, 100, 10_000),
            ("RotVelTop", self.rot_vel_top, 10, 2_000),
            ("TransAccelTop", self.trans_accel_top, 10, 20_000),
            ("RotAccelTop", self.rot_accel_top, 10, 5_000),
            ("TransVelMax", self.trans_vel_max, 0, self.trans_vel_top),
            ("RotVelMax", self.rot_vel_max, 0, self.rot_vel_top),
            ("TransAccel", self.trans_accel, 0, self.trans_accel_top),
            ("TransDecel", self.trans_decel, 0, self.trans_accel_top),
            ("RotAccel", self.rot_accel, 0, self.rot_accel_top),
            ("RotDecel", self.rot_decel, 0, self.rot_accel_top),
            ("SipCycle", u16::from(self.sip_cycle_ms), 10, 250),
            ("Watchdog", self.watchdog_ms, 0, 60_000),
        ];
        for (field, value, min, max) in checks {
            if value < min || value > max {
                return Err(ParseError::OutOfRange {
                    field,
                    value: i64::from(value),
                    min: i64::from(min),
                    max: i64::from(max),
                });
            }
        }
        if u16::from(self.host_baud) > 4 {
            return Err(ParseError::OutOfRange {
                field: "HostBaud",
                value: i64::from(self.host_baud),
                min: 0,
                max: 4,
            });
        }
        Ok(())
    }

    /// Encodes a CONFIG packet (the emulator's side); `corrupt_checksum`
    /// reproduces the real robots whose CONFIG checksum is always wrong.
    pub fn encode(&self, corrupt_checksum: bool) -> Packet {
        let mut p = [0u8; MAX_COUNT];
        let mut at = 0;
        let mut put = |bytes: &[u8]| {
            let end = (at + bytes.len()).min(p.len());
            p[at..end].copy_from_slice(&bytes[..end - at]);
            at = end;
        };
        let cstr = |put: &mut dyn FnMut(&[u8]), n: &Name| {
            put(n.as_str().as_bytes());
            put(&[0]);
        };
        put(&[packet_type::CONFIG]);
        cstr(&mut put, &self.robot_type);
        cstr(&mut put, &self.subtype);
        cstr(&mut put, &self.serial);
        put(&[0]);
        for v in [
            self.rot_vel_top,
            self.trans_vel_top,
            self.rot_accel_top,
            self.trans_accel_top,
            self.pwm_max,
        ] {
            put(&v.to_le_bytes());
        }
        cstr(&mut put, &self.name);
        put(&[self.sip_cycle_ms, self.host_baud, self.aux1_baud]);
        put(&u16::from(self.has_gripper).to_le_bytes());
        put(&u16::from(self.front_sonar).to_le_bytes());
        put(&[u8::from(self.rear_sonar)]);
        put(&self.low_battery.to_le_bytes());
        put(&self.rev_count.to_le_bytes());
        put(&self.watchdog_ms.to_le_bytes());
        put(&[u8::from(self.normal_motor_packets)]);
        for v in [
            self.stall_val,
            self.stall_count,
            self.joy_vel,
            self.joy_rot_vel,
            self.rot_vel_max,
            self.trans_vel_max,
            self.rot_accel,
            self.rot_decel,
            self.rot_kp,
            self.rot_kv,
            self.rot_ki,
            self.trans_accel,
            self.trans_decel,
            self.trans_kp,
            self.trans_kv,
            self.trans_ki,
        ] {
            put(&v.to_le_bytes());
        }
        put(&[
            self.front_bumps.unwrap_or(5),
            self.rear_bumps.unwrap_or(5),
            self.has_charger.unwrap_or(0),
            self.sonar_cycle.unwrap_or(40),
            if self.reset_baud { 2 } else { 0 },
        ]);
        let packet = Packet::from_payload(&p[..at]).unwrap_or(Packet::EMPTY_PULSE);
        if corrupt_checksum {
            packet.corrupted()
        } else {
            packet
        }
    }
}

/// ARIA's 15-bit odometry wrap (docs/protocols.md §2.6): the change from the
/// last raw counter to the new one, with a jump of more than 0x1000 taken as a
/// wrap of the 0x8000 counter.
pub fn wrap15_delta(new: u16, last: u16) -> i32 {
    let mut d = i32::from(new & 0x7FFF) - i32::from(last & 0x7FFF);
    if d > 0x1000 {
        d -= 0x8000;
    } else if d < -0x1000 {
        d += 0x8000;
    }
    d
}

/// HOSTBAUD argument for a baud rate (docs/protocols.md §2.1).
pub fn host_baud_index(baud: u32) -> Option<i32> {
    match baud {
        9600 => Some(0),
        19200 => Some(1),
        38400 => Some(2),
        57600 => Some(3),
        115200 => Some(4),
        _ => None,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    /// docs/protocols.md §2.5, "Handshake bytes".
    #[test]
    fn handshake_and_command_bytes_match_the_research_table() {
        let cases: &[(Packet, &str)] = &[
            (Packet::command(cmd::SYNC0, Arg::None), "FA FB 03 00 00 00"),
            (Packet::command(cmd::SYNC1, Arg::None), "FA FB 03 01 00 01"),
            (Packet::command(cmd::SYNC2, Arg::None), "FA FB 03 02 00 02"),
            (
                Packet::command_int(cmd::OPEN, 1),
                "FA FB 06 01 3B 01 00 02 3B",
            ),
            (
                Packet::command_int(cmd::CLOSE, 1),
                "FA FB 06 02 3B 01 00 03 3B",
            ),
            (
                Packet::command_int(cmd::CONFIG, 1),
                "FA FB 06 12 3B 01 00 13 3B",
            ),
            (
                Packet::command_int(cmd::ENABLE, 1),
                "FA FB 06 04 3B 01 00 05 3B",
            ),
            (
                Packet::command_int(cmd::ENABLE, 0),
                "FA FB 06 04 3B 00 00 04 3B",
            ),
            (
                Packet::command_int(cmd::SONAR, 0),
                "FA FB 06 1C 3B 00 00 1C 3B",
            ),
            (
                Packet::command_int(cmd::VEL, 200),
                "FA FB 06 0B 3B C8 00 D3 3B",
            ),
            (
                Packet::command_int(cmd::VEL, -200),
                "FA FB 06 0B 1B C8 00 D3 1B",
            ),
            (
                Packet::command_int(cmd::RVEL, 10),
                "FA FB 06 15 3B 0A 00 1F 3B",
            ),
            (
                Packet::command_int(cmd::RVEL, -10),
                "FA FB 06 15 1B 0A 00 1F 1B",
            ),
            (
                Packet::command_int(cmd::SETA, 300),
                "FA FB 06 05 3B 2C 01 31 3C",
            ),
            (
                Packet::command_int(cmd::SETA, -300),
                "FA FB 06 05 1B 2C 01 31 1C",
            ),
            (Packet::command(cmd::STOP, Arg::None), "FA FB 03 1D 00 1D"),
            (Packet::command(cmd::E_STOP, Arg::None), "FA FB 03 37 00 37"),
            (
                Packet::command_int(cmd::ENCODER, 2),
                "FA FB 06 13 3B 02 00 15 3B",
            ),
        ];
        for (packet, expected) in cases {
            assert_eq!(packet.as_bytes(), hex(expected), "{expected}");
        }
    }

    #[test]
    fn odd_payload_xors_the_last_byte_instead_of_adding_it() {
        // 3-byte payload 01 02 03: pair 0x0102, then XOR 0x03 → 0x0101; adding
        // would give 0x0105.
        assert_eq!(checksum(&[0x01, 0x02, 0x03]), 0x0101);
        // Carry out of 16 bits wraps.
        assert_eq!(checksum(&[0xFF, 0xFF, 0x00, 0x02]), 0x0001);
    }

    #[test]
    fn integer_arguments_clamp_and_strings_are_length_prefixed() {
        assert_eq!(
            Packet::command_int(cmd::VEL, 100_000).payload(),
            &[cmd::VEL, ARG_INT, 0xFF, 0x7F]
        );
        assert_eq!(
            Packet::command_int(cmd::VEL, -100_000).payload(),
            &[cmd::VEL, ARG_NEG_INT, 0xFF, 0x7F]
        );
        let say = Packet::command(15, Arg::Str(b"abc"));
        assert_eq!(say.payload(), &[15, ARG_STR, 3, b'a', b'b', b'c']);
        assert_eq!(
            Arg::decode(&say.payload()[1..]),
            Some((Arg::Str(b"abc"), 5))
        );
        assert_eq!(
            Arg::decode(&[ARG_NEG_INT, 0xC8, 0x00]),
            Some((Arg::Int(-200), 3))
        );
        let long = [b'x'; 400];
        let p = Packet::command(15, Arg::Str(&long));
        assert!(p.as_bytes().len() <= MAX_PACKET);
    }

    const SIP_VECTOR: &str = "FA FB 1E 32 E8 03 F0 7F 00 04 96 00 96 00 7D 00 00 00 00 01 00 00 01 03 D2 04 00 00 00 FF 00 C3 54";

    /// docs/protocols.md §2.6, the synthetic test vector.
    #[test]
    fn sip_test_vector_decodes_field_by_field() {
        let bytes = hex(SIP_VECTOR);
        let mut framer = Framer::new();
        framer.push(&bytes);
        let Some(Frame::Valid(packet)) = framer.next_frame() else {
            panic!("the vector's checksum must verify");
        };
        assert_eq!(framer.next_frame(), None);
        let sip = Sip::parse(packet.payload()).unwrap();
        assert!(!sip.moving);
        assert_eq!((sip.x, sip.y, sip.th), (1000, 0x7FF0, 1024));
        assert_eq!((sip.left_vel, sip.right_vel), (150, 150));
        assert_eq!(sip.battery_x10, 125);
        assert_eq!(sip.stall_bumpers, 0);
        assert!(sip.motors_enabled() && !sip.estop() && !sip.stalled());
        assert_eq!(sip.sonar_count, 1);
        assert_eq!(
            sip.sonars[0],
            SonarReading {
                index: 3,
                range: 1234
            }
        );
        assert_eq!(
            (sip.grip_state, sip.analog, sip.digin, sip.digout),
            (0, 0, 0xFF, 0)
        );
        assert_eq!(sip.tail, SipTail::default());
        // th = 1024 × 0.001534 rad ≈ 90°.
        assert!((f64::from(sip.th) * 0.001534 - core::f64::consts::FRAC_PI_2).abs() < 1e-3);
        // Re-encoding gives the same bytes.
        assert_eq!(sip.encode().as_bytes(), bytes);
    }

    /// docs/protocols.md §2.6: y from 0x7FF0 to 0x0010 is +32 mm, not −32736.
    #[test]
    fn fifteen_bit_wrap_follows_aria() {
        assert_eq!(wrap15_delta(0x0010, 0x7FF0), 32);
        assert_eq!(wrap15_delta(0x7FF0, 0x0010), -32);
        assert_eq!(wrap15_delta(1000, 900), 100);
        assert_eq!(wrap15_delta(900, 1000), -100);
        // The top bit is not part of the counter.
        assert_eq!(wrap15_delta(0x8000 | 5, 3), 2);
    }

    #[test]
    fn sip_tail_fields_are_read_only_when_present() {
        let mut sip = Sip::parse(Framer::single(&hex(SIP_VECTOR)).payload()).unwrap();
        sip.tail.battery_x10 = Some(131);
        sip.tail.charge_state = Some(1);
        sip.tail.rot_vel_x10 = Some(-125);
        let packet = sip.encode();
        let back = Sip::parse(packet.payload()).unwrap();
        assert_eq!(back.tail.battery_x10, Some(131));
        assert_eq!(back.tail.rot_vel_x10, Some(-125));
        assert_eq!(back.tail.fault_flags, None);
        // One stray byte after the fixed part: a partial field is not read.
        let mut payload = Sip::parse(Framer::single(&hex(SIP_VECTOR)).payload())
            .unwrap()
            .encode()
            .payload()
            .to_vec();
        payload.push(0x42);
        assert_eq!(Sip::parse(&payload).unwrap().tail, SipTail::default());
    }

    #[test]
    fn truncated_and_foreign_sips_are_errors() {
        let packet = Framer::single(&hex(SIP_VECTOR));
        let payload = packet.payload();
        for n in 0..payload.len() {
            assert!(Sip::parse(&payload[..n]).is_err(), "{n} bytes");
        }
        let mut other = payload.to_vec();
        other[0] = 0x90;
        assert_eq!(Sip::parse(&other), Err(ParseError::WrongType(0x90)));
    }

    impl Framer {
        fn single(bytes: &[u8]) -> Packet {
            let mut f = Framer::new();
            f.push(bytes);
            match f.next_frame() {
                Some(Frame::Valid(p)) => p,
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn framer_resynchronises_after_garbage_and_bad_checksums() {
        let sip = hex(SIP_VECTOR);
        let mut corrupted = sip.clone();
        corrupted[10] ^= 0x01;
        let mut stream = vec![0x00, 0xFA, 0x13, 0xFA, 0xFA];
        stream.extend_from_slice(&corrupted);
        // A header whose COUNT swallows the start of the next real packet.
        stream.extend_from_slice(&[0xFA, 0xFB, 0x20, 0x01]);
        stream.extend_from_slice(&sip);
        stream.extend_from_slice(&sip);
        let mut framer = Framer::new();
        let mut valid = 0;
        let mut bad = 0;
        for chunk in stream.chunks(7) {
            framer.push(chunk);
            while let Some(frame) = framer.next_frame() {
                match frame {
                    Frame::Valid(p) => {
                        assert_eq!(p.as_bytes(), sip);
                        valid += 1;
                    }
                    Frame::BadChecksum(_) => bad += 1,
                }
            }
        }
        assert_eq!(valid, 2, "both good SIPs are found");
        assert!(bad >= 2);
        assert_eq!(framer.stats.packets, 2);
    }

    #[test]
    fn framer_rejects_impossible_counts() {
        let mut framer = Framer::new();
        framer.push(&[0xFA, 0xFB, 0x02, 0xFA, 0xFB, 0xFF]);
        framer.push(&hex("FA FB 03 00 00 00"));
        assert_eq!(
            framer.next_frame(),
            Some(Frame::Valid(Packet::command(cmd::SYNC0, Arg::None)))
        );
        assert_eq!(framer.stats.bad_counts, 2);
    }

    #[test]
    fn sync2_reply_names_are_read_and_the_subtype_lowered() {
        let reply = RobotIdentity {
            name: Name::new(b"IIT-madras_3906"),
            robot_type: Name::new(b"Pioneer"),
            subtype: Name::new(b"P3AT-SH"),
        }
        .encode();
        let id = RobotIdentity::parse(reply.payload());
        assert_eq!(id.name.as_str(), "IIT-madras_3906");
        assert_eq!(id.robot_type.as_str(), "Pioneer");
        assert_eq!(id.subtype.as_str(), "p3at-sh");
        // A bare echo still parses, with empty names.
        assert_eq!(RobotIdentity::parse(&[2]), RobotIdentity::default());
    }

    fn config() -> RobotConfig {
        RobotConfig {
            robot_type: Name::new(b"Pioneer"),
            subtype: Name::new(b"p3at-sh"),
            serial: Name::new(b"AT123"),
            rot_vel_top: 300,
            trans_vel_top: 1200,
            rot_accel_top: 300,
            trans_accel_top: 1000,
            pwm_max: 1000,
            name: Name::new(b"echelon"),
            sip_cycle_ms: 100,
            watchdog_ms: 2000,
            rot_vel_max: 300,
            trans_vel_max: 1200,
            rot_accel: 100,
            rot_decel: 100,
            trans_accel: 300,
            trans_decel: 300,
            front_bumps: Some(5),
            rear_bumps: Some(5),
            has_charger: Some(0),
            sonar_cycle: Some(40),
            reset_baud: true,
            ..RobotConfig::default()
        }
    }

    /// AriaCoda#15: the real CONFIG header bytes start `FA FB 89 20 'P' 'i' …`.
    #[test]
    fn config_round_trips_and_is_accepted_on_its_fields() {
        let c = config();
        let packet = c.encode(true);
        assert_eq!(
            &packet.as_bytes()[..4],
            &[0xFA, 0xFB, packet.as_bytes()[2], 0x20]
        );
        assert_eq!(&packet.as_bytes()[4..12], b"Pioneer\0");
        let mut framer = Framer::new();
        framer.push(packet.as_bytes());
        let Some(Frame::BadChecksum(p)) = framer.next_frame() else {
            panic!("a corrupted checksum is reported as such");
        };
        assert_eq!(RobotConfig::parse(p.payload()), Ok(c));
    }

    #[test]
    fn config_out_of_range_is_rejected() {
        let mut c = config();
        c.watchdog_ms = 65_000;
        assert!(matches!(
            RobotConfig::parse(c.encode(false).payload()),
            Err(ParseError::OutOfRange {
                field: "Watchdog",
                ..
            })
        ));
        let mut c = config();
        c.trans_vel_max = 5000; // above its top
        assert!(RobotConfig::parse(c.encode(false).payload()).is_err());
        let p = config().encode(false);
        for n in 0..60 {
            assert!(RobotConfig::parse(&p.payload()[..n]).is_err());
        }
    }

    #[test]
    fn host_baud_indices() {
        assert_eq!(host_baud_index(38400), Some(2));
        assert_eq!(host_baud_index(12345), None);
    }
}
