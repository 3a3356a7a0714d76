//! Two real cleaners share the work of a real hub; one is killed in the middle of its
//! plan, and the other finishes the cells it left.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use proto::{keys, Progress};
use tests::{client, free_port, get, Proc};

// Long by design: two cleaners, one killed mid-plan, the other finishing its cells: one
// story in order, each step checked on the state the last left.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_cleaners_cells_are_finished_by_the_other() {
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let site = tests::foodcourt();
    let site_s = site.to_str().expect("utf-8 path");
    // The source clock: the frames below are all the time there is, so no lease times out
    // and only the lost liveliness can hand work over.
    let hub = Proc::start("fusion-hub", &["--site", site_s, "--listen", &ep, "--clock", "source"]);
    let s = client(&ep).await;
    let _: proto::Health = get(&s, &keys::health("foodcourt", keys::HUB_PROCESS), None, Duration::from_secs(30)).await;

    tests::scene::four_standing_people(&s).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    // What needs cleaning: a probe's plan, which holds it all (well under max_plan_s). The
    // probe is live only while it asks, so the hub drops its lease at its next tick.
    let probe = tests::plan_as_live(&s, "foodcourt", "probe", [8.0, 5.0], Duration::from_secs(30)).await;
    let needy: BTreeSet<[u32; 2]> = probe.cleaned_cells().into_iter().collect();
    assert!(needy.len() > 100, "only {} needy cells", needy.len());
    tokio::time::sleep(Duration::from_millis(1500)).await;

    let progress = s.declare_subscriber(keys::progress_any("foodcourt")).await.expect("subscriber");
    let dir = std::env::temp_dir().join(format!("proxemap-handover-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("state dir");
    let cleaner = |id: &str| {
        let state = dir.join(format!("{id}.json"));
        Proc::start(
            "cleaner-agent",
            &[
                "--id",
                id,
                "--site",
                site_s,
                "--connect",
                &ep,
                "--time-scale",
                "20",
                "--poll-s",
                "0.5",
                "--state",
                state.to_str().expect("utf-8 path"),
            ],
        )
    };
    let mut c1 = Some(cleaner("cleaner-1"));
    let c2 = cleaner("cleaner-2");
    let mut cleaned: [BTreeSet<[u32; 2]>; 2] = [BTreeSet::new(), BTreeSet::new()];
    let mut left_at_kill: Option<BTreeSet<[u32; 2]>> = None;
    // A bound on a hang, not on speed: it finishes in about 20 s here, and once in a
    // fresh-clone run it still had half the cells left at 120 s.
    let until = Instant::now() + Duration::from_secs(300);
    loop {
        let all: BTreeSet<[u32; 2]> = cleaned[0].union(&cleaned[1]).copied().collect();
        if left_at_kill.is_some() && needy.is_subset(&all) {
            break;
        }
        assert!(
            Instant::now() < until,
            "not all cleaned: {} of {} needy cells left (cleaner-1 {}, cleaner-2 {})",
            needy.difference(&all).count(),
            needy.len(),
            cleaned[0].len(),
            cleaned[1].len()
        );
        let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_secs(2), progress.recv_async()).await else {
            continue;
        };
        let p: Progress =
            proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding())).expect("valid progress");
        let who = match p.cleaner.as_str() {
            "cleaner-1" => 0,
            "cleaner-2" => 1,
            other => panic!("progress from {other}"),
        };
        cleaned[who].extend(p.cells_done_new.iter().copied());
        // Kill cleaner-1 once both are cleaning and it has done a little of its share.
        if left_at_kill.is_none() && cleaned[0].len() >= 20 && !cleaned[1].is_empty() {
            drop(c1.take());
            let all: BTreeSet<[u32; 2]> = cleaned[0].union(&cleaned[1]).copied().collect();
            let left: BTreeSet<[u32; 2]> = needy.difference(&all).copied().collect();
            assert!(!left.is_empty(), "nothing left to hand over");
            left_at_kill = Some(left);
        }
    }
    let left = left_at_kill.expect("cleaner-1 was killed");
    // Everything left when cleaner-1 died was cleaned by cleaner-2 (cleaner-1 may have
    // sent a last report before dying, so its own last cells are allowed).
    let by_2 = left.iter().filter(|c| cleaned[1].contains(*c)).count();
    assert!(by_2 * 10 >= left.len() * 9, "cleaner-2 cleaned {by_2} of the {} cells left", left.len());
    let health: proto::Health =
        get(&s, &keys::health("foodcourt", keys::HUB_PROCESS), None, Duration::from_secs(10)).await;
    assert!(health.counters.get("plans_revised").copied().unwrap_or(0) >= 1, "no revised plan: {health:?}");
    assert!(c2.stop(), "cleaner-2 did not exit cleanly");
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
    std::fs::remove_dir_all(&dir).ok();
}
