//! Launch manifests: a TOML file (plus the files it includes, plus `--set` overrides) turned
//! into one validated, typed [`Manifest`], or into one [`ManifestError`] that names the file,
//! the line and the key at fault (DESIGN §5).
//!
//! ```toml
//! name = "demo"                 # required, [a-z0-9_-]+
//! mode = "realtime"             # "realtime" (default) | "lockstep"
//! seed = 7                      # default 0
//! duration_s = 3.0              # optional: the stack ends by itself after this long
//! include = "common.toml"       # optional, relative to this file; this file overrides it
//! world = "worlds/ch5.toml"     # optional, relative to this file, must exist
//!
//! [robots.leader]               # the robot's topics are "leader/…"
//! urdf = "../robots/p3at.urdf"  # optional, relative to the file that says it, must exist
//! start = { x_m = 0.0, y_m = 0.0, theta_deg = 90.0 }   # default all 0
//! role = "leader"               # "leader" | "follower" (default)
//! leader = "r0"                 # optional: the robot this one follows
//!
//! [process.ticker]              # the key is the process's unique name
//! kind = "ticker"               # a registered node kind
//! robot = "leader"              # optional, a robot of [robots]
//! after = ["sim"]               # started once these are ready
//! required = true               # default true: the stack fails when this fails for good
//! ends_stack = false            # default false: exiting 0 stops the whole stack
//! ready_timeout_s = 10.0        # default 10
//! restart = { policy = "on-failure", max_restarts = 3, backoff_ms = 200, max_backoff_ms = 5000 }
//! realtime = { priority = 50, cpus = [1], lock_memory = true }
//! enabled = true                # `false` in an overriding file removes the process
//! [process.ticker.params]       # checked by the node kind itself
//! rate_hz = 50.0
//! ```
//!
//! How a load goes: read the root file and follow its `include` chain (each path relative to
//! the file that names it; a cycle is an error); parse every file and `--set` argument with
//! spans and deep-merge them, included file first, so the including file and then `--set` win
//! (`document.rs`); deserialize the merged tree into serde structs that deny unknown keys
//! (`raw.rs`); then check values and references once and build the `Manifest`
//! (`validate.rs`). Relative paths are resolved against the directory of the file the value
//! is written in (the working directory for a `--set` value).

mod document;
mod error;
mod raw;
mod validate;

#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use serde::de::DeserializeOwned;
use toml::Spanned;
use toml::de::DeTable;

use document::{SourceLabel, Sources};
pub use error::{ErrorKind, ManifestError, Origin};

/// The deserializer a node kind's `check_params` reads a process's `params` from. It carries
/// the manifest's spans, so an unknown or mistyped parameter is reported at its own line.
pub type ParamsDeserializer<'a> = toml::de::ValueDeserializer<'a>;

/// One node kind as the manifest loader needs to know it: its name (the `kind = "…"` of a
/// process) and how to check a process's `params` without running anything.
#[derive(Clone, Copy)]
pub struct KindSpec {
    pub name: &'static str,
    /// Typically [`check_params_as::<P>`] for the node's params struct `P` (with
    /// `#[serde(deny_unknown_fields)]`). A process without a `params` table is checked as an
    /// empty table, so required parameters are reported as missing.
    pub check_params: fn(ParamsDeserializer<'_>) -> Result<(), toml::de::Error>,
}

impl KindSpec {
    /// The kind `name` whose parameters are the serde struct `P`.
    pub const fn new<P: DeserializeOwned>(name: &'static str) -> Self {
        Self {
            name,
            check_params: check_params_as::<P>,
        }
    }
}

impl std::fmt::Debug for KindSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KindSpec")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

/// Checks that `params` deserialize as `P`.
pub fn check_params_as<P: DeserializeOwned>(
    params: ParamsDeserializer<'_>,
) -> Result<(), toml::de::Error> {
    P::deserialize(params).map(|_| ())
}

/// A validated stack, ready for the supervisor. Deterministic: maps are ordered by name.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    pub name: String,
    /// The root manifest file, as given.
    pub path: PathBuf,
    pub mode: Mode,
    pub seed: u64,
    /// When the stack ends by itself; `None` runs until Ctrl-C or an `ends_stack` process.
    pub duration: Option<Duration>,
    /// The world file, resolved (relative to the working directory if the manifest path was).
    pub world: Option<PathBuf>,
    pub robots: BTreeMap<String, Robot>,
    /// In a valid start order: every process after those in its `after`; ties by name.
    pub processes: Vec<Process>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Every node runs on its own clock and trigger, as on the robot.
    #[default]
    Realtime,
    /// The simulator steps the stack and waits for every node each step (DESIGN §3).
    Lockstep,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    pub urdf: Option<PathBuf>,
    pub start: StartPose,
    pub role: Role,
    /// The robot this one follows, a key of [`Manifest::robots`].
    pub leader: Option<String>,
}

/// The start pose in the world frame, in the manifest's units (degrees are what people write).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StartPose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_deg: f64,
}

impl StartPose {
    pub fn theta_rad(&self) -> f64 {
        self.theta_deg.to_radians()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Leader,
    #[default]
    Follower,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Leader => "leader",
            Role::Follower => "follower",
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Process {
    pub name: String,
    pub kind: String,
    pub robot: Option<String>,
    /// The sub-domain this process joins (`{stack domain}-{domain}`), standing
    /// for another computer: its processes share memory with each other only,
    /// and meet the rest of the stack through bridges (DESIGN §9). `None`:
    /// the stack's own domain.
    pub domain: Option<String>,
    /// Processes that must be ready before this one starts, as written.
    pub after: Vec<String>,
    pub required: bool,
    pub ends_stack: bool,
    pub ready_timeout: Duration,
    pub restart: RestartPolicy,
    pub realtime: Option<Realtime>,
    /// Checked by the node kind; passed to the node as is.
    pub params: toml::Table,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RestartPolicy {
    Never,
    /// Restart after a failure (non-zero exit, signal, or not ready in time), at most
    /// `max_restarts` times, waiting `backoff` doubled each time up to `max_backoff`.
    OnFailure {
        max_restarts: u32,
        backoff: Duration,
        max_backoff: Duration,
    },
}

/// Real-time settings the node applies to itself (warning, not failing, if not permitted).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Realtime {
    /// SCHED_FIFO priority, 1..=99.
    pub priority: Option<u8>,
    /// CPUs to pin to; empty leaves the affinity alone.
    pub cpus: Vec<usize>,
    pub lock_memory: bool,
}

impl Manifest {
    pub fn process(&self, name: &str) -> Option<&Process> {
        self.processes.iter().find(|p| p.name == name)
    }

    /// The resolved stack as one manifest text: includes and `--set` applied, defaults filled
    /// in, disabled processes gone, paths as resolved. Deterministic (keys in name order), for
    /// the recorder's metadata.
    pub fn to_toml_string(&self) -> String {
        use toml::Value;
        let mut text = String::new();
        text.push_str(&format!("name = {}\n", Value::from(self.name.as_str())));
        text.push_str(&format!("mode = {}\n", Value::from(self.mode.as_str())));
        // Written by hand: a u64 seed above i64::MAX has no `toml::Value`.
        text.push_str(&format!("seed = {}\n", self.seed));
        if let Some(duration) = self.duration {
            text.push_str(&format!(
                "duration_s = {}\n",
                Value::from(duration.as_secs_f64())
            ));
        }
        if let Some(world) = &self.world {
            text.push_str(&format!("world = {}\n", path_value(world)));
        }

        let mut robots = toml::Table::new();
        for (name, robot) in &self.robots {
            let mut table = toml::Table::new();
            if let Some(urdf) = &robot.urdf {
                table.insert("urdf".into(), path_value(urdf));
            }
            let mut start = toml::Table::new();
            start.insert("x_m".into(), robot.start.x_m.into());
            start.insert("y_m".into(), robot.start.y_m.into());
            start.insert("theta_deg".into(), robot.start.theta_deg.into());
            table.insert("start".into(), start.into());
            table.insert("role".into(), robot.role.as_str().into());
            if let Some(leader) = &robot.leader {
                table.insert("leader".into(), leader.as_str().into());
            }
            robots.insert(name.clone(), table.into());
        }

        let mut processes = toml::Table::new();
        for process in &self.processes {
            let mut table = toml::Table::new();
            table.insert("kind".into(), process.kind.as_str().into());
            if let Some(domain) = &process.domain {
                table.insert("domain".into(), domain.as_str().into());
            }
            if let Some(robot) = &process.robot {
                table.insert("robot".into(), robot.as_str().into());
            }
            table.insert("after".into(), process.after.clone().into());
            table.insert("required".into(), process.required.into());
            table.insert("ends_stack".into(), process.ends_stack.into());
            table.insert(
                "ready_timeout_s".into(),
                process.ready_timeout.as_secs_f64().into(),
            );
            let mut restart = toml::Table::new();
            match process.restart {
                RestartPolicy::Never => {
                    restart.insert("policy".into(), "never".into());
                }
                RestartPolicy::OnFailure {
                    max_restarts,
                    backoff,
                    max_backoff,
                } => {
                    restart.insert("policy".into(), "on-failure".into());
                    restart.insert("max_restarts".into(), i64::from(max_restarts).into());
                    restart.insert("backoff_ms".into(), millis_value(backoff));
                    restart.insert("max_backoff_ms".into(), millis_value(max_backoff));
                }
            }
            table.insert("restart".into(), restart.into());
            if let Some(realtime) = &process.realtime {
                let mut rt = toml::Table::new();
                if let Some(priority) = realtime.priority {
                    rt.insert("priority".into(), i64::from(priority).into());
                }
                let cpus: Vec<Value> = realtime
                    .cpus
                    .iter()
                    .map(|&cpu| Value::Integer(i64::try_from(cpu).unwrap_or(i64::MAX)))
                    .collect();
                rt.insert("cpus".into(), cpus.into());
                rt.insert("lock_memory".into(), realtime.lock_memory.into());
                table.insert("realtime".into(), rt.into());
            }
            table.insert("params".into(), process.params.clone().into());
            processes.insert(process.name.clone(), table.into());
        }

        let mut sections = toml::Table::new();
        if !robots.is_empty() {
            sections.insert("robots".into(), robots.into());
        }
        sections.insert("process".into(), processes.into());
        text.push('\n');
        text.push_str(&sections.to_string());
        text
    }
}

fn path_value(path: &Path) -> toml::Value {
    toml::Value::String(path.to_string_lossy().into_owned())
}

fn millis_value(duration: Duration) -> toml::Value {
    toml::Value::Integer(i64::try_from(duration.as_millis()).unwrap_or(i64::MAX))
}

/// Loads the manifest at `path`, applies `sets` (`KEY=VALUE`, in order, after all includes),
/// and validates it against the node kinds `kinds`.
pub fn load(path: &Path, sets: &[String], kinds: &[KindSpec]) -> Result<Manifest, ManifestError> {
    let text = fs::read_to_string(path).map_err(|error| ManifestError {
        origin: Origin::File(path.to_path_buf()),
        key: String::new(),
        kind: ErrorKind::Io,
        message: format!("cannot read the manifest: {error}"),
        included_from: None,
    })?;
    load_str(path, text, sets, kinds)
}

/// As [`load`], for a root manifest whose text is already at hand (tests, fuzzing). `path`
/// names it in messages and is where its relative paths and includes start from.
pub fn load_str(
    path: &Path,
    text: String,
    sets: &[String],
    kinds: &[KindSpec],
) -> Result<Manifest, ManifestError> {
    let mut sources = read_include_chain(path, text)?;
    for set in sets {
        sources.push(SourceLabel::Set(set.clone()), set.clone(), None);
    }
    let document = Document::merge(&sources)?;
    let raw = raw::RawManifest::deserialize(toml::de::Deserializer::from(document.root.clone()))
        .map_err(|error| document.serde_error(&error, None))?;
    validate::manifest(raw, &document, path, kinds)
}

/// Reads the root text and every file of its `include` chain, outermost first.
fn read_include_chain(root: &Path, text: String) -> Result<Sources, ManifestError> {
    let mut sources = Sources::default();
    let mut index = sources.push(SourceLabel::File(root.to_path_buf()), text, None);
    let mut chain = vec![canonical(root)];
    loop {
        let include = {
            let mut tree = document::parse_file(&sources, index)?.into_inner();
            document::take_include(&sources, index, &mut tree)?
        };
        let Some((include, span)) = include else {
            return Ok(sources);
        };
        let includer = match sources.get(index).map(|source| &source.label) {
            Some(SourceLabel::File(file)) => file.clone(),
            _ => PathBuf::new(),
        };
        let target = includer
            .parent()
            .map(|dir| dir.join(&include))
            .unwrap_or_else(|| PathBuf::from(&include));
        let target_canonical = canonical(&target);
        if let Some(first) = chain.iter().position(|seen| *seen == target_canonical) {
            let mut names: Vec<String> = sources
                .iter()
                .skip(first)
                .filter_map(|(_, source)| match &source.label {
                    SourceLabel::File(file) => Some(file.display().to_string()),
                    SourceLabel::Set(_) => None,
                })
                .collect();
            names.push(target.display().to_string());
            return Err(sources.error_in(
                index,
                span.start,
                "include",
                ErrorKind::Include,
                format!("include cycle: {}", names.join(" -> ")),
            ));
        }
        let included_text = fs::read_to_string(&target).map_err(|error| {
            sources.error_in(
                index,
                span.start,
                "include",
                ErrorKind::Include,
                format!(
                    "cannot read the included file {}: {error}",
                    target.display()
                ),
            )
        })?;
        index = sources.push(
            SourceLabel::File(target),
            included_text,
            Some((index, span.start)),
        );
        chain.push(target_canonical);
    }
}

/// The path that identifies a file for cycle detection (the path itself if it cannot be
/// resolved; reading it will then fail with a clear message).
fn canonical(path: &Path) -> PathBuf {
    fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf())
}

/// The merged, spanned tree of one load, and what is needed to turn spans into messages.
struct Document<'a> {
    sources: &'a Sources,
    root: Spanned<DeTable<'a>>,
    /// Processes removed with `enabled = false`, so `after` can say why they are missing.
    disabled: BTreeSet<String>,
}

impl<'a> Document<'a> {
    /// Merges the files, deepest include first, then the `--set` arguments in order.
    fn merge(sources: &'a Sources) -> Result<Self, ManifestError> {
        let mut root = DeTable::new();
        for (index, source) in sources.iter().rev() {
            if let SourceLabel::File(_) = source.label {
                let mut tree = document::parse_file(sources, index)?.into_inner();
                document::take_include(sources, index, &mut tree)?;
                document::merge_into(&mut root, document::shift_table(tree, source.base));
            }
        }
        for (index, source) in sources.iter() {
            if let SourceLabel::Set(_) = source.label {
                let tree = document::parse_set(sources, index, &source.text, source.base)?;
                document::merge_into(&mut root, tree);
            }
        }
        let disabled = document::remove_disabled_processes(&mut root);
        // The root file starts at offset 0: errors about the whole document are on its line 1.
        Ok(Self {
            sources,
            root: Spanned::new(0..0, root),
            disabled,
        })
    }
}
