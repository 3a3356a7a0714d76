//! `crowd-sim`: runs a site's simulated crowd and writes its ground truth.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;
use crowd_sim::{RunConfig, Scenario};

/// Simulates the crowd of a Proxemap site as fast as possible.
#[derive(Debug, Parser)]
#[command(name = "crowd-sim", version)]
struct Args {
    /// The site directory (holding site.toml).
    #[arg(long)]
    site: PathBuf,
    /// Simulated minutes.
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Random seed; default: the site's `[sim] seed`.
    #[arg(long)]
    seed: Option<u64>,
    /// `crowd` or `walk:x0,y0;x1,y1;...[@speed]`.
    #[arg(long, default_value = "crowd", value_parser = Scenario::parse)]
    scenario: Scenario,
    /// Write DIR/truth.json (people totals and the truth heat map).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    progress_bar::enable();
    let args = Args::parse();
    let config = RunConfig {
        site_dir: args.site,
        minutes: args.minutes,
        seed: args.seed,
        scenario: args.scenario,
        out_dir: args.out,
    };
    crowd_sim::run(&config, &mut std::io::stdout().lock()).context("crowd-sim")?;
    Ok(())
}
