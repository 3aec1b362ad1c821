//! The `echelon` command as a library: manifests, the node registry, the
//! supervisor, and the `node` runner. `main.rs` is only the argument parsing.

pub mod bench;
pub mod bench_all;
pub mod bench_bridge;
pub mod bench_latency;
pub mod bench_recorder;
pub mod bench_sim;
pub mod bench_transport;
pub mod bench_watchdog;
pub mod chapter4;
pub mod flexibility;
pub mod introspect;
pub mod manifest;
pub mod node;
pub mod recording;
pub mod registry;
pub mod replay;
pub mod report;
pub mod scenario;
pub mod supervisor;
