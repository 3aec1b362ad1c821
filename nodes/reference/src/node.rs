//! The `reference` process: `{r}/leader_track` + `{leader}/base` → `{r}/reference`.
//!
//! Triggered by the track of stamp t_k; v_l is the leader's measured forward speed
//! B·u_w,l from the newest `{leader}/base` not newer than t_k (with the leader's own
//! axle length). A stale leader base is still used — the estimator already flags
//! stale leader input in its estimate — and only logged. One reference goes out per
//! track, stamped t_k: `Reference::none` until the track is p_f long, and while
//! its newest pose is older than `max_leader_pose_age_ms` at t_k.

use interfaces::msg::{Header, Reference};
use interfaces::runtime::{
    Flow, LoopError, LoopExit, LoopSpec, Placement, Runtime, RuntimeError, Wake,
};
use interfaces::topic::names;

use crate::{LeaderSpeed, Params, ParamsError, reference};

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
    let tracks = rt.subscribe(&names::LEADER_TRACK.of(robot))?;
    let leader_base = rt.subscribe(&names::BASE.of(&leader.name))?;
    let mut output = rt.publish(&names::REFERENCE.of(robot))?;

    let slot = params.slot();
    let fit = params.fit();
    let timeout_ns = params.leader_base_timeout_ns();
    let max_pose_age_ns = params.max_leader_pose_age_ns();
    let mut old_pose = false;
    let leader_drive = leader.drive;
    let mut speed = LeaderSpeed::default();
    let mut valid = false;
    let mut stale = false;
    let mut no_speed_logged = false;

    let lockstep = rt.mode() == interfaces::runtime::Mode::Lockstep;
    // The leader's base may come over a link that can drop (docs/architecture.md §9).
    let mut leader_wait = interfaces::runtime::StampWait::new();
    rt.ready();
    tracing::info!(
        "reference for {robot} behind {}: slot p_f = {} m, q_f = {} m",
        leader.name,
        slot.along_m,
        slot.left_m
    );
    let spec = LoopSpec::new().input(tracks.listener());
    let exit = rt
        .run_loop(spec, |wake| {
            if wake != Wake::Input(0) {
                return Ok(Flow::Continue);
            }
            leader_base.for_each(|b| {
                let v = leader_drive.body_from_wheels(b.wheel_speeds).v_mps;
                speed.push(b.header.stamp_ns, v);
            })?;
            let mut failure = None;
            tracks.for_each(|track| {
                let stamp = track.header.stamp_ns;
                if lockstep && speed.newest_stamp().is_none_or(|s| s < stamp) {
                    // In lockstep the leader's base of this tick exists (the
                    // simulator sent it before the tick): wait for it by
                    // stamp, so the output does not depend on scheduling.
                    let arrived = leader_wait.drain_until_stamp(&leader_base, stamp, |b| {
                        let v = leader_drive.body_from_wheels(b.wheel_speeds).v_mps;
                        speed.push(b.header.stamp_ns, v);
                    });
                    if let Err(e) = arrived {
                        failure = Some(e);
                    }
                }
                let header = Header::new(stamp);
                let v_l = speed.at(stamp);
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
                    .and_then(|(_, v)| reference(track.poses(), &slot, v, &fit));
                // Transitions only: a steady state logs nothing.
                if let Some((at, _)) = v_l {
                    let is_stale = stamp.saturating_sub(at) > timeout_ns;
                    if is_stale != stale {
                        stale = is_stale;
                        if stale {
                            tracing::warn!(
                                "{}/base is {} ms old at t = {stamp} ns: using its last v_l",
                                leader.name,
                                stamp.saturating_sub(at) / 1_000_000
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
                if let Err(e) = output.publish(&message) {
                    failure = Some(e);
                }
            })?;
            match failure {
                Some(e) => Err(e),
                None => Ok(Flow::Continue),
            }
        })
        .map_err(|e| match e {
            LoopError::Runtime(e) | LoopError::Node(e) => ReferenceError::Runtime(e),
        })?;
    Ok(exit)
}
