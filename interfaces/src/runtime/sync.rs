//! Meeting a trigger's inputs: one [`InputSync`] per node, the one place where
//! a stage's inputs are aligned with the message that triggers its step.
//!
//! See the module doc of [`crate::runtime`] ("Input synchronisation") for the
//! semantics; this file is their implementation.

use std::any::Any;
use std::fmt::Debug;
use std::marker::PhantomData;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

use crate::msg::Message;
use crate::topic::TopicName;

use super::awake::AwakeTimer;
use super::clock::{age_ns, monotonic_ns};
use super::event_loop::{Flow, LoopSpec, Wake};
use super::ports::{LOCKSTEP_INPUT_WAIT, Publication, Subscription};
use super::{LoopError, LoopExit, Mode, Runtime, RuntimeError};

/// How often a wait for an input looks again when no notification came.
const WAIT_SLICE: Duration = Duration::from_millis(5);

/// What an input of a step is to its trigger.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// Published for every trigger, with the trigger's stamp (a base state of
    /// the simulator's step, the estimate of a tick): waited for until a
    /// message stamped at or after the trigger has arrived.
    AtStamp,
    /// Published at its own pace: the newest message at or before the
    /// trigger's stamp, never waited for.
    Newest,
    /// As [`Policy::AtStamp`] while the topic has a publisher; not waited for,
    /// and its absence expected, while it has none (a neighbour's pose).
    Optional,
}

/// How one input is declared: its [`Policy`], when it is stale, and how
/// long a real-time step waits for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputSpec {
    pub policy: Policy,
    /// Older than this at the trigger's stamp (stack time), a sample is stale.
    pub max_age: Duration,
    /// Real time only: how long after the trigger's stamp, on the monotonic
    /// clock, a step waits for an [`Policy::AtStamp`] input. Zero: not at all.
    pub deadline: Duration,
    /// How many samples newer than the trigger are held for later triggers
    /// (when full, the oldest gives way).
    pub held: usize,
    /// Whether every sample since the last trigger is kept for
    /// [`Inputs::arrived`] (a stream integrated by the node), or only the newest.
    pub stream: bool,
    /// Whether the node's loop also wakes on this input, to drain it between
    /// triggers (so that a slow trigger cannot make its queue overflow).
    pub woken: bool,
}

impl InputSpec {
    fn new(policy: Policy, max_age: Duration) -> Self {
        InputSpec {
            policy,
            max_age,
            deadline: Duration::ZERO,
            held: 16,
            stream: false,
            woken: false,
        }
    }

    pub fn at_stamp(max_age: Duration) -> Self {
        InputSpec::new(Policy::AtStamp, max_age)
    }

    pub fn newest(max_age: Duration) -> Self {
        InputSpec::new(Policy::Newest, max_age)
    }

    pub fn optional(max_age: Duration) -> Self {
        InputSpec::new(Policy::Optional, max_age)
    }

    pub fn deadline(self, deadline: Duration) -> Self {
        InputSpec { deadline, ..self }
    }

    pub fn held(self, held: usize) -> Self {
        InputSpec {
            held: held.max(1),
            ..self
        }
    }

    pub fn stream(self) -> Self {
        InputSpec {
            stream: true,
            ..self
        }
    }

    pub fn woken(self) -> Self {
        InputSpec {
            woken: true,
            ..self
        }
    }
}

/// Which triggers a node steps on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trigger {
    /// Every trigger, in the order published (a filter steps on every tick).
    Every,
    /// The newest trigger of a wake only (a controller after a stall acts on
    /// now, not on the ticks it missed).
    Newest,
}

/// Names one input of an [`InputSync`] and its message type.
#[derive(Debug)]
pub struct InputId<T> {
    index: usize,
    _type: PhantomData<fn() -> T>,
}

impl<T> Clone for InputId<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for InputId<T> {}

/// What the synchroniser hands the node's step.
pub enum SyncEvent<'a, Tr: Message> {
    /// A trigger, with its inputs met.
    Step(&'a Inputs<'a, Tr>),
    /// Real time only: no trigger for the trigger's deadline (reported again
    /// after every further deadline of silence).
    Silent,
}

/// One input, as met at a trigger.
#[derive(Debug, Clone, Copy)]
pub struct Sample<'a, T> {
    /// The newest message stamped at or before the trigger.
    pub msg: &'a T,
    /// The trigger's stamp less the message's, in ns of stack time.
    pub age_ns: u64,
    /// Older than the input's `max_age`.
    pub stale: bool,
    /// It came with this trigger: no earlier trigger was handed it.
    pub new: bool,
}

/// A trigger and every input met for it: what a node's step is a function of.
pub struct Inputs<'a, Tr> {
    trigger: &'a Tr,
    stamp_ns: u64,
    trigger_age_ns: u64,
    states: &'a [Box<dyn AnyState>],
}

impl<'a, Tr: Message> Inputs<'a, Tr> {
    pub fn trigger(&self) -> &'a Tr {
        self.trigger
    }

    /// The trigger's stamp: the time every input is met at.
    pub fn stamp_ns(&self) -> u64 {
        self.stamp_ns
    }

    /// How old the trigger was when the step began (now on the stack clock
    /// less its stamp): 0 in lockstep, transport and scheduling in real time.
    pub fn trigger_age_ns(&self) -> u64 {
        self.trigger_age_ns
    }

    fn state<T: Message + Debug>(&self, id: InputId<T>) -> Option<&'a State<T>> {
        self.states
            .get(id.index)
            .and_then(|s| s.as_any().downcast_ref::<State<T>>())
    }

    /// The newest sample at or before the trigger, with its age; `None` if
    /// none has come (or `id` is another synchroniser's).
    pub fn sample<T: Message + Debug>(&self, id: InputId<T>) -> Option<Sample<'a, T>> {
        let state = self.state(id)?;
        let msg = state.current.as_ref()?;
        let age_ns = age_ns(self.stamp_ns, msg.header().stamp_ns);
        Some(Sample {
            msg,
            age_ns,
            stale: age_ns > state.max_age_ns,
            new: state.new,
        })
    }

    /// The newest sample at or before the trigger if it is not stale.
    pub fn fresh<T: Message + Debug>(&self, id: InputId<T>) -> Option<&'a T> {
        self.sample(id).filter(|s| !s.stale).map(|s| s.msg)
    }

    /// Every sample stamped at or before the trigger that came since the
    /// last one, oldest first (a [`InputSpec::stream`] input; else empty).
    pub fn arrived<T: Message + Debug>(&self, id: InputId<T>) -> impl Iterator<Item = &'a T> + 'a {
        self.state(id)
            .into_iter()
            .flat_map(|s| s.due.iter().map(|(_, m)| m))
    }

    /// The wait for this input ran out at this trigger (or was skipped: it
    /// ran out earlier and nothing came since).
    pub fn waited_out<T: Message + Debug>(&self, id: InputId<T>) -> bool {
        self.state(id).is_some_and(|s| s.gave_up)
    }
}

/// The synchroniser: a trigger topic and the inputs met for each trigger.
pub struct InputSync<Tr: Message + Debug> {
    trigger: Subscription<Tr>,
    trigger_policy: Trigger,
    trigger_deadline: Option<Duration>,
    mode: Mode,
    ports: Vec<Box<dyn AnyPort>>,
    states: Vec<Box<dyn AnyState>>,
    last_stamp: Option<u64>,
}

impl<Tr: Message + Debug> InputSync<Tr> {
    /// Subscribes the trigger topic. Inputs are subscribed as they are
    /// declared, so a node keeps the order its ports open in.
    pub fn new(
        rt: &Runtime,
        trigger: &TopicName<Tr>,
        policy: Trigger,
    ) -> Result<Self, RuntimeError> {
        Ok(InputSync {
            trigger: rt.subscribe(trigger)?,
            trigger_policy: policy,
            trigger_deadline: None,
            mode: rt.mode(),
            ports: Vec::new(),
            states: Vec::new(),
            last_stamp: None,
        })
    }

    /// Real time only: a trigger silent for `deadline` is reported as
    /// [`SyncEvent::Silent`].
    pub fn trigger_deadline(mut self, deadline: Duration) -> Self {
        self.trigger_deadline = Some(deadline);
        self
    }

    /// Declares an input; they are met in the order declared.
    pub fn input<T: Message + Debug>(
        &mut self,
        rt: &Runtime,
        topic: &TopicName<T>,
        spec: InputSpec,
    ) -> Result<InputId<T>, RuntimeError> {
        let subscription = rt.subscribe(topic)?;
        Ok(self.add(subscription, spec))
    }

    fn add<T: Message + Debug>(
        &mut self,
        subscription: Subscription<T>,
        spec: InputSpec,
    ) -> InputId<T> {
        let index = self.ports.len();
        self.ports.push(Box::new(Port { subscription, spec }));
        self.states.push(Box::new(State::<T>::new(&spec)));
        InputId {
            index,
            _type: PhantomData,
        }
    }

    /// Republishes input `id`'s sample as soon as it is met, before the later
    /// inputs are waited for (each sample once): a controller's pose for its
    /// neighbours, which wait on it while it waits on theirs.
    pub fn forward<T: Message + Debug>(&mut self, id: InputId<T>, to: Publication<T>) {
        if let Some(state) = self
            .states
            .get_mut(id.index)
            .and_then(|s| s.as_any_mut().downcast_mut::<State<T>>())
        {
            state.forward = Some((to, None));
        }
    }

    /// The trigger's topic.
    pub fn trigger_topic(&self) -> &str {
        self.trigger.topic()
    }

    /// Runs the node's loop: for each trigger (see [`Trigger`]), observes its
    /// stamp on the stack clock, meets every input and hands `step` the
    /// [`Inputs`]; until a signal, a shutdown, or [`Flow::Stop`].
    pub fn run<E: From<RuntimeError>>(
        &mut self,
        rt: &Runtime,
        mut step: impl FnMut(SyncEvent<'_, Tr>) -> Result<Flow, E>,
    ) -> Result<LoopExit, LoopError<E>> {
        let InputSync {
            trigger,
            trigger_policy,
            trigger_deadline,
            mode,
            ports,
            states,
            last_stamp,
        } = self;
        let mut spec = match trigger_deadline {
            Some(d) => LoopSpec::new().input_with_deadline(trigger.listener(), *d),
            None => LoopSpec::new().input(trigger.listener()),
        };
        // Input i of the loop after the trigger is ports[woken[i - 1]].
        let mut woken = Vec::with_capacity(ports.len());
        for (i, port) in ports.iter().enumerate() {
            if port.spec().woken {
                spec = spec.input(port.listener());
                woken.push(i);
            }
        }
        let mode = *mode;
        let trigger_policy = *trigger_policy;
        rt.run_loop(spec, |wake| match wake {
            Wake::Input(0) => {
                let mut meet = |rt: &Runtime, msg: &Tr| -> Result<Flow, E> {
                    let t = msg.header().stamp_ns;
                    rt.clock().observe(t);
                    meet_inputs(ports, states, mode, t, *last_stamp)?;
                    *last_stamp = Some(t);
                    let inputs = Inputs {
                        trigger: msg,
                        stamp_ns: t,
                        trigger_age_ns: age_ns(rt.now_ns(), t),
                        states,
                    };
                    step(SyncEvent::Step(&inputs))
                };
                let flow = match trigger_policy {
                    Trigger::Newest => match trigger.latest()? {
                        Some(msg) => meet(rt, &msg)?,
                        None => Flow::Continue,
                    },
                    Trigger::Every => {
                        let mut flow = Ok(Flow::Continue);
                        trigger.for_each(|msg| {
                            if matches!(flow, Ok(Flow::Continue)) {
                                flow = meet(rt, msg);
                            }
                        })?;
                        flow?
                    }
                };
                // Inputs that do not wake the loop: keep their event state empty.
                for port in ports.iter().filter(|p| !p.spec().woken) {
                    port.clear_wakeups();
                }
                Ok(flow)
            }
            Wake::Input(i) => {
                if let Some(&p) = woken.get(i - 1) {
                    ports[p].drain(&mut *states[p])?;
                }
                Ok(Flow::Continue)
            }
            Wake::DeadlineMissed(_) => step(SyncEvent::Silent),
            Wake::Interval => Ok(Flow::Continue),
        })
    }
}

/// Meets every input for the trigger stamped `t`, in declaration order.
fn meet_inputs(
    ports: &[Box<dyn AnyPort>],
    states: &mut [Box<dyn AnyState>],
    mode: Mode,
    t: u64,
    last_stamp: Option<u64>,
) -> Result<(), RuntimeError> {
    let restarted = last_stamp.is_some_and(|last| t < last);
    for (port, state) in ports.iter().zip(states.iter_mut()) {
        let state = &mut **state;
        if restarted {
            state.forget_after(t);
        }
        let drained = port.drain(state)?;
        if state.gave_up() && drained > 0 {
            state.set_gave_up(false);
            tracing::info!("{} delivers again", port.topic());
        }
        let spec = port.spec();
        let waits = match spec.policy {
            Policy::AtStamp => true,
            Policy::Optional => port.has_publisher(),
            Policy::Newest => false,
        };
        if waits && !state.gave_up() && !state.reached(t) {
            wait_for(&**port, state, mode, t)?;
        }
        state.settle(t);
        state.forward()?;
    }
    Ok(())
}

/// Waits until `port` has delivered a sample stamped `t` or later: in
/// lockstep for [`LOCKSTEP_INPUT_WAIT`] of awake time, in real time until
/// the input's deadline after `t` on the monotonic clock. A wait that runs
/// out is not repeated until the input delivers again.
fn wait_for(
    port: &dyn AnyPort,
    state: &mut dyn AnyState,
    mode: Mode,
    t: u64,
) -> Result<(), RuntimeError> {
    let deadline = port.spec().deadline;
    let mut awake = AwakeTimer::start();
    loop {
        let left = match mode {
            Mode::Lockstep => LOCKSTEP_INPUT_WAIT.saturating_sub(awake.elapsed()),
            Mode::Realtime => {
                let until = t.saturating_add(deadline.as_nanos().min(u64::MAX as u128) as u64);
                Duration::from_nanos(until.saturating_sub(monotonic_ns()))
            }
        };
        if left.is_zero() {
            if mode == Mode::Lockstep || !deadline.is_zero() {
                state.set_gave_up(true);
                tracing::warn!(
                    "{} of t = {t} ns did not arrive within {} ms: not waiting for it again until it delivers",
                    port.topic(),
                    match mode {
                        Mode::Lockstep => LOCKSTEP_INPUT_WAIT,
                        Mode::Realtime => deadline,
                    }
                    .as_millis()
                );
            }
            return Ok(());
        }
        port.wait_for_wakeup(left.min(WAIT_SLICE))?;
        port.drain(state)?;
        if state.reached(t) {
            return Ok(());
        }
    }
}

/// An input's subscription, of any message type.
trait AnyPort {
    fn spec(&self) -> InputSpec;
    fn topic(&self) -> &str;
    fn listener(&self) -> &Listener<ipc::Service>;
    fn has_publisher(&self) -> bool;
    /// Moves every arrived sample into `state`; how many there were.
    fn drain(&self, state: &mut dyn AnyState) -> Result<usize, RuntimeError>;
    fn wait_for_wakeup(&self, timeout: Duration) -> Result<bool, RuntimeError>;
    fn clear_wakeups(&self);
}

struct Port<T: Message + Debug> {
    subscription: Subscription<T>,
    spec: InputSpec,
}

impl<T: Message + Debug> AnyPort for Port<T> {
    fn spec(&self) -> InputSpec {
        self.spec
    }
    fn topic(&self) -> &str {
        self.subscription.topic()
    }
    fn listener(&self) -> &Listener<ipc::Service> {
        self.subscription.listener()
    }
    fn has_publisher(&self) -> bool {
        self.subscription.port_counts().0 > 0
    }
    fn drain(&self, state: &mut dyn AnyState) -> Result<usize, RuntimeError> {
        let Some(state) = state.as_any_mut().downcast_mut::<State<T>>() else {
            return Ok(0);
        };
        self.subscription.for_each(|m| state.receive(m))
    }
    fn wait_for_wakeup(&self, timeout: Duration) -> Result<bool, RuntimeError> {
        self.subscription.wait_for_wakeup(timeout)
    }
    fn clear_wakeups(&self) {
        self.subscription.clear_wakeups();
    }
}

/// An input's samples, of any message type.
trait AnyState {
    fn as_any(&self) -> &dyn Any;
    fn as_any_mut(&mut self) -> &mut dyn Any;
    /// A sample stamped `t` or later has been received.
    fn reached(&self, t: u64) -> bool;
    fn gave_up(&self) -> bool;
    fn set_gave_up(&mut self, gave_up: bool);
    /// Makes the samples stamped at or before `t` this trigger's.
    fn settle(&mut self, t: u64);
    /// The trigger went back to `t` (its source restarted): samples of the
    /// old run after `t` are forgotten.
    fn forget_after(&mut self, t: u64);
    fn forward(&mut self) -> Result<(), RuntimeError>;
}

struct State<T: Message + Debug> {
    max_age_ns: u64,
    stream: bool,
    /// Received, not yet at or before a trigger, with their arrival number.
    held: Vec<(u64, T)>,
    /// This trigger's arrivals, oldest first (stream inputs only).
    due: Vec<(u64, T)>,
    current: Option<T>,
    /// `current` came with this trigger.
    new: bool,
    newest_stamp: Option<u64>,
    arrivals: u64,
    gave_up: bool,
    given_way: u64,
    forward: Option<(Publication<T>, Option<u64>)>,
}

impl<T: Message + Debug> State<T> {
    fn new(spec: &InputSpec) -> Self {
        State {
            max_age_ns: spec.max_age.as_nanos().min(u64::MAX as u128) as u64,
            stream: spec.stream,
            held: Vec::with_capacity(spec.held),
            due: Vec::with_capacity(if spec.stream { spec.held } else { 0 }),
            current: None,
            new: false,
            newest_stamp: None,
            arrivals: 0,
            gave_up: false,
            given_way: 0,
            forward: None,
        }
    }

    fn receive(&mut self, m: &T) {
        let stamp = m.header().stamp_ns;
        self.newest_stamp = Some(self.newest_stamp.map_or(stamp, |n| n.max(stamp)));
        if self.held.len() == self.held.capacity() {
            // Full: the oldest sample gives way.
            if let Some(oldest) =
                (0..self.held.len()).min_by_key(|&i| self.held[i].1.header().stamp_ns)
            {
                self.held.swap_remove(oldest);
                self.given_way += 1;
                if self.given_way == 1 {
                    tracing::warn!(
                        "more samples ahead of the trigger than held ({}): the oldest give way",
                        self.held.capacity()
                    );
                }
            }
        }
        self.held.push((self.arrivals, *m));
        self.arrivals += 1;
    }
}

impl<T: Message + Debug> AnyState for State<T> {
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
    fn reached(&self, t: u64) -> bool {
        self.newest_stamp.is_some_and(|n| n >= t)
    }
    fn gave_up(&self) -> bool {
        self.gave_up
    }
    fn set_gave_up(&mut self, gave_up: bool) {
        self.gave_up = gave_up;
    }

    fn settle(&mut self, t: u64) {
        self.due.clear();
        self.new = false;
        // The newest stamp wins; among equal stamps the later arrival.
        let mut newest: Option<(u64, u64, T)> = None;
        let mut i = 0;
        while i < self.held.len() {
            let (arrival, m) = self.held[i];
            let stamp = m.header().stamp_ns;
            if stamp > t {
                i += 1;
                continue;
            }
            self.held.swap_remove(i);
            if newest.is_none_or(|(s, a, _)| (stamp, arrival) > (s, a)) {
                newest = Some((stamp, arrival, m));
            }
            if self.stream {
                self.due.push((arrival, m));
            }
        }
        if let Some((stamp, _, m)) = newest
            && self
                .current
                .as_ref()
                .is_none_or(|c| stamp >= c.header().stamp_ns)
        {
            self.current = Some(m);
            self.new = true;
        }
        self.due
            .sort_unstable_by_key(|(arrival, m)| (m.header().stamp_ns, *arrival));
    }

    fn forget_after(&mut self, t: u64) {
        self.held.retain(|(_, m)| m.header().stamp_ns <= t);
        if self
            .current
            .as_ref()
            .is_some_and(|c| c.header().stamp_ns > t)
        {
            self.current = None;
        }
        self.newest_stamp = self
            .held
            .iter()
            .map(|(_, m)| m.header().stamp_ns)
            .chain(self.current.iter().map(|c| c.header().stamp_ns))
            .max();
    }

    fn forward(&mut self) -> Result<(), RuntimeError> {
        let (Some((to, last)), Some(current)) = (self.forward.as_mut(), self.current.as_ref())
        else {
            return Ok(());
        };
        let stamp = current.header().stamp_ns;
        if *last != Some(stamp) {
            to.publish(current)?;
            *last = Some(stamp);
        }
        Ok(())
    }
}
