//! The node process: runs one operator on zenoh. The operator is a plain struct with a step
//! function (the SDK, `dressflow-operator`, re-exported here so an operator crate outside the
//! workspace needs only `dressflow-msg` and this crate); the runtime owns everything else:
//! zenoh, time, liveliness, status, decoding, generations.
pub mod clocks;
mod core;
mod generations;
mod lockstep;
pub mod net;
mod node;
pub mod secure;
pub mod status;
mod throttle;

pub use node::{run_node, NodeArgs, NodeInit};
pub use operator::*;

/// The wall clock in ns since the Unix epoch: the graph clock of `clock: wall` graphs (shifted
/// by [`clocks::TEST_OFFSET_VAR`] when a test sets it).
pub fn wall_ns() -> u64 {
    static OFFSET_NS: std::sync::OnceLock<i64> = std::sync::OnceLock::new();
    let offset = *OFFSET_NS.get_or_init(|| {
        std::env::var(clocks::TEST_OFFSET_VAR)
            .ok()
            .and_then(|v| v.trim().parse::<i64>().ok())
            .map_or(0, |ms| ms.saturating_mul(1_000_000))
    });
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    now.saturating_add_signed(offset)
}

/// Logs go to stderr so that stdout stays machine-readable (CSV, JSON lines); `RUST_LOG`
/// overrides the level. Every dressflow process starts its logging here.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(
            "info,zenoh=warn,zenoh_transport=warn,zenoh_link_commons::quic::utils=error,zenoh::net::routing::interceptor::access_control=error",
        )
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}
