//! The hub's planner without Zenoh: leases never share a cell, a lost cleaner's cells go
//! to the others, re-sent progress counts once, and cleaning resets the soiling.

use std::collections::BTreeSet;
use std::path::Path;

use proto::{CleanerState, PlanRequest, Progress};
use site::Site;

use super::*;
use crate::lease::LeaseBook;
use crate::state::HubState;
use crate::ClockMode;

/// The food court with its nozzle bar (the site's tool).
fn setup(max_plan_s: f64) -> (Site, HubState, Planner) {
    setup_tool(max_plan_s, ToolProfile::Sprayer)
}

/// The food court planning for `profile`'s tool.
fn setup_tool(max_plan_s: f64, profile: ToolProfile) -> (Site, HubState, Planner) {
    let mut site =
        Site::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("demo site loads");
    site.config.cleaning.max_plan_s = max_plan_s;
    site.config.cleaning.tool.profile = profile;
    let mut state = HubState::new(&site, ClockMode::Source);
    state.now_ns = 1_000_000_000_000;
    // Soiling in two patches, south-west and north-east, 10 person-seconds at the peak.
    let g = state.geom;
    for j in 0..g.height {
        for i in 0..g.width {
            let [x, y] = g.centre(i, j);
            let k = g.index(i, j);
            let blob = |cx: f64, cy: f64| 10.0 * (-((x - cx).powi(2) + (y - cy).powi(2)) / 0.5).exp();
            state.soil.set(k, (blob(3.0, 1.5) + blob(12.0, 8.0)) as f32);
        }
    }
    let planner = Planner::new(&site);
    (site, state, planner)
}

fn req(c: &str, pos: [f32; 2]) -> PlanRequest {
    PlanRequest { version: proto::VERSION, cleaner: c.into(), pos_map_m: Some(pos) }
}

/// The cells `p` cleans (its lease), whichever the tool.
fn sprayed(p: &CleaningPlan) -> BTreeSet<[u32; 2]> {
    p.cleaned_cells().into_iter().collect()
}

/// The cells a job's plan cleans.
fn made_cells(m: &Made, g: &site::GridGeometry) -> Vec<[u32; 2]> {
    match m {
        Made::Cell(p) => p.steps.iter().filter(|s| s.spray).map(|s| s.cell).collect(),
        Made::Bar(p) => {
            p.targets.iter().map(|&(k, _)| [(k % g.width as usize) as u32, (k / g.width as usize) as u32]).collect()
        }
    }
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

/// Every leased cell has one owner, and every needy cell is leased; on a nozzle bar, every
/// needy cell a pass of the bar reaches (a cell in a nook narrower than the bar's centre
/// can get to is no plan's: here a handful of the food court's).
fn assert_partition(planner: &Planner, needy: &BTreeSet<usize>) {
    let owners = planner.owners();
    for (k, who) in &owners {
        assert_eq!(who.len(), 1, "cell {k} leased to {who:?}");
    }
    let leased: BTreeSet<usize> = owners.keys().copied().collect();
    match planner.tool() {
        None => assert_eq!(&leased, needy, "leases do not cover the needy cells"),
        Some(_) => {
            assert!(leased.is_subset(needy), "a cell leased that needs nothing");
            let missed = needy.len() - leased.len();
            assert!(missed * 50 <= needy.len(), "{missed} of {} needy cells in no lease", needy.len());
        }
    }
}

#[test]
fn two_cleaners_share_the_work_and_a_lost_ones_cells_go_to_the_other() {
    two_cleaners_share(ToolProfile::Sprayer);
    two_cleaners_share(ToolProfile::PaperTable1);
}

fn two_cleaners_share(profile: ToolProfile) {
    let (_site, mut state, mut planner) = setup_tool(1e9, profile);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let needy: BTreeSet<usize> =
        planner.need(&state).iter().enumerate().filter(|(_, n)| **n > 0.0).map(|(k, _)| k).collect();
    assert!(needy.len() > 100, "{} needy cells", needy.len());
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    // cleaner-2's share was made in the same split and is waiting for it.
    let pushed: Vec<CleaningPlan> = std::mem::take(&mut planner.outbox);
    assert_eq!(pushed.iter().map(|p| p.cleaner.as_str()).collect::<Vec<_>>(), vec!["cleaner-2"]);
    let b = ask(&mut planner, &state, &req("cleaner-2", [15.0, 1.0]), &live).expect("live");
    assert_eq!(b, pushed[0], "the waiting share is handed over as it is");
    let (sa, sb) = (sprayed(&a), sprayed(&b));
    assert!(!sa.is_empty() && !sb.is_empty());
    assert!(sa.is_disjoint(&sb), "a cell given to both cleaners");
    assert_partition(&planner, &needy);

    // cleaner-1 cleans a few cells, then its liveliness goes: the rest is cleaner-2's.
    let done: Vec<[u32; 2]> = sa.iter().take(10).copied().collect();
    assert!(planner.progress(&mut state, &progress("cleaner-1", &a, 1, done.clone())).expect("known"));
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
fn a_plan_ended_unfinished_gives_its_cells_back_at_once() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let planned = sprayed(&a);
    let done: Vec<[u32; 2]> = planned.iter().take(5).copied().collect();
    let held = |planner: &Planner| planner.owners().keys().copied().collect::<BTreeSet<usize>>();
    let g = state.geom;
    let k = |c: &[u32; 2]| g.index(c[0], c[1]);
    let left: BTreeSet<usize> = planned.iter().filter(|c| !done.contains(c)).map(k).collect();
    assert!(left.is_subset(&held(&planner)));
    // Its base aborted the path: the last report says Done with five cells of many.
    let mut p = progress("cleaner-1", &a, 9, done.clone());
    p.state = CleanerState::Done;
    assert!(planner.progress(&mut state, &p).expect("known"));
    assert!(planner.lease_of("cleaner-1").is_none(), "the lease ended with the plan");
    assert!(held(&planner).is_disjoint(&left), "the cells not cleaned are no one's");
    assert_eq!(planner.totals().returned_cells, left.len() as u64);
    // The next plan made takes them up (here its own, asked again where it stopped).
    let b = ask(&mut planner, &state, &req("cleaner-1", [2.0, 2.0]), &live).expect("live");
    assert_ne!(b.plan_id, a.plan_id);
    let mine: BTreeSet<usize> = sprayed(&b).iter().map(k).collect();
    assert!(left.is_subset(&mine), "{} of {} returned cells replanned", left.intersection(&mine).count(), left.len());
    assert!(done.iter().all(|c| !mine.contains(&k(c))), "cleaned cells planned again");
}

#[test]
fn progress_counts_once_and_cleaning_resets_the_soiling() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let cells: Vec<[u32; 2]> = sprayed(&a).into_iter().take(5).collect();
    let k = state.geom.index(cells[0][0], cells[0][1]);
    let before = state.soil[k];
    assert!(before > 0.0);
    let p = progress("cleaner-1", &a, 7, cells.clone());
    assert!(planner.progress(&mut state, &p).expect("known"));
    assert!(!planner.progress(&mut state, &p).expect("known"), "a re-sent report counted twice");
    assert_eq!(state.soil[k], 0.0);
    let t = planner.totals();
    assert_eq!((t.cells_cleaned, t.duplicate_progress, t.plans), (5, 1, 1));
    // The whole run's heat still holds what was cleaned away.
    assert!((planner.total_heat(&state)[k] - f64::from(before)).abs() < 1e-4);
    // People come back to the same spot: it is needy again, and cleaning it again recurs.
    state.soil.set(k, 50.0);
    assert!(planner.progress(&mut state, &progress("cleaner-1", &a, 8, vec![cells[0]])).expect("known"));
    let t = planner.totals();
    assert_eq!((t.recurrences, t.recurring_cells), (1, 1));
    assert_eq!(t.most_cleaned[0], [cells[0][0], cells[0][1], 2]);
}

#[test]
fn plans_are_cut_to_max_plan_s_and_the_rest_waits() {
    let (_site, state, mut planner) = setup_tool(20.0, ToolProfile::PaperTable1);
    let live = vec!["cleaner-1".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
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
fn nozzle_bar_plans_are_cut_to_max_plan_s_and_lease_only_what_they_dose_in_full() {
    let (_site, state, mut planner) = setup(30.0);
    let live = vec!["cleaner-1".to_string()];
    let Pull::Work(job) = planner.pull(&state, &req("cleaner-1", [1.0, 1.0]), &live) else { panic!("nothing to plan") };
    let made = job.run();
    let Some(Made::Bar(p)) = made.first() else { panic!("no bar plan: {made:?}") };
    assert!(p.time_s <= 30.0 + 1e-9 && p.time_s > 15.0, "plan of {} s", p.time_s);
    assert_eq!((p.tool.sections, p.tool.swath_m), (3, 0.6));
    // Every step of the path is on the floor, every target needy, each once.
    let g = state.geom;
    let need = planner.need(&state);
    assert!(p
        .steps
        .iter()
        .all(|s| planner.floor().snap([f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1])]).is_some()));
    let targets: BTreeSet<usize> = p.targets.iter().map(|t| t.0).collect();
    assert_eq!(targets.len(), p.targets.len());
    assert!(!targets.is_empty() && targets.iter().all(|&k| need[k] > 0.0));
    // The plan handed out is that plan, its targets the lease; the cut-off rest waits
    // without a revision.
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    assert!(a.tool.is_some() && !a.steps.is_empty());
    let leased: BTreeSet<usize> = sprayed(&a).iter().map(|c| g.index(c[0], c[1])).collect();
    assert_eq!(leased, planner.owners().keys().copied().collect::<BTreeSet<usize>>());
    let needy = need.iter().filter(|n| **n > 0.0).count();
    assert!(leased.len() < needy, "{} of {needy} needy cells in a 30 s plan", leased.len());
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
        hub_epoch: 5,
        cleaner: "cleaner-1".into(),
        stamp_ns: 0,
        lease_until_ns: 0,
        resolution_m: 0.1,
        steps: vec![],
        tool: None,
        targets: vec![],
    };
    assert!(planner.progress(&mut state, &progress("cleaner-1", &stale, 1, vec![])).expect("known"));
    assert_eq!(planner.revise(&state, &live), Some(Revision::CleanerJoined));
    let out = std::mem::take(&mut planner.outbox);
    assert_eq!(out.len(), 1);
    assert!(!out[0].steps.is_empty(), "the outstanding work is its");
    // Nothing left to do: the next stale report gets it an empty plan, once.
    state.soil.replace(vec![0.0; state.soil.len()]);
    planner.leases.release("cleaner-1");
    assert!(planner.progress(&mut state, &progress("cleaner-1", &stale, 2, vec![])).expect("known"));
    assert_eq!(planner.revise(&state, &live), Some(Revision::CleanerJoined));
    let out = std::mem::take(&mut planner.outbox);
    assert_eq!((out.len(), out[0].steps.len()), (1, 0));
    assert_eq!(planner.revise(&state, &live), None);
}

#[test]
fn the_paper_baselines_plan_live_for_one_cleaner() {
    for kind in [PlannerKind::Paper, PlannerKind::Uniform] {
        let (mut site, state, _) = setup_tool(300.0, ToolProfile::PaperTable1);
        site.config.cleaning.planner = kind;
        let mut planner = Planner::new(&site);
        let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
        let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
        // One whole pass over the floor, as the paper's robot makes, not cut to max_plan_s.
        let floor = planner.floor().mask().iter().filter(|f| **f).count();
        assert_eq!(sprayed(&a).len(), floor, "{kind:?}: the pass sprays every floor cell");
        let b = ask(&mut planner, &state, &req("cleaner-2", [15.0, 1.0]), &live).expect("live");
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
    let b = ask(&mut planner, &state, &req("cleaner-2", [15.0, 1.0]), &live).expect("live");
    assert!(!sprayed(&b).is_empty());
    assert!(planner.pulled(&state, &r1, &job, made).is_none(), "a stale job was taken");
    // (cleaner-2's split gave cleaner-1 a plan, which its next pull takes as it is.)
    let ready = ask(&mut planner, &state, &r1, &live).expect("live");
    assert_eq!(planner.lease_of("cleaner-1").map(|p| p.plan_id), Some(ready.plan_id));
    // Cells cleaned while a job is made are passed, not sprayed, by its plan.
    let (_, mut state, mut planner) = setup(1e6);
    let Pull::Work(job) = planner.pull(&state, &r1, &live) else { panic!("nothing to plan") };
    let made = job.run();
    let gone: Vec<[u32; 2]> = made.iter().flat_map(|m| made_cells(m, &state.geom)).take(30).collect();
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
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let mut far = progress("cleaner-2", &a, 1, vec![[100_000, 3]]);
    far.pos_map_m = [9000.0, 9000.0];
    planner.progress(&mut state, &far).expect("cleaner-2 is in the site");
    let b = ask(&mut planner, &state, &req("cleaner-2", [9000.0, 9000.0]), &live).expect("live");
    assert_eq!(planner.totals().off_floor_reports, 3);
    // Both still have work, split as before: cleaner-2 plans from where it was last placed
    // (its start in the site), not from 9 km away.
    let (sa, sb) = (sprayed(&a), sprayed(&b));
    assert!(!sa.is_empty() && !sb.is_empty(), "{} and {} cells", sa.len(), sb.len());
    assert!(sa.is_disjoint(&sb));
}

// ---- Hardening: what a peer can make the planner do (fail-first versions). ----

/// `cleaner`'s plan, if it gets one.
fn ask(planner: &mut Planner, state: &HubState, r: &PlanRequest, live: &[String]) -> Option<CleaningPlan> {
    planner.plan(state, r, live)
}

/// A report as it arrives: encoded, on its cleaner's key, through `input::progress`.
fn send(state: &mut HubState, planner: &mut Planner, p: &Progress) -> Result<(), crate::input::Refused> {
    let key = proto::keys::progress(&state.site_id.clone(), &p.cleaner);
    let bytes = proto::encode(p, proto::Format::Postcard);
    crate::input::progress(state, planner, &key, &bytes, proto::Format::Postcard, &proto::Limits::default())
}

/// Cleaners the planner keeps anything for.
fn cleaners_tracked(planner: &Planner) -> usize {
    planner.ledger.cleaners_kept()
}

/// Plans whose reports the planner keeps one entry for, for `cleaner`.
fn plans_kept(planner: &Planner, cleaner: &str) -> usize {
    planner.ledger.plans_kept(cleaner)
}

/// Cells refused from reports (not in the sender's lease, or repeated).
fn refused_cells(planner: &Planner) -> u64 {
    planner.totals().refused_cells
}

fn set_clean_count(planner: &mut Planner, k: usize, n: u32) {
    planner.ledger.set_clean_count(k, n);
}

#[test]
fn a_plan_query_from_a_cleaner_without_a_token_gets_no_lease_and_moves_nothing() {
    let (_site, state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("cleaner-1 is live");
    let b = ask(&mut planner, &state, &req("cleaner-2", [15.0, 1.0]), &live).expect("cleaner-2 is live");
    planner.outbox.clear();
    let owners = planner.owners();
    // Neither an invented id nor a cleaner of the site whose token is gone gets a lease.
    for who in ["ghost", "cleaner-3"] {
        assert_eq!(ask(&mut planner, &state, &req(who, [8.0, 5.0]), &live), None, "{who} got a plan");
        assert!(planner.lease_of(who).is_none(), "{who} holds a lease");
    }
    assert!(planner.outbox.is_empty(), "the live cleaners' plans were re-split: {} revised", planner.outbox.len());
    assert_eq!(planner.owners(), owners, "leases moved");
    assert_eq!(planner.lease_of("cleaner-1").map(|p| p.plan_id), Some(a.plan_id));
    assert_eq!(planner.lease_of("cleaner-2").map(|p| p.plan_id), Some(b.plan_id));
}

#[test]
fn progress_outside_the_senders_lease_is_refused_and_counted() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let b = ask(&mut planner, &state, &req("cleaner-2", [15.0, 1.0]), &live).expect("live");
    let g = state.geom;
    let mine: Vec<[u32; 2]> = sprayed(&a).into_iter().take(5).collect();
    let theirs: Vec<[u32; 2]> = sprayed(&b).into_iter().take(5).collect();
    // A needy cell in nobody's plan (cut off by neither: the whole floor is leased, so a
    // floor cell outside both plans).
    let free: [u32; 2] = (0..g.width * g.height)
        .map(|k| [k % g.width, k / g.width])
        .find(|c| !sprayed(&a).contains(c) && !sprayed(&b).contains(c) && state.soil[g.index(c[0], c[1])] > 0.0)
        .expect("a soiled cell outside both plans");
    let soil = |state: &HubState, c: [u32; 2]| state.soil[g.index(c[0], c[1])];
    let before: Vec<f32> = theirs.iter().map(|c| soil(&state, *c)).collect();
    let before_free = soil(&state, free);
    let mut cells = mine.clone();
    cells.extend(&theirs);
    cells.push(free);
    // The same own cell twice in one report counts once.
    cells.push(mine[0]);
    send(&mut state, &mut planner, &progress("cleaner-1", &a, 1, cells)).expect("the report itself is taken");
    assert!(mine.iter().all(|c| soil(&state, *c) == 0.0), "its own cells are cleaned");
    let after: Vec<f32> = theirs.iter().map(|c| soil(&state, *c)).collect();
    assert_eq!(after, before, "cells leased to cleaner-2 were cleared by cleaner-1's report");
    assert_eq!(soil(&state, free), before_free, "a cell in nobody's lease was cleared");
    let t = planner.totals();
    assert_eq!(t.cells_cleaned, 5);
    assert_eq!(refused_cells(&planner), 7, "{t:?}");
    // cleaner-2 still holds its cells: they are still to be sprayed.
    let owners = planner.owners();
    assert!(theirs.iter().all(|c| owners.get(&g.index(c[0], c[1])) == Some(&vec!["cleaner-2".to_string()])));
}

#[test]
fn counters_saturate_instead_of_overflowing() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let c = *sprayed(&a).iter().next().expect("a cell");
    let k = state.geom.index(c[0], c[1]);
    set_clean_count(&mut planner, k, u32::MAX - 1);
    for seq in 1..=3 {
        send(&mut state, &mut planner, &progress("cleaner-1", &a, seq, vec![c])).expect("taken");
    }
    assert_eq!(planner.totals().most_cleaned[0], [c[0], c[1], u32::MAX]);
}

#[test]
fn invented_cleaner_ids_get_no_state_and_are_counted() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let cells: Vec<[u32; 2]> = sprayed(&a).into_iter().take(3).collect();
    let soil: Vec<f32> = cells.iter().map(|c| state.soil[state.geom.index(c[0], c[1])]).collect();
    let mut refused = 0;
    for n in 0..3000u64 {
        let p = progress(&format!("ghost-{n}"), &a, n, cells.clone());
        if let Err(e) = send(&mut state, &mut planner, &p) {
            assert_eq!(e.reason(), "unknown_cleaner");
            refused += 1;
        }
    }
    assert_eq!(refused, 3000, "reports from cleaners the hub does not know were taken");
    assert!(cleaners_tracked(&planner) <= 2, "{} cleaners tracked", cleaners_tracked(&planner));
    let now: Vec<f32> = cells.iter().map(|c| state.soil[state.geom.index(c[0], c[1])]).collect();
    assert_eq!(now, soil, "an unknown cleaner's report cleaned cells");
}

#[test]
fn a_cleaner_inventing_plan_ids_and_seqs_keeps_its_state_bounded() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let mut p = progress("cleaner-1", &a, 1, vec![]);
    for n in 0..20_000u64 {
        p.seq = 1_000 + n * 7;
        p.plan_id = a.plan_id.wrapping_add(1 + n);
        send(&mut state, &mut planner, &p).expect("taken");
    }
    assert!(plans_kept(&planner, "cleaner-1") <= 8, "{} plans kept", plans_kept(&planner, "cleaner-1"));
    // The real plan is still accounted, invented ones are not.
    p.plan_id = a.plan_id;
    p.seq += 1;
    p.litres_used = 0.5;
    send(&mut state, &mut planner, &p).expect("taken");
    let t = planner.totals();
    assert_eq!(t.plans, 1, "{t:?}");
    assert!((t.liquid_l - 0.5).abs() < 1e-6, "{t:?}");
}

#[test]
fn a_restored_hub_takes_up_the_leases_and_numbers_in_its_own_epoch() {
    let (site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let cells: Vec<[u32; 2]> = sprayed(&a).into_iter().take(4).collect();
    send(&mut state, &mut planner, &progress("cleaner-1", &a, 1, cells[..2].to_vec())).expect("taken");
    let book = planner.lease_book().expect("the table changed");
    assert!(planner.lease_book().is_none(), "unchanged since it was taken");
    // Through the file's JSON, into a hub restarted with its clock far behind.
    let book: LeaseBook = serde_json::from_slice(&serde_json::to_vec(&book).expect("json")).expect("back");
    let mut next = Planner::new(&site);
    next.number_plans_from(1);
    assert_eq!(next.resume(book.clone()), Ok(1));
    assert_ne!(next.epoch(), planner.epoch());
    // The cleaner's reports on its plan are taken, the cells it had reported included.
    send(&mut state, &mut next, &progress("cleaner-1", &a, 2, cells.clone())).expect("taken");
    assert_eq!((next.totals().cells_cleaned, next.totals().refused_cells), (4, 0));
    // New plans are numbered above the plan taken up, in the new hub's epoch.
    next.leases.release("cleaner-1");
    let b = ask(&mut next, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    assert!(b.plan_id > a.plan_id && b.hub_epoch == next.epoch() && a.hub_epoch == planner.epoch());
    // A table that would put a cell in two leases is refused whole.
    let mut bad = book.clone();
    let mut twin = bad.leases["cleaner-1"].clone();
    twin.plan.cleaner = "cleaner-2".into();
    bad.leases.insert("cleaner-2".into(), twin);
    let mut other = Planner::new(&site);
    assert!(other.resume(bad).is_err());
    assert!(other.lease_of("cleaner-1").is_none());
    let mut foreign = book;
    foreign.site = "elsewhere".into();
    assert!(other.resume(foreign).is_err());
}

#[test]
fn the_last_cells_of_a_plan_switched_away_from_are_still_taken() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    planner.outbox.clear();
    // cleaner-2 goes: cleaner-1's plan is revised while it is still driving `a`.
    assert_eq!(planner.revise(&state, &live[..1]), Some(Revision::CleanerLost));
    let revised = std::mem::take(&mut planner.outbox);
    assert_eq!(revised.len(), 1);
    assert!(revised[0].plan_id > a.plan_id);
    // Its report on `a`, sent before it heard of the revision, is taken.
    let done: Vec<[u32; 2]> = sprayed(&a).into_iter().take(3).collect();
    send(&mut state, &mut planner, &progress("cleaner-1", &a, 1, done.clone())).expect("taken");
    assert_eq!((planner.totals().cells_cleaned, planner.totals().refused_cells), (3, 0));
    assert!(done.iter().all(|c| state.soil[state.geom.index(c[0], c[1])] == 0.0));
    // They leave its new lease: they are not sprayed twice.
    let owners = planner.owners();
    assert!(done.iter().all(|c| !owners.contains_key(&state.geom.index(c[0], c[1]))));
}

#[test]
fn live_tokens_beyond_the_bound_get_no_place_in_the_split() {
    let (_site, state, mut planner) = setup(1e9);
    let mut live: Vec<String> = (0..100).map(|n| format!("ghost-{n:03}")).collect();
    live.extend(["cleaner-1".to_string(), "cleaner-2".to_string()]);
    let who = planner.set_live(&live);
    assert_eq!(who.len(), 2 + crate::ledger::MAX_OTHER_CLEANERS);
    assert!(who.contains(&"cleaner-1".to_string()) && who.contains(&"cleaner-2".to_string()));
    assert_eq!(planner.ledger.counts.over_limit, 100 - crate::ledger::MAX_OTHER_CLEANERS as u64);
    // One over the bound asks: nothing, and nothing is split.
    assert!(matches!(planner.pull(&state, &req("ghost-099", [8.0, 5.0]), &live), Pull::NotLive));
    assert!(planner.owners().is_empty() && planner.outbox.is_empty());
}

#[test]
fn a_lease_without_progress_for_lease_s_ends_and_its_cells_are_split_again() {
    let (_site, mut state, mut planner) = setup(1e9);
    let live = vec!["cleaner-1".to_string(), "cleaner-2".to_string()];
    let a = ask(&mut planner, &state, &req("cleaner-1", [1.0, 1.0]), &live).expect("live");
    let b = ask(&mut planner, &state, &req("cleaner-2", [15.0, 1.0]), &live).expect("live");
    planner.outbox.clear();
    // cleaner-2 reports within its lease; cleaner-1, still live, reports nothing.
    let lease_ns = planner.lease_ns();
    state.now_ns += lease_ns / 2;
    let first: Vec<[u32; 2]> = sprayed(&b).into_iter().take(3).collect();
    assert!(planner.progress(&mut state, &progress("cleaner-2", &b, 1, first)).expect("known"));
    // Just before cleaner-1's lease runs out nothing moves.
    state.now_ns += lease_ns / 2 - 1_000_000;
    assert_eq!(planner.revise(&state, &live), None);
    assert!(planner.lease_of("cleaner-1").is_some());
    // Past it, the lease ends, though both tokens are live, and the live cleaners split
    // its cells again at once: each under a new lease, none in two.
    state.now_ns += 2_000_000;
    assert_eq!(planner.revise(&state, &live), Some(Revision::CleanerLost));
    assert!(planner.lease_of("cleaner-1").is_none_or(|p| p.plan_id != a.plan_id), "the silent lease lives on");
    let owners = planner.owners();
    assert!(owners.values().all(|w| w.len() == 1), "a cell in two leases");
    let g = state.geom;
    for c in sprayed(&a) {
        assert!(owners.contains_key(&g.index(c[0], c[1])), "cell {c:?} of the ended lease is in no lease");
    }
}
