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
