//! The lab deployment: the real router from `deploy/zenoh/site-router-plain.json5` and the
//! processes as its clients with `deploy/zenoh/device-plain.json5`. Both clients start
//! before the router exists and must wait for it rather than exit (Zenoh's client default).

use std::time::Duration;

use proto::{keys, Health};
use tests::deploy::{deploy_config, start_plain_router};
use tests::{client, free_port, get, Proc};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_started_before_the_router_wait_for_it_and_then_work() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let site = tests::foodcourt();
    let site_s = site.to_str().expect("utf-8 path");
    let device = deploy_config("device-plain.json5");
    let device_s = device.to_str().expect("utf-8 path");
    let epoch = node::now_ns().to_string();
    let zenoh_flags = ["--config", device_s, "--connect", &ep];
    let mut hub = Proc::start("fusion-hub", &[&["--site", site_s][..], &zenoh_flags].concat());
    let mut cam =
        Proc::start(
            "edge-camera",
            &[
                &[
                    "--id",
                    "cam-2",
                    "--site",
                    site_s,
                    "--scenario",
                    "walk:4.5,1.2;12.5,1.2@1.2",
                    "--sim-epoch-ns",
                    &epoch,
                ][..],
                &zenoh_flags,
            ]
            .concat(),
        );
    tokio::time::sleep(Duration::from_secs(4)).await;
    assert!(hub.is_running(), "fusion-hub exited without a router");
    assert!(cam.is_running(), "edge-camera exited without a router");

    let router = start_plain_router(&[&ep]);
    let s = client(&ep).await;
    let until = std::time::Instant::now() + Duration::from_secs(60);
    let h = loop {
        let h: Health = get(&s, &keys::health("foodcourt", keys::HUB_PROCESS), None, Duration::from_secs(30)).await;
        if h.frames_in >= 20 || std::time::Instant::now() > until {
            break h;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    assert!(h.frames_in >= 20, "the hub got {} frames through the router", h.frames_in);
    assert!(h.rejected.is_empty(), "{:?}", h.rejected);
    assert!(cam.stop(), "edge-camera did not exit cleanly");
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
    assert!(router.stop(), "proxemap-router did not exit cleanly");
}

/// A router whose port another socket holds keeps trying to bind it (10 s, the deploy
/// configuration's `listen/timeout_ms`) and serves once it is free; one whose port stays
/// held past that exits with an error that names the endpoint.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_router_waits_for_its_port_and_says_so_when_it_never_frees() {
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let held = std::net::TcpListener::bind(("127.0.0.1", port)).expect("hold the port");
    let mut router = start_plain_router(&[&ep]);
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(router.is_running(), "the router gave up on a port held for 3 s");
    drop(held);
    // Two clients of it talk through it.
    let (a, b) = (client(&ep).await, client(&ep).await);
    let sub = a.declare_subscriber("proxemap/test/port").await.expect("subscriber");
    tokio::time::sleep(Duration::from_millis(500)).await;
    b.put("proxemap/test/port", "through").await.expect("put");
    let got = tokio::time::timeout(Duration::from_secs(10), sub.recv_async()).await;
    assert!(matches!(got, Ok(Ok(_))), "nothing came through the router once its port was free: {got:?}");
    drop((sub, a, b));
    assert!(router.stop(), "proxemap-router did not exit cleanly");

    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let _held = std::net::TcpListener::bind(("127.0.0.1", port)).expect("hold the port");
    let mut router = start_plain_router(&[&ep]);
    let until = std::time::Instant::now() + Duration::from_secs(40);
    while router.is_running() && std::time::Instant::now() < until {
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    assert!(!router.is_running(), "the router ran on without its port");
    let log = std::fs::read_to_string(&router.log).unwrap_or_default();
    assert!(log.contains(&format!("127.0.0.1:{port}")), "the router's error does not name its endpoint:\n{log}");
}
