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

impl NodeParams for demo::RelayParams {
    fn validate(&self) -> Result<(), String> {
        demo::RelayParams::validate(self).map_err(|e| e.to_string())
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
];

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
