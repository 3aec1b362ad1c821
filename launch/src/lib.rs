//! The `echelon` command as a library: manifests, the node registry, the
//! supervisor, and the `node` runner. `main.rs` is only the argument parsing.
//!
//! It is the top of the house: it depends on `interfaces`, every node and every
//! driver, and nothing depends on it but the integration tests. Every process of a
//! stack is this one binary (`echelon node KIND`, [`registry`] maps a kind to its
//! crate's `run`), so all of them share one iceoryx2 and one set of message layouts
//! (docs/architecture.md §1).
//!
//! | command | module | what it does |
//! |---|---|---|
//! | `launch FILE` | [`supervisor`], [`recording`] | starts, supervises and stops a manifest's processes (docs/architecture.md §5) |
//! | `check FILE` | [`manifest`], [`chapter4`], [`flexibility`], [`radii`] | validates a manifest and its topic graph, and the thesis's parameter conditions, starting nothing |
//! | `node KIND` | [`node`], [`registry`] | runs one process of a stack |
//! | `topics`, `echo` | [`introspect`] | a running stack's topics, and the messages of one |
//! | `report RUN.mcap` | [`report`] | the thesis's metrics and figures from a recording (docs/algorithms.md §6) |
//! | `replay RUN.mcap` | [`replay`] | publishes a recording's raw messages into a domain, to re-run a node against it |
//! | `flexibility FILE` | [`flexibility`] | the leader curvatures a formation can hold (Theorems 5.1, 5.2) |
//! | `bench KIND` | [`mod@bench`] | latency and cost measurements (docs/benchmarks.md) |
//!
//! Its ports are those of the node kinds it runs; `launch` itself only reads the
//! processes' readiness pipes and their logs. [`scenario`] turns a manifest into a
//! simulation (world, URDFs, start poses), for the `sim` node and for `check`.

pub mod bench;
pub mod chapter4;
pub mod flexibility;
pub mod introspect;
pub mod manifest;
pub mod node;
pub mod radii;
pub mod recording;
pub mod reference_speed;
pub mod registry;
pub mod replay;
pub mod report;
pub mod scenario;
pub mod supervisor;
