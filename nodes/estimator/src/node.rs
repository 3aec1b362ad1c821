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
//! from the next detection, and the estimate is invalid until then. Samples newer than the tick wait for
//! their tick, so a stage that falls behind still pairs the data of each tick with
//! that tick, and a lockstep run stays deterministic. Nothing here allocates after
//! start-up: the pending samples live in fixed arrays.

use interfaces::msg::{BaseState, Header, LeaderDetection, Message, Tick};
use interfaces::robot_model::WheelSpeeds;
use interfaces::runtime::{
    Flow, LoopError, LoopExit, LoopSpec, Placement, Runtime, RuntimeError, Wake,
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

    let clock = rt.subscribe(&names::CLOCK.name())?;
    let detection = rt.subscribe(&names::LEADER_DETECTION.of(robot))?;
    let own_base = rt.subscribe(&names::BASE.of(robot))?;
    let leader_base = rt.subscribe(&names::BASE.of(&leader.name))?;
    let mut output = rt.publish(&names::LEADER_ESTIMATE.of(robot))?;
    rt.ready();
    tracing::info!(
        "estimating {}'s pose with {} particles (N_thr {})",
        leader.name,
        params.particles,
        params.resample_threshold
    );

    let lockstep = rt.mode() == interfaces::runtime::Mode::Lockstep;
    let mut ticks = Pending::<Tick, TICKS>::new();
    // The leader's wheels may come from another computer, over a link that
    // can drop (docs/architecture.md §9): wait for them, but not on every tick of an outage.
    let mut leader_wait = interfaces::runtime::StampWait::new();
    let spec = LoopSpec::new().input(clock.listener());
    let exit = rt
        .run_loop(spec, |wake| {
            if wake != Wake::Input(0) {
                return Ok(Flow::Continue);
            }
            // Ticks first, then the data: a tick is published after its step's
            // data, so for every tick taken here, all its data is drained below (data
            // for later ticks waits in `Pending` for its tick).
            let mut newest_tick = None;
            clock.for_each(|t| {
                newest_tick = Some(t.header.stamp_ns);
                ticks.push(*t);
            })?;
            if let (true, Some(stamp)) = (lockstep, newest_tick) {
                // In lockstep both bases of this tick exist (the simulator sent
                // them before the tick): wait for them by stamp, so the estimate
                // never depends on scheduling. Then the detection of the tick,
                // sent before the bases, is here too.
                own_base.drain_until_stamp(
                    stamp,
                    interfaces::runtime::LOCKSTEP_INPUT_WAIT,
                    |b| estimator.push_own_base(*b),
                )?;
                leader_wait
                    .drain_until_stamp(&leader_base, stamp, |b| estimator.push_leader_base(*b))?;
            }
            detection.for_each(|d| estimator.push_detection(*d))?;
            own_base.for_each(|b| estimator.push_own_base(*b))?;
            leader_base.for_each(|b| estimator.push_leader_base(*b))?;
            // Only the clock wakes this loop; keep the others' event state empty.
            detection.clear_wakeups();
            own_base.clear_wakeups();
            leader_base.clear_wakeups();
            while let Some(tick) = ticks.pop_oldest() {
                rt.clock().observe(tick.header.stamp_ns);
                let estimate = estimator.on_tick(&tick);
                output.publish(&estimate.to_message(Header::new(tick.header.stamp_ns)))?;
            }
            Ok::<_, RuntimeError>(Flow::Continue)
        })
        .map_err(|e| match e {
            LoopError::Runtime(e) | LoopError::Node(e) => EstimatorError::Runtime(e),
        })?;
    Ok(exit)
}

/// Pending samples per input: a few ticks' worth.
const PENDING: usize = 16;
/// Ticks drained per wake (the clock topic's queue).
const TICKS: usize = 16;

/// The node's state without its ports: the filter and the samples waiting for their
/// tick. Pure, so the pairing rules are tested without IPC.
pub struct Estimator {
    filter: ParticleFilter,
    inputs: Inputs,
    leader_timeout_ns: u64,
    max_tick_gap_ns: u64,
    last_tick_ns: Option<u64>,
    own_wheels: Option<WheelSpeeds>,
    leader_wheels: Option<(u64, WheelSpeeds)>,
    /// Transitions worth a log line (logged once each way).
    leader_stale: bool,
    own_missing: bool,
}

/// Samples waiting for their tick.
struct Inputs {
    detections: Pending<LeaderDetection, PENDING>,
    own_base: Pending<BaseState, PENDING>,
    leader_base: Pending<BaseState, PENDING>,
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
            inputs: Inputs {
                detections: Pending::new(),
                own_base: Pending::new(),
                leader_base: Pending::new(),
            },
            leader_timeout_ns: (params.leader_input_timeout_s * 1e9) as u64,
            max_tick_gap_ns: (params.max_tick_gap_s * 1e9) as u64,
            last_tick_ns: None,
            own_wheels: None,
            leader_wheels: None,
            leader_stale: false,
            own_missing: false,
        })
    }

    pub fn filter(&self) -> &ParticleFilter {
        &self.filter
    }

    /// Queues a `{r}/leader_detection` sample.
    pub fn push_detection(&mut self, d: LeaderDetection) {
        self.inputs.detections.push(d);
    }
    /// Queues a `{r}/base` sample (the follower's own base).
    pub fn push_own_base(&mut self, b: BaseState) {
        self.inputs.own_base.push(b);
    }
    /// Queues a `{leader}/base` sample.
    pub fn push_leader_base(&mut self, b: BaseState) {
        self.inputs.leader_base.push(b);
    }

    /// One filter step for `tick`, on the samples of its time; the estimate to publish
    /// stamped `tick.header.stamp_ns`.
    pub fn on_tick(&mut self, tick: &Tick) -> Estimate {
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
            self.inputs.detections.drop_after(t);
            self.inputs.own_base.drop_after(t);
            self.inputs.leader_base.drop_after(t);
            self.own_wheels = None;
            self.leader_wheels = None;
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

        let detection = self
            .inputs
            .detections
            .take_newest_at_or_before(t)
            .filter(|d| t - d.header.stamp_ns < period)
            .and_then(|d| Measurement::from_detection(&d));
        if let Some(b) = self.inputs.own_base.take_newest_at_or_before(t) {
            self.own_wheels = Some(b.wheel_speeds);
        }
        if let Some(b) = self.inputs.leader_base.take_newest_at_or_before(t) {
            self.leader_wheels = Some((b.header.stamp_ns, b.wheel_speeds));
        }

        let own_missing = self.own_wheels.is_none();
        if own_missing != self.own_missing {
            if own_missing {
                tracing::warn!("no own base state yet: assuming the follower stands still");
            } else {
                tracing::info!("own base state arrived");
            }
            self.own_missing = own_missing;
        }
        let (leader_wheels, leader_stale) = match self.leader_wheels {
            Some((stamp, w)) => (w, t - stamp > self.leader_timeout_ns),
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
            self.own_wheels.unwrap_or_default(),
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

/// Up to `N` samples waiting for their tick, in fixed storage. When full, the oldest
/// sample (smallest stamp) gives way.
pub(crate) struct Pending<T: Message, const N: usize> {
    items: [Option<T>; N],
}

impl<T: Message, const N: usize> Pending<T, N> {
    pub(crate) fn new() -> Self {
        Pending { items: [None; N] }
    }

    fn stamp(t: &T) -> u64 {
        t.header().stamp_ns
    }

    pub(crate) fn push(&mut self, sample: T) {
        let mut slot = 0;
        let mut oldest = u64::MAX;
        for (i, item) in self.items.iter().enumerate() {
            match item {
                None => {
                    slot = i;
                    break;
                }
                Some(s) if Self::stamp(s) < oldest => {
                    oldest = Self::stamp(s);
                    slot = i;
                }
                Some(_) => {}
            }
        }
        self.items[slot] = Some(sample);
    }

    /// Removes every sample stamped ≤ `t` and returns the newest of them (the first
    /// pushed among equal stamps).
    pub(crate) fn take_newest_at_or_before(&mut self, t: u64) -> Option<T> {
        let mut newest: Option<T> = None;
        for item in self.items.iter_mut() {
            if let Some(s) = item
                && Self::stamp(s) <= t
            {
                if newest.is_none_or(|n| Self::stamp(s) > Self::stamp(&n)) {
                    newest = Some(*s);
                }
                *item = None;
            }
        }
        newest
    }

    /// Forgets every sample stamped after `t` (the future of a clock that restarted).
    pub(crate) fn drop_after(&mut self, t: u64) {
        for item in self.items.iter_mut() {
            if item.as_ref().is_some_and(|s| Self::stamp(s) > t) {
                *item = None;
            }
        }
    }

    /// Removes and returns the oldest sample.
    pub(crate) fn pop_oldest(&mut self) -> Option<T> {
        let mut oldest: Option<usize> = None;
        for (i, item) in self.items.iter().enumerate() {
            if let Some(s) = item
                && oldest
                    .and_then(|o| self.items[o].as_ref())
                    .is_none_or(|o| Self::stamp(s) < Self::stamp(o))
            {
                oldest = Some(i);
            }
        }
        oldest.and_then(|i| self.items[i].take())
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

    #[test]
    fn pending_takes_the_newest_due_sample_and_keeps_later_ones() {
        let mut p = Pending::<BaseState, 4>::new();
        assert!(p.take_newest_at_or_before(100).is_none());
        for s in [10, 30, 20, 50] {
            p.push(base(s, s as f64, 0.0));
        }
        let b = p.take_newest_at_or_before(30).unwrap();
        assert_eq!(b.header.stamp_ns, 30);
        // 10 and 20 went with it; 50 waits.
        assert!(p.take_newest_at_or_before(49).is_none());
        assert_eq!(p.take_newest_at_or_before(50).unwrap().header.stamp_ns, 50);
        // Full: the oldest gives way.
        for s in [1, 2, 3, 4, 5] {
            p.push(base(s, 0.0, 0.0));
        }
        assert_eq!(p.pop_oldest().unwrap().header.stamp_ns, 2);
        assert_eq!(p.pop_oldest().unwrap().header.stamp_ns, 3);
        assert_eq!(p.take_newest_at_or_before(10).unwrap().header.stamp_ns, 5);
        assert!(p.pop_oldest().is_none());
    }

    #[test]
    fn invalid_until_the_first_detection_then_valid() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        for k in 0..3 {
            e.push_own_base(base(k * TS, 0.0, 0.0));
            e.push_leader_base(base(k * TS, 0.0, 0.0));
            // Camera frames without the leader are no measurement.
            e.push_detection(unseen(k * TS));
            let out = e.on_tick(&tick(k));
            assert!(!out.valid && !out.leader_input_stale, "{out:?}");
            let msg = out.to_message(Header::new(k * TS));
            assert!(!msg.is_valid());
        }
        e.push_own_base(base(3 * TS, 0.0, 0.0));
        e.push_leader_base(base(3 * TS, 0.0, 0.0));
        e.push_detection(seen(3 * TS));
        let out = e.on_tick(&tick(3));
        assert!(out.valid && out.measurement_updated && out.event == Some(Event::Initialised));
        // Next tick without a camera frame: still valid, nothing fused.
        e.push_own_base(base(4 * TS, 0.0, 0.0));
        e.push_leader_base(base(4 * TS, 0.0, 0.0));
        let out = e.on_tick(&tick(4));
        assert!(out.valid && !out.measurement_updated);
    }

    #[test]
    fn a_detection_is_used_at_its_own_tick_only() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        // Stamped for tick 2 but queued early: not used at tick 1.
        e.push_detection(seen(2 * TS));
        assert!(!e.on_tick(&tick(1)).valid);
        assert!(e.on_tick(&tick(2)).valid);
        // Older than one period at its tick: dropped, not fused late.
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        e.push_detection(seen(TS));
        assert!(!e.on_tick(&tick(3)).valid);
        assert!(
            !e.on_tick(&tick(4)).valid,
            "a dropped detection does not come back"
        );
    }

    #[test]
    fn the_leader_input_goes_stale_after_its_timeout_and_recovers() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        // Never received: stale from the start.
        assert!(e.on_tick(&tick(0)).leader_input_stale);
        e.push_leader_base(base(TS, 0.3, 0.3));
        e.push_detection(seen(TS));
        assert!(!e.on_tick(&tick(1)).leader_input_stale);
        // 0.5 s = 15 ticks: still fresh at 15 ticks of age, stale after.
        for k in 2..=16 {
            assert!(!e.on_tick(&tick(k)).leader_input_stale, "tick {k}");
        }
        assert!(e.on_tick(&tick(17)).leader_input_stale);
        let m = e.on_tick(&tick(18)).to_message(Header::new(18 * TS));
        assert!(m.leader_input_stale() && m.is_valid());
        e.push_leader_base(base(19 * TS, 0.3, 0.3));
        assert!(!e.on_tick(&tick(19)).leader_input_stale);
    }

    #[test]
    fn time_running_backwards_restarts_the_filter() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        e.push_detection(seen(5 * TS));
        assert!(e.on_tick(&tick(5)).valid);
        assert!(e.on_tick(&tick(6)).valid);
        // A restarted simulator: its clock starts again. What the old run queued for
        // later ticks is forgotten.
        e.push_detection(seen(7 * TS));
        assert!(!e.on_tick(&tick(0)).valid);
        for k in 1..8 {
            assert!(!e.on_tick(&tick(k)).valid, "tick {k}");
        }
        e.push_detection(seen(8 * TS));
        assert!(e.on_tick(&tick(8)).valid);
    }

    /// Issue 18: the estimator (or the clock) stalled, and ticks were lost:
    /// nothing predicted the relative motion over them, so the cloud is stale
    /// (0.6 m off after a 2 s stall, fused back over 7 s). It starts over from
    /// the next detection instead; until then there is no estimate.
    #[test]
    fn ticks_lost_for_longer_than_the_gap_bound_restart_the_filter_from_the_next_detection() {
        let mut e = Estimator::new(&params(), &placement()).unwrap();
        for k in 1..=5 {
            e.push_detection(seen(k * TS));
            assert!(e.on_tick(&tick(k)).valid);
        }
        // One lost tick is still bridged by prediction.
        assert!(e.on_tick(&tick(7)).valid);
        // 2 s of ticks lost, no detection at the first tick after them.
        let out = e.on_tick(&tick(67));
        assert!(!out.valid, "a stale cloud was reported as an estimate");
        e.push_detection(seen(68 * TS));
        let out = e.on_tick(&tick(68));
        assert!(
            out.valid && out.event == Some(Event::Initialised),
            "{out:?}"
        );
        // A detection at the first tick after the gap starts it over at once.
        e.push_detection(seen(128 * TS));
        let out = e.on_tick(&tick(128));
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
            e.push_detection(seen(TS));
            e.on_tick(&tick(1))
        };
        assert_eq!(run("f1"), run("f1"));
        assert_ne!(run("f1").pose, run("f2").pose);
    }
}
