//! Which topics a recorder subscribes to, each with its message type.

use interfaces::topic::names;

/// One topic of the stack, typed by its variant (the robot's name where the
/// topic is per robot).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum RecordedTopic {
    /// `{r}/scan`, `LaserScan`.
    Scan(String),
    /// `{r}/leader_detection`, `LeaderDetection`.
    LeaderDetection(String),
    /// `{r}/base`, `BaseState`.
    Base(String),
    /// `{r}/cmd`, `BaseCommand`.
    Cmd(String),
    /// `{r}/pose`, `LocalisationPose`.
    Pose(String),
    /// `{r}/leader_estimate`, `RelativePoseEstimate`.
    LeaderEstimate(String),
    /// `{r}/leader_track`, `LeaderTrack`.
    LeaderTrack(String),
    /// `{r}/reference`, `Reference`.
    Reference(String),
    /// `{r}/control_status`, `ControlStatus`.
    ControlStatus(String),
    /// `sim/clock`, `Tick`: also what the recorder's lockstep ordering follows.
    Clock,
    /// `sim/truth`, `GroundTruth`.
    Truth,
    /// `fleet/reference`, `FormationReference`.
    FleetReference,
}

impl RecordedTopic {
    /// Every per-robot topic of `robot`.
    pub fn of_robot(robot: &str) -> [RecordedTopic; 9] {
        let r = || robot.to_owned();
        [
            RecordedTopic::Scan(r()),
            RecordedTopic::LeaderDetection(r()),
            RecordedTopic::Base(r()),
            RecordedTopic::Cmd(r()),
            RecordedTopic::Pose(r()),
            RecordedTopic::LeaderEstimate(r()),
            RecordedTopic::LeaderTrack(r()),
            RecordedTopic::Reference(r()),
            RecordedTopic::ControlStatus(r()),
        ]
    }

    /// The topic's full name, as the typed constants of `interfaces::topic::names`
    /// spell it.
    pub fn name(&self) -> String {
        use RecordedTopic as T;
        match self {
            T::Scan(r) => names::SCAN.of(r).to_string(),
            T::LeaderDetection(r) => names::LEADER_DETECTION.of(r).to_string(),
            T::Base(r) => names::BASE.of(r).to_string(),
            T::Cmd(r) => names::CMD.of(r).to_string(),
            T::Pose(r) => names::POSE.of(r).to_string(),
            T::LeaderEstimate(r) => names::LEADER_ESTIMATE.of(r).to_string(),
            T::LeaderTrack(r) => names::LEADER_TRACK.of(r).to_string(),
            T::Reference(r) => names::REFERENCE.of(r).to_string(),
            T::ControlStatus(r) => names::CONTROL_STATUS.of(r).to_string(),
            T::Clock => names::CLOCK.name().to_string(),
            T::Truth => names::TRUTH.name().to_string(),
            T::FleetReference => names::FLEET_REFERENCE.name().to_string(),
        }
    }
}

/// The topics to record. Order and duplicates do not matter: the recorder
/// subscribes to each name once and orders them by name.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TopicList {
    topics: Vec<RecordedTopic>,
}

impl TopicList {
    pub fn new() -> Self {
        TopicList::default()
    }

    /// Every topic of a simulated stack: each robot's nine topics, `sim/clock`
    /// and `sim/truth`.
    pub fn stack<S: AsRef<str>>(robots: &[S]) -> Self {
        let mut list: TopicList = robots
            .iter()
            .flat_map(|r| RecordedTopic::of_robot(r.as_ref()))
            .collect();
        list.push(RecordedTopic::Clock);
        list.push(RecordedTopic::Truth);
        list
    }

    pub fn push(&mut self, topic: RecordedTopic) {
        self.topics.push(topic);
    }

    pub fn iter(&self) -> impl Iterator<Item = &RecordedTopic> {
        self.topics.iter()
    }

    pub fn contains(&self, topic: &RecordedTopic) -> bool {
        self.topics.contains(topic)
    }

    /// The topics by name, each once, in name order (the order of the file's raw
    /// channels and of messages of equal stamp). Two variants with one name (which
    /// the typed constants rule out) keep the first.
    pub fn by_name(&self) -> Vec<(String, &RecordedTopic)> {
        let mut named: Vec<(String, &RecordedTopic)> =
            self.topics.iter().map(|t| (t.name(), t)).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named.dedup_by(|b, a| a.0 == b.0);
        named
    }
}

impl FromIterator<RecordedTopic> for TopicList {
    fn from_iter<I: IntoIterator<Item = RecordedTopic>>(iter: I) -> Self {
        TopicList {
            topics: iter.into_iter().collect(),
        }
    }
}
