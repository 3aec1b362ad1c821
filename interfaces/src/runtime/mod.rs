//! The node runtime: what every echelon process does the same way (docs/architecture.md §4).
//!
//! Start-up: parse arguments (the binary's job), then [`Runtime::start`] joins
//! the stack's iceoryx2 domain, cleans up dead nodes, applies real-time settings
//! and sets the clock; the node opens its ports with [`Runtime::publish`] /
//! [`Runtime::subscribe`], reports [`Runtime::ready`], and runs
//! [`Runtime::run_loop`] until SIGINT/SIGTERM, after which it does its last
//! action (a driver stops the robot, the recorder finishes its file).
//!
//! The steady-state loop does not allocate: ports are pre-allocated by iceoryx2
//! at creation, and nothing here touches the heap after start-up (a test in
//! `tests/` counts allocations to keep it that way).
//!
//! # Input synchronisation
//!
//! A stage's step is a function of one trigger and the inputs of the
//! trigger's time. [`InputSync`] meets them, once, for every stage: a node
//! declares its trigger topic ([`Trigger::Every`] message, or the newest of
//! a wake) and per input an [`InputSpec`]; for each trigger stamped t the
//! runtime observes t on the stack clock, meets every input in declaration
//! order, and hands the node's step one [`Inputs`]: the trigger and, per
//! input, the newest sample stamped at or before t with its age (t less its
//! stamp, in stack time) and whether it is stale (older than its
//! `max_age`). Samples stamped after t are held for the triggers they
//! belong to; a stream input also lists every sample that came since the
//! last trigger ([`Inputs::arrived`]). A trigger older than the one before
//! means its source restarted: held samples after it are forgotten.
//!
//! What waits, and how long:
//! - [`Policy::Newest`] inputs are never waited for: what has arrived is met.
//! - [`Policy::AtStamp`] inputs (published for every trigger, stamped like
//!   it) are waited for until one stamped t or later has arrived. In
//!   lockstep for [`LOCKSTEP_INPUT_WAIT`] counted on awake time
//!   ([`AwakeTimer`]: a stage stopped in the wait does not give up for it);
//!   in real time until the input's `deadline` after t on the monotonic
//!   clock (zero, the default: not at all), so a stage that stalled and
//!   finds an old trigger waits for nothing.
//! - [`Policy::Optional`] inputs wait as `AtStamp` while their topic has a
//!   publisher, and are expected to be absent while it has none.
//!
//! A wait that runs out is not repeated: the input is met as it is (stale,
//! or nothing) at this and every later trigger, without waiting, until it
//! delivers again; then the next trigger simply runs with it, fresh
//! ([`Inputs::waited_out`] says which inputs are in that state). So a
//! stalled or dead publisher costs one wait, not one per trigger, and a
//! healthy lockstep stack never runs out: its recording does not depend on
//! scheduling.
//!
//! "Stale" is the same rule in both modes, on stamps: older than `max_age`
//! at t. In lockstep an input of every step has age 0 unless its publisher
//! fell behind or died; in real time ages also hold transport and
//! scheduling. Whether a stale input stops the stage is the stage's rule.
//! In real time a trigger silent for its deadline
//! ([`InputSync::trigger_deadline`]) is reported as [`SyncEvent::Silent`].
//!
//! ## Read order, and the "delivery lag"
//!
//! For every trigger the synchroniser takes the trigger first and drains
//! the inputs after it. That order is what makes a wait for a sample
//! published *before* the trigger unnecessary: iceoryx2 makes a sample
//! visible to a subscriber once its publisher's `send` has returned (the
//! sample's offset is pushed on the connection's queue with release
//! ordering, popped with acquire), so a stage that has taken tick k also
//! sees every sample its publisher sent before tick k, and every sample
//! causally before it (the estimate of tick k was published after the
//! estimator took tick k, which was sent after the base of tick k).
//!
//! The "delivery lag" that once made two lockstep runs differ (a stage
//! stepping on a trigger without the base of the same tick, which had been
//! published first) was ours, not iceoryx2's: the reconstructor drained the
//! base at the top of each wake and took the estimates after it, so a base
//! and its trigger published between the two reads paired the trigger with
//! the previous base. `interfaces/tests/delivery_order.rs` reproduces both
//! over real ports, the simulator's publish order and handshake against a
//! spinning reader: reading the trigger first never misses (the test,
//! 20 000 rounds); reading the input first misses in a share of the rounds
//! (the ignored test, run with `--ignored`, counts them). The bounded wait
//! for [`Policy::AtStamp`] inputs stays for what is not causally before
//! the trigger: what other processes publish while they step on the same
//! tick (the fleet reference and the neighbours' poses of a
//! virtual-structure controller) and anything that crosses a bridge (the
//! leader's base of a follower on another computer). For an input published before its
//! trigger by the same chain (a base, a scan, an upstream stage's output)
//! it finds the sample there and returns at once.

pub mod alloc;
mod awake;
mod clock;
mod domain;
mod event_loop;
pub mod logging;
mod placement;
mod ports;
pub mod readiness;
pub mod realtime;
mod sync;

use std::fmt::Debug;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;

pub use awake::{AwakeTimer, STALL_SLICE};
pub use clock::{Clock, age_ns, monotonic_ns};
pub use domain::{DEFAULT_DOMAIN, DOMAIN_ENV, Domain, MAX_DOMAIN_LEN};
pub use event_loop::{Flow, LoopExit, LoopSpec, Wake, WakeHandle, Waker};
pub use placement::{Placement, RobotInfo};
pub use ports::{LOCKSTEP_INPUT_WAIT, PolledSubscription, Publication, Subscription};
pub use realtime::RealtimeSettings;
pub use sync::{InputId, InputSpec, InputSync, Inputs, Policy, Sample, SyncEvent, Trigger};

use crate::msg::{Message, SourceName};
use crate::topic::TopicName;

/// How the stack is clocked (docs/architecture.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Steps on the wall clock and never waits (a robot, or a real-time sim).
    #[default]
    Realtime,
    /// The simulator steps only when every command of the step has arrived; time
    /// is the simulator's.
    Lockstep,
}

impl std::str::FromStr for Mode {
    type Err = RuntimeError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "realtime" => Ok(Mode::Realtime),
            "lockstep" => Ok(Mode::Lockstep),
            other => Err(RuntimeError::InvalidMode(other.to_owned())),
        }
    }
}

/// Everything a process needs to join a stack.
#[derive(Debug, Clone)]
pub struct RuntimeConfig {
    /// The process name, unique in the stack (`f1/estimator`, `ticker`).
    pub name: String,
    pub domain: Domain,
    pub mode: Mode,
    pub realtime: RealtimeSettings,
}

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("invalid domain name {0:?}: use 1 to 40 ASCII letters, digits or '-'")]
    InvalidDomain(String),
    #[error("invalid mode {0:?}: expected \"realtime\" or \"lockstep\"")]
    InvalidMode(String),
    #[error("invalid node name {0:?}: {1}")]
    InvalidName(String, String),
    #[error("could not join domain {domain}: {reason}")]
    Join { domain: String, reason: String },
    #[error("topic {topic}: could not {action}: {reason}")]
    Port {
        topic: String,
        action: &'static str,
        reason: String,
    },
    #[error("event loop: {0}")]
    Loop(String),
}

impl RuntimeError {
    pub(crate) fn port(topic: &str, action: &'static str, reason: impl Debug) -> Self {
        RuntimeError::Port {
            topic: topic.to_owned(),
            action,
            reason: format!("{reason:?}"),
        }
    }
}

/// How long port creation keeps retrying the transient failures of a stack
/// that is starting, or restarting after a crash (docs/architecture.md §12.3).
const CREATION_RETRY: Duration = Duration::from_secs(3);
const CREATION_BACKOFF: Duration = Duration::from_millis(20);

/// One process's membership of a stack.
pub struct Runtime {
    node: Node<ipc::Service>,
    config: RuntimeConfig,
    source: SourceName,
    clock: Clock,
    shutdown: Arc<AtomicBool>,
    signals: event_loop::SignalPipe,
    /// Declared last, so that it drops after the node: see [`LastOneOut`].
    _janitor: LastOneOut,
}

/// Removes the domain's shared memory and files when the last node of the
/// domain leaves ([`Domain::remove_resources_if_unused`]); a launcher does it
/// for its whole stack anyway, but a process started by hand has no launcher.
struct LastOneOut(Domain);

impl Drop for LastOneOut {
    fn drop(&mut self) {
        match self.0.remove_resources_if_unused() {
            Ok(true) => tracing::debug!("last out of domain {}: removed its resources", self.0),
            Ok(false) => {}
            Err(e) => tracing::warn!("could not clean up domain {}: {e}", self.0),
        }
    }
}

impl Runtime {
    /// Joins the domain, cleans up what dead nodes left there, applies the
    /// real-time settings (warning on refusal) and picks the clock: monotonic in
    /// real time, the stack's ticks in lockstep.
    pub fn start(config: RuntimeConfig) -> Result<Runtime, RuntimeError> {
        let source = SourceName::new(&config.name)
            .map_err(|e| RuntimeError::InvalidName(config.name.clone(), format!("{e}")))?;
        let node_name = NodeName::new(&config.name)
            .map_err(|e| RuntimeError::InvalidName(config.name.clone(), format!("{e:?}")))?;
        let iox_config = config.domain.iceoryx_config()?;
        let node = retry_transient(|| {
            NodeBuilder::new()
                .name(&node_name)
                // Signals are ours (the loop's self-pipe), not iceoryx2's.
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .config(&iox_config)
                .create::<ipc::Service>()
                .map_err(|e| (true, format!("{e:?}")))
        })
        .map_err(|reason| RuntimeError::Join {
            domain: config.domain.to_string(),
            reason,
        })?;
        let cleanup = node.try_cleanup_dead_nodes();
        if cleanup.cleanups > 0 || cleanup.failed_cleanups > 0 {
            tracing::info!(
                "removed the resources of {} dead node(s) ({} failed)",
                cleanup.cleanups,
                cleanup.failed_cleanups
            );
        }
        let signals = event_loop::SignalPipe::install()?;
        realtime::apply(&config.realtime);
        let clock = match config.mode {
            Mode::Realtime => Clock::Monotonic,
            Mode::Lockstep => Clock::stack(),
        };
        Ok(Runtime {
            node,
            _janitor: LastOneOut(config.domain.clone()),
            config,
            source,
            clock,
            shutdown: Arc::new(AtomicBool::new(false)),
            signals,
        })
    }

    /// Opens a publisher (with its notifier) on `topic`.
    pub fn publish<T: Message + Debug>(
        &self,
        topic: &TopicName<T>,
    ) -> Result<Publication<T>, RuntimeError> {
        let (pubsub, event) = self.open_services(topic)?;
        let publisher = retry_port(topic, "create a publisher", || {
            pubsub.publisher_builder().create()
        })?;
        let notifier = retry_port(topic, "create a notifier", || {
            event.notifier_builder().create()
        })?;
        Ok(Publication::new(topic, publisher, notifier, self.source))
    }

    /// Opens a subscriber (with its listener) on `topic`.
    pub fn subscribe<T: Message + Debug>(
        &self,
        topic: &TopicName<T>,
    ) -> Result<Subscription<T>, RuntimeError> {
        self.subscribe_buffered(topic, topic.qos().buffer)
    }

    /// Opens a subscriber with a queue of `buffer` samples (at most the topic's
    /// `max_buffer`): for consumers that must not lose a sample while busy.
    pub fn subscribe_buffered<T: Message + Debug>(
        &self,
        topic: &TopicName<T>,
        buffer: usize,
    ) -> Result<Subscription<T>, RuntimeError> {
        let (pubsub, event) = self.open_services(topic)?;
        let polled = Self::polled(topic, pubsub, buffer)?;
        let listener = retry_port(topic, "create a listener", || {
            event.listener_builder().create()
        })?;
        Ok(Subscription::new(polled, listener, self.signals.flag()))
    }

    /// Subscribes to `topic` without a listener: nothing wakes this process when
    /// a message arrives; it reads when it chooses (see [`PolledSubscription`]).
    /// Queue of `buffer` messages, as [`Runtime::subscribe_buffered`].
    pub fn subscribe_polled<T: Message + Debug>(
        &self,
        topic: &TopicName<T>,
        buffer: usize,
    ) -> Result<PolledSubscription<T>, RuntimeError> {
        let (pubsub, _event) = self.open_services(topic)?;
        Self::polled(topic, pubsub, buffer)
    }

    fn polled<T: Message + Debug>(
        topic: &TopicName<T>,
        pubsub: ports::PubSubService<T>,
        buffer: usize,
    ) -> Result<PolledSubscription<T>, RuntimeError> {
        let buffer = buffer.clamp(1, topic.qos().max_buffer);
        let subscriber = retry_port(topic, "create a subscriber", || {
            pubsub.subscriber_builder().buffer_size(buffer).create()
        })?;
        Ok(PolledSubscription::new(topic, pubsub, subscriber))
    }

    #[allow(clippy::type_complexity)]
    fn open_services<T: Message + Debug>(
        &self,
        topic: &TopicName<T>,
    ) -> Result<
        (
            ports::PubSubService<T>,
            iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
        ),
        RuntimeError,
    > {
        let name = ServiceName::new(topic.as_str())
            .map_err(|e| RuntimeError::port(topic.as_str(), "use this name", e))?;
        let qos = topic.qos();
        let pubsub = retry_transient(|| {
            self.node
                .service_builder(&name)
                .publish_subscribe::<T>()
                .history_size(qos.history)
                .subscriber_max_buffer_size(qos.max_buffer.max(qos.buffer).max(qos.history).max(1))
                .max_publishers(qos.max_publishers)
                .max_subscribers(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .enable_safe_overflow(true)
                .open_or_create()
                .map_err(|e| {
                    let _ = self.node.try_cleanup_dead_nodes();
                    (is_transient_pubsub(&e), format!("{e:?}"))
                })
        })
        .map_err(|reason| RuntimeError::Port {
            topic: topic.as_str().to_owned(),
            action: "open its publish-subscribe service",
            reason,
        })?;
        let event = retry_transient(|| {
            self.node
                .service_builder(&name)
                .event()
                .max_notifiers(qos.max_publishers)
                .max_listeners(qos.max_subscribers)
                .max_nodes(qos.max_nodes)
                .open_or_create()
                .map_err(|e| {
                    let _ = self.node.try_cleanup_dead_nodes();
                    (is_transient_event(&e), format!("{e:?}"))
                })
        })
        .map_err(|reason| RuntimeError::Port {
            topic: topic.as_str().to_owned(),
            action: "open its event service",
            reason,
        })?;
        Ok((pubsub, event))
    }

    /// Tells the launcher this process is ready (its ports are open).
    pub fn ready(&self) {
        tracing::debug!("ready");
        readiness::notify_ready();
    }

    /// Runs the wait loop until a signal, a [`Flow::Stop`] from the node, or
    /// [`Runtime::request_shutdown`]. An error returned by `on_wake` ends the
    /// loop and is handed back.
    pub fn run_loop<E>(
        &self,
        spec: LoopSpec<'_>,
        on_wake: impl FnMut(Wake) -> Result<Flow, E>,
    ) -> Result<LoopExit, LoopError<E>> {
        let deadlines = self.config.mode == Mode::Realtime;
        let mut counter = alloc::CycleCounter::new(monotonic_ns());
        let result = event_loop::run(
            spec,
            deadlines,
            &self.shutdown,
            &self.signals,
            &mut counter,
            on_wake,
        );
        counter.finish(&self.config.name);
        match result {
            Ok((_, Some(e))) => Err(LoopError::Node(e)),
            Ok((exit, None)) => Ok(exit),
            Err(e) => Err(LoopError::Runtime(e)),
        }
    }

    /// A handle that ends [`Runtime::run_loop`] from another thread (within the
    /// housekeeping period of 100 ms, or at the next wake).
    pub fn shutdown_handle(&self) -> ShutdownHandle {
        ShutdownHandle(self.shutdown.clone())
    }

    pub fn request_shutdown(&self) {
        self.shutdown.store(true, Ordering::Relaxed);
    }

    /// True once SIGINT or SIGTERM has arrived (or a shutdown was requested)
    /// and no [`Runtime::run_loop`] has taken it yet: for a wait before the loop
    /// starts, which should give up rather than make the launcher kill it. The
    /// next `run_loop` still sees the signal and ends at once.
    pub fn stop_pending(&self) -> bool {
        self.signals.pending() || self.shutdown.load(Ordering::Relaxed)
    }

    pub fn clock(&self) -> &Clock {
        &self.clock
    }

    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    pub fn name(&self) -> &str {
        &self.config.name
    }

    pub fn mode(&self) -> Mode {
        self.config.mode
    }

    pub fn domain(&self) -> &Domain {
        &self.config.domain
    }

    /// The iceoryx2 node, for what this runtime does not wrap (introspection).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

/// Ends a [`Runtime::run_loop`] from another thread.
#[derive(Clone)]
pub struct ShutdownHandle(Arc<AtomicBool>);

impl ShutdownHandle {
    pub fn request(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// A loop ended by the runtime, or by the node's own error.
#[derive(Debug, thiserror::Error)]
pub enum LoopError<E> {
    #[error(transparent)]
    Runtime(RuntimeError),
    #[error("node failed: {0}")]
    Node(E),
}

fn is_transient_pubsub(
    e: &iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
) -> bool {
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
        PublishSubscribeOpenOrCreateError as E,
    };
    matches!(
        e,
        E::SystemInFlux
            | E::PublishSubscribeOpenError(
                O::ServiceInCorruptedState
                    | O::HangsInCreation
                    | O::IsMarkedForDestruction
                    | O::ExceedsMaxNumberOfNodes
                    | O::DoesNotExist
            )
            | E::PublishSubscribeCreateError(
                C::ServiceInCorruptedState
                    | C::HangsInCreation
                    | C::IsBeingCreatedByAnotherInstance
                    | C::AlreadyExists
            )
    )
}

fn is_transient_event(e: &iceoryx2::service::builder::event::EventOpenOrCreateError) -> bool {
    use iceoryx2::service::builder::event::{
        EventCreateError as C, EventOpenError as O, EventOpenOrCreateError as E,
    };
    matches!(
        e,
        E::SystemInFlux
            | E::EventOpenError(
                O::ServiceInCorruptedState
                    | O::HangsInCreation
                    | O::IsMarkedForDestruction
                    | O::ExceedsMaxNumberOfNodes
                    | O::DoesNotExist
            )
            | E::EventCreateError(
                C::ServiceInCorruptedState | C::IsBeingCreatedByAnotherInstance | C::AlreadyExists
            )
    )
}

/// Retries `attempt` while it fails transiently (`(true, reason)`), for up to
/// [`CREATION_RETRY`]. Start-up only: never called from a loop.
fn retry_transient<T>(mut attempt: impl FnMut() -> Result<T, (bool, String)>) -> Result<T, String> {
    let started = Instant::now();
    loop {
        match attempt() {
            Ok(value) => return Ok(value),
            Err((transient, reason)) => {
                if !transient || started.elapsed() > CREATION_RETRY {
                    return Err(reason);
                }
                tracing::debug!("retrying after transient failure: {reason}");
                std::thread::sleep(CREATION_BACKOFF);
            }
        }
    }
}

/// Port creation can fail with `ExceedsMaxSupported*` right after a crash, while
/// the dead process still holds its slot; cleanup runs on the next attempt.
fn retry_port<T, E: Debug>(
    topic: &TopicName<impl Sized>,
    action: &'static str,
    mut attempt: impl FnMut() -> Result<T, E>,
) -> Result<T, RuntimeError> {
    retry_transient(|| {
        attempt().map_err(|e| {
            let reason = format!("{e:?}");
            (reason.contains("Exceeds"), reason)
        })
    })
    .map_err(|reason| RuntimeError::Port {
        topic: topic.as_str().to_owned(),
        action,
        reason,
    })
}
