//! The `fusion-hub` binary: parses flags, sets up tracing, calls `fusion_hub::run`.

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap fusion hub: shared heatmap, statistics and cleaning plans")]
struct Args {
    /// The site directory holding site.toml and its map.
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    /// Write heatmap_all.png, heatmap_all.json and report.json here at shutdown.
    #[arg(long)]
    out: Option<PathBuf>,
    /// The clock the time windows run on.
    #[arg(long, value_enum, default_value = "wall")]
    clock: fusion_hub::ClockMode,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    node::init_tracing();
    let a = Args::parse();
    let config = fusion_hub::Config { site_dir: a.site, zenoh: a.zenoh, out: a.out, clock: a.clock };
    fusion_hub::run(config, node::shutdown_signal()).await
}
