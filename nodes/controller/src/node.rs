//! The IPC glue of the `controller` process: ports, triggering, staleness, the
//! stop contract, and the command and status of every tick.
//!
//! - `flexible`: triggered by `{r}/reference`; reads `{r}/leader_estimate`,
//!   `{r}/scan` and `{r}/base` (published before the reference of the same tick).
//! - `path`: triggered by `sim/clock`; reads `{r}/pose` and `{r}/scan`.
//! - `leader_follower`: triggered by `sim/clock`; reads `{r}/base` (wheel odometry),
//!   `{r}/scan` and `{r}/leader_detection`. A missing or empty detection is not
//!   stale input but a lost leader (Algorithm 4.2); stale odometry or laser stops.
//! - `virtual_structure`: triggered by `sim/clock`; reads `{r}/pose`,
//!   `fleet/reference`, `{r}/scan` and every other formation robot's
//!   `fleet/{n}/pose`, and re-publishes its own `{r}/pose` as `fleet/{r}/pose`
//!   (first thing in the tick, before waiting on the neighbours', so that in
//!   lockstep no two controllers wait on each other).
//!
//! All publish `{r}/control_status`, then `{r}/cmd`, each stamped with the
//! trigger's time t_k (the simulator matches the command's stamp exactly; the
//! status goes first so that it is recorded before the simulator's next step).
//! Every input is judged on stamps: missing, or older than `input_timeout_s`
//! before t_k, and the controller commands a stop with
//! `StopReason::InputDeadlineMissed`. In real time a silent trigger does the same
//! at each deadline. Every subscriber is opened before the `{r}/cmd` publisher: the
//! lockstep simulator starts stepping when it sees that publisher.
//!
//! Inputs are sampled at the trigger as the newest message not newer than t_k
//! (docs/architecture.md §3); one newer message is held back for a later tick.

use std::time::Duration;

use interfaces::msg::{
    BaseCommand, BaseState, ControlStatus, FormationReference, Header, LaserScan, LeaderDetection,
    LocalisationPose, Message, RelativePoseEstimate, StopReason, Strategy, Tick,
};
use interfaces::robot_model::{BodyVelocity, VelocityLimits};
use interfaces::runtime::{
    Flow, LoopError, LoopExit, LoopSpec, Mode, Placement, Publication, Runtime, RuntimeError,
    Subscription, Wake, age_ns,
};
use interfaces::topic::names;

use crate::flexible::{FlexibleController, Law, ReferenceInput};
use crate::leader_follower::{self, LeaderFollower, Phase};
use crate::obstacle::{Mask, mount_from_params, nearest_point};
use crate::params::{ControllerParams, ParamsError, StrategyKind};
use crate::virtual_structure::{FormationInput, Neighbour};

#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// Runs the controller of `placement.robot` with the strategy of `params` until a
/// signal or shutdown; in real time a last stop command is sent on the way out.
pub fn run(
    rt: &Runtime,
    params: &ControllerParams,
    placement: &Placement,
) -> Result<LoopExit, ControllerError> {
    params.validate()?;
    for warning in params.warnings(&placement.robot.limits) {
        tracing::warn!("{warning}");
    }
    match params.strategy {
        StrategyKind::Flexible => run_flexible(rt, params, placement),
        StrategyKind::Path => run_path(rt, params, placement),
        StrategyKind::LeaderFollower => run_leader_follower(rt, params, placement),
        StrategyKind::VirtualStructure => run_virtual_structure(rt, params, placement),
    }
}

/// `{r}/control_status` and `{r}/cmd`, opened in that order (cmd last).
struct Outputs {
    status: Publication<ControlStatus>,
    cmd: Publication<BaseCommand>,
    limits: VelocityLimits,
    strategy: Strategy,
    /// The last stop reason logged, to log transitions only (no allocation per tick).
    logged: StopReason,
}

impl Outputs {
    fn open(rt: &Runtime, placement: &Placement, strategy: Strategy) -> Result<Self, RuntimeError> {
        let robot = placement.robot.name.as_str();
        let status = rt.publish(&names::CONTROL_STATUS.of(robot))?;
        let cmd = rt.publish(&names::CMD.of(robot))?;
        Ok(Self {
            status,
            cmd,
            limits: placement.robot.limits,
            strategy,
            logged: StopReason::NotStopped,
        })
    }

    fn status(&self, stamp_ns: u64) -> ControlStatus {
        ControlStatus::new(Header::new(stamp_ns), self.strategy)
    }

    /// Saturates `velocity` to the limits, flags it in `status`, publishes both.
    fn send(
        &mut self,
        stamp_ns: u64,
        velocity: BodyVelocity,
        mut status: ControlStatus,
    ) -> Result<(), RuntimeError> {
        let command = self.limits.saturate(velocity);
        status.set_saturated(command != velocity);
        let reason = status.stop_reason().unwrap_or(StopReason::NotStopped);
        if reason != self.logged {
            if reason == StopReason::NotStopped {
                tracing::info!("controlling again (t = {:.3} s)", stamp_ns as f64 * 1e-9);
            } else {
                tracing::warn!("stopping: {reason:?} (t = {:.3} s)", stamp_ns as f64 * 1e-9);
            }
            self.logged = reason;
        }
        self.status.publish(&status)?;
        self.cmd
            .publish(&BaseCommand::new(Header::new(stamp_ns), command))?;
        Ok(())
    }

    /// Sends `velocity`, or a stop if it is not finite.
    fn send_finite(
        &mut self,
        stamp_ns: u64,
        velocity: BodyVelocity,
        status: ControlStatus,
    ) -> Result<(), RuntimeError> {
        if finite(velocity) {
            self.send(stamp_ns, velocity, status)
        } else {
            self.stop(stamp_ns, StopReason::NonFinite, status)
        }
    }

    /// Real time only: the trigger went silent; a stop stamped now.
    fn stop_silent(&mut self, rt: &Runtime) -> Result<(), RuntimeError> {
        let now = rt.now_ns();
        self.stop(now, StopReason::InputDeadlineMissed, self.status(now))
    }

    /// A stop for `reason`, with whatever `status` already says.
    fn stop(
        &mut self,
        stamp_ns: u64,
        reason: StopReason,
        mut status: ControlStatus,
    ) -> Result<(), RuntimeError> {
        status.set_stop_reason(reason);
        self.send(stamp_ns, BodyVelocity::default(), status)
    }
}

/// One input sampled at the ticks: the newest message not newer than the tick, and
/// the newest newer one held back (real time: it may arrive before its tick).
struct Sampler<T> {
    current: Option<T>,
    pending: Option<T>,
}

impl<T: Message + std::fmt::Debug> Sampler<T> {
    fn new() -> Self {
        Self {
            current: None,
            pending: None,
        }
    }

    fn offer(&mut self, m: &T, t_ns: u64) {
        let stamp = m.header().stamp_ns;
        let newer = |slot: &Option<T>| slot.as_ref().is_none_or(|c| stamp >= c.header().stamp_ns);
        if stamp <= t_ns {
            if newer(&self.current) {
                self.current = Some(*m);
            }
        } else if newer(&self.pending) {
            self.pending = Some(*m);
        }
    }

    /// Drains `sub` and returns the sample for tick `t_ns`, if any. In
    /// lockstep, an input of this very tick that has not been delivered yet is
    /// waited for (bounded), so the command never depends on scheduling.
    fn sample(
        &mut self,
        sub: &Subscription<T>,
        t_ns: u64,
        lockstep: bool,
    ) -> Result<Option<&T>, RuntimeError> {
        if let Some(p) = self.pending.take() {
            self.offer(&p, t_ns);
        }
        sub.for_each(|m| self.offer(m, t_ns))?;
        let have_tick = |c: &Option<T>, p: &Option<T>| {
            c.as_ref().is_some_and(|m| m.header().stamp_ns >= t_ns) || p.is_some()
        };
        if lockstep && !have_tick(&self.current, &self.pending) {
            let _ = sub.drain_until_stamp(t_ns, interfaces::runtime::LOCKSTEP_INPUT_WAIT, |m| {
                self.offer(m, t_ns)
            })?;
        }
        Ok(self.current.as_ref())
    }
}

/// The radius around the leader within which laser points are the leader, not
/// obstacles: its own radius (it is the robot being masked), plus the margin.
fn leader_mask_radius(placement: &Placement, margin_m: f64) -> f64 {
    placement
        .leader
        .as_ref()
        .map_or(placement.robot.radius_m, |l| l.radius_m)
        + margin_m
}

fn loop_error(e: LoopError<RuntimeError>) -> ControllerError {
    match e {
        LoopError::Runtime(e) | LoopError::Node(e) => ControllerError::Runtime(e),
    }
}

/// `stamp` is usable at `now`: present and at most `timeout_ns` old.
fn fresh(now_ns: u64, stamp_ns: Option<u64>, timeout_ns: u64) -> bool {
    stamp_ns.is_some_and(|s| age_ns(now_ns, s) <= timeout_ns)
}

fn finite(v: BodyVelocity) -> bool {
    v.v_mps.is_finite() && v.omega_radps.is_finite()
}

/// The last word on the way out, in real time: a stop stamped now. In lockstep the
/// simulator stops a robot without a command by itself, and an extra command
/// (with a stamp already answered) would only make the recording's tail depend on
/// shutdown timing.
fn final_stop(rt: &Runtime, out: &mut Outputs) {
    if rt.mode() != Mode::Realtime {
        return;
    }
    let now = rt.now_ns();
    if let Err(e) = out.stop(now, StopReason::Shutdown, out.status(now)) {
        tracing::warn!("could not send the final stop: {e}");
    }
}

fn run_flexible(
    rt: &Runtime,
    params: &ControllerParams,
    placement: &Placement,
) -> Result<LoopExit, ControllerError> {
    let fp = params.flexible_params();
    let config = fp.config()?;
    let mut controller = FlexibleController::new(config);
    let robot = placement.robot.name.as_str();
    let reference = rt.subscribe(&names::REFERENCE.of(robot))?;
    let estimate = rt.subscribe(&names::LEADER_ESTIMATE.of(robot))?;
    let scan = rt.subscribe(&names::SCAN.of(robot))?;
    let base = rt.subscribe(&names::BASE.of(robot))?;
    let mut out = Outputs::open(rt, placement, Strategy::Flexible)?;
    rt.ready();

    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let timeout_ns = timeout.as_nanos() as u64;
    let mount = mount_from_params(params.laser_mount);
    let mask_radius = leader_mask_radius(placement, fp.mask_margin_m);
    let mut base_in: Sampler<BaseState> = Sampler::new();
    let mut estimate_in: Sampler<RelativePoseEstimate> = Sampler::new();
    // Scans are 6 KB: sampled in a buffer allocated once.
    let mut scan_in: Box<Sampler<LaserScan>> = Box::new(Sampler::new());
    tracing::info!(
        "flexible controller for {robot}: triggered by {}, stop after {} s of stale input",
        reference.topic(),
        params.input_timeout_s
    );

    let lockstep = rt.mode() == Mode::Lockstep;
    let spec = LoopSpec::new().input_with_deadline(reference.listener(), timeout);
    let exit = rt
        .run_loop(spec, |wake| {
            match wake {
                Wake::Input(_) => {
                    let Some(r) = reference.latest()? else {
                        return Ok(Flow::Continue);
                    };
                    let t = r.header.stamp_ns;
                    rt.clock().observe(t);
                    let b = base_in.sample(&base, t, lockstep)?.copied();
                    let e = estimate_in.sample(&estimate, t, lockstep)?.copied();
                    let mut status = out.status(t);
                    let inputs_fresh = fresh(rt.now_ns(), Some(t), timeout_ns)
                        && fresh(t, b.map(|b| b.header.stamp_ns), timeout_ns)
                        && fresh(t, e.map(|e| e.header.stamp_ns), timeout_ns);
                    let scan_now = scan_in.sample(&scan, t, lockstep)?;
                    let scan_fresh = fresh(t, scan_now.map(|s| s.header.stamp_ns), timeout_ns);
                    let (Some(b), Some(e), Some(scan_now), true) =
                        (b, e, scan_now, inputs_fresh && scan_fresh)
                    else {
                        controller.reset();
                        out.stop(t, StopReason::InputDeadlineMissed, status)?;
                        return Ok(Flow::Continue);
                    };
                    // The leader, as far as the estimate of this tick knows it; its
                    // laser points are not obstacles.
                    let leader =
                        (e.is_valid() && e.pose.is_finite()).then_some([e.pose.x, e.pose.y]);
                    let mask = [Mask {
                        center: leader.unwrap_or([0.0, 0.0]),
                        radius_m: mask_radius,
                    }];
                    let masks = if leader.is_some() { &mask[..] } else { &[] };
                    let obstacle = nearest_point(scan_now, &mount, config.sensing_range_m, masks);
                    status.set_nearest_obstacle(obstacle.map(|o| o.to_msg()));
                    if b.estop() {
                        controller.reset();
                        out.stop(t, StopReason::EmergencyStop, status)?;
                        return Ok(Flow::Continue);
                    }
                    let leader_slot = [leader.unwrap_or([0.0, 0.0])];
                    let neighbours = if leader.is_some() {
                        &leader_slot[..]
                    } else {
                        &[]
                    };
                    let constraints =
                        controller.constraints(obstacle.map(|o| o.position), neighbours);
                    status.set_constraints(Some((constraints.g, constraints.w)));
                    status.set_region(constraints.zone().region());
                    if !r.is_valid() {
                        controller.reset();
                        out.stop(t, StopReason::NoReference, status)?;
                        return Ok(Flow::Continue);
                    }
                    let input = ReferenceInput {
                        pose: r.pose,
                        v_mps: r.v_mps,
                        omega_radps: r.omega_radps,
                    };
                    let inputs_finite = r.pose.is_finite()
                        && r.v_mps.is_finite()
                        && r.omega_radps.is_finite()
                        && b.odom.is_finite();
                    if !inputs_finite {
                        controller.reset();
                        out.stop(t, StopReason::NonFinite, status)?;
                        return Ok(Flow::Continue);
                    }
                    let step = controller.step(t, &input, b.odom, constraints);
                    if step.law == Law::Stop {
                        out.stop(t, StopReason::Infeasible, status)?;
                    } else if !finite(step.velocity) {
                        controller.reset();
                        out.stop(t, StopReason::NonFinite, status)?;
                    } else {
                        out.send(t, step.velocity, status)?;
                    }
                }
                Wake::DeadlineMissed(_) => {
                    // Real time only: the reference went silent.
                    controller.reset();
                    let now = rt.now_ns();
                    out.stop(now, StopReason::InputDeadlineMissed, out.status(now))?;
                }
                Wake::Interval => {}
            }
            Ok::<_, RuntimeError>(Flow::Continue)
        })
        .map_err(loop_error)?;
    final_stop(rt, &mut out);
    Ok(exit)
}

/// Runs `on_tick` for every `sim/clock` tick (its time observed first), with Ts
/// of the tick ([`tick_dt_s`]), until a signal or shutdown; in real time a silent
/// clock stops the robot at each deadline, and a last stop is sent on the way out
/// (the `path`, `leader_follower` and `virtual_structure` strategies).
fn on_clock_ticks(
    rt: &Runtime,
    clock: &Subscription<Tick>,
    timeout: Duration,
    out: &mut Outputs,
    mut on_tick: impl FnMut(&mut Outputs, Tick, f64) -> Result<(), RuntimeError>,
) -> Result<LoopExit, ControllerError> {
    let mut last_tick_ns: Option<u64> = None;
    let spec = LoopSpec::new().input_with_deadline(clock.listener(), timeout);
    let exit = rt
        .run_loop(spec, |wake| {
            match wake {
                Wake::Input(_) => {
                    if let Some(tick) = clock.latest()? {
                        let t = tick.header.stamp_ns;
                        rt.clock().observe(t);
                        let dt_s = tick_dt_s(tick.period_ns, t, last_tick_ns);
                        last_tick_ns = Some(t);
                        on_tick(out, tick, dt_s)?;
                    }
                }
                Wake::DeadlineMissed(_) => out.stop_silent(rt)?,
                Wake::Interval => {}
            }
            Ok::<_, RuntimeError>(Flow::Continue)
        })
        .map_err(loop_error)?;
    final_stop(rt, out);
    Ok(exit)
}

/// Ts for a virtual target: the tick's period, else the stamp step.
fn tick_dt_s(period_ns: u64, t_ns: u64, last_tick_ns: Option<u64>) -> f64 {
    match (period_ns, last_tick_ns) {
        (p, _) if p > 0 => p as f64 * 1e-9,
        (_, Some(prev)) if t_ns > prev => (t_ns - prev) as f64 * 1e-9,
        _ => 0.0,
    }
}

fn run_leader_follower(
    rt: &Runtime,
    params: &ControllerParams,
    placement: &Placement,
) -> Result<LoopExit, ControllerError> {
    let lp = params.leader_follower_params();
    let config = lp.config()?;
    let mut follower = LeaderFollower::new(config);
    let robot = placement.robot.name.as_str();
    let clock = rt.subscribe(&names::CLOCK.name())?;
    let base = rt.subscribe(&names::BASE.of(robot))?;
    let scan = rt.subscribe(&names::SCAN.of(robot))?;
    let detection = rt.subscribe(&names::LEADER_DETECTION.of(robot))?;
    let mut out = Outputs::open(rt, placement, Strategy::LeaderFollower)?;
    rt.ready();

    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let timeout_ns = timeout.as_nanos() as u64;
    let mount = mount_from_params(params.laser_mount);
    let mask_radius = leader_mask_radius(placement, lp.mask_margin_m);
    let mut base_in: Sampler<BaseState> = Sampler::new();
    let mut detection_in: Sampler<LeaderDetection> = Sampler::new();
    let mut scan_in: Box<Sampler<LaserScan>> = Box::new(Sampler::new());
    // The stamp of the newest detection handed to the law: each is used once.
    let mut used_detection_ns: Option<u64> = None;
    let mut phase = Phase::Waiting;
    if let Some(c) = lp.conditions() {
        for line in c.lines() {
            tracing::info!("{robot}: {line}");
        }
    }
    tracing::info!(
        "leader_follower controller for {robot}: rho_d = {} m, alpha_d = {} deg, stop after {} s of stale odometry or laser",
        lp.rho_d_m,
        lp.alpha_d_deg,
        params.input_timeout_s
    );

    let lockstep = rt.mode() == Mode::Lockstep;
    on_clock_ticks(rt, &clock, timeout, &mut out, |out, tick, dt_s| {
        let t = tick.header.stamp_ns;
        let b = base_in.sample(&base, t, lockstep)?.copied();
        // Not waited for: a camera frame is not due every tick, and the
        // simulator publishes it before the tick in lockstep.
        let d = detection_in.sample(&detection, t, false)?.copied();
        let mut status = out.status(t);
        let inputs_fresh = fresh(rt.now_ns(), Some(t), timeout_ns)
            && fresh(t, b.map(|b| b.header.stamp_ns), timeout_ns);
        let scan_now = scan_in.sample(&scan, t, lockstep)?;
        let scan_fresh = fresh(t, scan_now.map(|s| s.header.stamp_ns), timeout_ns);
        let (Some(b), Some(scan_now), true) = (b, scan_now, inputs_fresh && scan_fresh) else {
            out.stop(t, StopReason::InputDeadlineMissed, status)?;
            return Ok(());
        };
        if !b.odom.is_finite() {
            out.stop(t, StopReason::NonFinite, status)?;
            return Ok(());
        }
        if b.estop() {
            out.stop(t, StopReason::EmergencyStop, status)?;
            return Ok(());
        }
        // A new detection of the leader, fresh, with range and bearing.
        let seen = d.and_then(|d| {
            let stamp = d.header.stamp_ns;
            let new = used_detection_ns.is_none_or(|u| stamp > u);
            if !(new && fresh(t, Some(stamp), timeout_ns)) {
                return None;
            }
            used_detection_ns = Some(stamp);
            Some((d.range_m()?, d.bearing_rad()?))
        });
        // The leader's laser points are not obstacles while it is tracked
        // (where it was last seen, carried by odometry).
        let leader = follower.leader_body(&b.odom);
        let mask = [leader_follower_mask(leader, mask_radius)];
        let masks = if leader.is_some() { &mask[..] } else { &[] };
        let obstacle = nearest_point(scan_now, &mount, lp.sensing_range_m, masks);
        status.set_nearest_obstacle(obstacle.map(|o| o.to_msg()));
        let step = follower.step(&leader_follower::Input {
            t_ns: t,
            odom: b.odom,
            detection: seen,
            obstacle: obstacle.as_ref(),
            dt_s,
        });
        if step.phase != phase {
            tracing::info!(
                "{robot}: {:?} -> {:?} (t = {:.3} s)",
                phase,
                step.phase,
                t as f64 * 1e-9
            );
            phase = step.phase;
        }
        if step.phase == Phase::Lost {
            out.stop(t, StopReason::LeaderLost, status)?;
        } else {
            out.send_finite(t, step.velocity, status)?;
        }
        Ok(())
    })
}

/// The disc around the tracked leader whose laser points are not obstacles.
fn leader_follower_mask(leader: Option<[f64; 2]>, radius_m: f64) -> Mask {
    Mask {
        center: leader.unwrap_or([0.0, 0.0]),
        radius_m,
    }
}

fn run_path(
    rt: &Runtime,
    params: &ControllerParams,
    placement: &Placement,
) -> Result<LoopExit, ControllerError> {
    let pp = params.path.clone().ok_or(ParamsError::MissingPath)?;
    let mut follower = pp.follower()?;
    let robot = placement.robot.name.as_str();
    let clock = rt.subscribe(&names::CLOCK.name())?;
    let pose = rt.subscribe(&names::POSE.of(robot))?;
    let scan = rt.subscribe(&names::SCAN.of(robot))?;
    let mut out = Outputs::open(rt, placement, Strategy::Path)?;
    rt.ready();

    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let timeout_ns = timeout.as_nanos() as u64;
    let mount = mount_from_params(params.laser_mount);
    let omega_max = placement.robot.limits.omega_max_radps;
    let mut pose_in: Sampler<LocalisationPose> = Sampler::new();
    let mut scan_in: Box<Sampler<LaserScan>> = Box::new(Sampler::new());
    tracing::info!(
        "path controller for {robot}: {:.1} m at {} m/s through {} waypoints",
        follower.path().length(),
        pp.cruise_speed_mps,
        pp.waypoints.len()
    );

    let lockstep = rt.mode() == Mode::Lockstep;
    on_clock_ticks(rt, &clock, timeout, &mut out, |out, tick, dt_s| {
        let t = tick.header.stamp_ns;
        let p = pose_in.sample(&pose, t, lockstep)?.copied();
        let mut status = out.status(t);
        let inputs_fresh = fresh(rt.now_ns(), Some(t), timeout_ns)
            && fresh(t, p.map(|p| p.header.stamp_ns), timeout_ns);
        let scan_now = scan_in.sample(&scan, t, lockstep)?;
        let scan_fresh = fresh(t, scan_now.map(|s| s.header.stamp_ns), timeout_ns);
        let (Some(p), Some(scan_now), true) = (p, scan_now, inputs_fresh && scan_fresh) else {
            out.stop(t, StopReason::InputDeadlineMissed, status)?;
            return Ok(());
        };
        let obstacle = nearest_point(scan_now, &mount, pp.sensing_range_m, &[]);
        status.set_nearest_obstacle(obstacle.map(|o| o.to_msg()));
        if !p.pose.is_finite() {
            out.stop(t, StopReason::NonFinite, status)?;
            return Ok(());
        }
        let step = follower.step(&p.pose, obstacle.as_ref(), dt_s, omega_max);
        if step.finished {
            // The path is done: stand (the plan says stop).
            out.stop(t, StopReason::Commanded, status)?;
        } else {
            out.send_finite(t, step.velocity, status)?;
        }
        Ok(())
    })
}

fn run_virtual_structure(
    rt: &Runtime,
    params: &ControllerParams,
    placement: &Placement,
) -> Result<LoopExit, ControllerError> {
    let vp = params
        .virtual_structure
        .clone()
        .ok_or(ParamsError::MissingVirtualStructure)?;
    let config = vp.config()?;
    let formation = vp.formation()?;
    let robot = placement.robot.name.as_str();
    let me = formation.index(robot).ok_or_else(|| ParamsError::Invalid {
        key: "virtual_structure.slots",
        reason: format!("{robot}, the robot of this controller, has no slot"),
    })?;
    let slot = formation.slots[me];
    let clock = rt.subscribe(&names::CLOCK.name())?;
    let pose = rt.subscribe(&names::POSE.of(robot))?;
    let reference = rt.subscribe(&names::FLEET_REFERENCE.name())?;
    let scan = rt.subscribe(&names::SCAN.of(robot))?;
    // The other robots of the formation, in name order, with whether they are
    // desired links of this one.
    let others: Vec<(usize, bool)> = (0..formation.robots.len())
        .filter(|&j| j != me)
        .map(|j| (j, formation.linked(me, j)))
        .collect();
    let mut fleet_in = Vec::with_capacity(others.len());
    for &(j, _) in &others {
        fleet_in.push(rt.subscribe(&names::FLEET_POSE.of(&formation.robots[j]))?);
    }
    let mut fleet_out = rt.publish(&names::FLEET_POSE.of(robot))?;
    let mut out = Outputs::open(rt, placement, Strategy::VirtualStructure)?;
    rt.ready();

    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let timeout_ns = timeout.as_nanos() as u64;
    let mount = mount_from_params(params.laser_mount);
    // Every robot of the formation is taken to be as big as this one (the thesis's
    // robots are all alike, §3.1).
    let mask_radius = placement.robot.radius_m + vp.mask_margin_m;
    let mut pose_in: Sampler<LocalisationPose> = Sampler::new();
    let mut reference_in: Sampler<FormationReference> = Sampler::new();
    let mut neighbours_in: Vec<Sampler<LocalisationPose>> =
        others.iter().map(|_| Sampler::new()).collect();
    let mut neighbours: Vec<Neighbour> = Vec::with_capacity(others.len());
    let mut masks: Vec<Mask> = Vec::with_capacity(others.len());
    let mut scan_in: Box<Sampler<LaserScan>> = Box::new(Sampler::new());
    let mut last_published_ns: Option<u64> = None;
    tracing::info!(
        "virtual-structure controller for {robot}: slot [{:.2}, {:.2}] m, links to {:?}{}",
        slot[0],
        slot[1],
        others
            .iter()
            .filter(|(_, l)| *l)
            .map(|(j, _)| formation.robots[*j].as_str())
            .collect::<Vec<_>>(),
        if vp.transition_bands {
            ""
        } else {
            " (no transition bands: the Fig. 3.7 ablation)"
        }
    );

    let lockstep = rt.mode() == Mode::Lockstep;
    on_clock_ticks(rt, &clock, timeout, &mut out, |out, tick, ts_s| {
        let t = tick.header.stamp_ns;
        let p = pose_in.sample(&pose, t, lockstep)?.copied();
        // Our pose for the neighbours first (each pose once), so that
        // nobody waits on us while we wait on them.
        if let Some(p) = p
            && last_published_ns != Some(p.header.stamp_ns)
        {
            fleet_out.publish(&p)?;
            last_published_ns = Some(p.header.stamp_ns);
        }
        let r = reference_in.sample(&reference, t, lockstep)?.copied();
        let mut status = out.status(t);
        let inputs_fresh = fresh(rt.now_ns(), Some(t), timeout_ns)
            && fresh(t, p.map(|p| p.header.stamp_ns), timeout_ns)
            && fresh(t, r.map(|r| r.header.stamp_ns), timeout_ns);
        // Neighbours: a fresh pose makes a neighbour; a linked one
        // without a fresh pose is a link that cannot be kept: stop.
        neighbours.clear();
        masks.clear();
        let mut links_fresh = true;
        for ((sampler, sub), &(_, linked)) in neighbours_in.iter_mut().zip(&fleet_in).zip(&others) {
            // A neighbour without a running controller (no publisher)
            // is not waited for: it is simply stale.
            let wait = lockstep && sub.port_counts().0 > 0;
            let n = sampler.sample(sub, t, wait)?.copied();
            match n {
                Some(n) if fresh(t, Some(n.header.stamp_ns), timeout_ns) && n.pose.is_finite() => {
                    neighbours.push(Neighbour {
                        position: n.pose.position(),
                        linked,
                    });
                }
                _ => links_fresh &= !linked,
            }
        }
        let scan_now = scan_in.sample(&scan, t, lockstep)?;
        let scan_fresh = fresh(t, scan_now.map(|s| s.header.stamp_ns), timeout_ns);
        let (Some(p), Some(r), Some(scan_now), true) =
            (p, r, scan_now, inputs_fresh && scan_fresh && links_fresh)
        else {
            out.stop(t, StopReason::InputDeadlineMissed, status)?;
            return Ok(());
        };
        let inputs_finite = p.pose.is_finite()
            && r.pose.is_finite()
            && r.v_mps.is_finite()
            && r.omega_radps.is_finite();
        if !inputs_finite {
            out.stop(t, StopReason::NonFinite, status)?;
            return Ok(());
        }
        // The neighbours' bodies are not obstacles: masked in the body frame.
        for n in &neighbours {
            masks.push(Mask {
                center: p.pose.inverse_transform_point(n.position),
                radius_m: mask_radius,
            });
        }
        let obstacle = nearest_point(scan_now, &mount, config.sensing_range_m, &masks);
        status.set_nearest_obstacle(obstacle.map(|o| o.to_msg()));
        let obstacle_g = obstacle.map(|o| p.pose.transform_point(o.position));
        let input = FormationInput {
            pose: r.pose,
            v_mps: r.v_mps,
            omega_radps: r.omega_radps,
        };
        let step = config.step(&p.pose, &input, slot, ts_s, obstacle_g, &neighbours);
        status.set_constraints(Some((step.constraints.g, step.constraints.w)));
        status.set_region(step.zone.region());
        if step.zone == crate::constraints::Zone::Violated {
            out.stop(t, StopReason::Infeasible, status)?;
        } else {
            out.send_finite(t, step.velocity, status)?;
        }
        Ok(())
    })
}
