//! Where a Table 1 sub-map's `proxemap` time goes, beside `paper`'s: the needy cells
//! crossed at top speed, the joins between lanes (U-turns onto the next line and
//! longer transits), and the rest (ramps into and out of the lanes, bridged cells,
//! slower hot cells, the turns of L joins). It ends with what the plan would cost if no transit cost more
//! than the mean U-turn: about the most any reordering of its lanes could give.
//!
//! cargo run --release -p proxemap-tools --example join_breakdown -- [SITE] [MAP 1-3] [SEED] [MINUTES]

use planner::{demand, paper, proxemap_for, simulate, Step};
use proxemap_tools::table1::{busy_heat, model, starts, sub_maps};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |k: usize, default: &str| args.get(k).cloned().unwrap_or_else(|| default.to_string());
    let site = site::Site::load(arg(0, "deploy/sites/foodcourt"))?;
    let map: usize = arg(1, "2").parse()?;
    let seed: u64 = arg(2, "1").parse()?;
    let minutes: f64 = arg(3, "60").parse()?;
    let model = model(&site);
    let subs = sub_maps(&site);
    let sub = subs.get(map.wrapping_sub(1)).ok_or_else(|| anyhow::anyhow!("map {map}: there are {}", subs.len()))?;
    let heat = busy_heat(&site, seed, minutes);
    let start = starts(&site, sub)[0];
    let need = demand(&sub.floor, &model, &heat)?;
    let c = site.grid.resolution_m;
    let floor_cells = sub.floor.mask().iter().filter(|f| **f).count();
    let needy = need.iter().filter(|n| **n > 0.0).count();
    let p = paper(&sub.floor, &model, &heat, start)?;
    let x = proxemap_for(&sub.floor, &model, &need, start)?;
    println!(
        "{} (seed {seed}, {minutes} min of crowd): {floor_cells} floor cells, {needy} needy ({:.1} %)",
        sub.name,
        100.0 * needy as f64 / floor_cells as f64
    );
    println!("paper    {:7.1} s, {} turns", p.cost.time_s, p.cost.turns);
    println!(
        "proxemap {:7.1} s, {} turns ({}): {:.3} x paper",
        x.cost.time_s,
        x.cost.turns,
        x.label,
        x.cost.time_s / p.cost.time_s
    );
    let cross = needy as f64 * c / model.max_speed_mps;
    let b = breakdown(&x.steps, &model, c, start);
    let rest = x.cost.time_s - cross - b.uturn_s - b.transit_s;
    println!("  needy cells at top speed {cross:7.1} s");
    println!(
        "  {} lanes; {} U-turn joins {:6.1} s; {} transits {:6.1} s; {} L joins (in the lanes' time)",
        b.lanes, b.uturns, b.uturn_s, b.transits, b.transit_s, b.ls
    );
    println!("  ramps, L turns, bridged and hot cells {rest:7.1} s");
    let mean_uturn = if b.uturns > 0 { b.uturn_s / b.uturns as f64 } else { 0.0 };
    let bound = x.cost.time_s - b.over_s(mean_uturn);
    println!(
        "no transit dearer than a U-turn: {bound:.1} s, {:.3} x paper; 0.8 x paper is {:.1} s",
        bound / p.cost.time_s,
        0.8 * p.cost.time_s
    );
    Ok(())
}

struct Breakdown {
    lanes: usize,
    /// Lanes that set off from the last one's last cell along the other axis.
    ls: usize,
    uturns: usize,
    uturn_s: f64,
    transits: usize,
    transit_s: f64,
    /// Each transit's seconds.
    each: Vec<f64>,
}

impl Breakdown {
    /// Seconds the transits take beyond `cap` each.
    fn over_s(&self, cap: f64) -> f64 {
        self.each.iter().map(|t| (t - cap).max(0.0)).sum()
    }
}

/// Lanes are runs of three or more steps one cell apart in one direction; a join is
/// the time from one lane's last step to the next one's first, a U-turn when the next
/// lane starts beside the last one's end and runs the other way, an L when the next
/// lane sets off from the last one's last cell (its stop and turn are in the lanes' time).
fn breakdown(steps: &[Step], model: &planner::DoseModel, c: f64, start: [f64; 2]) -> Breakdown {
    let sim = simulate(model, c, start, steps);
    let dir = |k: usize| {
        let (a, b) = (steps[k - 1].cell, steps[k].cell);
        (i64::from(b[0]) - i64::from(a[0]), i64::from(b[1]) - i64::from(a[1]))
    };
    let mut lanes: Vec<(usize, usize, (i64, i64))> = Vec::new();
    let mut k = 1;
    while k < steps.len() {
        let d = dir(k);
        if d.0.abs() + d.1.abs() != 1 {
            k += 1;
            continue;
        }
        let mut e = k;
        while e + 1 < steps.len() && dir(e + 1) == d {
            e += 1;
        }
        if e + 1 - (k - 1) >= 3 {
            lanes.push((k - 1, e, d));
        }
        k = e + 1;
    }
    let mut b =
        Breakdown { lanes: lanes.len(), ls: 0, uturns: 0, uturn_s: 0.0, transits: 0, transit_s: 0.0, each: Vec::new() };
    for w in lanes.windows(2) {
        let ((_, end, d0), (first, _, d1)) = (w[0], w[1]);
        let (p, q) = (steps[end].cell, steps[first].cell);
        let apart = (i64::from(p[0]) - i64::from(q[0])).abs() + (i64::from(p[1]) - i64::from(q[1])).abs();
        if first <= end {
            // An L: the next lane sets off from this one's last cell, its one turn and
            // stop counted in the lanes' time.
            b.ls += 1;
            continue;
        }
        let t = sim.done_s[first] - sim.done_s[end];
        if apart == 1 && d1 == (-d0.0, -d0.1) {
            b.uturns += 1;
            b.uturn_s += t;
        } else {
            b.transits += 1;
            b.transit_s += t;
            b.each.push(t);
        }
    }
    b
}
