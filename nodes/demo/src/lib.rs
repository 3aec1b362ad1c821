//! Two tiny nodes that prove the spine end to end before the real nodes exist:
//! a `ticker` that publishes a [`Stamp`] at a fixed rate and a `relay` that
//! receives stamps, adds itself to their path and forwards them. Chained, they
//! show in every received message which process (by pid) carried it, so a test
//! can see a restarted relay from the data alone.
//!
//! `lib.rs` is the logic (no IPC); `node.rs` is the glue.
//!
//! # Ports
//!
//! | node kind | in | out |
//! |---|---|---|
//! | `ticker` | its interval (`rate_hz`) | the `output` topic, [`Stamp`] |
//! | `relay` | the `input` topic, [`Stamp`] | the `output` topic, [`Stamp`] |

pub mod node;

use interfaces::ZeroCopySend;
use interfaces::msg::{Header, Message};
use serde::{Deserialize, Serialize};

/// The demo's message: a tick stamped by every process it passes through.
#[derive(Debug, Clone, Copy, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("echelon/demo/Stamp/v1")]
pub struct Stamp {
    pub header: Header,
    /// The ticker's label (tells two stacks apart in tests).
    pub label: u32,
    /// How many relays forwarded it.
    pub hops: u32,
    /// `path_pids[0]` is the ticker's pid, `path_pids[k]` the pid of relay hop k.
    pub path_pids: [u32; Stamp::MAX_PATH],
    /// The ticker's sequence number of this stamp.
    pub origin_seq: u64,
    /// Time of validity at the ticker, ns.
    pub origin_stamp_ns: u64,
}

const _: () = assert!(std::mem::size_of::<Stamp>() == 48 + 8 + 32 + 16);

impl Stamp {
    pub const MAX_PATH: usize = 8;

    /// A fresh stamp from a ticker.
    pub fn originate(label: u32, pid: u32, seq: u64, stamp_ns: u64) -> Stamp {
        let mut path_pids = [0; Stamp::MAX_PATH];
        path_pids[0] = pid;
        Stamp {
            header: Header {
                stamp_ns,
                ..Header::EMPTY
            },
            label,
            hops: 0,
            path_pids,
            origin_seq: seq,
            origin_stamp_ns: stamp_ns,
        }
    }

    /// The stamp as forwarded by relay `pid`: one more hop on its path. Past
    /// [`Stamp::MAX_PATH`] the hop is counted but the pid is not recorded.
    pub fn relayed(&self, pid: u32) -> Stamp {
        let mut next = *self;
        next.hops = self.hops.saturating_add(1);
        if let Some(slot) = next.path_pids.get_mut(next.hops as usize) {
            *slot = pid;
        }
        next
    }
}

impl Message for Stamp {
    const TYPE_NAME: &'static str = "echelon/demo/Stamp/v1";
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

/// Parameters of the `ticker` node.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TickerParams {
    /// Publication rate, Hz (> 0, ≤ 10 kHz).
    pub rate_hz: f64,
    /// Output topic.
    #[serde(default = "default_ticker_output")]
    pub output: String,
    /// Label carried by every stamp.
    #[serde(default)]
    pub label: u32,
    /// Fault injection: keep running through SIGINT/SIGTERM, so the launcher's
    /// escalation to SIGKILL can be exercised.
    #[serde(default)]
    pub ignore_sigint: bool,
    /// Fault injection: fail (exit non-zero) after this many stamps, so restart
    /// policies can be exercised.
    #[serde(default)]
    pub fail_after_stamps: Option<u64>,
    /// Fault injection: never report ready, so the launcher's ready timeout can
    /// be exercised.
    #[serde(default)]
    pub never_ready: bool,
}

fn default_ticker_output() -> String {
    "demo/ticks".to_owned()
}

/// Parameters of the `relay` node.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RelayParams {
    pub input: String,
    pub output: String,
    /// In real-time mode: the input is stale after this long without a stamp
    /// (the relay then logs it; a controller would command a stop).
    #[serde(default = "default_deadline_ms")]
    pub deadline_ms: u64,
}

fn default_deadline_ms() -> u64 {
    500
}

#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    #[error("fault injected: failing after {0} stamps (fail_after_stamps)")]
    InjectedFailure(u64),
    #[error("rate_hz must be in (0, 10000], got {0}")]
    Rate(f64),
    #[error("input and output must differ (both {0:?})")]
    Loop(String),
}

impl TickerParams {
    pub fn validate(&self) -> Result<(), ParamsError> {
        if self.rate_hz > 0.0 && self.rate_hz <= 10_000.0 {
            Ok(())
        } else {
            Err(ParamsError::Rate(self.rate_hz))
        }
    }
}

impl RelayParams {
    pub fn validate(&self) -> Result<(), ParamsError> {
        if self.input == self.output {
            Err(ParamsError::Loop(self.input.clone()))
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn relaying_records_each_hop() {
        let s = Stamp::originate(7, 100, 3, 1_000);
        let a = s.relayed(200);
        let b = a.relayed(300);
        assert_eq!(
            (b.hops, b.path_pids[0], b.path_pids[1], b.path_pids[2]),
            (2, 100, 200, 300)
        );
        assert_eq!((b.label, b.origin_seq, b.origin_stamp_ns), (7, 3, 1_000));
    }

    #[test]
    fn a_long_path_counts_hops_without_overflowing() {
        let mut s = Stamp::originate(0, 1, 0, 0);
        for pid in 0..20 {
            s = s.relayed(pid);
        }
        assert_eq!(s.hops, 20);
        assert_eq!(
            s.path_pids[Stamp::MAX_PATH - 1],
            (Stamp::MAX_PATH - 2) as u32
        );
    }

    #[test]
    fn params_reject_what_cannot_run() {
        let bad: TickerParams = toml::from_str("rate_hz = 0.0").unwrap();
        assert!(bad.validate().is_err());
        let unknown = toml::from_str::<TickerParams>("rate_hz = 1.0\nrate = 2");
        assert!(unknown.unwrap_err().to_string().contains("rate"));
        let looped: RelayParams = toml::from_str("input = 'a'\noutput = 'a'").unwrap();
        assert!(looped.validate().is_err());
    }
}
