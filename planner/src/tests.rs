//! Planner tests over tiny drawn floors and the demo food court: coverage, doses,
//! free-floor moves, the split, and determinism.

use std::collections::BTreeMap;
use std::path::Path;

use site::{GridGeometry, Site};

use crate::floor::tests::floor_from_art;
use crate::*;

fn foodcourt() -> Site {
    Site::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("demo site loads")
}

/// The site's first cleaner, and the paper's baseline base.
fn models(site: &Site) -> [DoseModel; 2] {
    let cleaning = &site.config.cleaning;
    [DoseModel::for_cleaner(cleaning, &site.config.cleaners[0]), DoseModel::new(cleaning, 1.0, 1.0)]
}

/// Spray seconds delivered per cell, as the simulator measures them.
fn dose_by_cell(plan: &Plan, model: &DoseModel, cell_m: f64) -> BTreeMap<[u32; 2], f64> {
    let sim = simulate(model, cell_m, plan.start_m, &plan.steps);
    let mut out = BTreeMap::new();
    for (s, d) in plan.steps.iter().zip(&sim.dose_s) {
        if s.spray {
            *out.entry(s.cell).or_insert(0.0) += d;
        }
    }
    out
}

/// Every step on a floor cell holding it, every straight move on free map pixels.
fn assert_on_free_floor(site: &Site, floor: &Floor, plan: &Plan) {
    let g = floor.grid();
    let mut prev = plan.start_m;
    for (k, s) in plan.steps.iter().enumerate() {
        assert!(floor.is_floor(s.cell[0], s.cell[1]), "{}: step {k} on {:?}", plan.label, s.cell);
        assert_eq!(
            g.cell_of(s.pos_map_m[0], s.pos_map_m[1]),
            Some((s.cell[0], s.cell[1])),
            "{}: step {k} is not in its cell",
            plan.label
        );
        let p = s.pos_map_m;
        let n = (crate::sim::dist(prev, p) / 0.01).ceil().max(1.0) as usize;
        for t in 0..=n {
            let f = t as f64 / n as f64;
            let (x, y) = (prev[0] + (p[0] - prev[0]) * f, prev[1] + (p[1] - prev[1]) * f);
            assert!(
                site.map.box_is_free(x, y, x, y, 0.0),
                "{}: move {k} {prev:?} -> {p:?} crosses an obstacle at ({x:.3}, {y:.3})",
                plan.label
            );
        }
        prev = p;
    }
}

#[test]
fn tiny_rooms_are_zigzagged_and_only_needy_cells_sprayed() {
    // Top row first. `#` obstacle; digits are heat.
    let art = "
        0900
        0##0
        0000
    ";
    let floor = floor_from_art(&art.replace(|c: char| c.is_ascii_digit(), "."));
    let g = *floor.grid();
    let rows: Vec<&str> = art.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    let mut heat = vec![0.0; g.len()];
    for (r, row) in rows.iter().enumerate() {
        for (i, ch) in row.chars().enumerate() {
            let j = rows.len() as u32 - 1 - r as u32;
            heat[g.index(i as u32, j)] = f64::from(ch.to_digit(10).unwrap_or(0));
        }
    }
    let model = DoseModel::default();
    let start = g.centre(0, 0);
    let cells =
        |p: &Plan| -> Vec<(u32, u32, bool)> { p.steps.iter().map(|s| (s.cell[0], s.cell[1], s.spray)).collect() };
    // The bottom row east, the two side cells of the middle row as their own regions,
    // then the top row.
    let u = uniform(&floor, &model, start).expect("plan");
    let sprayed: Vec<(u32, u32)> = cells(&u).into_iter().filter(|c| c.2).map(|c| (c.0, c.1)).collect();
    assert_eq!(sprayed, vec![(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2), (2, 2), (1, 2), (0, 2), (0, 1)]);
    // Only the 9 is needy: one step, reached around the obstacle.
    let p = proxemap(&floor, &model, &heat, start).expect("plan");
    let needy: Vec<(u32, u32, bool)> = cells(&p).into_iter().filter(|c| c.2).collect();
    assert_eq!(needy, vec![(1, 2, true)]);
    assert_eq!(p.steps.last().map(|s| s.cell), Some([1, 2]));
    assert!((p.cost.spray_s - 0.12).abs() < 1e-12, "{:?}", p.cost);
}

#[test]
fn uniform_costs_on_tiny_rooms_worked_by_hand() {
    // 0.5 m/s, 0.5 m/s^2, 1 s per 90 degrees, 0.2 s per cell (crossed at 0.5 m/s), 1 mL/s.
    let model = DoseModel {
        uniform_cell_s: 0.2,
        spray_l_per_s: 0.001,
        min_heat_fraction: 0.0,
        max_speed_mps: 0.5,
        accel_mps2: 0.5,
        turn_s_per_90: 1.0,
    };
    let tri = |d: f64| 2.0 * (d / 0.5f64).sqrt();
    // (room, time s, turns, travel m): every move is a rest-to-rest triangle under the
    // 0.5 m/s cap, each cell's ramps cover its 0.2 s, so no standing.
    let cases = [
        ("...", tri(0.2), 0, 0.2),
        // East, stop, turn north, 0.1 m, stop, turn west, 0.1 m.
        ("..\n..", 3.0 * tri(0.1) + 2.0, 2, 0.3),
        // Three rows of two: two row changes.
        ("..\n..\n..", 5.0 * tri(0.1) + 4.0, 4, 0.5),
    ];
    for (art, time_s, turns, travel_m) in cases {
        let floor = floor_from_art(art);
        let g = *floor.grid();
        let plan = uniform(&floor, &model, g.centre(0, 0)).expect("plan");
        let c = plan.cost;
        let cells = g.len() as f64;
        assert!((c.time_s - time_s).abs() < 1e-9, "{art:?}: {} != {time_s}", c.time_s);
        assert!((c.liquid_l - 0.001 * 0.2 * cells).abs() < 1e-12, "{art:?}: {} L", c.liquid_l);
        assert!((c.travel_m - travel_m).abs() < 1e-9, "{art:?}: {} m", c.travel_m);
        assert_eq!((c.turns, c.cells_sprayed as usize), (turns, g.len()), "{art:?}");
        let wire = plan.to_proto_steps();
        assert_eq!(wire.len(), plan.steps.len());
        assert!(wire.iter().all(|w| (w.dwell_s - 0.2).abs() < 1e-6 && (w.speed_mps - 0.5).abs() < 1e-6));
    }
}

#[test]
fn uniform_covers_every_free_cell_exactly_once() {
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    assert_eq!(floor.unreachable_free_cells(), 0);
    let free = site.grid.free_cells(&site.map);
    for model in models(&site) {
        let plan = uniform(&floor, &model, [1.0, 1.0]).expect("plan");
        let mut count = vec![0u32; site.grid.len()];
        for s in plan.steps.iter().filter(|s| s.spray) {
            count[site.grid.index(s.cell[0], s.cell[1])] += 1;
        }
        for (k, (&n, &f)) in count.iter().zip(&free).enumerate() {
            assert_eq!(n, u32::from(f), "cell {k}: sprayed {n} times, free {f}");
        }
        assert_eq!(plan.cost.cells_sprayed as usize, free.iter().filter(|f| **f).count());
    }
}

#[test]
fn every_move_stays_on_free_floor() {
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let heat = synthetic_heat(&site.grid, &site.config.sim, 7);
    let [model, _] = models(&site);
    let need = demand(&floor, &model, &heat).expect("demand");
    let start = [1.0, 1.0];
    let mut plans =
        vec![uniform(&floor, &model, start).expect("uniform"), paper(&floor, &model, &heat, start).expect("paper")];
    for v in Variant::all().into_iter().filter(|v| v.max_gap_cells == 8 || v.max_gap_cells == 0) {
        plans.push(proxemap_variant(&floor, &model, &need, start, v).expect("variant"));
    }
    let cleaners: Vec<Cleaner> =
        [[1.0, 1.0], [15.0, 1.0], [8.0, 6.0]].iter().map(|&pos_map_m| Cleaner { pos_map_m, model }).collect();
    plans.extend(split(&floor, &need, &cleaners).expect("split").plans);
    for plan in &plans {
        assert_on_free_floor(&site, &floor, plan);
    }
}

#[test]
fn proxemap_doses_at_least_paper_and_spends_less() {
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let c = site.grid.resolution_m;
    for seed in [7, 11] {
        let heat = synthetic_heat(&site.grid, &site.config.sim, seed);
        for model in models(&site) {
            let need = demand(&floor, &model, &heat).expect("demand");
            let pa = paper(&floor, &model, &heat, [1.0, 1.0]).expect("paper");
            let px = proxemap(&floor, &model, &heat, [1.0, 1.0]).expect("proxemap");
            let paper_dwell: BTreeMap<[u32; 2], f64> = pa.steps.iter().map(|s| (s.cell, s.dwell_s)).collect();
            let got = dose_by_cell(&px, &model, c);
            for (k, &n) in need.iter().enumerate() {
                let cell = [(k % site.grid.width as usize) as u32, (k / site.grid.width as usize) as u32];
                let d = got.get(&cell).copied().unwrap_or(0.0);
                if n > 0.0 {
                    let want = paper_dwell[&cell];
                    assert!(
                        d >= want - 1e-9 && d >= n - 1e-9,
                        "seed {seed} cell {cell:?}: {d} < paper {want} / need {n}"
                    );
                } else {
                    assert_eq!(d, 0.0, "seed {seed} cell {cell:?} needs nothing but got {d}");
                }
            }
            let (a, b) = (&pa.cost, &px.cost);
            assert!(b.time_s < 0.8 * a.time_s, "seed {seed}: time {} vs paper {}", b.time_s, a.time_s);
            assert!(b.liquid_l < 0.8 * a.liquid_l, "seed {seed}: liquid {} vs paper {}", b.liquid_l, a.liquid_l);
        }
    }
}

#[test]
fn paper_dwell_is_the_rule_capped_by_the_top_speed() {
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let heat = synthetic_heat(&site.grid, &site.config.sim, 7);
    let c = site.grid.resolution_m;
    for model in models(&site) {
        let need = demand(&floor, &model, &heat).expect("demand");
        let plan = paper(&floor, &model, &heat, [1.0, 1.0]).expect("plan");
        let mut hottest = 0.0f64;
        for s in plan.steps.iter().filter(|s| s.spray) {
            let n = need[site.grid.index(s.cell[0], s.cell[1])];
            let speed = if n > 0.0 { (c / n).min(model.max_speed_mps) } else { model.max_speed_mps };
            assert!((s.speed_mps - speed).abs() < 1e-12, "{s:?} needs {n}");
            assert!((s.dwell_s - c / speed).abs() < 1e-12, "{s:?} needs {n}");
            hottest = hottest.max(s.dwell_s);
        }
        // The hottest cell gets the uniform time when the base can cross a cell that fast.
        let want = model.uniform_cell_s.max(c / model.max_speed_mps);
        assert!((hottest - want).abs() < 1e-12, "hottest {hottest} != {want}");
    }
}

#[test]
fn the_default_model_reproduces_the_paper_baseline() {
    // Table 1, map 3: about 200 m^2 of zig-zag in 41.91 min with 1.58 L.
    let grid = GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 160, height: 125 };
    let floor = Floor::from_mask(grid, vec![true; grid.len()]);
    let plan = uniform(&floor, &DoseModel::default(), [0.05, 0.05]).expect("plan");
    let min = plan.cost.time_s / 60.0;
    assert!((min - 41.91).abs() < 0.1 * 41.91, "{min} min");
    assert!((plan.cost.liquid_l - 1.58).abs() < 0.02 * 1.58, "{} L", plan.cost.liquid_l);
    assert_eq!(plan.cost.turns, 2 * 124);
}

/// Cells (i, j) of a demand map, as a sorted list.
fn needy_cells(need: &[f64], g: &GridGeometry) -> Vec<[u32; 2]> {
    let w = g.width as usize;
    let mut v: Vec<[u32; 2]> =
        (0..need.len()).filter(|&k| need[k] > 0.0).map(|k| [(k % w) as u32, (k / w) as u32]).collect();
    v.sort_unstable();
    v
}

fn sprayed_cells(plans: &[Plan]) -> Vec<[u32; 2]> {
    let mut v: Vec<[u32; 2]> = plans.iter().flat_map(|p| p.steps.iter().filter(|s| s.spray).map(|s| s.cell)).collect();
    v.sort_unstable();
    v
}

#[test]
fn the_split_partitions_the_work_and_balances_it() {
    // A room mirrored about its middle, mirrored heat, mirrored cleaners.
    let floor = floor_from_art(
        "
        ........................................
        ........................................
        .....###......................###.......
        .....###......................###.......
        ........................................
        ........................................
        ",
    );
    // (Mirror i -> 39 - i: the blocks sit at 5..7 and 32..34.)
    let g = *floor.grid();
    let mut heat = vec![0.0; g.len()];
    for j in 0..g.height {
        for i in 0..g.width {
            let d = |ci: f64, cj: f64| (f64::from(i) - ci).powi(2) + (f64::from(j) - cj).powi(2);
            heat[g.index(i, j)] = (-d(9.0, 2.0) / 8.0).exp() + (-d(30.0, 2.0) / 8.0).exp();
        }
    }
    let model = DoseModel::default();
    let need = demand(&floor, &model, &heat).expect("demand");
    let cleaners = [g.centre(1, 0), g.centre(38, 0)].map(|pos_map_m| Cleaner { pos_map_m, model });
    let s = split(&floor, &need, &cleaners).expect("split");
    assert_eq!(s.plans.len(), 2);
    // Mirrored, but not to the second: each side keeps its fastest variant, and the greedy
    // chaining of the `Cover` lanes breaks ties one way, so the sides' best plans may
    // differ by a few percent.
    assert!(s.balance() <= 1.1, "{:?}", s.makespans_s());
    let cells = sprayed_cells(&s.plans);
    let mut unique = cells.clone();
    unique.dedup();
    assert_eq!(cells, unique, "a cell went to two cleaners");
    assert_eq!(cells, needy_cells(&need, &g));

    // The demo site among three: still a partition, and no worse than 1.3 apart.
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let heat = synthetic_heat(&site.grid, &site.config.sim, 7);
    let [model, _] = models(&site);
    let need = demand(&floor, &model, &heat).expect("demand");
    let cleaners = [[1.0, 1.0], [15.0, 1.0], [8.0, 6.0]].map(|pos_map_m| Cleaner { pos_map_m, model });
    let s = split(&floor, &need, &cleaners).expect("split");
    let cells = sprayed_cells(&s.plans);
    let mut unique = cells.clone();
    unique.dedup();
    assert_eq!(cells, unique, "a cell went to two cleaners");
    assert_eq!(cells, needy_cells(&need, &site.grid));
    assert!(s.balance() <= 1.3, "{:?}", s.makespans_s());
    let whole = proxemap_for(&floor, &model, &need, [1.0, 1.0]).expect("plan");
    let longest = s.makespans_s().into_iter().fold(0.0, f64::max);
    assert!(longest < 0.6 * whole.cost.time_s, "{longest} vs {} alone", whole.cost.time_s);
}

#[test]
fn plans_are_deterministic() {
    let site = foodcourt();
    let heat = synthetic_heat(&site.grid, &site.config.sim, 3);
    assert_eq!(heat, synthetic_heat(&site.grid, &site.config.sim, 3));
    let [model, _] = models(&site);
    let run = || {
        let floor = Floor::of_site(&site);
        let need = demand(&floor, &model, &heat).expect("demand");
        let cleaners = [[1.0, 1.0], [15.0, 1.0]].map(|pos_map_m| Cleaner { pos_map_m, model });
        (proxemap(&floor, &model, &heat, [7.5, 0.5]).expect("plan"), split(&floor, &need, &cleaners).expect("split"))
    };
    assert_eq!(run(), run());
}

#[test]
fn starts_off_the_floor_are_snapped_or_refused() {
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let model = DoseModel::default();
    // On a table top, 0.45 m from its edge: stepped off onto the floor first.
    let plan = uniform(&floor, &model, [3.2, 2.6]).expect("snapped");
    let first = plan.steps[0];
    assert!(!first.spray && floor.is_floor(first.cell[0], first.cell[1]));
    // Off the map altogether.
    let err = uniform(&floor, &model, [-5.0, -5.0]).expect_err("refused");
    assert!(matches!(err, PlanError::StartOffFloor { .. }), "{err}");
    // A bad model and a heat of the wrong size are refused too.
    let bad = DoseModel { accel_mps2: 0.0, ..model };
    assert!(matches!(uniform(&floor, &bad, [1.0, 1.0]), Err(PlanError::BadModel { .. })));
    assert!(matches!(proxemap(&floor, &model, &[1.0], [1.0, 1.0]), Err(PlanError::HeatSize { .. })));
}

#[test]
fn a_one_cell_plan_from_a_base_standing_just_off_the_floor_cells_reaches_a_lone_spot() {
    // As `swath_tests::a_lone_needy_spot_is_planned_from_a_base_standing_just_off_the_floor_cells`,
    // for the one-cell nozzle: the plan starts from the nearest floor cell.
    let site = foodcourt();
    let floor = Floor::of_site(&site);
    let [model, _] = models(&site);
    let w = site.grid.width as usize;
    let spot = |k: usize| (73..=75).contains(&(k % w)) && (48..=51).contains(&(k / w));
    let heat: Vec<f64> = (0..site.grid.len()).map(|k| if spot(k) { 1.0 } else { 0.0 }).collect();
    let need = demand(&floor, &model, &heat).expect("need");
    let start = [2.55, 2.55];
    assert!(floor.route_start(start) != Some(start), "{start:?} is on a floor cell: not the case tested");
    for (name, plan) in
        [("proxemap", proxemap_for(&floor, &model, &need, start)), ("paper", paper(&floor, &model, &heat, start))]
    {
        let plan = plan.expect("plan");
        let dosed = dose_by_cell(&plan, &model, site.grid.resolution_m);
        let missed =
            (0..need.len()).filter(|&k| spot(k) && !dosed.contains_key(&[(k % w) as u32, (k / w) as u32])).count();
        assert_eq!(missed, 0, "{name} from {start:?}: {} steps", plan.steps.len());
    }
}
