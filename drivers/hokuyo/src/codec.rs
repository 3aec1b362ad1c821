//! The SCIP 2.0 codec: pure functions on bytes, no I/O (docs/protocols.md §1).
//!
//! A reply is `<echo>\n<status><sum>\n[<payload ≤ 64><sum>\n]*\n` (§1.2): the
//! [`Framer`] cuts the byte stream at the empty line, [`parse_frame`] splits a
//! reply into echo, status and body, and the body is read either as measurement
//! data ([`decode_scan`]: a time stamp line and 64-character data lines whose
//! encoded values run on across line breaks) or as `KEY:VALUE;<sum>` lines
//! ([`param_line`], for PP / VV / II).

use std::fmt;

/// Longest payload of one data line (§1.2).
pub const MAX_DATA_LINE: usize = 64;

/// The longest reply the framer holds before it gives up on finding its end:
/// a full UTM-30LX `ME` scan is 102 lines of 66 bytes (§1.7), about 6.7 kB.
pub const MAX_FRAME: usize = 16 * 1024;

/// Why bytes are not valid SCIP.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CodecError {
    #[error("character {0:#04x} is not a SCIP-encoded value (0x30..=0x6f)")]
    BadChar(u8),
    #[error("a SCIP value has 1 to 4 characters, got {0}")]
    BadWidth(usize),
    #[error("reply has no status line")]
    NoStatus,
    #[error("status line {0:?} is neither 1 (SCIP 1.1) nor 3 characters")]
    BadStatus(String),
    #[error("checksum of {line:?} is {got:?}, expected {expected:?}")]
    Checksum {
        line: String,
        got: char,
        expected: char,
    },
    #[error("data line of {0} characters (at most 64 payload characters and a sum)")]
    LineLength(usize),
    #[error("a data line before the last one has {0} payload characters, not 64")]
    ShortLine(usize),
    #[error("no time stamp line")]
    NoTimestamp,
    #[error("time stamp line {0:?} is not 4 characters and a sum")]
    BadTimestamp(String),
    #[error("scan has {got} values, expected {expected}")]
    Count { got: usize, expected: usize },
    #[error("{0} characters left over after the last value")]
    Leftover(usize),
    #[error("parameter line {0:?} is not KEY:VALUE;SUM")]
    BadParam(String),
    #[error("reply longer than {MAX_FRAME} bytes without an end")]
    Overflow,
    #[error("unknown or malformed command {0:?}")]
    BadCommand(String),
}

/// Printable form of raw bytes for error messages (lossy, bounded).
fn show(bytes: &[u8]) -> String {
    let cut = &bytes[..bytes.len().min(80)];
    String::from_utf8_lossy(cut).into_owned()
}

/// The SCIP check character: the low 6 bits of the byte sum, plus 0x30 (§1.3).
pub fn checksum(bytes: &[u8]) -> u8 {
    (bytes.iter().fold(0u8, |sum, &b| sum.wrapping_add(b)) & 0x3F) + 0x30
}

/// Decodes 1 to 4 SCIP characters, 6 bits each, most significant first (§1.4).
pub fn decode(chars: &[u8]) -> Result<u32, CodecError> {
    if chars.is_empty() || chars.len() > 4 {
        return Err(CodecError::BadWidth(chars.len()));
    }
    chars.iter().try_fold(0u32, |value, &c| {
        if (0x30..=0x6F).contains(&c) {
            Ok((value << 6) | u32::from(c - 0x30))
        } else {
            Err(CodecError::BadChar(c))
        }
    })
}

/// Encodes the low `6 · width` bits of `value` as `width` characters (§1.4).
pub fn encode(value: u32, width: usize, out: &mut Vec<u8>) {
    for i in (0..width.min(4)).rev() {
        out.push(((value >> (6 * i)) & 0x3F) as u8 + 0x30);
    }
}

// -----------------------------------------------------------------------------
// Commands (host → sensor), §1.5
// -----------------------------------------------------------------------------

/// A distance request: `MD`/`GD` steps `start..=end`, `cluster` steps per
/// value, `skip` scans skipped between sent ones, `scans` frames (0 = until
/// `QT`) (§1.5, urg_library's `"%c%c%04d%04d%02d%01d%02d"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanRequest {
    pub start: u16,
    pub end: u16,
    pub cluster: u8,
    pub skip: u8,
    pub scans: u8,
}

impl ScanRequest {
    /// Number of values in one scan: `⌈(end − start + 1) / cluster⌉` (§1.8,
    /// §1.14 item 3).
    pub fn values(&self) -> usize {
        let steps = usize::from(self.end.saturating_sub(self.start)) + 1;
        steps.div_ceil(usize::from(self.cluster.max(1)))
    }
}

/// Time-adjust sub-commands `TM0` (enter), `TM1` (read time), `TM2` (leave).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeAdjust {
    Enter,
    Read,
    Leave,
}

/// The commands this driver (and the emulator) know.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// `SCIP2.0`: leave SCIP 1.1.
    Scip2,
    /// `VV`: vendor, product, firmware, protocol, serial.
    Version,
    /// `PP`: DMIN, DMAX, ARES, AMIN, AMAX, AFRT, SCAN.
    Parameters,
    /// `II`: sensor state (`STAT`, `MESM`, …).
    Status,
    /// `BM`: laser on.
    LaserOn,
    /// `QT`: laser off, stop any stream.
    Quit,
    /// `RS`: reset settings and the timer.
    Reset,
    TimeAdjust(TimeAdjust),
    /// `MD`: stream 3-character distances.
    StreamDistances(ScanRequest),
    /// `GD`: one scan of 3-character distances.
    GetDistances(ScanRequest),
}

impl Command {
    /// The request line, LF-terminated (§1.2).
    pub fn encode(&self, out: &mut Vec<u8>) {
        use std::io::Write as _;
        let _ = match self {
            Command::Scip2 => out.write_all(b"SCIP2.0"),
            Command::Version => out.write_all(b"VV"),
            Command::Parameters => out.write_all(b"PP"),
            Command::Status => out.write_all(b"II"),
            Command::LaserOn => out.write_all(b"BM"),
            Command::Quit => out.write_all(b"QT"),
            Command::Reset => out.write_all(b"RS"),
            Command::TimeAdjust(TimeAdjust::Enter) => out.write_all(b"TM0"),
            Command::TimeAdjust(TimeAdjust::Read) => out.write_all(b"TM1"),
            Command::TimeAdjust(TimeAdjust::Leave) => out.write_all(b"TM2"),
            Command::StreamDistances(r) => write!(
                out,
                "MD{:04}{:04}{:02}{:01}{:02}",
                r.start.min(9999),
                r.end.min(9999),
                r.cluster.min(99),
                r.skip.min(9),
                r.scans.min(99)
            ),
            Command::GetDistances(r) => write!(
                out,
                "GD{:04}{:04}{:02}",
                r.start.min(9999),
                r.end.min(9999),
                r.cluster.min(99)
            ),
        };
        out.push(b'\n');
    }

    /// The command's two-letter (or `SCIP2.0`) name, which starts its echo.
    pub fn name(&self) -> &'static [u8] {
        match self {
            Command::Scip2 => b"SCIP2.0",
            Command::Version => b"VV",
            Command::Parameters => b"PP",
            Command::Status => b"II",
            Command::LaserOn => b"BM",
            Command::Quit => b"QT",
            Command::Reset => b"RS",
            Command::TimeAdjust(_) => b"TM",
            Command::StreamDistances(_) => b"MD",
            Command::GetDistances(_) => b"GD",
        }
    }

    /// Parses one request line (without its terminator, and without the
    /// optional `;string` tag, see [`split_tag`]). Used by the emulator.
    pub fn parse(line: &[u8]) -> Result<Command, CodecError> {
        let bad = || CodecError::BadCommand(show(line));
        let digits = |s: &[u8]| -> Result<u16, CodecError> {
            if s.is_empty() || !s.iter().all(u8::is_ascii_digit) {
                return Err(bad());
            }
            Ok(s.iter().fold(0u16, |v, &d| v * 10 + u16::from(d - b'0')))
        };
        Ok(match line {
            b"SCIP2.0" => Command::Scip2,
            b"VV" => Command::Version,
            b"PP" => Command::Parameters,
            b"II" => Command::Status,
            b"BM" => Command::LaserOn,
            b"QT" => Command::Quit,
            b"RS" => Command::Reset,
            b"TM0" => Command::TimeAdjust(TimeAdjust::Enter),
            b"TM1" => Command::TimeAdjust(TimeAdjust::Read),
            b"TM2" => Command::TimeAdjust(TimeAdjust::Leave),
            [b'M', b'D', rest @ ..] if rest.len() == 13 => Command::StreamDistances(ScanRequest {
                start: digits(&rest[0..4])?,
                end: digits(&rest[4..8])?,
                cluster: digits(&rest[8..10])? as u8,
                skip: digits(&rest[10..11])? as u8,
                scans: digits(&rest[11..13])? as u8,
            }),
            [b'G', b'D', rest @ ..] if rest.len() == 10 => Command::GetDistances(ScanRequest {
                start: digits(&rest[0..4])?,
                end: digits(&rest[4..8])?,
                cluster: digits(&rest[8..10])? as u8,
                skip: 0,
                scans: 1,
            }),
            _ => return Err(bad()),
        })
    }
}

/// Splits `QT;tag` into `(b"QT", Some(b"tag"))` (§1.2: up to 16 string
/// characters after `;` are echoed back).
pub fn split_tag(line: &[u8]) -> (&[u8], Option<&[u8]>) {
    match line.iter().position(|&b| b == b';') {
        Some(i) => (&line[..i], Some(&line[i + 1..])),
        None => (line, None),
    }
}

// -----------------------------------------------------------------------------
// Replies (sensor → host), §1.2, §1.6
// -----------------------------------------------------------------------------

/// The status of a reply.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// A SCIP 2.0 two-character status whose sum matched.
    Scip2([u8; 2]),
    /// A one-character SCIP 1.1 status (no sum): a SCIP 1.1 sensor answers
    /// `E` to a SCIP 2.0 command (§1.11, urg_library `connect_serial_device`).
    Scip1(u8),
}

impl Status {
    pub const OK: Status = Status::Scip2(*b"00");
    /// A streamed data frame (§1.5).
    pub const DATA: Status = Status::Scip2(*b"99");
    /// `0E`, "undefined command 2": what `QT` gets in time-adjust mode (§1.6).
    pub const TIME_ADJUST_MODE: Status = Status::Scip2(*b"0E");

    pub fn is_ok(&self) -> bool {
        *self == Status::OK
    }

    /// The status line's bytes as sent (with the sum for SCIP 2.0).
    pub fn encode(&self, out: &mut Vec<u8>) {
        match *self {
            Status::Scip2(code) => {
                out.extend_from_slice(&code);
                out.push(checksum(&code));
            }
            Status::Scip1(c) => out.push(c),
        }
    }

    /// The meaning of a common or MD-specific status, for logs (§1.6).
    pub fn meaning(&self) -> &'static str {
        match *self {
            Status::Scip1(_) => "SCIP 1.1 reply",
            Status::Scip2(code) => match &code {
                b"00" => "ok",
                b"99" => "data",
                b"0A" => "unable to create transmission data",
                b"0B" => "buffer shortage or command already being processed",
                b"0C" => "insufficient parameters",
                b"0D" | b"0E" => "undefined command (0E: time-adjust mode)",
                b"0F" => "insufficient parameters 2",
                b"0G" => "string characters exceed 16 letters",
                b"0H" => "string characters contain invalid letters",
                b"0I" => "firmware-update mode",
                [b'0', b'1'..=b'7'] => "invalid parameter",
                [b'2'..=b'4', b'0'..=b'9'] => "processing stopped to verify an error",
                [b'5'..=b'9', b'0'..=b'9'] => "hardware trouble",
                _ => "unknown status",
            },
        }
    }
}

impl fmt::Debug for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Status::Scip2(code) => write!(f, "{}{}", code[0] as char, code[1] as char),
            Status::Scip1(c) => write!(f, "{} (SCIP 1.1)", *c as char),
        }
    }
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self:?} ({})", self.meaning())
    }
}

/// One reply: the echo of the request, the status, and the body lines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Frame<'a> {
    pub echo: &'a [u8],
    pub status: Status,
    body: &'a [u8],
}

impl<'a> Frame<'a> {
    /// The body lines after the status line (each without its LF).
    pub fn lines(&self) -> impl Iterator<Item = &'a [u8]> + 'a {
        let body = self.body;
        body.split(|&b| b == b'\n')
            .filter(move |_| !body.is_empty())
    }

    /// True if the echo is the reply to a command named `name`.
    pub fn answers(&self, name: &[u8]) -> bool {
        self.echo.starts_with(name)
    }
}

/// Splits one reply (the bytes before its terminating empty line, as the
/// [`Framer`] yields it) into echo, status and body. The echo has no sum; the
/// status sum is verified here (§1.2, §1.3).
pub fn parse_frame(message: &[u8]) -> Result<Frame<'_>, CodecError> {
    let mut parts = message.splitn(3, |&b| b == b'\n');
    let echo = parts.next().unwrap_or_default();
    let status_line = parts.next().ok_or(CodecError::NoStatus)?;
    let body = parts.next().unwrap_or_default();
    let status = match status_line {
        [c] => Status::Scip1(*c),
        [a, b, sum] => {
            let expected = checksum(&[*a, *b]);
            if *sum != expected {
                return Err(CodecError::Checksum {
                    line: show(status_line),
                    got: *sum as char,
                    expected: expected as char,
                });
            }
            Status::Scip2([*a, *b])
        }
        _ => return Err(CodecError::BadStatus(show(status_line))),
    };
    Ok(Frame { echo, status, body })
}

/// A line whose last character is the sum of the ones before: its payload.
pub fn checked_line(line: &[u8]) -> Result<&[u8], CodecError> {
    let Some((&sum, payload)) = line.split_last() else {
        return Err(CodecError::LineLength(0));
    };
    let expected = checksum(payload);
    if sum != expected {
        return Err(CodecError::Checksum {
            line: show(line),
            got: sum as char,
            expected: expected as char,
        });
    }
    Ok(payload)
}

/// A `KEY:VALUE;<sum>` line of PP / VV / II. The sum covers the part before
/// `;` (§1.2, verified on the PP transcript of §1.7); like urg_library, a sum
/// over the part including `;` is accepted too (`urg_sensor.c:122-130`).
pub fn param_line(line: &[u8]) -> Result<(&[u8], &[u8]), CodecError> {
    let bad = || CodecError::BadParam(show(line));
    let (&sum, rest) = line.split_last().ok_or_else(bad)?;
    let text = match rest.split_last() {
        Some((b';', before)) if checksum(before) == sum => before,
        _ if checksum(rest) == sum => rest.strip_suffix(b";").unwrap_or(rest),
        _ => {
            let before = rest.strip_suffix(b";").unwrap_or(rest);
            return Err(CodecError::Checksum {
                line: show(line),
                got: sum as char,
                expected: checksum(before) as char,
            });
        }
    };
    let colon = text.iter().position(|&b| b == b':').ok_or_else(bad)?;
    Ok((&text[..colon], &text[colon + 1..]))
}

/// Decodes the body of a distance reply (`MD` data frame, `GD`): the time stamp
/// line, then `expected` values of `width` characters each, which run on
/// across the 64-character lines (§1.2, §1.4, §1.14 item 3). Every line's sum
/// is verified; a line before the last that is not 64 characters long, or a
/// count other than `expected`, is an error (a truncated or merged frame).
/// Values go to `out` (cleared first). Returns the raw 24-bit time stamp (ms).
pub fn decode_scan(
    frame: &Frame<'_>,
    width: usize,
    expected: usize,
    out: &mut Vec<u32>,
) -> Result<u32, CodecError> {
    if width == 0 || width > 4 {
        return Err(CodecError::BadWidth(width));
    }
    out.clear();
    let mut lines = frame.lines().peekable();
    let stamp_line = lines.next().ok_or(CodecError::NoTimestamp)?;
    if stamp_line.len() != 5 {
        return Err(CodecError::BadTimestamp(show(stamp_line)));
    }
    let timestamp = decode(checked_line(stamp_line)?)?;
    let mut carry = [0u8; 4];
    let mut carried = 0usize;
    while let Some(line) = lines.next() {
        if line.len() < 2 || line.len() > MAX_DATA_LINE + 1 {
            return Err(CodecError::LineLength(line.len()));
        }
        let payload = checked_line(line)?;
        if lines.peek().is_some() && payload.len() != MAX_DATA_LINE {
            return Err(CodecError::ShortLine(payload.len()));
        }
        for &c in payload {
            carry[carried] = c;
            carried += 1;
            if carried == width {
                if out.len() == expected {
                    return Err(CodecError::Count {
                        got: expected + 1,
                        expected,
                    });
                }
                out.push(decode(&carry[..width])?);
                carried = 0;
            }
        }
    }
    if carried != 0 {
        return Err(CodecError::Leftover(carried));
    }
    if out.len() != expected {
        return Err(CodecError::Count {
            got: out.len(),
            expected,
        });
    }
    Ok(timestamp)
}

/// Writes the body of a distance reply: the time stamp line and the values,
/// cut into lines of 64 characters plus sum (the inverse of [`decode_scan`];
/// used by the emulator and the tests).
pub fn encode_scan_body(timestamp: u32, values: &[u32], width: usize, out: &mut Vec<u8>) {
    let start = out.len();
    encode(timestamp, 4, out);
    out.push(checksum(&out[start..]));
    out.push(b'\n');
    let mut chars = Vec::with_capacity(values.len() * width);
    for &v in values {
        encode(v, width, &mut chars);
    }
    for chunk in chars.chunks(MAX_DATA_LINE) {
        out.extend_from_slice(chunk);
        out.push(checksum(chunk));
        out.push(b'\n');
    }
}

// -----------------------------------------------------------------------------
// Framing of the byte stream
// -----------------------------------------------------------------------------

/// Cuts a byte stream into replies at the empty line that ends every reply
/// (§1.2: two consecutive LFs). CRs are dropped; stray LFs between replies are
/// skipped. Holds at most [`MAX_FRAME`] bytes of an unfinished reply: beyond
/// that the bytes are garbage (or a reply lost its end) and are discarded.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    /// Start of the unread part of `buf`.
    start: usize,
    /// Where the search for the next terminator resumes.
    scan: usize,
}

impl Framer {
    pub fn new() -> Self {
        Framer {
            buf: Vec::with_capacity(2 * MAX_FRAME),
            start: 0,
            scan: 0,
        }
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 {
            self.buf.drain(..self.start);
            self.scan -= self.start;
            self.start = 0;
        }
        self.buf
            .extend(bytes.iter().copied().filter(|&b| b != b'\r'));
    }

    /// Forgets everything received so far.
    pub fn clear(&mut self) {
        self.buf.clear();
        self.start = 0;
        self.scan = 0;
    }

    /// Bytes of an unfinished reply held.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.start
    }

    /// The next complete reply, without its terminating empty line; an error
    /// if the unfinished reply exceeds [`MAX_FRAME`] (it is then dropped).
    pub fn next_frame(&mut self) -> Option<Result<&[u8], CodecError>> {
        while self.start < self.buf.len() && self.buf[self.start] == b'\n' {
            self.start += 1;
        }
        self.scan = self.scan.max(self.start);
        let from = self.scan.saturating_sub(1).max(self.start);
        match self.buf[from..].windows(2).position(|w| w == b"\n\n") {
            Some(i) => {
                let end = from + i;
                let begin = self.start;
                self.start = end + 2;
                self.scan = self.start;
                Some(Ok(&self.buf[begin..end]))
            }
            None => {
                self.scan = self.buf.len();
                if self.pending() > MAX_FRAME {
                    self.start = self.buf.len();
                    self.scan = self.start;
                    return Some(Err(CodecError::Overflow));
                }
                None
            }
        }
    }
}

// -----------------------------------------------------------------------------
// Sensor parameters (PP), §1.7
// -----------------------------------------------------------------------------

/// The PP reply: read at every connect, never hard-coded (§1.7 caveat).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorParams {
    pub model: String,
    /// Shortest distance (mm); smaller values are error codes (§1.9).
    pub dmin_mm: u32,
    pub dmax_mm: u32,
    /// Steps per revolution.
    pub ares: u32,
    pub amin: u32,
    pub amax: u32,
    /// The front step (angle 0).
    pub afrt: u32,
    /// Motor speed, rpm.
    pub scan_rpm: u32,
}

impl SensorParams {
    /// Parses a PP reply's body; every one of the seven numeric keys must be
    /// there, as in urg_library (`urg_sensor.c:405-409`).
    pub fn from_frame(frame: &Frame<'_>) -> Result<SensorParams, CodecError> {
        let mut values = [None::<u32>; 7];
        let mut model = String::new();
        const KEYS: [&[u8]; 7] = [
            b"DMIN", b"DMAX", b"ARES", b"AMIN", b"AMAX", b"AFRT", b"SCAN",
        ];
        for line in frame.lines() {
            let (key, value) = param_line(line)?;
            if key == b"MODL" {
                model = String::from_utf8_lossy(value).into_owned();
                continue;
            }
            if let Some(i) = KEYS.iter().position(|k| *k == key) {
                let text =
                    std::str::from_utf8(value).map_err(|_| CodecError::BadParam(show(line)))?;
                values[i] = Some(
                    text.trim()
                        .parse()
                        .map_err(|_| CodecError::BadParam(show(line)))?,
                );
            }
        }
        let get = |i: usize| {
            values[i].ok_or_else(|| CodecError::BadParam(format!("PP without {}", show(KEYS[i]))))
        };
        let params = SensorParams {
            model,
            dmin_mm: get(0)?,
            dmax_mm: get(1)?,
            ares: get(2)?,
            amin: get(3)?,
            amax: get(4)?,
            afrt: get(5)?,
            scan_rpm: get(6)?,
        };
        if params.ares == 0
            || params.scan_rpm == 0
            || params.amin > params.amax
            || params.afrt > params.amax
            || params.amax > 9999
            || params.dmin_mm >= params.dmax_mm
        {
            return Err(CodecError::BadParam(format!(
                "inconsistent PP values {params:?}"
            )));
        }
        Ok(params)
    }

    /// One revolution, ns.
    pub fn scan_period_ns(&self) -> u64 {
        60_000_000_000 / u64::from(self.scan_rpm.max(1))
    }

    /// Time between neighbouring steps, ns (§1.8, hokuyo_node's form).
    pub fn step_ns(&self) -> f64 {
        self.scan_period_ns() as f64 / f64::from(self.ares.max(1))
    }

    /// Angle of step `index` in the laser frame, rad (0 at AFRT,
    /// counter-clockwise positive, §1.8).
    pub fn step_angle_rad(&self, index: u32) -> f64 {
        (f64::from(index) - f64::from(self.afrt)) * std::f64::consts::TAU / f64::from(self.ares)
    }

    /// The step nearest to laser-frame angle `rad`, clamped to AMIN..=AMAX
    /// (urg_library `rad2index`, §1.8).
    pub fn angle_step(&self, rad: f64) -> u32 {
        let steps = (f64::from(self.ares) * rad / std::f64::consts::TAU + 0.5).floor();
        let index = steps + f64::from(self.afrt);
        index.clamp(f64::from(self.amin), f64::from(self.amax)) as u32
    }
}

/// A distance value: a range, or one of the UTM-30LX error codes below DMIN
/// (§1.9, SCIP Table 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Distance {
    Range {
        mm: u32,
    },
    /// Below DMIN: an error code (1 no object, 2 too near, 3 measurement
    /// error, 4 out of range near, 5 other), never a range.
    Error {
        code: u32,
    },
    /// Above DMAX.
    TooFar {
        mm: u32,
    },
}

impl Distance {
    pub fn classify(value: u32, params: &SensorParams) -> Distance {
        if value < params.dmin_mm {
            Distance::Error { code: value }
        } else if value > params.dmax_mm {
            Distance::TooFar { mm: value }
        } else {
            Distance::Range { mm: value }
        }
    }
}

#[cfg(test)]
mod tests;
