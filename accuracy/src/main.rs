//! The `accuracy` command: prints the hub's accuracy against the simulator's ground truth.

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Fused people and heat against the crowd simulator's ground truth")]
struct Args {
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    #[arg(long, default_value_t = 5.0)]
    minutes: f64,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// `crowd`, or `walk:x0,y0;x1,y1;...[@speed]`.
    #[arg(long, default_value = "crowd")]
    scenario: String,
    /// Leave the patrol robot out (cameras only).
    #[arg(long)]
    no_robot: bool,
    /// One JSON object instead of a table.
    #[arg(long)]
    json: bool,
}

fn main() -> anyhow::Result<()> {
    let a = Args::parse();
    progress_bar::enable();
    let scenario = crowd_sim::Scenario::parse(&a.scenario)?;
    let f = accuracy::evaluate(&a.site, a.minutes, a.seed, scenario, !a.no_robot)?;
    if a.json {
        println!("{}", serde_json::to_string(&f)?);
    } else {
        println!("{:<24} {:>10}  goal", "figure", "value");
        let rows = [
            ("count error median %", f.count_err_pct_median, "< 5 per window"),
            ("count error max %", f.count_err_pct_max, ""),
            ("true people (mean)", f.true_people_mean, ""),
            ("fused people (mean)", f.fused_people_mean, ""),
            ("position error median m", f.pos_err_median_m, "< 0.15"),
            ("position error p90 m", f.pos_err_p90_m, ""),
            ("double counted %", f.double_count_pct, "< 2"),
            ("missed %", f.missed_pct, ""),
            ("heat correlation", f.heat_corr, ">= 0.95"),
        ];
        for (name, v, goal) in rows {
            println!("{name:<24} {v:>10.3}  {goal}");
        }
    }
    Ok(())
}
