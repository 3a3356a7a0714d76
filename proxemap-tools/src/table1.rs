//! `proxemap-tools table1`: the robot paper's Table 1 on this site. Sub-maps of about
//! 100, 150 and 200 m^2 (the west 8, 12 and 16 m of the hall), heat from a simulated
//! busy hour of `crowd-sim` (its ground-truth person-seconds), each planner's time and
//! litres, and one cleaner against two; every figure is the mean over the seeds.

use std::fmt::Write;

use planner::{compare, Comparison, Costed, DoseModel, Floor};
use site::Site;

/// The sub-maps: name and how far east from the map's west edge they reach, metres.
const MAPS: [(&str, f64); 3] = [("map 1", 8.0), ("map 2", 12.0), ("map 3", 16.0)];

/// One sub-map's line of the table, averaged over seeds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Row {
    pub map: String,
    pub map_m2: f64,
    pub floor_m2: f64,
    pub uniform: Costed,
    pub paper: Costed,
    pub proxemap: Costed,
    /// Percent saved by `paper` against `uniform`.
    pub paper_saves_time_pct: f64,
    pub paper_saves_liquid_pct: f64,
    /// `proxemap` over `paper`.
    pub proxemap_time_ratio: f64,
    pub proxemap_liquid_ratio: f64,
    /// The smallest over seeds.
    pub min_dose_ratio: f64,
    pub makespan_one_min: f64,
    pub makespan_two_min: f64,
    pub two_over_one: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Table1 {
    pub site: String,
    pub seeds: Vec<u64>,
    pub minutes: f64,
    pub model: DoseModel,
    pub rows: Vec<Row>,
}

/// The busy hour's heat for `seed`: `minutes` of the crowd, person-seconds per cell.
pub fn busy_heat(site: &Site, seed: u64, minutes: f64) -> Vec<f64> {
    let mut w = crowd_sim::World::new(site, crowd_sim::Scenario::Crowd, seed);
    w.advance_to(minutes * 60.0);
    // As the hub plans: soiling under `min_soil` is not worth a visit yet.
    let min_soil = site.config.cleaning.min_soil;
    w.truth_density().iter().map(|&c| if f64::from(c) >= min_soil { f64::from(c) } else { 0.0 }).collect()
}

/// The dose model of the site's first cleaner (a 1 m/s, 1 m/s^2 base if it has none).
pub fn model(site: &Site) -> DoseModel {
    match site.config.cleaners.first() {
        Some(c) => DoseModel::for_cleaner(&site.config.cleaning, c),
        None => DoseModel::new(&site.config.cleaning, 1.0, 1.0),
    }
}

/// One of the table's sub-maps: the free floor west of `east_m`.
pub struct SubMap {
    pub name: String,
    /// The sub-map's east edge, map frame.
    pub east_m: f64,
    pub map_m2: f64,
    pub floor: Floor,
}

/// The table's three sub-maps of the site.
pub fn sub_maps(site: &Site) -> Vec<SubMap> {
    let g = site.grid;
    let free = g.free_cells(&site.map);
    MAPS.iter()
        .map(|&(name, east_m)| {
            let mask: Vec<bool> = (0..g.len())
                .map(|k| free[k] && g.centre((k as u32) % g.width, (k as u32) / g.width)[0] < g.origin_m[0] + east_m)
                .collect();
            let width_m = (f64::from(g.width) * g.resolution_m).min(east_m);
            SubMap {
                name: name.to_string(),
                east_m: g.origin_m[0] + width_m,
                map_m2: width_m * f64::from(g.height) * g.resolution_m,
                floor: Floor::from_mask(g, mask),
            }
        })
        .collect()
}

/// Where the sub-map's cleaners start: 1 m in from its south-west and south-east corners.
pub fn starts(site: &Site, m: &SubMap) -> Vec<[f64; 2]> {
    let g = site.grid;
    [[g.origin_m[0] + 1.0, g.origin_m[1] + 1.0], [m.east_m - 1.0, g.origin_m[1] + 1.0]]
        .iter()
        .map(|&p| m.floor.snap(p).map(|(i, j)| g.centre(i, j)).unwrap_or(p))
        .collect()
}

/// Builds the table; seeds run on parallel threads.
pub fn table1(site: &Site, seeds: &[u64], minutes: f64) -> anyhow::Result<Table1> {
    anyhow::ensure!(!seeds.is_empty(), "Table 1 needs at least one seed");
    anyhow::ensure!(minutes.is_finite() && minutes > 0.0, "Table 1 needs a crowd of some minutes, not {minutes}");
    let model = model(site);
    let floors = sub_maps(site);
    let per_seed: Vec<anyhow::Result<Vec<Comparison>>> = std::thread::scope(|s| {
        let handles: Vec<_> = seeds
            .iter()
            .map(|&seed| {
                let floors = &floors;
                s.spawn(move || -> anyhow::Result<Vec<Comparison>> {
                    let h = busy_heat(site, seed, minutes);
                    floors
                        .iter()
                        .map(|m| compare(&m.floor, &model, &h, &starts(site, m)).map_err(anyhow::Error::from))
                        .collect()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a seed's thread panicked"))))
            .collect()
    });
    let per_seed: Vec<Vec<Comparison>> = per_seed.into_iter().collect::<anyhow::Result<_>>()?;
    let n = per_seed.len().max(1) as f64;
    let rows = floors
        .iter()
        .enumerate()
        .map(|(m, sub)| {
            let all: Vec<&Comparison> = per_seed.iter().map(|c| &c[m]).collect();
            let mean = |f: &dyn Fn(&Comparison) -> f64| all.iter().map(|c| f(c)).sum::<f64>() / n;
            let costed = |f: &dyn Fn(&Comparison) -> Costed| Costed {
                time_min: mean(&|c| f(c).time_min),
                liquid_l: mean(&|c| f(c).liquid_l),
            };
            let (u, p, x) = (costed(&|c| c.uniform), costed(&|c| c.paper), costed(&|c| c.proxemap));
            let (one, two) = (mean(&|c| c.makespan_one_min), mean(&|c| c.makespan_split_min));
            let floor_cells = sub.floor.mask().iter().filter(|f| **f).count() as f64;
            Row {
                map: sub.name.clone(),
                map_m2: sub.map_m2,
                floor_m2: floor_cells * site.grid.resolution_m * site.grid.resolution_m,
                uniform: u,
                paper: p,
                proxemap: x,
                paper_saves_time_pct: 100.0 * (1.0 - p.time_min / u.time_min),
                paper_saves_liquid_pct: 100.0 * (1.0 - p.liquid_l / u.liquid_l),
                proxemap_time_ratio: x.time_min / p.time_min,
                proxemap_liquid_ratio: x.liquid_l / p.liquid_l,
                min_dose_ratio: all.iter().map(|c| c.min_dose_ratio).fold(f64::INFINITY, f64::min),
                makespan_one_min: one,
                makespan_two_min: two,
                two_over_one: two / one,
            }
        })
        .collect();
    Ok(Table1 { site: site.id().to_string(), seeds: seeds.to_vec(), minutes, model, rows })
}

impl Table1 {
    pub fn text(&self) -> String {
        let mut s = String::new();
        let m = &self.model;
        let _ = writeln!(
            s,
            "Table 1 on {}: {} min of crowd, seeds {:?}; base {} m/s, {} m/s^2; {} s per hottest cell, {} L/s",
            self.site, self.minutes, self.seeds, m.max_speed_mps, m.accel_mps2, m.uniform_cell_s, m.spray_l_per_s
        );
        let _ = writeln!(
            s,
            "{:<6} {:>6} {:>6} | {:>14} | {:>14} | {:>14} | {:>11} | {:>11} | {:>6} | {:>17}",
            "map",
            "m2",
            "floor",
            "uniform min/L",
            "paper min/L",
            "proxemap min/L",
            "paper saves",
            "prox/paper",
            "dose",
            "1 vs 2 cleaners"
        );
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{:<6} {:>6.0} {:>6.0} | {:>7.2} {:>6.3} | {:>7.2} {:>6.3} | {:>7.2} {:>6.3} | {:>4.1}% {:>4.1}% | {:>5.2} {:>5.2} | {:>6.2} | {:>6.2} {:>6.2} {:>4.2}",
                r.map,
                r.map_m2,
                r.floor_m2,
                r.uniform.time_min,
                r.uniform.liquid_l,
                r.paper.time_min,
                r.paper.liquid_l,
                r.proxemap.time_min,
                r.proxemap.liquid_l,
                r.paper_saves_time_pct,
                r.paper_saves_liquid_pct,
                r.proxemap_time_ratio,
                r.proxemap_liquid_ratio,
                r.min_dose_ratio,
                r.makespan_one_min,
                r.makespan_two_min,
                r.two_over_one
            );
        }
        s
    }
}
