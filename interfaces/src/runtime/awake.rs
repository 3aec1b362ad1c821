//! Time a process spent running, for the deadlines of lockstep waits.
//!
//! A lockstep wait (the simulator for the commands of a step, a stage for an
//! input of its tick) is bounded so that a dead peer cannot hang the stack.
//! Measured on the monotonic clock alone, the bound also counts time the
//! waiting process was not running at all: stopped (SIGSTOP, a debugger),
//! or frozen with its machine. A simulator stopped for 2 s would then blame
//! every controller for being late although none was, and the recording
//! would change with it.
//!
//! So the wait's time is counted in slices: the waiter looks often (every few
//! milliseconds), and a slice far longer than that means it did not run in
//! between; such a slice is not counted. Why not another clock: none stops
//! while a process is stopped but advances while it sleeps in a wait.
//! `CLOCK_BOOTTIME` and `CLOCK_MONOTONIC` both run on through SIGSTOP (they
//! differ only over a system suspend), and the process's CPU clock stands
//! still in the wait itself. A SIGCONT handler would see a stop signal only,
//! not a process the machine did not schedule for a second.

use std::time::{Duration, Instant};

/// A slice longer than this means the waiter did not run: the lockstep
/// waits look at least every 5 ms, and even a loaded machine schedules a
/// runnable process well within this.
pub const STALL_SLICE: Duration = Duration::from_millis(100);

/// Time spent waiting while this process ran, from [`AwakeTimer::start`].
#[derive(Debug, Clone, Copy)]
pub struct AwakeTimer {
    last: Instant,
    awake: Duration,
    stalled: Duration,
}

impl AwakeTimer {
    /// Starts counting now.
    pub fn start() -> AwakeTimer {
        AwakeTimer::start_at(Instant::now())
    }

    fn start_at(now: Instant) -> AwakeTimer {
        AwakeTimer {
            last: now,
            awake: Duration::ZERO,
            stalled: Duration::ZERO,
        }
    }

    /// The time counted so far: since the start, less every slice between two
    /// looks longer than [`STALL_SLICE`]. Call it often (each look is a slice).
    pub fn elapsed(&mut self) -> Duration {
        self.observe(Instant::now())
    }

    fn observe(&mut self, now: Instant) -> Duration {
        let slice = now.saturating_duration_since(self.last);
        self.last = now;
        if slice > STALL_SLICE {
            self.stalled += slice;
        } else {
            self.awake += slice;
        }
        self.awake
    }

    /// The time not counted: how long the waiter did not run.
    pub fn stalled(&self) -> Duration {
        self.stalled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_count_until_one_is_a_stall() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut timer = AwakeTimer::start_at(t0);
        for k in 1..=10 {
            assert_eq!(timer.observe(t0 + ms(5 * k)), ms(5 * k));
        }
        // Stopped for 2 s between two looks: not counted.
        assert_eq!(timer.observe(t0 + ms(2050)), ms(50));
        assert_eq!(timer.stalled(), ms(2000));
        // Running again: counted again.
        assert_eq!(timer.observe(t0 + ms(2055)), ms(55));
        // A look within the slice bound is time waited, however it came.
        assert_eq!(timer.observe(t0 + ms(2155)), ms(155));
        assert_eq!(timer.stalled(), ms(2000));
    }
}
