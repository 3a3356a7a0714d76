//! fusion-hub: merges every source's detections into one map-frame heatmap, keeps time
//! windows, statistics and tracks, answers them as Zenoh queryables, and plans cleaning.

pub mod alerts;
pub mod analytics;
pub mod bench;
mod cleaning;
pub mod fusion;
pub mod grid;
pub mod kernel;
pub mod plan;
pub mod render;
mod serve;
pub mod state;
pub mod stats;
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
}
