//! Nozzle-bar plans: an open floor costed by hand, sections metered to the need under
//! them, lanes with no need skipped, every needy cell a pass reaches given its need, no
//! plan under the lower bound, and the split's shares giving every needy cell its need.

use std::path::Path;

use site::{GridGeometry, Site, ToolConfig};

use crate::swath::{
    lower_bound_s, min_dose_ratio, swath_need, swath_plan, swath_split, swath_split_within, uncovered, LaneAxis,
    SwathPlanner,
};
use crate::*;

fn open_floor(w: u32, h: u32) -> Floor {
    let g = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: w, height: h };
    Floor::from_mask(g, vec![true; g.len()])
}

fn foodcourt() -> Site {
    Site::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("demo site loads")
}

#[test]
fn an_open_floor_is_costed_as_worked_by_hand() {
    // 3.0 x 1.2 m, the same heat everywhere: two 3 m lanes along x (the 1.2 m axis would
    // take five), the uniform speed 0.5 m/s (full flow 0.3 L/min over a 0.2 m section at
    // 50 mL/m^2), accelerating at 0.5 m/s^2.
    let floor = open_floor(30, 12);
    let tool = ToolConfig::default();
    let need = swath_need(&floor, &tool, 0.01, &vec![1.0; 360]).expect("need");
    let plan = swath_plan(&floor, &tool, &need, SwathPlanner::Uniform, [0.05, 0.3]).expect("plan");
    assert_eq!(plan.axis, LaneAxis::X);
    assert_eq!(plan.cost.passes, 2);
    // Each lane 3 m at 0.5 m/s from rest to rest: 3 / 0.5 + 0.5 / 0.5 = 7 s. Between them
    // a 0.6 m hop (a triangle peaking at sqrt(0.5 x 0.6) m/s: 2 x 0.548 / 0.5 s) and two
    // quarter turns at 60 deg/s (3 s).
    let hop = 2.0 * (0.5f64 * 0.6).sqrt() / 0.5;
    assert!((plan.cost.pass_s - 14.0).abs() < 1e-9, "{:?}", plan.cost);
    assert!((plan.cost.transit_s - hop).abs() < 1e-9, "{:?}", plan.cost);
    assert!((plan.cost.turn_s - 3.0).abs() < 1e-9, "{:?}", plan.cost);
    // Three sections at 0.3 L/min for 14 s.
    assert!((plan.cost.liquid_l - 3.0 * 0.005 * 14.0).abs() < 1e-9, "{:?}", plan.cost);
    // Every cell at least the uniform dose; exactly it where the base cruises.
    let min = plan.dose.iter().copied().fold(f64::INFINITY, f64::min);
    assert!((min - 0.05).abs() < 1e-9, "{min}");
}

#[test]
fn each_section_is_metered_to_the_need_under_it_and_shut_where_there_is_none() {
    // One lane; heat only under its first section's rows, hottest at one end.
    let floor = open_floor(40, 6);
    let tool = ToolConfig::default();
    let heat: Vec<f64> = (0..240).map(|k| if k / 40 < 2 { 1.0 + (k % 40) as f64 / 40.0 } else { 0.0 }).collect();
    let need = swath_need(&floor, &tool, 0.0, &heat).expect("need");
    let plan = swath_plan(&floor, &tool, &need, SwathPlanner::Proxemap, [0.05, 0.3]).expect("plan");
    for st in plan.passes.iter().flat_map(|p| &p.stations) {
        assert!(st.flow_lpm[0] > 0.0, "{st:?}");
        assert_eq!(&st.flow_lpm[1..], &[0.0, 0.0], "{st:?}");
    }
    // Metered to the need: the liquid is the need over the needy cells' area, a little
    // more where the base crawls at the lane's ends and the least flow is more than needed.
    let want: f64 = need.iter().map(|n| n * 0.01).sum();
    let got = plan.cost.liquid_l;
    assert!(got >= want * (1.0 - 1e-9) && got < want * 1.01, "{got} for {want}");
    assert!((min_dose_ratio(&plan, &need) - 1.0).abs() < 1e-9);
}

#[test]
fn lanes_with_no_need_are_skipped() {
    // Four lanes along x; need only in the third.
    let floor = open_floor(50, 24);
    let tool = ToolConfig::default();
    let heat: Vec<f64> = (0..50 * 24).map(|k| if (12..18).contains(&(k / 50)) { 1.0 } else { 0.0 }).collect();
    let need = swath_need(&floor, &tool, 0.01, &heat).expect("need");
    let plan = swath_plan(&floor, &tool, &need, SwathPlanner::Proxemap, [0.05, 0.05]).expect("plan");
    assert_eq!(plan.cost.passes, 1, "{:?}", plan.cost);
    assert_eq!(uncovered(&plan, &need), 0);
    let paper = swath_plan(&floor, &tool, &need, SwathPlanner::Paper, [0.05, 0.05]).expect("paper");
    assert!(paper.cost.passes >= 4, "{:?}", paper.cost);
    assert!(plan.cost.time_s < paper.cost.time_s && plan.cost.liquid_l < paper.cost.liquid_l);
}

/// Two needy patches 6 m apart on an open floor, the start 2 m from the first: the bound
/// charges the drive from the start and between them (each less a bar's reach), and it
/// stays under every planner's plan; a single cell is charged its whole crossing.
#[test]
fn the_bound_charges_the_drive_to_and_between_needy_areas_and_no_plan_beats_it() {
    let floor = open_floor(100, 20);
    let tool = ToolConfig::default();
    // Patches of 6 x 6 cells at x 2.0-2.6 m and 8.6-9.2 m, y 0.7-1.3 m.
    let heat: Vec<f64> = (0..2000)
        .map(|k| {
            let (i, j) = (k % 100, k / 100);
            let patch = (20..26).contains(&i) || (86..92).contains(&i);
            if patch && (7..13).contains(&j) {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    let need = swath_need(&floor, &tool, 0.01, &heat).expect("need");
    let start = [0.05, 1.0];
    let bound = lower_bound_s(&floor, &tool, &need, start);
    // The bar (0.6 m, six cells across) reaches 0.25 m from a station's place; the gap
    // between the patches' nearest cell centres is 6.1 m, from the start to the first
    // cell centre (2.05, 0.95) hypot(2.0, 0.05) m; driving at 1 m/s.
    let (reach, cell, v) = (0.25, 0.1, tool.drive_speed_mps);
    let drive = ((6.1 - 2.0 * reach - cell) + (2.0f64.hypot(0.05) - reach - cell / 2.0)) / v;
    // Each needy cell's time under the bar (its need at full flow, over crossing it at the
    // spraying speed) over the six a station covers; one lane along x holds both patches,
    // so no turn is owed.
    let q_max = tool.flow_lpm[1] / 60.0;
    let spray: f64 = need
        .iter()
        .filter(|n| **n > 0.0)
        .map(|n| f64::max(cell / tool.spray_speed_mps, n * tool.section_m() * cell / q_max) / 6.0)
        .sum();
    assert!((bound - spray - drive).abs() < 1e-6, "bound {bound} s: {spray} s spraying + {drive} s driving");
    for p in [SwathPlanner::Uniform, SwathPlanner::Paper, SwathPlanner::Proxemap] {
        let plan = swath_plan(&floor, &tool, &need, p, start).expect("plan");
        assert_eq!(uncovered(&plan, &need), 0);
        assert!(plan.cost.time_s >= bound, "{p:?}: {} s under the bound {bound} s", plan.cost.time_s);
    }
    // One needy cell alone: no station covers another needy cell with it, so the bar is
    // over it its whole crossing (not a sixth of it, as if five others shared it).
    let mut one = vec![0.0; 2000];
    one[10 * 100 + 50] = 1.0;
    let need = swath_need(&floor, &tool, 0.01, &one).expect("need");
    let at = [5.05, 1.05];
    let crossing =
        f64::max(cell / tool.spray_speed_mps, need[1050] * tool.section_m() * cell / (tool.flow_lpm[1] / 60.0));
    assert!((lower_bound_s(&floor, &tool, &need, at) - crossing).abs() < 1e-9);
}

#[test]
fn on_the_food_court_every_reached_needy_cell_gets_its_need_and_no_plan_beats_the_bound() {
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let tool = ToolConfig::default();
    let start = site.config.cleaners[0].start;
    // A busy floor, and one where only the hot spots need a dose (needy areas apart).
    for (seed, least) in [(3, 0.01), (11, 0.01), (7, 0.4)] {
        let heat = synthetic_heat(&site.grid, &site.config.sim, seed);
        let need = swath_need(&floor, &tool, least, &heat).expect("need");
        let bound = lower_bound_s(&floor, &tool, &need, start);
        assert!(bound > 0.0);
        let mut times = Vec::new();
        for p in [SwathPlanner::Uniform, SwathPlanner::Paper, SwathPlanner::Proxemap] {
            let plan = swath_plan(&floor, &tool, &need, p, start).expect("plan");
            assert!(min_dose_ratio(&plan, &need) >= 1.0 - 1e-9, "{p:?} seed {seed}: {}", min_dose_ratio(&plan, &need));
            assert!(plan.cost.time_s >= bound, "{p:?} seed {seed}: {} s under the bound {bound} s", plan.cost.time_s);
            // Cells no pass reaches are few (beside walls and between close furniture).
            let missed = uncovered(&plan, &need);
            let needy = need.iter().filter(|n| **n > 0.0).count();
            assert!(missed * 50 < needy, "{p:?} seed {seed}: {missed} of {needy} needy cells missed");
            for st in plan.passes.iter().flat_map(|p| &p.stations) {
                assert!(floor.snap(st.pos_m).is_some(), "{p:?}: a station off the floor at {:?}", st.pos_m);
                assert!(st
                    .flow_lpm
                    .iter()
                    .all(|q| *q == 0.0 || (tool.flow_lpm[0]..=tool.flow_lpm[1] + 1e-9).contains(q)));
                assert!(st.speed_mps <= tool.drive_speed_mps + 1e-9);
            }
            times.push((plan.cost.time_s, plan.cost.liquid_l));
        }
        // proxemap no slower and no wetter than the paper's rule on the same tool.
        assert!(times[2].0 <= times[1].0 && times[2].1 <= times[1].1, "seed {seed}: {times:?}");
    }
}

#[test]
fn shares_give_every_needy_cell_its_need_and_finish_sooner_than_one_cleaner() {
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let tool = ToolConfig::default();
    let heat = synthetic_heat(&site.grid, &site.config.sim, 5);
    let need = swath_need(&floor, &tool, 0.01, &heat).expect("need");
    let starts: Vec<[f64; 2]> = site.config.cleaners.iter().map(|c| c.start).collect();
    assert!(starts.len() >= 2);
    let one = swath_plan(&floor, &tool, &need, SwathPlanner::Proxemap, starts[0]).expect("one");
    let shares = swath_split(&floor, &tool, &need, &starts).expect("split");
    assert_eq!(shares.len(), starts.len());
    let span = shares.iter().map(|p| p.cost.time_s).fold(0.0, f64::max);
    assert!(span < one.cost.time_s, "{span} >= {}", one.cost.time_s);
    // Together they give every needy cell one cleaner reaches its need.
    let mut dose = vec![0.0; need.len()];
    for (i, p) in shares.iter().enumerate() {
        assert_eq!(p.start_m, starts[i]);
        for (d, x) in dose.iter_mut().zip(&p.dose) {
            *d += x;
        }
    }
    for k in 0..need.len() {
        if need[k] > 0.0 && one.dose[k] > 0.0 {
            assert!(dose[k] >= need[k] * (1.0 - 1e-9), "cell {k}: {} < {}", dose[k], need[k]);
        }
    }
}

#[test]
fn a_tool_that_cannot_spray_is_refused_saying_why() {
    let floor = open_floor(10, 10);
    let tool = ToolConfig { flow_lpm: [0.3, 0.1], ..ToolConfig::default() };
    let err = swath_need(&floor, &tool, 0.01, &[1.0; 100]).expect_err("refused");
    assert!(err.to_string().contains("flow_lpm"), "{err}");
}

#[test]
fn a_lone_needy_spot_is_planned_from_a_base_standing_just_off_the_floor_cells() {
    // The last needy cells of a live plan, 0.3 x 0.4 m, and a cleaner that reported a
    // position over furniture (seen in the hub: no route started there, so every pull got
    // an empty plan and the spot was never cleaned).
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let tool = site.config.cleaning.tool.clone();
    let w = site.grid.width as usize;
    let heat: Vec<f64> = (0..site.grid.len())
        .map(|k| if (73..=75).contains(&(k % w)) && (48..=51).contains(&(k / w)) { 1.0 } else { 0.0 })
        .collect();
    let need = swath_need(&floor, &tool, 0.01, &heat).expect("need");
    assert_eq!(need.iter().filter(|n| **n > 0.0).count(), 12);
    let off = [[2.55, 2.55], [6.55, 4.55], [9.55, 7.55], [1.55, 11.55]];
    for start in off {
        let routed = floor.route_start(start).expect("near the floor");
        assert!(routed != start, "{start:?} is on a floor cell: not the case tested");
    }
    for start in off.into_iter().chain(site.config.cleaners.iter().map(|c| c.start)) {
        for p in [SwathPlanner::Uniform, SwathPlanner::Paper, SwathPlanner::Proxemap] {
            let plan = swath_plan(&floor, &tool, &need, p, start).expect("plan");
            assert_eq!(uncovered(&plan, &need), 0, "{p:?} from {start:?}: {:?}", plan.cost);
            assert!(min_dose_ratio(&plan, &need) >= 1.0 - 1e-9, "{p:?} from {start:?}");
        }
        let split = swath_split_within(&floor, &tool, &need, &[start], 300.0).expect("split");
        assert_eq!(uncovered(&split[0], &need), 0, "the hub's split from {start:?}");
    }
}
