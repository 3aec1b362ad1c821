//! The control tick on a robot. In simulation the simulator publishes
//! `sim/clock`, one tick per step, and every stage runs once per tick (docs/architecture.md §3).
//! On a robot nothing steps the world, so this process is the one tick source:
//! a tick every Ts of the monotonic clock, stamped with the time it is due
//! (not when the process happened to wake), so stages see a steady period.
//!
//! # Ports
//!
//! Node kind `clock`, one per robot stack (docs/architecture.md §3):
//!
//! | | topic | type |
//! |---|---|---|
//! | in | the monotonic clock, every `period_s` | — |
//! | out | `sim/clock` | [`Tick`](interfaces::msg::Tick) |

pub mod node;

use serde::{Deserialize, Serialize};

/// Parameters of the clock node.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClockParams {
    /// Ts, the control period (s): Table 5.1's 33.3 ms by default.
    pub period_s: f64,
}

impl Default for ClockParams {
    fn default() -> Self {
        ClockParams { period_s: 0.0333 }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("period_s must be in [0.001, 10], got {0}")]
    Period(f64),
}

impl ClockParams {
    pub fn validate(&self) -> Result<(), ParamsError> {
        if !(0.001..=10.0).contains(&self.period_s) {
            return Err(ParamsError::Period(self.period_s));
        }
        Ok(())
    }

    pub fn period_ns(&self) -> u64 {
        (self.period_s * 1e9).round() as u64
    }
}

/// Tick k of a clock started at `start_ns`: due at `start_ns + k · period_ns`.
/// Returns the step and its due time for a wake at `now_ns`: the newest tick
/// due by then, so a late wake skips ticks rather than bunching them.
pub fn due_tick(start_ns: u64, period_ns: u64, now_ns: u64) -> (u64, u64) {
    let k = now_ns.saturating_sub(start_ns) / period_ns.max(1);
    (k, start_ns + k * period_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_wake_gets_the_newest_due_tick_not_a_burst() {
        assert_eq!(due_tick(1_000, 100, 1_000), (0, 1_000));
        assert_eq!(due_tick(1_000, 100, 1_099), (0, 1_000));
        assert_eq!(due_tick(1_000, 100, 1_100), (1, 1_100));
        assert_eq!(due_tick(1_000, 100, 1_750), (7, 1_700));
        assert_eq!(due_tick(1_000, 100, 10), (0, 1_000));
    }

    #[test]
    fn the_period_is_validated() {
        assert!(ClockParams::default().validate().is_ok());
        assert_eq!(ClockParams::default().period_ns(), 33_300_000);
        for bad in [0.0, -1.0, f64::NAN, 11.0] {
            assert!(ClockParams { period_s: bad }.validate().is_err(), "{bad}");
        }
    }
}
