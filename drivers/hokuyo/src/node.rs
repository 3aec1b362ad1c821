//! The `hokuyo` node: `{robot}/scan` from the device state machine, with
//! stale-data reporting (docs/architecture.md §2, §7; docs/protocols.md §4.1 #1: an
//! explicit "laser stale" state).
//!
//! One thread: the run loop wakes every millisecond, and each wake lets the
//! device block for at most [`POLL_BLOCK`] on its link, so a signal ends the
//! node within that (or within a connect attempt, bounded by the reply
//! timeouts). A scan is published the moment its frame is decoded, stamped
//! with the time of beam 0 on the host's monotonic clock.
//!
//! Safe action on stale input: publish nothing. A consumer sees no fresh
//! `{robot}/scan` (its own deadline fires), and this node logs the staleness
//! once per episode and counts it.

use std::time::Duration;

use interfaces::msg::{Header, LaserScan};
use interfaces::runtime::{
    Flow, LoopError, LoopExit, LoopSpec, Runtime, RuntimeError, monotonic_ns,
};
use interfaces::topic::names;

use crate::codec::{Distance, SensorParams};
use crate::device::{Device, Poll, Scan};
use crate::params::{HokuyoParams, ParamsError};
use crate::transport::Connector;

/// Longest time one wake of the loop blocks on the link.
pub const POLL_BLOCK: Duration = Duration::from_millis(20);

#[derive(Debug, thiserror::Error)]
pub enum HokuyoNodeError {
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("invalid parameters: {0}")]
    Params(#[from] ParamsError),
}

/// Runs the driver for `robot` until a signal; stops the stream on exit.
pub fn run(rt: &Runtime, params: &HokuyoParams, robot: &str) -> Result<LoopExit, HokuyoNodeError> {
    params.validate()?;
    let endpoint = params.endpoint()?;
    let device = Device::new(endpoint, params.device_config(), monotonic_ns);
    run_device(rt, device, robot, Duration::from_millis(params.stale_ms))
}

/// The loop, for any link.
pub fn run_device<C: Connector>(
    rt: &Runtime,
    mut device: Device<C>,
    robot: &str,
    stale_after: Duration,
) -> Result<LoopExit, HokuyoNodeError> {
    let mut port = rt.publish(&names::SCAN.of(robot))?;
    let mut message = Box::new(LaserScan::empty());
    let mut stale = StaleMonitor::new(stale_after.as_nanos() as u64, monotonic_ns());
    rt.ready();
    let exit = rt.run_loop(
        LoopSpec::new().interval(Duration::from_millis(1)),
        |_wake| {
            if device.poll(POLL_BLOCK) == Poll::Scan
                && let Some(params) = device.params()
            {
                fill_laser_scan(device.scan(), params, &mut message);
                port.publish(&message)?;
                if let Some(gap_ns) = stale.fresh(monotonic_ns()) {
                    tracing::info!("fresh scans again after {} ms", gap_ns / 1_000_000);
                }
            }
            if let Some(age_ns) = stale.check(monotonic_ns()) {
                tracing::warn!(
                    "laser stale: no fresh scan for {} ms (stale episodes: {}); publishing nothing",
                    age_ns / 1_000_000,
                    stale.episodes()
                );
            }
            Ok::<_, RuntimeError>(Flow::Continue)
        },
    );
    device.stop();
    let stats = device.stats();
    tracing::info!("stopped; {stats:?}, stale episodes {}", stale.episodes());
    exit.map_err(|e| match e {
        LoopError::Runtime(e) | LoopError::Node(e) => HokuyoNodeError::Runtime(e),
    })
}

/// Fills a `LaserScan` from a decoded scan: beam `i` at step
/// `first + i·cluster` (§1.8), values below DMIN (error codes, §1.9) and
/// above DMAX invalid. Ranges in the laser frame, metres.
pub fn fill_laser_scan(scan: &Scan, params: &SensorParams, out: &mut LaserScan) {
    let cluster = scan.cluster.max(1);
    let beams = scan.values.len().min(LaserScan::MAX_BEAMS);
    out.header = Header::new(scan.stamp_ns);
    out.angle_min_rad = params.step_angle_rad(scan.first_step);
    out.angle_increment_rad =
        f64::from(cluster) * std::f64::consts::TAU / f64::from(params.ares.max(1));
    out.range_min_m = f64::from(params.dmin_mm) / 1000.0;
    out.range_max_m = f64::from(params.dmax_mm) / 1000.0;
    out.time_increment_s = f64::from(cluster) * params.step_ns() * 1e-9;
    out.scan_period_s = params.scan_period_ns() as f64 * 1e-9 * f64::from(scan.every.max(1));
    let _ = out.set_len(beams);
    for (i, &value) in scan.values.iter().take(beams).enumerate() {
        let _ = match Distance::classify(value, params) {
            Distance::Range { mm } => out.set(i, mm as f32 / 1000.0, true),
            // "No object" (code 1) and beyond DMAX: nothing there within range.
            Distance::Error { code: 1 } | Distance::TooFar { .. } => out.set_clear(i),
            Distance::Error { .. } => out.set(i, 0.0, false),
        };
    }
}

/// Tracks whether fresh scans keep coming: stale after `deadline_ns` without
/// one, reported once per episode.
#[derive(Debug, Clone)]
pub struct StaleMonitor {
    deadline_ns: u64,
    last_fresh_ns: u64,
    reported: bool,
    episodes: u64,
}

impl StaleMonitor {
    /// `start_ns`: the deadline runs from here until the first scan.
    pub fn new(deadline_ns: u64, start_ns: u64) -> Self {
        StaleMonitor {
            deadline_ns,
            last_fresh_ns: start_ns,
            reported: false,
            episodes: 0,
        }
    }

    /// A fresh scan was published at `now_ns`; if it ends a stale episode,
    /// the length of the gap.
    pub fn fresh(&mut self, now_ns: u64) -> Option<u64> {
        let gap = now_ns.saturating_sub(self.last_fresh_ns);
        self.last_fresh_ns = now_ns;
        std::mem::replace(&mut self.reported, false).then_some(gap)
    }

    /// At `now_ns`: the age of the newest scan when a stale episode begins.
    pub fn check(&mut self, now_ns: u64) -> Option<u64> {
        let age = now_ns.saturating_sub(self.last_fresh_ns);
        if age > self.deadline_ns && !self.reported {
            self.reported = true;
            self.episodes += 1;
            return Some(age);
        }
        None
    }

    pub fn is_stale(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_fresh_ns) > self.deadline_ns
    }

    /// Stale episodes so far.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn utm30lx() -> SensorParams {
        SensorParams {
            model: "UTM-30LX".into(),
            dmin_mm: 23,
            dmax_mm: 60_000,
            ares: 1440,
            amin: 0,
            amax: 1080,
            afrt: 540,
            scan_rpm: 2400,
        }
    }

    #[test]
    fn a_full_scan_maps_to_the_laser_frame_and_error_codes_are_invalid() {
        let mut values = vec![1500u32; 1081];
        values[0] = 1; // no object
        values[540] = 2000;
        values[1080] = 70_000; // beyond DMAX
        let scan = Scan {
            stamp_ns: 42,
            first_step: 0,
            cluster: 1,
            every: 1,
            values,
            ..Scan::default()
        };
        let mut out = LaserScan::empty();
        fill_laser_scan(&scan, &utm30lx(), &mut out);
        assert_eq!(out.len(), 1081);
        assert_eq!(out.header.stamp_ns, 42);
        assert!((out.angle_min_rad + 135f64.to_radians()).abs() < 1e-12);
        assert!((out.angle_rad(540)).abs() < 1e-12);
        assert!((out.angle_rad(1080) - 135f64.to_radians()).abs() < 1e-9);
        assert_eq!(out.range_m(0), None);
        assert_eq!(out.range_m(1), Some(1.5));
        assert_eq!(out.range_m(540), Some(2.0));
        assert_eq!(out.range_m(1080), None);
        assert!((out.scan_period_s - 0.025).abs() < 1e-12);
        assert!((out.time_increment_s - 0.025 / 1440.0).abs() < 1e-12);
        assert!((out.range_min_m - 0.023).abs() < 1e-12);
    }

    #[test]
    fn staleness_is_reported_once_per_episode() {
        let ms = 1_000_000;
        let mut monitor = StaleMonitor::new(100 * ms, 0);
        assert_eq!(monitor.check(50 * ms), None);
        assert_eq!(monitor.check(101 * ms), Some(101 * ms));
        assert_eq!(monitor.check(300 * ms), None, "reported once");
        assert!(monitor.is_stale(300 * ms));
        assert_eq!(monitor.fresh(310 * ms), Some(310 * ms));
        assert!(!monitor.is_stale(320 * ms));
        assert_eq!(monitor.fresh(335 * ms), None);
        assert_eq!(monitor.check(500 * ms), Some(165 * ms));
        assert_eq!(monitor.episodes(), 2);
    }
}
