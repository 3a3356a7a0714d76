//! What every Proxemap process shares: the Zenoh flags and session, health counters and
//! their queryable, the codec glue between `proto` and Zenoh samples, time, and bounded
//! shutdown.

mod args;
mod health;
mod http;
mod metrics;
mod replay;
mod shed;
mod shutdown;
pub mod sync;
mod time;
mod wire;

pub use args::{Role, SimArgs, ZenohArgs};
pub use health::{rss_kb, serve_health, Health, FRAMES_ACCEPTED_PREFIX, LATENCY_BUCKETS_MS};
pub use http::http_get;
pub use metrics::prometheus_text;
pub use replay::{replay_publisher, ReplayArgs, HEARTBEAT};
pub use shed::{queryable, shedding, subscriber, Throttle, QUERY_QUEUE};
pub use shutdown::{run_main, Shutdown, EXIT_SHUTDOWN_OVERRAN, NODE_SHUTDOWN, SESSION_CLOSE, TEARDOWN};
pub use time::{now_ns, seq_base, shutdown_signal, Clock, SimClock, WallClock};
pub use wire::{decode_bytes, format_of, publish, publisher, publisher_at, query_format, reply};

/// Sets up `tracing` from `RUST_LOG` (default `info`), logging to stderr.
pub fn init_tracing() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}
