//! From the serde structs to the typed `Manifest`: defaults, value ranges, references between
//! robots and processes, the node kinds' parameter checks, and the start order. Every error is
//! located through the merged document, by the path of the value at fault.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::time::Duration;

use interfaces::user_file::{self, MAX_USER_FILE_BYTES};
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use super::document::{entry_at, path_at};
use super::raw::{RawManifest, RawPolicy, RawProcess, RawRealtime, RawRestart, RawRobot};
use super::{
    Document, ErrorKind, KindSpec, Locations, Manifest, ManifestError, ParamsDeserializer, Process,
    Realtime, RestartPolicy, Robot, StartPose,
};

type Result<T> = std::result::Result<T, ManifestError>;

const DEFAULT_READY_TIMEOUT_S: f64 = 10.0;
const DEFAULT_MAX_RESTARTS: u32 = 3;
const DEFAULT_BACKOFF_MS: u64 = 200;
const DEFAULT_MAX_BACKOFF_MS: u64 = 5000;
/// Sub-domain names are short: the stack domain (up to 28 characters when
/// generated) and `-{domain}` must fit in a domain name (40).
pub const MAX_SUB_DOMAIN_LEN: usize = 10;

pub(super) fn manifest(
    raw: RawManifest,
    doc: &Document<'_>,
    path: &Path,
    kinds: &[KindSpec],
) -> Result<Manifest> {
    check_identifier(doc, &["name"], &raw.name, "stack name")?;
    let duration = raw
        .duration_s
        .map(|seconds| positive_duration(doc, &["duration_s"], seconds))
        .transpose()?;
    let world = raw
        .world
        .as_deref()
        .map(|world| existing_file(doc, &["world"], world, "world file"))
        .transpose()?;

    for (index, topic) in raw.external.iter().enumerate() {
        let problem = if topic.is_empty() || topic.starts_with('/') || topic.ends_with('/') {
            Some(format!("{topic:?} is not a topic name (e.g. \"r0/cmd\")"))
        } else if raw.external[..index].contains(topic) {
            Some(format!("`{topic}` is listed twice"))
        } else {
            None
        };
        if let Some(problem) = problem {
            return Err(doc.error_at_item(&["external"], index, ErrorKind::InvalidValue, problem));
        }
    }

    let mut robots = BTreeMap::new();
    for (name, robot) in &raw.robots {
        robots.insert(name.clone(), self::robot(doc, name, robot, &raw.robots)?);
    }
    check_leader_cycles(doc, &robots)?;

    if raw.process.is_empty() {
        let why = if doc.disabled.is_empty() {
            "the stack has no processes: add a [process.NAME] table".to_owned()
        } else {
            format!(
                "the stack has no processes: all are disabled ({})",
                join(doc.disabled.iter())
            )
        };
        return Err(doc.error(&["process"], ErrorKind::InvalidValue, why));
    }
    let mut processes = BTreeMap::new();
    for (name, process) in &raw.process {
        let checked = self::process(doc, name, process, &raw, kinds)?;
        processes.insert(name.clone(), checked);
    }
    let processes = start_order(doc, processes)?;
    let mut locations = Locations::default();
    locations.record(doc.sources, &mut Vec::new(), doc.root.get_ref());

    Ok(Manifest {
        name: raw.name,
        path: path.to_path_buf(),
        mode: raw.mode.unwrap_or_default(),
        seed: raw.seed.unwrap_or(0),
        duration,
        world,
        external: raw.external,
        robots,
        processes,
        locations,
    })
}

fn robot(
    doc: &Document<'_>,
    name: &str,
    raw: &RawRobot,
    all: &BTreeMap<String, RawRobot>,
) -> Result<Robot> {
    check_identifier(doc, &["robots", name], name, "robot name")?;
    let urdf = raw
        .urdf
        .as_deref()
        .map(|urdf| existing_file(doc, &["robots", name, "urdf"], urdf, "URDF file"))
        .transpose()?;
    let mut start = StartPose::default();
    if let Some(raw_start) = &raw.start {
        for (field, value, slot) in [
            ("x_m", raw_start.x_m, &mut start.x_m),
            ("y_m", raw_start.y_m, &mut start.y_m),
            ("theta_deg", raw_start.theta_deg, &mut start.theta_deg),
        ] {
            if let Some(value) = value {
                if !value.is_finite() {
                    return Err(doc.error(
                        &["robots", name, "start", field],
                        ErrorKind::InvalidValue,
                        format!("must be a finite number, got {value}"),
                    ));
                }
                *slot = value;
            }
        }
    }
    if let Some(leader) = &raw.leader {
        let path = ["robots", name, "leader"];
        if leader == name {
            return Err(doc.error(
                &path,
                ErrorKind::InvalidValue,
                "a robot cannot follow itself",
            ));
        }
        if !all.contains_key(leader) {
            return Err(doc.error(
                &path,
                ErrorKind::UnknownRobot,
                format!("unknown robot `{leader}` (robots: {})", join(all.keys())),
            ));
        }
    }
    Ok(Robot {
        urdf,
        start,
        role: raw.role.unwrap_or_default(),
        leader: raw.leader.clone(),
    })
}

/// Followers must lead back to a robot that follows no one.
fn check_leader_cycles(doc: &Document<'_>, robots: &BTreeMap<String, Robot>) -> Result<()> {
    for start in robots.keys() {
        let mut chain: Vec<&str> = Vec::new();
        let mut current = Some(start.as_str());
        while let Some(name) = current {
            if let Some(at) = chain.iter().position(|seen| *seen == name) {
                let cycle = rotate_to_smallest(&chain[at..]);
                let first = cycle.first().copied().unwrap_or(name);
                return Err(doc.error(
                    &["robots", first, "leader"],
                    ErrorKind::InvalidValue,
                    format!(
                        "leader cycle: {} -> {first} (each follows the next)",
                        cycle.join(" -> ")
                    ),
                ));
            }
            chain.push(name);
            current = robots.get(name).and_then(|robot| robot.leader.as_deref());
        }
    }
    Ok(())
}

fn process(
    doc: &Document<'_>,
    name: &str,
    raw: &RawProcess,
    manifest: &RawManifest,
    kinds: &[KindSpec],
) -> Result<Process> {
    check_identifier(doc, &["process", name], name, "process name")?;

    let Some(kind) = kinds.iter().find(|kind| kind.name == raw.kind) else {
        let mut known: Vec<&str> = kinds.iter().map(|kind| kind.name).collect();
        known.sort_unstable();
        return Err(doc.error(
            &["process", name, "kind"],
            ErrorKind::UnknownKind,
            format!(
                "unknown node kind `{}` (known kinds: {})",
                raw.kind,
                known.join(", ")
            ),
        ));
    };

    if let Some(robot) = &raw.robot
        && !manifest.robots.contains_key(robot)
    {
        let known = if manifest.robots.is_empty() {
            "there is no [robots.NAME] table".to_owned()
        } else {
            format!("robots: {}", join(manifest.robots.keys()))
        };
        return Err(doc.error(
            &["process", name, "robot"],
            ErrorKind::UnknownRobot,
            format!("unknown robot `{robot}` ({known})"),
        ));
    }

    let after_path = ["process", name, "after"];
    for (index, dependency) in raw.after.iter().enumerate() {
        let error = |kind, message: String| doc.error_at_item(&after_path, index, kind, message);
        if dependency == name {
            return Err(error(
                ErrorKind::DependencyCycle,
                format!(
                    "dependency cycle in `after`: {name} -> {name} (a process cannot wait for itself)"
                ),
            ));
        }
        if raw.after[..index].contains(dependency) {
            return Err(error(
                ErrorKind::InvalidValue,
                format!("`{dependency}` is listed twice"),
            ));
        }
        if doc.disabled.contains(dependency) {
            return Err(error(
                ErrorKind::UnknownProcess,
                format!("process `{dependency}` is disabled (enabled = false)"),
            ));
        }
        if !manifest.process.contains_key(dependency) {
            return Err(error(
                ErrorKind::UnknownProcess,
                format!(
                    "unknown process `{dependency}` (processes: {})",
                    join(manifest.process.keys())
                ),
            ));
        }
    }

    let ready_timeout = positive_duration(
        doc,
        &["process", name, "ready_timeout_s"],
        raw.ready_timeout_s.unwrap_or(DEFAULT_READY_TIMEOUT_S),
    )?;
    let restart = restart_policy(doc, name, raw.restart.as_ref())?;
    let realtime = raw
        .realtime
        .as_ref()
        .map(|realtime| realtime_settings(doc, name, realtime))
        .transpose()?;
    check_params(doc, name, kind)?;
    if let Some(domain) = &raw.domain {
        let valid = !domain.is_empty()
            && domain.len() <= MAX_SUB_DOMAIN_LEN
            && domain
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-');
        if !valid {
            return Err(doc.error(
                &["process", name, "domain"],
                ErrorKind::InvalidValue,
                format!(
                    "domain {domain:?}: use 1 to {MAX_SUB_DOMAIN_LEN} ASCII letters, digits or '-'"
                ),
            ));
        }
    }

    Ok(Process {
        name: name.to_owned(),
        kind: raw.kind.clone(),
        robot: raw.robot.clone(),
        domain: raw.domain.clone(),
        after: raw.after.clone(),
        required: raw.required.unwrap_or(true),
        ends_stack: raw.ends_stack.unwrap_or(false),
        ready_timeout,
        restart,
        realtime,
        params: raw.params.clone().unwrap_or_default(),
    })
}

fn restart_policy(
    doc: &Document<'_>,
    name: &str,
    raw: Option<&RawRestart>,
) -> Result<RestartPolicy> {
    let Some(raw) = raw else {
        return Ok(RestartPolicy::Never);
    };
    let path = |field| ["process", name, "restart", field];
    match raw.policy {
        None | Some(RawPolicy::Never) => {
            let fields = [
                ("max_restarts", raw.max_restarts.is_some()),
                ("backoff_ms", raw.backoff_ms.is_some()),
                ("max_backoff_ms", raw.max_backoff_ms.is_some()),
            ];
            if let Some((field, _)) = fields.iter().find(|(_, given)| *given) {
                let policy = if raw.policy.is_some() {
                    "is"
                } else {
                    "defaults to"
                };
                return Err(doc.error(
                    &path(field),
                    ErrorKind::InvalidValue,
                    format!("`{field}` has no effect: the policy {policy} \"never\" (set policy = \"on-failure\")"),
                ));
            }
            Ok(RestartPolicy::Never)
        }
        Some(RawPolicy::OnFailure) => {
            let max_restarts = raw.max_restarts.unwrap_or(DEFAULT_MAX_RESTARTS);
            if max_restarts == 0 {
                return Err(doc.error(
                    &path("max_restarts"),
                    ErrorKind::InvalidValue,
                    "must be at least 1 (for no restarts, set policy = \"never\")",
                ));
            }
            let backoff_ms = raw.backoff_ms.unwrap_or(DEFAULT_BACKOFF_MS);
            if backoff_ms == 0 {
                return Err(doc.error(
                    &path("backoff_ms"),
                    ErrorKind::InvalidValue,
                    "must be at least 1 ms",
                ));
            }
            // The default cap never undercuts a longer first back-off.
            let max_backoff_ms = raw
                .max_backoff_ms
                .unwrap_or(DEFAULT_MAX_BACKOFF_MS.max(backoff_ms));
            if max_backoff_ms < backoff_ms {
                return Err(doc.error(
                    &path("max_backoff_ms"),
                    ErrorKind::InvalidValue,
                    format!("must be at least backoff_ms ({backoff_ms}), got {max_backoff_ms}"),
                ));
            }
            Ok(RestartPolicy::OnFailure {
                max_restarts,
                backoff: Duration::from_millis(backoff_ms),
                max_backoff: Duration::from_millis(max_backoff_ms),
            })
        }
    }
}

fn realtime_settings(doc: &Document<'_>, name: &str, raw: &RawRealtime) -> Result<Realtime> {
    if let Some(priority) = raw.priority
        && !(1..=99).contains(&priority)
    {
        return Err(doc.error(
            &["process", name, "realtime", "priority"],
            ErrorKind::InvalidValue,
            format!("must be in 1..=99 (a SCHED_FIFO priority), got {priority}"),
        ));
    }
    for (index, cpu) in raw.cpus.iter().enumerate() {
        if raw.cpus[..index].contains(cpu) {
            return Err(doc.error_at_item(
                &["process", name, "realtime", "cpus"],
                index,
                ErrorKind::InvalidValue,
                format!("CPU {cpu} is listed twice"),
            ));
        }
    }
    Ok(Realtime {
        priority: raw.priority,
        cpus: raw.cpus.clone(),
        lock_memory: raw.lock_memory.unwrap_or(false),
    })
}

/// Runs the node kind's own check on the spanned `params` table (an empty one if absent).
fn check_params(doc: &Document<'_>, name: &str, kind: &KindSpec) -> Result<()> {
    let params_path = ["process", name, "params"];
    let params = match entry_at(&doc.root, &params_path) {
        Some(params) => params.clone(),
        None => {
            let span = entry_at(&doc.root, &["process", name]).map_or(0..0, Spanned::span);
            Spanned::new(span, DeValue::Table(DeTable::new()))
        }
    };
    (kind.check_params)(ParamsDeserializer::from(params))
        .map_err(|error| doc.serde_error(&error, Some((kind.name, &params_path))))
}

/// Topological order by `after` (Kahn's algorithm), taking the smallest ready name each step.
fn start_order(
    doc: &Document<'_>,
    mut processes: BTreeMap<String, Process>,
) -> Result<Vec<Process>> {
    let mut waiting_on: BTreeMap<String, usize> = BTreeMap::new();
    let mut dependents: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for process in processes.values() {
        waiting_on.insert(process.name.clone(), process.after.len());
        for dependency in &process.after {
            dependents
                .entry(dependency.clone())
                .or_default()
                .push(process.name.clone());
        }
    }
    let mut ready: BTreeSet<String> = waiting_on
        .iter()
        .filter(|(_, count)| **count == 0)
        .map(|(name, _)| name.clone())
        .collect();
    let mut order = Vec::with_capacity(processes.len());
    while let Some(name) = ready.pop_first() {
        for dependent in dependents.get(&name).into_iter().flatten() {
            if let Some(count) = waiting_on.get_mut(dependent) {
                *count -= 1;
                if *count == 0 {
                    ready.insert(dependent.clone());
                }
            }
        }
        waiting_on.remove(&name);
        if let Some(process) = processes.remove(&name) {
            order.push(process);
        }
    }
    if processes.is_empty() {
        return Ok(order);
    }
    Err(cycle_error(doc, &processes))
}

/// Names one cycle among processes that could not be ordered (each still waits for another
/// of them, so following the first such wait from any of them must come back round).
fn cycle_error(doc: &Document<'_>, stuck: &BTreeMap<String, Process>) -> ManifestError {
    let next_of = |name: &str| {
        stuck
            .get(name)
            .and_then(|process| {
                process
                    .after
                    .iter()
                    .find(|dependency| stuck.contains_key(*dependency))
            })
            .map(String::as_str)
    };
    let mut chain: Vec<&str> = Vec::new();
    let mut current = stuck.keys().next().map(String::as_str);
    while let Some(name) = current {
        if let Some(at) = chain.iter().position(|seen| *seen == name) {
            let cycle = rotate_to_smallest(&chain[at..]);
            let first = cycle.first().copied().unwrap_or(name);
            let second = cycle.get(1).copied().unwrap_or(first);
            let index = stuck
                .get(first)
                .and_then(|process| process.after.iter().position(|d| d == second))
                .unwrap_or(0);
            return doc.error_at_item(
                &["process", first, "after"],
                index,
                ErrorKind::DependencyCycle,
                format!(
                    "dependency cycle in `after`: {} -> {first} (each waits for the next)",
                    cycle.join(" -> ")
                ),
            );
        }
        chain.push(name);
        current = next_of(name);
    }
    doc.error(
        &["process"],
        ErrorKind::DependencyCycle,
        "dependency cycle in `after`",
    )
}

fn rotate_to_smallest<'n>(cycle: &[&'n str]) -> Vec<&'n str> {
    let start = cycle
        .iter()
        .enumerate()
        .min_by_key(|(_, name)| **name)
        .map_or(0, |(index, _)| index);
    cycle[start..]
        .iter()
        .chain(&cycle[..start])
        .copied()
        .collect()
}

/// Names become topic namespaces, log prefixes and file names: keep them plain.
fn check_identifier(doc: &Document<'_>, path: &[&str], name: &str, what: &str) -> Result<()> {
    let plain = !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-');
    if plain {
        Ok(())
    } else {
        Err(doc.error(
            path,
            ErrorKind::InvalidValue,
            format!("invalid {what} `{name}`: use lowercase letters, digits, `_` and `-`"),
        ))
    }
}

fn positive_duration(doc: &Document<'_>, path: &[&str], seconds: f64) -> Result<Duration> {
    let invalid = |message: String| doc.error(path, ErrorKind::InvalidValue, message);
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(invalid(format!(
            "must be a positive number of seconds, got {seconds}"
        )));
    }
    Duration::try_from_secs_f64(seconds).map_err(|_| invalid(format!("{seconds} s is too long")))
}

/// Resolves a path written in a manifest against the file it is written in, and requires it to
/// be a file that can be read: a regular file under the size cap (a device, a FIFO or a
/// directory is said to be one, not "not found"). Checked on its metadata only: nothing is
/// opened here.
fn existing_file(doc: &Document<'_>, path: &[&str], written: &str, what: &str) -> Result<PathBuf> {
    let resolved = doc.base_dir_of(path).join(written);
    match user_file::check(&resolved, MAX_USER_FILE_BYTES) {
        Ok(_) => Ok(resolved),
        Err(error) => {
            let message = match error.kind {
                user_file::UserFileErrorKind::NotFound => format!(
                    "{what} `{written}` not found (looked for {})",
                    resolved.display()
                ),
                _ => format!(
                    "{what} `{written}` ({}) {}",
                    resolved.display(),
                    error.reason()
                ),
            };
            Err(doc.error(path, ErrorKind::InvalidValue, message))
        }
    }
}

fn join<'s>(names: impl Iterator<Item = &'s String>) -> String {
    names.map(String::as_str).collect::<Vec<_>>().join(", ")
}

impl Document<'_> {
    /// The shared offset of the value at `path`, or of the nearest enclosing one that exists.
    fn offset_of(&self, path: &[&str]) -> usize {
        (1..=path.len())
            .rev()
            .find_map(|len| entry_at(&self.root, &path[..len]))
            .map_or(self.root.span().start, |value| value.span().start)
    }

    /// An error about the value at `path`, reported where that value is written.
    fn error(&self, path: &[&str], kind: ErrorKind, message: impl Into<String>) -> ManifestError {
        self.sources
            .error_at(self.offset_of(path), path.join("."), kind, message)
    }

    /// An error about one element of the array at `path`, reported at that element.
    fn error_at_item(
        &self,
        path: &[&str],
        index: usize,
        kind: ErrorKind,
        message: impl Into<String>,
    ) -> ManifestError {
        let offset = match entry_at(&self.root, path).map(Spanned::get_ref) {
            Some(DeValue::Array(items)) => items.get(index).map(|item| item.span().start),
            _ => None,
        }
        .unwrap_or_else(|| self.offset_of(path));
        self.sources.error_at(offset, path.join("."), kind, message)
    }

    fn base_dir_of(&self, path: &[&str]) -> PathBuf {
        self.sources.base_dir_of(self.offset_of(path))
    }

    /// A serde error (from the typed stage, or from a node kind's `params` check when `params`
    /// is `Some((kind, path of the params table))`), located by its span.
    pub(super) fn serde_error(
        &self,
        error: &toml::de::Error,
        params: Option<(&str, &[&str])>,
    ) -> ManifestError {
        let span = match error.span() {
            Some(span) => span,
            // A check the node ran after deserializing (a range, say) has no span: report it
            // at the params table (or the process, if it has none), not at the document.
            None => match params {
                Some((_, params_path)) => {
                    let offset = self.offset_of(params_path);
                    offset..offset
                }
                None => self.root.span(),
            },
        };
        let mut path = if span == self.root.span() {
            Vec::new()
        } else {
            path_at(self.root.get_ref(), span.start)
        };
        let described = describe(error.message());
        if described.names_a_key {
            // The message names the key; the location names the table it is in.
            path.pop();
        }
        let (kind, message) = match params {
            None => (described.kind, described.message),
            Some((kind_name, params_path)) => {
                let inside = path.len() >= params_path.len()
                    && path
                        .iter()
                        .zip(params_path)
                        .all(|(have, want)| have == want);
                if !inside {
                    path = params_path.iter().map(|s| (*s).to_owned()).collect();
                }
                (
                    ErrorKind::InvalidParams,
                    format!("invalid `{kind_name}` params: {}", described.message),
                )
            }
        };
        self.sources
            .error_at(span.start, path.join("."), kind, message)
    }
}

struct Described {
    kind: ErrorKind,
    message: String,
    /// The message names the offending key itself (unknown key), not just what is wrong.
    names_a_key: bool,
}

/// Rephrases serde's messages in the manifest's words ("key", not "field").
fn describe(message: &str) -> Described {
    let message = message.trim().replace('\n', "; ");
    let plain = |kind, message: String| Described {
        kind,
        message,
        names_a_key: false,
    };
    if let Some(rest) = message.strip_prefix("unknown field ") {
        let (key, expected) = rest.split_once(", ").unwrap_or((rest, ""));
        let expected = expected.replace('`', "");
        let hint = match expected.as_str() {
            "" => String::new(),
            "there are no fields" => " (this table takes no keys)".to_owned(),
            _ => format!(" ({expected})"),
        };
        return Described {
            kind: ErrorKind::UnknownKey,
            message: format!("unknown key {key}{hint}"),
            names_a_key: true,
        };
    }
    if let Some(rest) = message.strip_prefix("missing field ") {
        return plain(
            ErrorKind::MissingKey,
            format!("missing required key {rest}"),
        );
    }
    if let Some(rest) = message.strip_prefix("invalid type: ") {
        let rest = rest
            .replace("expected a sequence", "expected an array")
            .replace("expected a map", "expected a table");
        return plain(ErrorKind::WrongType, format!("wrong type: found {rest}"));
    }
    if let Some(rest) = message.strip_prefix("unknown variant ") {
        let (value, expected) = rest.split_once(", ").unwrap_or((rest, ""));
        let expected = expected.replace('`', "\"");
        return plain(
            ErrorKind::InvalidValue,
            format!("unknown value {value} ({expected})"),
        );
    }
    plain(ErrorKind::InvalidValue, message)
}
