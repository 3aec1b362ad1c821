//! From a manifest to a simulation: the world file, each robot's URDF, start
//! pose and leader, the seed. Shared by the `sim` node and by `echelon check`,
//! so a bad URDF, world or start pose is refused before anything starts.

use anyhow::{Context, Result};
use interfaces::geometry::Pose2;
use sim::simulation::{RobotSetup, Simulation};

use crate::manifest::Manifest;

/// The simulation a manifest describes. Robots are in name order (the
/// manifest's `[robots]` table is ordered), which is also their order in
/// `sim/truth`.
pub fn simulation(manifest: &Manifest, params: sim::params::SimParams) -> Result<Simulation> {
    let world = match &manifest.world {
        Some(path) => sim::world::load_world(path)?,
        None => sim::world::World {
            name: "empty".to_owned(),
            bounds: None,
            obstacles: Vec::new(),
        },
    };
    let mut robots = Vec::with_capacity(manifest.robots.len());
    for (name, robot) in &manifest.robots {
        let urdf = robot
            .urdf
            .as_ref()
            .with_context(|| format!("robot {name}: the simulator needs its `urdf`"))?;
        let model = sim::robot::load_robot(urdf)?;
        robots.push(RobotSetup {
            name: name.clone(),
            model,
            start: Pose2::new(robot.start.x_m, robot.start.y_m, robot.start.theta_rad()),
            leader: robot.leader.clone(),
        });
    }
    Simulation::new(&world, robots, params, manifest.seed).map_err(Into::into)
}

/// Where a process sits in the stack: its robot (from `robot = …` in the
/// manifest), that robot's leader, their kinematics and limits from their
/// URDFs, and the seed.
pub fn placement(
    manifest: &Manifest,
    robot: Option<&str>,
) -> Result<interfaces::runtime::Placement> {
    let name = robot.context("this node runs for a robot: give the process `robot = \"…\"`")?;
    let info = |name: &str| -> Result<interfaces::runtime::RobotInfo> {
        let robot = manifest
            .robots
            .get(name)
            .with_context(|| format!("robot {name:?} is not in [robots]"))?;
        let urdf = robot
            .urdf
            .as_ref()
            .with_context(|| format!("robot {name}: its `urdf` gives its kinematics and limits"))?;
        let model = sim::robot::load_robot(urdf)?;
        Ok(interfaces::runtime::RobotInfo {
            name: name.to_owned(),
            drive: model.drive,
            limits: model.limits,
            radius_m: model.footprint.circumscribed_radius_m(),
        })
    };
    let robot = info(name)?;
    let leader = match manifest.robots.get(name).and_then(|r| r.leader.as_deref()) {
        Some(leader) => Some(info(leader)?),
        None => None,
    };
    Ok(interfaces::runtime::Placement {
        robot,
        leader,
        seed: manifest.seed,
    })
}

/// The laser of `robot`, from its URDF.
fn laser(manifest: Option<&Manifest>, robot: Option<&str>) -> Result<Option<sim::spec::LaserSpec>> {
    let (Some(manifest), Some(robot)) = (manifest, robot) else {
        return Ok(None);
    };
    let Some(urdf) = manifest.robots.get(robot).and_then(|r| r.urdf.as_ref()) else {
        return Ok(None);
    };
    Ok(sim::robot::load_robot(urdf)?.laser)
}

/// The laser's mount on `robot`, from its URDF.
pub fn laser_mount(manifest: Option<&Manifest>, robot: Option<&str>) -> Result<Option<Pose2>> {
    Ok(laser(manifest, robot)?.map(|l| l.mount))
}

/// The first and last beam angle of the laser on `robot` (laser frame, rad),
/// from its URDF: the window the hokuyo driver requests.
pub fn laser_limits(
    manifest: Option<&Manifest>,
    robot: Option<&str>,
) -> Result<Option<(f64, f64)>> {
    Ok(laser(manifest, robot)?.map(|l| (l.angle_min_rad, l.angle_max_rad)))
}

/// The leader-detection camera on `robot`, from its URDF: its mount, range gate
/// and field of view, for the zed adapter.
pub fn camera(
    manifest: Option<&Manifest>,
    robot: Option<&str>,
) -> Result<Option<zed::params::CameraView>> {
    let (Some(manifest), Some(robot)) = (manifest, robot) else {
        return Ok(None);
    };
    let Some(urdf) = manifest.robots.get(robot).and_then(|r| r.urdf.as_ref()) else {
        return Ok(None);
    };
    Ok(sim::robot::load_robot(urdf)?
        .camera
        .map(|c| zed::params::CameraView {
            mount: c.mount,
            range_min_m: c.range_min_m,
            range_max_m: c.range_max_m,
            hfov_rad: c.hfov_rad,
        }))
}

/// The camera's mount on `robot`, from its URDF.
pub fn camera_mount(manifest: Option<&Manifest>, robot: Option<&str>) -> Result<Option<Pose2>> {
    Ok(camera(manifest, robot)?.map(|c| c.mount))
}

/// What the recorder stores besides messages: the resolved manifest, the
/// seed, the software version, each robot's sensor frames (from its URDF) and
/// the world's obstacles. Robots in manifest (name) order, as in `sim/truth`.
pub fn recording_setup(manifest: &Manifest) -> Result<recorder::RecordingSetup> {
    let mut robots = Vec::with_capacity(manifest.robots.len());
    for (name, robot) in &manifest.robots {
        let mut frames = recorder::RobotFrames::new(name.clone());
        if let Some(urdf) = &robot.urdf {
            let model = sim::robot::load_robot(urdf)?;
            frames.laser_mount = model.laser.map(|l| l.mount);
            frames.camera_mount = model.camera.map(|c| c.mount);
            frames.body_radius_m = Some(model.footprint.circumscribed_radius_m());
        }
        robots.push(frames);
    }
    let world_obstacles = match &manifest.world {
        Some(path) => sim::world::load_world(path)?.obstacles,
        None => Vec::new(),
    };
    Ok(recorder::RecordingSetup {
        manifest_toml: manifest.to_toml_string(),
        seed: manifest.seed,
        software_version: format!("echelon {}", env!("CARGO_PKG_VERSION")),
        robots,
        world_obstacles,
    })
}

/// The `[virtual_structure]` table of a controller process, if it runs that
/// strategy.
pub fn virtual_structure_params(
    process: &crate::manifest::Process,
) -> Option<controller::VirtualStructureParams> {
    if process.kind != "controller" {
        return None;
    }
    let params: controller::ControllerParams =
        toml::Value::Table(process.params.clone()).try_into().ok()?;
    (params.strategy == controller::StrategyKind::VirtualStructure)
        .then_some(params.virtual_structure)
        .flatten()
}

/// Chapter 3's stack-wide conditions for a `virtual_structure` controller: its
/// robot has a slot, every slot is a robot of the stack, a `virtual_leader`
/// publishes the reference, and every virtual-structure controller of the stack
/// holds the same formation and constraints (they are one structure).
pub fn check_virtual_structure(
    manifest: &Manifest,
    process: &crate::manifest::Process,
) -> Result<()> {
    let Some(mine) = virtual_structure_params(process) else {
        return Ok(());
    };
    let robot = process.robot.as_deref().unwrap_or_default();
    anyhow::ensure!(
        mine.slots.contains_key(robot),
        "virtual_structure.slots has no slot for {robot}, the robot of this controller"
    );
    if let Some(name) = mine
        .slots
        .keys()
        .find(|n| !manifest.robots.contains_key(*n))
    {
        anyhow::bail!("virtual_structure.slots: {name} is not in [robots]");
    }
    anyhow::ensure!(
        manifest
            .processes
            .iter()
            .any(|p| p.kind == "virtual_leader"),
        "a virtual_structure controller needs a `virtual_leader` process (fleet/reference)"
    );
    for other in &manifest.processes {
        if let Some(theirs) = virtual_structure_params(other) {
            // Everything but the ablation switch and the mask must agree.
            let comparable =
                |p: &controller::VirtualStructureParams| controller::VirtualStructureParams {
                    transition_bands: true,
                    mask_margin_m: 0.0,
                    ..p.clone()
                };
            anyhow::ensure!(
                comparable(&mine) == comparable(&theirs),
                "the [virtual_structure] tables of {} and {} differ: the formation is one structure",
                process.name,
                other.name
            );
        }
    }
    Ok(())
}
