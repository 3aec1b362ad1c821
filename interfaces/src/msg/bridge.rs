//! The bridge's status: per-topic counters of what crossed between hosts.

use iceoryx2::prelude::ZeroCopySend;
use serde::Serialize;

use super::{Header, SourceName, message};

/// What one bridged topic did since the bridge started (counts) and since the
/// last status (latencies).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
pub struct BridgeTopicStats {
    /// The topic's name (at most 32 bytes).
    pub topic: SourceName,
    /// Samples sent to the network (export) or published locally (import).
    pub sent: u64,
    /// Samples taken from the local topic (export) or from the network (import).
    pub received: u64,
    /// Samples known lost: gaps in the publisher's sequence numbers (export: the
    /// local queue overflowed; import: lost in transit), and sends that failed.
    pub dropped: u64,
    /// Frames refused: wrong length, or a message type this build does not share.
    pub rejected: u64,
    /// One-way latency of the frames received since the last status, from the
    /// sender's wall clock to ours (exact on one machine; across machines as
    /// good as their clock synchronisation); 0 when none arrived.
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    pub latency_max_ns: u64,
    /// [`BridgeTopicStats::EXPORT`] or [`BridgeTopicStats::IMPORT`].
    pub direction: u32,
    /// 1 while the topic's publisher is present: a local one (export), or the
    /// remote bridge's offer (import).
    pub alive: u32,
}

impl BridgeTopicStats {
    pub const EXPORT: u32 = 0;
    pub const IMPORT: u32 = 1;
}

/// `bridge/{name}/status`, once per status interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("echelon/BridgeStatus/v1")]
pub struct BridgeStatus {
    pub header: Header,
    /// Zenoh peers this bridge's session is connected to now.
    pub peers: u32,
    /// How many entries of `topics` are used.
    pub topic_count: u32,
    pub topics: [BridgeTopicStats; BridgeStatus::CAPACITY],
}

impl BridgeStatus {
    /// The most topics one bridge carries.
    pub const CAPACITY: usize = 32;

    pub fn empty() -> BridgeStatus {
        BridgeStatus {
            header: Header::default(),
            peers: 0,
            topic_count: 0,
            topics: [BridgeTopicStats::default(); Self::CAPACITY],
        }
    }

    /// The used entries.
    pub fn topics(&self) -> &[BridgeTopicStats] {
        &self.topics[..(self.topic_count as usize).min(Self::CAPACITY)]
    }
}

impl Default for BridgeStatus {
    fn default() -> Self {
        Self::empty()
    }
}

message!(
    BridgeStatus,
    "echelon/BridgeStatus/v1",
    size = 48 + 8 + 32 * 96,
    fields = [header, peers, topic_count, topics]
);

const _: () = assert!(size_of::<BridgeTopicStats>() == 96);
