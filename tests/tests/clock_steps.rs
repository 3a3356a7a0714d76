//! Clocks that step, against a real hub behind a real router (issue 17, item 1): a
//! camera whose clock steps 60 s either way is heard again within seconds, on the wall
//! clock and on the source clock, and its neighbour is never refused; on the source clock
//! one frame stamped a day ahead moves nothing; and the hub's own wall clock stepping 60 s
//! (libfaketime moves it under the running process, as NTP would) refuses no frame at all.

use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use proto::{keys, DetectionFrame, Format, MaskState, Person, Source, SourceKind};
use tests::deploy::start_plain_router;
use tests::noloss::{counter, hub_health, rejected, SITE};
use tests::{client, free_port, Proc};
use zenoh::qos::CongestionControl;

const S: i64 = 1_000_000_000;

/// A camera of the site sending at 10 Hz; its clock reads the wall clock plus `skew_ns`
/// (changed under it to step its clock).
fn camera(s: &zenoh::Session, id: &'static str, x: f32, skew_ns: Arc<AtomicI64>) -> tokio::task::JoinHandle<()> {
    let s = s.clone();
    tokio::spawn(async move {
        let p = s
            .declare_publisher(keys::detections(SITE, SourceKind::Camera, id))
            .congestion_control(CongestionControl::Block)
            .await
            .expect("publisher");
        let mut tick = tokio::time::interval(Duration::from_millis(100));
        for seq in 1.. {
            tick.tick().await;
            let stamp = (node::now_ns() as i64 + skew_ns.load(Ordering::Relaxed)).max(0) as u64;
            let f = DetectionFrame {
                version: proto::VERSION,
                source: Source { kind: SourceKind::Camera, id: id.into() },
                seq,
                stamp_ns: stamp,
                robot_pose: None,
                people: vec![Person::standing(1, [x, 5.0], MaskState::Masked, 0.9)],
            };
            if p.put(proto::encode(&f, Format::Postcard)).await.is_err() {
                return;
            }
        }
    })
}

fn accepted(h: &proto::Health, id: &str) -> u64 {
    counter(h, &format!("frames_accepted.camera/{id}"))
}

/// Waits until cam-1's clock has been learned again (a resync counted) and a frame of
/// its new clock accepted; gives how long that took.
async fn heard_again(s: &zenoh::Session, before: &proto::Health, within: Duration) -> Option<Duration> {
    let t0 = Instant::now();
    let resyncs = |h: &proto::Health| counter(h, "clock_resyncs") + counter(h, "seq_resets");
    while t0.elapsed() < within {
        let h = hub_health(s).await;
        if resyncs(&h) > resyncs(before) && accepted(&h, "cam-1") > accepted(before, "cam-1") {
            return Some(t0.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    None
}

fn hub(ep: &str, clock: &str) -> Proc {
    let site = tests::foodcourt();
    let args = ["--site", site.to_str().expect("utf-8"), "--mode", "client", "--connect", ep, "--listen"];
    let mut args: Vec<&str> = args.to_vec();
    args.extend(["tcp/127.0.0.1:0", "--clock", clock]);
    Proc::start("fusion-hub", &args)
}

/// Steps cam-1's clock by `step_s` while cam-2 runs on; gives how long cam-1 went
/// unheard after the step, and checks every frame of cam-2 was kept meanwhile.
async fn step_and_time(s: &zenoh::Session, skew: &AtomicI64, step_s: i64, within: Duration) -> Duration {
    tokio::time::sleep(Duration::from_secs(2)).await;
    let before = hub_health(s).await;
    skew.fetch_add(step_s * S, Ordering::Relaxed);
    let took = heard_again(s, &before, within).await;
    let after = hub_health(s).await;
    let took =
        took.unwrap_or_else(|| panic!("cam-1 not heard again within {within:?} of a {step_s} s step: {after:?}"));
    let delta = |h: &proto::Health, name: &str| counter(h, name) - counter(&before, name);
    let (cam2_in, cam2_kept) = (delta(&after, "frames_in.camera/cam-2"), delta(&after, "frames_accepted.camera/cam-2"));
    assert!(
        cam2_in >= 5 && cam2_kept == cam2_in,
        "cam-2 refused while cam-1's clock stepped: {cam2_kept} of {cam2_in}; {after:?}"
    );
    took
}

async fn clock_steps_are_got_over(clock: &str, within: Duration) {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    let mut h = hub(&ep, clock);
    let s = client(&ep).await;
    hub_health(&s).await;
    let skew = Arc::new(AtomicI64::new(0));
    let cams = [camera(&s, "cam-1", 3.0, skew.clone()), camera(&s, "cam-2", 9.0, Arc::new(AtomicI64::new(0)))];
    for step in [60, -60] {
        let took = step_and_time(&s, &skew, step, within).await;
        println!("{clock} clock: cam-1 heard again {took:?} after a {step} s step");
    }
    let end = hub_health(&s).await;
    assert!(counter(&end, "clock_resyncs") >= 2, "{end:?}");
    assert!(h.is_running());
    cams.iter().for_each(|c| c.abort());
    assert!(h.stop(), "fusion-hub did not exit cleanly");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_source_clock_step_on_the_wall_clock_is_heard_again_within_6_s() {
    clock_steps_are_got_over("wall", Duration::from_secs(6)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_source_clock_step_on_the_source_clock_is_heard_again_within_3_s() {
    clock_steps_are_got_over("source", Duration::from_secs(3)).await;
}

/// On the source clock, one frame stamped a day ahead used to move the hub's clock there,
/// and every honest source was `late_stamp` from then on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_frame_a_day_ahead_does_not_silence_the_others_on_the_source_clock() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    let mut h = hub(&ep, "source");
    let s = client(&ep).await;
    hub_health(&s).await;
    let cam = camera(&s, "cam-2", 9.0, Arc::new(AtomicI64::new(0)));
    tokio::time::sleep(Duration::from_secs(2)).await;
    let wild = DetectionFrame {
        version: proto::VERSION,
        source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
        seq: 1,
        stamp_ns: node::now_ns() + 86_400 * S as u64,
        robot_pose: None,
        people: vec![Person::standing(1, [3.0, 5.0], MaskState::Masked, 0.9)],
    };
    s.put(keys::detections(SITE, SourceKind::Camera, "cam-1"), proto::encode(&wild, Format::Postcard))
        .await
        .expect("put");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = hub_health(&s).await;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let after = hub_health(&s).await;
    assert_eq!(rejected(&after, "future_stamp"), 1, "{after:?}");
    assert!(accepted(&after, "cam-2") - accepted(&before, "cam-2") >= 15, "cam-2 silenced: {after:?}");
    assert_eq!(rejected(&after, "late_stamp"), 0, "{after:?}");
    cam.abort();
    assert!(h.is_running());
    assert!(h.stop(), "fusion-hub did not exit cleanly");
}

/// libfaketime, when the machine has it (deploy/test installs Debian's libfaketime).
fn libfaketime() -> Option<std::path::PathBuf> {
    ["/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1", "/usr/lib/aarch64-linux-gnu/faketime/libfaketime.so.1"]
        .iter()
        .map(std::path::PathBuf::from)
        .find(|p| p.is_file())
}

/// The hub's wall clock steps 60 s ahead and then back under the running hub (NTP would
/// do it): it reads arrivals from the monotonic clock, so no honest frame is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_hub_clock_stepping_refuses_no_frame() {
    let lib = libfaketime().expect("libfaketime (Debian package libfaketime; deploy/test installs it)");
    let dir = tempfile_dir();
    let stamp_file = dir.join("faketime");
    std::fs::write(&stamp_file, "+0\n").expect("faketime file");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    let site = tests::foodcourt();
    let env = [
        ("LD_PRELOAD", lib.to_str().expect("utf-8")),
        ("FAKETIME_TIMESTAMP_FILE", stamp_file.to_str().expect("utf-8")),
        ("FAKETIME_NO_CACHE", "1"),
        ("FAKETIME_DONT_FAKE_MONOTONIC", "1"),
    ];
    let args = ["--site", site.to_str().expect("utf-8"), "--mode", "client", "--connect", &ep];
    let mut args: Vec<&str> = args.to_vec();
    args.extend(["--listen", "tcp/127.0.0.1:0", "--clock", "wall"]);
    let mut h = Proc::start_with_env("fusion-hub", &args, &env);
    let s = client(&ep).await;
    hub_health(&s).await;
    let cams =
        [camera(&s, "cam-1", 3.0, Arc::new(AtomicI64::new(0))), camera(&s, "cam-2", 9.0, Arc::new(AtomicI64::new(0)))];
    tokio::time::sleep(Duration::from_secs(2)).await;
    for step in ["+60", "-60", "+0"] {
        std::fs::write(&stamp_file, format!("{step}\n")).expect("step the hub's clock");
        tokio::time::sleep(Duration::from_secs(3)).await;
    }
    let end = hub_health(&s).await;
    for id in ["cam-1", "cam-2"] {
        assert!(accepted(&end, id) >= 80, "{id}: {} frames kept; {end:?}", accepted(&end, id));
    }
    for reason in ["future_stamp", "late_stamp", "stamp_regress"] {
        assert_eq!(rejected(&end, reason), 0, "{reason}: {end:?}");
    }
    cams.iter().for_each(|c| c.abort());
    assert!(h.is_running());
    assert!(h.stop(), "fusion-hub did not exit cleanly");
}

fn tempfile_dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("proxemap-clock-steps-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}
