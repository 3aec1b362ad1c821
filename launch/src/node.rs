//! `echelon node KIND`: run one process of a stack, as the launcher does for
//! every child, or by hand.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use interfaces::runtime::{Domain, LoopExit, Mode, RealtimeSettings, Runtime, RuntimeConfig};

use crate::registry;

#[derive(Debug, clap::Args)]
pub struct NodeArgs {
    /// The node kind (see `echelon node --list`).
    #[arg(required_unless_present_any = ["list", "process"])]
    pub kind: Option<String>,
    /// Run this process of the `--manifest` (its kind, robot and params), as
    /// the launcher would: e.g. to re-run one node on a recording.
    #[arg(long, requires = "manifest")]
    pub process: Option<String>,
    /// List the node kinds this binary can run, then exit.
    #[arg(long)]
    pub list: bool,
    /// Process name, unique in the stack (default: the kind).
    #[arg(long)]
    pub name: Option<String>,
    /// The stack's domain [default: $ECHELON_DOMAIN, or "echelon"].
    #[arg(long)]
    pub domain: Option<String>,
    /// Robot namespace of this process's topics.
    #[arg(long)]
    pub robot: Option<String>,
    /// realtime or lockstep [default: the manifest's, else realtime].
    #[arg(long = "mode")]
    pub mode_given: Option<Mode>,
    /// Parameters as a TOML table, e.g. 'rate_hz = 20.0'.
    #[arg(long, default_value = "")]
    pub params: String,
    /// Parameters from a TOML file (applied before --params and --set).
    #[arg(long)]
    pub params_file: Option<PathBuf>,
    /// One parameter, KEY=VALUE (VALUE in TOML syntax, else a string).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// SCHED_FIFO priority 1..=99 (a warning, not a failure, if not permitted).
    #[arg(long)]
    pub rt_priority: Option<u8>,
    /// Pin to this CPU (repeat for several).
    #[arg(long = "cpu")]
    pub cpus: Vec<usize>,
    /// Lock all memory (mlockall).
    #[arg(long)]
    pub lock_memory: bool,
    /// The stack's manifest (the launcher passes the resolved one): gives the
    /// node the robots, world, seed, duration and mode of the stack.
    #[arg(long)]
    pub manifest: Option<PathBuf>,
}

pub fn run(args: NodeArgs) -> Result<()> {
    if args.list {
        for kind in registry::KINDS {
            println!("{:<20} {}", kind.name, kind.summary);
        }
        return Ok(());
    }
    let mut args = args;
    if let Some(process) = args.process.clone() {
        let path = args
            .manifest
            .clone()
            .context("--process needs --manifest")?;
        let manifest = crate::manifest::load(&path, &[], &registry::kind_specs())
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let spec = manifest
            .process(&process)
            .with_context(|| format!("{}: no process {process:?}", path.display()))?;
        args.kind = Some(spec.kind.clone());
        args.name.get_or_insert_with(|| spec.name.clone());
        if args.robot.is_none() {
            args.robot = spec.robot.clone();
        }
        if args.params.trim().is_empty() {
            args.params = toml::to_string(&spec.params).unwrap_or_default();
        }
    }
    let Some(kind_name) = args.kind.as_deref() else {
        bail!("no node kind given (see `echelon node --list`)");
    };
    let name = args.name.clone().unwrap_or_else(|| kind_name.to_owned());
    let _span = interfaces::runtime::logging::init(&name);
    let Some(kind) = registry::find(kind_name) else {
        let known: Vec<_> = registry::KINDS.iter().map(|k| k.name).collect();
        bail!(
            "unknown node kind {kind_name:?} (known: {})",
            known.join(", ")
        );
    };
    let params = load_params(&args)?;
    let manifest = match &args.manifest {
        Some(path) => Some(
            crate::manifest::load(path, &[], &registry::kind_specs())
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        ),
        None => None,
    };
    let mode = match &manifest {
        Some(m) if args.mode_given.is_none() => match m.mode {
            crate::manifest::Mode::Realtime => Mode::Realtime,
            crate::manifest::Mode::Lockstep => Mode::Lockstep,
        },
        _ => args.mode_given.unwrap_or_default(),
    };
    let domain = match &args.domain {
        Some(d) => Domain::new(d)?,
        None => Domain::from_env()?,
    };
    let config = RuntimeConfig {
        name: name.clone(),
        domain,
        mode,
        realtime: RealtimeSettings {
            priority: args.rt_priority,
            cpus: args.cpus.clone(),
            lock_memory: args.lock_memory,
        },
    };
    let rt = Runtime::start(config).with_context(|| format!("{name}: start"))?;
    tracing::debug!("joined domain {} as {kind_name}", rt.domain());
    let context = registry::NodeContext {
        params,
        robot: args.robot.clone(),
        manifest,
    };
    let exit = (kind.run)(&rt, &context).with_context(|| format!("{name} failed"))?;
    match exit {
        LoopExit::Signal => tracing::info!("stopped by signal"),
        LoopExit::Stopped | LoopExit::Shutdown => tracing::info!("finished"),
    }
    Ok(())
}

fn load_params(args: &NodeArgs) -> Result<toml::Table> {
    let mut params = toml::Table::new();
    if let Some(path) = &args.params_file {
        let text =
            interfaces::user_file::read_text(path, interfaces::user_file::MAX_USER_FILE_BYTES)?;
        params = toml::from_str(&text).with_context(|| format!("parse {}", path.display()))?;
    }
    let inline: toml::Table =
        toml::from_str(&args.params).context("--params is not a TOML table")?;
    params.extend(inline);
    for set in &args.sets {
        let Some((key, value)) = set.split_once('=') else {
            bail!("--set {set:?}: expected KEY=VALUE");
        };
        let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_owned()));
        params.insert(key.trim().to_owned(), value);
    }
    Ok(params)
}
