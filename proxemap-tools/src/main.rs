//! The `proxemap-tools` binary: benches, fuzzers, soak and accuracy runs against a site or
//! a live hub (reached through the Zenoh flags before the subcommand).

use std::path::PathBuf;

use clap::Parser;

mod cli;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap's measuring and attacking tools (not part of any deployed process)")]
struct Args {
    /// The site directory holding site.toml and its map.
    #[arg(long, default_value = "deploy/sites/foodcourt", global = true)]
    site: PathBuf,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
    #[command(subcommand)]
    command: cli::Command,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    node::init_tracing();
    progress_bar::enable();
    let a = Args::parse();
    cli::run(a.command, &a.site, a.zenoh).await
}
