//! Bounded shutdown, across a real process: a hub that cannot write its outputs (its
//! `--out` holds a FIFO nobody reads, as a hung network mount would hold it) still exits
//! within its `--shutdown-s`, non-zero, naming the phase that held it, and the phases
//! after that one still ran (its recording is finished). `Proc::try_stop` says so.

use std::time::Duration;

use proto::keys;
use tests::{client, free_port, get, Proc};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_hub_stuck_writing_its_outputs_exits_non_zero_naming_the_phase() {
    let dir = std::env::temp_dir().join(format!("proxemap-shutdown-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = dir.join("out");
    std::fs::create_dir_all(&out).expect("scratch dir");
    let fifo = out.join("heatmap_all.png");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status().expect("mkfifo runs");
    assert!(made.success(), "mkfifo {}", fifo.display());
    let file = dir.join("stuck.mcap");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let site = tests::foodcourt();
    let path = |p: &std::path::Path| p.to_str().expect("utf-8 path").to_string();
    let (site_s, out_s, file_s) = (path(&site), path(&out), path(&file));
    let args = ["--site", &site_s, "--listen", &ep, "--record", &file_s, "--out", &out_s, "--shutdown-s", "8"];
    let mut hub = Proc::start("fusion-hub", &args);
    let s = client(&ep).await;
    let _: proto::Health = get(&s, &keys::health("foodcourt", keys::HUB_PROCESS), None, Duration::from_secs(20)).await;

    let why = hub.try_stop().expect_err("a hub whose outputs never got written did not exit cleanly");
    assert!(why.contains("exited with exit status: 1"), "{why}");
    assert!(why.contains("phases that overran: [\"outputs\"]"), "{why}");
    assert!(why.contains("shutdown finished: yes"), "{why}");
    let log = std::fs::read_to_string(&hub.log).expect("hub log");
    assert!(log.contains("Recording finished"), "the phase after the stuck one did not run:\n{why}");
    let _ = std::fs::remove_dir_all(&dir);
}
