//! The IPC glue of the recorder: one subscriber per topic, the lockstep ordering
//! and flow control, and finishing the file on the way out.
//!
//! Lockstep: nothing wakes the recorder; it polls every
//! `lockstep_poll_interval_ms` of wall time. Once tick k + L has arrived on
//! `sim/clock` (L = `commit_lag_ticks`), every queue is drained and tick k is
//! written (see `sequencer`), then `recorder/progress` carries the newest tick
//! written. Polling rather than waking once a tick (or once a message, some 25 a
//! tick in Table 5.1) keeps the recorder off the stack's critical path: the
//! simulator notifies no one more when it publishes a tick, and the recorder
//! handles several ticks per wake. The output depends on stamps only, never on
//! when the polls fall. The simulator holds its next step while the recorder is
//! more than its window behind, so no subscriber queue overflows and nothing is
//! lost. Real time:
//! every message is written as soon as it is drained, logged at the monotonic now,
//! and the file is flushed every `flush_interval_ms` even when the stack is quiet.
//!
//! On SIGINT/SIGTERM (or any error): drain every queue, write everything, finish
//! the file (summary and index), sync it.
//!
//! A restart never overwrites: the recorder creates its file new
//! (`create_new`), and when the path exists an earlier recorder of the same
//! run wrote it and was killed; this one records the run's next segment
//! beside it (`run.1.mcap`, `run.2.mcap`, …, see [`crate::segment_path`]).
//! `echelon report` and `replay` read a run's segments as one recording and
//! name the stretch between two segments as a gap. In lockstep the restarted
//! recorder leaves out the step it joined in (partly published before it
//! subscribed), so each segment holds whole steps only; the launcher clears a
//! path's segments when a new launch starts.

use std::cell::RefCell;
use std::fmt::Debug;
use std::time::Duration;

use interfaces::msg::Tick;
use interfaces::runtime::{
    Flow, LoopError, LoopExit, LoopSpec, Mode, PolledSubscription, Publication, Runtime,
    RuntimeError, Subscription, Wake,
};
use interfaces::topic::{TopicName, names};

use crate::{
    FileSink, ParamsError, RecordError, Recordable, RecordedTopic, RecorderParams, Recording,
    RecordingSetup, Sequencer, Staging, TfSource, TopicList, TopicQueue,
};

type Sink = FileSink;

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("recording: {0}")]
    Record(#[from] RecordError),
    #[error("nothing to record: the topic list is empty")]
    NoTopics,
    #[error("lockstep recording needs sim/clock in the topic list: its ticks order the file")]
    NoClock,
}

/// One subscribed topic: its subscriber and the messages waiting to be written.
/// The queue sits in a `RefCell` because the event loop borrows the subscriber's
/// listener for as long as it runs, while the loop body fills and empties queues.
struct Port<T: Recordable + Debug> {
    input: Input<T>,
    queue: RefCell<TopicQueue<T>>,
    is_clock: bool,
}

/// How a port hears of new messages: woken by each (real time), or not at all
/// (lockstep: drained at each poll).
enum Input<T: Recordable + Debug> {
    Woken(Box<Subscription<T>>),
    Polled(PolledSubscription<T>),
}

impl<T: Recordable + Debug> Input<T> {
    fn receiver(&self) -> &PolledSubscription<T> {
        match self {
            Input::Woken(s) => s,
            Input::Polled(p) => p,
        }
    }
}

/// A [`Port`] of any message type.
trait AnyPort {
    fn topic(&self) -> &str;
    fn add_input<'a>(&'a self, spec: LoopSpec<'a>) -> LoopSpec<'a>;
    /// Moves every arrived message into the queue; ticks also go to `sequencer`.
    fn drain(&self, sequencer: &mut Sequencer) -> Result<usize, RuntimeError>;
    fn is_clock(&self) -> bool;
    fn is_woken(&self) -> bool;
    fn front_stamp(&self) -> Option<u64>;
    fn write_front(&self, rec: &mut Recording<Sink>, log_time_ns: u64) -> Result<(), RecordError>;
    fn declare(&self, rec: &mut Recording<Sink>) -> Result<(), RecordError>;
    fn discard_front(&self);
    fn counts(&self) -> (u64, u64);
}

impl<T: Recordable + Debug> AnyPort for Port<T> {
    fn topic(&self) -> &str {
        self.input.receiver().topic()
    }

    fn add_input<'a>(&'a self, spec: LoopSpec<'a>) -> LoopSpec<'a> {
        match &self.input {
            Input::Woken(s) => spec.input(s.listener()),
            Input::Polled(_) => spec,
        }
    }

    fn drain(&self, sequencer: &mut Sequencer) -> Result<usize, RuntimeError> {
        let mut queue = self.queue.borrow_mut();
        self.input.receiver().for_each(|msg| {
            if self.is_clock
                && let Some(tick) = msg.as_tick()
            {
                sequencer.on_tick(tick);
            }
            queue.push(msg);
        })
    }

    fn is_clock(&self) -> bool {
        self.is_clock
    }

    fn is_woken(&self) -> bool {
        matches!(self.input, Input::Woken(_))
    }

    fn front_stamp(&self) -> Option<u64> {
        Staging::<Sink>::front_stamp(&*self.queue.borrow())
    }

    fn write_front(&self, rec: &mut Recording<Sink>, log_time_ns: u64) -> Result<(), RecordError> {
        self.queue.borrow_mut().write_front(rec, log_time_ns)
    }

    fn declare(&self, rec: &mut Recording<Sink>) -> Result<(), RecordError> {
        Staging::<Sink>::declare(&*self.queue.borrow(), rec)
    }

    fn discard_front(&self) {
        Staging::<Sink>::discard_front(&mut *self.queue.borrow_mut())
    }

    fn counts(&self) -> (u64, u64) {
        let q = self.queue.borrow();
        (q.received(), q.lost())
    }
}

/// A shared reference to a port as the sequencer's [`Staging`].
struct Staged<'a>(&'a dyn AnyPort);

impl Staging<Sink> for Staged<'_> {
    fn topic(&self) -> &str {
        self.0.topic()
    }
    fn front_stamp(&self) -> Option<u64> {
        self.0.front_stamp()
    }
    fn write_front(
        &mut self,
        rec: &mut Recording<Sink>,
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        self.0.write_front(rec, log_time_ns)
    }
    fn declare(&self, rec: &mut Recording<Sink>) -> Result<(), RecordError> {
        self.0.declare(rec)
    }
    fn discard_front(&mut self) {
        self.0.discard_front()
    }
}

fn open<T: Recordable + Debug>(
    rt: &Runtime,
    topic: &TopicName<T>,
    params: &RecorderParams,
) -> Result<Box<dyn AnyPort>, RuntimeError> {
    let is_clock = topic.as_str() == names::CLOCK.name().as_str();
    let input = if rt.mode() != Mode::Lockstep {
        Input::Woken(Box::new(
            rt.subscribe_buffered(topic, params.subscriber_buffer)?,
        ))
    } else {
        Input::Polled(rt.subscribe_polled(topic, params.subscriber_buffer)?)
    };
    Ok(Box::new(Port {
        input,
        queue: RefCell::new(TopicQueue::new(topic.as_str(), params.staging_capacity)),
        is_clock,
    }))
}

fn open_topic(
    rt: &Runtime,
    topic: &RecordedTopic,
    params: &RecorderParams,
) -> Result<Box<dyn AnyPort>, RuntimeError> {
    use RecordedTopic as T;
    match topic {
        T::Scan(r) => open(rt, &names::SCAN.of(r), params),
        T::LeaderDetection(r) => open(rt, &names::LEADER_DETECTION.of(r), params),
        T::Base(r) => open(rt, &names::BASE.of(r), params),
        T::Cmd(r) => open(rt, &names::CMD.of(r), params),
        T::Pose(r) => open(rt, &names::POSE.of(r), params),
        T::LeaderEstimate(r) => open(rt, &names::LEADER_ESTIMATE.of(r), params),
        T::LeaderTrack(r) => open(rt, &names::LEADER_TRACK.of(r), params),
        T::Reference(r) => open(rt, &names::REFERENCE.of(r), params),
        T::ControlStatus(r) => open(rt, &names::CONTROL_STATUS.of(r), params),
        T::Clock => open(rt, &names::CLOCK.name(), params),
        T::Truth => open(rt, &names::TRUTH.name(), params),
        T::FleetReference => open(rt, &names::FLEET_REFERENCE.name(), params),
    }
}

/// Records `topics` into `params.path` until SIGINT/SIGTERM, then finishes the
/// file.
///
/// Subscribes every topic of `topics` (queues of `subscriber_buffer`); publishes
/// `recorder/progress` (a copy of the newest tick written). Reports ready once
/// the file exists and every port is open, so a simulator started `after` the
/// recorder loses nothing. `setup.robots` must be in manifest order (robot i of
/// `sim/truth` is `setup.robots[i]`).
pub fn run(
    rt: &Runtime,
    params: &RecorderParams,
    setup: RecordingSetup,
    topics: &TopicList,
) -> Result<LoopExit, RecorderError> {
    params.validate()?;
    let named = topics.by_name();
    if named.is_empty() {
        return Err(RecorderError::NoTopics);
    }
    let lockstep = rt.mode() == Mode::Lockstep;
    if lockstep && !topics.contains(&RecordedTopic::Clock) {
        return Err(RecorderError::NoClock);
    }
    let tf_source = if topics.contains(&RecordedTopic::Truth) {
        TfSource::GroundTruth
    } else {
        TfSource::Localisation
    };
    let (mut rec, segment, path) =
        Recording::create_segment(&params.path, &setup, &params.recording_options(tf_source))?;
    if segment > 0 {
        tracing::warn!(
            "{} exists: an earlier recorder of this run was stopped; recording its segment {segment} to {}",
            params.path.display(),
            path.display()
        );
    }
    let mut writeback = Writeback::open(&path);
    // The clock last: a tick heard was then published after every other port
    // was open, so the steps after it are heard whole (see `Sequencer::joining`).
    let mut ports: Vec<Box<dyn AnyPort>> = Vec::with_capacity(named.len());
    let clock_at = named
        .iter()
        .position(|(_, topic)| **topic == RecordedTopic::Clock);
    for (i, (_, topic)) in named.iter().enumerate() {
        if Some(i) != clock_at {
            ports.push(open_topic(rt, topic, params)?);
        }
    }
    if let Some(i) = clock_at {
        ports.insert(i, open_topic(rt, named[i].1, params)?);
    }
    for port in &ports {
        port.declare(&mut rec)?;
    }
    let mut progress = rt.publish(&names::RECORDER_PROGRESS.name())?;
    let mut sequencer = if lockstep && segment > 0 {
        Sequencer::joining(params.commit_lag_ticks)
    } else {
        Sequencer::new(params.commit_lag_ticks)
    };
    rt.ready();
    // Idle priority from here on, not during start-up: the launcher (and a
    // lockstep simulator) waits for the recorder to be ready, and at
    // SCHED_IDLE on a busy machine a (re)started recorder got no CPU for
    // over 10 s and missed its ready timeout.
    if params.idle_priority
        && let Err(e) = interfaces::runtime::realtime::run_at_idle_priority()
    {
        tracing::warn!("recording at normal priority (SCHED_IDLE refused: {e})");
    }
    tracing::info!(
        "recording {} topics to {} ({})",
        ports.len(),
        path.display(),
        if lockstep { "lockstep" } else { "real time" }
    );

    // Allocated once: the sequencer's view of the ports.
    let mut staged: Vec<Staged<'_>> = ports.iter().map(|p| Staged(p.as_ref())).collect();
    // The ports the loop waits on, by input index: in lockstep the clock alone
    // (every other queue is drained when a tick is committed), in real time all.
    let woken: Vec<&dyn AnyPort> = ports
        .iter()
        .map(|p| p.as_ref())
        .filter(|p| p.is_woken())
        .collect();
    let mut spec = LoopSpec::new();
    for port in &woken {
        spec = port.add_input(spec);
    }
    spec = spec.interval(Duration::from_millis(if lockstep {
        params.lockstep_poll_interval_ms
    } else {
        params.flush_interval_ms
    }));
    let looped = rt.run_loop(spec, |wake| {
        let written = match wake {
            Wake::Interval if lockstep => {
                // The clock first: every message of the ticks drained now was
                // published before them, so it is on its queue when those are
                // drained next. A tick that arrives after this line waits for
                // the next poll: committing it now could leave its own
                // messages behind, and the file would depend on scheduling.
                for port in ports.iter().filter(|p| p.is_clock()) {
                    port.drain(&mut sequencer)?;
                }
                if !sequencer.ready() {
                    return Ok(Flow::Continue);
                }
                for port in ports.iter().filter(|p| !p.is_clock()) {
                    port.drain(&mut sequencer)?;
                }
                sequencer.commit_ready(&mut staged, &mut rec)?
            }
            Wake::Input(i) => {
                if let Some(port) = woken.get(i) {
                    port.drain(&mut sequencer)?;
                }
                sequencer.write_now(&mut staged, &mut rec, rt.now_ns())?
            }
            Wake::Interval => {
                rec.flush_if_due(rt.now_ns())?;
                writeback.start_if_due(rt.now_ns());
                None
            }
            Wake::DeadlineMissed(_) => None,
        };
        if let Some(tick) = written {
            rt.clock().observe(tick.header.stamp_ns);
            publish_progress(&mut progress, &tick)?;
            if lockstep {
                writeback.start_if_due(tick.header.stamp_ns);
            }
        }
        Ok::<_, RecorderError>(Flow::Continue)
    });

    // The last action, whatever ended the loop, at normal priority where the
    // process may: at idle priority on a busy machine finishing the file took
    // longer than the launcher's grace period, and the file was left unfinished.
    if params.idle_priority
        && let Err(e) = interfaces::runtime::realtime::leave_idle_priority()
    {
        tracing::debug!("finishing the recording at idle priority: {e}");
    }
    writeback.stop();
    let finished = finish(
        rt,
        &ports,
        &mut staged,
        &mut sequencer,
        rec,
        lockstep,
        &mut progress,
    );
    let exit = match looped {
        Ok(exit) => exit,
        Err(LoopError::Runtime(e)) => {
            if let Err(f) = finished {
                tracing::error!("could not finish the recording: {f}");
            }
            return Err(RecorderError::Runtime(e));
        }
        Err(LoopError::Node(e)) => {
            if let Err(f) = finished {
                tracing::error!("could not finish the recording: {f}");
            }
            return Err(e);
        }
    };
    finished?;
    Ok(exit)
}

/// Syncs what has been written so far to the disk about once a second of
/// stack time, on a thread of its own so the recorder's loop never waits for
/// the disk: a power cut loses little more than a crash (docs/architecture.md §8: the last
/// second), and the final sync has a second's worth left to do. Starting the
/// kernel's writeback (`sync_file_range`) was not enough: on a virtual disk
/// the final `fsync` still flushed the whole run (0.17 s for 170 MB here).
struct Writeback {
    /// Wakes the syncer; `None` once it has failed (the final sync remains).
    request: Option<std::sync::mpsc::SyncSender<()>>,
    syncer: Option<std::thread::JoinHandle<()>>,
    next_ns: u64,
}

impl Writeback {
    const INTERVAL_NS: u64 = 1_000_000_000;

    fn open(path: &std::path::Path) -> Self {
        let file = match std::fs::OpenOptions::new().write(true).open(path) {
            Ok(file) => file,
            Err(e) => {
                tracing::warn!("{}: no periodic sync ({e})", path.display());
                return Writeback::disabled();
            }
        };
        // One request waiting at most: a sync that is due while one runs
        // merges with the next.
        let (request, requests) = std::sync::mpsc::sync_channel::<()>(1);
        let syncer = std::thread::Builder::new()
            .name("recorder-sync".to_owned())
            .spawn(move || {
                while requests.recv().is_ok() {
                    if let Err(e) = file.sync_data() {
                        tracing::warn!("periodic sync failed ({e}); the file is synced at the end");
                        return;
                    }
                }
            });
        match syncer {
            Ok(handle) => Writeback {
                request: Some(request),
                syncer: Some(handle),
                next_ns: 0,
            },
            Err(e) => {
                tracing::warn!("no periodic sync (thread: {e})");
                Writeback::disabled()
            }
        }
    }

    /// No periodic sync (the final sync still happens).
    fn disabled() -> Self {
        Writeback {
            request: None,
            syncer: None,
            next_ns: u64::MAX,
        }
    }

    fn start_if_due(&mut self, now_ns: u64) {
        if now_ns < self.next_ns {
            return;
        }
        self.next_ns = now_ns.saturating_add(Self::INTERVAL_NS);
        if let Some(request) = &self.request
            && let Err(std::sync::mpsc::TrySendError::Disconnected(())) = request.try_send(())
        {
            self.request = None;
        }
    }

    /// Stops the syncer once its last sync is done.
    fn stop(&mut self) {
        self.request = None;
        if let Some(syncer) = self.syncer.take() {
            let _ = syncer.join();
        }
    }
}

impl Drop for Writeback {
    fn drop(&mut self) {
        self.stop();
    }
}

fn publish_progress(progress: &mut Publication<Tick>, tick: &Tick) -> Result<(), RuntimeError> {
    progress.publish(tick).map(|_| ())
}

/// Drains every port, writes everything still queued, finishes and syncs the file.
fn finish(
    rt: &Runtime,
    ports: &[Box<dyn AnyPort>],
    staged: &mut [Staged<'_>],
    sequencer: &mut Sequencer,
    mut rec: Recording<Sink>,
    lockstep: bool,
    progress: &mut Publication<Tick>,
) -> Result<(), RecorderError> {
    for port in ports {
        port.drain(sequencer)?;
    }
    let last = if lockstep {
        sequencer.commit_all(staged, &mut rec)?
    } else {
        sequencer.write_now(staged, &mut rec, rt.now_ns())?
    };
    if let Some(tick) = last {
        // Best effort: the simulator has usually stopped by now.
        let _ = publish_progress(progress, &tick);
    }
    let (received, lost) = ports
        .iter()
        .map(|p| p.counts())
        .fold((0, 0), |(r, l), (pr, pl)| (r + pr, l + pl));
    let stats = rec.finish_file()?;
    let joined = match sequencer.discarded() {
        0 => String::new(),
        n => format!(", {n} of the step it joined in left out"),
    };
    tracing::info!(
        "recorded {received} messages ({lost} lost, {} late{joined}) as {} MCAP messages in {} chunks, {:.3} s of log time",
        sequencer.late(),
        stats.messages,
        stats.chunks,
        stats.end_ns.saturating_sub(stats.start_ns) as f64 * 1e-9
    );
    Ok(())
}
