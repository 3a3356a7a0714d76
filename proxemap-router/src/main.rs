//! The `proxemap-router` binary: parses flags, sets up tracing, calls `proxemap_router::run`.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap's Zenoh router: a router-mode session from a zenohd-style JSON5 file")]
struct Args {
    #[command(flatten)]
    zenoh: node::ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    node::run_main(main_async())
}

async fn main_async() -> anyhow::Result<()> {
    node::init_tracing();
    let a = Args::parse();
    proxemap_router::run(a.zenoh, node::shutdown_signal()).await
}
