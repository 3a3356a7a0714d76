//! plan-bench: costs the uniform, paper and proxemap plans over one heat on a site, and
//! the split among N cleaners; prints a table or, with `--json`, one JSON object.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, ValueEnum};
use planner::{bench, extra_starts, heat_from_json, synthetic_heat, DoseModel, Floor};
use site::Site;

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Base {
    /// The site's first cleaner's speed and acceleration.
    Site,
    /// The robot paper's baseline base (`DoseModel::default()`).
    Paper,
}

#[derive(Debug, Parser)]
#[command(about = "Compare cleaning planners over one heatmap")]
struct Args {
    #[arg(long)]
    site: PathBuf,
    /// Heatmap JSON (the hub's format); default: a synthetic food-court heat.
    #[arg(long)]
    heat: Option<PathBuf>,
    /// Seed of the synthetic heat.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    #[arg(long, default_value_t = 2)]
    cleaners: usize,
    #[arg(long, value_enum, default_value = "site")]
    base: Base,
    /// Also list every proxemap variant.
    #[arg(long)]
    variants: bool,
    #[arg(long)]
    json: bool,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    progress_bar::enable();
    let site = Site::load(&args.site).with_context(|| format!("loading {}", args.site.display()))?;
    let (heat, label) = match &args.heat {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            let heat = heat_from_json(&text, &site.grid).with_context(|| format!("in {}", path.display()))?;
            (heat, path.display().to_string())
        }
        None => (synthetic_heat(&site.grid, &site.config.sim, args.seed), format!("synthetic (seed {})", args.seed)),
    };
    let cleaning = &site.config.cleaning;
    let model = match (args.base, site.config.cleaners.first()) {
        (Base::Site, Some(c)) => DoseModel::for_cleaner(cleaning, c),
        _ => DoseModel::new(cleaning, DoseModel::default().max_speed_mps, DoseModel::default().accel_mps2),
    };
    let floor = Floor::of_site(&site);
    let configured: Vec<[f64; 2]> = site.config.cleaners.iter().map(|c| c.start).collect();
    let starts = extra_starts(&floor, &configured, args.cleaners.max(1));
    let start = *starts.first().context("no start position")?;
    let report = bench(site.id(), &label, &floor, &model, &heat, start, &starts, args.variants)?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}
