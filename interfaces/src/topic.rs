//! Typed topic names, defined once.
//!
//! Every topic is a publish-subscribe service plus an event service of the same
//! name (docs/architecture.md §2). A topic constant fixes three things together so that no two
//! processes can disagree on them: the name, the message type, and the service
//! limits every opener must request (iceoryx2 opens with "at least" semantics, so
//! one set of numbers, used by everyone, is the only safe choice).
//!
//! Robot topics are written `{robot}/{name}`: the constant holds only `name`, and
//! [`RobotTopic::of`] puts the robot in front.

use std::fmt;
use std::marker::PhantomData;

/// Service limits of one topic. Sized for the stack's worst case: every consumer
/// of a topic (nodes, recorder, bridge, `echelon echo`/`topics`) holds a
/// subscriber, and a restarted process briefly holds a second port while its dead
/// predecessor is cleaned up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a late subscriber receives on connection (0 = none).
    pub history: usize,
    /// Per-subscriber queue of an ordinary consumer; the oldest sample is
    /// overwritten when it is full.
    pub buffer: usize,
    /// The longest queue any subscriber may ask for (the recorder and the
    /// bridge, which must not lose samples while they write or send).
    pub max_buffer: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

impl Qos {
    /// Default limits: no history, a queue of 8 (64 for the recorder), 4
    /// publishers, 16 subscribers.
    pub const DEFAULT: Qos = Qos {
        history: 0,
        buffer: 8,
        max_buffer: 64,
        max_publishers: 4,
        max_subscribers: 16,
        max_nodes: 32,
    };

    /// Same limits with `history` samples kept for late joiners.
    pub const fn with_history(self, history: usize) -> Qos {
        Qos { history, ..self }
    }

    /// Same limits with a per-subscriber queue of `buffer` samples.
    pub const fn with_buffer(self, buffer: usize) -> Qos {
        let max_buffer = if buffer > self.max_buffer {
            buffer
        } else {
            self.max_buffer
        };
        Qos {
            buffer,
            max_buffer,
            ..self
        }
    }
}

/// A stack-wide topic such as `sim/clock`.
pub struct Topic<T> {
    name: &'static str,
    qos: Qos,
    _message: PhantomData<fn() -> T>,
}

impl<T> Topic<T> {
    pub const fn new(name: &'static str) -> Self {
        Topic {
            name,
            qos: Qos::DEFAULT,
            _message: PhantomData,
        }
    }

    pub const fn with_qos(self, qos: Qos) -> Self {
        Topic { qos, ..self }
    }

    pub fn name(&self) -> TopicName<T> {
        TopicName::with_qos(self.name.to_owned(), self.qos)
    }
}

/// A per-robot topic such as `{robot}/scan` (or, in a namespace,
/// `fleet/{robot}/pose`).
pub struct RobotTopic<T> {
    namespace: &'static str,
    suffix: &'static str,
    qos: Qos,
    _message: PhantomData<fn() -> T>,
}

impl<T> RobotTopic<T> {
    pub const fn new(suffix: &'static str) -> Self {
        RobotTopic {
            namespace: "",
            suffix,
            qos: Qos::DEFAULT,
            _message: PhantomData,
        }
    }

    pub const fn with_qos(self, qos: Qos) -> Self {
        RobotTopic { qos, ..self }
    }

    /// The same topic under a shared namespace: `{namespace}/{robot}/{suffix}`.
    pub const fn in_namespace(self, namespace: &'static str) -> Self {
        RobotTopic { namespace, ..self }
    }

    /// The topic of robot `robot`: `{robot}/{suffix}` (`{namespace}/{robot}/{suffix}`
    /// in a namespace).
    pub fn of(&self, robot: &str) -> TopicName<T> {
        let name = if self.namespace.is_empty() {
            format!("{robot}/{}", self.suffix)
        } else {
            format!("{}/{robot}/{}", self.namespace, self.suffix)
        };
        TopicName::with_qos(name, self.qos)
    }

    pub fn suffix(&self) -> &'static str {
        self.suffix
    }
}

/// A resolved topic: its full name, its message type and its limits.
pub struct TopicName<T> {
    name: String,
    qos: Qos,
    _message: PhantomData<fn() -> T>,
}

impl<T> TopicName<T> {
    /// A topic whose name is only known at run time (for instance remapped in a
    /// manifest), with default limits.
    pub fn new(name: impl Into<String>) -> Self {
        Self::with_qos(name.into(), Qos::DEFAULT)
    }

    pub fn with_qos(name: String, qos: Qos) -> Self {
        TopicName {
            name,
            qos,
            _message: PhantomData,
        }
    }

    pub fn as_str(&self) -> &str {
        &self.name
    }

    pub fn qos(&self) -> Qos {
        self.qos
    }
}

impl<T> Clone for TopicName<T> {
    fn clone(&self) -> Self {
        Self::with_qos(self.name.clone(), self.qos)
    }
}

impl<T> fmt::Debug for TopicName<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "TopicName({:?})", self.name)
    }
}

impl<T> fmt::Display for TopicName<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name)
    }
}

impl<T: crate::msg::Message> TopicName<T> {
    /// The topic as a stack check sees it, without its Rust type.
    pub fn spec(&self) -> TopicSpec {
        TopicSpec {
            name: self.name.clone(),
            type_name: T::TYPE_NAME,
            qos: self.qos,
            payload_size: std::mem::size_of::<T>(),
            payload_align: std::mem::align_of::<T>(),
        }
    }
}

/// A resolved topic without its Rust type: what `echelon check` needs to know of
/// a port before anything runs (which processes meet on it, whether they agree
/// on its type, whether its limits hold them, how much shared memory it takes).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSpec {
    pub name: String,
    /// The message's iceoryx2 type name: processes that disagree on it cannot
    /// open the topic together.
    pub type_name: &'static str,
    pub qos: Qos,
    pub payload_size: usize,
    pub payload_align: usize,
}

/// What iceoryx2 0.10 adds to every sample (its header: node, publisher, element
/// count, payload offset), rounded up: a bound, not the exact figure.
const SAMPLE_HEADER_BYTES: u64 = 64;
/// iceoryx2's defaults for the ports echelon opens (it sets neither): samples a
/// subscriber may hold at once, samples a publisher may have on loan.
pub const SUBSCRIBER_MAX_BORROWED: usize = 2;
pub const PUBLISHER_MAX_LOANED: usize = 2;
/// Shared memory is handed out in pages.
const PAGE_BYTES: u64 = 4096;

impl TopicSpec {
    /// The queue depth the service is created with (as `Runtime` creates it):
    /// the most a subscriber may ask for.
    pub fn service_buffer(&self) -> usize {
        self.qos
            .max_buffer
            .max(self.qos.buffer)
            .max(self.qos.history)
            .max(1)
    }

    /// One sample in shared memory: header and payload, aligned.
    pub fn chunk_bytes(&self) -> u64 {
        let align = (self.payload_align as u64).max(8);
        let payload = (self.payload_size as u64).div_ceil(align) * align;
        (SAMPLE_HEADER_BYTES + payload).div_ceil(align) * align
    }

    /// `samples` chunks, in whole pages.
    pub fn pages_for(&self, samples: usize) -> u64 {
        (self.chunk_bytes().saturating_mul(samples as u64)).div_ceil(PAGE_BYTES) * PAGE_BYTES
    }

    /// The size of one publisher's data segment: iceoryx2 sizes it for the
    /// topic's worst case (every possible subscriber holding a full queue and
    /// its borrowed samples, the history, the publisher's loans), whatever the
    /// stack connects. On tmpfs it is sparse: pages are backed only once a
    /// sample is written there, and samples are reused, so what a publisher
    /// really takes is what its subscribers can hold at once (see
    /// [`Self::samples_in_flight`]).
    pub fn publisher_segment_bytes(&self) -> u64 {
        self.pages_for(
            self.qos
                .max_subscribers
                .saturating_mul(self.service_buffer() + SUBSCRIBER_MAX_BORROWED)
                .saturating_add(self.qos.history)
                .saturating_add(PUBLISHER_MAX_LOANED),
        )
    }

    /// The most samples of one publisher that can be in use at once, given the
    /// queue depths of the subscribers it really has: each one's queue and
    /// borrowed samples, the history, the publisher's loans.
    pub fn samples_in_flight(&self, subscriber_buffers: impl IntoIterator<Item = usize>) -> usize {
        subscriber_buffers
            .into_iter()
            .map(|buffer| buffer.clamp(1, self.service_buffer()) + SUBSCRIBER_MAX_BORROWED)
            .sum::<usize>()
            .saturating_add(self.qos.history)
            .saturating_add(PUBLISHER_MAX_LOANED)
    }
}

/// The spec of the stack topic named `name` (one of [`names`]'s, with its robot),
/// or `None` for a name that is none of them.
pub fn spec_of(name: &str) -> Option<TopicSpec> {
    use TopicKind as K;
    let (kind, robot) = parse(name)?;
    Some(match kind {
        K::Scan => names::SCAN.of(robot).spec(),
        K::LeaderDetection => names::LEADER_DETECTION.of(robot).spec(),
        K::Base => names::BASE.of(robot).spec(),
        K::Cmd => names::CMD.of(robot).spec(),
        K::Pose => names::POSE.of(robot).spec(),
        K::LeaderEstimate => names::LEADER_ESTIMATE.of(robot).spec(),
        K::LeaderTrack => names::LEADER_TRACK.of(robot).spec(),
        K::Reference => names::REFERENCE.of(robot).spec(),
        K::ControlStatus => names::CONTROL_STATUS.of(robot).spec(),
        K::Clock => names::CLOCK.name().spec(),
        K::Truth => names::TRUTH.name().spec(),
        K::FleetPose => names::FLEET_POSE.of(robot).spec(),
        K::FleetReference => names::FLEET_REFERENCE.name().spec(),
    })
}

/// The stack's topics by kind, for tools that take a topic by its name (the
/// bridge's allow-lists): one variant per constant of [`names`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    Scan,
    LeaderDetection,
    Base,
    Cmd,
    Pose,
    LeaderEstimate,
    LeaderTrack,
    Reference,
    ControlStatus,
    Clock,
    Truth,
    FleetPose,
    FleetReference,
}

/// The kind of the topic named `name` and, for a robot topic, its robot:
/// `f1/base` is `(Base, "f1")`, `fleet/r2/pose` is `(FleetPose, "r2")`,
/// `sim/clock` is `(Clock, "")`. `None` for a name that is none of [`names`].
pub fn parse(name: &str) -> Option<(TopicKind, &str)> {
    use TopicKind as K;
    let stack_wide = [
        (names::CLOCK.name, K::Clock),
        (names::TRUTH.name, K::Truth),
        (names::FLEET_REFERENCE.name, K::FleetReference),
    ];
    if let Some((_, kind)) = stack_wide.iter().find(|(n, _)| *n == name) {
        return Some((*kind, ""));
    }
    let valid_robot = |r: &str| !r.is_empty() && !r.contains('/');
    if let Some(rest) = name.strip_prefix("fleet/")
        && let Some(robot) = rest.strip_suffix("/pose")
        && valid_robot(robot)
    {
        return Some((K::FleetPose, robot));
    }
    let (robot, suffix) = name.split_once('/')?;
    if !valid_robot(robot) || robot == "fleet" || robot == "sim" {
        return None;
    }
    let kind = [
        (names::SCAN.suffix, K::Scan),
        (names::LEADER_DETECTION.suffix, K::LeaderDetection),
        (names::BASE.suffix, K::Base),
        (names::CMD.suffix, K::Cmd),
        (names::POSE.suffix, K::Pose),
        (names::LEADER_ESTIMATE.suffix, K::LeaderEstimate),
        (names::LEADER_TRACK.suffix, K::LeaderTrack),
        (names::REFERENCE.suffix, K::Reference),
        (names::CONTROL_STATUS.suffix, K::ControlStatus),
    ]
    .iter()
    .find(|(s, _)| *s == suffix)?
    .1;
    Some((kind, robot))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::msg::Message;

    struct Dummy;
    const SCAN: RobotTopic<Dummy> = RobotTopic::new("scan");
    const CLOCK: Topic<Dummy> = Topic::new("sim/clock").with_qos(Qos::DEFAULT.with_history(1));

    #[test]
    fn robot_topics_are_namespaced_by_robot() {
        assert_eq!(SCAN.of("f1").as_str(), "f1/scan");
        assert_eq!(SCAN.of("leader").as_str(), "leader/scan");
        assert_eq!(names::FLEET_POSE.of("r2").as_str(), "fleet/r2/pose");
    }

    #[test]
    fn names_parse_back_to_their_kind_and_robot() {
        assert_eq!(parse("f1/base"), Some((TopicKind::Base, "f1")));
        assert_eq!(parse("leader/cmd"), Some((TopicKind::Cmd, "leader")));
        assert_eq!(parse("sim/clock"), Some((TopicKind::Clock, "")));
        assert_eq!(parse("fleet/r2/pose"), Some((TopicKind::FleetPose, "r2")));
        assert_eq!(
            parse("fleet/reference"),
            Some((TopicKind::FleetReference, ""))
        );
        for bad in [
            "f1/bass",
            "f1",
            "/base",
            "sim/base",
            "fleet/a/b/pose",
            "f1/base/x",
            "",
        ] {
            assert_eq!(parse(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn specs_carry_the_type_and_the_payload_size() {
        let scan = spec_of("f1/scan").unwrap();
        assert_eq!(scan.name, "f1/scan");
        assert_eq!(scan.type_name, crate::msg::LaserScan::TYPE_NAME);
        assert_eq!(
            scan.payload_size,
            std::mem::size_of::<crate::msg::LaserScan>()
        );
        assert_eq!(spec_of("fleet/r2/pose").unwrap().name, "fleet/r2/pose");
        assert_eq!(spec_of("f1/bass"), None);
    }

    #[test]
    fn a_publisher_segment_holds_every_subscriber_queue() {
        let spec = TopicSpec {
            name: "t".into(),
            type_name: "T",
            qos: Qos::DEFAULT,
            payload_size: 100,
            payload_align: 8,
        };
        assert_eq!(spec.chunk_bytes(), 64 + 104);
        // 16 subscribers × (64 + 2) + 0 + 2 = 1058 chunks.
        assert_eq!(
            spec.publisher_segment_bytes(),
            (1058u64 * 168).div_ceil(4096) * 4096
        );
        // Two real subscribers with queues of 8 and 64 (100 is capped at 64).
        assert_eq!(spec.samples_in_flight([8, 64]), 10 + 66 + 2);
        assert_eq!(spec.samples_in_flight([100]), 66 + 2);
    }

    #[test]
    fn qos_travels_with_the_name() {
        assert_eq!(CLOCK.name().qos().history, 1);
        assert_eq!(SCAN.of("f1").qos(), Qos::DEFAULT);
    }
}

/// The stack's topics, named once (docs/architecture.md §2).
pub mod names {
    use super::{Qos, RobotTopic, Topic};
    use crate::msg::{
        BaseCommand, BaseState, BridgeStatus, ControlStatus, FormationReference, GroundTruth,
        LaserScan, LeaderDetection, LeaderTrack, LocalisationPose, Reference, RelativePoseEstimate,
        Tick,
    };

    /// `{r}/scan`: the laser, in the laser's frame (hokuyo driver, sim).
    pub const SCAN: RobotTopic<LaserScan> = RobotTopic::new("scan");
    /// `{r}/leader_detection`: one per camera frame, empty ones included (zed, sim).
    pub const LEADER_DETECTION: RobotTopic<LeaderDetection> = RobotTopic::new("leader_detection");
    /// `{r}/base`: wheel speeds, odometry, status (pioneer driver, sim).
    pub const BASE: RobotTopic<BaseState> = RobotTopic::new("base");
    /// `{r}/cmd`: the velocity command for the base (controller).
    pub const CMD: RobotTopic<BaseCommand> = RobotTopic::new("cmd");
    /// `{r}/pose`: global localisation (AMCL on a robot, truth + noise in sim).
    pub const POSE: RobotTopic<LocalisationPose> = RobotTopic::new("pose");
    /// `{r}/leader_estimate`: the particle filter's leader pose (estimator).
    pub const LEADER_ESTIMATE: RobotTopic<RelativePoseEstimate> =
        RobotTopic::new("leader_estimate");
    /// `{r}/leader_track`: the leader's recent poses in the follower frame.
    pub const LEADER_TRACK: RobotTopic<LeaderTrack> = RobotTopic::new("leader_track");
    /// `{r}/reference`: the follower's reference (reference generator).
    pub const REFERENCE: RobotTopic<Reference> = RobotTopic::new("reference");
    /// `{r}/control_status`: strategy, region, G, W (controller).
    pub const CONTROL_STATUS: RobotTopic<ControlStatus> = RobotTopic::new("control_status");
    /// `sim/clock`: the control tick (simulator in sim; clock node on a robot).
    pub const CLOCK: Topic<Tick> = Topic::new("sim/clock").with_qos(Qos::DEFAULT.with_buffer(16));
    /// `sim/truth`: ground truth, for the recorder and the report only.
    pub const TRUTH: Topic<GroundTruth> = Topic::new("sim/truth");
    /// `fleet/{r}/pose`: robot r's `{r}/pose` as its neighbours receive it (chapter 3,
    /// docs/architecture.md §2): the robot's own virtual-structure controller re-publishes the pose
    /// it used each tick, the bridge carries it to other hosts.
    pub const FLEET_POSE: RobotTopic<LocalisationPose> =
        RobotTopic::new("pose").in_namespace("fleet");
    /// `fleet/reference`: the virtual leader of chapter 3.
    pub const FLEET_REFERENCE: Topic<FormationReference> = Topic::new("fleet/reference");
    /// `bridge/{name}/status`: the bridge `name`'s link and per-topic counters.
    pub const BRIDGE_STATUS: RobotTopic<BridgeStatus> =
        RobotTopic::new("status").in_namespace("bridge");
    /// `recorder/progress`: the newest tick the recorder has written completely
    /// (a copy of that `sim/clock` tick); the lockstep simulator holds its next
    /// step while the recorder lags more than its window behind.
    pub const RECORDER_PROGRESS: Topic<Tick> = Topic::new("recorder/progress");
}
