//! Nothing is lost through faults (issue 8, part 3). Real processes and a real router:
//! the deterministic simulated camera (cam-1, fixed seed, a fixed number of frames; once
//! the real-video camera on the real clip instead), the hub on the source clock, and
//! faults made by the test. Each test records every frame
//! the camera sent and checks that the hub accepted exactly that many (each once: the hub
//! refuses a sequence number it has, and its count equals the frames sent) and that its
//! heat equals the same frames replayed in order into a hub that saw no fault.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::{keys, Health, SourceKind};
use tests::deploy::start_plain_router;
use tests::netns::Netns;
use tests::noloss::{
    assert_same_heat, camera_args, counter, hub_health, hub_heatmaps, record, reference, rejected, start_hub,
    wait_accepted, wait_recorded, Record, SITE,
};
use tests::video::{calibrate_vtest, video_camera_args};
use tests::{bin, client, free_port, get, Proc};

/// The real router with the deploy configuration for a plain-TCP site.
fn router(endpoints: &[String]) -> Proc {
    let listen: Vec<&str> = endpoints.iter().map(String::as_str).collect();
    start_plain_router(&listen)
}

fn camera(router_ep: &str, frames: u64, epoch: &str) -> Proc {
    let args = camera_args(router_ep, &frames.to_string(), epoch);
    let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    Proc::start("edge-camera", &a)
}

/// Waits until the hub has accepted `n` frames and `rec` has recorded them, then checks
/// that none came twice, none is missing, at least `min_recovered` came from a replay
/// buffer, and the heat is what the recorded frames make without a fault.
async fn every_frame_once(s: &zenoh::Session, rec: &Arc<Mutex<Record>>, n: u64, within: Duration, min_recovered: u64) {
    let stats = wait_accepted(s, n, within).await;
    wait_recorded(rec, n, Duration::from_secs(30)).await;
    // Let anything that would come twice arrive, then count again.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let again = wait_accepted(s, n, Duration::from_secs(5)).await;
    assert_eq!((stats.frames, again.frames), (n, n), "frames accepted by the hub");
    let h = hub_health(s).await;
    assert_eq!(counter(&h, "frames_missed"), 0, "{h:?}");
    let recovered = counter(&h, "frames_recovered");
    println!("frames sent {n}, accepted {}, recovered {recovered}", counter(&h, "frames_accepted"));
    assert!((min_recovered..=n).contains(&recovered), "{h:?}");
    let frames = std::mem::take(&mut rec.lock().expect("record").frames);
    assert_same_heat(&hub_heatmaps(s).await, &reference(&frames));
}

/// The router is SIGKILLed mid-stream and restarted 5 s later on the same endpoint.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn router_killed_and_restarted_loses_no_frame() {
    const N: u64 = 200; // 20 s at 10 fps
    let epoch = node::now_ns().to_string();
    router_killed_and_restarted(N, |ep| camera(ep, N, &epoch)).await;
}

/// The same with the real-video camera on the real clip, playing cam-1 (so the hub knows
/// it and tells recovered frames): it publishes through the same replay buffer as the
/// simulated camera.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn router_killed_under_a_video_camera_loses_no_frame() {
    const N: u64 = 150; // 15 s of the clip at its own 10 fps, less the frames pose skips
    let dir = std::env::temp_dir().join(format!("proxemap-faults-video-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let cal = calibrate_vtest(&dir);
    let frames = N.to_string();
    // Pose on every other frame, no mask classifier: the frames between carry the tracks.
    let extra = ["--max-frames", frames.as_str(), "--pose", "full=256", "--pose-every", "2", "--mask-every", "0"];
    router_killed_and_restarted(N, |ep| {
        let args = video_camera_args(&tests::foodcourt(), "cam-1", &cal, ep, &extra);
        Proc::start("edge-camera", &args.iter().map(String::as_str).collect::<Vec<_>>())
    })
    .await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// Camera cam-1 (publishing `n` frames, started by `start_camera` on the router's
/// endpoint) runs while the router is SIGKILLed once a fifth of its frames are in and
/// restarted 5 s later on the same endpoint; every frame must come once, and at least 20
/// (2 s of them) from its replay buffer.
async fn router_killed_and_restarted(n: u64, start_camera: impl FnOnce(&str) -> Proc) {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let r = router(std::slice::from_ref(&ep));
    let mut hub = start_hub(&ep, &[]);
    let s = client(&ep).await;
    hub_health(&s).await;
    let (_rec_sub, rec) = record(&s, &keys::detections(SITE, SourceKind::Camera, "cam-1")).await;
    let mut cam = start_camera(&ep);
    wait_accepted(&s, n / 5, Duration::from_secs(90)).await;
    r.kill9();
    tokio::time::sleep(Duration::from_secs(5)).await;
    assert!(cam.is_running() && hub.is_running(), "a client exited without its router");
    // Every client (hub, camera, this test's recorder) reconnects by itself.
    let _r2 = router(std::slice::from_ref(&ep));
    // The frames sent while the router was away came from the camera's replay buffer.
    every_frame_once(&s, &rec, n, Duration::from_secs(90), 20).await;
    // The camera counts what it published, each with its latency, and stopped at its budget.
    let h: Health = get(&s, &keys::health(SITE, &keys::camera_process("cam-1")), None, Duration::from_secs(20)).await;
    assert_eq!((h.frames_out, counter(&h, "latency_ms_count")), (n, n), "camera health {h:?}");
    assert!(cam.stop() && hub.stop(), "processes did not exit cleanly");
}

/// The hub is SIGKILLed mid-stream and restarted on its snapshot; then it is restarted
/// on a corrupted snapshot, which it must refuse (counted) and rebuild from the camera's
/// replay buffer alone. Both times it ends with the fault-free heat.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hub_sigkilled_restores_snapshot_plus_replay() {
    const N: u64 = 150;
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = router(std::slice::from_ref(&ep));
    let snap = std::env::temp_dir().join(format!("proxemap-noloss-{}.snap", std::process::id()));
    let _ = std::fs::remove_file(&snap);
    let snap_s = snap.to_str().expect("utf-8").to_string();
    let hub_args = ["--snapshot", snap_s.as_str(), "--snapshot-every-ms", "500"];
    let hub = start_hub(&ep, &hub_args);
    let s = client(&ep).await;
    hub_health(&s).await;
    let (_rec_sub, rec) = record(&s, &keys::detections(SITE, SourceKind::Camera, "cam-1")).await;
    let epoch = node::now_ns().to_string();
    let cam = camera(&ep, N, &epoch);
    wait_accepted(&s, 50, Duration::from_secs(60)).await;
    tokio::time::sleep(Duration::from_millis(700)).await;
    hub.kill9();
    assert!(snap.exists(), "no snapshot was written before the kill");
    tokio::time::sleep(Duration::from_secs(2)).await;
    let hub = start_hub(&ep, &hub_args);
    let stats = wait_accepted(&s, N, Duration::from_secs(90)).await;
    wait_recorded(&rec, N, Duration::from_secs(30)).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let h = hub_health(&s).await;
    assert_eq!(stats.frames, N);
    assert_eq!(counter(&h, "snapshot_restored"), 1, "the restart did not use the snapshot: {h:?}");
    // After restoring, the replay buffer resent frames the snapshot already held: each
    // was refused, not counted twice.
    assert!(rejected(&h, "stale_seq") > 0, "no replayed frame overlapped the snapshot: {h:?}");
    assert!(h.frames_in < 2 * N, "the restarted hub saw {} frames for {N}", h.frames_in);
    let frames = std::mem::take(&mut rec.lock().expect("record").frames);
    let want = reference(&frames);
    assert_same_heat(&hub_heatmaps(&s).await, &want);

    // A corrupt snapshot: a clear error, counted, set aside; the hub starts clean and the
    // replay buffer (1200 frames) still holds all of this camera's frames.
    assert!(hub.stop(), "hub did not exit cleanly");
    let mut bytes = std::fs::read(&snap).expect("snapshot");
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&snap, &bytes).expect("corrupt it");
    let hub = start_hub(&ep, &hub_args);
    wait_accepted(&s, N, Duration::from_secs(60)).await;
    let h = hub_health(&s).await;
    assert_eq!(rejected(&h, "snapshot_corrupt"), 1, "{h:?}");
    assert_eq!(counter(&h, "snapshot_restored"), 0);
    assert!(snap.with_extension("bad").exists(), "the corrupt snapshot was not set aside");
    assert_same_heat(&hub_heatmaps(&s).await, &want);
    assert!(cam.stop() && hub.stop(), "processes did not exit cleanly");
    let _ = std::fs::remove_file(&snap);
    let _ = std::fs::remove_file(snap.with_extension("bad"));
}

/// cam-1 is SIGKILLed and started again: its new frames are all taken (its sequence
/// numbers carry on above the old ones), none refused as already seen.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_restarted_is_heard_again() {
    const N: u64 = 60;
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = router(std::slice::from_ref(&ep));
    let hub = start_hub(&ep, &[]);
    let s = client(&ep).await;
    hub_health(&s).await;
    let epoch = node::now_ns().to_string();
    let cam = camera(&ep, N, &epoch);
    wait_accepted(&s, 30, Duration::from_secs(60)).await;
    cam.kill9();
    tokio::time::sleep(Duration::from_secs(1)).await;
    let before = wait_accepted(&s, 0, Duration::from_secs(5)).await.frames;
    let cam = camera(&ep, N, &epoch);
    let after = wait_accepted(&s, before + N, Duration::from_secs(60)).await.frames;
    tokio::time::sleep(Duration::from_secs(1)).await;
    let h = hub_health(&s).await;
    println!("first run: {before} frames accepted; restarted: {} more", after - before);
    assert_eq!(after, before + N, "{h:?}");
    assert_eq!(rejected(&h, "stale_seq"), 0, "the restarted camera's frames were refused: {h:?}");
    assert!(cam.stop() && hub.stop(), "processes did not exit cleanly");
}

/// cam-1 runs in its own network namespace; its link is down for 30 s mid-stream.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_cut_off_30s_then_healed_loses_no_frame() {
    const N: u64 = 450; // 45 s at 10 fps: 8 s before the cut, 30 s cut, 7 s after
    let tag = std::process::id() % 100_000;
    let k = (tag % 200) as u8 + 20;
    let ns = Netns::new("noloss", tag, [251, k]);
    let port = free_port();
    let local = format!("tcp/127.0.0.1:{port}");
    let over_veth = format!("tcp/{}:{port}", ns.host_addr());
    let _r = router(&[local.clone(), over_veth.clone()]);
    let hub = start_hub(&local, &[]);
    let s = client(&local).await;
    hub_health(&s).await;
    let (_rec_sub, rec) = record(&s, &keys::detections(SITE, SourceKind::Camera, "cam-1")).await;
    let epoch = node::now_ns().to_string();
    let cam_bin = bin("edge-camera");
    let args = ns.exec_args(&cam_bin.to_string_lossy(), &camera_args(&over_veth, &N.to_string(), &epoch));
    let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    let mut cam = Proc::start_cmd("edge-camera-netns", "ip", &a);
    wait_accepted(&s, 60, Duration::from_secs(60)).await;
    ns.link(false);
    let before = wait_accepted(&s, 0, Duration::from_secs(5)).await.frames;
    tokio::time::sleep(Duration::from_secs(30)).await;
    let during = wait_accepted(&s, 0, Duration::from_secs(5)).await.frames;
    assert!(cam.is_running(), "the camera exited while cut off");
    // The cut really cut: (almost) nothing arrived while the link was down.
    assert!(during <= before + 20, "frames kept arriving through a downed link: {before} -> {during}");
    ns.link(true);
    // The 300 frames of the cut came from the camera's replay buffer after healing.
    every_frame_once(&s, &rec, N, Duration::from_secs(120), 250).await;
    assert!(cam.stop(), "camera did not exit cleanly");
    assert!(hub.stop(), "hub did not exit cleanly");
}
