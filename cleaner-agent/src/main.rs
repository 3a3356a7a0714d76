//! The `cleaner-agent` binary: parses flags, sets up tracing, calls `cleaner_agent::run`.
//! (The paper's Table 1 is `proxemap-tools table1`.)

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap cleaner: pulls its dwell-time plan and carries it out")]
struct Args {
    /// This cleaner's id, as in site.toml.
    #[arg(long)]
    id: Option<String>,
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// Wall seconds between plan requests while idle.
    #[arg(long, default_value_t = 2.0)]
    poll_s: f64,
    /// State file to resume from after a restart (default in the temp directory).
    #[arg(long)]
    state: Option<PathBuf>,
    /// Wall seconds a state file stays worth resuming.
    #[arg(long, default_value_t = 300.0)]
    resume_max_s: f64,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
}

fn main() -> anyhow::Result<()> {
    node::run_main(main_async())
}

async fn main_async() -> anyhow::Result<()> {
    node::init_tracing();
    let a = Args::parse();
    let config = cleaner_agent::Config {
        site_dir: a.site,
        id: a.id.ok_or_else(|| anyhow::anyhow!("--id is required"))?,
        zenoh: a.zenoh,
        time_scale: a.time_scale,
        poll_s: a.poll_s,
        state: a.state,
        resume_max_s: a.resume_max_s,
    };
    cleaner_agent::run(config, node::shutdown_signal()).await
}
