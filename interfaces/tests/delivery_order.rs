//! The "delivery lag" of issue 19, reproduced over real iceoryx2 ports (a
//! domain of its own): a lockstep stage sometimes did not see a sample that
//! the simulator had published before the tick it was stepping on.
//!
//! The publisher thread plays the simulator: for k = 1, 2, … it publishes
//! `f1/base` stamped k, then `sim/clock` stamped k, then waits until the
//! reader has handled tick k (a handshake, as the simulator waits for the
//! commands of step k). The reader plays a stage and spins, reading the two
//! topics in one of two orders:
//!
//! - trigger first (what [`interfaces::runtime::InputSync`] does, and what the
//!   estimator always did): take the ticks, then drain the base. Every base
//!   published before a tick taken is then visible: a sample is visible to a
//!   subscriber once its publisher's `send` returned (the index is pushed on
//!   the connection's queue with release ordering, popped with acquire), and
//!   the reader's taking the tick happens after the publisher's sending it,
//!   which happens after its sending the base. No lag, ever.
//! - input first (what the reconstructor did before the bounded waits came:
//!   drain the base at the top of every wake, then take the estimates): the
//!   base of step k and its trigger can both be published between the two
//!   reads, and the stage then steps on tick k without the base of tick k.
//!   That is the lag: our read order, not iceoryx2's visibility.
//!
//! The first is a test that fails on a single miss; the second is ignored by
//! default (it counts a race, so how often it shows depends on the machine),
//! and run with `--ignored` it prints how many rounds missed.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use interfaces::geometry::Pose2;
use interfaces::msg::{BaseState, Header, Tick};
use interfaces::robot_model::{BodyVelocity, WheelSpeeds};
use interfaces::runtime::{Domain, Mode, RealtimeSettings, Runtime, RuntimeConfig};
use interfaces::topic::names;

const ROUNDS: u64 = 20_000;
const TIMEOUT: Duration = Duration::from_secs(120);

struct TestDomain(Domain);
impl Drop for TestDomain {
    fn drop(&mut self) {
        let _ = self.0.remove_resources();
    }
}

fn runtime(domain: &Domain, name: &str) -> Runtime {
    Runtime::start(RuntimeConfig {
        name: name.to_owned(),
        domain: domain.clone(),
        mode: Mode::Lockstep,
        realtime: RealtimeSettings::default(),
    })
    .unwrap()
}

fn base(k: u64) -> BaseState {
    BaseState::new(
        Header::new(k),
        WheelSpeeds::default(),
        Pose2::IDENTITY,
        BodyVelocity::default(),
    )
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ReadOrder {
    TriggerFirst,
    InputFirst,
}

/// Rounds in which the reader took tick k while the newest base it had
/// read was older than k.
fn misses(tag: &str, order: ReadOrder) -> u64 {
    let domain = TestDomain(Domain::new(&format!("t{}-{tag}", std::process::id())).unwrap());
    let reader_rt = runtime(&domain.0, "f1/reader");
    // Subscribers first, so that no sample is published before they exist.
    let clock = reader_rt.subscribe(&names::CLOCK.name()).unwrap();
    let bases = reader_rt.subscribe(&names::BASE.of("f1")).unwrap();
    let handled = Arc::new(AtomicU64::new(0));
    let publisher = {
        let (domain, handled) = (domain.0.clone(), handled.clone());
        std::thread::spawn(move || {
            let rt = runtime(&domain, "sim");
            let mut base_out = rt.publish(&names::BASE.of("f1")).unwrap();
            let mut clock_out = rt.publish(&names::CLOCK.name()).unwrap();
            let start = Instant::now();
            for k in 1..=ROUNDS {
                base_out.publish(&base(k)).unwrap();
                clock_out
                    .publish(&Tick {
                        header: Header::new(k),
                        step: k,
                        period_ns: 1,
                    })
                    .unwrap();
                while handled.load(Ordering::Acquire) < k {
                    assert!(start.elapsed() < TIMEOUT, "the reader stopped at {k}");
                    std::thread::yield_now();
                }
            }
        })
    };

    let start = Instant::now();
    let (mut newest_base, mut missed) = (0u64, 0u64);
    let drain_bases = |newest: &mut u64| {
        bases
            .for_each(|b| *newest = (*newest).max(b.header.stamp_ns))
            .unwrap();
    };
    loop {
        assert!(start.elapsed() < TIMEOUT, "the publisher stopped");
        if order == ReadOrder::InputFirst {
            drain_bases(&mut newest_base);
        }
        let Some(tick) = clock.latest().unwrap() else {
            std::hint::spin_loop();
            continue;
        };
        let k = tick.header.stamp_ns;
        if order == ReadOrder::TriggerFirst {
            drain_bases(&mut newest_base);
        }
        if newest_base < k {
            missed += 1;
        }
        // Catch up before the next step, so that each round starts even.
        drain_bases(&mut newest_base);
        assert_eq!(newest_base, k, "the base of tick {k} never came");
        handled.store(k, Ordering::Release);
        if k == ROUNDS {
            break;
        }
    }
    publisher.join().unwrap();
    missed
}

#[test]
fn a_sample_published_before_the_trigger_is_visible_once_the_trigger_is() {
    let missed = misses("trigger-first", ReadOrder::TriggerFirst);
    assert_eq!(
        missed, 0,
        "{missed} of {ROUNDS} ticks came without their base"
    );
}

/// A race, so not a default test: run with `--ignored --nocapture`.
#[test]
#[ignore]
fn reading_the_input_before_the_trigger_misses_samples_of_the_trigger() {
    let missed = misses("input-first", ReadOrder::InputFirst);
    println!("input first: {missed} of {ROUNDS} ticks came without their base");
    assert!(missed > 0, "the race did not show in {ROUNDS} rounds");
}
