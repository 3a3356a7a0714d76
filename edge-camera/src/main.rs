//! The `edge-camera` binary: parses flags, sets up tracing, calls `edge_camera::run`.

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap edge camera: keypoints to map-frame people")]
struct Args {
    /// This camera's id, as in site.toml.
    #[arg(long)]
    id: String,
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    source: edge_camera::SourceMode,
    #[command(flatten)]
    sim: node::SimArgs,
    /// Pixel noise of the simulated camera.
    #[arg(long, default_value_t = 1.5)]
    noise_px: f64,
    #[command(flatten)]
    replay: node::ReplayArgs,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    node::init_tracing();
    let a = Args::parse();
    let scenario = crowd_sim::Scenario::parse(&a.sim.scenario)?;
    let config = edge_camera::Config {
        site_dir: a.site,
        id: a.id,
        zenoh: a.zenoh,
        source: a.source,
        clock: a.sim.clock(),
        scenario,
        seed: a.sim.seed,
        noise_px: a.noise_px,
        replay: a.replay,
    };
    edge_camera::run(config, node::shutdown_signal()).await
}
