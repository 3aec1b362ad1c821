//! `echelon replay RUN.mcap`: republishes recorded messages into a stack, in
//! their recorded order and in lockstep, so a node can be re-run on a
//! recording — and, with `--compare`, checks that it produces the recorded
//! outputs bit for bit.
//!
//! Per step (one stamp), the selected topics' messages are published, the
//! step's `sim/clock` tick last (every stage is triggered by the tick or by
//! what follows from it); with `--wait-for TOPIC` the replay then waits until
//! the node has published its output of that stamp before the next step.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use interfaces::runtime::{
    Domain, Mode, Publication, RealtimeSettings, Runtime, RuntimeConfig, Subscription,
};
use interfaces::topic::TopicName;
use recorder::RawMessage;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording.
    pub run: PathBuf,
    /// The domain to publish into [default: $ECHELON_DOMAIN].
    #[arg(long)]
    pub domain: Option<String>,
    /// Only these topics (comma-separated); default: every recorded topic.
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// After each step, wait for the re-run node's output of that step here.
    #[arg(long)]
    pub wait_for: Option<String>,
    /// Compare what arrives on this topic with the recording, byte for byte.
    #[arg(long)]
    pub compare: Option<String>,
    /// How long to wait for a step's output before giving up, ms.
    #[arg(long, default_value_t = 5000)]
    pub deadline_ms: u64,
    /// How long to wait for the re-run node to subscribe before the first step, ms.
    #[arg(long, default_value_t = 10000)]
    pub start_timeout_ms: u64,
}

/// One recorded raw message.
struct Recorded {
    topic: String,
    type_name: String,
    stamp_ns: u64,
    data: Vec<u8>,
}

fn read_raw(path: &Path) -> Result<Vec<Recorded>> {
    let bytes = std::fs::read(path).with_context(|| format!("read {}", path.display()))?;
    if !bytes.starts_with(mcap::MAGIC) {
        bail!(
            "{} is not an MCAP file (no MCAP magic at the start)",
            path.display()
        );
    }
    let mut out = Vec::new();
    let mut channels = recorder::Channels::default();
    let stopped = recorder::for_each_record(&bytes, |record| {
        channels.learn(&record);
        if let mcap::records::Record::Message { header, data } = record
            && let Some(channel) = channels
                .get(header.channel_id)
                .filter(|c| c.raw && !c.schema.is_empty())
        {
            out.push(Recorded {
                topic: channel.topic.clone(),
                type_name: channel.schema.clone(),
                stamp_ns: header.publish_time,
                data: data.into_owned(),
            });
        }
        Ok::<_, std::convert::Infallible>(())
    });
    if let Ok(Some(stop)) = stopped {
        let what = if stop.cut_short {
            "was cut short"
        } else {
            "is damaged"
        };
        tracing::warn!(
            "{} {what} ({stop}): replaying the {} messages before that",
            path.display(),
            out.len()
        );
    }
    Ok(out)
}

/// A publisher for one recorded type.
trait RawPort {
    fn publish_bytes(&mut self, data: &[u8]) -> Result<()>;
}

struct Port<T: RawMessage + std::fmt::Debug>(Publication<T>);

impl<T: RawMessage + std::fmt::Debug> RawPort for Port<T> {
    fn publish_bytes(&mut self, data: &[u8]) -> Result<()> {
        let message: T = recorder::read_raw(data)
            .with_context(|| format!("{}: recorded message of the wrong size", self.0.topic()))?;
        self.0.publish(&message)?;
        Ok(())
    }
}

/// Arrivals on one topic, by stamp, as bytes.
trait RawSink {
    fn drain(&self, out: &mut BTreeMap<u64, Vec<u8>>) -> Result<()>;
    fn wait(&self, timeout: Duration) -> Result<bool>;
    fn publishers(&self) -> usize;
}

struct Sink<T: RawMessage + std::fmt::Debug>(Subscription<T>);

impl<T: RawMessage + std::fmt::Debug> RawSink for Sink<T> {
    fn drain(&self, out: &mut BTreeMap<u64, Vec<u8>>) -> Result<()> {
        self.0.for_each(|m| {
            // As the recorder stores them (trailing zeros left out), to compare.
            out.insert(m.header().stamp_ns, recorder::stored_bytes(m).to_vec());
        })?;
        Ok(())
    }
    fn wait(&self, timeout: Duration) -> Result<bool> {
        Ok(self.0.wait_for_wakeup(timeout)?)
    }
    fn publishers(&self) -> usize {
        self.0.port_counts().0
    }
}

macro_rules! for_type {
    ($name:expr, $t:ident => $body:expr) => {{
        use interfaces::msg::*;
        match $name {
            n if n == LaserScan::TYPE_NAME => {
                type $t = LaserScan;
                Some($body)
            }
            n if n == LeaderDetection::TYPE_NAME => {
                type $t = LeaderDetection;
                Some($body)
            }
            n if n == BaseState::TYPE_NAME => {
                type $t = BaseState;
                Some($body)
            }
            n if n == BaseCommand::TYPE_NAME => {
                type $t = BaseCommand;
                Some($body)
            }
            n if n == RelativePoseEstimate::TYPE_NAME => {
                type $t = RelativePoseEstimate;
                Some($body)
            }
            n if n == LeaderTrack::TYPE_NAME => {
                type $t = LeaderTrack;
                Some($body)
            }
            n if n == Reference::TYPE_NAME => {
                type $t = Reference;
                Some($body)
            }
            n if n == LocalisationPose::TYPE_NAME => {
                type $t = LocalisationPose;
                Some($body)
            }
            n if n == FormationReference::TYPE_NAME => {
                type $t = FormationReference;
                Some($body)
            }
            n if n == Tick::TYPE_NAME => {
                type $t = Tick;
                Some($body)
            }
            n if n == ControlStatus::TYPE_NAME => {
                type $t = ControlStatus;
                Some($body)
            }
            n if n == GroundTruth::TYPE_NAME => {
                type $t = GroundTruth;
                Some($body)
            }
            _ => None,
        }
    }};
}

pub fn run(args: ReplayArgs) -> Result<()> {
    let recorded = read_raw(&args.run)?;
    if recorded.is_empty() {
        bail!(
            "{} has no raw (echelon-raw) channels to replay",
            args.run.display()
        );
    }
    let selected = |topic: &str| args.topics.is_empty() || args.topics.iter().any(|t| t == topic);
    let domain = match &args.domain {
        Some(d) => Domain::new(d)?,
        None => Domain::from_env()?,
    };
    let rt = Runtime::start(RuntimeConfig {
        name: "replay".to_owned(),
        domain,
        mode: Mode::Lockstep,
        realtime: RealtimeSettings::default(),
    })?;
    // Outputs first, so nothing the node publishes is missed.
    let type_of: BTreeMap<&str, &str> = recorded
        .iter()
        .map(|r| (r.topic.as_str(), r.type_name.as_str()))
        .collect();
    let sink_for = |topic: &str| -> Result<Box<dyn RawSink>> {
        let type_name = type_of
            .get(topic)
            .with_context(|| format!("{topic} is not in the recording"))?;
        for_type!(*type_name, T => Ok::<Box<dyn RawSink>, anyhow::Error>(Box::new(Sink(rt.subscribe_buffered(&TopicName::<T>::new(topic), 64)?))))
            .with_context(|| format!("{topic}: unknown type {type_name}"))?
    };
    let wait_sink = args.wait_for.as_deref().map(sink_for).transpose()?;
    let compare_sink = match (&args.compare, &args.wait_for) {
        (Some(c), Some(w)) if c == w => None,
        (Some(c), _) => Some(sink_for(c)?),
        _ => None,
    };
    let mut ports: BTreeMap<String, Box<dyn RawPort>> = BTreeMap::new();
    for r in &recorded {
        if !selected(&r.topic) || ports.contains_key(&r.topic) {
            continue;
        }
        let port = for_type!(r.type_name.as_str(), T => Ok::<Box<dyn RawPort>, anyhow::Error>(Box::new(Port(rt.publish(&TopicName::<T>::new(r.topic.as_str()))?))));
        match port {
            Some(p) => {
                ports.insert(r.topic.clone(), p?);
            }
            None => tracing::warn!(
                "{}: type {} cannot be replayed by this build",
                r.topic,
                r.type_name
            ),
        }
    }
    if let Some(sink) = &wait_sink {
        // The re-run node opens its inputs before its output: once its output
        // port exists, it hears the first step (as the simulator waits for
        // the controllers).
        let start = Instant::now();
        while sink.publishers() == 0 {
            if start.elapsed() >= Duration::from_millis(args.start_timeout_ms) {
                bail!(
                    "nothing publishes {} after {} ms: is the node running in this domain?",
                    args.wait_for.as_deref().unwrap_or_default(),
                    args.start_timeout_ms
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let deadline = Duration::from_millis(args.deadline_ms);
    let mut produced: BTreeMap<u64, Vec<u8>> = BTreeMap::new();
    let mut compared: BTreeMap<u64, Vec<u8>> = BTreeMap::new();
    let mut steps = 0usize;
    let mut i = 0;
    while i < recorded.len() {
        let stamp = recorded[i].stamp_ns;
        let end = recorded[i..]
            .iter()
            .position(|r| r.stamp_ns != stamp)
            .map_or(recorded.len(), |n| i + n);
        let step = &recorded[i..end];
        let is_clock = |r: &Recorded| r.topic == interfaces::topic::names::CLOCK.name().as_str();
        for r in step
            .iter()
            .filter(|r| !is_clock(r))
            .chain(step.iter().filter(|r| is_clock(r)))
        {
            if let Some(port) = ports.get_mut(&r.topic) {
                port.publish_bytes(&r.data)?;
            }
        }
        steps += 1;
        let ticked = step
            .iter()
            .any(|r| is_clock(r) && ports.contains_key(&r.topic));
        if let (Some(sink), true) = (&wait_sink, ticked) {
            let started = Instant::now();
            loop {
                sink.drain(&mut produced)?;
                if produced.contains_key(&stamp) {
                    break;
                }
                if started.elapsed() >= deadline {
                    bail!(
                        "no output on {} for the step at {:.3} s within {} ms",
                        args.wait_for.as_deref().unwrap_or_default(),
                        stamp as f64 * 1e-9,
                        deadline.as_millis()
                    );
                }
                sink.wait(Duration::from_millis(5))?;
            }
        }
        if let Some(sink) = &compare_sink {
            sink.drain(&mut compared)?;
        }
        i = end;
    }
    if let Some(sink) = &compare_sink {
        sink.drain(&mut compared)?;
    }
    if let Some(topic) = &args.compare {
        let outputs = if args.wait_for.as_deref() == Some(topic.as_str()) {
            &produced
        } else {
            &compared
        };
        let expected: BTreeMap<u64, &[u8]> = recorded
            .iter()
            .filter(|r| &r.topic == topic)
            .map(|r| (r.stamp_ns, r.data.as_slice()))
            .collect();
        let same = expected
            .iter()
            .filter(|(s, d)| outputs.get(s).is_some_and(|o| o.as_slice() == **d))
            .count();
        println!(
            "{topic}: {same} of {} recorded messages reproduced bit for bit ({} received)",
            expected.len(),
            outputs.len()
        );
        if same != expected.len() {
            bail!(
                "{} of {} messages on {topic} differ from the recording",
                expected.len() - same,
                expected.len()
            );
        }
    } else {
        println!("replayed {steps} steps, {} topics", ports.len());
    }
    Ok(())
}
