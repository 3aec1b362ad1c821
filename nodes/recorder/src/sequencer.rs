//! Putting the messages of a lockstep run in one order, whatever order they
//! arrived in.
//!
//! Each topic's messages wait in a [`TopicQueue`] (one publisher per topic, so a
//! queue is in publication order). The [`Sequencer`] follows the ticks of
//! `sim/clock` and *commits* tick k — writes every queued message stamped ≤ t_k,
//! by stamp, then by topic name — once tick k + L has arrived (L =
//! `commit_lag_ticks`). Why L ticks and not "when tick k arrives": the stages
//! publish their tick-k outputs *after* tick k (estimate, track, reference,
//! command, control status), and a controller may publish its status just after
//! the command the simulator was waiting for. Tick k + 2 is published only after
//! every controlled robot's command k + 1, which each controller sends after
//! everything it published for tick k, and after its upstream stages' tick-k + 1
//! outputs, which follow their tick-k ones. So with L = 2 every message of tick k
//! of every stage on a command path is queued when tick k is committed, and the
//! file does not depend on scheduling. (A stage on no command path, e.g. an
//! estimator of an uncontrolled robot, has no such bound: if it is more than L
//! ticks late its message is written late, with a `/log` warning.)
//!
//! In real time there is nothing to wait for: every message is written as it is
//! drained, logged at the monotonic "now".
//!
//! A restarted recorder joins a lockstep run mid-step: the messages of the
//! step it joined in were partly published before it subscribed. With
//! [`Sequencer::joining`] the first tick it hears, and everything stamped up to
//! it, is left out, so that its segment holds whole steps only. That first
//! tick was published after every port was open (the node opens the clock
//! last), so every message of the steps after it was heard.
//!
//! # Why this is not an [`InputSync`](interfaces::runtime::InputSync)
//!
//! A stage's step is a function of one trigger and, per input, the newest
//! sample at or before it: the runtime's synchroniser meets that, waiting
//! for an input of the trigger's stamp if it has not come. The recorder's
//! job is another one, and none of those pieces fits it:
//! - it keeps *every* message of every topic, not the newest per trigger:
//!   nothing is sampled, held as "current" or given way;
//! - its order is one merge over all topics (by stamp, then by topic name),
//!   where a stage's is per input, in the order declared;
//! - it never waits for an input: it is off the critical path (polled at
//!   idle priority, never notified), and it is the simulator that waits for
//!   it (`recorder/progress`), not it for anyone. Waiting by stamp per
//!   topic would put it back on every step's path, and would not be enough
//!   anyway: the outputs of tick k (estimate, track, reference, command,
//!   status) are published after tick k, so no message of the trigger's own
//!   stamp tells it that they are all there. The lag of L ticks does: tick
//!   k + 2 is causally after every output of tick k on a command path;
//! - in real time it aligns nothing: every message is written as drained.
//!
//! What it shares with the synchroniser is the read order that makes a
//! lockstep file independent of scheduling (the runtime's module doc, "Read
//! order, and the delivery lag"): the clock is drained first, and every
//! other topic after it, so every message published before a tick taken is
//! on its queue when that tick is committed.

use std::collections::VecDeque;
use std::io::{Seek, Write};

use interfaces::msg::Tick;

use crate::{LogLevel, RecordError, Recordable, Recording};

/// A message waiting to be written, with what its arrival said about its publisher.
#[derive(Debug, Clone, Copy)]
struct Staged<T> {
    msg: T,
    /// Messages the publisher sent before this one that never arrived.
    lost_before: u64,
    /// The sequence number went backwards: the publisher restarted.
    restarted: bool,
}

/// The messages of one topic waiting for their tick to be committed.
///
/// Each waits in a box of its own, recycled once written: a message is copied
/// once, out of shared memory into its box, and never moved again (a 32 KB
/// leader track copied into a queue slot and back out cost two more copies).
#[derive(Debug)]
pub struct TopicQueue<T> {
    topic: String,
    items: VecDeque<Box<Staged<T>>>,
    /// Boxes written and free for the next messages.
    spare: Vec<Box<Staged<T>>>,
    initial_capacity: usize,
    last_seq: Option<u64>,
    grew: bool,
    received: u64,
    lost: u64,
}

impl<T: Recordable> TopicQueue<T> {
    /// A queue with room for `capacity` messages before it has to grow.
    pub fn new(topic: impl Into<String>, capacity: usize) -> Self {
        TopicQueue {
            topic: topic.into(),
            items: VecDeque::with_capacity(capacity.max(1)),
            spare: Vec::with_capacity(capacity.max(1)),
            initial_capacity: capacity.max(1),
            last_seq: None,
            grew: false,
            received: 0,
            lost: 0,
        }
    }

    /// Queues a copy of `msg`, noting a gap in its publisher's sequence numbers.
    pub fn push(&mut self, msg: &T) {
        let seq = msg.header().seq;
        let (lost_before, restarted) = match self.last_seq {
            Some(last) if seq > last => (seq - last - 1, false),
            Some(_) => (0, true),
            None => (0, false),
        };
        self.last_seq = Some(seq);
        self.received += 1;
        self.lost += lost_before;
        if self.items.len() == self.items.capacity() && !self.grew {
            // Never drop a message; growing means the producer ran further ahead
            // than the queue was sized for (see `RecorderParams::staging_capacity`).
            self.grew = true;
            tracing::warn!(
                "{}: more than {} messages waiting, growing the queue",
                self.topic,
                self.initial_capacity
            );
        }
        let staged = match self.spare.pop() {
            Some(mut slot) => {
                slot.msg = *msg;
                slot.lost_before = lost_before;
                slot.restarted = restarted;
                slot
            }
            None => Box::new(Staged {
                msg: *msg,
                lost_before,
                restarted,
            }),
        };
        self.items.push_back(staged);
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Messages received so far.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// Messages lost so far (gaps in the publisher's sequence numbers).
    pub fn lost(&self) -> u64 {
        self.lost
    }
}

/// A queue of one topic, whatever its message type: what the sequencer merges.
pub trait Staging<W: Write + Seek> {
    fn topic(&self) -> &str;
    /// The stamp of the oldest waiting message.
    fn front_stamp(&self) -> Option<u64>;
    /// Records the oldest waiting message at `log_time_ns` (and a `/log` warning
    /// before it if messages were lost or the publisher restarted).
    fn write_front(&mut self, rec: &mut Recording<W>, log_time_ns: u64) -> Result<(), RecordError>;
    /// Registers the topic's raw channel.
    fn declare(&self, rec: &mut Recording<W>) -> Result<(), RecordError>;
    /// Drops the oldest waiting message unwritten.
    fn discard_front(&mut self);
}

impl<T: Recordable, W: Write + Seek> Staging<W> for TopicQueue<T> {
    fn topic(&self) -> &str {
        &self.topic
    }

    fn front_stamp(&self) -> Option<u64> {
        self.items.front().map(|s| s.msg.header().stamp_ns)
    }

    fn write_front(&mut self, rec: &mut Recording<W>, log_time_ns: u64) -> Result<(), RecordError> {
        let Some(staged) = self.items.pop_front() else {
            return Ok(());
        };
        let written = self.write_staged(&staged, rec, log_time_ns);
        self.spare.push(staged);
        written
    }

    fn declare(&self, rec: &mut Recording<W>) -> Result<(), RecordError> {
        rec.declare::<T>(&self.topic)
    }

    fn discard_front(&mut self) {
        if let Some(staged) = self.items.pop_front() {
            self.spare.push(staged);
        }
    }
}

impl<T: Recordable> TopicQueue<T> {
    fn write_staged<W: Write + Seek>(
        &self,
        staged: &Staged<T>,
        rec: &mut Recording<W>,
        log_time_ns: u64,
    ) -> Result<(), RecordError> {
        if staged.lost_before > 0 {
            let text = format!(
                "{}: {} message(s) lost before seq {}",
                self.topic,
                staged.lost_before,
                staged.msg.header().seq
            );
            rec.log(log_time_ns, LogLevel::Warning, "recorder", &text)?;
        }
        if staged.restarted {
            let text = format!(
                "{}: sequence restarted at {} (publisher restarted?)",
                self.topic,
                staged.msg.header().seq
            );
            rec.log(log_time_ns, LogLevel::Warning, "recorder", &text)?;
        }
        rec.record(&self.topic, &staged.msg, log_time_ns)
    }
}

/// A boxed queue, so that queues of different message types share one slice.
impl<W: Write + Seek, S: Staging<W> + ?Sized> Staging<W> for Box<S> {
    fn topic(&self) -> &str {
        (**self).topic()
    }
    fn front_stamp(&self) -> Option<u64> {
        (**self).front_stamp()
    }
    fn write_front(&mut self, rec: &mut Recording<W>, log_time_ns: u64) -> Result<(), RecordError> {
        (**self).write_front(rec, log_time_ns)
    }
    fn declare(&self, rec: &mut Recording<W>) -> Result<(), RecordError> {
        (**self).declare(rec)
    }
    fn discard_front(&mut self) {
        (**self).discard_front()
    }
}

/// When a message is logged.
#[derive(Debug, Clone, Copy)]
enum LogTime {
    /// At its stamp (lockstep: stack time).
    Stamp,
    /// At this time (real time: now).
    At(u64),
}

/// Commits the ticks of a lockstep run in a fixed order (see the module docs).
#[derive(Debug)]
pub struct Sequencer {
    lag: usize,
    pending: VecDeque<Tick>,
    committed_ns: Option<u64>,
    late: u64,
    joining: Joining,
    discarded: u64,
}

/// Whether the steps up to the first tick heard are left out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Joining {
    /// From the start of the run: every step is whole.
    No,
    /// Mid-run, no tick heard yet.
    WaitingForTick,
    /// Mid-run: messages stamped up to this are left out.
    Through(u64),
}

impl Sequencer {
    /// Commits tick k once tick k + `lag_ticks` has arrived (`lag_ticks` ≥ 1).
    pub fn new(lag_ticks: usize) -> Self {
        Sequencer {
            lag: lag_ticks.max(1),
            pending: VecDeque::with_capacity(64),
            committed_ns: None,
            late: 0,
            joining: Joining::No,
            discarded: 0,
        }
    }

    /// [`Sequencer::new`] for a recorder that joins a run mid-way (a
    /// restart): the first tick it hears and everything stamped up to it are
    /// left out (see the module docs).
    pub fn joining(lag_ticks: usize) -> Self {
        Sequencer {
            joining: Joining::WaitingForTick,
            ..Sequencer::new(lag_ticks)
        }
    }

    /// Messages left out because they belong to the step the recorder joined in.
    pub fn discarded(&self) -> u64 {
        self.discarded
    }

    /// A tick arrived on the clock topic. A tick not newer than the newest one
    /// known is ignored.
    pub fn on_tick(&mut self, tick: &Tick) {
        let stamp = tick.header.stamp_ns;
        match self.joining {
            Joining::WaitingForTick => {
                self.joining = Joining::Through(stamp);
                return;
            }
            Joining::Through(through) if stamp <= through => return,
            _ => {}
        }
        let newest = self
            .pending
            .back()
            .map(|t| t.header.stamp_ns)
            .or(self.committed_ns);
        if newest.is_none_or(|n| stamp > n) {
            self.pending.push_back(*tick);
        }
    }

    /// True if a tick can be committed.
    pub fn ready(&self) -> bool {
        self.pending.len() > self.lag
    }

    /// Ticks received and not yet committed.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Messages that arrived after their tick was committed.
    pub fn late(&self) -> u64 {
        self.late
    }

    /// Commits every tick that is `lag` ticks old; returns the newest committed.
    pub fn commit_ready<W, Q>(
        &mut self,
        queues: &mut [Q],
        rec: &mut Recording<W>,
    ) -> Result<Option<Tick>, RecordError>
    where
        W: Write + Seek,
        Q: Staging<W>,
    {
        let mut newest = None;
        while self.pending.len() > self.lag {
            let Some(tick) = self.pending.pop_front() else {
                break;
            };
            self.write_merged(queues, rec, Some(tick.header.stamp_ns), LogTime::Stamp)?;
            self.committed_ns = Some(tick.header.stamp_ns);
            newest = Some(tick);
        }
        Ok(newest)
    }

    /// The end of a lockstep run: commits everything queued; returns the newest
    /// tick, if one was pending.
    pub fn commit_all<W, Q>(
        &mut self,
        queues: &mut [Q],
        rec: &mut Recording<W>,
    ) -> Result<Option<Tick>, RecordError>
    where
        W: Write + Seek,
        Q: Staging<W>,
    {
        self.write_merged(queues, rec, None, LogTime::Stamp)?;
        let newest = self.pending.back().copied();
        if let Some(t) = newest {
            self.committed_ns = Some(t.header.stamp_ns);
        }
        self.pending.clear();
        Ok(newest)
    }

    /// Real time: writes everything queued now, logged at `now_ns`; returns the
    /// newest tick that arrived since the last call.
    pub fn write_now<W, Q>(
        &mut self,
        queues: &mut [Q],
        rec: &mut Recording<W>,
        now_ns: u64,
    ) -> Result<Option<Tick>, RecordError>
    where
        W: Write + Seek,
        Q: Staging<W>,
    {
        self.write_merged(queues, rec, None, LogTime::At(now_ns))?;
        let newest = self.pending.back().copied();
        self.pending.clear();
        Ok(newest)
    }

    /// Writes the queued messages stamped ≤ `upto` (all if `None`) by (stamp,
    /// queue index): the queues are in topic-name order, so equal stamps go in
    /// topic-name order.
    fn write_merged<W, Q>(
        &mut self,
        queues: &mut [Q],
        rec: &mut Recording<W>,
        upto: Option<u64>,
        when: LogTime,
    ) -> Result<(), RecordError>
    where
        W: Write + Seek,
        Q: Staging<W>,
    {
        loop {
            let mut best: Option<(u64, usize)> = None;
            for (i, q) in queues.iter().enumerate() {
                if let Some(stamp) = q.front_stamp()
                    && upto.is_none_or(|u| stamp <= u)
                    && best.is_none_or(|(b, _)| stamp < b)
                {
                    best = Some((stamp, i));
                }
            }
            let Some((stamp, i)) = best else {
                return Ok(());
            };
            let left_out = match self.joining {
                Joining::No => false,
                Joining::WaitingForTick => true,
                Joining::Through(through) => stamp <= through,
            };
            if left_out {
                queues[i].discard_front();
                self.discarded += 1;
                continue;
            }
            let log_time = match when {
                LogTime::Stamp => stamp,
                LogTime::At(now) => now,
            };
            if matches!(when, LogTime::Stamp) && self.committed_ns.is_some_and(|c| stamp <= c) {
                self.late += 1;
                let text = format!(
                    "{}: message stamped {stamp} ns arrived after its tick was written",
                    queues[i].topic()
                );
                rec.log(log_time, LogLevel::Warning, "recorder", &text)?;
            }
            queues[i].write_front(rec, log_time)?;
        }
    }
}
