//! Logging: `tracing`, filtered by `ECHELON_LOG` (or `RUST_LOG`, default
//! `info`), to stderr, with the node name in every line. iceoryx2's own log goes
//! through the same subscriber (its `tracing` feature), at `warn` unless
//! `IOX2_LOG_LEVEL` says otherwise.

use tracing_subscriber::EnvFilter;

/// The environment variable that filters echelon's logs (`tracing` syntax, e.g.
/// `ECHELON_LOG=debug` or `ECHELON_LOG=info,interfaces=trace`).
pub const LOG_ENV: &str = "ECHELON_LOG";

/// Installs the process's log subscriber and returns the span that names the
/// node; keep it alive (entered) for the life of the process. Calling it twice
/// keeps the first subscriber.
pub fn init(node_name: &str) -> tracing::span::EnteredSpan {
    let filter = std::env::var(LOG_ENV)
        .or_else(|_| std::env::var("RUST_LOG"))
        .unwrap_or_else(|_| "info".to_owned());
    let filter = EnvFilter::try_new(&filter).unwrap_or_else(|_| EnvFilter::new("info"));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false)
        .try_init();
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    tracing::info_span!("node", name = %node_name).entered()
}
