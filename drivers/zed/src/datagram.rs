//! The detection datagram, version 1: what the camera-side sender puts in one UDP
//! datagram per camera frame, and its pure codec. The format is specified in
//! `drivers/zed/DATAGRAM.md`; this module is its reference implementation.
//!
//! It is the binary form suggested in docs/protocols.md §3.6, extended by a
//! version byte, an optional yaw per object and an "age unknown" value. Binary and
//! fixed-layout rather than JSON: decoding is allocation-free (the adapter's
//! steady-state loop must not touch the heap, docs/architecture.md §4), every length is known
//! before a byte is read, and a CRC-32 catches corruption that UDP's 16-bit
//! checksum lets through.
//!
//! Decoding checks everything a frame's meaning depends on and rejects the whole
//! datagram on the first problem: a partially trusted frame is never passed on.

use core::fmt;

/// The first three bytes of every datagram.
pub const MAGIC: [u8; 3] = *b"ZOD";
/// The format version this codec reads and writes (byte 3).
pub const VERSION: u8 = 1;
/// Bytes before the first object.
pub const HEADER_LEN: usize = 28;
/// Bytes per object.
pub const OBJECT_LEN: usize = 52;
/// The trailing CRC-32.
pub const CRC_LEN: usize = 4;
/// The most objects one datagram carries: keeps a datagram at 1280 bytes, inside
/// one Ethernet frame (docs/protocols.md §3.6: "keep one datagram < ~1400 bytes").
pub const MAX_OBJECTS: usize = 24;
/// The longest valid datagram.
pub const MAX_LEN: usize = datagram_len(MAX_OBJECTS);
/// A position coordinate beyond this (m) is not a measurement: the ZED's depth
/// range ends at 20–40 m (docs/protocols.md §3.5).
pub const MAX_POSITION_M: f32 = 100.0;
/// The largest accepted |yaw| (rad); the adapter wraps it.
pub const MAX_YAW_RAD: f32 = core::f32::consts::TAU;
/// `age_ms` on the wire when the sender does not know how old a detection is.
pub const AGE_UNKNOWN: u32 = u32::MAX;

/// Fuzzing builds (cargo-fuzz sets `cfg(fuzzing)`) skip the CRC comparison, so
/// that the fuzzer's mutations reach the field checks behind it.
#[allow(unexpected_cfgs)]
const CHECK_CRC: bool = !cfg!(fuzzing);

const FLAG_TRACKING: u8 = 1 << 0;
const FLAG_GRAB_ERROR: u8 = 1 << 1;
const FRAME_FLAGS: u8 = FLAG_TRACKING | FLAG_GRAB_ERROR;
const OBJECT_FLAG_YAW: u8 = 1 << 0;

/// The length of a datagram with `n` objects.
pub const fn datagram_len(n: usize) -> usize {
    HEADER_LEN + n * OBJECT_LEN + CRC_LEN
}

/// The SDK's `OBJECT_TRACKING_STATE` (docs/protocols.md §3.2), by the numbers of
/// `zed_msgs/Object.msg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackingState {
    /// Tracking is off (or not initialised): a detection of this frame, but its id
    /// cannot be relied on.
    Off = 0,
    /// Tracked. May still be a prediction up to the SDK's `prediction_timeout`:
    /// `age_ms` says whether it was detected this frame.
    Ok = 1,
    /// Occluded: the position is the tracker's estimate, not a measurement.
    Searching = 2,
    /// The last searching frame; the track is deleted next frame.
    Terminate = 3,
}

impl TrackingState {
    fn from_wire(b: u8) -> Option<TrackingState> {
        Some(match b {
            0 => TrackingState::Off,
            1 => TrackingState::Ok,
            2 => TrackingState::Searching,
            3 => TrackingState::Terminate,
            _ => return None,
        })
    }
}

/// One detected object, in the camera frame: the left lens, x forward, y left,
/// z up, metres (docs/protocols.md §3.3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Object {
    /// The SDK's tracking id (`sl::ObjectData::id`); it can change for the same
    /// object (docs/protocols.md §4.3 #3). Negative: none.
    pub id: i32,
    /// The object class, numbered as the sender documents (the adapter can
    /// filter on it).
    pub label: u8,
    pub state: TrackingState,
    /// Detection confidence, 0–100 (the SDK's scale).
    pub confidence: u8,
    /// Centroid (m), finite.
    pub position_m: [f32; 3],
    /// Velocity (m/s); NaN where unknown (the SDK's value for untracked objects).
    pub velocity_mps: [f32; 3],
    /// Width, height, length (m); NaN where unknown.
    pub dimensions_m: [f32; 3],
    /// Heading of the object's x axis in the camera frame, about z (rad), if the
    /// detector measures one (e.g. a marker's pose).
    pub yaw_rad: Option<f32>,
    /// Time since the object was last actually detected (ms); 0 = this frame,
    /// `None` = the sender does not know.
    pub age_ms: Option<u32>,
}

impl Object {
    /// A freshly detected, tracked object at `position_m`, everything else unknown.
    pub fn at(id: i32, position_m: [f32; 3]) -> Object {
        Object {
            id,
            label: 0,
            state: TrackingState::Ok,
            confidence: 100,
            position_m,
            velocity_mps: [f32::NAN; 3],
            dimensions_m: [f32::NAN; 3],
            yaw_rad: None,
            age_ms: Some(0),
        }
    }
}

const NO_OBJECT: Object = Object {
    id: -1,
    label: 0,
    state: TrackingState::Off,
    confidence: 0,
    position_m: [0.0; 3],
    velocity_mps: [0.0; 3],
    dimensions_m: [0.0; 3],
    yaw_rad: None,
    age_ms: None,
};

/// One camera frame's detections (possibly none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Incremented by one per frame by the sender; restarts when the sender does.
    pub seq: u32,
    /// The camera's time stamp of the image (ns, the camera host's clock).
    pub frame_time_ns: u64,
    /// When the sender sent the datagram (ns, same clock as `frame_time_ns`).
    pub send_time_ns: u64,
    /// The SDK's object tracking is on (ids are meaningful across frames).
    pub tracking_enabled: bool,
    /// No image this time: the camera failed to grab (a heartbeat, no objects).
    pub grab_error: bool,
    count: u8,
    objects: [Object; MAX_OBJECTS],
}

/// A frame already holds [`MAX_OBJECTS`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a frame holds at most {MAX_OBJECTS} objects")]
pub struct FrameFull;

impl Frame {
    /// A frame without objects.
    pub fn new(seq: u32, frame_time_ns: u64, send_time_ns: u64) -> Frame {
        Frame {
            seq,
            frame_time_ns,
            send_time_ns,
            tracking_enabled: true,
            grab_error: false,
            count: 0,
            objects: [NO_OBJECT; MAX_OBJECTS],
        }
    }

    pub fn push(&mut self, object: Object) -> Result<(), FrameFull> {
        let i = usize::from(self.count);
        if i >= MAX_OBJECTS {
            return Err(FrameFull);
        }
        self.objects[i] = object;
        self.count += 1;
        Ok(())
    }

    pub fn objects(&self) -> &[Object] {
        &self.objects[..usize::from(self.count).min(MAX_OBJECTS)]
    }
}

/// Which float of an object a problem is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    Position,
    Velocity,
    Dimensions,
    Yaw,
}

impl fmt::Display for Field {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Field::Position => "position",
            Field::Velocity => "velocity",
            Field::Dimensions => "dimensions",
            Field::Yaw => "yaw",
        })
    }
}

/// Why a datagram was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum DatagramError {
    #[error("{len} bytes: longer than the longest detection datagram ({MAX_LEN} bytes)")]
    Oversized { len: usize },
    #[error("{count} objects: more than {MAX_OBJECTS}")]
    TooManyObjects { count: u8 },
    #[error("{len} bytes: shorter than a detection datagram's header and checksum")]
    Truncated { len: usize },
    #[error("not a detection datagram (magic {found:02x?})")]
    NotADetectionDatagram { found: [u8; 3] },
    #[error("format version {found}; this adapter reads version {VERSION}")]
    UnsupportedVersion { found: u8 },
    #[error("{len} bytes for {count} objects: expected {expected}")]
    LengthMismatch {
        len: usize,
        count: u8,
        expected: usize,
    },
    #[error("CRC-32 {found:#010x}, computed {computed:#010x}")]
    BadChecksum { found: u32, computed: u32 },
    #[error("reserved bits set in the {what}")]
    ReservedBits { what: &'static str },
    #[error("object {object}: tracking state {found} (0–3 defined)")]
    InvalidState { object: usize, found: u8 },
    #[error("object {object}: confidence {found} (0–100 defined)")]
    ConfidenceOutOfRange { object: usize, found: u8 },
    #[error("object {object}: {field} is not finite")]
    NonFinite { object: usize, field: Field },
    #[error("object {object}: {field} {value} is outside its range")]
    OutOfRange {
        object: usize,
        field: Field,
        value: f32,
    },
    #[error("sent at {send_ns} ns, before its frame at {frame_ns} ns")]
    SentBeforeFrame { frame_ns: u64, send_ns: u64 },
    #[error("a grab-error heartbeat with {count} objects")]
    ObjectsWithGrabError { count: u8 },
}

/// Little-endian readers over a slice whose length was checked before.
fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        w.copy_from_slice(s);
    }
    u32::from_le_bytes(w)
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut w = [0u8; 8];
    if let Some(s) = b.get(at..at + 8) {
        w.copy_from_slice(s);
    }
    u64::from_le_bytes(w)
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(b, at))
}

fn vec3_at(b: &[u8], at: usize) -> [f32; 3] {
    [f32_at(b, at), f32_at(b, at + 4), f32_at(b, at + 8)]
}

fn byte_at(b: &[u8], at: usize) -> u8 {
    b.get(at).copied().unwrap_or(0)
}

/// Decodes and checks one datagram (see the module docs and DATAGRAM.md).
pub fn decode(bytes: &[u8]) -> Result<Frame, DatagramError> {
    let len = bytes.len();
    if len > MAX_LEN {
        return Err(DatagramError::Oversized { len });
    }
    if len < datagram_len(0) {
        return Err(DatagramError::Truncated { len });
    }
    let found = [bytes[0], bytes[1], bytes[2]];
    if found != MAGIC {
        return Err(DatagramError::NotADetectionDatagram { found });
    }
    if bytes[3] != VERSION {
        return Err(DatagramError::UnsupportedVersion { found: bytes[3] });
    }
    let count = bytes[24];
    if usize::from(count) > MAX_OBJECTS {
        return Err(DatagramError::TooManyObjects { count });
    }
    let expected = datagram_len(usize::from(count));
    if len != expected {
        return Err(DatagramError::LengthMismatch {
            len,
            count,
            expected,
        });
    }
    let body = len - CRC_LEN;
    let found_crc = u32_at(bytes, body);
    let computed = crc32(&bytes[..body]);
    if CHECK_CRC && found_crc != computed {
        return Err(DatagramError::BadChecksum {
            found: found_crc,
            computed,
        });
    }
    let flags = bytes[25];
    if flags & !FRAME_FLAGS != 0 || bytes[26] != 0 || bytes[27] != 0 {
        return Err(DatagramError::ReservedBits {
            what: "frame header",
        });
    }
    let mut frame = Frame::new(u32_at(bytes, 4), u64_at(bytes, 8), u64_at(bytes, 16));
    frame.tracking_enabled = flags & FLAG_TRACKING != 0;
    frame.grab_error = flags & FLAG_GRAB_ERROR != 0;
    if frame.send_time_ns < frame.frame_time_ns {
        return Err(DatagramError::SentBeforeFrame {
            frame_ns: frame.frame_time_ns,
            send_ns: frame.send_time_ns,
        });
    }
    if frame.grab_error && count > 0 {
        return Err(DatagramError::ObjectsWithGrabError { count });
    }
    for i in 0..usize::from(count) {
        let object = decode_object(bytes, HEADER_LEN + i * OBJECT_LEN, i)?;
        frame.objects[i] = object;
    }
    frame.count = count;
    Ok(frame)
}

fn decode_object(b: &[u8], at: usize, object: usize) -> Result<Object, DatagramError> {
    let id = u32_at(b, at) as i32;
    let label = byte_at(b, at + 4);
    let state_byte = byte_at(b, at + 5);
    let flags = byte_at(b, at + 6);
    let confidence = byte_at(b, at + 7);
    let state = TrackingState::from_wire(state_byte).ok_or(DatagramError::InvalidState {
        object,
        found: state_byte,
    })?;
    if flags & !OBJECT_FLAG_YAW != 0 {
        return Err(DatagramError::ReservedBits {
            what: "object flags",
        });
    }
    if confidence > 100 {
        return Err(DatagramError::ConfidenceOutOfRange {
            object,
            found: confidence,
        });
    }
    let position_m = vec3_at(b, at + 8);
    for &v in &position_m {
        if !v.is_finite() {
            return Err(DatagramError::NonFinite {
                object,
                field: Field::Position,
            });
        }
        if v.abs() > MAX_POSITION_M {
            return Err(DatagramError::OutOfRange {
                object,
                field: Field::Position,
                value: v,
            });
        }
    }
    let velocity_mps = vec3_at(b, at + 20);
    let dimensions_m = vec3_at(b, at + 32);
    // NaN is the SDK's "unknown" for these (docs/protocols.md §3.2); an
    // infinity is no value at all.
    for (field, values) in [
        (Field::Velocity, velocity_mps),
        (Field::Dimensions, dimensions_m),
    ] {
        if values.iter().any(|v| v.is_infinite()) {
            return Err(DatagramError::NonFinite { object, field });
        }
    }
    let yaw = f32_at(b, at + 44);
    let yaw_rad = if flags & OBJECT_FLAG_YAW != 0 {
        if !yaw.is_finite() {
            return Err(DatagramError::NonFinite {
                object,
                field: Field::Yaw,
            });
        }
        if yaw.abs() > MAX_YAW_RAD {
            return Err(DatagramError::OutOfRange {
                object,
                field: Field::Yaw,
                value: yaw,
            });
        }
        Some(yaw)
    } else {
        None
    };
    let age = u32_at(b, at + 48);
    Ok(Object {
        id,
        label,
        state,
        confidence,
        position_m,
        velocity_mps,
        dimensions_m,
        yaw_rad,
        age_ms: (age != AGE_UNKNOWN).then_some(age),
    })
}

/// Writes `frame` into `out`; returns the datagram's length. The encoder is the
/// sender's side of the format (the replay sender and the tests use it; the
/// Python sender mirrors it).
pub fn encode(frame: &Frame, out: &mut [u8; MAX_LEN]) -> usize {
    let objects = frame.objects();
    let len = datagram_len(objects.len());
    out.fill(0);
    out[..3].copy_from_slice(&MAGIC);
    out[3] = VERSION;
    out[4..8].copy_from_slice(&frame.seq.to_le_bytes());
    out[8..16].copy_from_slice(&frame.frame_time_ns.to_le_bytes());
    out[16..24].copy_from_slice(&frame.send_time_ns.to_le_bytes());
    out[24] = objects.len() as u8; // ≤ MAX_OBJECTS
    out[25] = if frame.tracking_enabled {
        FLAG_TRACKING
    } else {
        0
    } | if frame.grab_error { FLAG_GRAB_ERROR } else { 0 };
    for (i, o) in objects.iter().enumerate() {
        let at = HEADER_LEN + i * OBJECT_LEN;
        let rec = &mut out[at..at + OBJECT_LEN];
        rec[0..4].copy_from_slice(&o.id.to_le_bytes());
        rec[4] = o.label;
        rec[5] = o.state as u8;
        rec[6] = if o.yaw_rad.is_some() {
            OBJECT_FLAG_YAW
        } else {
            0
        };
        rec[7] = o.confidence;
        let yaw = [o.yaw_rad.unwrap_or(0.0)];
        let floats = o
            .position_m
            .iter()
            .chain(&o.velocity_mps)
            .chain(&o.dimensions_m)
            .chain(&yaw);
        for (k, v) in floats.enumerate() {
            rec[8 + 4 * k..12 + 4 * k].copy_from_slice(&v.to_le_bytes());
        }
        rec[48..52].copy_from_slice(&o.age_ms.unwrap_or(AGE_UNKNOWN).to_le_bytes());
    }
    let body = len - CRC_LEN;
    let crc = crc32(&out[..body]);
    out[body..len].copy_from_slice(&crc.to_le_bytes());
    len
}

/// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320): the CRC of zlib's
/// `crc32`, so Python's `zlib.crc32(body)` computes the same value.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc = CRC_TABLE[((crc ^ u32::from(b)) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn sample() -> Frame {
        let mut f = Frame::new(7, 1_000_000_000, 1_020_000_000);
        let mut a = Object::at(3, [2.5, 0.25, -0.1]);
        a.label = 2;
        a.confidence = 87;
        a.velocity_mps = [0.5, 0.0, f32::NAN];
        a.yaw_rad = Some(0.3);
        a.age_ms = Some(0);
        f.push(a).unwrap();
        let mut b = Object::at(9, [4.0, -1.0, 0.0]);
        b.state = TrackingState::Searching;
        b.age_ms = None;
        f.push(b).unwrap();
        f
    }

    fn bytes_of(f: &Frame) -> Vec<u8> {
        let mut buf = [0u8; MAX_LEN];
        let n = encode(f, &mut buf);
        buf[..n].to_vec()
    }

    /// Recomputes the CRC after an edit, so a test reaches the check it targets.
    fn reseal(b: &mut [u8]) {
        let body = b.len() - CRC_LEN;
        let crc = crc32(&b[..body]);
        b[body..].copy_from_slice(&crc.to_le_bytes());
    }

    #[test]
    fn crc32_matches_the_standard_check_value() {
        // The CRC-32/ISO-HDLC check value of "123456789" (zlib.crc32).
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn a_frame_round_trips_through_its_bytes() {
        let f = sample();
        let b = bytes_of(&f);
        assert_eq!(b.len(), datagram_len(2));
        let back = decode(&b).unwrap();
        assert_eq!(back.seq, 7);
        assert_eq!(back.objects().len(), 2);
        // NaN ≠ NaN: compare the bits of the floats.
        for (x, y) in back.objects().iter().zip(f.objects()) {
            assert_eq!(x.id, y.id);
            assert_eq!(x.state, y.state);
            assert_eq!(x.yaw_rad, y.yaw_rad);
            assert_eq!(x.age_ms, y.age_ms);
            assert_eq!(x.position_m, y.position_m);
            let bits = |v: [f32; 3]| v.map(f32::to_bits);
            assert_eq!(bits(x.velocity_mps), bits(y.velocity_mps));
        }
    }

    #[test]
    fn the_layout_is_the_documented_one() {
        // Byte offsets of DATAGRAM.md, read back by hand.
        let b = bytes_of(&sample());
        assert_eq!(&b[0..4], b"ZOD\x01");
        assert_eq!(u32::from_le_bytes(b[4..8].try_into().unwrap()), 7);
        assert_eq!(
            u64::from_le_bytes(b[8..16].try_into().unwrap()),
            1_000_000_000
        );
        assert_eq!(b[24], 2);
        assert_eq!(b[25], 0b01);
        let o = &b[28..28 + 52];
        assert_eq!(i32::from_le_bytes(o[0..4].try_into().unwrap()), 3);
        assert_eq!((o[4], o[5], o[6], o[7]), (2, 1, 1, 87));
        assert_eq!(f32::from_le_bytes(o[8..12].try_into().unwrap()), 2.5);
        assert_eq!(f32::from_le_bytes(o[44..48].try_into().unwrap()), 0.3);
        let o2 = &b[80..132];
        assert_eq!(o2[5], 2);
        assert_eq!(u32::from_le_bytes(o2[48..52].try_into().unwrap()), u32::MAX);
    }

    #[test]
    fn an_empty_frame_and_a_grab_error_heartbeat_decode() {
        let f = Frame::new(1, 5, 5);
        assert!(decode(&bytes_of(&f)).unwrap().objects().is_empty());
        let mut e = Frame::new(2, 5, 6);
        e.grab_error = true;
        assert!(decode(&bytes_of(&e)).unwrap().grab_error);
    }

    #[test]
    fn every_kind_of_bad_datagram_is_refused_for_its_reason() {
        use DatagramError as E;
        let good = bytes_of(&sample());
        let edit = |f: &dyn Fn(&mut Vec<u8>), seal: bool| {
            let mut b = good.clone();
            f(&mut b);
            if seal {
                reseal(&mut b);
            }
            decode(&b)
        };
        let put_f32 = |b: &mut Vec<u8>, at: usize, v: f32| {
            b[at..at + 4].copy_from_slice(&v.to_le_bytes());
        };
        assert!(matches!(
            decode(&vec![0u8; MAX_LEN + 1]),
            Err(E::Oversized { len }) if len == MAX_LEN + 1
        ));
        assert!(matches!(decode(&good[..20]), Err(E::Truncated { len: 20 })));
        assert!(matches!(decode(b""), Err(E::Truncated { len: 0 })));
        assert!(matches!(
            edit(&|b| b[0] = b'{', false),
            Err(E::NotADetectionDatagram { .. })
        ));
        assert!(matches!(
            edit(&|b| b[3] = 2, false),
            Err(E::UnsupportedVersion { found: 2 })
        ));
        assert!(matches!(
            edit(&|b| b[24] = 25, false),
            Err(E::TooManyObjects { count: 25 })
        ));
        assert!(matches!(
            edit(&|b| b[24] = 3, false),
            Err(E::LengthMismatch { count: 3, .. })
        ));
        assert!(matches!(
            edit(&|b| b.truncate(b.len() - 1), false),
            Err(E::LengthMismatch { .. })
        ));
        // One flipped bit anywhere in the body.
        for at in [4, 9, 30, 60, 100] {
            assert!(matches!(
                edit(&|b| b[at] ^= 0x10, false),
                Err(E::BadChecksum { .. })
            ));
        }
        assert!(matches!(
            edit(&|b| b[25] |= 0x80, true),
            Err(E::ReservedBits { .. })
        ));
        assert!(matches!(
            edit(&|b| b[26] = 1, true),
            Err(E::ReservedBits { .. })
        ));
        assert!(matches!(
            edit(&|b| b[28 + 6] |= 0x02, true),
            Err(E::ReservedBits { .. })
        ));
        assert!(matches!(
            edit(&|b| b[28 + 5] = 4, true),
            Err(E::InvalidState {
                object: 0,
                found: 4
            })
        ));
        assert!(matches!(
            edit(&|b| b[80 + 7] = 101, true),
            Err(E::ConfidenceOutOfRange {
                object: 1,
                found: 101
            })
        ));
        for (at, field) in [
            (28 + 8, Field::Position),
            (28 + 16, Field::Position),
            (28 + 24, Field::Velocity),
            (80 + 36, Field::Dimensions),
            (28 + 44, Field::Yaw),
        ] {
            for bad in [f32::INFINITY, f32::NEG_INFINITY] {
                assert_eq!(
                    edit(&|b| put_f32(b, at, bad), true),
                    Err(E::NonFinite {
                        object: (at - 28) / 52,
                        field
                    })
                );
            }
        }
        assert!(matches!(
            edit(&|b| put_f32(b, 28 + 8, f32::NAN), true),
            Err(E::NonFinite {
                field: Field::Position,
                ..
            })
        ));
        assert!(matches!(
            edit(&|b| put_f32(b, 28 + 44, f32::NAN), true),
            Err(E::NonFinite {
                field: Field::Yaw,
                ..
            })
        ));
        assert!(matches!(
            edit(&|b| put_f32(b, 80 + 12, 150.0), true),
            Err(E::OutOfRange {
                object: 1,
                field: Field::Position,
                ..
            })
        ));
        assert!(matches!(
            edit(&|b| put_f32(b, 28 + 44, 7.0), true),
            Err(E::OutOfRange {
                field: Field::Yaw,
                ..
            })
        ));
        assert!(matches!(
            edit(&|b| b[16..24].copy_from_slice(&1u64.to_le_bytes()), true),
            Err(E::SentBeforeFrame { .. })
        ));
        assert!(matches!(
            edit(&|b| b[25] |= 0x02, true),
            Err(E::ObjectsWithGrabError { count: 2 })
        ));
        // NaN velocity and dimensions are "unknown", not an error; so is a NaN yaw
        // slot when no yaw is flagged.
        assert!(
            edit(
                &|b| {
                    put_f32(b, 80 + 20, f32::NAN);
                    put_f32(b, 80 + 32, f32::NAN);
                    put_f32(b, 80 + 44, f32::NAN);
                },
                true
            )
            .is_ok()
        );
    }

    #[test]
    fn the_python_senders_bytes_decode_to_what_it_packed() {
        // Written by `sender/zed_sender.py --write-fixture` (its write_fixture()).
        let f = decode(include_bytes!("../tests/fixtures/python_frame.bin")).unwrap();
        assert_eq!(
            (f.seq, f.frame_time_ns, f.send_time_ns),
            (41, 1_700_000_000_000_000_000, 1_700_000_000_020_000_000)
        );
        assert!(f.tracking_enabled && !f.grab_error);
        let [a, b] = f.objects() else {
            panic!("two objects expected")
        };
        assert_eq!(
            (a.id, a.label, a.state, a.confidence),
            (3, 2, TrackingState::Ok, 87)
        );
        assert_eq!(a.position_m, [2.5, 0.25, -0.125]);
        assert_eq!(a.yaw_rad, Some(0.5));
        assert_eq!(a.age_ms, Some(0));
        assert!(a.velocity_mps[2].is_nan() && a.velocity_mps[0] == 0.5);
        assert_eq!(
            (b.id, b.state, b.confidence),
            (9, TrackingState::Searching, 40)
        );
        assert_eq!((b.yaw_rad, b.age_ms), (None, None));
    }

    #[test]
    fn a_full_frame_fits_the_largest_datagram_and_one_more_object_does_not() {
        let mut f = Frame::new(0, 0, 0);
        for i in 0..MAX_OBJECTS {
            f.push(Object::at(i as i32, [1.0, 0.0, 0.0])).unwrap();
        }
        assert_eq!(f.push(Object::at(99, [1.0, 0.0, 0.0])), Err(FrameFull));
        let b = bytes_of(&f);
        assert_eq!(b.len(), MAX_LEN);
        assert_eq!(decode(&b).unwrap().objects().len(), MAX_OBJECTS);
    }
}
