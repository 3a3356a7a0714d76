//! fusion-hub: merges every source's detections into one map-frame heatmap, keeps time
//! windows, statistics and tracks, answers them as Zenoh queryables, and plans cleaning.

pub mod alerts;
pub mod analytics;
mod cleaning;
pub mod clock;
pub mod flows;
pub mod foxglove;
pub mod fusion;
pub mod grid;
pub mod history;
pub mod http;
mod hub;
pub mod in_process;
pub mod input;
pub mod intake;
pub mod job;
pub mod kernel;
pub mod lease;
pub mod ledger;
pub mod plan;
pub mod progress_lanes;
mod queries;
pub mod record;
pub mod render;
pub mod replay;
pub mod report;
pub mod ros2_out;
mod serve;
mod shutdown;
pub mod snapshot;
pub mod soil;
pub mod state;
pub mod stats;
mod tasks;
pub mod views;
pub mod windows;

use std::path::PathBuf;

pub use serve::run;

/// Which clock the hub's windows run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ClockMode {
    /// Wall time: live operation.
    Wall,
    /// The newest frame stamp seen: replays and time-scaled simulations.
    Source,
}

/// Run-time configuration; the site's topology comes from `site_dir/site.toml`.
#[derive(Debug, Clone)]
pub struct Config {
    pub site_dir: PathBuf,
    pub zenoh: node::ZenohArgs,
    /// Where to write `heatmap_all.png`, `heatmap_all.json` and `report.json` at shutdown.
    pub out: Option<PathBuf>,
    pub clock: ClockMode,
    /// Record every input, output and bus message to this MCAP file (`record.rs`).
    pub record: Option<PathBuf>,
    /// Serve the dashboard and `/metrics` on this address (`--http`); off when `None`.
    pub http: Option<std::net::SocketAddr>,
    /// Snapshots and per-source intake limits.
    pub resilience: ResilienceArgs,
}

/// What keeps the hub's state through crashes and floods.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ResilienceArgs {
    /// Snapshot file: restored at start (a corrupt one is reported, counted and set
    /// aside, and the hub starts clean), rewritten every `--snapshot-every-ms`.
    #[arg(long)]
    pub snapshot: Option<PathBuf>,
    #[arg(long, default_value_t = 1000)]
    pub snapshot_every_ms: u64,
    /// History store (a redb file, made if missing): per-minute statistics and the grids
    /// per `[history] grid_step_s`, kept `retention_days`, answered on `history/*`.
    /// Without it history is kept in memory for as long as the hub runs.
    #[arg(long, global = true)]
    pub history: Option<PathBuf>,
    #[command(flatten)]
    pub intake: intake::IntakeArgs,
    /// The longest the shutdown may take, seconds (1-3600; default 90): a phase that
    /// overruns its share is abandoned and the hub exits non-zero naming it.
    #[arg(long, value_parser = shutdown::parse_seconds)]
    pub shutdown_s: Option<f64>,
}
