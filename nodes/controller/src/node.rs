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
//! at each deadline. A scan that sees too little of the sector ahead
//! ([`crate::obstacle::Sight`]) is blindness, not free space: every strategy
//! stops with `StopReason::LaserBlind` until a scan sees again. Every subscriber
//! is opened before the `{r}/cmd` publisher: the lockstep simulator starts
//! stepping when it sees that publisher.
//!
//! Inputs are met by the runtime's [`InputSync`]: the newest message not newer
//! than t_k (docs/architecture.md §3), newer ones held for a later tick, and in lockstep
//! each input of the tick waited for by stamp (the detection, not due every
//! tick, never is).

use std::time::Duration;

use interfaces::msg::{BaseCommand, ControlStatus, Header, StopReason, Strategy, Tick};
use interfaces::robot_model::{BodyVelocity, VelocityLimits};
use interfaces::runtime::{
    Flow, InputSpec, InputSync, Inputs, LoopError, LoopExit, Mode, Placement, Publication, Runtime,
    RuntimeError, SyncEvent, Trigger,
};
use interfaces::topic::names;

use crate::flexible::{FlexibleController, Law, ReferenceInput};
use crate::leader_follower::{self, LeaderFollower, Phase};
use crate::obstacle::{Mask, mount_from_params, sense};
use crate::params::{ControllerParams, ParamsError, StrategyKind};
use crate::recovery::{Hazard, Recovering, Recovery};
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
        // A recovery's motion belongs to the safety stop it gets the robot
        // out of: one episode in the log, however its steps alternate.
        let reason = if status.flags() & ControlStatus::RECOVERING != 0 {
            StopReason::Infeasible
        } else {
            status.stop_reason().unwrap_or(StopReason::NotStopped)
        };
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
    /// A safety stop's step: the recovery's motion (flagged), a stop while
    /// it waits or finds no safe motion (`Infeasible`), or `Trapped` once it
    /// gave up.
    fn recover(
        &mut self,
        stamp_ns: u64,
        recovering: Recovering,
        mut status: ControlStatus,
    ) -> Result<(), RuntimeError> {
        match recovering {
            Recovering::Move(velocity) => {
                status.set_recovering(true);
                self.send_finite(stamp_ns, velocity, status)
            }
            Recovering::Stand => self.stop(stamp_ns, StopReason::Infeasible, status),
            Recovering::GaveUp => self.stop(stamp_ns, StopReason::Trapped, status),
        }
    }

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
    let mut recovery = Recovery::new(params.recovery, placement.robot.radius_m);
    let leader_radius = placement
        .leader
        .as_ref()
        .map_or(placement.robot.radius_m, |l| l.radius_m);
    let robot = placement.robot.name.as_str();
    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let timeout_ns = timeout.as_nanos() as u64;
    let mut sync =
        InputSync::new(rt, &names::REFERENCE.of(robot), Trigger::Newest)?.trigger_deadline(timeout);
    let base = sync.input(rt, &names::BASE.of(robot), InputSpec::at_stamp(timeout))?;
    let estimate = sync.input(
        rt,
        &names::LEADER_ESTIMATE.of(robot),
        InputSpec::at_stamp(timeout),
    )?;
    let scan = sync.input(rt, &names::SCAN.of(robot), InputSpec::at_stamp(timeout))?;
    let mut out = Outputs::open(rt, placement, Strategy::Flexible)?;
    rt.ready();

    let mount = mount_from_params(params.laser_mount);
    let sight = params.sight();
    let mask_radius = leader_mask_radius(placement, fp.mask_margin_m);
    tracing::info!(
        "flexible controller for {robot}: triggered by {}, stop after {} s of stale input",
        sync.trigger_topic(),
        params.input_timeout_s
    );

    let exit = sync
        .run(rt, |event| {
            let inputs = match event {
                SyncEvent::Step(inputs) => inputs,
                SyncEvent::Silent => {
                    // Real time only: the reference went silent.
                    controller.reset();
                    out.stop_silent(rt)?;
                    return Ok(Flow::Continue);
                }
            };
            let r = inputs.trigger();
            let t = inputs.stamp_ns();
            let mut status = out.status(t);
            let trigger_fresh = inputs.trigger_age_ns() <= timeout_ns;
            let (Some(b), Some(e), Some(scan_now), true) = (
                inputs.fresh(base),
                inputs.fresh(estimate),
                inputs.fresh(scan),
                trigger_fresh,
            ) else {
                controller.reset();
                out.stop(t, StopReason::InputDeadlineMissed, status)?;
                return Ok(Flow::Continue);
            };
            // The leader, as far as the estimate of this tick knows it; its
            // laser points are not obstacles.
            let leader = (e.is_valid() && e.pose.is_finite()).then_some([e.pose.x, e.pose.y]);
            let mask = [Mask {
                center: leader.unwrap_or([0.0, 0.0]),
                radius_m: mask_radius,
            }];
            let masks = if leader.is_some() { &mask[..] } else { &[] };
            let Ok(obstacle) = sense(scan_now, &mount, config.sensing_range_m, masks, &sight)
            else {
                controller.reset();
                out.stop(t, StopReason::LaserBlind, status)?;
                return Ok(Flow::Continue);
            };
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
            let constraints = controller.constraints(obstacle.map(|o| o.position), neighbours);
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
                let hazards = leader.map(|position| Hazard {
                    position,
                    radius_m: leader_radius,
                });
                let hazards = hazards.as_slice();
                out.recover(t, recovery.step(t, hazards, scan_now, &mount), status)?;
                return Ok(Flow::Continue);
            }
            recovery.feasible();
            if !finite(step.velocity) {
                controller.reset();
                out.stop(t, StopReason::NonFinite, status)?;
            } else {
                out.send(t, step.velocity, status)?;
            }
            Ok::<_, RuntimeError>(Flow::Continue)
        })
        .map_err(loop_error)?;
    final_stop(rt, &mut out);
    Ok(exit)
}

/// The synchroniser of the clock-triggered strategies (`path`,
/// `leader_follower`, `virtual_structure`): the newest `sim/clock` tick of a
/// wake, silent after `timeout` in real time.
fn clock_sync(rt: &Runtime, timeout: Duration) -> Result<InputSync<Tick>, RuntimeError> {
    Ok(InputSync::new(rt, &names::CLOCK.name(), Trigger::Newest)?.trigger_deadline(timeout))
}

/// Runs `on_tick` for every tick `sync` hands over, with Ts of the tick
/// ([`tick_dt_s`]), until a signal or shutdown; in real time a silent clock
/// stops the robot at each deadline, and a last stop is sent on the way out.
fn on_clock_ticks(
    rt: &Runtime,
    mut sync: InputSync<Tick>,
    timeout: Duration,
    out: &mut Outputs,
    mut on_tick: impl FnMut(&mut Outputs, &Inputs<'_, Tick>, f64) -> Result<(), RuntimeError>,
) -> Result<LoopExit, ControllerError> {
    let timeout_ns = timeout.as_nanos() as u64;
    let mut last_tick_ns: Option<u64> = None;
    let exit = sync
        .run(rt, |event| {
            match event {
                SyncEvent::Step(inputs) => {
                    let t = inputs.stamp_ns();
                    let dt_s = tick_dt_s(inputs.trigger().period_ns, t, last_tick_ns);
                    last_tick_ns = Some(t);
                    if inputs.trigger_age_ns() > timeout_ns {
                        out.stop(t, StopReason::InputDeadlineMissed, out.status(t))?;
                    } else {
                        on_tick(out, inputs, dt_s)?;
                    }
                }
                SyncEvent::Silent => out.stop_silent(rt)?,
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
    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let mut sync = clock_sync(rt, timeout)?;
    let base = sync.input(rt, &names::BASE.of(robot), InputSpec::at_stamp(timeout))?;
    // Not waited for: a camera frame is not due every tick, and the
    // simulator publishes it before the tick in lockstep.
    let detection = sync.input(
        rt,
        &names::LEADER_DETECTION.of(robot),
        InputSpec::newest(timeout),
    )?;
    let scan = sync.input(rt, &names::SCAN.of(robot), InputSpec::at_stamp(timeout))?;
    let mut out = Outputs::open(rt, placement, Strategy::LeaderFollower)?;
    rt.ready();

    let mount = mount_from_params(params.laser_mount);
    let sight = params.sight();
    let mask_radius = leader_mask_radius(placement, lp.mask_margin_m);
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

    on_clock_ticks(rt, sync, timeout, &mut out, |out, inputs, dt_s| {
        let t = inputs.stamp_ns();
        let mut status = out.status(t);
        let (Some(b), Some(scan_now)) = (inputs.fresh(base), inputs.fresh(scan)) else {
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
        // A new detection of the leader, fresh, with range and bearing:
        // each is used once.
        let seen = inputs
            .sample(detection)
            .filter(|d| d.new && !d.stale)
            .and_then(|d| Some((d.msg.range_m()?, d.msg.bearing_rad()?)));
        // The leader's laser points are not obstacles while it is tracked
        // (where it was last seen, carried by odometry).
        let leader = follower.leader_body(&b.odom);
        let mask = [leader_follower_mask(leader, mask_radius)];
        let masks = if leader.is_some() { &mask[..] } else { &[] };
        let Ok(obstacle) = sense(scan_now, &mount, lp.sensing_range_m, masks, &sight) else {
            out.stop(t, StopReason::LaserBlind, status)?;
            return Ok(());
        };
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
    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let mut sync = clock_sync(rt, timeout)?;
    let pose = sync.input(rt, &names::POSE.of(robot), InputSpec::at_stamp(timeout))?;
    let scan = sync.input(rt, &names::SCAN.of(robot), InputSpec::at_stamp(timeout))?;
    let mut out = Outputs::open(rt, placement, Strategy::Path)?;
    rt.ready();

    let mount = mount_from_params(params.laser_mount);
    let sight = params.sight();
    let omega_max = placement.robot.limits.omega_max_radps;
    tracing::info!(
        "path controller for {robot}: {:.1} m at {} m/s through {} waypoints",
        follower.path().length(),
        pp.cruise_speed_mps,
        pp.waypoints.len()
    );

    on_clock_ticks(rt, sync, timeout, &mut out, |out, inputs, dt_s| {
        let t = inputs.stamp_ns();
        let mut status = out.status(t);
        let (Some(p), Some(scan_now)) = (inputs.fresh(pose), inputs.fresh(scan)) else {
            out.stop(t, StopReason::InputDeadlineMissed, status)?;
            return Ok(());
        };
        let Ok(obstacle) = sense(scan_now, &mount, pp.sensing_range_m, &[], &sight) else {
            out.stop(t, StopReason::LaserBlind, status)?;
            return Ok(());
        };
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
    let mut recovery = Recovery::new(params.recovery, placement.robot.radius_m);
    // The other robots as hazards for the recovery (allocated once).
    let mut hazards: Vec<Hazard> = Vec::with_capacity(vp.slots.len());
    let formation = vp.formation()?;
    let robot = placement.robot.name.as_str();
    let me = formation.index(robot).ok_or_else(|| ParamsError::Invalid {
        key: "virtual_structure.slots",
        reason: format!("{robot}, the robot of this controller, has no slot"),
    })?;
    let slot = formation.slots[me];
    let timeout = Duration::from_secs_f64(params.input_timeout_s);
    let mut sync = clock_sync(rt, timeout)?;
    let pose = sync.input(rt, &names::POSE.of(robot), InputSpec::at_stamp(timeout))?;
    let reference = sync.input(
        rt,
        &names::FLEET_REFERENCE.name(),
        InputSpec::at_stamp(timeout),
    )?;
    // The other robots of the formation, in name order, with whether they are
    // desired links of this one. One without a running controller (no
    // publisher) is not waited for: it is simply stale.
    let others: Vec<(usize, bool)> = (0..formation.robots.len())
        .filter(|&j| j != me)
        .map(|j| (j, formation.linked(me, j)))
        .collect();
    let mut fleet_in = Vec::with_capacity(others.len());
    for &(j, _) in &others {
        fleet_in.push(sync.input(
            rt,
            &names::FLEET_POSE.of(&formation.robots[j]),
            InputSpec::optional(timeout),
        )?);
    }
    let scan = sync.input(rt, &names::SCAN.of(robot), InputSpec::at_stamp(timeout))?;
    // Our pose for the neighbours as soon as it is met (each pose once),
    // before theirs are waited for, so that in lockstep no two controllers
    // wait on each other.
    sync.forward(pose, rt.publish(&names::FLEET_POSE.of(robot))?);
    let mut out = Outputs::open(rt, placement, Strategy::VirtualStructure)?;
    rt.ready();

    let mount = mount_from_params(params.laser_mount);
    let sight = params.sight();
    // Every robot of the formation is taken to be as big as this one (the thesis's
    // robots are all alike, §3.1).
    let mask_radius = placement.robot.radius_m + vp.mask_margin_m;
    let mut neighbours: Vec<Neighbour> = Vec::with_capacity(others.len());
    let mut masks: Vec<Mask> = Vec::with_capacity(others.len());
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

    on_clock_ticks(rt, sync, timeout, &mut out, |out, inputs, ts_s| {
        let t = inputs.stamp_ns();
        let mut status = out.status(t);
        // Neighbours: a fresh pose makes a neighbour; a linked one
        // without a fresh pose is a link that cannot be kept: stop.
        neighbours.clear();
        masks.clear();
        let mut links_fresh = true;
        for (&id, &(_, linked)) in fleet_in.iter().zip(&others) {
            match inputs.fresh(id) {
                Some(n) if n.pose.is_finite() => neighbours.push(Neighbour {
                    position: n.pose.position(),
                    linked,
                }),
                _ => links_fresh &= !linked,
            }
        }
        let (Some(p), Some(r), Some(scan_now), true) = (
            inputs.fresh(pose),
            inputs.fresh(reference),
            inputs.fresh(scan),
            links_fresh,
        ) else {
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
        let Ok(obstacle) = sense(scan_now, &mount, config.sensing_range_m, &masks, &sight) else {
            out.stop(t, StopReason::LaserBlind, status)?;
            return Ok(());
        };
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
            hazards.clear();
            hazards.extend(neighbours.iter().map(|n| Hazard {
                position: p.pose.inverse_transform_point(n.position),
                radius_m: placement.robot.radius_m,
            }));
            out.recover(t, recovery.step(t, &hazards, scan_now, &mount), status)?;
        } else {
            recovery.feasible();
            out.send_finite(t, step.velocity, status)?;
        }
        Ok(())
    })
}
