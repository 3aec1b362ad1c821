//! The `sim` node: publishes every robot's driver topics and the clock, and
//! takes their commands, in lockstep or in real time (docs/architecture.md §3).
//!
//! Lockstep, per step k: publish the sensor data of step k (scan, leader
//! detection, base state, localisation of every robot), the ground truth, then
//! the tick of step k; wait until every controlled robot's command stamped with
//! step k's time has arrived, or the command deadline passes — then the missing
//! robots are stopped for that step and the miss is logged; apply, and go on.
//! The run never hangs on a dead controller, and with every command on time the
//! same seed gives the same bytes. The deadline counts only the time the
//! simulator itself ran ([`AwakeTimer`]): a simulator that was stopped (SIGSTOP)
//! or frozen mid-wait blames no controller, and its recording does not change.
//!
//! Real time: step on the wall clock with the newest command of each robot; a
//! command older than the deadline is stale and the robot stops. The step's
//! stamp stays on the wall clock: steps the simulator did not run in time (it
//! was stopped or starved) are skipped, with the robots standing still, and
//! logged, rather than run late with every stamp behind the other processes'
//! clocks (which then judge every input stale).

use std::time::{Duration, Instant};

use interfaces::msg::{BaseCommand, GroundTruth, LaserScan};
use interfaces::robot_model::BodyVelocity;
use interfaces::runtime::{
    AwakeTimer, Flow, LoopError, LoopExit, LoopSpec, Mode, Publication, Runtime, RuntimeError,
    Subscription, Wake, monotonic_ns,
};
use interfaces::topic::names;

use crate::simulation::Simulation;

#[derive(Debug, thiserror::Error)]
pub enum SimNodeError {
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

struct RobotPorts {
    scan: Option<Publication<LaserScan>>,
    detection: Option<Publication<interfaces::msg::LeaderDetection>>,
    base: Publication<interfaces::msg::BaseState>,
    pose: Publication<interfaces::msg::LocalisationPose>,
    controlled: bool,
}

/// How long the step loop sleeps between looks at the command deadline.
const DEADLINE_CHECK: Duration = Duration::from_millis(5);

/// Runs the simulation until `duration` of stack time (or a signal).
pub fn run(
    rt: &Runtime,
    mut sim: Simulation,
    duration: Option<Duration>,
) -> Result<LoopExit, SimNodeError> {
    let mut robots = Vec::with_capacity(sim.robot_count());
    let mut cmds: Vec<Subscription<BaseCommand>> = Vec::with_capacity(sim.robot_count());
    for i in 0..sim.robot_count() {
        let name = sim.robot_name(i).to_owned();
        let model = sim.model(i);
        let controlled = sim
            .params()
            .controlled
            .as_ref()
            .is_none_or(|list| list.contains(&name));
        robots.push(RobotPorts {
            scan: match model.laser {
                Some(_) => Some(rt.publish(&names::SCAN.of(&name))?),
                None => None,
            },
            detection: match model.camera {
                Some(_) => Some(rt.publish(&names::LEADER_DETECTION.of(&name))?),
                None => None,
            },
            base: rt.publish(&names::BASE.of(&name))?,
            pose: rt.publish(&names::POSE.of(&name))?,
            controlled,
        });
        cmds.push(rt.subscribe(&names::CMD.of(&name))?);
    }
    let progress = rt.subscribe(&names::RECORDER_PROGRESS.name())?;
    let mut truth_port = rt.publish(&names::TRUTH.name())?;
    let mut clock_port = rt.publish(&names::CLOCK.name())?;
    let mut scan = LaserScan::empty();
    let mut truth = GroundTruth::empty();
    let deadline = Duration::from_millis(sim.params().command_deadline_ms);
    let end_ns = duration.map(|d| d.as_nanos() as u64);
    rt.ready();

    let mut publish_step =
        |sim: &mut Simulation, robots: &mut [RobotPorts]| -> Result<(), RuntimeError> {
            for (i, ports) in robots.iter_mut().enumerate() {
                if let Some(port) = ports.scan.as_mut()
                    && sim.scan(i, &mut scan)
                {
                    port.publish(&scan)?;
                }
                if let Some(port) = ports.detection.as_mut()
                    && let Some(detection) = sim.detection(i)
                {
                    port.publish(&detection)?;
                }
                ports.base.publish(&sim.base_state(i))?;
                let pose = sim.localisation(i);
                ports.pose.publish(&pose)?;
            }
            sim.ground_truth(&mut truth);
            truth_port.publish(&truth)?;
            clock_port.publish(&sim.tick())?;
            Ok(())
        };
    let done =
        |sim: &Simulation| end_ns.is_some_and(|end| sim.elapsed_s() * 1e9 >= end as f64 - 0.5);

    let mut spec = LoopSpec::new();
    for cmd in &cmds {
        spec = spec.input(cmd.listener());
    }
    let exit = match rt.mode() {
        Mode::Lockstep => {
            if !wait_for_controllers(rt, &sim, &robots, &cmds) {
                tracing::info!("stopping before the first step");
                return Ok(LoopExit::Signal);
            }
            publish_step(&mut sim, &mut robots)?;
            let mut commands: Vec<Option<BodyVelocity>> = vec![None; robots.len()];
            let mut received = vec![false; robots.len()];
            // The deadline counts the time the simulator ran (AwakeTimer): a
            // simulator that was stopped blames no controller for it.
            let mut waiting = AwakeTimer::start();
            let mut recorded: Option<u64> = None;
            let mut held = RecorderHold::default();
            let exit = rt.run_loop(spec.interval(DEADLINE_CHECK), |wake| {
                let now = sim.time_ns();
                if let Wake::Input(i) = wake {
                    take_command(&cmds[i], now, &mut commands[i], &mut received[i])?;
                }
                let all = |received: &[bool]| {
                    robots.iter().zip(received).all(|(r, got)| !r.controlled || *got)
                };
                if !all(&received) {
                    if waiting.elapsed() < deadline {
                        return Ok(Flow::Continue);
                    }
                    // Before blaming anyone: a command may have arrived whose
                    // wake this loop has not handled yet.
                    for i in 0..cmds.len() {
                        take_command(&cmds[i], now, &mut commands[i], &mut received[i])?;
                    }
                }
                if !waiting.stalled().is_zero() {
                    tracing::info!(
                        "step {} (t = {:.3} s): the simulator did not run for {:.3} s while it waited for the commands; not counted against the deadline",
                        sim.step(),
                        sim.elapsed_s(),
                        waiting.stalled().as_secs_f64()
                    );
                }
                for (i, ports) in robots.iter().enumerate() {
                    if ports.controlled && !received[i] {
                        tracing::warn!(
                            "step {} (t = {:.3} s): no command from {} within {} ms: stopping it for this step",
                            sim.step(),
                            sim.elapsed_s(),
                            sim.robot_name(i),
                            deadline.as_millis()
                        );
                    }
                }
                sim.advance(&commands);
                if done(&sim) {
                    return Ok(Flow::Stop);
                }
                commands.iter_mut().for_each(|c| *c = None);
                received.iter_mut().for_each(|r| *r = false);
                held.add(wait_for_recorder(&sim, &progress, &mut recorded, deadline)?);
                publish_step(&mut sim, &mut robots)?;
                waiting = AwakeTimer::start();
                Ok::<_, RuntimeError>(Flow::Continue)
            });
            if held.steps > 0 {
                tracing::info!(
                    "held {} of {} steps for the recorder, {:.3} s in all",
                    held.steps,
                    sim.step(),
                    held.total.as_secs_f64()
                );
            }
            exit
        }
        Mode::Realtime => {
            sim.set_epoch_ns(monotonic_ns());
            publish_step(&mut sim, &mut robots)?;
            let mut latest: Vec<Option<BaseCommand>> = vec![None; robots.len()];
            let mut commands: Vec<Option<BodyVelocity>> = vec![None; robots.len()];
            let period = Duration::from_nanos(sim.step_ns());
            let deadline_ns = deadline.as_nanos() as u64;
            let mut skipped = Skipped::default();
            let exit = rt.run_loop(spec.interval(period), |wake| match wake {
                Wake::Input(i) => {
                    if let Some(cmd) = cmds[i].latest()? {
                        latest[i] = Some(cmd);
                    }
                    Ok(Flow::Continue)
                }
                Wake::Interval => {
                    let now = monotonic_ns();
                    // The clock stays on the wall clock: steps the simulator
                    // did not run in time (it was stopped, or starved) are
                    // skipped, not replayed late.
                    let behind = sim.steps_behind(now);
                    if behind > 0 {
                        tracing::warn!(
                            "t = {:.3} s: {behind} step(s) ({:.3} s) behind the wall clock (the simulator did not run in time): skipped them, the robots stood still",
                            sim.elapsed_s(),
                            (behind * sim.step_ns()) as f64 * 1e-9
                        );
                        sim.skip(behind);
                        skipped.add(behind);
                    }
                    for (command, latest) in commands.iter_mut().zip(&latest) {
                        *command = latest
                            .filter(|c| now.saturating_sub(c.header.stamp_ns) <= deadline_ns)
                            .map(|c| c.velocity());
                    }
                    sim.advance(&commands);
                    if done(&sim) {
                        return Ok(Flow::Stop);
                    }
                    publish_step(&mut sim, &mut robots)?;
                    Ok(Flow::Continue)
                }
                Wake::DeadlineMissed(_) => Ok(Flow::Continue),
            });
            if skipped.steps > 0 {
                tracing::info!(
                    "skipped {} steps in {} stall(s): the simulator did not run for them",
                    skipped.steps,
                    skipped.stalls
                );
            }
            exit
        }
    };
    let exit = exit.map_err(|e| match e {
        LoopError::Runtime(e) | LoopError::Node(e) => SimNodeError::Runtime(e),
    })?;
    tracing::info!("simulated {:.2} s in {} steps", sim.elapsed_s(), sim.step());
    Ok(exit)
}

/// Real time: the steps skipped because the simulator did not run in time,
/// reported when the run ends.
#[derive(Debug, Default)]
struct Skipped {
    steps: u64,
    stalls: u64,
}

impl Skipped {
    fn add(&mut self, steps: u64) {
        self.steps += steps;
        self.stalls += 1;
    }
}

/// Lockstep: takes robot `i`'s command of the step stamped `now_ns`, if it
/// has arrived (older ones, answers to earlier steps, are dropped).
fn take_command(
    cmds: &Subscription<BaseCommand>,
    now_ns: u64,
    command: &mut Option<BodyVelocity>,
    received: &mut bool,
) -> Result<(), RuntimeError> {
    cmds.for_each(|cmd| {
        if cmd.header.stamp_ns == now_ns {
            *command = Some(cmd.velocity());
            *received = true;
        }
    })?;
    Ok(())
}

/// How often and how long lockstep steps waited for the recorder: what
/// recording cost the stack in wall time, reported when the run ends.
#[derive(Debug, Default)]
struct RecorderHold {
    steps: u64,
    total: Duration,
}

impl RecorderHold {
    fn add(&mut self, waited: Duration) {
        if !waited.is_zero() {
            self.steps += 1;
            self.total += waited;
        }
    }
}

/// Lockstep flow control with the recorder: before publishing step k, wait
/// until it has written step k − window (if a recorder runs at all), so it
/// never has to drop a message however busy the machine is. Bounded by the
/// command deadline: a stuck recorder costs a warning, not a hung run.
/// Returns how long it waited (zero when the recorder was within its window).
fn wait_for_recorder(
    sim: &Simulation,
    progress: &Subscription<interfaces::msg::Tick>,
    recorded: &mut Option<u64>,
    deadline: Duration,
) -> Result<Duration, RuntimeError> {
    let window = sim.params().recorder_window_steps;
    let needed = sim.step().saturating_sub(window);
    let start = Instant::now();
    // The bound counts the time the simulator ran, as the command deadline.
    let mut awake = AwakeTimer::start();
    let mut waited = false;
    loop {
        progress.for_each(|tick| {
            *recorded = Some(recorded.map_or(tick.step, |r| r.max(tick.step)));
        })?;
        if progress.port_counts().0 == 0
            || sim.step() <= window
            || recorded.is_some_and(|r| r >= needed)
        {
            return Ok(if waited {
                start.elapsed()
            } else {
                Duration::ZERO
            });
        }
        waited = true;
        if awake.elapsed() >= deadline {
            tracing::warn!(
                "step {}: the recorder is more than {window} steps behind (at {:?}); going on",
                sim.step(),
                recorded
            );
            return Ok(start.elapsed());
        }
        progress.wait_for_wakeup(DEADLINE_CHECK)?;
    }
}

/// Lockstep start: wait (up to `start_timeout_s`) until every controlled
/// robot's command topic has a publisher, so that step 0 is not a miss. The
/// launcher starts controllers after the simulator is ready, and a controller
/// opens its inputs before its command output, so its inputs are connected
/// too when its publisher appears. False if SIGINT or SIGTERM came first: the
/// stack is being stopped before it started.
fn wait_for_controllers(
    rt: &Runtime,
    sim: &Simulation,
    robots: &[RobotPorts],
    cmds: &[Subscription<BaseCommand>],
) -> bool {
    let timeout = Duration::from_secs_f64(sim.params().start_timeout_s);
    let start = Instant::now();
    loop {
        if rt.stop_pending() {
            return false;
        }
        let missing: Vec<&str> = robots
            .iter()
            .enumerate()
            .filter(|(i, r)| r.controlled && cmds[*i].port_counts().0 == 0)
            .map(|(i, _)| sim.robot_name(i))
            .collect();
        if missing.is_empty() {
            return true;
        }
        if start.elapsed() >= timeout {
            tracing::warn!(
                "no controller for {} after {:.1} s: starting anyway (they will be stopped)",
                missing.join(", "),
                timeout.as_secs_f64()
            );
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
