//! Mutual TLS and access control against the real router with the deploy configuration
//! (`deploy/zenoh/site-router.json5`, `device.json5`), certificates made by
//! `deploy/make-certs` at test time: strangers are refused at the handshake, and each
//! certificate's common name may touch only its own keys, while the legitimate paths
//! (camera → hub, cleaner ↔ its own plan, operator reads) work through the router.

use std::time::Duration;

use proto::{keys, CleaningPlan, Format, Health, PlanRequest, SourceKind};
use tests::deploy::{fail_fast, open_within, start_router, Certs};
use tests::{free_port, get, Proc};
use zenoh::bytes::Encoding;

const SITE: &str = "foodcourt";
const DEVICES: [&str; 8] = [
    "router-foodcourt",
    "fusion-hub",
    "edge-camera-cam-1",
    "edge-camera-cam-2",
    "robot-agent-hsr-1",
    "cleaner-agent-cleaner-1",
    "cleaner-agent-cleaner-2",
    "operator",
];
/// Not valid postcard for any message: every copy that reaches the hub is counted as
/// rejected, so the hub's `rejected` total counts exactly the samples that got through.
const GARBAGE: &[u8] = b"\xff\xff\xff\xff not a frame";

async fn hub_health(op: &zenoh::Session) -> Health {
    get(op, &keys::health(SITE, keys::HUB_PROCESS), None, Duration::from_secs(30)).await
}

async fn rejected(op: &zenoh::Session) -> u64 {
    hub_health(op).await.rejected.values().sum()
}

/// Waits until the hub has rejected `want` samples in all; returns what it saw last.
async fn wait_rejected(op: &zenoh::Session, want: u64) -> u64 {
    let until = std::time::Instant::now() + Duration::from_secs(20);
    loop {
        let n = rejected(op).await;
        if n >= want || std::time::Instant::now() > until {
            return n;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn put_garbage(s: &zenoh::Session, key: &str, n: usize) {
    for _ in 0..n {
        s.put(key, GARBAGE).encoding(Encoding::from(Format::POSTCARD_MIME)).await.expect("put is queued");
    }
}

/// Replies to `selector` within 3 s: plans decoded, errors counted.
async fn plan_replies(s: &zenoh::Session, selector: &str, cleaner: &str) -> Vec<CleaningPlan> {
    let req = PlanRequest { version: proto::VERSION, cleaner: cleaner.into(), pos_map_m: Some([1.0, 1.0]) };
    let replies = s
        .get(selector)
        .payload(proto::encode(&req, Format::Postcard))
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        .timeout(Duration::from_secs(3))
        .await
        .expect("get is sent");
    let mut plans = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            plans
                .push(proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding())).expect("a plan"));
        }
    }
    plans
}

// Long by design: one router, one certificate after another, each allowed and denied key
// checked in turn against the same running site; split, the steps would share all their state.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_site_router_lets_each_certificate_touch_only_its_own_keys() {
    let certs = Certs::make("acl", &DEVICES);
    // Same common name as a real camera, signed by another CA.
    let foreign = Certs::make("acl-foreign", &["edge-camera-cam-1"]);
    let ep = format!("tls/127.0.0.1:{}", free_port());
    let site = tests::foodcourt();
    let site_s = site.to_str().expect("utf-8 path");
    let epoch = node::now_ns().to_string();

    // A real camera started before its router must keep retrying, not exit.
    let mut cam_args: Vec<String> = [
        "--id",
        "cam-1",
        "--site",
        site_s,
        "--scenario",
        "walk:4.5,1.2;12.5,1.2@1.2",
        "--time-scale",
        "4",
        "--sim-epoch-ns",
        &epoch,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    cam_args.extend(certs.device_flags("edge-camera-cam-1", &ep));
    let mut cam = Proc::start("edge-camera", &cam_args.iter().map(String::as_str).collect::<Vec<_>>());
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(cam.is_running(), "edge-camera exited while its router was missing");

    let mut router = start_router("site-router.json5", &certs, "router-foodcourt", &ep, None);
    let mut hub_args: Vec<String> = vec!["--site".into(), site_s.into()];
    hub_args.extend(certs.device_flags("fusion-hub", &ep));
    let hub = Proc::start("fusion-hub", &hub_args.iter().map(String::as_str).collect::<Vec<_>>());
    let op = open_within(certs.device_config(Some("operator"), &ep), Duration::from_secs(30))
        .await
        .expect("the operator connects with its certificate");

    // Camera → router → hub: the real camera's frames arrive and are all accepted.
    let until = std::time::Instant::now() + Duration::from_secs(60);
    let h = loop {
        let h = hub_health(&op).await;
        if h.frames_in >= 20 || std::time::Instant::now() > until {
            break h;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    assert!(h.frames_in >= 20, "the hub got {} frames from cam-1 through the router", h.frames_in);
    assert!(h.rejected.is_empty(), "the hub rejected honest frames: {:?}", h.rejected);

    // The operator reads: it receives the camera's detections by subscribing.
    let sub = op.declare_subscriber(keys::detections_any(SITE)).await.expect("operator subscribes");
    let seen = tokio::time::timeout(Duration::from_secs(15), sub.recv_async()).await;
    assert!(matches!(seen, Ok(Ok(_))), "the operator's subscriber got no detection");
    // Undeclared at once: a full, undrained subscriber queue would stall the whole session.
    sub.undeclare().await.expect("undeclare");

    // Strangers are refused at the TLS handshake: no certificate, and a certificate with a
    // device's name signed by another CA.
    let mut none = certs.device_config(None, &ep);
    fail_fast(&mut none, 3000);
    assert!(open_within(none, Duration::from_secs(20)).await.is_none(), "a client with no certificate got in");
    let mut forged = certs.device_config(Some("edge-camera-cam-1"), &ep);
    forged
        .insert_json5("transport/link/tls/connect_certificate", &format!("{:?}", foreign.path("edge-camera-cam-1.pem")))
        .expect("cert path");
    forged
        .insert_json5(
            "transport/link/tls/connect_private_key",
            &format!("{:?}", foreign.path("edge-camera-cam-1-key.pem")),
        )
        .expect("key path");
    fail_fast(&mut forged, 3000);
    assert!(open_within(forged, Duration::from_secs(20)).await.is_none(), "a foreign CA's certificate got in");

    // Publishing as someone else. Each row: who, where it tries to publish, and a key it
    // may publish on (the marker). The marker is sent after the attempts on the same
    // session; once the hub has counted it, the attempts (sent earlier) would have been
    // counted too, so exactly one more rejection means every attempt was dropped by the router.
    let cam2 = open_within(certs.device_config(Some("edge-camera-cam-2"), &ep), Duration::from_secs(30))
        .await
        .expect("cam-2 connects");
    let hsr = open_within(certs.device_config(Some("robot-agent-hsr-1"), &ep), Duration::from_secs(30))
        .await
        .expect("hsr-1 connects");
    let c2 = open_within(certs.device_config(Some("cleaner-agent-cleaner-2"), &ep), Duration::from_secs(30))
        .await
        .expect("cleaner-2 connects");
    let cam1_key = keys::detections(SITE, SourceKind::Camera, "cam-1");
    let cam2_key = keys::detections(SITE, SourceKind::Camera, "cam-2");
    let hsr_key = keys::detections(SITE, SourceKind::Robot, "hsr-1");
    let rows: [(&str, &zenoh::Session, String, String); 5] = [
        ("cam-2 as cam-1", &cam2, cam1_key.clone(), cam2_key.clone()),
        ("cam-2 as a robot", &cam2, hsr_key.clone(), cam2_key.clone()),
        ("hsr-1 as cam-2", &hsr, cam2_key.clone(), hsr_key.clone()),
        ("cleaner-2 as cleaner-1", &c2, keys::progress(SITE, "cleaner-1"), keys::progress(SITE, "cleaner-2")),
        ("cleaner-2 as a camera", &c2, cam2_key.clone(), keys::progress(SITE, "cleaner-2")),
    ];
    for (what, session, forbidden, own) in rows {
        let before = rejected(&op).await;
        put_garbage(session, &forbidden, 3).await;
        put_garbage(session, &own, 1).await;
        let after = wait_rejected(&op, before + 1).await;
        tokio::time::sleep(Duration::from_secs(1)).await;
        let settled = rejected(&op).await;
        assert!(after > before, "{what}: its own key's marker never reached the hub");
        assert_eq!(settled, before + 1, "{what}: the hub got {} of the 3 forged samples", settled - before - 1);
    }

    // Alerts: a robot may sound one (its alarms go on `alerts`), a camera may not.
    let heard = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let count = heard.clone();
    let alerts = op
        .declare_subscriber(keys::alerts(SITE))
        .callback(move |_| {
            count.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .await
        .expect("operator subscribes to alerts");
    tokio::time::sleep(Duration::from_secs(1)).await;
    put_garbage(&cam2, &keys::alerts(SITE), 3).await;
    put_garbage(&hsr, &keys::alerts(SITE), 1).await;
    let until = std::time::Instant::now() + Duration::from_secs(20);
    while heard.load(std::sync::atomic::Ordering::Relaxed) == 0 && std::time::Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(heard.load(std::sync::atomic::Ordering::Relaxed), 1, "alerts heard: the robot's one, none of cam-2's");
    alerts.undeclare().await.expect("undeclare");

    // An operator cannot publish: nothing it puts reaches the hub (checked with a later
    // marker from cam-2, after the operator's puts had time to arrive).
    let before = rejected(&op).await;
    put_garbage(&op, &cam1_key, 3).await;
    put_garbage(&op, &keys::progress(SITE, "cleaner-1"), 3).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    put_garbage(&cam2, &cam2_key, 1).await;
    wait_rejected(&op, before + 1).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert_eq!(rejected(&op).await, before + 1, "an operator's put reached the hub");

    // Plans: cleaner-2 gets its own; asking for cleaner-1's (by name or by wildcard)
    // gets nothing, and the hub never even sees the query; nor does an operator's.
    let plans_out = |h: &Health| h.counters.get("plans_out").copied().unwrap_or(0);
    let p0 = plans_out(&hub_health(&op).await);
    // cleaner-2 is live, as cleaner-agent is: its token on its own health key.
    let _c2_alive =
        c2.liveliness().declare_token(keys::health(SITE, &keys::cleaner_process("cleaner-2"))).await.expect("token");
    let own = plan_replies(&c2, &keys::plan(SITE, "cleaner-2"), "cleaner-2").await;
    assert_eq!(own.len(), 1, "cleaner-2 did not get its own plan");
    assert_eq!(own[0].cleaner, "cleaner-2");
    let p1 = plans_out(&hub_health(&op).await);
    assert_eq!(p1, p0 + 1, "the hub handed out {} plans for one request", p1 - p0);
    for (who, session, selector) in [
        ("cleaner-2", &c2, keys::plan(SITE, "cleaner-1")),
        ("cleaner-2", &c2, keys::plan(SITE, "*")),
        ("the operator", &op, keys::plan(SITE, "cleaner-1")),
    ] {
        let got = plan_replies(session, &selector, "cleaner-1").await;
        assert!(got.is_empty(), "{who} asking {selector} got {} plans", got.len());
    }
    assert_eq!(plans_out(&hub_health(&op).await), p1, "a forbidden plan query reached the hub");

    // A real cleaner with its own certificate pulls its plan and reports progress.
    let mut cl_args: Vec<String> = ["--id", "cleaner-1", "--site", site_s, "--time-scale", "50", "--poll-s", "0.5"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    cl_args.extend(certs.device_flags("cleaner-agent-cleaner-1", &ep));
    let cleaner = Proc::start("cleaner-agent", &cl_args.iter().map(String::as_str).collect::<Vec<_>>());
    let until = std::time::Instant::now() + Duration::from_secs(60);
    let progress_in = loop {
        let n = hub_health(&op).await.counters.get("progress_in").copied().unwrap_or(0);
        if n > 0 || std::time::Instant::now() > until {
            break n;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    assert!(progress_in > 0, "no progress from the real cleaner-1 reached the hub");
    // Junk markers were all the hub ever rejected: no honest frame or progress report (an
    // honest one is valid postcard, so it could only be refused for another reason).
    let h = hub_health(&op).await;
    let junk = h.rejected.get("malformed_postcard").copied().unwrap_or(0);
    assert!(junk >= 6, "the six markers were not all counted: {:?}", h.rejected);
    assert_eq!(h.rejected.values().sum::<u64>(), junk, "the hub rejected honest traffic: {:?}", h.rejected);

    assert!(router.is_running(), "the router died");
    assert!(cleaner.stop(), "cleaner-agent did not exit cleanly");
    assert!(cam.stop(), "edge-camera did not exit cleanly");
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
}
