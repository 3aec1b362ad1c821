//! The stack as a graph of topics, checked before anything starts: what `check` and
//! `launch` refuse although every process is valid on its own.
//!
//! Each node kind declares, for a process's params and robot, the topics it publishes and
//! subscribes to, and how it needs each input ([`Ports`], built by the registry next to the
//! kind). From those declarations, per iceoryx2 domain (the stack's and each `domain = "…"`
//! sub-domain):
//!
//! - **Lockstep must be able to step.** Only the simulator advances stack time in lockstep;
//!   a lockstep stack without one never reaches `duration_s` and never ends.
//! - **Every input a lockstep stage waits for has a producer in its domain.** A stage that
//!   waits for an input nobody publishes makes every step wait out a deadline (the stack
//!   crawls at about a step a second) or never runs. A topic a bridge imports counts as
//!   produced only if the bridge it names exports it and has a producer of its own
//!   (followed through any chain of bridges); a bridge that is not in this manifest
//!   (another computer's) is trusted, and so is a topic the manifest lists in `external`
//!   (a test or a tool that drives the stack). An input that is only sampled, and any
//!   missing input in real time, is a warning: the consumer then stops its robot by its own
//!   deadline.
//! - **One topic, one type.** Processes that open one topic with different message types or
//!   limits cannot meet on it (iceoryx2 refuses the second).
//! - **Limits.** Each topic's publishers, subscribers and nodes within its `Qos` limits,
//!   instead of the process beyond them failing at start-up.
//! - **Shared memory.** [`shared_memory_bytes`] against what `/dev/shm` has free: a node
//!   that touches shared memory the tmpfs cannot back dies of SIGBUS.

use std::collections::{BTreeMap, BTreeSet};

use interfaces::topic::TopicSpec;

use super::{ErrorKind, Manifest, ManifestError, Mode};

/// How a process uses one of its inputs, which says what follows when nothing in its
/// domain publishes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// In lockstep, waited for every tick: the process's trigger, or an input of the tick
    /// read by its stamp. Without a producer a lockstep stack crawls or never steps.
    Waits,
    /// Read when it is there; without a producer the input is always stale, and the
    /// process stops its robot by its own deadline.
    Samples,
    /// Whatever comes is taken, and nothing is missing if nothing comes (the recorder, a
    /// bridge's exports, the simulator's commands of robots it does not wait for).
    Observes,
}

/// One input of a process.
#[derive(Debug, Clone, PartialEq)]
pub struct Input {
    pub topic: TopicSpec,
    pub need: Need,
    /// Its queue depth (samples of each publisher it can hold unread).
    pub buffer: usize,
}

/// One process's ports, as its node kind declares them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ports {
    pub publishes: Vec<TopicSpec>,
    pub subscribes: Vec<Input>,
    /// The process advances stack time in lockstep (the simulator).
    pub steps_lockstep: bool,
    /// For a bridge: its name among bridges, and what it carries.
    pub bridge: Option<BridgeEnds>,
}

/// What a bridge carries: it subscribes to its exports (with the longest queue a topic
/// allows) and publishes its imports (while the exporting bridge offers them, i.e. while
/// that one has a producer).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BridgeEnds {
    pub name: String,
    pub exports: Vec<TopicSpec>,
    /// By the name of the bridge that exports them.
    pub imports: Vec<(String, TopicSpec)>,
}

impl Ports {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn publish(mut self, topic: TopicSpec) -> Self {
        self.publishes.push(topic);
        self
    }

    /// An input with the topic's ordinary queue.
    pub fn subscribe(self, topic: TopicSpec, need: Need) -> Self {
        let buffer = topic.qos.buffer;
        self.subscribe_buffered(topic, need, buffer)
    }

    /// An input with a queue of `buffer` samples.
    pub fn subscribe_buffered(mut self, topic: TopicSpec, need: Need, buffer: usize) -> Self {
        self.subscribes.push(Input {
            topic,
            need,
            buffer,
        });
        self
    }

    /// Every port this process opens, as (topic, `None` for a publisher or the queue depth
    /// of a subscriber). A bridge's imports are publishers, its exports subscribers.
    pub fn opened(&self) -> impl Iterator<Item = (&TopicSpec, Option<usize>)> {
        let bridge = self.bridge.iter();
        self.publishes
            .iter()
            .map(|t| (t, None))
            .chain(
                bridge
                    .clone()
                    .flat_map(|b| b.imports.iter().map(|(_, t)| (t, None))),
            )
            .chain(self.subscribes.iter().map(|i| (&i.topic, Some(i.buffer))))
            .chain(bridge.flat_map(|b| b.exports.iter().map(|t| (t, Some(t.service_buffer())))))
    }
}

/// A process as the graph sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Node<'m> {
    pub process: &'m str,
    /// The sub-domain it joins; `None` for the stack's own domain.
    pub domain: Option<&'m str>,
    pub ports: Ports,
}

/// Who opens one topic in one domain.
#[derive(Debug, Default)]
struct Endpoints<'n> {
    /// The first opener's view of the topic, which every other must share.
    spec: Option<(&'n TopicSpec, &'n str)>,
    publishers: Vec<&'n str>,
    subscribers: Vec<&'n str>,
    /// The queue depth of each subscriber.
    buffers: Vec<usize>,
    nodes: BTreeSet<&'n str>,
}

type Graph<'n> = BTreeMap<(Option<&'n str>, &'n str), Endpoints<'n>>;

fn graph<'n>(nodes: &'n [Node<'n>]) -> Graph<'n> {
    let mut graph: Graph<'n> = BTreeMap::new();
    for node in nodes {
        for (topic, buffer) in node.ports.opened() {
            let ends = graph.entry((node.domain, topic.name.as_str())).or_default();
            ends.spec.get_or_insert((topic, node.process));
            match buffer {
                None => ends.publishers.push(node.process),
                Some(buffer) => {
                    ends.subscribers.push(node.process);
                    ends.buffers.push(buffer);
                }
            }
            ends.nodes.insert(node.process);
        }
    }
    graph
}

fn domain_words(domain: Option<&str>) -> String {
    match domain {
        None => "the stack's domain".to_owned(),
        Some(domain) => format!("domain `{domain}`"),
    }
}

/// Up to eight names, and how many more.
fn some_names<'a>(names: impl IntoIterator<Item = &'a str>) -> String {
    let names: Vec<&str> = names.into_iter().collect();
    let shown = names.iter().take(8).copied().collect::<Vec<_>>().join(", ");
    match names.len() {
        0..=8 => shown,
        n => format!("{shown} and {} more", n - 8),
    }
}

/// Checks the graph of `nodes` (every process of `manifest`, in its start order). Returns
/// the warnings (an input only sampled, or missing in real time, has no producer), or the
/// first error.
pub fn check(manifest: &Manifest, nodes: &[Node<'_>]) -> Result<Vec<ManifestError>, ManifestError> {
    let lockstep = manifest.mode == Mode::Lockstep;
    if lockstep && !nodes.iter().any(|node| node.ports.steps_lockstep) {
        return Err(manifest.error_at(
            &["mode"],
            ErrorKind::Stack,
            "a lockstep stack needs a simulator (a `kind = \"sim\"` process): in lockstep only \
             the simulator advances stack time, so without one the stack never steps and \
             never ends (use mode = \"realtime\" for a stack without a simulator)",
        ));
    }
    let graph = graph(nodes);
    check_types(manifest, &graph, nodes)?;
    check_limits(manifest, &graph)?;

    let produced = produced(manifest, nodes);
    let mut warnings = Vec::new();
    for node in nodes {
        for Input { topic, need, .. } in &node.ports.subscribes {
            let name = topic.name.as_str();
            if *need == Need::Observes || produced.contains(&(node.domain, name)) {
                continue;
            }
            let elsewhere: Vec<String> = graph
                .iter()
                .filter(|((domain, t), ends)| {
                    *t == name && *domain != node.domain && !ends.publishers.is_empty()
                })
                .map(|((domain, _), ends)| {
                    format!(
                        "{} publishes it in {}",
                        some_names(ends.publishers.iter().copied()),
                        domain_words(*domain)
                    )
                })
                .collect();
            let hint = if elsewhere.is_empty() {
                " (list it in `external` if something outside the manifest publishes it)".to_owned()
            } else {
                format!(
                    " ({}: bridge it, or move the process there)",
                    elsewhere.join("; ")
                )
            };
            let here = domain_words(node.domain);
            let path = ["process", node.process];
            if lockstep && *need == Need::Waits {
                return Err(manifest.error_at(
                    &path,
                    ErrorKind::Stack,
                    format!(
                        "in lockstep this process waits every tick for `{name}`, which nothing in \
                         {here} publishes{hint}: every step would wait out its deadline, or the \
                         stack would never step"
                    ),
                ));
            }
            warnings.push(manifest.error_at(
                &path,
                ErrorKind::Stack,
                format!(
                    "nothing in {here} publishes `{name}`, an input of this process{hint}: it \
                     will always be stale"
                ),
            ));
        }
    }
    Ok(warnings)
}

/// Processes that meet on a topic must agree on its type, size and limits.
fn check_types(
    manifest: &Manifest,
    graph: &Graph<'_>,
    nodes: &[Node<'_>],
) -> Result<(), ManifestError> {
    for node in nodes {
        for (topic, _) in node.ports.opened() {
            let Some((first, by)) = graph
                .get(&(node.domain, topic.name.as_str()))
                .and_then(|ends| ends.spec)
            else {
                continue;
            };
            if first.type_name != topic.type_name || first.payload_size != topic.payload_size {
                return Err(manifest.error_at(
                    &["process", node.process],
                    ErrorKind::Stack,
                    format!(
                        "this process opens `{}` as {} ({} bytes), {by} as {} ({} bytes): a topic \
                         has one message type",
                        topic.name,
                        topic.type_name,
                        topic.payload_size,
                        first.type_name,
                        first.payload_size
                    ),
                ));
            }
            if first.qos != topic.qos {
                return Err(manifest.error_at(
                    &["process", node.process],
                    ErrorKind::Stack,
                    format!(
                        "this process opens `{}` with other limits than {by} ({:?} against \
                         {:?}): a topic has one set of limits",
                        topic.name, topic.qos, first.qos
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Publishers, subscribers and nodes of each topic within its limits: the process that
/// would open one port too many is named.
fn check_limits(manifest: &Manifest, graph: &Graph<'_>) -> Result<(), ManifestError> {
    for ((domain, name), ends) in graph {
        let Some((spec, _)) = ends.spec else {
            continue;
        };
        let nodes: Vec<&str> = ends.nodes.iter().copied().collect();
        for (what, openers, max) in [
            ("publishers", &ends.publishers, spec.qos.max_publishers),
            ("subscribers", &ends.subscribers, spec.qos.max_subscribers),
            ("processes", &nodes, spec.qos.max_nodes),
        ] {
            if openers.len() <= max {
                continue;
            }
            let beyond = openers.get(max).copied().unwrap_or_default();
            return Err(manifest.error_at(
                &["process", beyond],
                ErrorKind::Limit,
                format!(
                    "`{name}` would have {} {what} in {} ({}), and a topic takes at most {max} \
                     (its limits are fixed with the topic, in interfaces::topic): this process \
                     could not open it",
                    openers.len(),
                    domain_words(*domain),
                    some_names(openers.iter().copied()),
                ),
            ));
        }
    }
    Ok(())
}

/// The (domain, topic) pairs that something really produces: a publisher that is not a
/// bridge's import, a topic the manifest says is published from outside (`external`, in the
/// stack's domain), or an import whose exporting bridge exports the topic from a domain
/// where it is produced (or a bridge not in this manifest).
fn produced<'n>(
    manifest: &'n Manifest,
    nodes: &'n [Node<'n>],
) -> BTreeSet<(Option<&'n str>, &'n str)> {
    let mut produced: BTreeSet<(Option<&str>, &str)> = nodes
        .iter()
        .flat_map(|node| {
            node.ports
                .publishes
                .iter()
                .map(move |t| (node.domain, t.name.as_str()))
        })
        .chain(manifest.external.iter().map(|t| (None, t.as_str())))
        .collect();
    let bridges: Vec<(&Node<'_>, &BridgeEnds)> = nodes
        .iter()
        .filter_map(|node| node.ports.bridge.as_ref().map(|b| (node, b)))
        .collect();
    loop {
        let mut grew = false;
        for (node, ends) in &bridges {
            for (from, topic) in &ends.imports {
                let key = (node.domain, topic.name.as_str());
                if produced.contains(&key) {
                    continue;
                }
                let mut exporters = bridges.iter().filter(|(_, b)| b.name == *from).peekable();
                let external = exporters.peek().is_none();
                let offered = exporters.any(|(exporter, b)| {
                    b.exports.iter().any(|t| t.name == topic.name)
                        && produced.contains(&(exporter.domain, topic.name.as_str()))
                });
                if external || offered {
                    produced.insert(key);
                    grew = true;
                }
            }
        }
        if !grew {
            return produced;
        }
    }
}

/// What the stack takes besides its samples, bounds measured on Table 5.1 (29 topics, 57
/// connections, 11 processes: 0.9 MiB): per topic, the dynamic configuration of its
/// publish-subscribe and event services and iceoryx2's files about it; per subscriber, its
/// connection to each publisher; per process, its node's files.
const TOPIC_BYTES: u64 = 24 * 1024;
const CONNECTION_BYTES: u64 = 8 * 1024;
const PROCESS_BYTES: u64 = 16 * 1024;

/// The shared memory the stack can come to use, in bytes, from the topics' limits and
/// payload sizes. A publisher's segment is sized for its topic's worst case but backed by
/// the tmpfs only where samples are written, and samples are reused: what it takes is at
/// most what its real subscribers can hold at once (`TopicSpec::samples_in_flight`). Plus
/// the bookkeeping of topics, connections and processes. An estimate from above: for
/// Table 5.1 it gives 7.9 MiB; the stack's files under `/dev/shm` took 5.5 MiB at the end
/// of a recorded 160 s run (their sparse segments reserve 89 MiB).
pub fn shared_memory_bytes(nodes: &[Node<'_>]) -> u64 {
    let graph = graph(nodes);
    let mut bytes: u64 = 0;
    for ends in graph.values() {
        let Some((spec, _)) = ends.spec else {
            continue;
        };
        let in_flight = spec.samples_in_flight(ends.buffers.iter().copied());
        let publishers = ends.publishers.len() as u64;
        let connections = publishers * ends.subscribers.len() as u64;
        bytes = bytes
            .saturating_add(publishers.saturating_mul(spec.pages_for(in_flight)))
            .saturating_add(connections.saturating_mul(CONNECTION_BYTES))
            .saturating_add(TOPIC_BYTES);
    }
    bytes.saturating_add(PROCESS_BYTES.saturating_mul(nodes.len() as u64))
}

/// Refuses a stack that needs more shared memory than is free.
pub fn check_shared_memory(
    manifest: &Manifest,
    needed: u64,
    free: u64,
    filesystem: &str,
) -> Result<(), ManifestError> {
    if needed <= free {
        return Ok(());
    }
    let mib = |bytes: u64| bytes as f64 / (1024.0 * 1024.0);
    Err(manifest.error_at(
        &[],
        ErrorKind::Limit,
        format!(
            "the stack needs about {:.1} MiB of shared memory and {filesystem} has {:.1} MiB \
             free: a process would die of SIGBUS when it runs out (free some, or give \
             {filesystem} more: mount -o remount,size=… {filesystem})",
            mib(needed),
            mib(free)
        ),
    ))
}

/// The graph as text, per domain and topic: its type, who publishes it and who subscribes
/// (with how each needs it). What `echelon check --graph` prints, and what the test that
/// holds the declarations to the running processes compares.
pub fn graph_text(nodes: &[Node<'_>]) -> String {
    let mut out = String::new();
    for ((domain, name), ends) in graph(nodes) {
        let type_name = ends.spec.map_or("?", |(spec, _)| spec.type_name);
        let need = |process: &str| {
            nodes
                .iter()
                .filter(|n| n.process == process && n.domain == domain)
                .flat_map(|n| n.ports.subscribes.iter())
                .find(|i| i.topic.name == name)
                .map_or("", |i| match i.need {
                    Need::Waits => " (waits)",
                    Need::Samples => " (samples)",
                    Need::Observes => "",
                })
        };
        let subscribers: Vec<String> = ends
            .subscribers
            .iter()
            .map(|p| format!("{p}{}", need(p)))
            .collect();
        out.push_str(&format!(
            "topic {} {name} {type_name}: publishers [{}] subscribers [{}]\n",
            domain.unwrap_or("-"),
            ends.publishers.join(", "),
            subscribers.join(", ")
        ));
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use std::path::Path;

    use interfaces::topic::{Qos, TopicSpec};

    use super::*;
    use crate::manifest::{KindSpec, load_str};

    #[derive(serde::Deserialize)]
    struct NoParams {}

    /// A manifest with processes `a`, `b`, … of a kind that takes no params: the graph
    /// check needs it only for its mode and its locations.
    fn manifest(mode: &str, processes: &[&str]) -> Manifest {
        let mut text = format!("name = \"g\"\nmode = \"{mode}\"\n");
        for name in processes {
            text.push_str(&format!("[process.{name}]\nkind = \"k\"\n"));
        }
        load_str(
            Path::new("g.toml"),
            text,
            &[],
            &[KindSpec::new::<NoParams>("k")],
        )
        .unwrap()
    }

    fn topic(name: &str) -> TopicSpec {
        TopicSpec {
            name: name.to_owned(),
            type_name: "T",
            qos: Qos::DEFAULT,
            payload_size: 8,
            payload_align: 8,
        }
    }

    fn node<'a>(process: &'a str, domain: Option<&'a str>, ports: Ports) -> Node<'a> {
        Node {
            process,
            domain,
            ports,
        }
    }

    fn bridge(name: &str, exports: &[&str], imports: &[(&str, &str)]) -> Ports {
        Ports {
            bridge: Some(BridgeEnds {
                name: name.to_owned(),
                exports: exports.iter().map(|t| topic(t)).collect(),
                imports: imports
                    .iter()
                    .map(|(from, t)| ((*from).to_owned(), topic(t)))
                    .collect(),
            }),
            ..Ports::new()
        }
    }

    fn sim() -> Ports {
        Ports {
            steps_lockstep: true,
            ..Ports::new().publish(topic("sim/clock"))
        }
    }

    #[test]
    fn an_import_is_produced_only_through_an_exporter_with_a_producer() {
        let m = manifest("lockstep", &["sim", "x", "y", "c"]);
        let consumer = Ports::new().subscribe(topic("t"), Need::Waits);
        // Two bridges that import `t` from each other, with no producer anywhere: a
        // loop of offers is no producer.
        let looped = [
            node("sim", None, sim()),
            node("x", Some("d1"), bridge("x", &["t"], &[("y", "t")])),
            node("y", Some("d2"), bridge("y", &["t"], &[("x", "t")])),
            node("c", Some("d1"), consumer.clone()),
        ];
        let error = check(&m, &looped).unwrap_err();
        assert!(error.to_string().contains("process.c"), "{error}");
        // With a producer beside y, the chain holds.
        let m = manifest("lockstep", &["sim", "x", "y", "c", "p"]);
        let mut fed = looped.to_vec();
        fed.push(node("p", Some("d2"), Ports::new().publish(topic("t"))));
        assert_eq!(check(&m, &fed).unwrap(), Vec::new());
        // A bridge that is not in the manifest is another computer's: trusted.
        let m = manifest("lockstep", &["sim", "x", "c"]);
        let external = [
            node("sim", None, sim()),
            node("x", Some("d1"), bridge("x", &[], &[("elsewhere", "t")])),
            node("c", Some("d1"), consumer),
        ];
        assert_eq!(check(&m, &external).unwrap(), Vec::new());
    }

    #[test]
    fn a_missing_input_is_an_error_only_where_lockstep_waits_for_it() {
        let waits = Ports::new().subscribe(topic("t"), Need::Waits);
        let samples = Ports::new().subscribe(topic("u"), Need::Samples);
        let observes = Ports::new().subscribe(topic("v"), Need::Observes);
        let realtime = manifest("realtime", &["a", "b", "c"]);
        let nodes = [
            node("a", None, waits.clone()),
            node("b", None, samples.clone()),
            node("c", None, observes.clone()),
        ];
        let warnings = check(&realtime, &nodes).unwrap();
        assert_eq!(warnings.len(), 2, "{warnings:?}");
        let lockstep = manifest("lockstep", &["sim", "b", "c"]);
        let nodes = [
            node("sim", None, sim()),
            node("b", None, samples),
            node("c", None, observes),
        ];
        assert_eq!(check(&lockstep, &nodes).unwrap().len(), 1);
        let lockstep = manifest("lockstep", &["sim", "a"]);
        let nodes = [node("sim", None, sim()), node("a", None, waits)];
        assert!(check(&lockstep, &nodes).is_err());
        // Without a simulator, lockstep cannot step at all.
        let nodes = [node("a", None, Ports::new())];
        let error = check(&manifest("lockstep", &["a"]), &nodes).unwrap_err();
        assert_eq!(error.key, "mode");
    }

    #[test]
    fn one_topic_has_one_type_and_its_limits() {
        let m = manifest("realtime", &["a", "b"]);
        let mut other = topic("t");
        other.type_name = "U";
        let nodes = [
            node("a", None, Ports::new().publish(topic("t"))),
            node("b", None, Ports::new().subscribe(other, Need::Observes)),
        ];
        let error = check(&m, &nodes).unwrap_err();
        assert!(error.to_string().contains("one message type"), "{error}");
        // In another domain the same name is another topic.
        let nodes = [
            node("a", None, Ports::new().publish(topic("t"))),
            node("b", Some("d"), nodes[1].ports.clone()),
        ];
        assert!(check(&m, &nodes).is_ok());
    }

    #[test]
    fn the_estimate_counts_what_real_subscribers_can_hold() {
        let t = topic("t");
        let one = [
            node("a", None, Ports::new().publish(t.clone())),
            node("b", None, Ports::new().subscribe(t.clone(), Need::Waits)),
        ];
        let deeper = [
            node("a", None, Ports::new().publish(t.clone())),
            node(
                "b",
                None,
                Ports::new().subscribe_buffered(t.clone(), Need::Waits, 64),
            ),
        ];
        let (small, large) = (shared_memory_bytes(&one), shared_memory_bytes(&deeper));
        assert!(large > small, "{large} <= {small}");
        assert_eq!(
            large - small,
            t.pages_for(t.samples_in_flight([64])) - t.pages_for(t.samples_in_flight([8]))
        );
        let m = manifest("realtime", &["a"]);
        let error = check_shared_memory(&m, 3 << 20, 1 << 20, "/dev/shm").unwrap_err();
        assert_eq!(error.kind, ErrorKind::Limit);
        assert!(
            error.to_string().contains("about 3.0 MiB")
                && error.to_string().contains("has 1.0 MiB free"),
            "{error}"
        );
        assert!(check_shared_memory(&m, 1 << 20, 1 << 20, "/dev/shm").is_ok());
    }
}
