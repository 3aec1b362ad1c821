//! The node kinds this `echelon` binary can run, by the name a manifest gives in
//! `kind = "…"`. Every process of a stack is this one binary started as
//! `echelon node KIND`, so all of them are built against the same iceoryx2 and
//! the same message layouts, by construction.

use anyhow::Context;
use interfaces::runtime::{LoopExit, Runtime};
use serde::de::DeserializeOwned;

use crate::manifest::{KindSpec, Manifest, ParamsDeserializer, Process};

/// A node's parameters: deserialized with unknown keys rejected, then checked
/// for values that cannot run.
pub trait NodeParams: DeserializeOwned {
    fn validate(&self) -> Result<(), String>;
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
    pub check_stack: Option<fn(&Manifest, &Process) -> anyhow::Result<()>>,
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
        check_stack: Some(|manifest, process| {
            let params: sim::params::SimParams = parse(&process.params)?;
            crate::scenario::simulation(manifest, params).map(|_| ())
        }),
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
        check_stack: Some(needs_robot),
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
        check_stack: Some(needs_robot),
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
            crate::chapter4::check_controller(manifest, process)?;
            crate::scenario::check_virtual_structure(manifest, process)
        }),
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
            let names: Vec<&String> = manifest.robots.keys().collect();
            let mut topics = recorder::TopicList::stack(&names);
            if manifest
                .processes
                .iter()
                .any(|p| p.kind == "virtual_leader")
            {
                topics.push(recorder::RecordedTopic::FleetReference);
            }
            Ok(recorder::node::run(rt, &params, setup, &topics)?)
        },
        check_stack: None,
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
        check_stack: None,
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
    },
    NodeKind {
        name: "bridge",
        summary: "carries allow-listed topics to and from other computers' stacks over Zenoh",
        check_params: check::<bridge::BridgeParams>,
        run: |rt, cx| {
            let params: bridge::BridgeParams = parse(&cx.params)?;
            Ok(bridge::node::run(rt, &params)?)
        },
        check_stack: None,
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
            let camera = crate::scenario::camera(Some(manifest), process.robot.as_deref())?;
            process
                .robot
                .as_deref()
                .context("the zed adapter runs for a robot: give the process `robot = \"…\"`")?;
            params.config(camera)?;
            anyhow::ensure!(
                manifest.mode == crate::manifest::Mode::Realtime,
                "the zed adapter runs in real-time stacks only (a camera cannot be lockstepped)"
            );
            Ok(())
        }),
    },
    NodeKind {
        name: "latency_probe",
        summary: "`echelon bench latency`'s synthetic source: camera, bases, laser and tick at a fixed rate, timing every stage",
        check_params: check::<crate::bench_latency::ProbeParams>,
        run: |rt, cx| {
            let params: crate::bench_latency::ProbeParams = parse(&cx.params)?;
            crate::bench_latency::run_probe(rt, &params, &cx.placement()?)
        },
        check_stack: Some(needs_robot),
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

/// A node that runs for one robot of the stack.
fn needs_robot(manifest: &Manifest, process: &Process) -> anyhow::Result<()> {
    crate::scenario::placement(manifest, process.robot.as_deref()).map(|_| ())
}

/// Runs every process's stack check; the first failure, named by process.
pub fn check_stack(manifest: &Manifest) -> anyhow::Result<()> {
    for process in &manifest.processes {
        if let Some(check) = find(&process.kind).and_then(|k| k.check_stack) {
            check(manifest, process).with_context(|| format!("process {}", process.name))?;
        }
    }
    Ok(())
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
