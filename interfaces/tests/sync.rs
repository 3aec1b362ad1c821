//! The input synchroniser over real iceoryx2 ports, in both modes: a node
//! thread runs an [`InputSync`] on `sim/clock` with one `f1/base` input and
//! reports every step; the test thread publishes. Each test has a domain of
//! its own.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use interfaces::geometry::Pose2;
use interfaces::msg::{BaseState, Header, Tick};
use interfaces::robot_model::{BodyVelocity, WheelSpeeds};
use interfaces::runtime::{
    Flow, InputSpec, InputSync, LOCKSTEP_INPUT_WAIT, Mode, Publication, Runtime, RuntimeError,
    ShutdownHandle, SyncEvent, Trigger, monotonic_ns,
};
use interfaces::testing::{TestDomain, runtime, unique_domain};
use interfaces::topic::names;

const MS: u64 = 1_000_000;
const TIMEOUT: Duration = Duration::from_secs(10);

/// What one step saw.
#[derive(Debug, Clone, PartialEq)]
enum Seen {
    Step {
        t: u64,
        /// The base's stamp, age and staleness, if one was met.
        base: Option<(u64, u64, bool)>,
        /// The stamps of the base samples that came with this trigger.
        arrived: Vec<u64>,
        waited_out: bool,
        /// When the step ran.
        at: Instant,
    },
    Silent,
}

impl Seen {
    fn t(&self) -> u64 {
        match self {
            Seen::Step { t, .. } => *t,
            Seen::Silent => u64::MAX,
        }
    }
    fn base(&self) -> Option<(u64, u64, bool)> {
        match self {
            Seen::Step { base, .. } => *base,
            Seen::Silent => None,
        }
    }
}

/// A node running an [`InputSync`] on `sim/clock` with `f1/base` declared
/// as `spec` (none: no input), and the test's publishers.
struct Rig {
    _domain: TestDomain,
    _rt: Runtime,
    clock: Publication<Tick>,
    base: Option<Publication<BaseState>>,
    steps: Receiver<Seen>,
    stop: ShutdownHandle,
    node: Option<std::thread::JoinHandle<()>>,
}

impl Rig {
    fn new(tag: &str, mode: Mode, trigger: Trigger, spec: Option<InputSpec>) -> Rig {
        Rig::with(tag, mode, trigger, spec, None, true)
    }

    fn with(
        tag: &str,
        mode: Mode,
        trigger: Trigger,
        spec: Option<InputSpec>,
        trigger_deadline: Option<Duration>,
        base_publisher: bool,
    ) -> Rig {
        let domain = unique_domain(tag);
        let rt = runtime(&domain.0, "test/publisher", mode);
        let clock = rt.publish(&names::CLOCK.name()).unwrap();
        let base = base_publisher.then(|| rt.publish(&names::BASE.of("f1")).unwrap());
        let (tx, steps) = channel();
        let (ready_tx, ready) = channel();
        let node_domain = domain.0.clone();
        let node = std::thread::spawn(move || {
            let rt = runtime(&node_domain, "f1/node", mode);
            let mut sync = InputSync::new(&rt, &names::CLOCK.name(), trigger).unwrap();
            if let Some(d) = trigger_deadline {
                sync = sync.trigger_deadline(d);
            }
            let base = spec.map(|spec| sync.input(&rt, &names::BASE.of("f1"), spec).unwrap());
            ready_tx.send(rt.shutdown_handle()).unwrap();
            sync.run(&rt, |event| {
                let seen = match event {
                    SyncEvent::Silent => Seen::Silent,
                    SyncEvent::Step(inputs) => Seen::Step {
                        t: inputs.stamp_ns(),
                        base: base
                            .and_then(|b| inputs.sample(b))
                            .map(|s| (s.msg.header.stamp_ns, s.age_ns, s.stale)),
                        arrived: base
                            .map(|b| inputs.arrived(b).map(|m| m.header.stamp_ns).collect())
                            .unwrap_or_default(),
                        waited_out: base.is_some_and(|b| inputs.waited_out(b)),
                        at: Instant::now(),
                    },
                };
                let _ = tx.send(seen);
                Ok::<_, RuntimeError>(Flow::Continue)
            })
            .unwrap();
        });
        let stop = ready.recv_timeout(TIMEOUT).unwrap();
        Rig {
            _domain: domain,
            _rt: rt,
            clock,
            base,
            steps,
            stop,
            node: Some(node),
        }
    }

    fn tick(&mut self, t: u64) {
        let tick = Tick {
            header: Header::new(t),
            step: t / MS,
            period_ns: 33 * MS,
        };
        self.clock.publish(&tick).unwrap();
    }

    fn base(&mut self, t: u64) {
        let base = BaseState::new(
            Header::new(t),
            WheelSpeeds::default(),
            Pose2::IDENTITY,
            BodyVelocity::default(),
        );
        self.base.as_mut().unwrap().publish(&base).unwrap();
    }

    fn next(&self) -> Seen {
        self.steps.recv_timeout(TIMEOUT).expect("no step")
    }

    /// Nothing stepped for `d`.
    fn quiet_for(&self, d: Duration) -> bool {
        self.steps.recv_timeout(d).is_err()
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        self.stop.request();
        if let Some(node) = self.node.take() {
            let _ = node.join();
        }
    }
}

const AGE: Duration = Duration::from_millis(100);

#[test]
fn lockstep_a_late_input_of_the_tick_is_waited_for() {
    let mut rig = Rig::new(
        "late-ls",
        Mode::Lockstep,
        Trigger::Every,
        Some(InputSpec::at_stamp(AGE)),
    );
    rig.base(0);
    rig.tick(0);
    assert_eq!(rig.next().base(), Some((0, 0, false)));
    // Tick 1 first, its base 150 ms later: the step waits for it.
    rig.tick(33 * MS);
    assert!(
        rig.quiet_for(Duration::from_millis(150)),
        "stepped before its base came"
    );
    let sent = Instant::now();
    rig.base(33 * MS);
    let seen = rig.next();
    assert_eq!(seen.base(), Some((33 * MS, 0, false)));
    let Seen::Step { at, waited_out, .. } = seen else {
        panic!()
    };
    assert!(at >= sent && !waited_out);
}

#[test]
fn realtime_a_late_input_is_waited_for_until_its_deadline_after_the_stamp() {
    // A deadline long beside any scheduling delay, so that "waited for it
    // again" (a whole deadline) and "did not" (no wait) stay far apart on a
    // loaded machine.
    let deadline = Duration::from_secs(1);
    let deadline_ns = deadline.as_nanos() as u64;
    let spec = InputSpec::at_stamp(AGE).deadline(deadline);
    let mut rig = Rig::new("late-rt", Mode::Realtime, Trigger::Every, Some(spec));
    // Within the deadline: met.
    let t1 = monotonic_ns();
    rig.tick(t1);
    std::thread::sleep(Duration::from_millis(50));
    rig.base(t1);
    let seen = rig.next();
    assert_eq!(seen.base().map(|b| b.0), Some(t1));
    // Beyond it: the step runs at the deadline without it, and the next
    // trigger is not held up for it again.
    let t2 = monotonic_ns();
    rig.tick(t2);
    let seen = rig.next();
    let Seen::Step {
        at,
        waited_out,
        base,
        ..
    } = seen
    else {
        panic!()
    };
    assert!(waited_out);
    assert_eq!(
        base.map(|b| b.0),
        Some(t1),
        "the older sample is what there is"
    );
    let waited = monotonic_ns() - t2;
    assert!(
        waited >= deadline_ns - 10 * MS,
        "gave up after {} ms",
        waited / MS
    );
    let _ = at;
    let t3 = monotonic_ns();
    rig.tick(t3);
    rig.next();
    assert!(
        monotonic_ns() - t3 < deadline_ns,
        "waited again for an input that did not deliver"
    );
    // It delivers again: waited for again, and met.
    rig.base(t3);
    let t4 = monotonic_ns();
    rig.tick(t4);
    std::thread::sleep(Duration::from_millis(20));
    rig.base(t4);
    let seen = rig.next();
    assert_eq!(seen.base().map(|b| b.0), Some(t4));
}

#[test]
fn lockstep_a_missing_input_costs_one_wait_then_none_until_it_delivers() {
    let mut rig = Rig::new(
        "miss-ls",
        Mode::Lockstep,
        Trigger::Every,
        Some(InputSpec::at_stamp(AGE)),
    );
    let start = Instant::now();
    rig.tick(0);
    let seen = rig.next();
    assert!(start.elapsed() >= LOCKSTEP_INPUT_WAIT, "did not wait");
    assert_eq!(seen.base(), None);
    assert!(matches!(
        seen,
        Seen::Step {
            waited_out: true,
            ..
        }
    ));
    // The stall goes on: later ticks step at once, stale.
    for k in 1..5 {
        let start = Instant::now();
        rig.tick(k * 33 * MS);
        let seen = rig.next();
        assert!(
            start.elapsed() < LOCKSTEP_INPUT_WAIT / 2,
            "waited again at tick {k}"
        );
        assert_eq!(seen.base(), None);
    }
    // It resumes: the next tick with its input simply runs, fresh.
    rig.base(5 * 33 * MS);
    rig.tick(5 * 33 * MS);
    let seen = rig.next();
    assert_eq!(seen.base(), Some((5 * 33 * MS, 0, false)));
    assert!(matches!(
        seen,
        Seen::Step {
            waited_out: false,
            ..
        }
    ));
    // And is waited for again.
    rig.tick(6 * 33 * MS);
    assert!(rig.quiet_for(Duration::from_millis(100)));
    rig.base(6 * 33 * MS);
    assert_eq!(rig.next().base(), Some((6 * 33 * MS, 0, false)));
}

#[test]
fn a_sample_older_than_its_max_age_is_stale_in_both_modes() {
    for mode in [Mode::Lockstep, Mode::Realtime] {
        let mut rig = Rig::new("stale", mode, Trigger::Every, Some(InputSpec::newest(AGE)));
        rig.base(1_000 * MS);
        rig.tick(1_050 * MS);
        assert_eq!(
            rig.next().base(),
            Some((1_000 * MS, 50 * MS, false)),
            "{mode:?}"
        );
        rig.tick(1_100 * MS);
        assert_eq!(
            rig.next().base(),
            Some((1_000 * MS, 100 * MS, false)),
            "{mode:?}"
        );
        rig.tick(1_150 * MS);
        assert_eq!(
            rig.next().base(),
            Some((1_000 * MS, 150 * MS, true)),
            "{mode:?}"
        );
    }
}

#[test]
fn samples_out_of_order_are_met_by_stamp_and_later_ones_wait_for_their_trigger() {
    for mode in [Mode::Lockstep, Mode::Realtime] {
        let spec = InputSpec::newest(AGE).stream();
        let mut rig = Rig::new("order", mode, Trigger::Every, Some(spec));
        for s in [30, 10, 20] {
            rig.base(s * MS);
        }
        rig.tick(20 * MS);
        let seen = rig.next();
        assert_eq!(seen.base(), Some((20 * MS, 0, false)), "{mode:?}");
        let Seen::Step { arrived, .. } = seen else {
            panic!()
        };
        assert_eq!(arrived, [10 * MS, 20 * MS], "{mode:?}");
        rig.tick(30 * MS);
        let seen = rig.next();
        assert_eq!(seen.base(), Some((30 * MS, 0, false)), "{mode:?}");
        // A sample older than the one met comes late: it does not replace
        // it, but a stream sees it.
        rig.base(25 * MS);
        rig.tick(40 * MS);
        let seen = rig.next();
        assert_eq!(seen.base(), Some((30 * MS, 10 * MS, false)), "{mode:?}");
        let Seen::Step { arrived, .. } = seen else {
            panic!()
        };
        assert_eq!(arrived, [25 * MS], "{mode:?}");
    }
}

#[test]
fn a_trigger_without_inputs_steps_at_once_every_trigger_or_the_newest() {
    for mode in [Mode::Lockstep, Mode::Realtime] {
        let mut rig = Rig::new("bare", mode, Trigger::Every, None);
        for k in 1..=3 {
            rig.tick(k * MS);
        }
        let ts: Vec<u64> = (0..3).map(|_| rig.next().t()).collect();
        assert_eq!(ts, [MS, 2 * MS, 3 * MS], "{mode:?}");
        // An input never published, not waited for: met as nothing.
        let mut rig = Rig::new("none", mode, Trigger::Every, Some(InputSpec::newest(AGE)));
        rig.tick(MS);
        assert_eq!(rig.next().base(), None, "{mode:?}");
    }
    // Newest: of a burst queued while the node was busy, the newest only.
    let mut rig = Rig::new(
        "newest",
        Mode::Lockstep,
        Trigger::Newest,
        Some(InputSpec::at_stamp(AGE)),
    );
    rig.tick(MS);
    std::thread::sleep(Duration::from_millis(100));
    rig.tick(2 * MS);
    rig.tick(3 * MS);
    rig.base(3 * MS);
    let first = rig.next();
    assert_eq!(first.t(), MS);
    // Its input skipped t = 1 ms (the next came for 3 ms): met as nothing.
    assert_eq!(first.base(), None);
    let second = rig.next();
    assert_eq!(
        (second.t(), second.base()),
        (3 * MS, Some((3 * MS, 0, false)))
    );
    assert!(
        rig.quiet_for(Duration::from_millis(100)),
        "stepped on an older trigger"
    );
}

#[test]
fn an_optional_input_without_a_publisher_is_not_waited_for() {
    let rig = Rig::with(
        "opt",
        Mode::Lockstep,
        Trigger::Every,
        Some(InputSpec::optional(AGE)),
        None,
        false,
    );
    let mut rig = rig;
    let start = Instant::now();
    rig.tick(MS);
    let seen = rig.next();
    assert!(start.elapsed() < LOCKSTEP_INPUT_WAIT / 2);
    assert!(matches!(
        seen,
        Seen::Step {
            base: None,
            waited_out: false,
            ..
        }
    ));
}

#[test]
fn realtime_after_a_stall_the_next_trigger_with_fresh_inputs_simply_runs() {
    let spec = InputSpec::at_stamp(AGE).deadline(Duration::from_millis(200));
    let trigger_deadline = Some(Duration::from_millis(300));
    let mut rig = Rig::with(
        "stall-rt",
        Mode::Realtime,
        Trigger::Newest,
        Some(spec),
        trigger_deadline,
        true,
    );
    // The node stalled: the trigger it finds stamped a second ago is past
    // its input's deadline already, so nothing is waited for.
    let old = monotonic_ns() - 1_000 * MS;
    let start = Instant::now();
    rig.tick(old);
    let seen = rig.next();
    assert!(
        start.elapsed() < Duration::from_millis(150),
        "waited for a past deadline"
    );
    assert_eq!((seen.t(), seen.base()), (old, None));
    // The stack stalls: a trigger silent for its deadline is reported.
    assert_eq!(rig.next(), Seen::Silent);
    // Both resume: the next trigger with its input runs, met and fresh.
    let t = monotonic_ns();
    rig.base(t);
    rig.tick(t);
    let seen = rig.next();
    assert_eq!(seen.base().map(|b| (b.0, b.2)), Some((t, false)));
}

#[test]
fn a_trigger_that_goes_back_forgets_the_samples_of_the_old_run() {
    let mut rig = Rig::new(
        "restart",
        Mode::Lockstep,
        Trigger::Every,
        Some(InputSpec::newest(AGE)),
    );
    rig.base(100 * MS);
    rig.base(200 * MS);
    rig.tick(100 * MS);
    assert_eq!(rig.next().base().map(|b| b.0), Some(100 * MS));
    // The clock's source restarted at 0: the old run's 200 ms sample is gone.
    rig.base(0);
    rig.tick(0);
    assert_eq!(rig.next().base().map(|b| b.0), Some(0));
    rig.tick(250 * MS);
    assert_eq!(rig.next().base().map(|b| b.0), Some(0));
}
