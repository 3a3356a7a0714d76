//! The hub's cleaning side in-process on loopback Zenoh, against what a peer can send:
//! a flood of progress is rate-limited in its cleaner's lane (counted, and another
//! cleaner's reports still go through), and a plan query for a cleaner without a
//! liveliness token gets no plan.

use std::path::Path;
use std::time::Duration;

use proto::{keys, CleanerState, Format, Health, PlanRequest, Progress};
use zenoh::bytes::Encoding;

/// A peer session on 127.0.0.1:0 and the hub, in-process (source clock), connected to it.
async fn start_hub() -> (zenoh::Session, tokio::sync::oneshot::Sender<()>, tokio::task::JoinHandle<anyhow::Result<()>>)
{
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").expect("mode");
    c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]").expect("listen");
    c.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
    let s = tokio::time::timeout(Duration::from_secs(10), zenoh::open(c)).await.expect("open in time").expect("open");
    let locator = s.info().locators().await.first().expect("a locator").to_string();
    let config = fusion_hub::Config {
        site_dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"),
        zenoh: node::ZenohArgs { connect: vec![locator], listen: vec!["tcp/127.0.0.1:0".into()], ..Default::default() },
        out: None,
        clock: fusion_hub::ClockMode::Source,
        record: None,
        http: None,
        resilience: Default::default(),
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let hub = tokio::spawn(fusion_hub::run(config, async move {
        let _ = stopped.await;
    }));
    health(&s).await;
    (s, stop, hub)
}

/// The hub's health, once it answers (generous deadline for a loaded machine).
async fn health(s: &zenoh::Session) -> Health {
    tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            if let Ok(replies) = s.get(keys::health("foodcourt", keys::HUB_PROCESS)).await {
                if let Ok(r) = replies.recv_async().await {
                    if let Ok(sample) = r.result() {
                        return proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding()))
                            .expect("health");
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
    .expect("hub answers")
}

fn report(cleaner: &str, seq: u64) -> Progress {
    Progress {
        version: proto::VERSION,
        cleaner: cleaner.into(),
        plan_id: 1,
        seq,
        stamp_ns: 0,
        state: CleanerState::Idle,
        pos_map_m: [1.0, 1.0],
        cells_done: 0,
        cells_total: 0,
        litres_used: 0.0,
        elapsed_s: 0.0,
        cells_done_new: vec![],
    }
}

async fn put(s: &zenoh::Session, p: &Progress) {
    s.put(keys::progress("foodcourt", &p.cleaner), proto::encode(p, Format::Postcard))
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        .await
        .expect("put");
}

fn count(h: &Health, name: &str) -> u64 {
    h.rejected.get(name).or_else(|| h.counters.get(name)).copied().unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_progress_flood_is_rate_limited_in_its_own_lane() {
    let (s, stop, hub) = start_hub().await;
    const FLOOD: u64 = 3000;
    for seq in 1..=FLOOD {
        put(&s, &report("cleaner-1", seq)).await;
    }
    // Every report of the flood is accounted for: taken, or refused by its lane.
    let refused = |h: &Health| count(h, "progress_rate_limited") + count(h, "progress_queue_full");
    let h = tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            let h = health(&s).await;
            if count(&h, "progress_in") + refused(&h) >= FLOOD {
                return h;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    })
    .await
    .expect("the flood is taken or refused");
    assert!(count(&h, "progress_rate_limited") > 0, "nothing rate-limited: {h:?}");
    assert!(count(&h, "progress_in") < FLOOD, "every report of the flood taken: {h:?}");
    // cleaner-2 has a lane of its own: its reports still go through.
    let before = count(&h, "progress_in");
    for seq in 1..=5 {
        put(&s, &report("cleaner-2", seq)).await;
    }
    tokio::time::timeout(Duration::from_secs(30), async {
        while count(&health(&s).await, "progress_in") < before + 5 {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
    .expect("cleaner-2's reports are taken after cleaner-1's flood");
    stop.send(()).expect("hub running");
    tokio::time::timeout(Duration::from_secs(60), hub).await.expect("hub stops").expect("join").expect("run ok");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_query_without_a_liveliness_token_gets_no_plan() {
    let (s, stop, hub) = start_hub().await;
    for who in ["ghost", "cleaner-1"] {
        let req = PlanRequest { version: proto::VERSION, cleaner: who.into(), pos_map_m: Some([8.0, 5.0]) };
        let replies = s
            .get(keys::plan("foodcourt", who))
            .payload(proto::encode(&req, Format::Postcard))
            .encoding(Encoding::from(Format::POSTCARD_MIME))
            .timeout(Duration::from_secs(20))
            .await
            .expect("get");
        while let Ok(reply) = replies.recv_async().await {
            assert!(reply.result().is_err(), "{who}, with no liveliness token, got a plan");
        }
    }
    let h = health(&s).await;
    assert_eq!(count(&h, "plan_not_live"), 2, "{h:?}");
    assert_eq!(count(&h, "plans_out"), 0, "{h:?}");
    stop.send(()).expect("hub running");
    tokio::time::timeout(Duration::from_secs(60), hub).await.expect("hub stops").expect("join").expect("run ok");
}
