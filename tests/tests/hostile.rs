//! Hostile input (issue 8, part 4), against a real hub behind a real router: a short fuzz
//! run (the long one is `proxemap-tools hub-fuzz --count 1000000`) must leave the hub running with
//! every payload refused and counted and its heat unmoved; and a source flooding its key
//! must not starve another source's frames.

use std::time::{Duration, Instant};

use proto::{keys, DetectionFrame, Format, MaskState, Person, Source, SourceKind};
use tests::deploy::start_plain_router;
use tests::noloss::{counter, hub_health, hub_heatmaps, rejected, start_hub, wait_accepted, SITE};
use tests::{client, free_port};
use zenoh::qos::CongestionControl;

fn frame(id: &str, seq: u64) -> DetectionFrame {
    DetectionFrame {
        version: proto::VERSION,
        source: Source { kind: SourceKind::Camera, id: id.into() },
        seq,
        stamp_ns: 1_800_000_000_000_000_000 + seq * 100_000_000,
        robot_pose: None,
        people: vec![Person {
            facing_conf: 0.5,
            ..Person::standing(1, [3.0 + 0.02 * seq as f32, 5.0], MaskState::Masked, 0.9)
        }],
    }
}

async fn send_valid(s: &zenoh::Session, id: &str, seqs: std::ops::RangeInclusive<u64>) {
    let p = s
        .declare_publisher(keys::detections(SITE, SourceKind::Camera, id))
        .congestion_control(CongestionControl::Block)
        .await
        .expect("publisher");
    for seq in seqs {
        p.put(proto::encode(&frame(id, seq), Format::Postcard)).await.expect("put");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fuzzed_payloads_are_all_refused_and_counted_and_heat_stays() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    // Limits raised so every payload reaches the decoder (the flood test covers limits).
    let mut hub = start_hub(&ep, &["--source-rate-hz", "1000000", "--source-burst", "1000000"]);
    let s = client(&ep).await;
    hub_health(&s).await;
    send_valid(&s, "cam-1", 1..=40).await;
    wait_accepted(&s, 40, Duration::from_secs(30)).await;
    let heat = hub_heatmaps(&s).await;
    let site = site::Site::load(tests::foodcourt()).expect("site");
    let r = proxemap_tools::fuzz::fuzz(&s, &site, 20_000, 7).await.expect("fuzz run");
    println!("{}", serde_json::to_string_pretty(&r).expect("json"));
    assert!(hub.is_running(), "the hub died under fuzzing");
    assert_eq!(r.rejected, r.sent, "{r:?}");
    assert!(r.heatmaps_unchanged && r.frames_accepted_after == 40, "{r:?}");
    assert!(r.kinds.len() >= 7, "not every kind of payload was sent: {:?}", r.kinds);
    // The hub's heat is what the 40 valid frames made, and it still takes a valid frame.
    assert_eq!(hub_heatmaps(&s).await.get("all").map(|m| &m.cells), heat.get("all").map(|m| &m.cells));
    send_valid(&s, "cam-1", 41..=41).await;
    wait_accepted(&s, 41, Duration::from_secs(30)).await;
    assert!(hub.stop(), "hub did not exit cleanly");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_source_does_not_starve_another() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    // Small limits so the flood meets them within the test: 50 frames/s, burst 200.
    let mut hub = start_hub(&ep, &["--source-rate-hz", "50", "--source-burst", "200", "--source-queue", "256"]);
    let s = client(&ep).await;
    hub_health(&s).await;
    // cam-2's key is flooded (garbage and replays) while cam-1 sends 100 frames at 20/s.
    let flooder = {
        let s = s.clone();
        tokio::spawn(async move {
            let p = s
                .declare_publisher(keys::detections(SITE, SourceKind::Camera, "cam-2"))
                .congestion_control(CongestionControl::Block)
                .await
                .expect("publisher");
            let until = Instant::now() + Duration::from_secs(8);
            let mut n = 0u64;
            while Instant::now() < until {
                let payload = if n.is_multiple_of(2) {
                    vec![0xff; 64]
                } else {
                    proto::encode(&frame("cam-2", 1), Format::Postcard)
                };
                p.put(payload).await.expect("put");
                n += 1;
                if n.is_multiple_of(256) {
                    tokio::task::yield_now().await;
                }
            }
            n
        })
    };
    let p = s
        .declare_publisher(keys::detections(SITE, SourceKind::Camera, "cam-1"))
        .congestion_control(CongestionControl::Block)
        .await
        .expect("publisher");
    for seq in 1..=100 {
        p.put(proto::encode(&frame("cam-1", seq), Format::Postcard)).await.expect("put");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let flooded = flooder.await.expect("flooder");
    // cam-1's 100 frames, plus cam-2's one valid first frame.
    let st = wait_accepted(&s, 101, Duration::from_secs(30)).await;
    assert_eq!(st.frames, 101);
    let h = hub_health(&s).await;
    let limited = rejected(&h, "rate_limited") + rejected(&h, "queue_full");
    assert!(flooded > 2_000, "the flood was too weak to test anything: {flooded}");
    assert!(limited > flooded / 2, "the flood was not limited: {limited} of {flooded}; {h:?}");
    assert!(hub.is_running());
    assert_eq!(counter(&h, "frames_missed"), 0);
    assert!(hub.stop(), "hub did not exit cleanly");
}

/// A copy of the food court that takes sources it does not name (the worst case for
/// invented ids), in a temporary directory.
fn open_site() -> std::path::PathBuf {
    tests::site_copy("open", "accept_unknown_sources = false", "accept_unknown_sources = true")
}

/// Valid but hostile peers (issue 17, item 7), in short (the full run is
/// `proxemap-tools hub-fuzz --valid-hostile --count 1000000`): invented ids, stamps far off, people on the
/// map's edges, query and progress floods, beside honest cameras, on a hub that takes
/// unknown sources. Every honest frame kept, queries answered, memory and health bounded,
/// no invented cleaner with a plan.
//
// Two faults it found: the query flood filled a queryable's FIFO, whose full queue blocks
// the thread Zenoh reads the router's link with, so health went unanswered (queries now
// shed, `node::shed`); and one `AdvancedSubscriber` over every detections key dropped
// honest frames unseen, behind router-stamped samples of the flood that came in on
// another link (one subscriber per site source now, `intake::subscribe`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn valid_but_hostile_peers_break_no_invariant() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    let site_dir = open_site();
    let site_s = site_dir.to_str().expect("utf-8");
    let args = ["--site", site_s, "--mode", "client", "--connect", &ep, "--listen", "tcp/127.0.0.1:0"];
    let mut hub = tests::Proc::start("fusion-hub", &args);
    let s = client(&ep).await;
    hub_health(&s).await;
    // Warm up: the hub's memory and health as a running hub has them.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let site = site::Site::load(&site_dir).expect("site");
    let a = proxemap_tools::hostile::HostileArgs { count: 30_000, invented_ids: 10_000, honest_hz: 10.0, seed: 3 };
    let attacker = client(&ep).await;
    let r = proxemap_tools::hostile::valid_hostile(&s, &attacker, &site, &a).await.expect("hostile run");
    println!("{}", serde_json::to_string_pretty(&r).expect("json"));
    assert!(hub.is_running(), "the hub died");
    assert!(r.honest.iter().all(|(_, sent, _)| *sent >= 10), "the honest cameras sent too little to judge: {r:?}");
    assert!(r.queries_sent > 100 && r.progress_sent > 100, "the floods were too weak: {r:?}");
    assert_eq!(r.violations(), Vec::<String>::new(), "{r:?}");
    assert!(hub.stop(), "hub did not exit cleanly");
}
