//! Launch manifests: a TOML file (plus the files it includes, plus `--set` overrides) turned
//! into one validated, typed [`Manifest`], or into one [`ManifestError`] that names the file,
//! the line and the key at fault (docs/architecture.md §5).
//!
//! ```toml
//! name = "demo"                 # required, [a-z0-9_-]+
//! mode = "realtime"             # "realtime" (default) | "lockstep"
//! seed = 7                      # default 0
//! duration_s = 3.0              # optional: the stack ends by itself after this long
//! include = "common.toml"       # optional, relative to this file; this file overrides it
//! world = "worlds/ch5.toml"     # optional, relative to this file, must exist
//! external = ["r0/cmd"]         # optional: topics published from outside the manifest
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
//!
//! Every file a manifest names (the root, its includes, the world, the URDFs) must be a
//! regular file of at most 16 MiB (`interfaces::user_file`): `include = "/dev/zero"`, a
//! FIFO or a directory is refused as what it is, never read or waited on. A manifest that is
//! not UTF-8 is refused at the line of its first invalid byte.
//!
//! What can only be checked once the whole stack is known (a process's needs of the others,
//! the topic graph of `stack.rs`) is checked after loading; the [`Manifest`] keeps where
//! each table and key was written ([`Locations`]), so those errors too name the file, the
//! line and the key. What a message echoes of the user's text is clipped (a megabyte-long
//! name is shown by its start and its length).

mod document;
mod error;
mod raw;
pub mod stack;
mod validate;

#[cfg(test)]
mod tests;

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

use interfaces::user_file::{self, MAX_USER_FILE_BYTES};
use std::time::Duration;

use serde::Deserialize;
use serde::de::DeserializeOwned;
use toml::Spanned;
use toml::de::DeTable;

use document::{SourceLabel, Sources};
pub use error::{ErrorKind, ManifestError, Origin, chain_text};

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
    /// Topics something outside the manifest publishes in the stack's domain (a test or a
    /// tool driving the stack, `echelon replay`): the topic graph counts them as produced.
    pub external: Vec<String>,
    pub robots: BTreeMap<String, Robot>,
    /// In a valid start order: every process after those in its `after`; ties by name.
    pub processes: Vec<Process>,
    /// Where each table and key was written, for errors found after loading.
    pub locations: Locations,
}

/// Where each table and key of a loaded manifest was written (file and line, and the
/// `include` line that brought the file in), so that a check made after loading (a
/// process's needs of the whole stack, the topic graph) still reports the line at fault.
///
/// Never part of a manifest's identity: the same stack written in other files, or
/// re-read from [`Manifest::to_toml_string`], is the same stack, so `==` ignores it.
#[derive(Debug, Clone, Default)]
pub struct Locations {
    by_path: BTreeMap<Vec<String>, Location>,
}

/// Where a value is written, and the `include` line (file, line) that brought its file in.
type Location = (Origin, Option<(PathBuf, usize)>);

impl PartialEq for Locations {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl Locations {
    /// Records every table and key of `table` below `prefix` (array items are located
    /// at their array).
    fn record(&mut self, sources: &Sources, prefix: &mut Vec<String>, table: &DeTable<'_>) {
        for (key, value) in table.iter() {
            prefix.push(key.get_ref().to_string());
            self.by_path
                .insert(prefix.clone(), sources.location_of(value.span().start));
            if let toml::de::DeValue::Table(inner) = value.get_ref() {
                self.record(sources, prefix, inner);
            }
            prefix.pop();
        }
    }
}

impl Manifest {
    /// An error about the value at `path` (e.g. `["process", "sim", "restart"]`), at the
    /// line it is written on, or at the nearest enclosing table that is written somewhere
    /// (the file alone if none is: a manifest built in code).
    pub fn error_at(
        &self,
        path: &[&str],
        kind: ErrorKind,
        message: impl Into<String>,
    ) -> ManifestError {
        let found = (1..=path.len()).rev().find_map(|len| {
            let key: Vec<String> = path[..len].iter().map(|s| (*s).to_owned()).collect();
            self.locations.by_path.get(&key)
        });
        let (origin, included_from) = match found {
            Some((origin, included_from)) => (origin.clone(), included_from.clone()),
            None => (Origin::File(self.path.clone()), None),
        };
        ManifestError {
            origin,
            key: path.join("."),
            kind,
            message: message.into(),
            included_from,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Every node runs on its own clock and trigger, as on the robot.
    #[default]
    Realtime,
    /// The simulator steps the stack and waits for every node each step (docs/architecture.md §3).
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
    /// and meet the rest of the stack through bridges (docs/architecture.md §9). `None`:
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
        if !self.external.is_empty() {
            text.push_str(&format!(
                "external = {}\n",
                Value::from(self.external.clone())
            ));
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
///
/// Every file (the root, its includes) is read through [`user_file`]: a regular file of at
/// most [`MAX_USER_FILE_BYTES`], so that `include = "/dev/zero"` or a FIFO is an error, not
/// a hang.
pub fn load(path: &Path, sets: &[String], kinds: &[KindSpec]) -> Result<Manifest, ManifestError> {
    let bytes =
        user_file::read_bytes(path, MAX_USER_FILE_BYTES).map_err(|error| ManifestError {
            origin: Origin::File(path.to_path_buf()),
            key: String::new(),
            kind: ErrorKind::Io,
            message: format!("cannot read the manifest: it {}", error.reason()),
            included_from: None,
        })?;
    load_bytes(path, bytes, sets, kinds)
}

/// As [`load`], for a root manifest whose bytes are already at hand (fuzzing): text that is
/// not UTF-8 is refused at the line of its first invalid byte.
pub fn load_bytes(
    path: &Path,
    bytes: Vec<u8>,
    sets: &[String],
    kinds: &[KindSpec],
) -> Result<Manifest, ManifestError> {
    let text = user_file::text(path, bytes).map_err(|error| encoding_error(&error, None))?;
    load_str(path, text, sets, kinds)
}

/// A manifest file that is not UTF-8, at the line of the first invalid byte.
fn encoding_error(
    error: &user_file::UserFileError,
    included_from: Option<(PathBuf, usize)>,
) -> ManifestError {
    ManifestError {
        origin: Origin::Line {
            file: error.path.clone(),
            line: error.line().unwrap_or(1),
        },
        key: String::new(),
        kind: ErrorKind::Syntax,
        message: format!("the manifest {}", error.reason()),
        included_from,
    }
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
        let included_text = user_file::read_bytes(&target, MAX_USER_FILE_BYTES)
            .and_then(|bytes| user_file::text(&target, bytes))
            .map_err(|error| {
                if error.line().is_some() {
                    let (file, line) = sources.file_line(index, span.start);
                    return encoding_error(&error, file.map(|file| (file, line)));
                }
                sources.error_in(
                    index,
                    span.start,
                    "include",
                    ErrorKind::Include,
                    format!(
                        "cannot read the included file {}: it {}",
                        target.display(),
                        error.reason()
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
