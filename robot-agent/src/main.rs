//! The `robot-agent` binary: parses flags, sets up tracing, calls `robot_agent::run`.

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap patrol robot: zig-zag patrol, RGB-D people in the map frame")]
struct Args {
    /// This robot's id, as in site.toml.
    #[arg(long)]
    id: String,
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    source: robot_agent::SourceMode,
    #[command(flatten)]
    sim: node::SimArgs,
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
    let config = robot_agent::Config {
        site_dir: a.site,
        id: a.id,
        zenoh: a.zenoh,
        source: a.source,
        clock: a.sim.clock(),
        scenario,
        seed: a.sim.seed,
        replay: a.replay,
    };
    robot_agent::run(config, node::shutdown_signal()).await
}
