//! The stack clock. Nodes take time from here, never from `Instant::now()`
//! (docs/architecture.md §3): on a robot it is the monotonic clock; in lockstep simulation it is
//! the simulator's clock, advanced by the ticks it publishes, so a recording does
//! not depend on how fast the machine ran.

use std::cell::Cell;

/// Where a process's notion of "now" comes from.
#[derive(Debug)]
pub enum Clock {
    /// `CLOCK_MONOTONIC`, in ns.
    Monotonic,
    /// The stack's tick: the time of validity of the newest tick observed.
    Stack { now_ns: Cell<u64> },
}

impl Clock {
    pub fn stack() -> Clock {
        Clock::Stack {
            now_ns: Cell::new(0),
        }
    }

    /// Now, in ns on this clock.
    pub fn now_ns(&self) -> u64 {
        match self {
            Clock::Monotonic => monotonic_ns(),
            Clock::Stack { now_ns } => now_ns.get(),
        }
    }

    /// Tells a stack clock that the stack reached `stamp_ns` (a tick's time of
    /// validity). Time never runs backwards: an older stamp is ignored. A
    /// monotonic clock ignores ticks.
    pub fn observe(&self, stamp_ns: u64) {
        if let Clock::Stack { now_ns } = self
            && stamp_ns > now_ns.get()
        {
            now_ns.set(stamp_ns);
        }
    }

    pub fn is_stack(&self) -> bool {
        matches!(self, Clock::Stack { .. })
    }
}

/// `CLOCK_MONOTONIC` in ns (0 if the call failed, which POSIX rules out for this
/// clock).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists
    // on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// Age of a sample stamped `stamp_ns` at `now_ns`; a sample from the future
/// (clock skew between hosts) has age 0.
pub fn age_ns(now_ns: u64, stamp_ns: u64) -> u64 {
    now_ns.saturating_sub(stamp_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stack_clock_follows_ticks_and_never_runs_backwards() {
        let clock = Clock::stack();
        assert_eq!(clock.now_ns(), 0);
        clock.observe(33_300_000);
        assert_eq!(clock.now_ns(), 33_300_000);
        clock.observe(1_000);
        assert_eq!(clock.now_ns(), 33_300_000);
    }

    #[test]
    fn monotonic_clock_advances() {
        let clock = Clock::Monotonic;
        let a = clock.now_ns();
        let b = clock.now_ns();
        assert!(a > 0 && b >= a);
        clock.observe(0); // ignored
        assert!(clock.now_ns() >= b);
    }

    #[test]
    fn age_saturates_for_future_stamps() {
        assert_eq!(age_ns(10, 4), 6);
        assert_eq!(age_ns(4, 10), 0);
    }
}
