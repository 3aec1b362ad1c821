//! The `latency_probe` node kind (`echelon node latency_probe`), the process of
//! `echelon bench latency`'s pipeline stack that plays camera, bases, laser and
//! control tick at a fixed rate and times every stage's output, writing its
//! [`ProbeResult`] when it has its samples. A leaf the registry may import: it
//! uses nothing of the benches but [`super::stats`].

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use interfaces::geometry::Pose2;
use interfaces::msg::{BaseState, Header, LaserScan, LeaderDetection, Tick};
use interfaces::robot_model::BodyVelocity;
use interfaces::runtime::{Flow, LoopExit, LoopSpec, Runtime, Wake, monotonic_ns};
use interfaces::topic::names;
use serde::{Deserialize, Serialize};

use super::stats::Percentiles;

/// How often the probe logs its progress, ns.
const PROGRESS_PERIOD_NS: u64 = 5_000_000_000;

/// One stage of the pipeline, by the output the probe observes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Hop {
    /// What the hop covers.
    pub name: String,
    pub latency_us: Percentiles,
}

/// What the probe writes when it has its samples.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProbeResult {
    pub hops: Vec<Hop>,
    pub end_to_end_us: Percentiles,
    /// |interval between two ticks − period|, µs.
    pub tick_jitter_us: Percentiles,
    /// Measured ticks (up to the newest command) without a complete record:
    /// no command, or a stage's output not seen.
    pub lost: u64,
}

/// `params` of a `latency_probe` process (started by `echelon bench latency`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProbeParams {
    /// Measured commands to collect.
    pub samples: usize,
    /// Tick rate, Hz.
    pub rate_hz: f64,
    /// Unmeasured seconds first.
    pub warmup_s: f64,
    /// Where the result goes (JSON).
    pub output: PathBuf,
    /// The leader's (and the follower's) speed, m/s.
    #[serde(default = "default_speed")]
    pub speed_mps: f64,
}

fn default_speed() -> f64 {
    0.8
}

impl ProbeParams {
    /// Values it cannot run with (the registry's check of its `params`).
    pub fn validate(&self) -> Result<(), String> {
        if self.samples == 0 {
            return Err("samples must be at least 1".into());
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0 && self.rate_hz <= 20_000.0) {
            return Err(format!(
                "rate_hz must be in (0, 20000], got {}",
                self.rate_hz
            ));
        }
        if !(self.warmup_s.is_finite() && self.warmup_s >= 0.0) {
            return Err(format!("warmup_s must be ≥ 0, got {}", self.warmup_s));
        }
        if !(self.speed_mps.is_finite() && self.speed_mps.abs() <= 2.0) {
            return Err(format!(
                "speed_mps must be in [-2, 2], got {}",
                self.speed_mps
            ));
        }
        Ok(())
    }
}

/// Ticks in flight, by their stamp.
const IN_FLIGHT: usize = 256;

/// When the probe saw each stage's output of one tick (ns, monotonic; 0: not yet).
#[derive(Debug, Clone, Copy, Default)]
struct Flight {
    stamp: u64,
    tick: u64,
    /// When the probe had published the tick (after its inputs).
    ticked: u64,
    seen: [u64; 3],
}

/// The probe's measurement state, allocated before the loop.
struct Probe {
    flights: [Flight; IN_FLIGHT],
    next: usize,
    hops: [Vec<u64>; 5],
    end_to_end: Vec<u64>,
    intervals: Vec<u64>,
    measure_from_ns: u64,
    samples: usize,
    /// Tick number of the first measured tick, and of the newest command.
    first_measured: Option<u64>,
    newest_command: u64,
    /// Commands of measured ticks that arrived.
    commands: u64,
}

impl Probe {
    fn find(&mut self, stamp: u64) -> Option<&mut Flight> {
        // Newest first: outputs come in order, a few ticks behind at most.
        (0..IN_FLIGHT)
            .map(|back| (self.next + IN_FLIGHT - 1 - back) % IN_FLIGHT)
            .find(|&i| self.flights[i].stamp == stamp)
            .map(|i| &mut self.flights[i])
    }

    fn stage(&mut self, stage: usize, stamp: u64, now: u64) {
        if let Some(f) = self.find(stamp) {
            f.seen[stage] = now;
        }
    }

    /// The command of tick `stamp` came at `now`: every hop of it, if all were
    /// seen and it is measured.
    fn command(&mut self, stamp: u64, now: u64) {
        let measure = stamp >= self.measure_from_ns && self.end_to_end.len() < self.samples;
        let Some(f) = self.find(stamp).copied() else {
            return;
        };
        if !measure {
            return;
        }
        self.commands += 1;
        self.newest_command = self.newest_command.max(f.tick);
        if self.first_measured.is_none() {
            self.first_measured = Some(f.tick);
        }
        if f.seen.contains(&0) {
            return;
        }
        let times = [f.stamp, f.ticked, f.seen[0], f.seen[1], f.seen[2], now];
        for (hop, w) in self.hops.iter_mut().zip(times.windows(2)) {
            hop.push(w[1].saturating_sub(w[0]));
        }
        self.end_to_end.push(now.saturating_sub(f.stamp));
    }
}

/// The probe's loop: every tick, a detection of a leader 1.5 m ahead, both
/// bases driving straight at `speed_mps`, an empty scan, then the tick; and on
/// every stage's output, its time.
pub fn run_probe(
    rt: &Runtime,
    params: &ProbeParams,
    placement: &interfaces::runtime::Placement,
) -> Result<LoopExit> {
    let robot = placement.robot.name.as_str();
    let leader = placement
        .leader
        .as_ref()
        .map(|l| l.name.as_str())
        .context("the latency probe's robot needs a leader in the manifest")?;
    let drive = placement.robot.drive;
    let mut detection = rt.publish(&names::LEADER_DETECTION.of(robot))?;
    let mut own_base = rt.publish(&names::BASE.of(robot))?;
    let mut leader_base = rt.publish(&names::BASE.of(leader))?;
    let mut scan_out = rt.publish(&names::SCAN.of(robot))?;
    let mut clock = rt.publish(&names::CLOCK.name())?;
    let estimate = rt.subscribe(&names::LEADER_ESTIMATE.of(robot))?;
    let track = rt.subscribe(&names::LEADER_TRACK.of(robot))?;
    let reference = rt.subscribe(&names::REFERENCE.of(robot))?;
    let command = rt.subscribe(&names::CMD.of(robot))?;

    let period_ns = (1e9 / params.rate_hz) as u64;
    let warmup_ticks = (params.warmup_s * params.rate_hz) as usize;
    let mut probe = Box::new(Probe {
        flights: [Flight::default(); IN_FLIGHT],
        next: 0,
        hops: std::array::from_fn(|_| Vec::with_capacity(params.samples)),
        end_to_end: Vec::with_capacity(params.samples),
        intervals: Vec::with_capacity(params.samples + warmup_ticks + 16),
        measure_from_ns: u64::MAX,
        samples: params.samples,
        first_measured: None,
        newest_command: 0,
        commands: 0,
    });
    let mut scan = Box::new(LaserScan::empty());
    scan.angle_min_rad = -135f64.to_radians();
    scan.angle_increment_rad = 0.25f64.to_radians();
    scan.range_min_m = 0.1;
    scan.range_max_m = 30.0;
    let velocity = BodyVelocity {
        v_mps: params.speed_mps,
        omega_radps: 0.0,
    };
    let wheels = drive.wheels_from_body(velocity);
    let mut x_m = 0.0;
    let mut step: u64 = 0;
    let mut last_tick_ns: Option<u64> = None;
    // A progress line every few seconds: a stalled pipeline shows where it stood.
    let mut progress_due_ns = monotonic_ns() + PROGRESS_PERIOD_NS;
    rt.ready();
    tracing::info!(
        "latency probe: {} Hz, {} s warm-up, then {} samples",
        params.rate_hz,
        params.warmup_s,
        params.samples
    );
    let spec = LoopSpec::new()
        .input(estimate.listener())
        .input(track.listener())
        .input(reference.listener())
        .input(command.listener())
        .interval(Duration::from_nanos(period_ns));
    let exit = rt.run_loop(spec, |wake| {
        let now = monotonic_ns();
        match wake {
            Wake::Interval => {
                if let Some(last) = last_tick_ns {
                    probe
                        .intervals
                        .push(now.saturating_sub(last).abs_diff(period_ns));
                }
                last_tick_ns = Some(now);
                if now >= progress_due_ns {
                    progress_due_ns = now + PROGRESS_PERIOD_NS;
                    tracing::info!(
                        "latency probe: tick {step}, {} of {} samples measured, newest command for tick {}",
                        probe.end_to_end.len(),
                        probe.samples,
                        probe.newest_command
                    );
                }
                step += 1;
                let t = monotonic_ns();
                if step as usize == warmup_ticks + 1 {
                    probe.measure_from_ns = t;
                }
                x_m += params.speed_mps * period_ns as f64 * 1e-9;
                let header = Header::new(t);
                detection.publish(&LeaderDetection::new(
                    header,
                    Some(1.5f64.hypot(0.3)),
                    Some(0.3f64.atan2(1.5)),
                    Some(0.0),
                    0.9,
                ))?;
                own_base.publish(&BaseState::new(
                    header,
                    wheels,
                    Pose2::new(x_m, 0.0, 0.0),
                    velocity,
                ))?;
                leader_base.publish(&BaseState::new(
                    header,
                    wheels,
                    Pose2::new(x_m + 1.5, 0.3, 0.0),
                    velocity,
                ))?;
                scan.header = header;
                scan_out.publish(&scan)?;
                let slot = probe.next;
                probe.flights[slot] = Flight {
                    stamp: t,
                    tick: step,
                    ticked: 0,
                    seen: [0; 3],
                };
                probe.next = (slot + 1) % IN_FLIGHT;
                clock.publish(&Tick {
                    header,
                    step,
                    period_ns,
                })?;
                probe.flights[slot].ticked = monotonic_ns();
            }
            Wake::Input(0) => {
                estimate.for_each(|m| probe.stage(0, m.header.stamp_ns, now))?;
            }
            Wake::Input(1) => {
                track.for_each(|m| probe.stage(1, m.header.stamp_ns, now))?;
            }
            Wake::Input(2) => {
                reference.for_each(|m| probe.stage(2, m.header.stamp_ns, now))?;
            }
            Wake::Input(_) => {
                command.for_each(|m| probe.command(m.header.stamp_ns, now))?;
                if probe.end_to_end.len() >= probe.samples {
                    return Ok(Flow::Stop);
                }
            }
            Wake::DeadlineMissed(_) => {}
        }
        Ok::<_, interfaces::runtime::RuntimeError>(Flow::Continue)
    });
    let exit = exit.map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let names = [
        "source: camera, both bases, laser, then the tick published",
        "tick → estimator's leader estimate",
        "estimator → reconstructor (to leader track)",
        "reconstructor → reference",
        "reference → controller (to the command at the base)",
    ];
    let result = ProbeResult {
        hops: names
            .iter()
            .zip(probe.hops.iter_mut())
            .map(|(name, samples)| Hop {
                name: (*name).to_owned(),
                latency_us: Percentiles::of(samples),
            })
            .collect(),
        // Measured ticks up to the newest command that got none, or whose
        // stages were not all seen.
        lost: probe.first_measured.map_or(0, |first| {
            (probe.newest_command + 1 - first).saturating_sub(probe.end_to_end.len() as u64)
        }),
        end_to_end_us: Percentiles::of(&mut probe.end_to_end),
        tick_jitter_us: Percentiles::of(&mut probe.intervals),
    };
    if exit == LoopExit::Stopped {
        let json = serde_json::to_string_pretty(&result)?;
        std::fs::write(&params.output, json)
            .with_context(|| format!("write {}", params.output.display()))?;
    }
    Ok(exit)
}
