//! The controllers' safety radii against the robots' bodies (issue 20): a safety
//! distance smaller than the bodies it keeps apart lets them touch while the
//! controller still thinks them safe, so `echelon check` (and `launch`) refuse it.
//!
//! Every distance the controllers keep is measured from a robot's base origin: to
//! the nearest laser point, which lies on an obstacle's surface (d_o, ρ_o), or to
//! another robot's base origin (d_n; the flexible strategy's leader estimate, the
//! virtual structure's neighbours' poses), or, for chapter 4's ρ, from the camera to
//! the leader's base origin. A body reaches at most its footprint's circumscribed
//! radius from its base origin in any heading
//! ([`sim::spec::Footprint::circumscribed_radius_m`], the `base_link` collision box
//! of the robot's URDF). So the least safe value is:
//!
//! - robot–obstacle (`r_o_m`, `rho_safe_m`): the robot's own radius;
//! - robot–robot (`r_n_m`): the sum of the two robots' radii, the larger one's
//!   neighbour taken when there are several (the virtual structure's slots);
//! - chapter 4's `rho_min_m`: the sum of the follower's and its leader's radii,
//!   plus the camera's offset from the follower's base origin.
//!
//! A robot without a URDF has no known body and is not checked against.

use std::path::Path;

use controller::{ControllerParams, StrategyKind};

use crate::manifest::{Manifest, Process};

/// A safety radius below what the bodies need, or a body that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RadiusError {
    #[error(
        "{robot}'s controller {table}.{key} = {given} m is below {minimum:.3} m, {source_of_minimum}: the bodies can touch while the controller counts them apart"
    )]
    BelowBody {
        robot: String,
        table: &'static str,
        key: &'static str,
        given: f64,
        minimum: f64,
        /// Where the minimum comes from, in words and numbers.
        source_of_minimum: String,
    },
    #[error("the body of robot {robot}: {error}")]
    Urdf {
        robot: String,
        #[source]
        error: Box<sim::robot::RobotError>,
    },
}

impl RadiusError {
    /// The manifest key at fault: the value itself if it is written, else (found by
    /// [`Manifest::error_at`]) the nearest table that is.
    pub fn key(&self, process: &Process) -> Vec<String> {
        match self {
            RadiusError::BelowBody { table, key, .. } => {
                ["process", &process.name, "params", table, key]
                    .iter()
                    .map(|s| (*s).to_owned())
                    .collect()
            }
            RadiusError::Urdf { robot, .. } => ["robots", robot, "urdf"]
                .iter()
                .map(|s| (*s).to_owned())
                .collect(),
        }
    }
}

/// A robot's body as the check needs it.
struct Body {
    radius_m: f64,
    /// The URDF's file name and its footprint box, for the message.
    described: String,
    /// The camera's offset from the base origin (m), if it has one.
    camera_offset_m: Option<f64>,
}

fn body(manifest: &Manifest, robot: &str) -> Result<Option<Body>, RadiusError> {
    let Some(urdf) = manifest.robots.get(robot).and_then(|r| r.urdf.as_ref()) else {
        return Ok(None);
    };
    let model = sim::robot::load_robot(urdf).map_err(|error| RadiusError::Urdf {
        robot: robot.to_owned(),
        error: Box::new(error),
    })?;
    let fp = model.footprint;
    let file = urdf.file_name().map_or(urdf.as_path(), Path::new);
    Ok(Some(Body {
        radius_m: fp.circumscribed_radius_m(),
        described: format!(
            "{}'s footprint ({} x {} m",
            file.display(),
            fp.length_m,
            fp.width_m
        ),
        camera_offset_m: model.camera.map(|c| c.mount.x.hypot(c.mount.y)),
    }))
}

/// What one safety radius keeps the robot from.
enum Against<'m> {
    Obstacles,
    /// Robots (base origin to base origin); the nearest-reaching one counts.
    Robots(Vec<&'m str>),
    /// The leader, as chapter 4's camera measures it.
    LeaderByCamera(&'m str),
}

/// Refuses a controller process whose safety radii are below its robot's body (and
/// its neighbours'). Parameters that do not parse are left to the params check.
pub fn check_controller(manifest: &Manifest, process: &Process) -> Result<(), RadiusError> {
    radii_of(manifest, process, false)
}

/// The one radius that is only warned about: the virtual structure's `r_n_m`. Chapter
/// 3's scenario needs its 1 m start spacing in every neighbour's free zone, and at
/// r_n = 0.81 m (with δ_n = 0.3 m, or with δ_n = 0.15 m and µ_n = 0.1 m) its robots no
/// longer settle on their slots (tests/virtual_structure.rs), so the shipped 0.65 m is
/// kept and said.
pub fn warnings(manifest: &Manifest) -> Vec<crate::manifest::ManifestError> {
    manifest
        .processes
        .iter()
        .filter(|p| p.kind == "controller")
        .filter_map(|p| {
            radii_of(manifest, p, true).err().map(|e| {
                let key = e.key(p);
                let key: Vec<&str> = key.iter().map(String::as_str).collect();
                manifest.error_at(&key, crate::manifest::ErrorKind::Stack, e.to_string())
            })
        })
        .collect()
}

/// The radii of `process` that are refused, or (`warn_only`) the one only warned about.
fn radii_of(manifest: &Manifest, process: &Process, warn_only: bool) -> Result<(), RadiusError> {
    let Ok(params) = toml::Value::Table(process.params.clone()).try_into::<ControllerParams>()
    else {
        return Ok(());
    };
    let Some(robot) = process.robot.as_deref() else {
        return Ok(());
    };
    let leader = manifest.robots.get(robot).and_then(|r| r.leader.as_deref());
    let radii: Vec<(&'static str, &'static str, f64, Against)> = match params.strategy {
        _ if warn_only && params.strategy != StrategyKind::VirtualStructure => Vec::new(),
        StrategyKind::Flexible => {
            let p = params.flexible.unwrap_or_default();
            let mut radii = vec![("flexible", "r_o_m", p.r_o_m, Against::Obstacles)];
            if let Some(leader) = leader {
                radii.push(("flexible", "r_n_m", p.r_n_m, Against::Robots(vec![leader])));
            }
            radii
        }
        StrategyKind::Path => {
            let p = params.path.unwrap_or_default();
            vec![("path", "rho_safe_m", p.rho_safe_m, Against::Obstacles)]
        }
        StrategyKind::LeaderFollower => {
            let p = params.leader_follower.unwrap_or_default();
            let mut radii = vec![(
                "leader_follower",
                "rho_safe_m",
                p.rho_safe_m,
                Against::Obstacles,
            )];
            if let Some(leader) = leader {
                radii.push((
                    "leader_follower",
                    "rho_min_m",
                    p.rho_min_m,
                    Against::LeaderByCamera(leader),
                ));
            }
            radii
        }
        StrategyKind::VirtualStructure => {
            let p = params.virtual_structure.unwrap_or_default();
            let others: Vec<&str> = manifest
                .robots
                .keys()
                .map(String::as_str)
                .filter(|name| *name != robot && p.slots.contains_key(*name))
                .collect();
            if warn_only {
                vec![(
                    "virtual_structure",
                    "r_n_m",
                    p.r_n_m,
                    Against::Robots(others),
                )]
            } else {
                vec![("virtual_structure", "r_o_m", p.r_o_m, Against::Obstacles)]
            }
        }
    };
    let Some(own) = body(manifest, robot)? else {
        return Ok(());
    };
    for (table, key, given, against) in radii {
        let Some((minimum, source_of_minimum)) = minimum(manifest, robot, &own, &against)? else {
            continue;
        };
        if given < minimum {
            return Err(RadiusError::BelowBody {
                robot: robot.to_owned(),
                table,
                key,
                given,
                minimum,
                source_of_minimum,
            });
        }
    }
    Ok(())
}

/// The least safe value of a radius against `against`, and where it comes from;
/// `None` if no body it is against is known.
fn minimum(
    manifest: &Manifest,
    robot: &str,
    own: &Body,
    against: &Against<'_>,
) -> Result<Option<(f64, String)>, RadiusError> {
    let own_words = format!(
        "{} about its base origin: {:.3} m)",
        own.described, own.radius_m
    );
    let (others, camera) = match against {
        Against::Obstacles => {
            return Ok(Some((
                own.radius_m,
                format!(
                    "the circumscribed radius of {robot}'s body, {own_words}, since obstacle distances are measured from the base origin to the obstacle's surface"
                ),
            )));
        }
        Against::Robots(others) => (others.as_slice(), false),
        Against::LeaderByCamera(leader) => (std::slice::from_ref(leader), true),
    };
    let mut widest: Option<(&str, Body)> = None;
    for other in others {
        if let Some(b) = body(manifest, other)?
            && widest.as_ref().is_none_or(|(_, w)| b.radius_m > w.radius_m)
        {
            widest = Some((other, b));
        }
    }
    let Some((other, theirs)) = widest else {
        return Ok(None);
    };
    let bodies = if theirs.described == own.described {
        format!(
            "the sum of the circumscribed radii of {robot}'s and {other}'s bodies, {} about the base origin: {:.3} m each)",
            own.described, own.radius_m
        )
    } else {
        format!(
            "the sum of the circumscribed radii of {robot}'s body, {own_words}, and {other}'s, {} about its base origin: {:.3} m)",
            theirs.described, theirs.radius_m
        )
    };
    let mut minimum = own.radius_m + theirs.radius_m;
    let mut words = format!("{bodies}, since robot distances are measured between base origins");
    if camera && let Some(offset) = own.camera_offset_m {
        minimum += offset;
        words = format!(
            "{bodies}, plus the camera's {offset:.3} m from {robot}'s base origin, since ρ is measured from the camera to the leader's base origin"
        );
    }
    Ok(Some((minimum, words)))
}
