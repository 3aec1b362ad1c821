//! `echelon replay RUN.mcap`: republishes recorded messages into a stack, in
//! their recorded order and in lockstep, so a node can be re-run on a
//! recording — and, with `--compare`, checks that it produces the recorded
//! outputs bit for bit.
//!
//! Per step (one stamp), the selected topics' messages are published, the
//! step's `sim/clock` tick last (every stage is triggered by the tick or by
//! what follows from it); with `--wait-for TOPIC` the replay then waits until
//! the node has published its output of that stamp (when the recording holds
//! one) before the next step.
//!
//! A run's segments (a restarted recorder's `run.1.mcap`, …) are replayed as
//! one. What the recording lacks is not blamed on the node: from the first
//! input the recording is missing — a gap between segments, or messages the
//! recorder lost on a replayed topic (a jump in its sequence numbers) — a node
//! that carries state no longer sees what it saw, so the outputs from there on
//! are counted apart (reproduced or not), and only a difference before it
//! fails the comparison. A damaged recording is replayed up to the damage,
//! and the replay then fails, saying where.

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
    /// The publisher's sequence number (its low 32 bits, as MCAP keeps it).
    sequence: u32,
    data: Vec<u8>,
}

/// A run's raw messages, in order, and how its reading ended.
struct RecordedRun {
    messages: Vec<Recorded>,
    /// Stretches no segment holds.
    gaps: Vec<recorder::Gap>,
    /// Where a segment is damaged, if one is.
    damage: Option<String>,
}

fn read_raw(path: &Path) -> Result<RecordedRun> {
    let mut out = Vec::new();
    let run = recorder::read_run(path, |channels, record| {
        if let mcap::records::Record::Message { header, data } = record
            && let Some(channel) = channels
                .get(header.channel_id)
                .filter(|c| c.raw && !c.schema.is_empty())
        {
            out.push(Recorded {
                topic: channel.topic.clone(),
                type_name: channel.schema.clone(),
                stamp_ns: header.publish_time,
                sequence: header.sequence,
                data: data.into_owned(),
            });
        }
        Ok::<_, std::convert::Infallible>(())
    })?;
    for segment in &run.segments {
        if let Some(stop) = segment.end.stop.as_ref().filter(|s| s.cut_short) {
            tracing::warn!(
                "{} was cut short ({stop}): its messages up to the cut are replayed",
                segment.name
            );
        }
    }
    for gap in &run.gaps {
        tracing::warn!(
            "the recording has a gap from {:.3} s to {:.3} s (a restarted recorder): nothing in it is replayed",
            gap.from_ns as f64 * 1e-9,
            gap.to_ns as f64 * 1e-9
        );
    }
    Ok(RecordedRun {
        messages: out,
        gaps: run.gaps.clone(),
        damage: run
            .damage()
            .map(|(segment, stop)| format!("{}: {stop}", segment.name)),
    })
}

/// The first stamp from which the recording lacks an input of the replayed
/// topics (`inputs`), and why: the start of a gap, or the last message of a
/// topic before a jump in its sequence numbers (the recorder lost some).
fn first_missing_input(run: &RecordedRun, inputs: &dyn Fn(&str) -> bool) -> Option<(u64, String)> {
    let mut last: BTreeMap<&str, (u64, u32)> = BTreeMap::new();
    // A gap, on the stamps of the inputs recorded on both sides of it (the
    // log times where none is: an input missing from a whole segment).
    let mut first: Option<(u64, String)> = run.gaps.first().map(|gap| {
        let (from, to) = gap
            .stamps
            .iter()
            .filter(|(topic, _)| inputs(topic))
            .map(|(_, &stamps)| stamps)
            .min()
            .unwrap_or((gap.from_ns, gap.to_ns));
        (
            from,
            format!(
                "no recording from {:.3} s to {:.3} s",
                from as f64 * 1e-9,
                to as f64 * 1e-9
            ),
        )
    });
    for r in run.messages.iter().filter(|r| inputs(&r.topic)) {
        // A jump forward (a restarted publisher starts again from 0).
        let jump = last
            .get(r.topic.as_str())
            .map(|&(stamp, seq)| (stamp, r.sequence.wrapping_sub(seq)))
            .filter(|&(_, jump)| jump > 1 && jump < u32::MAX / 2);
        if let Some((stamp, jump)) = jump
            && first.as_ref().is_none_or(|(f, _)| stamp < *f)
        {
            first = Some((
                stamp,
                format!(
                    "{}: {} message(s) after {:.3} s are not in the recording",
                    r.topic,
                    jump - 1,
                    stamp as f64 * 1e-9
                ),
            ));
        }
        last.insert(r.topic.as_str(), (r.stamp_ns, r.sequence));
    }
    first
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
    let run = read_raw(&args.run)?;
    let recorded = &run.messages;
    if recorded.is_empty() && run.damage.is_none() {
        bail!(
            "{} has no raw (echelon-raw) channels to replay",
            args.run.display()
        );
    }
    let selected = |topic: &str| args.topics.is_empty() || args.topics.iter().any(|t| t == topic);
    // The node's inputs: what is replayed, but for its own outputs.
    let is_output = |topic: &str| {
        args.wait_for.as_deref() == Some(topic) || args.compare.as_deref() == Some(topic)
    };
    let missing_from = first_missing_input(&run, &|topic| selected(topic) && !is_output(topic));
    if let Some((stamp, why)) = &missing_from {
        tracing::warn!(
            "the recording lacks inputs from {:.3} s on ({why}): outputs from there are counted apart",
            *stamp as f64 * 1e-9
        );
    }
    let after_missing = |stamp: u64| missing_from.as_ref().is_some_and(|(from, _)| stamp > *from);
    let waited_for: std::collections::BTreeSet<u64> = recorded
        .iter()
        .filter(|r| args.wait_for.as_deref() == Some(r.topic.as_str()))
        .map(|r| r.stamp_ns)
        .collect();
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
    for r in recorded {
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
        // Only for an output the recorded node gave too.
        if let (Some(sink), true, true) = (&wait_sink, ticked, waited_for.contains(&stamp)) {
            let started = Instant::now();
            loop {
                sink.drain(&mut produced)?;
                if produced.contains_key(&stamp) {
                    break;
                }
                if started.elapsed() >= deadline {
                    if after_missing(stamp) {
                        // Counted apart below, with what the recording lacks.
                        break;
                    }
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
        let tally = Tally::of(&expected, outputs, &after_missing);
        println!(
            "{topic}: {} of {} recorded messages reproduced bit for bit ({} received)",
            tally.same + tally.after_same,
            expected.len(),
            outputs.len()
        );
        if let Some((stamp, why)) = &missing_from {
            println!(
                "{topic}: {} message(s) after {:.3} s, where the recording lacks inputs ({why}), not counted: {} reproduced, {} not",
                tally.after_same + tally.after_other,
                *stamp as f64 * 1e-9,
                tally.after_same,
                tally.after_other
            );
        }
        if tally.differ > 0 {
            bail!(
                "{} of {} messages on {topic} with every input recorded differ from the recording",
                tally.differ,
                tally.same + tally.differ
            );
        }
    } else {
        println!("replayed {steps} steps, {} topics", ports.len());
    }
    if let Some(damage) = &run.damage {
        bail!(
            "the recording is damaged ({damage}): only the {steps} steps before the damage were replayed"
        );
    }
    Ok(())
}

/// The recorded outputs of a comparison by what became of them.
#[derive(Debug, Default, PartialEq, Eq)]
struct Tally {
    /// Every input recorded: reproduced, or different (or not produced).
    same: usize,
    differ: usize,
    /// After the first input the recording lacks.
    after_same: usize,
    after_other: usize,
}

impl Tally {
    fn of(
        expected: &BTreeMap<u64, &[u8]>,
        outputs: &BTreeMap<u64, Vec<u8>>,
        after_missing: &dyn Fn(u64) -> bool,
    ) -> Tally {
        let mut t = Tally::default();
        for (stamp, data) in expected {
            let same = outputs.get(stamp).is_some_and(|o| o.as_slice() == *data);
            match (after_missing(*stamp), same) {
                (false, true) => t.same += 1,
                (false, false) => t.differ += 1,
                (true, true) => t.after_same += 1,
                (true, false) => t.after_other += 1,
            }
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(topic: &str, stamp_ns: u64, sequence: u32) -> Recorded {
        Recorded {
            topic: topic.to_owned(),
            type_name: String::new(),
            stamp_ns,
            sequence,
            data: Vec::new(),
        }
    }

    /// A jump in an input's sequence numbers, or a gap, is where the
    /// recording starts to lack inputs; an output's own jump is not.
    #[test]
    fn the_first_missing_input_is_a_sequence_jump_or_a_gap() {
        let mut run = RecordedRun {
            messages: vec![
                message("f1/base", 10, 0),
                message("f1/base", 20, 1),
                message("f1/leader_estimate", 20, 4),
                message("f1/base", 30, 2),
                message("f1/leader_estimate", 40, 9),
                message("f1/base", 50, 5),
            ],
            gaps: Vec::new(),
            damage: None,
        };
        let inputs = |t: &str| t == "f1/base";
        let (from, why) = first_missing_input(&run, &inputs).unwrap();
        assert_eq!(from, 30, "{why}");
        assert!(why.contains("f1/base: 2 message(s)"), "{why}");
        // Logged from 26 to 29; f1/base's stamps say 25 to 28.
        run.gaps.push(recorder::Gap {
            after_segment: 0,
            from_ns: 26,
            to_ns: 29,
            stamps: BTreeMap::from([
                ("f1/base".to_owned(), (25, 28)),
                ("f1/leader_estimate".to_owned(), (22, 28)),
            ]),
        });
        assert_eq!(first_missing_input(&run, &inputs).unwrap().0, 25);
        run.messages.truncate(4);
        run.gaps.clear();
        assert_eq!(first_missing_input(&run, &inputs), None);
    }

    /// Outputs after the first missing input are counted apart, whether
    /// reproduced or not; only a difference before it counts against the node.
    #[test]
    fn outputs_after_a_missing_input_are_counted_apart() {
        let expected: BTreeMap<u64, &[u8]> =
            BTreeMap::from([(1, &b"a"[..]), (2, b"b"), (3, b"c"), (4, b"d")]);
        let outputs = BTreeMap::from([(1, b"a".to_vec()), (3, b"c".to_vec()), (4, b"x".to_vec())]);
        let tally = Tally::of(&expected, &outputs, &|s| s > 2);
        assert_eq!(
            tally,
            Tally {
                same: 1,
                differ: 1,
                after_same: 1,
                after_other: 1
            }
        );
        let tally = Tally::of(&expected, &outputs, &|s| s > 1);
        assert_eq!((tally.same, tally.differ), (1, 0));
    }
}
