//! A site bridged to head office with the deploy configurations: the site router
//! (`site-router.json5`) connects to the head-office router (`head-office-router.json5`)
//! over mutual TLS, and head office receives aggregates (stats, heat maps, history) but
//! never a detection, a track or a health report, while the site's own operator sees
//! detections; the head-office dashboard shows the site's present and past from there.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::{keys, Heatmap, Stats, StatsHistory, ZonesHistory};
use tests::deploy::{history_storage_cfg, open_within, start_router_logging_links, Certs, LINKS_LOGGED};
use tests::{free_port, get, Proc};

const SITE: &str = "foodcourt";

/// Keys of every sample a subscriber on `key` receives.
async fn record(s: &zenoh::Session, key: &str) -> (zenoh::pubsub::Subscriber<()>, Arc<Mutex<Vec<String>>>) {
    let seen = Arc::new(Mutex::new(Vec::new()));
    let sink = seen.clone();
    let sub = s
        .declare_subscriber(key.to_string())
        .callback(move |sample| {
            if let Ok(mut v) = sink.lock() {
                v.push(sample.key_expr().to_string());
            }
        })
        .await
        .expect("subscriber");
    (sub, seen)
}

/// How many replies `selector` gets within 3 s.
async fn replies(s: &zenoh::Session, selector: &str) -> usize {
    let r = s.get(selector).timeout(Duration::from_secs(3)).await.expect("get is sent");
    let mut n = 0;
    while let Ok(reply) = r.recv_async().await {
        n += usize::from(reply.result().is_ok());
    }
    n
}

fn detections(keys: &[String]) -> usize {
    keys.iter().filter(|k| k.contains("/detections/")).count()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn head_office_gets_aggregates_and_never_a_detection() {
    let certs = Certs::make(
        "head-office",
        &["router-foodcourt", "head-office", "fusion-hub", "edge-camera-cam-1", "operator", "operator-head-office"],
    );
    let ho_ep = format!("tls/127.0.0.1:{}", free_port());
    let site_ep = format!("tls/127.0.0.1:{}", free_port());
    let site_dir = tests::foodcourt();
    let site_s = site_dir.to_str().expect("utf-8 path");
    let epoch = node::now_ns().to_string();

    // The head-office router keeps every site's history in its storage (the proxemap volume).
    let store_dir = std::env::temp_dir().join(format!("proxemap-ho-history-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&store_dir);
    let storage = history_storage_cfg(&store_dir);
    let start_ho =
        || start_router_logging_links("head-office-router.json5", &certs, "head-office", &ho_ep, None, &storage);
    let mut ho = start_ho();
    let mut site =
        start_router_logging_links("site-router.json5", &certs, "router-foodcourt", &site_ep, Some(&ho_ep), &[]);
    let mut hub_args: Vec<String> = vec!["--site".into(), site_s.into()];
    hub_args.extend(certs.device_flags("fusion-hub", &site_ep));
    let hub = Proc::start("fusion-hub", &hub_args.iter().map(String::as_str).collect::<Vec<_>>());
    let mut cam_args: Vec<String> =
        ["--id", "cam-1", "--site", site_s, "--scenario", "walk:4.5,1.2;12.5,1.2@1.2", "--sim-epoch-ns", &epoch]
            .iter()
            .map(|s| s.to_string())
            .collect();
    cam_args.extend(certs.device_flags("edge-camera-cam-1", &site_ep));
    let cam = Proc::start("edge-camera", &cam_args.iter().map(String::as_str).collect::<Vec<_>>());

    let op = open_within(certs.device_config(Some("operator"), &site_ep), Duration::from_secs(30))
        .await
        .expect("the site operator connects");
    let head = open_within(certs.device_config(Some("operator-head-office"), &ho_ep), Duration::from_secs(30))
        .await
        .expect("the head-office operator connects");
    // The head-office router's own peer: what the site router lets through to head office
    // even if the head-office router had no rules of its own.
    let ho_direct = open_within(certs.device_config(Some("head-office"), &site_ep), Duration::from_secs(30))
        .await
        .expect("a head-office-certified client connects to the site router");

    // A site operator may subscribe under its site only; head office to everything.
    let (_site_sub, site_seen) = record(&op, &keys::site_all(SITE)).await;
    let (_head_sub, head_seen) = record(&head, "proxemap/**").await;
    let (_direct_sub, direct_seen) = record(&ho_direct, "proxemap/**").await;

    // Aggregates cross the bridge: a heat map and window stats, asked from head office.
    let map: Heatmap = get(&head, &keys::heatmap(SITE, "all"), None, Duration::from_secs(60)).await;
    assert_eq!(map.window, "all");
    let stats: Stats = get(&head, &keys::stats(SITE, "10s"), None, Duration::from_secs(30)).await;
    assert_eq!(stats.window, "10s");
    let stats: Stats = get(&ho_direct, &keys::stats(SITE, "10s"), None, Duration::from_secs(30)).await;
    assert_eq!(stats.window, "10s");

    // Everything else stays on the site, whoever asks from head office.
    for (who, s) in [("head office", &head), ("the head-office link", &ho_direct)] {
        for selector in [
            keys::tracks(SITE),
            keys::health(SITE, keys::HUB_PROCESS),
            keys::plan(SITE, "cleaner-1"),
            keys::site_all(SITE),
        ] {
            assert_eq!(replies(s, &selector).await, 0, "{who} got a reply to {selector}");
        }
    }

    // Ten seconds of a camera at 10 fps: the site operator sees its detections; head office none.
    tokio::time::sleep(Duration::from_secs(10)).await;
    let site_n = detections(&site_seen.lock().expect("lock"));
    // Alerts and history records are aggregates and may cross; nothing else may.
    let not_alert = |v: &Mutex<Vec<String>>| -> Vec<String> {
        let aggregates = [keys::alerts(SITE), keys::history_records(SITE)];
        v.lock().expect("lock").iter().filter(|k| !aggregates.contains(k)).cloned().collect()
    };
    let head_keys = not_alert(&head_seen);
    let direct_keys = not_alert(&direct_seen);
    assert!(site_n >= 20, "the site operator saw only {site_n} detections");
    assert!(head_keys.is_empty(), "head office received {:?}", &head_keys[..head_keys.len().min(5)]);
    assert!(direct_keys.is_empty(), "the head-office link received {:?}", &direct_keys[..direct_keys.len().min(5)]);

    // The head-office dashboard (`fusion-hub dashboard`), a client of the head-office
    // router with the head-office operator's certificate and the site's files: the site in
    // the overview, its live statistics and maps but never a
    // track (they stay on the site), and its history, which crosses as an aggregate.
    let hport = free_port();
    let http = format!("127.0.0.1:{hport}");
    let mut dash_args = certs.device_flags("operator-head-office", &ho_ep);
    dash_args.extend(["dashboard", "--sites", site_s, "--http", &http].map(String::from));
    let dash =
        Proc::start_with_env("fusion-hub", &dash_args.iter().map(String::as_str).collect::<Vec<_>>(), LINKS_LOGGED);
    let api = |path: &'static str| async move {
        let until = std::time::Instant::now() + Duration::from_secs(30);
        loop {
            if let Some((status, body)) = tests::http_get_raw(hport, path).await {
                if status.contains(" 200") {
                    let v: serde_json::Value = serde_json::from_str(&body).expect("JSON");
                    return v;
                }
            }
            assert!(std::time::Instant::now() < until, "GET {path}: no 200 from the head-office dashboard");
            tokio::time::sleep(Duration::from_millis(300)).await;
        }
    };
    let until = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let o = api("/api/overview").await;
        if o["sites"]
            .as_array()
            .is_some_and(|s| s.iter().any(|s| s["site"] == SITE && s["people_now"].as_u64() >= Some(1)))
        {
            break;
        }
        if std::time::Instant::now() >= until {
            // Whether head office's own session is answered tells a route lost at the
            // head-office router from one lost to the dashboard's session alone.
            let direct = replies(&head, &keys::stats(SITE, "10s")).await;
            panic!(
                "the overview never showed {SITE} with its walker: {o}; head office's own session got {direct} replies"
            );
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let view = api("/api/view?window=10s").await;
    assert!(view["stats"]["people_now"].as_u64() >= Some(1), "no live statistics at head office: {}", view["stats"]);
    assert!(view["heat"]["cells_b64"].is_string(), "no live heat map at head office");
    assert!(view["tracks"].is_null(), "a track reached head office: {}", view["tracks"]);
    // Asked again while empty: a query that reaches the site just as a link re-forms
    // gets no answer (seen here once in 25 runs under load, from neither the hub nor the
    // storage, the hub's history publisher losing its subscriber at that moment too).
    let until = std::time::Instant::now() + Duration::from_secs(30);
    let past = loop {
        let past = api("/api/history?time=[now(-1h)..now()]").await;
        if past["minutes"].as_array().is_some_and(|m| !m.is_empty()) || std::time::Instant::now() >= until {
            break past;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    assert!(past["minutes"].as_array().is_some_and(|m| !m.is_empty()), "no history at head office: {past}");
    assert!(past["heat"]["max"].as_f64() > Some(0.0), "no heat over the last hour at head office: {}", past["heat"]);
    assert!(!past.to_string().contains("pos_map_m"), "a person in history");
    assert!(dash.stop(), "the head-office dashboard did not exit cleanly");

    // The site's hub stops (publishing the minute and grid steps it had open): head office
    // still answers the hub's own history keys, from the storage its router runs, and again
    // after that router restarts, from the storage's files.
    assert!(cam.stop(), "edge-camera did not exit cleanly");
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
    let range = "?_time=[now(-1h)..now()]";
    let from_storage = |label: &'static str| {
        let head = &head;
        async move {
            let stats: StatsHistory =
                get(head, &format!("{}{range}", keys::history(SITE, "stats")), None, Duration::from_secs(30)).await;
            let peak = stats.minutes.iter().map(|m| m.people_peak).max();
            assert!(peak >= Some(1), "{label}: no walker in the stored minutes: {stats:?}");
            let zones: ZonesHistory =
                get(head, &format!("{}{range}", keys::history(SITE, "zones")), None, Duration::from_secs(30)).await;
            assert!(zones.seconds >= 5, "{label}: only {} seconds stored", zones.seconds);
            let heat: Heatmap =
                get(head, &format!("{}{range}", keys::history(SITE, "heatmap")), None, Duration::from_secs(30)).await;
            assert!(heat.cells.iter().any(|c| *c > 0.0), "{label}: no heat stored");
            let json = format!("{}{range};format=json", keys::history(SITE, "stats"));
            let r = head.get(&json).timeout(Duration::from_secs(5)).await.expect("get is sent");
            let reply = r.recv_async().await.expect("the storage answers in JSON");
            let body = reply.result().expect("a JSON answer").payload().try_to_string().expect("UTF-8").to_string();
            assert!(body.contains("\"minutes\"") && !body.contains("pos_map_m"), "{label}: {body}");
            stats.minutes.len()
        }
    };
    let stored = from_storage("with the hub stopped").await;
    assert!(ho.stop(), "the head-office router did not exit cleanly");
    ho = start_ho();
    let again = from_storage("after the head-office router restarted").await;
    assert_eq!(stored, again, "the restarted storage lost minutes");
    // A report of the hour, over Zenoh from head office, with no site process up.
    let report_dir = store_dir.join("report");
    let hour = |d: i64| {
        let t = std::time::SystemTime::now().checked_add(Duration::from_secs(60)).expect("time");
        let t = if d < 0 { t - Duration::from_secs(3600) } else { t };
        humantime::format_rfc3339_seconds(t).to_string()
    };
    let mut report_args = certs.device_flags("operator-head-office", &ho_ep);
    let (from, to) = (hour(-1), hour(0));
    let out_s = report_dir.to_str().expect("utf-8 path").to_string();
    report_args.extend(["--site", site_s, "--out", &out_s, "report", "--from", &from, "--to", &to].map(String::from));
    let made = std::process::Command::new(tests::bin("fusion-hub")).args(&report_args).output().expect("report runs");
    assert!(made.status.success(), "report: {}", String::from_utf8_lossy(&made.stderr));
    let csv = std::fs::read_to_string(report_dir.join("minutes.csv")).expect("minutes.csv");
    assert_eq!(csv.lines().count(), stored + 1, "the report's minutes are the storage's: {csv}");
    assert!(report_dir.join("index.html").exists(), "no report page");
    // Every site's history in one query: the storage is local to the head-office router.
    let every = replies(&head, "proxemap/*/history/stats?_time=[now(-1h)..now()]").await;
    assert_eq!(every, 1, "one answer per stored site, from the head-office storage");
    let bad = format!("{}?_time=yesterday", keys::history(SITE, "stats"));
    assert_eq!(replies(&head, &bad).await, 0, "a malformed range got an answer");

    assert!(ho.is_running() && site.is_running(), "a router died");
    let _ = std::fs::remove_dir_all(&store_dir);
}
