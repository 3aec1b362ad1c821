//! What a node crate's tests need to run its process over real iceoryx2 in one
//! test binary (feature `test-support`, a dev-dependency only): a domain of the
//! test's own, runtimes in it, robots to place, and waiting on a condition with
//! a deadline instead of sleeping.
//!
//! Setup failures here are test failures, so these helpers panic.

#![allow(clippy::expect_used)]

use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use crate::robot_model::{DiffDrive, VelocityLimits};
use crate::runtime::{Domain, Mode, RealtimeSettings, RobotInfo, Runtime, RuntimeConfig};

/// A domain no other test uses; its shared memory is removed when it drops
/// (declare it first in a test, so it drops last).
pub struct TestDomain(pub Domain);

impl Drop for TestDomain {
    fn drop(&mut self) {
        let _ = self.0.remove_resources();
    }
}

/// A fresh domain named after this process, `tag` and a counter, so tests
/// running in parallel (and other test binaries) never meet.
pub fn unique_domain(tag: &str) -> TestDomain {
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    TestDomain(
        Domain::new(&format!("t{}-{tag}-{n}", std::process::id()))
            .expect("a test domain name is valid"),
    )
}

/// A runtime named `name` in `domain`, with default real-time settings.
pub fn runtime(domain: &Domain, name: &str, mode: Mode) -> Runtime {
    Runtime::start(RuntimeConfig {
        name: name.to_owned(),
        domain: domain.clone(),
        mode,
        realtime: RealtimeSettings::default(),
    })
    .expect("the test runtime starts")
}

/// A lockstep runtime: what a node test drives tick by tick.
pub fn lockstep_runtime(domain: &Domain, name: &str) -> Runtime {
    runtime(domain, name, Mode::Lockstep)
}

/// A robot of track `track_m` with modest limits (−0.5 … 1.0 m/s, 2 rad/s) and
/// a 0.35 m radius.
pub fn robot(name: &str, track_m: f64) -> RobotInfo {
    RobotInfo {
        name: name.to_owned(),
        drive: DiffDrive::new(track_m).expect("a positive track"),
        limits: VelocityLimits::new(-0.5, 1.0, 2.0).expect("valid limits"),
        radius_m: 0.35,
    }
}

/// Polls `condition` until it holds or `timeout` passes; the timeout is only a
/// failure bound, never a waited-for time. The poll period starts at 100 µs (a
/// node's answer is seen at once) and doubles up to 5 ms (a long wait costs the
/// machine little).
pub fn wait_until(timeout: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    let mut period = Duration::from_micros(100);
    loop {
        if condition() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(period);
        period = (period * 2).min(Duration::from_millis(5));
    }
}
