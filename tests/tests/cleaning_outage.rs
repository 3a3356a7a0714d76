//! A cleaner outlives its hub (issue 6, part 3). The real router, hub and cleaner: the
//! hub is SIGKILLed in the middle of the cleaner's plan and restarted 5 s later on its
//! snapshot. The cleaner keeps cleaning meanwhile and buffers its progress; the restarted
//! hub gets every report, counts each once, and resets the soiling of every cell cleaned,
//! those cleaned while it was away included.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use proto::{keys, Progress};
use tests::deploy::{deploy_config, start_plain_router};
use tests::noloss::{counter, hub_health, start_hub};
use tests::{client, free_port, Proc};

/// The cells a probe's plan would spray now: everything needy that no cleaner holds
/// (the probe is live while it asks, as a cleaner is).
async fn needy_now(s: &zenoh::Session) -> BTreeSet<[u32; 2]> {
    let plan = tests::plan_as_live(s, "foodcourt", "probe", [8.0, 5.0], Duration::from_secs(30)).await;
    plan.cleaned_cells().into_iter().collect()
}

/// A report as the test saw it go by, and when.
struct Seen {
    at: Instant,
    p: Progress,
}

// Long by design: one outage told in order (before, during, after the hub is away), each
// phase's checks on what the phase before left.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cleaner_keeps_cleaning_through_a_hub_outage_and_nothing_is_lost() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _router = start_plain_router(&[&ep]);
    let dir = std::env::temp_dir().join(format!("proxemap-outage-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let snap = dir.join("hub.snap");
    let snap_s = snap.to_str().expect("utf-8").to_string();
    let hub_args = ["--snapshot", snap_s.as_str(), "--snapshot-every-ms", "300"];
    // The hub on the source clock: the frames below are all the time there is, so no
    // lease times out while the test runs.
    let hub = start_hub(&ep, &hub_args);
    let s = client(&ep).await;
    hub_health(&s).await;

    tests::scene::four_standing_people(&s).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let needy = needy_now(&s).await;
    assert!(needy.len() > 100, "only {} needy cells", needy.len());
    // The probe's token went with its answer: its lease goes at the hub's next tick.
    tokio::time::sleep(Duration::from_millis(1500)).await;

    let progress = s.declare_subscriber(keys::progress_any("foodcourt")).await.expect("subscriber");
    let device = deploy_config("device-plain.json5");
    let site = tests::foodcourt();
    let state = dir.join("cleaner-1.json");
    let cleaner = Proc::start(
        "cleaner-agent",
        &[
            "--id",
            "cleaner-1",
            "--site",
            site.to_str().expect("utf-8"),
            "--config",
            device.to_str().expect("utf-8"),
            "--connect",
            &ep,
            "--time-scale",
            "12",
            "--poll-s",
            "0.5",
            "--state",
            state.to_str().expect("utf-8"),
        ],
    );

    let mut seen: Vec<Seen> = Vec::new();
    let mut hub = Some(hub);
    let mut killed_at: Option<Instant> = None;
    let mut restarted_at: Option<Instant> = None;
    let mut cleaned: BTreeSet<[u32; 2]> = BTreeSet::new();
    let until = Instant::now() + Duration::from_secs(90);
    loop {
        if restarted_at.is_some() && needy.is_subset(&cleaned) {
            break;
        }
        assert!(
            Instant::now() < until,
            "not all cleaned: {} of {} needy cells left",
            needy.difference(&cleaned).count(),
            needy.len()
        );
        // The hub is away for 5 s, then restarted on its snapshot.
        if let (Some(k), None) = (killed_at, restarted_at) {
            if k.elapsed() >= Duration::from_secs(5) {
                hub = Some(start_hub(&ep, &hub_args));
                restarted_at = Some(Instant::now());
            }
        }
        let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_millis(500), progress.recv_async()).await else {
            continue;
        };
        let p: Progress =
            proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding())).expect("valid progress");
        assert_eq!(p.cleaner, "cleaner-1");
        cleaned.extend(p.cells_done_new.iter().copied());
        seen.push(Seen { at: Instant::now(), p });
        // Kill the hub once the cleaner has done a sixth of the work.
        if killed_at.is_none() && cleaned.len() * 6 >= needy.len() {
            // Let a snapshot hold some cleaning first.
            tokio::time::sleep(Duration::from_millis(700)).await;
            if let Some(h) = hub.take() {
                h.kill9();
            }
            killed_at = Some(Instant::now());
            assert!(snap.exists(), "no snapshot was written before the kill");
        }
    }
    let (killed_at, restarted_at) = (killed_at.expect("killed"), restarted_at.expect("restarted"));

    // Every report the cleaner made went by: sequence numbers grow by one per report.
    let seqs: BTreeSet<u64> = seen.iter().map(|x| x.p.seq).collect();
    let (first, last) = (*seqs.first().expect("reports"), *seqs.last().expect("reports"));
    assert_eq!(seqs.len() as u64, last - first + 1, "reports missing between {first} and {last}");
    // The cleaner cleaned while the hub was away (reports stamped then), and those reports
    // were buffered: they went by only after the restart.
    let wall = |at: Instant| node::now_ns() - at.elapsed().as_nanos() as u64;
    let (down_ns, up_ns) = (wall(killed_at) + 1_000_000_000, wall(restarted_at));
    let away: Vec<&Seen> = seen.iter().filter(|x| x.p.stamp_ns > down_ns && x.p.stamp_ns < up_ns).collect();
    let away_cells: BTreeSet<[u32; 2]> = away.iter().flat_map(|x| x.p.cells_done_new.iter().copied()).collect();
    assert!(away_cells.len() >= 20, "only {} cells cleaned while the hub was away", away_cells.len());
    assert!(
        away.iter().all(|x| x.at >= restarted_at),
        "a report made while the hub was away went by before it was back"
    );

    // The restarted hub took each report it got once: its cleaned-cell count is the sum
    // over the distinct reports that went by after it started.
    let mut after: BTreeMap<u64, usize> = BTreeMap::new();
    let mut sent_after = 0u64;
    for x in seen.iter().filter(|x| x.at >= restarted_at) {
        sent_after += 1;
        after.insert(x.p.seq, x.p.cells_done_new.len());
    }
    let want_cells: u64 = after.values().map(|n| *n as u64).sum();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        // Counters are refreshed at the hub's one-second tick.
        let h = hub_health(&s).await;
        let got = (counter(&h, "cells_cleaned"), counter(&h, "progress_in"), counter(&h, "progress_duplicate"));
        if got == (want_cells, sent_after, sent_after - after.len() as u64) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "hub counted (cells, reports, duplicates) {got:?}, want ({want_cells}, {sent_after}, {})",
            sent_after - after.len() as u64
        );
        tokio::time::sleep(Duration::from_millis(500)).await;
    }

    // The soiling of every cleaned cell is reset: nothing is left to plan. A cell the
    // restarted hub did not know was cleaned while it was away would have been planned
    // again, and cleaned twice.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let left = needy_now(&s).await;
        if left.is_empty() {
            break;
        }
        assert!(Instant::now() < deadline, "{} cells still soiled after cleaning", left.len());
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
    let mut times: BTreeMap<[u32; 2], BTreeSet<u64>> = BTreeMap::new();
    for x in &seen {
        for c in &x.p.cells_done_new {
            times.entry(*c).or_default().insert(x.p.seq);
        }
    }
    let again = away_cells.iter().filter(|c| times.get(*c).is_some_and(|t| t.len() > 1)).count();
    assert!(
        again * 10 <= away_cells.len(),
        "{again} of the {} cells cleaned while the hub was away were cleaned again",
        away_cells.len()
    );

    eprintln!(
        "needy {} cells; {} reports ({} after the restart, {} distinct); {} cells cleaned while the hub was away, {again} of them again",
        needy.len(),
        seqs.len(),
        sent_after,
        after.len(),
        away_cells.len()
    );
    assert!(cleaner.stop(), "cleaner-agent did not exit cleanly");
    assert!(hub.expect("hub").stop(), "fusion-hub did not exit cleanly");
    std::fs::remove_dir_all(&dir).ok();
}
