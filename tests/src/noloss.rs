//! Shared parts of the fault tests: a router, the hub and a deterministic camera as real
//! processes, a recorder of every frame a source sent, and the fault-free reference: the
//! same frames replayed in order into an in-process `HubState`.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use proto::{keys, DetectionFrame, Health, Heatmap, Limits, Stats};
use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig, RecoveryConfig};

use crate::{get, Proc};

/// The site the fault tests run on.
pub const SITE: &str = "foodcourt";
/// The simulator seed every fault test's camera uses.
pub const SEED: &str = "11";

/// Every frame seen on a detection key, by sequence number, and how many came twice.
#[derive(Default)]
pub struct Record {
    pub frames: BTreeMap<u64, DetectionFrame>,
    pub duplicates: u64,
}

/// Records every frame of `key` (history and recovery on, like the hub) into the result.
pub async fn record(s: &zenoh::Session, key: &str) -> (zenoh_ext::AdvancedSubscriber<()>, Arc<Mutex<Record>>) {
    let rec: Arc<Mutex<Record>> = Arc::default();
    let sub = {
        let rec = rec.clone();
        s.declare_subscriber(key.to_string())
            .advanced()
            .history(HistoryConfig::default().detect_late_publishers())
            .recovery(RecoveryConfig::default().heartbeat())
            .callback(move |sample| {
                let f: DetectionFrame =
                    node::decode_bytes(sample.payload(), sample.encoding(), &Limits::default()).expect("a valid frame");
                let mut r = rec.lock().expect("record");
                if r.frames.insert(f.seq, f).is_some() {
                    r.duplicates += 1;
                }
            })
            .await
            .expect("recorder")
    };
    (sub, rec)
}

/// Waits until `rec` holds `n` frames numbered one after another (a source numbers its
/// frames on from the clock at its start, `node::seq_base`); panics with what it has
/// after `deadline`.
pub async fn wait_recorded(rec: &Arc<Mutex<Record>>, n: u64, deadline: Duration) {
    let until = Instant::now() + deadline;
    loop {
        {
            let r = rec.lock().expect("record");
            if r.frames.len() as u64 >= n {
                let seqs: Vec<u64> = r.frames.keys().copied().collect();
                let first = seqs[0];
                assert_eq!(seqs, (first..first + n).collect::<Vec<_>>(), "the recorder's frames are not {n} in a row");
                return;
            }
            assert!(Instant::now() < until, "recorder has {} of {n} frames", r.frames.len());
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The hub's health.
pub async fn hub_health(s: &zenoh::Session) -> Health {
    get(s, &keys::health(SITE, keys::HUB_PROCESS), None, Duration::from_secs(30)).await
}

/// Waits until the hub has accepted `n` frames; returns its stats then. Panics after
/// `deadline` with the hub's health.
pub async fn wait_accepted(s: &zenoh::Session, n: u64, deadline: Duration) -> Stats {
    let until = Instant::now() + deadline;
    loop {
        let st: Stats = get(s, &keys::stats(SITE, "all"), None, Duration::from_secs(30)).await;
        if st.frames >= n {
            return st;
        }
        if Instant::now() > until {
            let h = hub_health(s).await;
            panic!("the hub accepted {} of {n} frames; health {h:?}", st.frames);
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
}

/// Every heatmap window the hub answers, by name.
pub async fn hub_heatmaps(s: &zenoh::Session) -> BTreeMap<String, Heatmap> {
    let replies = s.get(format!("proxemap/{SITE}/heatmap/*")).timeout(Duration::from_secs(10)).await.expect("get");
    let mut out = BTreeMap::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            let m: Heatmap =
                node::decode_bytes(sample.payload(), sample.encoding(), &Limits::default()).expect("heatmap");
            out.insert(m.window.clone(), m);
        }
    }
    out
}

/// The fault-free reference: `frames` (in sequence order) into a fresh hub state on the
/// source clock, as the hub runs in these tests. Every window's heatmap.
pub fn reference(frames: &BTreeMap<u64, DetectionFrame>) -> BTreeMap<String, Heatmap> {
    let site = site::Site::load(crate::foodcourt()).expect("site");
    let mut h = fusion_hub::state::HubState::new(&site, fusion_hub::ClockMode::Source);
    for f in frames.values() {
        h.ingest(f, &f.source, 0).expect("the reference accepts every recorded frame");
    }
    h.window_names().into_iter().map(|w| (w.clone(), h.heatmap(&w).expect("window"))).collect()
}

/// Asserts the hub's heat equals the reference's in every window, cell for cell.
pub fn assert_same_heat(hub: &BTreeMap<String, Heatmap>, want: &BTreeMap<String, Heatmap>) {
    assert_eq!(hub.keys().collect::<Vec<_>>(), want.keys().collect::<Vec<_>>(), "windows differ");
    for (w, m) in want {
        let got = &hub[w];
        assert_eq!(got.stamp_ns, m.stamp_ns, "window {w}: hub clock differs");
        let total: f64 = m.cells.iter().map(|c| f64::from(*c)).sum();
        let diff = got.cells.iter().zip(&m.cells).filter(|(a, b)| a != b).count();
        assert_eq!(diff, 0, "window {w}: {diff} cells differ from the fault-free run (reference total {total})");
    }
    let all: f64 = want["all"].cells.iter().map(|c| f64::from(*c)).sum();
    assert!(all > 0.0, "the reference has no heat: the test would prove nothing");
}

/// The hub as the fault tests run it: a client of the router, on the source clock.
pub fn start_hub(router: &str, extra: &[&str]) -> Proc {
    let site = crate::foodcourt();
    // A client of the router; it listens on an ephemeral port only (never the default 7447).
    let mut args = vec![
        "--site",
        site.to_str().expect("utf-8"),
        "--mode",
        "client",
        "--connect",
        router,
        "--listen",
        "tcp/127.0.0.1:0",
        "--clock",
        "source",
    ];
    args.extend_from_slice(extra);
    Proc::start("fusion-hub", &args)
}

/// The deterministic simulated camera's arguments: cam-1, seed `SEED`, `frames` frames.
pub fn camera_args(router: &str, frames: &str, epoch: &str) -> Vec<String> {
    let site = crate::foodcourt();
    [
        "--id",
        "cam-1",
        "--site",
        site.to_str().expect("utf-8"),
        "--mode",
        "client",
        "--connect",
        router,
        "--seed",
        SEED,
        "--max-frames",
        frames,
        "--sim-epoch-ns",
        epoch,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The counter `name` of a health report (0 when absent).
pub fn counter(h: &Health, name: &str) -> u64 {
    h.counters.get(name).copied().unwrap_or(0)
}

/// The reject count `reason` of a health report (0 when absent).
pub fn rejected(h: &Health, reason: &str) -> u64 {
    h.rejected.get(reason).copied().unwrap_or(0)
}
