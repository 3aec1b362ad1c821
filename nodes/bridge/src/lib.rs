//! The bridge: carries an allow-list of topics between stacks that run on
//! different computers (docs/architecture.md §9), over Zenoh.
//!
//! Each computer runs its stack in its own iceoryx2 domain; a bridge process
//! joins that domain and one Zenoh session. It **exports** local topics (reads
//! them from shared memory, sends each sample as one Zenoh put on
//! `echelon/data/{name}/{topic}`) and **imports** topics that another bridge
//! exports (subscribes to `echelon/data/{from}/{topic}`, publishes each sample
//! into the local domain with its header as it was, so the original source and
//! sequence number travel with it). Nothing crosses that the manifest does not
//! list, and nothing is discovered by multicast unless asked for.
//!
//! A topic is offered with a Zenoh liveliness token `echelon/alive/{name}/{topic}`
//! while it has a local publisher; the importing bridge holds a local
//! publisher only while the offer stands, so a consumer on the other computer
//! sees the topic come and go with its producer, and a lockstep simulator
//! waiting for a controller's command publisher waits for the real one.
//!
//! Why not iceoryx2-link (docs/architecture.md §9): it relays each service on
//! its own, so the order between topics is not kept, and a lockstep stack
//! needs it (a tick must not overtake its step's data); it mirrors services
//! with iceoryx2's default limits rather than a topic's own; it keeps no
//! per-topic latency; and its README calls it a prototype. The bridge here
//! is typed by the stack's topic names, so it checks every frame's length and
//! message type before it touches shared memory.
//!
//! The pure parts live here: parameters, the frame codec, the counters. The
//! Zenoh session and the ports are in [`node`].
//!
//! # Ports
//!
//! Node kind `bridge` (docs/architecture.md §9):
//!
//! | | topic | type |
//! |---|---|---|
//! | in | every topic of `export`, from the local domain | its own ([`interfaces::topic::names`]) |
//! | in | `sim/clock`, for the stack time of the `outage` drill | [`Tick`](interfaces::msg::Tick) |
//! | out | every topic of `import`, into the local domain, with its original header | its own |
//! | out | `bridge/{name}/status`, every `status_interval_ms` | [`BridgeStatus`] |
//! | in / out | Zenoh: `echelon/data/{name}/{topic}`, liveliness `echelon/alive/{name}/{topic}` | one frame per sample |
//!
//! Any topic of the stack but the simulator's ground truth can be listed.

pub mod node;

use std::collections::BTreeSet;
use std::path::PathBuf;

use interfaces::msg::{BridgeStatus, BridgeTopicStats, SourceName};
use interfaces::topic;
use serde::{Deserialize, Serialize};

/// Parameters of one bridge (`[process.X.params]`).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeParams {
    /// This bridge's name among the bridges it meets: the `{name}` of the Zenoh
    /// keys it sends on. Importers name it in `from`.
    pub name: String,
    /// Zenoh endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Zenoh endpoints of other bridges to connect to (retried until they
    /// answer, and again after a dropped link), e.g. `tcp/192.168.1.20:7447`.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Local topics to send, in the order their publishers send them within a
    /// tick (data before `sim/clock`, a command after the outputs that led to
    /// it): the bridge keeps that order across topics.
    #[serde(default)]
    pub export: Vec<String>,
    /// Topics to receive, by the bridge that exports them.
    #[serde(default)]
    pub import: Vec<Import>,
    /// Find peers by UDP multicast too (off: only the listed endpoints).
    #[serde(default)]
    pub multicast_scouting: bool,
    /// How long a silent link lasts before Zenoh declares it dead, ms.
    #[serde(default = "default_lease_ms")]
    pub lease_ms: u64,
    /// How often `bridge/{name}/status` is published, ms.
    #[serde(default = "default_status_interval_ms")]
    pub status_interval_ms: u64,
    /// A Zenoh configuration file (JSON5) to start from, for TLS, access
    /// control or other transports; the keys above are set on top of it.
    #[serde(default)]
    pub zenoh_config: Option<PathBuf>,
    /// A drill: take the link down for a while, in stack time (for tests and
    /// field rehearsals of a lost radio link).
    #[serde(default)]
    pub outage: Option<Outage>,
}

/// Topics imported from one other bridge.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Import {
    /// The exporting bridge's `name`.
    pub from: String,
    pub topics: Vec<String>,
}

/// The bridge closes its Zenoh session at `at_s` of stack time and opens a
/// new one `for_s` later, as if the radio link had dropped.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Outage {
    pub at_s: f64,
    pub for_s: f64,
}

fn default_lease_ms() -> u64 {
    2000
}
fn default_status_interval_ms() -> u64 {
    1000
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error(
        "name {0:?}: use 1 to 24 ASCII letters, digits, '-' or '_' (it becomes part of Zenoh keys)"
    )]
    Name(String),
    #[error("{list}: {topic:?} is not a topic of the stack (e.g. f1/base, leader/cmd, sim/clock)")]
    UnknownTopic { list: String, topic: String },
    #[error(
        "{0}: the simulator's ground truth reaches the recorder and the report only, never another computer"
    )]
    Truth(String),
    #[error("{topic:?} is listed twice (in {first} and in {second})")]
    Duplicate {
        topic: String,
        first: String,
        second: String,
    },
    #[error(
        "{0} topics are bridged; one bridge carries at most {max}",
        max = BridgeStatus::CAPACITY
    )]
    TooMany(usize),
    #[error("nothing to bridge: export and import are both empty")]
    Nothing,
    #[error(
        "no endpoint: give `listen` or `connect` (or set multicast_scouting), or the bridge meets no one"
    )]
    NoEndpoint,
    #[error("endpoint {0:?} is not `<protocol>/<address>`, e.g. tcp/127.0.0.1:7447")]
    Endpoint(String),
    #[error("lease_ms must be in [200, 60000], got {0}")]
    Lease(u64),
    #[error("status_interval_ms must be in [10, 60000], got {0}")]
    StatusInterval(u64),
    #[error("outage: at_s and for_s must be finite, at_s >= 0 and for_s > 0, got {0:?}")]
    Outage(Outage),
}

/// Which way a topic crosses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    Export,
    Import,
}

/// One bridged topic, resolved from the parameters.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    pub topic: String,
    pub direction: Direction,
    /// The Zenoh key of the samples: ours (export) or the exporter's (import).
    pub data_key: String,
    /// The liveliness key of the offer.
    pub offer_key: String,
}

impl BridgeParams {
    pub fn validate(&self) -> Result<(), ParamsError> {
        check_name(&self.name)?;
        for import in &self.import {
            check_name(&import.from)?;
        }
        let mut seen: Vec<(&str, String)> = Vec::new();
        let lists = self
            .export
            .iter()
            .map(|t| (t.as_str(), "export".to_owned()))
            .chain(self.import.iter().flat_map(|i| {
                i.topics
                    .iter()
                    .map(move |t| (t.as_str(), format!("import from {}", i.from)))
            }));
        for (topic, list) in lists {
            match topic::parse(topic) {
                None => {
                    return Err(ParamsError::UnknownTopic {
                        list,
                        topic: topic.to_owned(),
                    });
                }
                Some((topic::TopicKind::Truth, _)) => {
                    return Err(ParamsError::Truth(topic.to_owned()));
                }
                Some(_) => {}
            }
            if let Some((_, first)) = seen.iter().find(|(t, _)| *t == topic) {
                return Err(ParamsError::Duplicate {
                    topic: topic.to_owned(),
                    first: first.clone(),
                    second: list,
                });
            }
            seen.push((topic, list));
        }
        if seen.is_empty() {
            return Err(ParamsError::Nothing);
        }
        if seen.len() > BridgeStatus::CAPACITY {
            return Err(ParamsError::TooMany(seen.len()));
        }
        if self.listen.is_empty() && self.connect.is_empty() && !self.multicast_scouting {
            return Err(ParamsError::NoEndpoint);
        }
        for endpoint in self.listen.iter().chain(&self.connect) {
            let valid = endpoint
                .split_once('/')
                .is_some_and(|(proto, addr)| !proto.is_empty() && !addr.is_empty())
                && !endpoint.contains(['"', '\\']);
            if !valid {
                return Err(ParamsError::Endpoint(endpoint.clone()));
            }
        }
        if !(200..=60_000).contains(&self.lease_ms) {
            return Err(ParamsError::Lease(self.lease_ms));
        }
        if !(10..=60_000).contains(&self.status_interval_ms) {
            return Err(ParamsError::StatusInterval(self.status_interval_ms));
        }
        if let Some(o) = self.outage
            && !(o.at_s.is_finite() && o.for_s.is_finite() && o.at_s >= 0.0 && o.for_s > 0.0)
        {
            return Err(ParamsError::Outage(o));
        }
        Ok(())
    }

    /// Every bridged topic: the exports in their order, then the imports.
    pub fn routes(&self) -> Vec<Route> {
        let export = self.export.iter().map(|t| Route {
            topic: t.clone(),
            direction: Direction::Export,
            data_key: data_key(&self.name, t),
            offer_key: offer_key(&self.name, t),
        });
        let import = self.import.iter().flat_map(|i| {
            i.topics.iter().map(|t| Route {
                topic: t.clone(),
                direction: Direction::Import,
                data_key: data_key(&i.from, t),
                offer_key: offer_key(&i.from, t),
            })
        });
        export.chain(import).collect()
    }

    /// The bridges this one imports from, each once, by name.
    pub fn sources(&self) -> BTreeSet<&str> {
        self.import.iter().map(|i| i.from.as_str()).collect()
    }
}

fn check_name(name: &str) -> Result<(), ParamsError> {
    let valid = !name.is_empty()
        && name.len() <= 24
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if valid {
        Ok(())
    } else {
        Err(ParamsError::Name(name.to_owned()))
    }
}

/// `echelon/data/{bridge}/{topic}`: where bridge `bridge` puts `topic`'s samples.
pub fn data_key(bridge: &str, topic: &str) -> String {
    format!("echelon/data/{bridge}/{topic}")
}

/// `echelon/alive/{bridge}/{topic}`: bridge `bridge`'s offer of `topic`.
pub fn offer_key(bridge: &str, topic: &str) -> String {
    format!("echelon/alive/{bridge}/{topic}")
}

// ---------------------------------------------------------------------------------------
// Frames
// ---------------------------------------------------------------------------------------

/// A frame on the wire: this header, then the message's raw bytes
/// (`interfaces::msg::RawMessage`). Little-endian; both hosts must share the
/// message layout (same echelon version, 64-bit), which the fingerprint checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    /// `interfaces::msg::type_fingerprint` of the message type.
    pub fingerprint: u64,
    /// The exporting bridge's count of frames on this topic, from 0: a gap is
    /// a frame lost on the way.
    pub seq: u64,
    /// When the exporting bridge sent it, ns of its wall clock.
    pub sent_ns: u64,
    /// The exporting host's wall clock minus its monotonic clock, ns: with
    /// the receiver's own offset it turns a stamp of the sender's monotonic
    /// clock into one of the receiver's (hosts with synchronised wall clocks;
    /// see [`restamp`]).
    pub clock_offset_ns: i64,
}

/// `"ECB1"`: echelon bridge frame, version 1.
pub const FRAME_MAGIC: [u8; 4] = *b"ECB1";
pub const FRAME_HEADER_LEN: usize = 4 + 4 * 8;

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("frame of {0} bytes is shorter than its header")]
    Short(usize),
    #[error("frame does not start with ECB1 (another protocol or version)")]
    Magic,
    #[error("message type fingerprint {got:#018x}, this build expects {expected:#018x}")]
    Type { got: u64, expected: u64 },
    #[error("message of {got} bytes, this build's type has {expected}")]
    Length { got: usize, expected: usize },
}

impl FrameHeader {
    /// Writes the header into the first [`FRAME_HEADER_LEN`] bytes of `out`.
    pub fn encode(&self, out: &mut [u8; FRAME_HEADER_LEN]) {
        out[..4].copy_from_slice(&FRAME_MAGIC);
        out[4..12].copy_from_slice(&self.fingerprint.to_le_bytes());
        out[12..20].copy_from_slice(&self.seq.to_le_bytes());
        out[20..28].copy_from_slice(&self.sent_ns.to_le_bytes());
        out[28..36].copy_from_slice(&self.clock_offset_ns.to_le_bytes());
    }

    /// Splits `frame` into its header and the message bytes, checking the
    /// magic, the type and the length against what this build expects.
    pub fn decode(
        frame: &[u8],
        fingerprint: u64,
        message_len: usize,
    ) -> Result<(FrameHeader, &[u8]), FrameError> {
        if frame.len() < FRAME_HEADER_LEN {
            return Err(FrameError::Short(frame.len()));
        }
        let (head, body) = frame.split_at(FRAME_HEADER_LEN);
        if head[..4] != FRAME_MAGIC {
            return Err(FrameError::Magic);
        }
        let word = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&head[i..i + 8]);
            u64::from_le_bytes(b)
        };
        let header = FrameHeader {
            fingerprint: word(4),
            seq: word(12),
            sent_ns: word(20),
            clock_offset_ns: word(28) as i64,
        };
        if header.fingerprint != fingerprint {
            return Err(FrameError::Type {
                got: header.fingerprint,
                expected: fingerprint,
            });
        }
        if body.len() != message_len {
            return Err(FrameError::Length {
                got: body.len(),
                expected: message_len,
            });
        }
        Ok((header, body))
    }
}

// ---------------------------------------------------------------------------------------
// Counters
// ---------------------------------------------------------------------------------------

/// Latencies kept between two statuses; older ones are overwritten.
const LATENCY_WINDOW: usize = 1024;

/// The counters of one route, and the latencies since the last status. Fixed
/// size: counting never allocates.
#[derive(Debug, Clone)]
pub struct TopicCounters {
    stats: BridgeTopicStats,
    /// The last sequence number seen, to count gaps: (source, seq) of the
    /// local header (export) or the frame's seq (import, source unused).
    last: Option<(SourceName, u64)>,
    latencies: [u64; LATENCY_WINDOW],
    latency_count: usize,
}

impl TopicCounters {
    pub fn new(route: &Route) -> TopicCounters {
        let topic = SourceName::new(&route.topic).unwrap_or(SourceName::EMPTY);
        TopicCounters {
            stats: BridgeTopicStats {
                topic,
                direction: match route.direction {
                    Direction::Export => BridgeTopicStats::EXPORT,
                    Direction::Import => BridgeTopicStats::IMPORT,
                },
                ..BridgeTopicStats::default()
            },
            last: None,
            latencies: [0; LATENCY_WINDOW],
            latency_count: 0,
        }
    }

    /// A sample came in with sequence number `seq` from `source`: counts it,
    /// and counts a gap since the last one from the same source as dropped.
    pub fn received(&mut self, source: SourceName, seq: u64) {
        self.stats.received += 1;
        if let Some((last_source, last)) = self.last
            && last_source == source
            && seq > last + 1
        {
            self.stats.dropped += seq - last - 1;
        }
        self.last = Some((source, seq));
    }

    /// The link restarted: the next sequence number starts a new run.
    pub fn forget_sequence(&mut self) {
        self.last = None;
    }

    pub fn sent(&mut self) {
        self.stats.sent += 1;
    }

    pub fn dropped(&mut self) {
        self.stats.dropped += 1;
    }

    pub fn rejected(&mut self) {
        self.stats.rejected += 1;
    }

    pub fn set_alive(&mut self, alive: bool) {
        self.stats.alive = u32::from(alive);
    }

    pub fn is_alive(&self) -> bool {
        self.stats.alive != 0
    }

    /// A frame's one-way latency, ns.
    pub fn latency(&mut self, ns: u64) {
        self.latencies[self.latency_count % LATENCY_WINDOW] = ns;
        self.latency_count += 1;
    }

    /// The stats for a status message: the counts, and p50 / p99 / max of the
    /// latencies since the last call (which are then forgotten). `scratch`
    /// is where they are sorted.
    pub fn take_stats(&mut self, scratch: &mut [u64; LATENCY_WINDOW]) -> BridgeTopicStats {
        let n = self.latency_count.min(LATENCY_WINDOW);
        let mut stats = self.stats;
        if n > 0 {
            let sorted = &mut scratch[..n];
            sorted.copy_from_slice(&self.latencies[..n]);
            sorted.sort_unstable();
            let at = |q: f64| sorted[((q * (n - 1) as f64).round() as usize).min(n - 1)];
            stats.latency_p50_ns = at(0.5);
            stats.latency_p99_ns = at(0.99);
            stats.latency_max_ns = sorted[n - 1];
        }
        self.latency_count = 0;
        stats
    }

    pub fn stats(&self) -> &BridgeTopicStats {
        &self.stats
    }
}

/// Offsets closer than this are one clock read twice (the same host), not two
/// hosts' clocks: two computers' boot times almost never fall within 1 ms, and
/// if they do, the error is below 1 ms.
pub const SAME_CLOCK_NS: u64 = 1_000_000;

/// A real-time stamp of the sending host's monotonic clock as a stamp of the
/// receiving host's: both hosts' monotonic clocks start at their boot, so
/// they are compared through their wall clocks (`offset` = wall − monotonic
/// on each side), which multi-robot setups keep in sync (chrony, NTP). On
/// one host the offsets differ only by when they were read (well under
/// [`SAME_CLOCK_NS`]) and the stamp is left exactly as it was. Lockstep stamps
/// are the simulator's time and are never translated.
pub fn restamp(stamp_ns: u64, sender_offset_ns: i64, receiver_offset_ns: i64) -> u64 {
    if sender_offset_ns.abs_diff(receiver_offset_ns) < SAME_CLOCK_NS {
        return stamp_ns;
    }
    let shifted =
        i128::from(stamp_ns) + i128::from(sender_offset_ns) - i128::from(receiver_offset_ns);
    shifted.clamp(0, i128::from(u64::MAX)) as u64
}

/// Where the drill (`outage`) stands at stack time `now_ns`: true while the
/// link must be down.
pub fn in_outage(outage: Option<Outage>, now_ns: u64) -> bool {
    outage.is_some_and(|o| {
        let now = now_ns as f64 * 1e-9;
        now >= o.at_s && now < o.at_s + o.for_s
    })
}

#[cfg(test)]
mod tests;
