//! The header every message starts with, and the fixed-size name of its publisher.

use core::fmt;

use iceoryx2::prelude::ZeroCopySend;
use serde::{Serialize, Serializer};

/// Why a string is not a valid [`SourceName`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SourceNameError {
    #[error("source name is {len} bytes long, at most {max} fit")]
    TooLong { len: usize, max: usize },
    #[error("source name has a non-ASCII byte {byte:#04x} at byte {index}")]
    NotAscii { index: usize, byte: u8 },
    #[error("source name has a space or control character {byte:#04x} at byte {index}")]
    NotPrintable { index: usize, byte: u8 },
}

/// The name of the publishing process (e.g. `"leader/estimator"`): up to 32 printable
/// ASCII bytes (no spaces), NUL-padded, so that it fits a fixed-size message.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/SourceName/v1")]
pub struct SourceName {
    bytes: [u8; SourceName::CAPACITY],
}

impl SourceName {
    /// The longest name in bytes.
    pub const CAPACITY: usize = 32;

    /// The empty name (of a message nobody has stamped yet).
    pub const EMPTY: SourceName = SourceName {
        bytes: [0; Self::CAPACITY],
    };

    /// Checks and copies `name`. `const` so that fixed names can be built at compile
    /// time. The empty string is allowed and gives [`SourceName::EMPTY`].
    pub const fn new(name: &str) -> Result<Self, SourceNameError> {
        let b = name.as_bytes();
        if b.len() > Self::CAPACITY {
            return Err(SourceNameError::TooLong {
                len: b.len(),
                max: Self::CAPACITY,
            });
        }
        let mut bytes = [0u8; Self::CAPACITY];
        let mut i = 0;
        while i < b.len() {
            let byte = b[i];
            if !byte.is_ascii() {
                return Err(SourceNameError::NotAscii { index: i, byte });
            }
            if !byte.is_ascii_graphic() {
                return Err(SourceNameError::NotPrintable { index: i, byte });
            }
            bytes[i] = byte;
            i += 1;
        }
        Ok(Self { bytes })
    }

    /// The name up to the first NUL. Never panics, whatever bytes arrived from another
    /// process: a non-UTF-8 tail is cut off.
    pub fn as_str(&self) -> &str {
        let len = self
            .bytes
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(Self::CAPACITY);
        let prefix = &self.bytes[..len];
        match core::str::from_utf8(prefix) {
            Ok(s) => s,
            Err(e) => core::str::from_utf8(&prefix[..e.valid_up_to()]).unwrap_or(""),
        }
    }

    /// True for the empty name.
    pub fn is_empty(&self) -> bool {
        self.bytes[0] == 0
    }
}

impl TryFrom<&str> for SourceName {
    type Error = SourceNameError;
    fn try_from(name: &str) -> Result<Self, Self::Error> {
        Self::new(name)
    }
}

impl fmt::Debug for SourceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl fmt::Display for SourceName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Serialised as a plain string.
impl Serialize for SourceName {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// The common header of every message (docs/architecture.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("echelon/Header/v1")]
pub struct Header {
    /// Time of validity in ns on the stack clock (the simulator's clock in simulation,
    /// the monotonic clock on a robot): when the data was true, not when it was sent.
    pub stamp_ns: u64,
    /// Per-publisher sequence number, +1 per message, to detect drops.
    pub seq: u64,
    /// The publishing process.
    pub source: SourceName,
}

const _: () = assert!(size_of::<Header>() == 48);

impl Header {
    /// The all-zero header.
    pub const EMPTY: Header = Header {
        stamp_ns: 0,
        seq: 0,
        source: SourceName::EMPTY,
    };

    /// A header with this time of validity; `seq` and `source` are left for the
    /// publishing port to fill in.
    pub const fn new(stamp_ns: u64) -> Self {
        Self {
            stamp_ns,
            ..Self::EMPTY
        }
    }
}
