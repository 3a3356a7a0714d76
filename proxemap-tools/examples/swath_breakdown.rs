//! Where a nozzle bar's plans spend their time on the Table 1 maps (one seed): the cost
//! breakdown of each planner, needy and missed cells, and the lower bound.
//! `cargo run --release -p proxemap-tools --example swath_breakdown [seed]`

use planner::{lower_bound_s, swath_need, swath_plan, uncovered, SwathPlanner};
use proxemap_tools::table1::{busy_heat, share_starts, sprayer_tool, sub_maps};

fn main() -> anyhow::Result<()> {
    let seed: u64 = std::env::args().nth(1).map_or(Ok(1), |s| s.parse())?;
    let site = site::Site::load(std::path::Path::new("deploy/sites/foodcourt"))?;
    let tool = sprayer_tool(&site);
    let heat = busy_heat(&site, seed, 60.0);
    for m in sub_maps(&site) {
        let need = swath_need(&m.floor, &tool, site.config.cleaning.min_heat_fraction, &heat)?;
        let needy = need.iter().filter(|n| **n > 0.0).count();
        let bound = lower_bound_s(&m.floor, &tool, &need, share_starts(&site, &m)[0]);
        println!("{}: {needy} needy cells, bound {:.1} min", m.name, bound / 60.0);
        for p in [SwathPlanner::Uniform, SwathPlanner::Paper, SwathPlanner::Proxemap] {
            let plan = swath_plan(&m.floor, &tool, &need, p, share_starts(&site, &m)[0])?;
            let c = plan.cost;
            println!(
                "  {p:?} ({:?}): {:.2} min = pass {:.2} + transit {:.2} + turn {:.2}; {} passes, {} lane changes, {:.0} m, {:.3} L; missed {}",
                plan.axis,
                c.time_s / 60.0,
                c.pass_s / 60.0,
                c.transit_s / 60.0,
                c.turn_s / 60.0,
                c.passes,
                c.lane_changes,
                c.travel_m,
                c.liquid_l,
                uncovered(&plan, &need)
            );
        }
    }
    Ok(())
}
