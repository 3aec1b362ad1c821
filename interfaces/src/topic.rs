//! Typed topic names, defined once.
//!
//! Every topic is a publish-subscribe service plus an event service of the same
//! name (DESIGN §2). A topic constant fixes three things together so that no two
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
mod tests {
    use super::*;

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
    fn qos_travels_with_the_name() {
        assert_eq!(CLOCK.name().qos().history, 1);
        assert_eq!(SCAN.of("f1").qos(), Qos::DEFAULT);
    }
}

/// The stack's topics, named once (DESIGN §2).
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
    /// DESIGN §2): the robot's own virtual-structure controller re-publishes the pose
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
