//! The hub's planner without Zenoh: leases never share a cell, a lost cleaner's cells go
//! to the others, re-sent progress counts once, and cleaning resets the soiling.

use std::collections::BTreeSet;
use std::path::Path;

use proto::{CleanerState, PlanRequest, Progress};
use site::Site;

use super::*;
use crate::state::HubState;
use crate::ClockMode;

fn setup(max_plan_s: f64) -> (Site, HubState, Planner) {
    let mut site =
        Site::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("demo site loads");
    site.config.cleaning.max_plan_s = max_plan_s;
    let mut state = HubState::new(&site, ClockMode::Source);
    state.now_ns = 1_000_000_000_000;
    // Soiling in two patches, south-west and north-east, 10 person-seconds at the peak.
    let g = state.geom;
    for j in 0..g.height {
        for i in 0..g.width {
            let [x, y] = g.centre(i, j);
            let k = g.index(i, j);
            let blob = |cx: f64, cy: f64| 10.0 * (-((x - cx).powi(2) + (y - cy).powi(2)) / 0.5).exp();
            state.soil[k] = (blob(3.0, 1.5) + blob(12.0, 8.0)) as f32;
        }
    }
    let planner = Planner::new(&site);
    (site, state, planner)
}

fn req(c: &str, pos: [f32; 2]) -> PlanRequest {
    PlanRequest { version: proto::VERSION, cleaner: c.into(), pos_map_m: Some(pos) }
}

fn sprayed(p: &CleaningPlan) -> BTreeSet<[u32; 2]> {
    p.steps.iter().filter(|s| s.dwell_s > 0.0).map(|s| s.cell).collect()
}

fn progress(c: &str, plan: &CleaningPlan, seq: u64, cells: Vec<[u32; 2]>) -> Progress {
    Progress {
        version: proto::VERSION,
        cleaner: c.into(),
        plan_id: plan.plan_id,
        seq,
        stamp_ns: 0,
        state: CleanerState::Cleaning,
        pos_map_m: [1.0, 1.0],
        cells_done: cells.len() as u32,
        cells_total: plan.steps.len() as u32,
        litres_used: 0.01,
        elapsed_s: 1.0,
        cells_done_new: cells,
    }
}

/// Every leased cell has one owner, and every needy cell is leased.
fn assert_partition(planner: &Planner, needy: &BTreeSet<usize>) {
    let owners = planner.owners();
    for (k, who) in &owners {
        assert_eq!(who.len(), 1, "cell {k} leased to {who:?}");
    }
    let leased: BTreeSet<usize> = owners.keys().copied().collect();
    assert_eq!(&leased, needy, "leases do not cover the needy cells");
}

#[test]
fn two_cleaners_share_the_work_and_a_lost_ones_cells_go_to_the_other() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let needy: BTreeSet<usize> =
        planner.need(&state).iter().enumerate().filter(|(_, n)| **n > 0.0).map(|(k, _)| k).collect();
    assert!(needy.len() > 100, "{} needy cells", needy.len());
    let a = planner.plan(&state, &req("cleaner-1", [1.0, 1.0]), &live);
    // cleaner-2's share was made in the same split and is waiting for it.
    let pushed: Vec<CleaningPlan> = std::mem::take(&mut planner.outbox);
    assert_eq!(pushed.iter().map(|p| p.cleaner.as_str()).collect::<Vec<_>>(), vec!["cleaner-2"]);
    let b = planner.plan(&state, &req("cleaner-2", [15.0, 1.0]), &live);
    assert_eq!(b, pushed[0], "the waiting share is handed over as it is");
    let (sa, sb) = (sprayed(&a), sprayed(&b));
    assert!(!sa.is_empty() && !sb.is_empty());
    assert!(sa.is_disjoint(&sb), "a cell given to both cleaners");
    assert_partition(&planner, &needy);

    // cleaner-1 cleans a few cells, then its liveliness goes: the rest is cleaner-2's.
    let done: Vec<[u32; 2]> = sa.iter().take(10).copied().collect();
    assert!(planner.progress(&mut state, &progress("cleaner-1", &a, 1, done.clone())));
    let why = planner.revise(&state, &live[1..]);
    assert_eq!(why, Some(Revision::CleanerLost));
    let revised = std::mem::take(&mut planner.outbox);
    assert_eq!(revised.len(), 1);
    assert_eq!(revised[0].cleaner, "cleaner-2");
    let now_b = sprayed(&revised[0]);
    let left_a: BTreeSet<[u32; 2]> = sa.iter().filter(|c| !done.contains(c)).copied().collect();
    assert!(left_a.is_subset(&now_b), "cleaner-1's unfinished cells are not all cleaner-2's");
    assert!(done.iter().all(|c| !now_b.contains(c)), "cleaned cells planned again");
    let needy_now: BTreeSet<usize> =
        planner.need(&state).iter().enumerate().filter(|(_, n)| **n > 0.0).map(|(k, _)| k).collect();
    assert_partition(&planner, &needy_now);
    // Nothing changed since: no revision.
    assert_eq!(planner.revise(&state, &live[1..]), None);
}

#[test]
fn progress_counts_once_and_cleaning_resets_the_soiling() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string()];
    let a = planner.plan(&state, &req("cleaner-1", [1.0, 1.0]), &live);
    let cells: Vec<[u32; 2]> = sprayed(&a).into_iter().take(5).collect();
    let k = state.geom.index(cells[0][0], cells[0][1]);
    let before = state.soil[k];
    assert!(before > 0.0);
    let p = progress("cleaner-1", &a, 7, cells.clone());
    assert!(planner.progress(&mut state, &p));
    assert!(!planner.progress(&mut state, &p), "a re-sent report counted twice");
    assert_eq!(state.soil[k], 0.0);
    let t = planner.totals();
    assert_eq!((t.cells_cleaned, t.duplicate_progress, t.plans), (5, 1, 1));
    // The whole run's heat still holds what was cleaned away.
    assert!((planner.total_heat(&state)[k] - f64::from(before)).abs() < 1e-4);
    // People come back to the same spot: it is needy again, and cleaning it again recurs.
    state.soil[k] = 50.0;
    assert!(planner.progress(&mut state, &progress("cleaner-1", &a, 8, vec![cells[0]])));
    let t = planner.totals();
    assert_eq!((t.recurrences, t.recurring_cells), (1, 1));
    assert_eq!(t.most_cleaned[0], [cells[0][0], cells[0][1], 2]);
}

#[test]
fn plans_are_cut_to_max_plan_s_and_the_rest_waits() {
    let (_site, state, mut planner) = setup(20.0);
    let live = vec!["cleaner-1".to_string()];
    let a = planner.plan(&state, &req("cleaner-1", [1.0, 1.0]), &live);
    let model = planner.model("cleaner-1");
    let steps: Vec<planner::Step> = a
        .steps
        .iter()
        .map(|s| planner::Step {
            cell: s.cell,
            pos_map_m: [f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1])],
            dwell_s: f64::from(s.dwell_s),
            speed_mps: f64::from(s.speed_mps),
            spray: s.dwell_s > 0.0,
        })
        .collect();
    let t = planner::simulate(&model, 0.1, [1.0, 1.0], &steps).cost.time_s;
    // Costed from the wire's f32 steps, as a cleaner does.
    assert!(t <= 20.0 + 1e-3 && t > 10.0, "plan of {t} s");
    // What was cut off is not new: no hot-spot revision for it.
    assert_eq!(planner.revise(&state, &live), None);
}

#[test]
fn a_cleaner_working_without_a_lease_is_given_work_or_told_to_stop() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string()];
    // cleaner-1 resumed a plan from an earlier hub: this hub holds no lease for it.
    let stale = CleaningPlan {
        version: proto::VERSION,
        plan_id: 99,
        cleaner: "cleaner-1".into(),
        stamp_ns: 0,
        lease_until_ns: 0,
        resolution_m: 0.1,
        steps: vec![],
    };
    assert!(planner.progress(&mut state, &progress("cleaner-1", &stale, 1, vec![])));
    assert_eq!(planner.revise(&state, &live), Some(Revision::CleanerJoined));
    let out = std::mem::take(&mut planner.outbox);
    assert_eq!(out.len(), 1);
    assert!(!out[0].steps.is_empty(), "the outstanding work is its");
    // Nothing left to do: the next stale report gets it an empty plan, once.
    state.soil.iter_mut().for_each(|s| *s = 0.0);
    planner.leases.clear();
    assert!(planner.progress(&mut state, &progress("cleaner-1", &stale, 2, vec![])));
    assert_eq!(planner.revise(&state, &live), Some(Revision::CleanerJoined));
    let out = std::mem::take(&mut planner.outbox);
    assert_eq!((out.len(), out[0].steps.len()), (1, 0));
    assert_eq!(planner.revise(&state, &live), None);
}

#[test]
fn the_paper_baselines_plan_live_for_one_cleaner() {
    for kind in [PlannerKind::Paper, PlannerKind::Uniform] {
        let (mut site, state, _) = setup(300.0);
        site.config.cleaning.planner = kind;
        let mut planner = Planner::new(&site);
        let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
        let a = planner.plan(&state, &req("cleaner-1", [1.0, 1.0]), &live);
        // One whole pass over the floor, as the paper's robot makes, not cut to max_plan_s.
        let floor = planner.floor().mask().iter().filter(|f| **f).count();
        assert_eq!(sprayed(&a).len(), floor, "{kind:?}: the pass sprays every floor cell");
        let b = planner.plan(&state, &req("cleaner-2", [15.0, 1.0]), &live);
        assert!(sprayed(&b).is_empty(), "{kind:?}: the second cleaner waits");
        assert_eq!(planner.lease_of("cleaner-1").map(|p| p.plan_id), Some(a.plan_id));
    }
}

#[test]
fn planning_off_the_lock_is_done_again_when_another_split_came_first() {
    let (_, state, mut planner) = setup(1e6);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let r1 = req("cleaner-1", [1.0, 1.0]);
    let Pull::Work(job) = planner.pull(&state, &r1, &live) else { panic!("nothing to plan") };
    let made = job.run();
    // cleaner-2 pulls and commits a split while cleaner-1's plan was being made.
    let b = planner.plan(&state, &req("cleaner-2", [15.0, 1.0]), &live);
    assert!(!sprayed(&b).is_empty());
    assert!(planner.pulled(&state, &r1, &job, made).is_none(), "a stale job was taken");
    // (cleaner-2's split gave cleaner-1 a plan, which its next pull takes as it is.)
    let ready = planner.plan(&state, &r1, &live);
    assert_eq!(planner.lease_of("cleaner-1").map(|p| p.plan_id), Some(ready.plan_id));
    // Cells cleaned while a job is made are passed, not sprayed, by its plan.
    let (_, mut state, mut planner) = setup(1e6);
    let Pull::Work(job) = planner.pull(&state, &r1, &live) else { panic!("nothing to plan") };
    let made = job.run();
    let gone: Vec<[u32; 2]> =
        made.iter().flat_map(|p| p.steps.iter().filter(|s| s.spray).map(|s| s.cell)).take(30).collect();
    state.cleaned(&gone);
    let a = planner.pulled(&state, &r1, &job, made).expect("current job");
    assert!(gone.iter().all(|c| !sprayed(&a).contains(c)), "a cleaned cell is sprayed again");
    // Every cell still needy is leased once, the cleaned ones to no one.
    let needy: BTreeSet<usize> =
        planner.need(&state).iter().enumerate().filter(|(_, n)| **n > 0.0).map(|(k, _)| k).collect();
    assert!(gone.iter().all(|&[i, j]| !needy.contains(&state.geom.index(i, j))));
    assert_partition(&planner, &needy);
}

#[test]
fn a_position_off_the_floor_is_counted_and_does_not_stop_the_others() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    // cleaner-2 says it stands 9 km away (within the wire's limits, off the floor), once
    // in a plan request and once in a progress report with a cell off the grid.
    let a = planner.plan(&state, &req("cleaner-1", [1.0, 1.0]), &live);
    let mut far = progress("cleaner-2", &a, 1, vec![[100_000, 3]]);
    far.pos_map_m = [9000.0, 9000.0];
    planner.progress(&mut state, &far);
    let b = planner.plan(&state, &req("cleaner-2", [9000.0, 9000.0]), &live);
    assert_eq!(planner.totals().off_floor_reports, 3);
    // Both still have work, split as before: cleaner-2 plans from where it was last placed
    // (its start in the site), not from 9 km away.
    let (sa, sb) = (sprayed(&a), sprayed(&b));
    assert!(!sa.is_empty() && !sb.is_empty(), "{} and {} cells", sa.len(), sb.len());
    assert!(sa.is_disjoint(&sb));
}
