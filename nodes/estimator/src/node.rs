//! The IPC glue of the estimator: which samples feed each step, staleness, and the
//! `{r}/leader_estimate` output.
//!
//! Triggered by the tick on `sim/clock` (in both modes: on a robot a clock node
//! publishes the ticks). On tick k, stamped t_k, with Ts = `Tick::period_ns`:
//! - the detection: the newest `{r}/leader_detection` stamped in (t_k − Ts, t_k]
//!   (in lockstep the one stamped t_k, if the camera had a frame this step); a frame
//!   without the leader (no value present) is no measurement;
//! - the follower's wheels: the newest `{r}/base` stamped ≤ t_k (its encoder speeds
//!   over the last step); held when missing;
//! - the leader's wheels: the newest `{leader}/base` stamped ≤ t_k; if it is older
//!   than `leader_input_timeout_s` in stack time (or there is none), the input is
//!   stale: the last wheel speeds are held and their noise widened.
//!
//! Then one filter step, and the estimate is published stamped t_k (with
//! `valid = false` until the first detection). Ticks further apart than
//! `max_tick_gap_s` (ticks lost while this process or the clock stalled) leave
//! the cloud stale, since nothing predicted over them: the filter starts over
//! from the next detection, and the estimate is invalid until then.
//!
//! The runtime's [`InputSync`] meets the inputs: every tick in turn, the
//! bases waited for by stamp in lockstep (the leader's once per outage of its
//! link), samples newer than a tick held for their tick, so a stage that falls
//! behind still pairs the data of each tick with that tick, and a lockstep run
//! stays deterministic. Nothing here allocates after start-up.

use std::time::Duration;

use interfaces::msg::{BaseState, Header, LeaderDetection, Tick};
use interfaces::robot_model::WheelSpeeds;
use interfaces::runtime::{
    Flow, InputSpec, InputSync, LoopError, LoopExit, Placement, Runtime, RuntimeError, SyncEvent,
    Trigger,
};
use interfaces::seed::stream_seed;
use interfaces::topic::names;

use crate::{Estimate, Event, Measurement, Params, ParamsError, ParticleFilter};

#[derive(Debug, thiserror::Error)]
pub enum EstimatorError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(
        "robot {0} has no leader in the manifest: the estimator estimates the pose of the robot it follows"
    )]
    NoLeader(String),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// Runs the estimator of `placement.robot` for its leader until a signal.
///
/// Subscribes `sim/clock`, `{r}/leader_detection`, `{r}/base`, `{leader}/base`;
/// publishes `{r}/leader_estimate`. The random stream is
/// `stream_seed(placement.seed, "{r}/estimator")`.
pub fn run(
    rt: &Runtime,
    params: &Params,
    placement: &Placement,
) -> Result<LoopExit, EstimatorError> {
    params.validate()?;
    let robot = placement.robot.name.as_str();
    let Some(leader) = placement.leader.as_ref() else {
        return Err(EstimatorError::NoLeader(robot.to_owned()));
    };
    let mut estimator = Estimator::new(params, placement)?;

    let mut sync = InputSync::new(rt, &names::CLOCK.name(), Trigger::Every)?;
    // The simulator publishes a robot's detection of a step before its base,
    // so once the own base of a tick is met, the detection of the tick is
    // here too: it is never waited for. The leader's wheels may come from
    // another computer, over a link that can drop (docs/architecture.md §9):
    // waited for once per outage.
    let leader_timeout = Duration::from_secs_f64(params.leader_input_timeout_s);
    let own_base = sync.input(
        rt,
        &names::BASE.of(robot),
        InputSpec::at_stamp(leader_timeout),
    )?;
    let leader_base = sync.input(
        rt,
        &names::BASE.of(&leader.name),
        InputSpec::at_stamp(leader_timeout),
    )?;
    let detection = sync.input(
        rt,
        &names::LEADER_DETECTION.of(robot),
        InputSpec::newest(leader_timeout),
    )?;
    let mut output = rt.publish(&names::LEADER_ESTIMATE.of(robot))?;
    rt.ready();
    tracing::info!(
        "estimating {}'s pose with {} particles (N_thr {})",
        leader.name,
        params.particles,
        params.resample_threshold
    );

    let exit = sync
        .run(rt, |event| {
            let SyncEvent::Step(inputs) = event else {
                return Ok(Flow::Continue);
            };
            let tick = inputs.trigger();
            let estimate = estimator.on_tick(
                tick,
                &TickInputs {
                    // Each detection is used at one tick only.
                    detection: inputs.sample(detection).filter(|d| d.new).map(|d| d.msg),
                    own_base: inputs.sample(own_base).map(|b| b.msg),
                    leader_base: inputs.sample(leader_base).map(|b| b.msg),
                },
            );
            output.publish(&estimate.to_message(Header::new(tick.header.stamp_ns)))?;
            Ok::<_, RuntimeError>(Flow::Continue)
        })
        .map_err(|e| match e {
            LoopError::Runtime(e) | LoopError::Node(e) => EstimatorError::Runtime(e),
        })?;
    Ok(exit)
}

/// The inputs of one tick as the runtime met them: the newest sample of each
/// at or before the tick's stamp.
#[derive(Debug, Clone, Copy, Default)]
pub struct TickInputs<'a> {
    /// The detection that came with this tick, if any.
    pub detection: Option<&'a LeaderDetection>,
    /// The follower's own base (`{r}/base`).
    pub own_base: Option<&'a BaseState>,
    /// The leader's base (`{leader}/base`), however old.
    pub leader_base: Option<&'a BaseState>,
}

/// The node's state without its ports: the filter and its rules for the
/// inputs of a tick. Pure, so they are tested without IPC.
pub struct Estimator {
    filter: ParticleFilter,
    leader_timeout_ns: u64,
    max_tick_gap_ns: u64,
    last_tick_ns: Option<u64>,
    /// Transitions worth a log line (logged once each way).
    leader_stale: bool,
    own_missing: bool,
}

impl Estimator {
    /// Builds the filter for `placement` (leader and follower drives, seed stream
    /// `"{r}/estimator"`).
    pub fn new(params: &Params, placement: &Placement) -> Result<Self, EstimatorError> {
        let robot = &placement.robot;
        let Some(leader) = placement.leader.as_ref() else {
            return Err(EstimatorError::NoLeader(robot.name.clone()));
        };
        let seed = stream_seed(placement.seed, &format!("{}/estimator", robot.name));
        let filter = ParticleFilter::new(params, leader.drive, robot.drive, seed)?;
        Ok(Estimator {
            filter,
            leader_timeout_ns: (params.leader_input_timeout_s * 1e9) as u64,
            max_tick_gap_ns: (params.max_tick_gap_s * 1e9) as u64,
            last_tick_ns: None,
            leader_stale: false,
            own_missing: false,
        })
    }

    pub fn filter(&self) -> &ParticleFilter {
        &self.filter
    }

    /// One filter step for `tick`, on the inputs of its time; the estimate to
    /// publish stamped `tick.header.stamp_ns`. A missing own base is taken as
    /// standing still; a leader base older than `leader_input_timeout_s` (or
    /// none) is stale: its wheel speeds are held and their noise widened.
    pub fn on_tick(&mut self, tick: &Tick, inputs: &TickInputs<'_>) -> Estimate {
        let t = tick.header.stamp_ns;
        if let Some(last) = self.last_tick_ns
            && t <= last
        {
            // Time ran backwards (a restarted clock source): start over.
            tracing::warn!(
                "tick at {} ns is not after the last one ({} ns): restarting the filter",
                t,
                last
            );
            self.filter.reset();
        } else if let Some(last) = self.last_tick_ns
            && t - last > self.max_tick_gap_ns
            && self.filter.is_initialised()
        {
            tracing::warn!(
                "no tick for {:.3} s before t = {:.3} s (this process or the clock stalled): nothing predicted the leader over it; the filter starts over from the next detection",
                (t - last) as f64 * 1e-9,
                t as f64 * 1e-9
            );
            self.filter.reset();
        }
        self.last_tick_ns = Some(t);
        let period = tick.period_ns.max(1);

        let detection = inputs
            .detection
            .filter(|d| t.saturating_sub(d.header.stamp_ns) < period)
            .and_then(Measurement::from_detection);
        let own_wheels = inputs.own_base.map(|b| b.wheel_speeds);

        let own_missing = own_wheels.is_none();
        if own_missing != self.own_missing {
            if own_missing {
                tracing::warn!("no own base state yet: assuming the follower stands still");
            } else {
                tracing::info!("own base state arrived");
            }
            self.own_missing = own_missing;
        }
        let (leader_wheels, leader_stale) = match inputs.leader_base {
            Some(b) => (
                b.wheel_speeds,
                t.saturating_sub(b.header.stamp_ns) > self.leader_timeout_ns,
            ),
            None => (WheelSpeeds::default(), true),
        };
        if leader_stale != self.leader_stale {
            if leader_stale {
                tracing::warn!(
                    "the leader's wheel speeds are stale: holding the last ones, with widened noise"
                );
            } else {
                tracing::info!("the leader's wheel speeds are fresh again");
            }
            self.leader_stale = leader_stale;
        }

        let estimate = self.filter.step(
            leader_wheels,
            own_wheels.unwrap_or_default(),
            leader_stale,
            detection,
            tick.period_ns,
        );
        match estimate.event {
            Some(Event::Initialised) => tracing::info!(
                "first detection at t = {:.3} s: filter initialised",
                t as f64 * 1e-9
            ),
            Some(Event::ReinitialisedAfterLoss) => tracing::warn!(
                "t = {:.3} s: leader seen again after a loss longer than reinit_after_s: filter re-initialised",
                t as f64 * 1e-9
            ),
            Some(Event::ReinitialisedDegenerate) => tracing::warn!(
                "t = {:.3} s: every particle lost its weight: filter re-initialised from the detection",
                t as f64 * 1e-9
            ),
            None => {}
        }
        estimate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::geometry::Pose2;
    use interfaces::robot_model::{BodyVelocity, DiffDrive, VelocityLimits};
    use interfaces::runtime::RobotInfo;

    const TS: u64 = 33_333_333;

    fn robot(name: &str) -> RobotInfo {
        RobotInfo {
            name: name.to_owned(),
            drive: DiffDrive::new(0.4).unwrap(),
            limits: VelocityLimits::new(-0.5, 1.0, 2.0).unwrap(),
            radius_m: 0.3,
        }
    }

    fn placement() -> Placement {
        Placement {
            robot: robot("f1"),
            leader: Some(robot("leader")),
            seed: 5,
        }
    }

    fn params() -> Params {
        Params {
            particles: 500,
            resample_threshold: 250,
            ..Params::default()
        }
    }

    fn tick(k: u64) -> Tick {
        Tick {
            header: Header::new(k * TS),
            step: k,
            period_ns: TS,
        }
    }

    fn base(stamp: u64, left: f64, right: f64) -> BaseState {
        BaseState::new(
            Header::new(stamp),
            WheelSpeeds {
                left_mps: left,
                right_mps: right,
            },
            Pose2::IDENTITY,
            BodyVelocity::default(),
        )
    }

    fn seen(stamp: u64) -> LeaderDetection {
        LeaderDetection::new(Header::new(stamp), Some(2.0), Some(0.1), Some(0.0), 1.0)
    }

    fn unseen(stamp: u64) -> LeaderDetection {
        LeaderDetection::new(Header::new(stamp), None, None, None, 0.0)
    }

    /// The inputs of a tick as [`InputSync`] would hand them over.
    fn inputs<'a>(
        detection: Option<&'a LeaderDetection>,
        own: Option<&'a BaseState>,
        leader: Option<&'a BaseState>,
    ) -> TickInputs<'a> {
        TickInputs {
            detection,
            own_base: own,
            leader_base: leader,
        }
    }

    #[test]
    fn invalid_until_the_first_detection_then_valid() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        for k in 0..3 {
            let (own, leader) = (base(k * TS, 0.0, 0.0), base(k * TS, 0.0, 0.0));
            // Camera frames without the leader are no measurement.
            let d = unseen(k * TS);
            let out = e.on_tick(&tick(k), &inputs(Some(&d), Some(&own), Some(&leader)));
            assert!(!out.valid && !out.leader_input_stale, "{out:?}");
            let msg = out.to_message(Header::new(k * TS));
            assert!(!msg.is_valid());
        }
        let (own, leader) = (base(3 * TS, 0.0, 0.0), base(3 * TS, 0.0, 0.0));
        let d = seen(3 * TS);
        let out = e.on_tick(&tick(3), &inputs(Some(&d), Some(&own), Some(&leader)));
        assert!(out.valid && out.measurement_updated && out.event == Some(Event::Initialised));
        // Next tick without a camera frame: still valid, nothing fused.
        let (own, leader) = (base(4 * TS, 0.0, 0.0), base(4 * TS, 0.0, 0.0));
        let out = e.on_tick(&tick(4), &inputs(None, Some(&own), Some(&leader)));
        assert!(out.valid && !out.measurement_updated);
    }

    #[test]
    fn a_detection_older_than_one_period_at_its_tick_is_not_fused() {
        // Within the last period (the camera's frame of this tick, or one
        // just before it): fused.
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        let d = seen(2 * TS - 1);
        assert!(e.on_tick(&tick(2), &inputs(Some(&d), None, None)).valid);
        // Handed over late, a period or more old at its tick: dropped, not
        // fused late.
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        let d = seen(TS);
        assert!(!e.on_tick(&tick(2), &inputs(Some(&d), None, None)).valid);
        assert!(!e.on_tick(&tick(3), &inputs(None, None, None)).valid);
    }

    #[test]
    fn the_leader_input_goes_stale_after_its_timeout_and_recovers() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        // Never received: stale from the start.
        let none = inputs(None, None, None);
        assert!(e.on_tick(&tick(0), &none).leader_input_stale);
        let (leader, d) = (base(TS, 0.3, 0.3), seen(TS));
        assert!(
            !e.on_tick(&tick(1), &inputs(Some(&d), None, Some(&leader)))
                .leader_input_stale
        );
        // The synchroniser keeps handing over the newest leader base: 0.5 s
        // = 15 ticks, still fresh at 15 ticks of age, stale after.
        let held = inputs(None, None, Some(&leader));
        for k in 2..=16 {
            assert!(!e.on_tick(&tick(k), &held).leader_input_stale, "tick {k}");
        }
        assert!(e.on_tick(&tick(17), &held).leader_input_stale);
        let m = e.on_tick(&tick(18), &held).to_message(Header::new(18 * TS));
        assert!(m.leader_input_stale() && m.is_valid());
        let leader = base(19 * TS, 0.3, 0.3);
        assert!(
            !e.on_tick(&tick(19), &inputs(None, None, Some(&leader)))
                .leader_input_stale
        );
    }

    #[test]
    fn time_running_backwards_restarts_the_filter() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        let d = seen(5 * TS);
        assert!(e.on_tick(&tick(5), &inputs(Some(&d), None, None)).valid);
        assert!(e.on_tick(&tick(6), &inputs(None, None, None)).valid);
        // A restarted simulator: its clock starts again (what the old run
        // sent for later ticks the synchroniser forgets).
        assert!(!e.on_tick(&tick(0), &inputs(None, None, None)).valid);
        for k in 1..8 {
            assert!(
                !e.on_tick(&tick(k), &inputs(None, None, None)).valid,
                "tick {k}"
            );
        }
        let d = seen(8 * TS);
        assert!(e.on_tick(&tick(8), &inputs(Some(&d), None, None)).valid);
    }

    /// Issue 18: the estimator (or the clock) stalled, and ticks were lost:
    /// nothing predicted the relative motion over them, so the cloud is stale
    /// (0.6 m off after a 2 s stall, fused back over 7 s). It starts over from
    /// the next detection instead; until then there is no estimate.
    #[test]
    fn ticks_lost_for_longer_than_the_gap_bound_restart_the_filter_from_the_next_detection() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        let none = inputs(None, None, None);
        for k in 1..=5 {
            let d = seen(k * TS);
            assert!(e.on_tick(&tick(k), &inputs(Some(&d), None, None)).valid);
        }
        // One lost tick is still bridged by prediction.
        assert!(e.on_tick(&tick(7), &none).valid);
        // 2 s of ticks lost, no detection at the first tick after them.
        let out = e.on_tick(&tick(67), &none);
        assert!(!out.valid, "a stale cloud was reported as an estimate");
        let d = seen(68 * TS);
        let out = e.on_tick(&tick(68), &inputs(Some(&d), None, None));
        assert!(
            out.valid && out.event == Some(Event::Initialised),
            "{out:?}"
        );
        // A detection at the first tick after the gap starts it over at once.
        let d = seen(128 * TS);
        let out = e.on_tick(&tick(128), &inputs(Some(&d), None, None));
        assert!(
            out.valid && out.event == Some(Event::Initialised),
            "{out:?}"
        );
    }

    #[test]
    fn a_robot_without_a_leader_is_refused() {
        let mut p = placement();
        p.leader = None;
        assert!(matches!(
            Estimator::new(&params(), &p),
            Err(EstimatorError::NoLeader(_))
        ));
        let mut bad = params();
        bad.particles = 0;
        assert!(matches!(
            Estimator::new(&bad, &placement()),
            Err(EstimatorError::Params(_))
        ));
    }

    #[test]
    fn the_seed_stream_is_the_robots_own() {
        // Same placement, same estimates; another robot name, another stream.
        let run = |name: &str| {
            let mut p = placement();
            p.robot.name = name.to_owned();
            let mut e = Estimator::new(&params(), &p).unwrap();
            let d = seen(TS);
            e.on_tick(&tick(1), &inputs(Some(&d), None, None))
        };
        assert_eq!(run("f1"), run("f1"));
        assert_ne!(run("f1").pose, run("f2").pose);
    }
}
