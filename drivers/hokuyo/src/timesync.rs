//! From the sensor's 24-bit millisecond clock to the host's monotonic clock
//! (docs/protocols.md §1.10, §5 item 5). Pure: the host times are given.
//!
//! - **Unwrap**: the time stamp is a 24-bit ms counter taken at step 0 that
//!   wraps every ≈4.66 h; the masked difference `(t1 − t0) & 0xFFFFFF` of
//!   urg_node2 makes consecutive differences wrap-safe, summed into a 64-bit
//!   device time.
//! - **Offset**: `e = host_receive − device − acquisition` is the true offset
//!   plus a transport delay that is never negative. So the offset follows the
//!   *lowest* `e` at once (a frame that arrives earlier than predicted proves
//!   the offset is lower) and creeps up slowly (gain `drift_gain`) to follow a
//!   device clock that runs slow: drift smoothing without the bias of a plain
//!   mean (urg_node2's EMA, §1.10 item 3).
//! - **Warps**: a frame that arrives more than `warp_ns` *before* the offset
//!   says its data existed shows a device clock that jumped (a reset, `RS`,
//!   garbage, or a backwards jump, which masks to ≈16 777 s): the mapping is
//!   re-seeded. A frame more than `warp_ns` *after* the prediction was
//!   delayed (a stale frame): it keeps its true, old stamp, so the caller's
//!   age check drops it. Only a long run of such frames arriving at the
//!   normal rate (not in the burst of a backlog) means the offset itself
//!   moved, and re-seeds.
//! - After a seed, the first `warm_up` frames only train the offset and are
//!   not published: the seed sample alone cannot tell a delayed frame from a
//!   fresh one.
//!
//! Stamps are strictly increasing for as long as no re-seed happens, and
//! across re-seeds too (a stamp never goes below the last one given out).

/// 2²⁴: the period of the sensor's ms counter.
pub const WRAP_MS: u64 = 1 << 24;
const MASK: u32 = 0x00FF_FFFF;
const NS_PER_MS: u64 = 1_000_000;

/// Tuning of the mapping.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SyncConfig {
    /// How far a sample may disagree with the prediction before it is a warp
    /// (or a delayed frame); urg_node2 uses 100 ms (§1.10).
    pub warp_ns: u64,
    /// Gain of the slow upward correction of the offset, per frame.
    pub drift_gain: f64,
    /// Frames after a seed that are not published.
    pub warm_up: u32,
    /// Consecutive late frames after which the offset is re-seeded.
    pub late_limit: u32,
}

impl Default for SyncConfig {
    fn default() -> Self {
        SyncConfig {
            warp_ns: 100 * NS_PER_MS,
            drift_gain: 0.01,
            warm_up: 2,
            late_limit: 8,
        }
    }
}

/// A frame's time on the host clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mapped {
    /// The unwrapped device time of step 0, ms.
    pub device_ms: u64,
    /// Step 0 on the host's monotonic clock, ns.
    pub stamp_ns: u64,
}

/// Why a frame gets no fresh stamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SyncError {
    #[error("time stamp {raw_ms} ms repeated: the sensor's clock is stuck")]
    Repeated { raw_ms: u32 },
    #[error("clock warp: the device advanced {device_ms} ms in {host_ms} ms of host time")]
    Warp { device_ms: u64, host_ms: u64 },
    #[error("offset moved by more than the warp bound for {0} frames: re-seeded")]
    OffsetJump(u32),
    #[error("training the clock offset after a (re)seed")]
    WarmingUp,
}

/// The mapping state of one connection.
#[derive(Debug, Clone)]
pub struct ClockSync {
    config: SyncConfig,
    last_raw: Option<u32>,
    last_host_ns: u64,
    device_ms: u64,
    /// host − device − acquisition, ns.
    offset_ns: f64,
    warm_up_left: u32,
    late_streak: u32,
    last_stamp_ns: u64,
    warps: u64,
    /// A TM1 reading taken with the sensor idle: (raw device ms, host ns).
    calibration: Option<(u32, f64)>,
}

impl ClockSync {
    pub fn new(config: SyncConfig) -> Self {
        ClockSync {
            config,
            last_raw: None,
            last_host_ns: 0,
            device_ms: 0,
            offset_ns: 0.0,
            warm_up_left: 0,
            late_streak: 0,
            last_stamp_ns: 0,
            warps: 0,
            calibration: None,
        }
    }

    /// Forgets the device clock (after a reconnect or `RS`); stamps stay
    /// monotonic across it.
    pub fn reset(&mut self) {
        self.last_raw = None;
        self.late_streak = 0;
    }

    /// Warps seen since creation.
    pub fn warps(&self) -> u64 {
        self.warps
    }

    /// The current offset estimate (host − device), ns.
    pub fn offset_ns(&self) -> f64 {
        self.offset_ns
    }

    /// A time-adjust reading (`TM1`, §1.5, §1.10 item 4) taken while idle:
    /// the device read `raw_ms` at host time `host_ns` (the middle of the
    /// shortest round trip). The next seed uses it, so a stream whose first
    /// frames already arrive late (a backlog on the link) is recognised as
    /// late instead of defining the offset.
    pub fn calibrate(&mut self, raw_ms: u32, host_ns: f64) {
        self.calibration = Some((raw_ms & MASK, host_ns));
    }

    fn seed(&mut self, raw: u32, host_ns: u64, acquisition_ns: u64) {
        // The unwrapped device time goes on from where it was (a re-seed
        // starts a new stretch of it, never an earlier one).
        self.device_ms = match self.last_raw {
            Some(_) => self.device_ms + 1,
            None if self.last_stamp_ns > 0 => self.device_ms + 1,
            None => u64::from(raw),
        };
        self.last_raw = Some(raw);
        self.last_host_ns = host_ns;
        let ms = NS_PER_MS as f64;
        let base = self.device_ms as f64 * ms;
        let sample = host_ns as f64 - base - acquisition_ns as f64;
        self.offset_ns = match self.calibration.take() {
            Some((tm_raw, tm_host)) => {
                // The calibration in this seed's device coordinates (wrap-safe).
                let since = f64::from(raw.wrapping_sub(tm_raw) & MASK);
                let calibrated = tm_host + since * ms - base;
                // A frame cannot arrive before its data existed: a sample
                // below the calibration means the calibration is wrong
                // (§4.1 #4, §1.10: buggy firmware); one far above it is a
                // late frame, and the calibration stands.
                if sample < calibrated - 5.0 * ms {
                    sample
                } else {
                    calibrated
                }
            }
            None => sample,
        };
        self.warm_up_left = self.config.warm_up;
        self.late_streak = 0;
    }

    /// Maps one frame: `raw_ms` its time stamp, `host_ns` when it was
    /// received, `acquisition_ns` the least time between step 0 and the
    /// frame's last step (it cannot be sent earlier).
    pub fn map(
        &mut self,
        raw_ms: u32,
        host_ns: u64,
        acquisition_ns: u64,
    ) -> Result<Mapped, SyncError> {
        let raw = raw_ms & MASK;
        let Some(last) = self.last_raw else {
            self.seed(raw, host_ns, acquisition_ns);
            return self.warming();
        };
        let delta_ms = u64::from(raw.wrapping_sub(last) & MASK);
        if delta_ms == 0 {
            return Err(SyncError::Repeated { raw_ms: raw });
        }
        let host_elapsed = host_ns.saturating_sub(self.last_host_ns);
        let device_ms = self.device_ms + delta_ms;
        let device_ns = (device_ms * NS_PER_MS) as f64;
        let sample = host_ns as f64 - device_ns - acquisition_ns as f64;
        let warp = self.config.warp_ns as f64;
        // Arrived long before its data can have existed, by the offset so
        // far: the device clock jumped (forwards, or backwards, which masks
        // to a huge advance).
        if sample < self.offset_ns - warp {
            self.warps += 1;
            self.seed(raw, host_ns, acquisition_ns);
            self.warm_up_left = self.warm_up_left.saturating_sub(1);
            return Err(SyncError::Warp {
                device_ms: delta_ms,
                host_ms: host_elapsed / NS_PER_MS,
            });
        }
        self.last_raw = Some(raw);
        self.last_host_ns = host_ns;
        self.device_ms = device_ms;
        if sample < self.offset_ns {
            self.offset_ns = sample;
            self.late_streak = 0;
        } else if sample - self.offset_ns > warp {
            // Late. Frames of a backlog arrive in a burst (host spacing well
            // below device spacing) and never move the offset; only late
            // frames arriving at the normal rate for a while mean it moved.
            if host_elapsed * 2 >= delta_ms * NS_PER_MS {
                self.late_streak += 1;
            }
            if self.late_streak > self.config.late_limit {
                let streak = self.late_streak;
                self.warps += 1;
                self.seed(raw, host_ns, acquisition_ns);
                self.warm_up_left = self.warm_up_left.saturating_sub(1);
                return Err(SyncError::OffsetJump(streak));
            }
        } else {
            self.offset_ns += self.config.drift_gain * (sample - self.offset_ns);
            self.late_streak = 0;
        }
        if self.warm_up_left > 0 {
            return self.warming();
        }
        let stamp = (device_ns + self.offset_ns).max(0.0) as u64;
        let stamp_ns = stamp.max(self.last_stamp_ns + 1);
        self.last_stamp_ns = stamp_ns;
        Ok(Mapped {
            device_ms: self.device_ms,
            stamp_ns,
        })
    }

    fn warming(&mut self) -> Result<Mapped, SyncError> {
        self.warm_up_left = self.warm_up_left.saturating_sub(1);
        Err(SyncError::WarmingUp)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

    use super::*;

    const PERIOD_MS: u64 = 25;
    const ACQ: u64 = 18_750_000;

    /// Feeds frames every 25 ms of device time, received `delay(k)` ns after
    /// the end of acquisition, with the host clock `host0` ahead of the device.
    fn run(
        sync: &mut ClockSync,
        start_raw: u64,
        frames: u64,
        host0: u64,
        drift_ppm: f64,
        delay: impl Fn(u64) -> u64,
    ) -> Vec<(u64, Result<Mapped, SyncError>)> {
        (0..frames)
            .map(|k| {
                let device_ms = start_raw + k * PERIOD_MS;
                let true_ns =
                    host0 as f64 + (k * PERIOD_MS * NS_PER_MS) as f64 * (1.0 + drift_ppm * 1e-6);
                let host = true_ns as u64 + ACQ + delay(k);
                let raw = (device_ms % WRAP_MS) as u32;
                (true_ns as u64, sync.map(raw, host, ACQ))
            })
            .collect()
    }

    #[test]
    fn stamps_track_the_true_time_and_stay_monotonic_across_the_24_bit_wrap() {
        let mut sync = ClockSync::new(SyncConfig::default());
        // Start 2 s before the wrap, run 10 s: the counter wraps once.
        let start = WRAP_MS - 2000;
        let out = run(&mut sync, start, 400, 5_000_000_000, 50.0, |k| {
            (k * 7919 % 2000) * 1000
        });
        let mut last = 0;
        let mut fresh = 0;
        for (k, (true_ns, mapped)) in out.iter().enumerate() {
            match mapped {
                Ok(m) => {
                    assert!(m.stamp_ns > last, "not monotonic at frame {k}");
                    last = m.stamp_ns;
                    assert_eq!(m.device_ms, start + k as u64 * PERIOD_MS);
                    let err = m.stamp_ns as i64 - *true_ns as i64;
                    assert!(err.abs() < 3_000_000, "frame {k}: error {err} ns");
                    fresh += 1;
                }
                Err(SyncError::WarmingUp) => assert!(k < 2),
                Err(e) => panic!("frame {k}: {e}"),
            }
        }
        assert_eq!(fresh, 398);
        assert_eq!(sync.warps(), 0);
    }

    #[test]
    fn a_repeated_stamp_is_refused_and_the_clock_goes_on() {
        let mut sync = ClockSync::new(SyncConfig::default());
        for k in 0..5u64 {
            let _ = sync.map((k * 25) as u32, 1_000_000_000 + k * 25_000_000, ACQ);
        }
        let before = sync.map(125, 1_125_000_000, ACQ).unwrap();
        assert_eq!(
            sync.map(125, 1_150_000_000, ACQ),
            Err(SyncError::Repeated { raw_ms: 125 })
        );
        let after = sync.map(175, 1_175_000_000, ACQ).unwrap();
        assert_eq!(after.device_ms, 175);
        assert!(after.stamp_ns > before.stamp_ns);
    }

    #[test]
    fn a_clock_reset_is_a_warp_and_stamps_stay_monotonic() {
        let mut sync = ClockSync::new(SyncConfig::default());
        let mut host = 10_000_000_000u64;
        let mut last = 0;
        for k in 0..10u32 {
            if let Ok(m) = sync.map(500_000 + k * 25, host, ACQ) {
                last = m.stamp_ns;
            }
            host += 25_000_000;
        }
        // The sensor's timer restarts from 0 (RS): masks to a huge advance.
        assert!(matches!(
            sync.map(3, host, ACQ),
            Err(SyncError::Warp { .. })
        ));
        let mut published = Vec::new();
        for k in 1..6u32 {
            host += 25_000_000;
            if let Ok(m) = sync.map(3 + k * 25, host, ACQ) {
                published.push(m.stamp_ns);
            }
        }
        assert_eq!(
            published.len(),
            4,
            "the re-seed frame and one more train the offset"
        );
        assert!(published[0] > last && published.windows(2).all(|w| w[1] > w[0]));
        assert_eq!(sync.warps(), 1);
    }

    #[test]
    fn a_delayed_frame_keeps_its_true_old_stamp() {
        let mut sync = ClockSync::new(SyncConfig::default());
        // Frame 20 arrives 300 ms late (it sat in a buffer).
        let out = run(&mut sync, 1000, 30, 1_000_000_000, 0.0, |k| {
            if k == 20 { 300_000_000 } else { 500_000 }
        });
        let (true_ns, mapped) = out[20];
        let m = mapped.unwrap();
        assert!((m.stamp_ns as i64 - true_ns as i64).abs() < 2_000_000);
        // The offset was not dragged up by it: the next frames are on time too.
        let (true_next, next) = out[21];
        assert!((next.unwrap().stamp_ns as i64 - true_next as i64).abs() < 2_000_000);
    }

    #[test]
    fn with_a_calibration_a_backlog_from_the_first_frame_is_recognised_as_late() {
        let mut sync = ClockSync::new(SyncConfig::default());
        // TM1 read device 1000 ms at host 1 s exactly; the stream's frames
        // then arrive 600 ms late from the very first one.
        sync.calibrate(1000, 1_000_000_000.0);
        let out = run(&mut sync, 1100, 6, 1_100_000_000, 0.0, |_| 600_000_000);
        for (true_ns, mapped) in &out[2..] {
            let m = mapped.unwrap();
            assert!(
                (m.stamp_ns as i64 - *true_ns as i64).abs() < 1_000_000,
                "true, old stamp"
            );
        }
        // Without the calibration the same frames would look fresh.
        let mut blind = ClockSync::new(SyncConfig::default());
        let out = run(&mut blind, 1100, 6, 1_100_000_000, 0.0, |_| 600_000_000);
        let (true_ns, mapped) = out[5];
        assert!(mapped.unwrap().stamp_ns > true_ns + 500_000_000);
    }

    #[test]
    fn a_calibration_contradicted_by_the_frames_is_dropped() {
        let mut sync = ClockSync::new(SyncConfig::default());
        // A reading 400 ms too late (a buggy TM): frames arrive "before"
        // their data existed by its account, so the frames define the offset.
        sync.calibrate(1000, 1_400_000_000.0);
        let out = run(&mut sync, 1100, 6, 1_100_000_000, 0.0, |_| 1_000_000);
        let (true_ns, mapped) = out[5];
        assert!((mapped.unwrap().stamp_ns as i64 - true_ns as i64).abs() < 2_000_000);
    }

    #[test]
    fn a_lasting_offset_jump_re_seeds() {
        let mut sync = ClockSync::new(SyncConfig::default());
        let out = run(&mut sync, 0, 40, 1_000_000_000, 0.0, |k| {
            if k >= 10 { 400_000_000 } else { 0 }
        });
        assert!(
            out.iter()
                .any(|(_, m)| matches!(m, Err(SyncError::OffsetJump(_))))
        );
    }
}
