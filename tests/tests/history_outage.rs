//! The link from a site to head office dies without a word in the middle of the hour:
//! the head-office router (with its history storage) runs in its own network namespace,
//! and the site router's only way to it, a veth pair, goes down. No TCP connection closes,
//! so for Zenoh's lease (10 s) the link still looks subscribed, and the minutes that close
//! in that blind spot are published onto a dead link and lost on it. Once the link is
//! back, the hub sends them again from its own store, and head office holds every minute
//! the hub closed. The deploy configurations throughout (mutual TLS, access control); the
//! hub on the source clock, so the test's frames are all the time there is and a minute
//! closes every second or so. Needs root (`ip netns`).

use std::time::{Duration, Instant};

use proto::{keys, DetectionFrame, Format, Health, MaskState, Person, Source, SourceKind, StatsHistory};
use tests::deploy::{history_storage_cfg, open_within, router_args, start_router, start_router_logging_links, Certs};
use tests::netns::Netns;
use tests::noloss::{counter, hub_health};
use tests::{bin, free_port, get, Proc};
use zenoh::bytes::Encoding;

const SITE: &str = "foodcourt";

/// 2027-01-15T08:00:00Z, on a 5-minute step.
const T0_S: u64 = 1_800_000_000;

fn rfc(t_s: u64) -> String {
    fusion_hub::history::query::rfc3339((T0_S + t_s) * 1_000_000_000)
}

/// One frame a second of source time, two people walking, from cam-1.
async fn feed(s: &zenoh::Session, seconds: std::ops::Range<u64>) {
    let key = keys::detections(SITE, SourceKind::Camera, "cam-1");
    for t in seconds {
        let x = 3.0 + (t % 60) as f32 * 0.1;
        let f = DetectionFrame {
            version: 1,
            source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
            seq: t + 1,
            stamp_ns: (T0_S + t) * 1_000_000_000,
            robot_pose: None,
            people: vec![
                Person::standing(1, [x, 5.0], MaskState::Unmasked, 0.9),
                Person::standing(2, [x, 5.6], MaskState::Masked, 0.9),
            ],
        };
        s.put(&key, proto::encode(&f, Format::Postcard))
            .encoding(Encoding::from(Format::POSTCARD_MIME))
            .await
            .expect("put");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Waits until the hub's health passes `ok`; `what` names the wait in the failure.
async fn wait_health(s: &zenoh::Session, what: &str, within: Duration, ok: impl Fn(&Health) -> bool) -> Health {
    let until = Instant::now() + within;
    loop {
        let h = hub_health(s).await;
        if ok(&h) {
            return h;
        }
        assert!(Instant::now() < until, "{what}: {:?}", h.counters);
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// The site's hub on the source clock through the site router at `site_ep`, the site's
/// operator, and cam-1's session (the test feeds its frames).
async fn start_site(certs: &Certs, site_ep: &str) -> (Proc, zenoh::Session, zenoh::Session) {
    let site_dir = tests::foodcourt();
    let mut hub_args: Vec<String> =
        vec!["--site".into(), site_dir.to_string_lossy().into_owned(), "--clock".into(), "source".into()];
    hub_args.extend(certs.device_flags("fusion-hub", site_ep));
    let hub = Proc::start("fusion-hub", &hub_args.iter().map(String::as_str).collect::<Vec<_>>());
    let op = open_within(certs.device_config(Some("operator"), site_ep), Duration::from_secs(30))
        .await
        .expect("the site operator connects");
    let cam = open_within(certs.device_config(Some("edge-camera-cam-1"), site_ep), Duration::from_secs(30))
        .await
        .expect("cam-1 connects");
    (hub, op, cam)
}

/// Head office's storage subscribed to the site's records, two minutes close and are
/// published; returns how many records the hub has published.
async fn first_two_minutes(op: &zenoh::Session, cam: &zenoh::Session) -> u64 {
    wait_health(op, "head office never subscribed", Duration::from_secs(60), |h| counter(h, "history_heard") == 1)
        .await;
    feed(cam, 0..150).await;
    let h = wait_health(op, "the first minutes were not published", Duration::from_secs(30), |h| {
        counter(h, "history_published") >= 2
    })
    .await;
    counter(&h, "history_published")
}

/// Head office back: the two minutes it missed are sent again (the loss counted); another
/// minute and the first grid step close over a live link, the hub stops (publishing the
/// minute it had open), and head office's storage holds every minute, the missed ones too
/// (the hub down, only the storage answers).
async fn resent_then_all_six(certs: &Certs, ho_ep: &str, hub: Proc, op: &zenoh::Session, cam: &zenoh::Session) {
    let h = wait_health(op, "the minutes head office missed were not sent again", Duration::from_secs(90), |h| {
        counter(h, "history_heard") == 1 && counter(h, "history_resent") >= 2
    })
    .await;
    assert!(counter(&h, "history_unsubscribed") >= 1, "the loss was not counted: {:?}", h.counters);
    feed(cam, 250..330).await;
    // Minutes 0 to 4 and the first heat and risk steps are in the hub's store.
    wait_health(op, "the last minute never closed", Duration::from_secs(30), |h| counter(h, "history_written") >= 7)
        .await;
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
    let head = open_within(certs.device_config(Some("operator-head-office"), ho_ep), Duration::from_secs(30))
        .await
        .expect("the head-office operator connects");
    holds_all_six(&head).await;
}

/// Waits until head office's storage holds the six minutes the hub closed (0 to 300 s),
/// each with its people.
async fn holds_all_six(head: &zenoh::Session) {
    let sel = format!("{}?_time=[{}..{}[", keys::history(SITE, "stats"), rfc(0), rfc(360));
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let stats: StatsHistory = get(head, &sel, None, Duration::from_secs(30)).await;
        let starts: Vec<u64> = stats.minutes.iter().map(|m| m.start_ns / 1_000_000_000 - T0_S).collect();
        if starts == [0, 60, 120, 180, 240, 300] {
            assert!(stats.minutes.iter().all(|m| m.people_peak >= 1), "a minute without its people: {stats:?}");
            return;
        }
        assert!(Instant::now() < until, "head office holds the minutes starting at {starts:?} s, not all six");
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn minutes_closed_while_a_dead_link_still_looked_up_reach_head_office() {
    let tag = std::process::id() % 100_000;
    let ns = Netns::new("histo", tag, [252, (tag % 200) as u8 + 20]);
    let ho_addr = ns.inside_addr();
    let certs = Certs::make_for_hosts(
        "history-outage",
        &["127.0.0.1", "localhost", &ho_addr],
        &["router-foodcourt", "head-office", "fusion-hub", "edge-camera-cam-1", "operator", "operator-head-office"],
    );
    let ho_ep = format!("tls/{ho_addr}:{}", free_port());
    let site_ep = format!("tls/127.0.0.1:{}", free_port());

    // Head office, behind the link: its router keeps every site's history in its storage.
    let store_dir = std::env::temp_dir().join(format!("proxemap-outage-history-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&store_dir);
    let args =
        router_args("head-office-router.json5", &certs, "head-office", &ho_ep, None, &history_storage_cfg(&store_dir));
    let mut ho = Proc::start_cmd(
        "proxemap-router-head-office",
        "ip",
        &ns.exec_args(&bin("proxemap-router").to_string_lossy(), &args).iter().map(String::as_str).collect::<Vec<_>>(),
    );
    let mut site = start_router("site-router.json5", &certs, "router-foodcourt", &site_ep, Some(&ho_ep));
    let (hub, op, cam) = start_site(&certs, &site_ep).await;

    let before = first_two_minutes(&op, &cam).await;

    // The link dies without a word; two more minutes close in the blind spot, and are
    // published to a link that still looks subscribed.
    ns.link(false);
    feed(&cam, 150..250).await;
    let h = wait_health(&op, "the blind spot's minutes were not published", Duration::from_secs(30), |h| {
        counter(h, "history_published") >= before + 2
    })
    .await;
    assert_eq!(counter(&h, "history_heard"), 1, "the dead link was seen before its minutes went: no blind spot tested");
    // The lease runs out: the hub sees nobody subscribed.
    wait_health(&op, "the dead link was never seen", Duration::from_secs(60), |h| counter(h, "history_heard") == 0)
        .await;
    // The link comes back; the site router reconnects, and what head office missed goes
    // again.
    ns.link(true);
    resent_then_all_six(&certs, &ho_ep, hub, &op, &cam).await;
    assert!(ho.is_running() && site.is_running(), "a router died");
    drop(cam);
    drop(op);
    let _ = std::fs::remove_dir_all(&store_dir);
}

/// Head office is restarted (maintenance) while the site's hub runs: the minutes that close
/// while its router is down find nobody subscribed, and go once its storage is back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn minutes_closed_while_head_office_was_down_reach_it_once_it_is_back() {
    let certs = Certs::make(
        "history-restart",
        &["router-foodcourt", "head-office", "fusion-hub", "edge-camera-cam-1", "operator", "operator-head-office"],
    );
    let ho_ep = format!("tls/127.0.0.1:{}", free_port());
    let site_ep = format!("tls/127.0.0.1:{}", free_port());
    let store_dir = std::env::temp_dir().join(format!("proxemap-restart-history-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&store_dir);
    let storage = history_storage_cfg(&store_dir);
    let start_ho =
        || start_router_logging_links("head-office-router.json5", &certs, "head-office", &ho_ep, None, &storage);
    let ho = start_ho();
    let mut site =
        start_router_logging_links("site-router.json5", &certs, "router-foodcourt", &site_ep, Some(&ho_ep), &[]);
    let (hub, op, cam) = start_site(&certs, &site_ep).await;

    let before = first_two_minutes(&op, &cam).await;

    // Head office goes down cleanly: its connections close, and the hub sees nobody
    // subscribed at once. Two minutes close meanwhile.
    assert!(ho.stop(), "the head-office router did not exit cleanly");
    wait_health(&op, "head office's going was never seen", Duration::from_secs(30), |h| {
        counter(h, "history_heard") == 0
    })
    .await;
    feed(&cam, 150..250).await;
    wait_health(&op, "the minutes closed meanwhile were not written", Duration::from_secs(30), |h| {
        counter(h, "history_written") >= before + 2
    })
    .await;

    // Back, on the same storage files: the site router reconnects, and what head office
    // missed goes.
    let ho = start_ho();
    resent_then_all_six(&certs, &ho_ep, hub, &op, &cam).await;
    assert!(site.is_running(), "the site router died");
    assert!(ho.stop(), "the restarted head-office router did not exit cleanly");
    drop(cam);
    drop(op);
    let _ = std::fs::remove_dir_all(&store_dir);
}
