//! The hub's cleaning side in-process on loopback Zenoh, against what a peer can send:
//! a flood of progress is rate-limited in its cleaner's lane (counted, and another
//! cleaner's reports still go through), and a plan query for a cleaner without a
//! liveliness token gets no plan.

use std::path::Path;
use std::time::Duration;

use proto::{keys, CleanerState, Format, Health, PlanRequest, Progress};
use zenoh::bytes::Encoding;

/// The hub in-process (source clock), connected to a peer session of the test's.
async fn start_hub() -> fusion_hub::in_process::InProcess {
    let site = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
    fusion_hub::in_process::start(&site, fusion_hub::ClockMode::Source, None, Duration::from_secs(30))
        .await
        .expect("hub up")
}

/// The hub's health (generous deadline for a loaded machine).
async fn health(s: &zenoh::Session) -> Health {
    fusion_hub::in_process::health(s, "foodcourt", Duration::from_secs(30)).await.expect("hub answers")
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

/// Puts `p` as a cleaner does: `Block`, so the transport drops none of a flood under
/// load (with `Drop` a busy machine lost some locally and the flood was never all
/// accounted for); what is refused is the hub's lanes' doing.
async fn put(s: &zenoh::Session, p: &Progress) {
    s.put(keys::progress("foodcourt", &p.cleaner), proto::encode(p, Format::Postcard))
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .expect("put");
}

fn count(h: &Health, name: &str) -> u64 {
    h.rejected.get(name).or_else(|| h.counters.get(name)).copied().unwrap_or(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_progress_flood_is_rate_limited_in_its_own_lane() {
    let hub = start_hub().await;
    let s = hub.session.clone();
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
    tokio::time::timeout(Duration::from_secs(60), hub.stop()).await.expect("hub stops").expect("run ok");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_query_without_a_liveliness_token_gets_no_plan() {
    let hub = start_hub().await;
    let s = hub.session.clone();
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
    tokio::time::timeout(Duration::from_secs(60), hub.stop()).await.expect("hub stops").expect("run ok");
}
