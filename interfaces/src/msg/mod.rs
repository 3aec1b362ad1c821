//! The messages of docs/architecture.md §2: one `#[repr(C)]`, fixed-size, `Copy`, `ZeroCopySend`
//! struct per topic type, each starting with a [`Header`].
//!
//! Layout rules, all checked at compile time by the `message!` macro below:
//! - an explicit, versioned iceoryx2 type name (`echelon/<Type>/v<N>`): two processes
//!   meet on a topic only if name, size and alignment agree. Bump the version on *any*
//!   layout or meaning change (also of [`Header`], which every message embeds);
//! - a fixed size, asserted; no `Drop`;
//! - **no implicit padding**: every byte belongs to a field (holes are filled with
//!   explicit reserved fields, always zero). A recorder that stores raw payloads then
//!   stores only initialised, deterministic bytes, which the byte-for-byte identical
//!   recordings of docs/architecture.md §3 need;
//! - only integers and floats (no `bool`, no Rust enum): every bit pattern that
//!   arrives from another process or from a replayed file is a valid value. Enums are
//!   carried as integer codes with typed accessors (`ControlStatus::strategy`), flags
//!   as `u32` bit-sets with accessors;
//! - optional values carry a presence bit, never a magic number; absent values are
//!   stored as 0;
//! - the all-zero value is each message's `empty()` (and `Default`): cheap to build
//!   in place, e.g. `sample.payload_mut().write(LaserScan::empty())` on a
//!   `loan_uninit()` sample, without several KB on the stack.
//!
//! Every message also implements `serde::Serialize` (for `echelon echo --json` and MCAP
//! JSON channels): count-prefixed arrays serialise only their used prefix, absent
//! optional values as `null`, codes as names.

mod bridge;
mod control;
mod estimation;
mod header;
mod raw;
mod sensors;
mod sim;

pub use bridge::{BridgeStatus, BridgeTopicStats};
pub use control::{ControlStatus, Obstacle, Region, StopReason, Strategy, Tick};
pub use estimation::{
    FormationReference, LeaderTrack, LocalisationPose, Reference, RelativePoseEstimate,
};
pub use header::{Header, SourceName, SourceNameError};
pub use raw::{RawMessage, raw_bytes, raw_write, type_fingerprint};
pub use sensors::{BaseCommand, BaseState, Beam, LaserScan, LeaderDetection};
pub use sim::{GroundTruth, RobotTruth};

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

/// A 3×3 covariance of `(x, y, θ)` (m², m²·rad, rad², row-major, symmetric).
pub type Covariance3 = [[f64; 3]; 3];

/// What the typed topics and the runtime need of a message.
pub trait Message: ZeroCopySend + Copy + Serialize + 'static {
    /// The iceoryx2 type name, equal to the `#[type_name(...)]` of the derive.
    const TYPE_NAME: &'static str;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
}

/// An index or length outside a message's fixed capacity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CapacityError {
    #[error("index {index} is out of range (length {len})")]
    IndexOutOfRange { index: usize, len: usize },
    #[error("{requested} elements do not fit, the capacity is {capacity}")]
    TooMany { requested: usize, capacity: usize },
}

/// Implements [`Message`] and asserts the layout rules of this module at compile time:
/// the size, no `Drop`, and no implicit padding (the listed fields' sizes add up to
/// the struct's size, so a forgotten field fails too).
macro_rules! message {
    ($t:ident, $name:literal, size = $size:expr, fields = [$($f:ident),+ $(,)?]) => {
        impl $crate::msg::Message for $t {
            const TYPE_NAME: &'static str = $name;
            #[inline]
            fn header(&self) -> &$crate::msg::Header {
                &self.header
            }
            #[inline]
            fn header_mut(&mut self) -> &mut $crate::msg::Header {
                &mut self.header
            }
        }

        const _: () = assert!(size_of::<$t>() == $size);
        const _: () = assert!(align_of::<$t>() == 8);
        const _: () = assert!(!::core::mem::needs_drop::<$t>());
        const _: () = {
            const fn field_size<T, F>(_: fn(&T) -> &F) -> usize {
                size_of::<F>()
            }
            let sum = 0 $(+ field_size::<$t, _>(|m| &m.$f))+;
            assert!(
                sum == size_of::<$t>(),
                concat!(stringify!($t), " has implicit padding, or a field is missing from message!")
            );
        };
    };
}
pub(crate) use message;

/// Helpers shared by the message modules.
pub(crate) mod bits {
    #[inline]
    pub fn get(flags: u32, bit: u32) -> bool {
        flags & bit != 0
    }

    #[inline]
    pub fn set(flags: &mut u32, bit: u32, on: bool) {
        if on {
            *flags |= bit;
        } else {
            *flags &= !bit;
        }
    }

    /// `Some(x)` when the presence bit is set.
    #[inline]
    pub fn opt<T>(flags: u32, bit: u32, x: T) -> Option<T> {
        if get(flags, bit) { Some(x) } else { None }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests;
