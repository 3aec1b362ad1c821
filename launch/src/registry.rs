//! The node kinds this `echelon` binary can run, by the name a manifest gives in
//! `kind = "…"`. Every process of a stack is this one binary started as
//! `echelon node KIND`, so all of them are built against the same iceoryx2 and
//! the same message layouts, by construction.
//!
//! Each kind also says what `echelon check` needs to know of it before
//! anything runs: what its process needs of the rest of the stack
//! (`check_stack`), and the topics it opens and how it needs each input
//! (`ports`), from which the stack's topic graph is checked
//! (`crate::manifest::stack`).

use anyhow::Context;
use interfaces::msg::GroundTruth;
use interfaces::runtime::{LoopExit, Runtime};
use interfaces::topic::{TopicName, names};
use serde::de::DeserializeOwned;

use crate::manifest::stack::{self, BridgeEnds, Need, Ports};
use crate::manifest::{
    ErrorKind, KindSpec, Manifest, ManifestError, Mode, ParamsDeserializer, Process,
};

/// A node's parameters: deserialized with unknown keys rejected, then checked
/// for values that cannot run.
pub trait NodeParams: DeserializeOwned {
    fn validate(&self) -> Result<(), String>;
}

impl NodeParams for crate::bench::probe::ProbeParams {
    fn validate(&self) -> Result<(), String> {
        crate::bench::probe::ProbeParams::validate(self)
    }
}

impl NodeParams for demo::TickerParams {
    fn validate(&self) -> Result<(), String> {
        demo::TickerParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for sim::params::SimParams {
    fn validate(&self) -> Result<(), String> {
        sim::params::SimParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for reconstructor::Params {
    fn validate(&self) -> Result<(), String> {
        reconstructor::Params::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for reference::Params {
    fn validate(&self) -> Result<(), String> {
        reference::Params::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for controller::ControllerParams {
    fn validate(&self) -> Result<(), String> {
        controller::ControllerParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for recorder::RecorderParams {
    fn validate(&self) -> Result<(), String> {
        recorder::RecorderParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for estimator::Params {
    fn validate(&self) -> Result<(), String> {
        estimator::Params::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for hokuyo::params::HokuyoParams {
    fn validate(&self) -> Result<(), String> {
        hokuyo::params::HokuyoParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for pioneer::params::PioneerParams {
    fn validate(&self) -> Result<(), String> {
        pioneer::params::PioneerParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for clock::ClockParams {
    fn validate(&self) -> Result<(), String> {
        clock::ClockParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for bridge::BridgeParams {
    fn validate(&self) -> Result<(), String> {
        bridge::BridgeParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for virtual_leader::Params {
    fn validate(&self) -> Result<(), String> {
        virtual_leader::Params::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for demo::RelayParams {
    fn validate(&self) -> Result<(), String> {
        demo::RelayParams::validate(self).map_err(|e| e.to_string())
    }
}

impl NodeParams for zed::params::ZedParams {
    fn validate(&self) -> Result<(), String> {
        zed::params::ZedParams::validate(self).map_err(|e| e.to_string())
    }
}

/// One kind of node: how to check its parameters and how to run it.
pub struct NodeKind {
    pub name: &'static str,
    pub summary: &'static str,
    /// Deserializes and validates the `params` table without running anything
    /// (errors keep the span of the offending key, for the manifest's message).
    pub check_params: fn(ParamsDeserializer<'_>) -> Result<(), toml::de::Error>,
    pub run: fn(&Runtime, &NodeContext) -> anyhow::Result<LoopExit>,
    /// Checks what this process needs of the whole stack (files it reads,
    /// robots it names), for `echelon check` and before `launch` starts
    /// anything. `None`: nothing beyond its parameters.
    pub check_stack: Option<StackCheck>,
    /// The topics a process of this kind opens for its params and robot, and
    /// how it needs each input: the declaration the stack's topic graph is
    /// checked on (`crate::manifest::stack`), kept here, with the kind, and
    /// held to what the processes really open by a test that compares it with
    /// the live graph of running stacks (`tests/check.rs`).
    pub ports: fn(&Manifest, &Process) -> Result<Ports, StackIssue>,
}

/// A kind's check of what its process needs of the rest of the stack.
pub type StackCheck = fn(&Manifest, &Process) -> Result<(), StackIssue>;

/// A process's need of the rest of the stack that is not met, and the manifest
/// key to blame (`None`: the process's own table).
#[derive(Debug)]
pub struct StackIssue {
    pub key: Option<Vec<String>>,
    pub error: anyhow::Error,
}

impl From<anyhow::Error> for StackIssue {
    fn from(error: anyhow::Error) -> Self {
        StackIssue { key: None, error }
    }
}

/// A [`StackIssue`] at the manifest key `key`.
fn at(key: &[&str], error: impl Into<anyhow::Error>) -> StackIssue {
    StackIssue {
        key: Some(key.iter().map(|s| (*s).to_owned()).collect()),
        error: error.into(),
    }
}

impl StackIssue {
    fn into_error(self, manifest: &Manifest, process: &Process) -> ManifestError {
        let key: Vec<String> = self
            .key
            .unwrap_or_else(|| vec!["process".to_owned(), process.name.clone()]);
        let key: Vec<&str> = key.iter().map(String::as_str).collect();
        let message = crate::manifest::chain_text(&self.error);
        let message = if key.get(1).is_some_and(|name| *name == process.name) {
            message
        } else {
            format!("process {}: {message}", process.name)
        };
        manifest.error_at(&key, ErrorKind::Stack, message)
    }
}

/// What a node is started with, besides its runtime.
#[derive(Debug, Clone, Default)]
pub struct NodeContext {
    /// The process's `params` table.
    pub params: toml::Table,
    /// The robot namespace of the process, if it has one.
    pub robot: Option<String>,
    /// The whole (resolved) stack, for nodes that need more than their own
    /// parameters: the simulator (robots, world, seed, duration), the recorder.
    pub manifest: Option<crate::manifest::Manifest>,
}

impl NodeContext {
    /// The process's placement (its robot, that robot's leader, the seed).
    pub fn placement(&self) -> anyhow::Result<interfaces::runtime::Placement> {
        let manifest = self
            .manifest
            .as_ref()
            .context("this node needs the stack's manifest (--manifest)")?;
        crate::scenario::placement(manifest, self.robot.as_deref())
    }
}

pub const KINDS: &[NodeKind] = &[
    NodeKind {
        name: "ticker",
        summary: "demo: publishes a stamp at a fixed rate",
        check_params: check::<demo::TickerParams>,
        run: |rt, cx| {
            let params: demo::TickerParams = parse(&cx.params)?;
            Ok(demo::node::run_ticker(rt, &params)?)
        },
        check_stack: None,
        ports: |_, process| {
            let params: demo::TickerParams = parse(&process.params)?;
            Ok(Ports::new().publish(TopicName::<demo::Stamp>::new(params.output).spec()))
        },
    },
    NodeKind {
        name: "relay",
        summary: "demo: forwards stamps, adding its pid to their path",
        check_params: check::<demo::RelayParams>,
        run: |rt, cx| {
            let params: demo::RelayParams = parse(&cx.params)?;
            Ok(demo::node::run_relay(rt, &params)?)
        },
        check_stack: None,
        ports: |_, process| {
            let params: demo::RelayParams = parse(&process.params)?;
            Ok(Ports::new()
                .subscribe(
                    TopicName::<demo::Stamp>::new(params.input).spec(),
                    Need::Waits,
                )
                .publish(TopicName::<demo::Stamp>::new(params.output).spec()))
        },
    },
    NodeKind {
        name: "sim",
        summary: "the simulator: every robot's laser, camera, base and localisation, and the clock",
        check_params: check::<sim::params::SimParams>,
        run: |rt, cx| {
            let manifest = cx
                .manifest
                .as_ref()
                .context("the simulator needs the stack's manifest (--manifest)")?;
            let params: sim::params::SimParams = parse(&cx.params)?;
            let simulation = crate::scenario::simulation(manifest, params)?;
            Ok(sim::node::run(rt, simulation, manifest.duration)?)
        },
        check_stack: Some(check_sim),
        ports: sim_ports,
    },
    NodeKind {
        name: "estimator",
        summary: "Algorithm 5.1: particle filter of the leader's pose in the follower frame (eq. 5.19)",
        check_params: check::<estimator::Params>,
        run: |rt, cx| {
            let params: estimator::Params = parse(&cx.params)?;
            let placement = cx.placement()?;
            Ok(estimator::node::run(rt, &params, &placement)?)
        },
        check_stack: Some(needs_leader),
        ports: |manifest, process| {
            let (robot, leader) = robot_and_leader(manifest, process)?;
            Ok(Ports::new()
                .subscribe(names::CLOCK.name().spec(), Need::Waits)
                .subscribe(names::LEADER_DETECTION.of(robot).spec(), Need::Samples)
                .subscribe(names::BASE.of(robot).spec(), Need::Waits)
                .subscribe(names::BASE.of(leader).spec(), Need::Waits)
                .publish(names::LEADER_ESTIMATE.of(robot).spec()))
        },
    },
    NodeKind {
        name: "reconstructor",
        summary: "Algorithm 5.2: the leader's recent poses in the current follower frame",
        check_params: check::<reconstructor::Params>,
        run: |rt, cx| {
            let params: reconstructor::Params = parse(&cx.params)?;
            let placement = cx.placement()?;
            Ok(reconstructor::node::run(rt, &params, &placement)?)
        },
        check_stack: Some(needs_robot),
        ports: |_, process| {
            let robot = robot_of(process)?;
            Ok(Ports::new()
                .subscribe(names::LEADER_ESTIMATE.of(robot).spec(), Need::Waits)
                .subscribe(names::BASE.of(robot).spec(), Need::Waits)
                .publish(names::LEADER_TRACK.of(robot).spec()))
        },
    },
    NodeKind {
        name: "reference",
        summary: "Algorithm 5.3: the follower's reference from the leader's track and its slot",
        check_params: check::<reference::Params>,
        run: |rt, cx| {
            let params: reference::Params = parse(&cx.params)?;
            let placement = cx.placement()?;
            Ok(reference::node::run(rt, &params, &placement)?)
        },
        check_stack: Some(needs_leader),
        ports: |manifest, process| {
            let (robot, leader) = robot_and_leader(manifest, process)?;
            Ok(Ports::new()
                .subscribe(names::LEADER_TRACK.of(robot).spec(), Need::Waits)
                .subscribe(names::BASE.of(leader).spec(), Need::Waits)
                .publish(names::REFERENCE.of(robot).spec()))
        },
    },
    NodeKind {
        name: "controller",
        summary: "formation controllers: flexible (ch. 5, eqs. 5.21/5.31), path (eqs. 4.11-4.12, Alg. 4.1), leader_follower (ch. 4, eqs. 4.7-4.9, Alg. 4.1-4.2), virtual_structure (ch. 3, eqs. 3.11-3.13)",
        check_params: check::<controller::ControllerParams>,
        run: |rt, cx| {
            let mut params: controller::ControllerParams = parse(&cx.params)?;
            let placement = cx.placement()?;
            // The laser mount comes from the robot's URDF unless the manifest
            // gives one.
            if !cx.params.contains_key("laser_mount")
                && let Some(mount) =
                    crate::scenario::laser_mount(cx.manifest.as_ref(), cx.robot.as_deref())?
            {
                params.laser_mount = [mount.x, mount.y, mount.theta.to_degrees()];
            }
            for warning in params.warnings(&placement.robot.limits) {
                tracing::warn!("{warning}");
            }
            Ok(controller::run(rt, &params, &placement)?)
        },
        check_stack: Some(|manifest, process| {
            crate::chapter4::check_controller(manifest, process)
                .map_err(|e| at(&["process", &process.name, "params"], e))?;
            crate::scenario::check_virtual_structure(manifest, process).map_err(|e| {
                at(
                    &["process", &process.name, "params", "virtual_structure"],
                    e,
                )
            })?;
            crate::radii::check_controller(manifest, process).map_err(|e| StackIssue {
                key: Some(e.key(process)),
                error: e.into(),
            })
        }),
        ports: controller_ports,
    },
    NodeKind {
        name: "virtual_leader",
        summary: "chapter 3's virtual leader: fleet/reference from a (v, ω) profile, every tick of sim/clock",
        check_params: check::<virtual_leader::Params>,
        run: |rt, cx| {
            let params: virtual_leader::Params = parse(&cx.params)?;
            Ok(virtual_leader::node::run(rt, &params)?)
        },
        check_stack: None,
        ports: |_, _| {
            Ok(Ports::new()
                .subscribe(names::CLOCK.name().spec(), Need::Waits)
                .publish(names::FLEET_REFERENCE.name().spec()))
        },
    },
    NodeKind {
        name: "recorder",
        summary: "writes every topic of the stack to one MCAP file (Foxglove views + raw payloads)",
        check_params: check::<recorder::RecorderParams>,
        run: |rt, cx| {
            let params: recorder::RecorderParams = parse(&cx.params)?;
            let manifest = cx
                .manifest
                .as_ref()
                .context("the recorder needs the stack's manifest (--manifest)")?;
            let setup = crate::scenario::recording_setup(manifest)?;
            Ok(recorder::node::run(
                rt,
                &params,
                setup,
                &recorded_topics(manifest),
            )?)
        },
        check_stack: None,
        ports: |manifest, process| {
            let params: recorder::RecorderParams = parse(&process.params)?;
            let mut ports = Ports::new().publish(names::RECORDER_PROGRESS.name().spec());
            for (name, _) in recorded_topics(manifest).by_name() {
                let spec = interfaces::topic::spec_of(&name)
                    .with_context(|| format!("the recorder records `{name}`, no stack topic"))?;
                ports = ports.subscribe_buffered(spec, Need::Observes, params.subscriber_buffer);
            }
            Ok(ports)
        },
    },
    NodeKind {
        name: "hokuyo",
        summary: "Hokuyo UTM-30LX laser driver (SCIP 2.0 over serial or TCP): {robot}/scan",
        check_params: check::<hokuyo::params::HokuyoParams>,
        run: |rt, cx| {
            let mut params: hokuyo::params::HokuyoParams = parse(&cx.params)?;
            let robot = cx
                .robot
                .as_deref()
                .context("the hokuyo driver runs for a robot: give the process `robot = \"…\"`")?;
            // The beam window comes from the robot's URDF unless the
            // manifest gives one.
            if params.angle_min_deg.is_none()
                && params.angle_max_deg.is_none()
                && let Some((min, max)) =
                    crate::scenario::laser_limits(cx.manifest.as_ref(), Some(robot))?
            {
                params.angle_min_deg = Some(min.to_degrees());
                params.angle_max_deg = Some(max.to_degrees());
            }
            Ok(hokuyo::node::run(rt, &params, robot)?)
        },
        check_stack: Some(|_, process| robot_of(process).map(|_| ())),
        ports: |_, process| Ok(Ports::new().publish(names::SCAN.of(robot_of(process)?).spec())),
    },
    NodeKind {
        name: "pioneer",
        summary: "Pioneer 3-AT base driver (ARCOS, serial or TCP): {robot}/cmd in, {robot}/base out, stops on stale commands",
        check_params: check::<pioneer::params::PioneerParams>,
        run: |rt, cx| {
            let params: pioneer::params::PioneerParams = parse(&cx.params)?;
            let robot = cx.robot.as_deref().context(
                "the pioneer driver runs for a robot: give it `robot = \"…\"` (or --robot)",
            )?;
            // In a stack, the robot's URDF limits cap the commands too.
            let limits = match &cx.manifest {
                Some(_) => Some(cx.placement()?.robot.limits),
                None => None,
            };
            Ok(pioneer::node::run(rt, &params, robot, limits)?)
        },
        check_stack: Some(needs_robot),
        ports: |_, process| {
            let robot = robot_of(process)?;
            Ok(Ports::new()
                .subscribe(names::CMD.of(robot).spec(), Need::Samples)
                .publish(names::BASE.of(robot).spec()))
        },
    },
    NodeKind {
        name: "bridge",
        summary: "carries allow-listed topics to and from other computers' stacks over Zenoh",
        check_params: check::<bridge::BridgeParams>,
        run: |rt, cx| {
            let params: bridge::BridgeParams = parse(&cx.params)?;
            Ok(bridge::node::run(rt, &params)?)
        },
        check_stack: Some(|_, process| {
            let params: bridge::BridgeParams = parse(&process.params)?;
            if let Some(path) = &params.zenoh_config {
                interfaces::user_file::check(path, interfaces::user_file::MAX_USER_FILE_BYTES)
                    .map_err(|e| at(&["process", &process.name, "params", "zenoh_config"], e))?;
            }
            Ok(())
        }),
        ports: bridge_ports,
    },
    NodeKind {
        name: "clock",
        summary: "the control tick on a robot: sim/clock every Ts of the monotonic clock",
        check_params: check::<clock::ClockParams>,
        run: |rt, cx| {
            let params: clock::ClockParams = parse(&cx.params)?;
            Ok(clock::node::run(rt, &params)?)
        },
        check_stack: None,
        ports: |_, _| Ok(Ports::new().publish(names::CLOCK.name().spec())),
    },
    NodeKind {
        name: "odometry",
        summary: "{robot}/pose from the wheel odometry of {robot}/base (no localisation)",
        check_params: check::<NoParams>,
        run: |rt, cx| {
            let _: NoParams = parse(&cx.params)?;
            let robot = cx
                .robot
                .as_deref()
                .context("the odometry node runs for a robot: give it `robot = \"…\"`")?;
            Ok(odometry::node::run(rt, robot)?)
        },
        check_stack: Some(needs_robot),
        ports: |_, process| {
            let robot = robot_of(process)?;
            Ok(Ports::new()
                .subscribe(names::BASE.of(robot).spec(), Need::Waits)
                .publish(names::POSE.of(robot).spec()))
        },
    },
    NodeKind {
        name: "zed",
        summary: "ZED adapter: camera-side detection datagrams (UDP) to {robot}/leader_detection (eqs. 4.2, 5.3)",
        check_params: check::<zed::params::ZedParams>,
        run: |rt, cx| {
            let params: zed::params::ZedParams = parse(&cx.params)?;
            let robot = cx
                .robot
                .as_deref()
                .context("the zed adapter runs for a robot: give the process `robot = \"…\"`")?;
            // Mount, range and field of view from the robot's URDF; the
            // manifest's values override them.
            let camera = crate::scenario::camera(cx.manifest.as_ref(), Some(robot))?;
            Ok(zed::node::run(rt, &params, camera, robot)?)
        },
        check_stack: Some(|manifest, process| {
            let params: zed::params::ZedParams = parse(&process.params)?;
            let robot = robot_of(process)?;
            let camera = crate::scenario::camera(Some(manifest), Some(robot))
                .map_err(|e| at(&["robots", robot, "urdf"], e))?;
            params
                .config(camera)
                .map_err(|e| at(&["process", &process.name, "params"], e))?;
            if manifest.mode != Mode::Realtime {
                return Err(at(
                    &["mode"],
                    anyhow::anyhow!(
                        "process {}: the zed adapter runs in real-time stacks only (a camera cannot be lockstepped)",
                        process.name
                    ),
                ));
            }
            Ok(())
        }),
        ports: |_, process| {
            Ok(Ports::new().publish(names::LEADER_DETECTION.of(robot_of(process)?).spec()))
        },
    },
    NodeKind {
        name: "latency_probe",
        summary: "`echelon bench latency`'s synthetic source: camera, bases, laser and tick at a fixed rate, timing every stage",
        check_params: check::<crate::bench::probe::ProbeParams>,
        run: |rt, cx| {
            let params: crate::bench::probe::ProbeParams = parse(&cx.params)?;
            crate::bench::probe::run_probe(rt, &params, &cx.placement()?)
        },
        check_stack: Some(needs_leader),
        ports: |manifest, process| {
            let (robot, leader) = robot_and_leader(manifest, process)?;
            Ok(Ports::new()
                .publish(names::LEADER_DETECTION.of(robot).spec())
                .publish(names::BASE.of(robot).spec())
                .publish(names::BASE.of(leader).spec())
                .publish(names::SCAN.of(robot).spec())
                .publish(names::CLOCK.name().spec())
                .subscribe(names::LEADER_ESTIMATE.of(robot).spec(), Need::Observes)
                .subscribe(names::LEADER_TRACK.of(robot).spec(), Need::Observes)
                .subscribe(names::REFERENCE.of(robot).spec(), Need::Observes)
                .subscribe(names::CMD.of(robot).spec(), Need::Observes))
        },
    },
];

/// The parameters of a node that takes none: an empty table (any key is an error).
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct NoParams {}

impl NodeParams for NoParams {
    fn validate(&self) -> Result<(), String> {
        Ok(())
    }
}

/// A node that runs for one robot of the stack: its robot and the URDFs of it
/// and its leader.
fn needs_robot(manifest: &Manifest, process: &Process) -> Result<(), StackIssue> {
    let robot = robot_of(process)?;
    crate::scenario::placement(manifest, Some(robot))
        .map_err(|e| urdf_issue(manifest, robot, e))?;
    Ok(())
}

/// A node that runs for a follower: [`needs_robot`], and the robot has a leader.
fn needs_leader(manifest: &Manifest, process: &Process) -> Result<(), StackIssue> {
    robot_and_leader(manifest, process)?;
    needs_robot(manifest, process)
}

/// The process's robot, or why it needs one.
fn robot_of(process: &Process) -> Result<&str, StackIssue> {
    process.robot.as_deref().ok_or_else(|| {
        anyhow::anyhow!(
            "a `{}` process runs for a robot: give it `robot = \"…\"`",
            process.kind
        )
        .into()
    })
}

/// The process's robot and that robot's leader.
fn robot_and_leader<'m>(
    manifest: &'m Manifest,
    process: &'m Process,
) -> Result<(&'m str, &'m str), StackIssue> {
    let robot = robot_of(process)?;
    let leader = manifest
        .robots
        .get(robot)
        .and_then(|r| r.leader.as_deref())
        .ok_or_else(|| {
            at(
                &["robots", robot],
                anyhow::anyhow!(
                    "process {}: a `{}` follows its robot's leader, and robot {robot} has none (give it `leader = \"…\"`)",
                    process.name,
                    process.kind
                ),
            )
        })?;
    Ok((robot, leader))
}

/// A URDF that could not be used, at the `urdf` of the robot whose file it is
/// (the robot itself or its leader).
fn urdf_issue(manifest: &Manifest, robot: &str, error: anyhow::Error) -> StackIssue {
    let culprit = error
        .downcast_ref::<sim::robot::RobotError>()
        .map(|e| match e {
            sim::robot::RobotError::Io { path, .. }
            | sim::robot::RobotError::Xml { path, .. }
            | sim::robot::RobotError::Urdf { path, .. }
            | sim::robot::RobotError::Invalid { path, .. } => path,
        })
        .and_then(|path| {
            manifest
                .robots
                .iter()
                .find(|(_, r)| r.urdf.as_deref() == Some(path.as_path()))
        })
        .map_or(robot, |(name, _)| name.as_str());
    at(&["robots", culprit, "urdf"], error)
}

/// The simulator: at most as many robots as its ground truth holds (checked
/// before any URDF is read, so a thousand robots are refused at once), a
/// simulation that can be set up, and in lockstep no restart (see below).
fn check_sim(manifest: &Manifest, process: &Process) -> Result<(), StackIssue> {
    if manifest.robots.len() > GroundTruth::MAX_ROBOTS {
        return Err(at(
            &["robots"],
            anyhow::anyhow!(
                "{} robots: the simulator holds at most {} (its ground-truth message has room for that many)",
                manifest.robots.len(),
                GroundTruth::MAX_ROBOTS
            ),
        ));
    }
    // A restarted simulator starts its world again at t = 0 from the start
    // poses: the world it had (poses, noise streams) cannot be restored. In
    // lockstep every stage then discards the "old" stamps and each step waits
    // out the command deadline (a Table 5.1 run would take some 80 minutes);
    // a dead simulator ends the stack instead (the supervisor stops it with
    // exit 1, the recording finished).
    if manifest.mode == Mode::Lockstep {
        if process.restart != crate::manifest::RestartPolicy::Never {
            return Err(at(
                &["process", &process.name, "restart"],
                anyhow::anyhow!(
                    "a lockstep simulator cannot be restarted: it would start its world again at t = 0, which the rest of the stack discards as old, so every step would wait out its deadline; a dead simulator ends the stack instead (remove `restart`)"
                ),
            ));
        }
        if !process.required {
            return Err(at(
                &["process", &process.name, "required"],
                anyhow::anyhow!(
                    "a lockstep simulator is required: without it stack time stands still and the stack never ends (remove `required = false`)"
                ),
            ));
        }
    }
    let params: sim::params::SimParams = parse(&process.params)?;
    crate::scenario::simulation(manifest, params)
        .map(|_| ())
        .map_err(|e| sim_issue(manifest, process, e))
}

/// A simulation that cannot be set up, at the manifest key it comes from.
fn sim_issue(manifest: &Manifest, process: &Process, error: anyhow::Error) -> StackIssue {
    use sim::simulation::SetupError as E;
    if error.downcast_ref::<sim::world::WorldError>().is_some() {
        return at(&["world"], error);
    }
    if error.downcast_ref::<sim::robot::RobotError>().is_some() {
        return urdf_issue(manifest, "", error);
    }
    let key: Vec<String> = match error.downcast_ref::<E>() {
        Some(E::StartsInObstacle { robot, .. }) => {
            vec!["robots".into(), robot.clone(), "start".into()]
        }
        Some(E::StartsOverlapping(_, second)) => {
            vec!["robots".into(), second.clone(), "start".into()]
        }
        Some(E::UnknownLeader { robot, .. }) => {
            vec!["robots".into(), robot.clone(), "leader".into()]
        }
        Some(E::TooManyBeams(robot)) => vec!["robots".into(), robot.clone(), "urdf".into()],
        Some(E::TooManyRobots(_)) => vec!["robots".into()],
        Some(E::UnknownRobot(_) | E::Params(_)) | None => {
            vec!["process".into(), process.name.clone(), "params".into()]
        }
    };
    let key: Vec<&str> = key.iter().map(String::as_str).collect();
    at(&key, error)
}

/// The simulator's ports: each robot's sensors as its URDF has them, its
/// base and pose, the truth and the tick; the commands of the robots it
/// waits for in lockstep.
fn sim_ports(manifest: &Manifest, process: &Process) -> Result<Ports, StackIssue> {
    let params: sim::params::SimParams = parse(&process.params)?;
    let mut ports = Ports {
        steps_lockstep: true,
        ..Ports::new()
    };
    for (name, robot) in &manifest.robots {
        let urdf = robot.urdf.as_ref().ok_or_else(|| {
            at(
                &["robots", name],
                anyhow::anyhow!("robot {name}: the simulator needs its `urdf`"),
            )
        })?;
        let model =
            sim::robot::load_robot(urdf).map_err(|e| urdf_issue(manifest, name, e.into()))?;
        if model.laser.is_some() {
            ports = ports.publish(names::SCAN.of(name).spec());
        }
        if model.camera.is_some() {
            ports = ports.publish(names::LEADER_DETECTION.of(name).spec());
        }
        let controlled = params
            .controlled
            .as_ref()
            .is_none_or(|list| list.contains(name));
        ports = ports
            .publish(names::BASE.of(name).spec())
            .publish(names::POSE.of(name).spec())
            .subscribe(
                names::CMD.of(name).spec(),
                if controlled {
                    Need::Waits
                } else {
                    Need::Observes
                },
            );
    }
    Ok(ports
        .subscribe(names::RECORDER_PROGRESS.name().spec(), Need::Observes)
        .publish(names::TRUTH.name().spec())
        .publish(names::CLOCK.name().spec()))
}

/// A controller's ports, by its strategy.
fn controller_ports(_: &Manifest, process: &Process) -> Result<Ports, StackIssue> {
    use controller::StrategyKind as S;
    let params: controller::ControllerParams = parse(&process.params)?;
    let robot = robot_of(process)?;
    let ports = match params.strategy {
        S::Flexible => Ports::new()
            .subscribe(names::REFERENCE.of(robot).spec(), Need::Waits)
            .subscribe(names::LEADER_ESTIMATE.of(robot).spec(), Need::Waits)
            .subscribe(names::SCAN.of(robot).spec(), Need::Waits)
            .subscribe(names::BASE.of(robot).spec(), Need::Waits),
        S::Path => Ports::new()
            .subscribe(names::CLOCK.name().spec(), Need::Waits)
            .subscribe(names::POSE.of(robot).spec(), Need::Waits)
            .subscribe(names::SCAN.of(robot).spec(), Need::Waits),
        S::LeaderFollower => Ports::new()
            .subscribe(names::CLOCK.name().spec(), Need::Waits)
            .subscribe(names::BASE.of(robot).spec(), Need::Waits)
            .subscribe(names::SCAN.of(robot).spec(), Need::Waits)
            .subscribe(names::LEADER_DETECTION.of(robot).spec(), Need::Samples),
        S::VirtualStructure => {
            let formation = params
                .virtual_structure
                .as_ref()
                .context("a virtual_structure controller needs its [virtual_structure] table")?
                .formation()
                .map_err(|e| {
                    at(
                        &["process", &process.name, "params", "virtual_structure"],
                        e,
                    )
                })?;
            let mut ports = Ports::new()
                .subscribe(names::CLOCK.name().spec(), Need::Waits)
                .subscribe(names::POSE.of(robot).spec(), Need::Waits)
                .subscribe(names::FLEET_REFERENCE.name().spec(), Need::Waits)
                .subscribe(names::SCAN.of(robot).spec(), Need::Waits);
            // A neighbour without a publisher is not waited for, only stale.
            for other in formation.robots.iter().filter(|r| *r != robot) {
                ports = ports.subscribe(names::FLEET_POSE.of(other).spec(), Need::Samples);
            }
            ports.publish(names::FLEET_POSE.of(robot).spec())
        }
    };
    Ok(ports
        .publish(names::CONTROL_STATUS.of(robot).spec())
        .publish(names::CMD.of(robot).spec()))
}

/// A bridge's ports: its status, the tick it reads its drills' time from, and
/// what it carries (see [`BridgeEnds`]).
fn bridge_ports(_: &Manifest, process: &Process) -> Result<Ports, StackIssue> {
    let params: bridge::BridgeParams = parse(&process.params)?;
    let spec = |topic: &str| {
        interfaces::topic::spec_of(topic)
            .with_context(|| format!("`{topic}` is not a topic of the stack"))
    };
    let mut ends = BridgeEnds {
        name: params.name.clone(),
        ..BridgeEnds::default()
    };
    for topic in &params.export {
        ends.exports.push(spec(topic)?);
    }
    for import in &params.import {
        for topic in &import.topics {
            ends.imports.push((import.from.clone(), spec(topic)?));
        }
    }
    Ok(Ports {
        bridge: Some(ends),
        // The tick is polled with a queue of 16 (its drills run on stack time).
        ..Ports::new()
            .subscribe_buffered(names::CLOCK.name().spec(), Need::Observes, 16)
            .publish(names::BRIDGE_STATUS.of(&params.name).spec())
    })
}

/// What the recorder of `manifest` records: every robot's topics, the tick and
/// the truth, and the virtual leader's reference if one runs.
fn recorded_topics(manifest: &Manifest) -> recorder::TopicList {
    let names: Vec<&String> = manifest.robots.keys().collect();
    let mut topics = recorder::TopicList::stack(&names);
    if manifest
        .processes
        .iter()
        .any(|p| p.kind == "virtual_leader")
    {
        topics.push(recorder::RecordedTopic::FleetReference);
    }
    topics
}

/// Every process as the topic graph sees it, in start order.
pub fn stack_nodes(manifest: &Manifest) -> Result<Vec<stack::Node<'_>>, ManifestError> {
    let mut nodes = Vec::with_capacity(manifest.processes.len());
    for process in &manifest.processes {
        let kind = find(&process.kind).ok_or_else(|| {
            manifest.error_at(
                &["process", &process.name, "kind"],
                ErrorKind::UnknownKind,
                format!("unknown node kind `{}`", process.kind),
            )
        })?;
        let ports = (kind.ports)(manifest, process).map_err(|i| i.into_error(manifest, process))?;
        nodes.push(stack::Node {
            process: &process.name,
            domain: process.domain.as_deref(),
            ports,
        });
    }
    Ok(nodes)
}

/// Everything `check` and `launch` verify beyond the manifest itself, fastest
/// first: each process's needs of the stack, the topic graph (lockstep can
/// step, inputs have producers, limits hold), the shared memory it needs
/// against what `/dev/shm` has free. The warnings, or the first error.
pub fn check_stack(manifest: &Manifest) -> Result<Vec<ManifestError>, ManifestError> {
    for process in &manifest.processes {
        if let Some(check) = find(&process.kind).and_then(|k| k.check_stack) {
            check(manifest, process).map_err(|issue| issue.into_error(manifest, process))?;
        }
    }
    let nodes = stack_nodes(manifest)?;
    let mut warnings = stack::check(manifest, &nodes)?;
    warnings.extend(crate::radii::warnings(manifest));
    warnings.extend(crate::reference_speed::warnings(manifest));
    let needed = stack::shared_memory_bytes(&nodes);
    let dir = interfaces::runtime::Domain::SHARED_MEMORY_DIR;
    match interfaces::runtime::Domain::shared_memory_free_bytes() {
        Ok(free) => stack::check_shared_memory(manifest, needed, free, dir)?,
        Err(e) => tracing::warn!(
            "could not tell how much of {dir} is free ({e}): the stack needs about {} KiB",
            needed / 1024
        ),
    }
    Ok(warnings)
}

pub fn find(name: &str) -> Option<&'static NodeKind> {
    KINDS.iter().find(|k| k.name == name)
}

/// The registry as the manifest loader sees it.
pub fn kind_specs() -> Vec<KindSpec> {
    KINDS
        .iter()
        .map(|k| KindSpec {
            name: k.name,
            check_params: k.check_params,
        })
        .collect()
}

/// Parameters of a process started by hand or by the launcher.
fn parse<T: NodeParams>(table: &toml::Table) -> anyhow::Result<T> {
    let params: T = toml::Value::Table(table.clone())
        .try_into()
        .context("invalid parameters")?;
    params
        .validate()
        .map_err(|e| anyhow::anyhow!("invalid parameters: {e}"))?;
    Ok(params)
}

fn check<T: NodeParams>(params: ParamsDeserializer<'_>) -> Result<(), toml::de::Error> {
    let params = T::deserialize(params)?;
    params
        .validate()
        .map_err(<toml::de::Error as serde::de::Error>::custom)
}
