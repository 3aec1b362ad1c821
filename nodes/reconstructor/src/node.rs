//! The `reconstructor` process: `{r}/leader_estimate` + `{r}/base` → `{r}/leader_track`.
//!
//! Triggered by the estimate, through the runtime's [`InputSync`]: the base
//! is a stream input that also wakes the loop (so a lagging estimator cannot
//! make its queue overflow and lose motion), met by stamp (in lockstep waited
//! for); the estimate of stamp t_k feeds every base sample up to t_k into
//! [`Odometry`], takes the follower's motion up to t_k, steps the window, and
//! the track goes out stamped t_k.
//!
//! Stalls: base samples lost while this process (or the base's publisher) did
//! not run are bridged by the base's odometry, so the track survives them
//! (see [`Odometry`]). While the base is silent at an estimate's stamp, the
//! follower's motion up to it is not known yet: the window is kept as it is,
//! that estimate is dropped, and an empty track goes out (no track is usable
//! now, so the reference says so and the controller stops); once the base
//! delivers again, the kept window is re-expressed across the gap.

use interfaces::msg::{Header, LeaderTrack};
use std::time::Duration;

use interfaces::runtime::{
    Flow, InputSpec, InputSync, LoopError, LoopExit, Placement, Runtime, RuntimeError, SyncEvent,
    Trigger,
};
use interfaces::topic::names;

use crate::{Motion, Odometry, Params, ParamsError, TrackWindow, WindowError};

#[derive(Debug, thiserror::Error)]
pub enum ReconstructorError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Window(#[from] WindowError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// What the last estimate knew of the follower's motion, to log transitions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum BaseKnown {
    Yes,
    /// The base was silent.
    Late,
    /// The track was cleared over a gap that could not be bridged.
    Unknown,
}

/// Base samples held ahead of the estimate: the base topic's largest queue,
/// about 2 s of a 30 Hz base.
const BASE_HELD: usize = 64;

/// Runs the reconstructor for `placement.robot` until a signal or shutdown.
pub fn run(
    rt: &Runtime,
    params: &Params,
    placement: &Placement,
) -> Result<LoopExit, ReconstructorError> {
    params.validate()?;
    let robot = placement.robot.name.as_str();
    // The base wakes the loop too, so a lagging estimator cannot make its
    // queue overflow and lose motion; in lockstep the base of t_k is waited
    // for by stamp.
    let mut sync = InputSync::new(rt, &names::LEADER_ESTIMATE.of(robot), Trigger::Every)?;
    let base = sync.input(
        rt,
        &names::BASE.of(robot),
        InputSpec::at_stamp(Duration::from_nanos(params.max_odometry_gap_ns()))
            .stream()
            .woken()
            .held(BASE_HELD),
    )?;
    let mut output = rt.publish(&names::LEADER_TRACK.of(robot))?;

    // Everything the loop touches is allocated here.
    let mut window = TrackWindow::new(params.window_poses, params.min_spacing_m)?;
    let mut odometry = Odometry::new(placement.robot.drive, params.max_odometry_gap_ns());
    let mut message = Box::new(LeaderTrack::empty());
    let mut last_stamp: Option<u64> = None;
    let mut base_state = BaseKnown::Yes;
    let mut skipped_stamps: u64 = 0;

    rt.ready();
    tracing::info!(
        "reconstructing {}'s leader track: k_w = {}, min spacing {} m",
        robot,
        params.window_poses,
        params.min_spacing_m
    );
    let exit = sync
        .run(rt, |event| {
            let SyncEvent::Step(inputs) = event else {
                return Ok(Flow::Continue);
            };
            for b in inputs.arrived(base) {
                odometry.push(b);
            }
            let estimate = inputs.trigger();
            let stamp = inputs.stamp_ns();
            if last_stamp.is_some_and(|last| stamp <= last) {
                skipped_stamps += 1;
                if skipped_stamps == 1 {
                    tracing::warn!(
                        "leader estimate stamped {stamp} ns is not newer than the last ({} ns): skipped",
                        last_stamp.unwrap_or(0)
                    );
                }
                return Ok(Flow::Continue);
            }
            last_stamp = Some(stamp);
            let bridged = odometry.bridged();
            let motion = odometry.take_until(stamp);
            // Logged on transitions only (a silent base would otherwise warn
            // every tick); the start, with nothing to clear, is no transition.
            match (motion, base_state) {
                (Motion::Late, BaseKnown::Yes) => {
                    tracing::warn!(
                        "{robot}/base is silent at t = {stamp} ns (nothing for {} ms): no track until it delivers; the leader track is kept",
                        params.max_odometry_gap_ms
                    );
                }
                (Motion::Known(_), BaseKnown::Late | BaseKnown::Unknown) => {
                    tracing::info!("{robot}/base is back: the leader track is re-expressed again");
                }
                _ => {}
            }
            if odometry.bridged() > bridged {
                tracing::info!(
                    "{robot}/base: a gap of more than {} ms bridged with its odometry: the leader track is kept",
                    params.max_odometry_gap_ms
                );
            }
            base_state = match motion {
                Motion::Known(_) => BaseKnown::Yes,
                Motion::Late => BaseKnown::Late,
                Motion::Unknown => base_state,
            };
            if motion == Motion::Late {
                message.clear();
                message.header = Header::new(stamp);
                output.publish(&message)?;
                return Ok(Flow::Continue);
            }
            let pose = estimate.is_valid().then_some(&estimate.pose);
            let outcome = window.step(stamp, motion.known().as_ref(), pose);
            if motion == Motion::Unknown && outcome.cleared {
                base_state = BaseKnown::Unknown;
                tracing::warn!(
                    "{robot}/base: the follower's motion up to t = {stamp} ns is unknown (a gap its odometry does not bridge): leader track cleared"
                );
            }
            window.fill_message(stamp, &mut message);
            output.publish(&message)?;
            Ok(Flow::Continue)
        })
        .map_err(|e| match e {
            LoopError::Runtime(e) | LoopError::Node(e) => ReconstructorError::Runtime(e),
        })?;
    Ok(exit)
}
