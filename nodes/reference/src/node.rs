//! The `reference` process: `{r}/leader_track` + `{leader}/base` → `{r}/reference`.
//!
//! Triggered by the track of stamp t_k; v_l is the leader's measured forward speed
//! B·u_w,l from the newest `{leader}/base` not newer than t_k (with the leader's own
//! axle length). A stale leader base is still used — the estimator already flags
//! stale leader input in its estimate — and only logged. One reference goes out per
//! track, stamped t_k: `Reference::none` until the track is p_f long, and while
//! its newest pose is older than `max_leader_pose_age_ms` at t_k.

use interfaces::msg::{Header, Reference};
use std::time::Duration;

use interfaces::runtime::{
    Flow, InputSpec, InputSync, LoopError, LoopExit, Placement, Runtime, RuntimeError, SyncEvent,
    Trigger,
};
use interfaces::topic::names;

use crate::{Params, ParamsError, reference};

#[derive(Debug, thiserror::Error)]
pub enum ReferenceError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error("robot {0:?} has no leader in the manifest: the reference generator follows one")]
    NoLeader(String),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// Runs the reference generator for `placement.robot`, following
/// `placement.leader`, until a signal or shutdown.
pub fn run(
    rt: &Runtime,
    params: &Params,
    placement: &Placement,
) -> Result<LoopExit, ReferenceError> {
    params.validate()?;
    let robot = placement.robot.name.as_str();
    let leader = placement
        .leader
        .as_ref()
        .ok_or_else(|| ReferenceError::NoLeader(robot.to_owned()))?;
    // The leader's base may come over a link that can drop (docs/architecture.md §9): the
    // synchroniser waits for it by stamp in lockstep, once per outage.
    let mut sync = InputSync::new(rt, &names::LEADER_TRACK.of(robot), Trigger::Every)?;
    let leader_base = sync.input(
        rt,
        &names::BASE.of(&leader.name),
        InputSpec::at_stamp(Duration::from_nanos(params.leader_base_timeout_ns())).held(32),
    )?;
    let mut output = rt.publish(&names::REFERENCE.of(robot))?;

    let slot = params.slot();
    let fit = params.fit();
    let max_pose_age_ns = params.max_leader_pose_age_ns();
    let mut old_pose = false;
    let leader_drive = leader.drive;
    let mut valid = false;
    let mut stale = false;
    let mut no_speed_logged = false;

    rt.ready();
    tracing::info!(
        "reference for {robot} behind {}: slot p_f = {} m, q_f = {} m",
        leader.name,
        slot.along_m,
        slot.left_m
    );
    let exit = sync
        .run(rt, |event| {
            let SyncEvent::Step(inputs) = event else {
                return Ok(Flow::Continue);
            };
            let track = inputs.trigger();
            let stamp = inputs.stamp_ns();
            let header = Header::new(stamp);
            let base = inputs.sample(leader_base);
            let v_l = base.map(|b| leader_drive.body_from_wheels(b.msg.wheel_speeds).v_mps);
            let pose_age_ns = track
                .stamps_ns()
                .last()
                .map(|&newest| stamp.saturating_sub(newest));
            let is_old = pose_age_ns.is_some_and(|age| age > max_pose_age_ns);
            if is_old != old_pose {
                old_pose = is_old;
                if is_old {
                    tracing::warn!(
                        "the leader track's newest pose is {} ms old at t = {stamp} ns: no reference until a current one",
                        pose_age_ns.unwrap_or(0) / 1_000_000
                    );
                } else {
                    tracing::info!("the leader track is current again");
                }
            }
            let point = v_l
                .filter(|_| !is_old)
                .and_then(|v| reference(track.poses(), &slot, v, &fit));
            // Transitions only: a steady state logs nothing.
            if let Some(b) = base {
                if b.stale != stale {
                    stale = b.stale;
                    if stale {
                        tracing::warn!(
                            "{}/base is {} ms old at t = {stamp} ns: using its last v_l",
                            leader.name,
                            b.age_ns / 1_000_000
                        );
                    } else {
                        tracing::info!("{}/base is current again", leader.name);
                    }
                }
            } else if !no_speed_logged {
                no_speed_logged = true;
                tracing::info!("no {}/base yet: no reference", leader.name);
            }
            if point.is_some() != valid {
                valid = point.is_some();
                if valid {
                    tracing::info!("reference available (track {} poses)", track.len());
                } else {
                    tracing::info!(
                        "no reference: the leader track ({} poses) is shorter than p_f = {} m, or not finite",
                        track.len(),
                        slot.along_m
                    );
                }
            }
            let message = match point {
                Some(p) => Reference::new(
                    header,
                    p.pose,
                    p.v_mps,
                    p.omega_radps,
                    p.curvature_per_m,
                ),
                None => Reference::none(header),
            };
            output.publish(&message)?;
            Ok(Flow::Continue)
        })
        .map_err(|e| match e {
            LoopError::Runtime(e) | LoopError::Node(e) => ReferenceError::Runtime(e),
        })?;
    Ok(exit)
}
