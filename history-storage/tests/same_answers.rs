//! The head-office storage answers as the hub does: an in-process hub on the source clock
//! is fed six minutes of frames while a subscriber hands every history record it publishes
//! to a storage of this volume; over the closed minutes and grid step, the storage's
//! answers to `history/{stats,zones,heatmap,risk}` are the hub's, byte for byte. And when
//! nobody was subscribed while the minutes closed (the link to head office down), the hub
//! sends them again once somebody is, and the answers are the same.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::{keys, DetectionFrame, Format, MaskState, Person, Source, SourceKind};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::key_expr::OwnedKeyExpr;
use zenoh::time::{Timestamp, TimestampId, NTP64};
use zenoh_backend_proxemap::HistoryStorage;
use zenoh_backend_traits::Storage;

/// 2027-01-15T08:00:00Z, on a 5-minute step.
const T0_S: u64 = 1_800_000_000;
const SECONDS: u64 = 6 * 60 + 1;

fn frame(seq: u64, t_s: u64) -> DetectionFrame {
    let x = 3.0 + (t_s % 60) as f32 * 0.1;
    let mut people = vec![
        Person::standing(1, [x, 5.0], MaskState::Unmasked, 0.9),
        Person::standing(2, [x, 5.6], MaskState::Masked, 0.9),
    ];
    if t_s < 200 {
        people.push(Person::standing(3, [8.0, 10.0], MaskState::Masked, 0.9));
    }
    DetectionFrame {
        version: 1,
        source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
        seq,
        stamp_ns: (T0_S + t_s) * 1_000_000_000,
        robot_pose: None,
        people,
    }
}

/// The one answer's payload bytes to `sel`.
async fn hub_answer(s: &zenoh::Session, sel: &str) -> Vec<u8> {
    let replies = s.get(sel).timeout(Duration::from_secs(10)).await.expect("get");
    let r = replies.recv_async().await.expect("the hub answers");
    r.result().unwrap_or_else(|e| panic!("{sel}: {:?}", e.payload().try_to_string())).payload().to_bytes().to_vec()
}

fn rfc(t_s: u64) -> String {
    fusion_hub::history::query::rfc3339((T0_S + t_s) * 1_000_000_000)
}

type Received = Arc<Mutex<Vec<(ZBytes, Encoding)>>>;

/// Every record the hub publishes from now on, kept to be put into the storage.
async fn subscribe(s: &zenoh::Session) -> (zenoh::pubsub::Subscriber<()>, Received) {
    let records: Received = Arc::default();
    let sink = records.clone();
    let sub = s
        .declare_subscriber(keys::history_records("foodcourt"))
        .callback(move |sample| {
            if let Ok(mut v) = sink.lock() {
                v.push((sample.payload().clone(), sample.encoding().clone()));
            }
        })
        .await
        .expect("subscriber");
    (sub, records)
}

async fn feed(s: &zenoh::Session) {
    let key = keys::detections("foodcourt", SourceKind::Camera, "cam-1");
    for t in 0..SECONDS {
        let f = frame(t + 1, t);
        s.put(&key, proto::encode(&f, Format::Postcard))
            .encoding(Encoding::from(Format::POSTCARD_MIME))
            .await
            .expect("put");
        if t % 100 == 0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// Waits until the records received hold `want` parts (whole minutes and steps: a part
/// sent again is counted again).
async fn wait_parts(records: &Received, want: usize) {
    let until = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let parts: usize = records
            .lock()
            .expect("lock")
            .iter()
            .map(|(p, e)| {
                node::decode_bytes::<proto::HistoryRecord>(p, e, &proto::Limits::default()).expect("valid").parts.len()
            })
            .sum();
        if parts >= want {
            return;
        }
        assert!(std::time::Instant::now() < until, "only {parts} history parts received");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn hub(dir: &Path) -> fusion_hub::in_process::InProcess {
    let site = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
    let resilience = fusion_hub::ResilienceArgs { history: Some(dir.join("hub.redb")), ..Default::default() };
    fusion_hub::in_process::start_with(&site, fusion_hub::ClockMode::Source, None, resilience, Duration::from_secs(20))
        .await
        .expect("hub up")
}

/// Puts every record received into a new storage and compares its answers over the
/// closed range with the hub's.
async fn same_answers(s: &zenoh::Session, records: &Received, dir: &Path) {
    let mut storage = HistoryStorage::new(dir.join("head-office"), 30 * 86_400);
    let stamp = Timestamp::new(NTP64(0), TimestampId::rand());
    let records_key = OwnedKeyExpr::try_from("foodcourt/history/records".to_string()).expect("key");
    let published = records.lock().expect("lock").clone();
    for (p, e) in published {
        storage.put(Some(records_key.clone()), p, e, stamp).await.expect("a record the storage takes");
    }
    let range = format!("_time=[{}..{}[", rfc(0), rfc(300));
    for what in ["stats", "zones", "heatmap", "risk"] {
        let hub_bytes = hub_answer(s, &format!("{}?{range}", keys::history("foodcourt", what))).await;
        let k = OwnedKeyExpr::try_from(format!("foodcourt/history/{what}")).expect("key");
        let got = storage.get(Some(k), &range).await.expect("the storage answers");
        assert_eq!(got.len(), 1, "{what}: one answer");
        assert!(got[0].payload.to_bytes() == hub_bytes, "{what}: the storage's answer is not the hub's");
    }
    let stats: proto::StatsHistory = proto::decode(
        &hub_answer(s, &format!("{}?{range}", keys::history("foodcourt", "stats"))).await,
        Format::Postcard,
    )
    .expect("stats");
    assert_eq!(stats.minutes.len(), 5, "the five whole minutes of the range");
}

/// Six minutes and the first heat and risk steps close.
const CLOSED_PARTS: usize = 6 + 2;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_storage_fed_by_the_hubs_records_answers_as_the_hub() {
    let dir = std::env::temp_dir().join(format!("proxemap-same-answers-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let hub = hub(&dir).await;
    let s = hub.session.clone();
    let (_sub, records) = subscribe(&s).await;
    feed(&s).await;
    wait_parts(&records, CLOSED_PARTS).await;
    same_answers(&s, &records, &dir).await;
    drop(hub);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn minutes_closed_while_nobody_listened_are_sent_again_once_somebody_does() {
    let dir = std::env::temp_dir().join(format!("proxemap-resent-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let hub = hub(&dir).await;
    let s = hub.session.clone();
    feed(&s).await;
    // The minutes close, are written to the hub's store, and are published to nobody.
    let until = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let h: proto::Health = {
            let sel = keys::health("foodcourt", keys::HUB_PROCESS);
            proto::decode(&hub_answer(&s, &sel).await, Format::Postcard).expect("health")
        };
        if h.counters.get("history_written").copied().unwrap_or(0) >= CLOSED_PARTS as u64 {
            break;
        }
        assert!(std::time::Instant::now() < until, "the hub never wrote its minutes: {:?}", h.counters);
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (_sub, records) = subscribe(&s).await;
    wait_parts(&records, CLOSED_PARTS).await;
    let replaced = records.lock().expect("lock").iter().all(|(p, e)| {
        node::decode_bytes::<proto::HistoryRecord>(p, e, &proto::Limits::default()).expect("valid").replace
    });
    assert!(replaced, "what was sent again replaces, so a second copy changes nothing");
    same_answers(&s, &records, &dir).await;
    drop(hub);
    let _ = std::fs::remove_dir_all(&dir);
}
