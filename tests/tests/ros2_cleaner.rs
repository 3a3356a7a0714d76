//! `cleaner-agent --base ros2` against a diff-drive base on the far side of the wire that
//! speaks exactly Nav2's interfaces, as rmw_zenoh keys them: `tests/py/nav2_peer.py`
//! stands in for Nav2 (no ROS 2 runtime installs here). It serves `FollowPath`
//! (send_goal, get_result, cancel_goal at their exact service hashes, feedback, status),
//! hears `SpeedLimit` and the spray command at their exact hashes, publishes `/tf`
//! (map -> odom -> base_link), and reads and writes every message with PyPI `rosbags`, so
//! a CDR or hash of ours that is wrong fails here. It keeps its own record of the dose
//! that landed on each cell, from the spray commands it got and its true pose.
//!
//! The test plays the hub: it answers the cleaner's plan query with a two-lane plan,
//! publishes a revision when a case wants one, and reads the progress reports.
//!
//! - a base at the planned speed, and one at 40 % of it, both give every reported cell
//!   its dose, and every cell is reported;
//! - a goal aborted halfway ends the plan: the cells not reached are never reported, the
//!   last report says `Done` with fewer cells than planned (the hub takes the rest back);
//! - a revised plan cancels the running goal and the base follows the new one;
//! - a rejected goal ends the plan with nothing reported.
//!
//! Needs `deploy/setup-python` (eclipse-zenoh, rosbags).

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::{keys, CleanerState, CleaningPlan, Format, Health, Limits, PlanStep, Progress};
use tests::deploy::start_plain_router;
use tests::noloss::counter;
use tests::{client, free_port, get, root, Proc};

const SITE: &str = "foodcourt";
const CLEANER: &str = "cleaner-1";
const RES: f64 = 0.1;
/// The site's spray rate (site.toml's default) and the plan's dwell: each cell's need.
const SPRAY_L_PER_S: f64 = 0.00066;
const DWELL_S: f32 = 0.2;
const NEED_L: f64 = DWELL_S as f64 * SPRAY_L_PER_S;

/// Two lanes: east along j = 10 from i = 10 (two transit cells first), back west along
/// j = 11. Every cell but the first two is sprayed for `DWELL_S`.
fn plan(plan_id: u64, lanes: &[(u32, std::ops::RangeInclusive<u32>, bool)]) -> CleaningPlan {
    let mut steps = Vec::new();
    for (j, is, east) in lanes {
        let cells: Vec<u32> = if *east { is.clone().collect() } else { is.clone().rev().collect() };
        for i in cells {
            let sprayed = i >= 12;
            steps.push(PlanStep {
                cell: [i, *j],
                pos_map_m: [((f64::from(i) + 0.5) * RES) as f32, ((f64::from(*j) + 0.5) * RES) as f32],
                dwell_s: if sprayed { DWELL_S } else { 0.0 },
                speed_mps: 0.5,
            });
        }
    }
    CleaningPlan {
        version: proto::VERSION,
        plan_id,
        hub_epoch: 7,
        cleaner: CLEANER.into(),
        stamp_ns: node::now_ns(),
        lease_until_ns: node::now_ns() + 600_000_000_000,
        resolution_m: RES,
        steps,
        tool: None,
        targets: Vec::new(),
    }
}

fn two_lanes(plan_id: u64) -> CleaningPlan {
    plan(plan_id, &[(10, 10..=30, true), (11, 12..=30, false)])
}

fn needy(p: &CleaningPlan) -> BTreeSet<[u32; 2]> {
    p.cleaned_cells().into_iter().collect()
}

/// The food court's nozzle bar (0.6 m, 3 sections, 0.05-0.3 L/min each) on two lanes:
/// east with its centre on y = 1.3 over rows j = 10..=15, then back west on y = 1.9 over
/// rows 16..=21, from i = 12 to 29. Every cell under the bar needs the bar's uniform dose,
/// 50 mL/m^2 (0.5 mL a cell): at the top flow that is 0.5 m/s.
fn bar_lanes(plan_id: u64) -> CleaningPlan {
    let (dose_l_per_m2, v) = (0.05, 0.5f32);
    let mut steps = Vec::new();
    let mut step = |x: f64, y: f64, dwell_s: f32, speed_mps: f32| {
        let cell = [(x / RES).floor() as u32, (y / RES).floor() as u32];
        steps.push(PlanStep { cell, pos_map_m: [x as f32, y as f32], dwell_s, speed_mps });
    };
    let dwell = (RES / f64::from(v)) as f32;
    for (y, east) in [(1.3, true), (1.9, false)] {
        let is: Vec<u32> = if east { (12..=29).collect() } else { (12..=29).rev().collect() };
        let edge = |i: u32| if east { f64::from(i) * RES } else { f64::from(i + 1) * RES };
        step(edge(is[0]), y, 0.0, v);
        for &i in &is {
            step((f64::from(i) + 0.5) * RES, y, dwell, v);
        }
        let last = *is.last().expect("cells");
        step(if east { f64::from(last + 1) * RES } else { f64::from(last) * RES }, y, dwell, v);
    }
    let targets = (10..=21u32)
        .flat_map(|j| {
            (12..=29u32).map(move |i| proto::PlanTarget { cell: [i, j], need_l: (dose_l_per_m2 * RES * RES) as f32 })
        })
        .collect();
    let mut p = plan(plan_id, &[]);
    p.steps = steps;
    p.tool = Some(proto::PlanTool { swath_m: 0.6, sections: 3, flow_lpm: [0.05, 0.3] });
    p.targets = targets;
    p
}

/// The cases run one at a time: each is two processes ticking at 20 and 50 Hz in real
/// time, and four at once on two cores delay their ticks enough to leave cells short.
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// One case: a router, the Nav2 stand-in, the cleaner, and the test as its hub.
struct Case {
    _router: Proc,
    peer: Proc,
    cleaner: Proc,
    session: zenoh::Session,
    out: PathBuf,
    progress: Arc<Mutex<Vec<Progress>>>,
    pulls: Arc<Mutex<u32>>,
    _queryable: zenoh::query::Queryable<()>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
    _hub_token: zenoh::liveliness::LivelinessToken,
}

impl Case {
    async fn start(name: &str, mode: &str, slow: f64, first: CleaningPlan) -> Case {
        let ep = format!("tcp/127.0.0.1:{}", free_port());
        let router = start_plain_router(&[&ep]);
        let session = client(&ep).await;
        let dir = std::env::temp_dir().join(format!("proxemap-ros2-cleaner-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let out = dir.join("peer.json");
        let _ = std::fs::remove_file(&out);
        let spec = serde_json::json!({
            "domain_id": 0, "mode": mode, "slow": slow, "abort_after_m": 1.0, "max_speed": 0.6,
            "turn_rate": 2.0, "resolution": RES, "origin": [0.0, 0.0],
            "swath_m": first.tool.map_or(RES, |t| f64::from(t.swath_m)),
            "start": [1.0, 1.05, 0.0], "map_odom": [0.4, -0.3, 0.2], "base_frame": "base_link",
            "action": "/follow_path", "speed_limit": "/speed_limit", "spray": "/sprayer/flow_lpm",
            "out": out, "run_s": 150, "trace": std::env::var_os("NAV2_TRACE").is_some(),
        });
        let spec_path = dir.join("spec.json");
        std::fs::write(&spec_path, spec.to_string()).expect("spec");
        let py = root().join("tests/py/nav2_peer.py");
        let peer = Proc::start_cmd(
            "nav2-peer",
            "python3",
            &[py.to_str().expect("utf-8"), &ep, spec_path.to_str().expect("utf-8")],
        );
        // The hub's half: the plan once, nothing after (no more work); progress kept.
        let pulls = Arc::new(Mutex::new(0u32));
        let (p, plan_bytes) = (pulls.clone(), proto::encode(&first, Format::Postcard));
        let queryable = session
            .declare_queryable(keys::plan(SITE, CLEANER))
            .callback(move |q| {
                let n = {
                    let mut n = p.lock().expect("pulls");
                    *n += 1;
                    *n
                };
                if n == 1 {
                    let key = q.key_expr().clone();
                    let _ = zenoh::Wait::wait(
                        q.reply(key, plan_bytes.clone()).encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME)),
                    );
                }
            })
            .await
            .expect("plan queryable");
        let progress = Arc::new(Mutex::new(Vec::new()));
        let pr = progress.clone();
        let subscriber = session
            .declare_subscriber(keys::progress(SITE, CLEANER))
            .callback(move |s| {
                if let Ok(p) = node::decode_bytes::<Progress>(s.payload(), s.encoding(), &Limits::default()) {
                    pr.lock().expect("progress").push(p);
                }
            })
            .await
            .expect("progress subscriber");
        // Cleaners send progress while the hub's liveliness token is up.
        let hub_token =
            session.liveliness().declare_token(keys::health(SITE, keys::HUB_PROCESS)).await.expect("hub token");
        // The base is up (its first record written) before the cleaner asks for work.
        let until = Instant::now() + Duration::from_secs(60);
        while !out.exists() {
            assert!(Instant::now() < until, "the Nav2 stand-in did not start: {}", peer.log.display());
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let state = dir.join("cleaner.json");
        let _ = std::fs::remove_file(&state);
        let site = tests::foodcourt();
        let cleaner = Proc::start(
            "cleaner-agent",
            &[
                "--id",
                CLEANER,
                "--site",
                site.to_str().expect("utf-8"),
                "--connect",
                &ep,
                "--base",
                "ros2",
                "--poll-s",
                "0.5",
                "--state",
                state.to_str().expect("utf-8"),
            ],
        );
        Case {
            _router: router,
            peer,
            cleaner,
            session,
            out,
            progress,
            pulls,
            _queryable: queryable,
            _subscriber: subscriber,
            _hub_token: hub_token,
        }
    }

    fn peer_record(&self) -> serde_json::Value {
        let text = std::fs::read_to_string(&self.out).expect("peer record");
        serde_json::from_str(&text).expect("peer record is JSON")
    }

    /// Waits for a report on `plan_id` that says `Done`, and for the base's record to have
    /// been written after it (twice a second).
    async fn wait_done(&self, plan_id: u64, within: Duration) -> Progress {
        let until = Instant::now() + within;
        loop {
            let done = self
                .progress
                .lock()
                .expect("progress")
                .iter()
                .find(|p| p.plan_id == plan_id && p.state == CleanerState::Done)
                .cloned();
            if let Some(p) = done {
                tokio::time::sleep(Duration::from_millis(1200)).await;
                return p;
            }
            assert!(
                Instant::now() < until,
                "plan {plan_id} not done in {within:?}; cleaner log {}, peer log {}",
                self.cleaner.log.display(),
                self.peer.log.display()
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// Every cell reported cleaned on `plan_id`, in report order.
    fn reported(&self, plan_id: u64) -> Vec<[u32; 2]> {
        let p = self.progress.lock().expect("progress");
        p.iter().filter(|p| p.plan_id == plan_id).flat_map(|p| p.cells_done_new.iter().copied()).collect()
    }

    async fn health(&self) -> Health {
        get(&self.session, &keys::health(SITE, &keys::cleaner_process(CLEANER)), None, Duration::from_secs(20)).await
    }

    /// The dose the base saw land on each cell.
    fn doses(&self) -> BTreeMap<[u32; 2], f64> {
        let r = self.peer_record();
        r["doses"]
            .as_object()
            .expect("doses")
            .iter()
            .filter_map(|(k, v)| {
                let (i, j) = k.split_once(',')?;
                Some(([i.parse().ok()?, j.parse().ok()?], v.as_f64()?))
            })
            .collect()
    }

    /// Checks what the base read: every message decoded by rosbags, rmw_zenoh attachments
    /// on every request, one section in every spray command.
    fn assert_clean_wire(&self) {
        self.assert_clean_wire_of(1);
    }

    /// [`Case::assert_clean_wire`] for a tool of `sections`.
    fn assert_clean_wire_of(&self, sections: u64) {
        let r = self.peer_record();
        assert_eq!(r["errors"], serde_json::json!([]), "the Nav2 stand-in could not read: {}", r["errors"]);
        assert_eq!(r["attachments_bad"], 0, "requests without rmw_zenoh's attachment");
        assert!(r["attachments_ok"].as_u64().unwrap_or(0) >= 2, "{}", r["attachments_ok"]);
        assert_eq!(r["spray_lens"], serde_json::json!([sections]), "{sections} nozzle sections");
        assert!(r["spray_msgs"].as_u64().unwrap_or(0) > 20, "spray commands: {}", r["spray_msgs"]);
    }

    async fn finish(self) {
        assert!(self.cleaner.stop(), "the cleaner stops cleanly");
    }
}

/// Every reported cell got its need by the base's own account, to within 10 %: the
/// stand-in steps at 50 Hz in Python and takes commands between its steps, so a command's
/// start on its side moves by up to a step (20 ms, 7 % of a cell's crossing) either way.
/// And at least 90 % of the cells of `want` are reported (a tick delayed on a loaded
/// machine leaves a cell short, and then it is rightly not reported: the hub plans it
/// again).
fn assert_dosed(case: &Case, reported: &[[u32; 2]], want: &BTreeSet<[u32; 2]>) {
    assert_dosed_to(case, reported, want, NEED_L);
}

/// [`assert_dosed`] for cells that need `need_l` each.
fn assert_dosed_to(case: &Case, reported: &[[u32; 2]], want: &BTreeSet<[u32; 2]>, need_l: f64) {
    let doses = case.doses();
    let set: BTreeSet<[u32; 2]> = reported.iter().copied().collect();
    assert_eq!(set.len(), reported.len(), "a cell reported twice: {reported:?}");
    let mut short = Vec::new();
    for c in &set {
        let d = doses.get(c).copied().unwrap_or(0.0);
        if d < 0.9 * need_l {
            short.push((*c, d / need_l));
        }
    }
    let least = set.iter().map(|c| doses.get(c).copied().unwrap_or(0.0) / need_l).fold(f64::INFINITY, f64::min);
    eprintln!("least dose / need over {} reported cells: {least:.3}", set.len());
    assert!(short.is_empty(), "reported cells short of their need (cell, dose / need): {short:?}");
    let missing: Vec<_> = want.difference(&set).collect();
    assert!(missing.len() * 10 <= want.len(), "cells not reported: {missing:?} of {}", want.len());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_on_a_nav2_base_reports_every_cell_with_its_dose() {
    let _one = ONE_AT_A_TIME.lock().await;
    let p = two_lanes(1);
    let case = Case::start("follow", "follow", 1.0, p.clone()).await;
    let done = case.wait_done(1, Duration::from_secs(90)).await;
    let reported = case.reported(1);
    eprintln!("one nozzle: {} of {} cells in {:.1} s", reported.len(), needy(&p).len(), done.elapsed_s);
    assert_dosed(&case, &reported, &needy(&p));
    assert_eq!(done.cells_total, needy(&p).len() as u32);
    assert_eq!(done.cells_done as usize, reported.len());
    let litres = f64::from(done.litres_used);
    let need = needy(&p).len() as f64 * NEED_L;
    let reported_need = reported.len() as f64 * NEED_L;
    assert!(litres >= reported_need && litres < need * 1.25, "sprayed {litres} L for a need of {need} L");
    case.assert_clean_wire();
    let r = case.peer_record();
    let goal = &r["goals"][0];
    assert_eq!((goal["poses"].as_u64(), goal["frame"].as_str()), (Some(p.steps.len() as u64), Some("map")));
    assert_eq!(goal["status"], 4, "succeeded");
    // A sprayed cell must take its dwell: 0.1 m in 0.2 s is 0.5 m/s, less the margin the
    // metering needs (0.7 of it).
    let limits: Vec<f64> = r["speed_limits"].as_array().expect("limits").iter().filter_map(|v| v.as_f64()).collect();
    assert!(limits.iter().any(|l| (l - 0.35).abs() < 1e-3), "speed limits {limits:?}");
    let h = case.health().await;
    assert_eq!((counter(&h, "goals"), counter(&h, "goals_succeeded")), (1, 1), "{:?}", h.counters);
    assert_eq!(counter(&h, "tf_malformed") + counter(&h, "action_malformed"), 0);
    case.finish().await;
}

/// The site's nozzle bar on a Nav2 base: three sections, each metered to the cells under
/// it from the measured motion, every cell under the bar reported with its dose by the
/// base's own account, at the planned speed and at 40 % of it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_nozzle_bar_plan_on_a_nav2_base_gives_every_reported_cell_its_dose() {
    let _one = ONE_AT_A_TIME.lock().await;
    for (name, slow) in [("bar", 1.0), ("bar-slow", 0.4)] {
        let p = bar_lanes(1);
        let need_l = f64::from(p.targets[0].need_l);
        let case = Case::start(name, "follow", slow, p.clone()).await;
        let done = case.wait_done(1, Duration::from_secs(120)).await;
        let reported = case.reported(1);
        eprintln!("{name}: {} of {} cells in {:.1} s", reported.len(), p.targets.len(), done.elapsed_s);
        assert_dosed_to(&case, &reported, &needy(&p), need_l);
        assert_eq!(done.cells_total as usize, p.targets.len());
        let need = p.targets.len() as f64 * need_l;
        let litres = f64::from(done.litres_used);
        assert!(
            litres >= reported.len() as f64 * need_l && litres < need * 1.3,
            "{name}: sprayed {litres} L for {need} L"
        );
        case.assert_clean_wire_of(3);
        case.finish().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_base_slower_than_asked_still_gives_every_reported_cell_its_dose() {
    let _one = ONE_AT_A_TIME.lock().await;
    let p = two_lanes(1);
    let case = Case::start("slow", "follow", 0.4, p.clone()).await;
    let done = case.wait_done(1, Duration::from_secs(120)).await;
    assert_dosed(&case, &case.reported(1), &needy(&p));
    // Slower, so the flow was turned down: about the need, not 2.5 times it.
    let need = needy(&p).len() as f64 * NEED_L;
    let litres = f64::from(done.litres_used);
    assert!(litres < need * 1.25, "sprayed {litres} L for a need of {need} L");
    case.assert_clean_wire();
    case.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_aborted_goal_ends_the_plan_and_leaves_the_unreached_cells_to_the_hub() {
    let _one = ONE_AT_A_TIME.lock().await;
    let p = two_lanes(1);
    let case = Case::start("abort", "abort", 1.0, p.clone()).await;
    let done = case.wait_done(1, Duration::from_secs(60)).await;
    let reported = case.reported(1);
    let total = needy(&p).len() as u32;
    assert_eq!(done.cells_total, total);
    assert!(done.cells_done > 0 && done.cells_done < total / 2, "{} of {total} after 1 m", done.cells_done);
    // Only cells the base reached (1 m from x = 1.0: x below 2.0 on the first lane).
    assert!(reported.iter().all(|c| c[1] == 10 && c[0] < 20), "{reported:?}");
    let reached: BTreeSet<[u32; 2]> = reported.iter().copied().collect();
    assert_dosed(&case, &reported, &reached);
    let r = case.peer_record();
    assert_eq!(r["goals"][0]["status"], 6, "aborted");
    assert_eq!(r["spray_while_stopped_l"].as_f64().map(|l| l < NEED_L), Some(true), "spraying after the abort");
    let h = case.health().await;
    assert_eq!(counter(&h, "goals_aborted"), 1, "{:?}", h.counters);
    // Idle again: it asks the hub for work.
    let until = Instant::now() + Duration::from_secs(20);
    while *case.pulls.lock().expect("pulls") < 2 {
        assert!(Instant::now() < until, "no plan asked for after the abort");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    case.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_revised_plan_cancels_the_goal_and_a_rejected_goal_ends_its_plan() {
    let _one = ONE_AT_A_TIME.lock().await;
    let p = two_lanes(1);
    let case = Case::start("revise", "follow", 1.0, p.clone()).await;
    // Once the first cells are reported, the hub revises: the second lane only.
    let until = Instant::now() + Duration::from_secs(60);
    while case.reported(1).len() < 3 {
        assert!(Instant::now() < until, "no progress on plan 1: {}", case.cleaner.log.display());
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let revised = plan(2, &[(11, 12..=30, false)]);
    case.session
        .put(keys::plan(SITE, CLEANER), proto::encode(&revised, Format::Postcard))
        .encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME))
        .await
        .expect("revision published");
    case.wait_done(2, Duration::from_secs(90)).await;
    let r = case.peer_record();
    assert_eq!(r["cancels"], 1, "one cancel: {}", r["cancels"]);
    let goals = r["goals"].as_array().expect("goals");
    assert_eq!(goals.len(), 2, "{goals:?}");
    assert_eq!(goals[0]["status"], 5, "the first goal cancelled");
    assert_eq!(goals[1]["status"], 4, "the revised plan's goal succeeded");
    let first = &revised.steps[0].pos_map_m;
    let got = goals[1]["first"].as_array().expect("first pose");
    assert!((got[0].as_f64().unwrap_or(0.0) - f64::from(first[0])).abs() < 1e-4, "{got:?}");
    assert_dosed(&case, &case.reported(2), &needy(&revised));
    case.assert_clean_wire();
    let h = case.health().await;
    assert_eq!(counter(&h, "goals_canceled"), 1, "{:?}", h.counters);
    case.finish().await;

    // A base that refuses the goal: the plan ends with nothing reported.
    let case = Case::start("reject", "reject", 1.0, two_lanes(1)).await;
    let done = case.wait_done(1, Duration::from_secs(60)).await;
    assert_eq!(done.cells_done, 0);
    assert!(case.reported(1).is_empty());
    let h = case.health().await;
    assert_eq!(counter(&h, "goals_rejected"), 1, "{:?}", h.counters);
    assert_eq!(case.peer_record()["rejected"], 1);
    case.finish().await;
}
