//! A real robot's ROS 2 sensors in (issue 15, tests a, b and d), played by an independent
//! implementation: `tests/py/ros2_robot.py` writes every message with PyPI `rosbags` (CDR,
//! ROS 2 Jazzy definitions, type hashes) and puts it on Zenoh with `eclipse-zenoh`, as a
//! robot on rmw_zenoh or behind zenoh-bridge-ros2dds does. A real colour frame from
//! vtest.avi, a registered depth image, `CameraInfo`, `/tf` (map -> odom -> base_footprint)
//! and a transient-local `/tf_static` (base_footprint -> head link -> optical frame) that
//! the robot only gets from the publisher's cache, as it starts after it was sent:
//!
//! - (a) over rmw_zenoh keys (bgr8 colour, 16UC1 depth) and over bridge keys (PNG
//!   `CompressedImage` colour, 32FC1 depth), `robot-agent --source ros2` publishes the
//!   people the reference places from the same pixels and the chain composed here, within
//!   0.05 m, and the robot's pose where the chain puts the base; the hub takes them;
//! - (b) the same messages in a ROS 2 MCAP written by rosbags' writer, played with
//!   `--source mcap`, give the same people;
//! - (d) malformed CDR, an unknown encoding, a depth shorter than its header and a pair in
//!   a frame no transform reaches are counted by reason and change nothing else.
//!
//! Live, the Python robot sends a pair only once the robot has put out every good pair
//! before it (it subscribes to the robot's detections): the robot's live slot keeps only
//! the newest pair, and on a loaded machine a pose model slower than the pacing had a pair
//! replaced unprocessed (`stale_pairs`), which this test wants at 0.
//!
//! Needs `deploy/setup-models` (the pose model and the vtest frame) and `deploy/setup-python`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::{Isometry2, Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use proto::{keys, DetectionFrame, Health, Limits, SourceKind};
use robot_agent::depth::{DepthData, DepthImage, Window};
use robot_agent::rgbd::{Frame, Intrinsics};
use tests::deploy::start_plain_router;
use tests::noloss::{counter, rejected, start_hub, wait_accepted, SITE};
use tests::{bin, client, free_port, get, root, Proc};

const W: u32 = 512;
const H: u32 = 384;
const K: [f64; 4] = [420.0, 420.0, 256.0, 192.0];
const FRAMES: u64 = 5;
const ROBOT: &str = "hsr-1";
/// Where the chain puts the robot: (10, 5), facing +y.
const MAP_BASE: [f64; 3] = [10.0, 5.0, std::f64::consts::FRAC_PI_2];
const MAP_ODOM: [f64; 3] = [2.0, 1.0, 0.3];
const HEAD: [f64; 3] = [0.05, 0.0, 1.2];
/// base-link axes to an optical frame (z ahead, x right, y down), as (x, y, z, w).
const OPTICAL_Q: [f64; 4] = [-0.5, 0.5, -0.5, 0.5];

fn depth_mm(v: u32) -> u16 {
    (2000 + (H - v) * 12) as u16
}

fn rgb_path() -> PathBuf {
    let (model, _) = perception::pose::default_paths();
    model.parent().expect("cache").join("reference/vtest-f660-384x512.rgb")
}

fn planar(p: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(p[0], p[1], 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, p[2]))
}

/// The camera's pose in the map, composed here from the chain's numbers.
fn map_from_camera() -> Isometry3<f64> {
    let q = nalgebra::Quaternion::new(OPTICAL_Q[3], OPTICAL_Q[0], OPTICAL_Q[1], OPTICAL_Q[2]);
    let optical = Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_quaternion(q));
    planar(MAP_BASE) * Isometry3::translation(HEAD[0], HEAD[1], HEAD[2]) * optical
}

fn odom_base() -> [f64; 3] {
    let mo = Isometry2::new(Vector2::new(MAP_ODOM[0], MAP_ODOM[1]), MAP_ODOM[2]);
    let mb = Isometry2::new(Vector2::new(MAP_BASE[0], MAP_BASE[1]), MAP_BASE[2]);
    let ob = mo.inverse() * mb;
    [ob.translation.x, ob.translation.y, ob.rotation.angle()]
}

/// Each frame's stamp offset from the first (ms) and its people, sorted by x.
type People = Vec<(u64, Vec<[f64; 2]>)>;

fn sorted(people: &[proto::Person]) -> Vec<[f64; 2]> {
    let mut p: Vec<[f64; 2]> = people.iter().map(|p| [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])]).collect();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]));
    p
}

/// Frames in stamp order, stamps as offsets from the first.
fn people_of(frames: &BTreeMap<u64, DetectionFrame>) -> People {
    let t0 = frames.keys().next().copied().unwrap_or(0);
    frames.values().map(|f| ((f.stamp_ns - t0 + 500_000) / 1_000_000, sorted(&f.people))).collect()
}

/// The reference: the same pixels through the pose model and the same depth, placed by the
/// camera pose composed above (one static hop, no ROS decoding).
fn reference(stamps: &[u64]) -> People {
    let rgb = std::fs::read(rgb_path()).unwrap_or_else(|e| panic!("{e} (run deploy/setup-models)"));
    let mut pose = robot_agent::ros_source::Pose::open().expect("pose model");
    let colour = robot_agent::image::Colour { width: W, height: H, rgb };
    let keypoints = pose.keypoints(&colour).expect("keypoints");
    let mut p = robot_agent::bag::perceiver(Window::Median, robot_agent::bag::Keypoints::Pose);
    p.tf.insert("map", "cam", None, map_from_camera());
    let depth: Vec<u16> = (0..H).flat_map(|v| (0..W).map(move |_| depth_mm(v))).collect();
    let intrinsics = Intrinsics { width: W, height: H, fx: K[0], fy: K[1], cx: K[2], cy: K[3] };
    let mut out = People::new();
    for &ns in stamps {
        p.push(Frame {
            stamp_s: ns as f64 / 1e9,
            frame_id: "cam".into(),
            intrinsics,
            depth: DepthImage { width: W, height: H, data: DepthData::Mm16(depth.clone()) },
            keypoints: keypoints.clone(),
        });
        for o in p.poll() {
            out.push(((ns - stamps[0] + 500_000) / 1_000_000, sorted(&o.people)));
        }
    }
    out
}

fn assert_same_people(what: &str, got: &People, want: &People) {
    let stamps = |p: &People| p.iter().map(|(t, _)| *t).collect::<Vec<_>>();
    assert_eq!(stamps(got), stamps(want), "{what}: frames by stamp offset");
    for ((_, g), (t, w)) in got.iter().zip(want) {
        assert_eq!(g.len(), w.len(), "{what} at {t} ms: {g:?} vs {w:?}");
        for (a, b) in g.iter().zip(w) {
            let d = (a[0] - b[0]).hypot(a[1] - b[1]);
            assert!(d <= 0.05, "{what} at {t} ms: {a:?} is {d:.3} m from {b:?}");
        }
    }
}

/// The spec the Python robot plays.
fn spec(dir: &Path, name: &str, color_topic: &str, depth_encoding: &str, stamps: &[u64], bad: bool) -> PathBuf {
    let v = serde_json::json!({
        "width": W, "height": H, "k": K, "rgb": rgb_path(),
        "color_topic": color_topic,
        "depth_topic": robot_agent::ros_source::HSR_DEPTH,
        "info_topic": robot_agent::ros_source::HSR_CAMERA_INFO,
        "depth_encoding": depth_encoding,
        "stamps_ns": stamps,
        "chain": {"map_odom": MAP_ODOM, "odom_base": odom_base(), "head_xyz": HEAD, "optical_q": OPTICAL_Q},
        "pace": 1.0, "tail_s": 1.0, "bad": bad,
        "go_file": dir.join(format!("{name}.go")),
        "ack_key": keys::detections(SITE, SourceKind::Robot, ROBOT),
    });
    let p = dir.join(format!("{name}.json"));
    std::fs::write(&p, v.to_string()).expect("spec");
    p
}

fn python(args: &[&str]) -> Command {
    let mut c = Command::new("python3");
    c.arg(root().join("tests/py/ros2_robot.py")).args(args).current_dir(root());
    c
}

fn finish(child: Child, what: &str) -> serde_json::Value {
    let out = child.wait_with_output().expect("python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{what} failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{what}: {e}: {stdout}"))
}

async fn robot_health(s: &zenoh::Session) -> Health {
    get(s, &keys::health(SITE, &keys::robot_process(ROBOT)), None, Duration::from_secs(30)).await
}

/// Detection frames of the robot until `n` arrived or `within` passed.
async fn collect(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    n: usize,
    within: Duration,
) -> BTreeMap<u64, DetectionFrame> {
    let until = Instant::now() + within;
    let mut frames = BTreeMap::new();
    while frames.len() < n && Instant::now() < until {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await {
            let f: DetectionFrame = node::decode_bytes(s.payload(), s.encoding(), &Limits::default()).expect("frame");
            frames.insert(f.stamp_ns, f);
        }
    }
    frames
}

fn robot_args<'a>(ep: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec!["--id", ROBOT, "--site", "deploy/sites/foodcourt", "--connect", ep];
    a.extend_from_slice(extra);
    a
}

/// One live run: the Python robot sends /tf_static first; robot-agent starts after it and
/// is told to go once subscribed; returns its people and health.
async fn live_run(
    s: &zenoh::Session,
    dir: &Path,
    ep: &str,
    keys_kind: &str,
    color_topic: &str,
    depth_encoding: &str,
    stamps: &[u64],
) -> (BTreeMap<u64, DetectionFrame>, Health) {
    let spec = spec(dir, keys_kind, color_topic, depth_encoding, stamps, true);
    let go = dir.join(format!("{keys_kind}.go"));
    let player = python(&["live", ep, keys_kind, spec.to_str().expect("utf-8")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs (deploy/setup-python installs eclipse-zenoh and rosbags)");
    // /tf_static is out before the robot exists: it must come from the publisher's cache.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let sub = s.declare_subscriber(keys::detections(SITE, SourceKind::Robot, ROBOT)).await.expect("subscriber");
    let mut extra = vec!["--source", "ros2", "--ros-keys", keys_kind, "--color-topic", color_topic];
    if keys_kind == "rmw_zenoh" {
        extra.extend(["--ros-domain-id", "0"]);
    }
    let robot = Proc::start("robot-agent", &robot_args(ep, &extra));
    let until = Instant::now() + Duration::from_secs(60);
    // Colour raw and compressed over rmw_zenoh (its keys carry the type), depth, camera
    // info, /tf, /tf_static.
    let subscriptions = if keys_kind == "rmw_zenoh" { 6 } else { 5 };
    while counter(&robot_health(s).await, "ros2_subscriptions") < subscriptions {
        assert!(Instant::now() < until, "robot-agent never subscribed");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    std::fs::write(&go, b"go").expect("go");
    let frames = collect(&sub, stamps.len(), Duration::from_secs(60)).await;
    let sent = finish(player, "the Python robot");
    println!("{keys_kind}: {sent}");
    // The last frames' health, once the robot has seen everything.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let h = robot_health(s).await;
    assert!(robot.stop(), "robot-agent did not exit cleanly");
    (frames, h)
}

fn check_bad_counted(what: &str, h: &Health) {
    println!("{what} health: rejected {:?}, counters {:?}", h.rejected, h.counters);
    for reason in ["ros2_cdr_malformed", "ros2_image_encoding", "ros2_image_size"] {
        assert_eq!(rejected(h, reason), 1, "{what}: {reason} in {h:?}");
    }
    assert_eq!(counter(h, "missing_transforms"), 1, "{what}: the pair in frame `nowhere`: {h:?}");
    assert_eq!(counter(h, "stale_transforms"), 0, "{what}: {h:?}");
    assert_eq!(counter(h, "stale_pairs"), 0, "{what}: frames are paced slower than the model: {h:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ros2_robot_live_and_recorded_gives_the_people_its_depth_and_transforms_put_there() {
    assert!(bin("robot-agent").exists(), "build robot-agent first");
    let dir = std::env::temp_dir().join(format!("proxemap-ros2-robot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    // The camera looks ahead of the robot (+y), level: a check of the chain's numbers.
    let ahead = map_from_camera() * Vector3::z();
    assert!((ahead - Vector3::y()).norm() < 1e-9, "{ahead}");

    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    let hub = start_hub(&ep, &[]);
    let s = client(&ep).await;

    // Stamps a second apart, as offsets: the Python robot adds its wall clock.
    let stamps: Vec<u64> = (0..FRAMES).map(|k| k * 1_000_000_000).collect();
    let want = reference(&stamps);
    assert_eq!(want.len(), FRAMES as usize);
    let n_people = want.iter().map(|(_, v)| v.len()).max().unwrap_or(0);
    assert!(n_people >= 4, "the pose model finds the vtest frame's people: {want:?}");
    for p in want.iter().flat_map(|(_, v)| v) {
        assert!(p[1] > 5.0 + 1.8 && p[1] < 5.0 + 7.0 && (p[0] - 10.0).abs() < p[1] - 5.0, "in view ahead: {p:?}");
    }

    // (a) and (d), rmw_zenoh keys: bgr8 colour, 16UC1 depth.
    let (frames, h) = live_run(&s, &dir, &ep, "rmw_zenoh", robot_agent::ros_source::HSR_COLOR, "16UC1", &stamps).await;
    assert_same_people("rmw_zenoh", &people_of(&frames), &want);
    check_bad_counted("rmw_zenoh", &h);
    for f in frames.values() {
        let p = f.robot_pose.expect("the robot's pose from map -> base_footprint");
        let d = (f64::from(p.pos_map_m[0]) - MAP_BASE[0]).hypot(f64::from(p.pos_map_m[1]) - MAP_BASE[1]);
        assert!(d < 1e-3 && (f64::from(p.yaw_rad) - MAP_BASE[2]).abs() < 1e-3, "{p:?}");
    }
    // The hub took them as the site's robot.
    let st = wait_accepted(&s, FRAMES, Duration::from_secs(30)).await;
    assert!(st.frames >= FRAMES, "{st:?}");

    // (a) and (d), bridge keys: PNG CompressedImage colour on `.../compressed`, 32FC1 depth.
    let compressed = format!("{}/compressed", robot_agent::ros_source::HSR_COLOR);
    let (frames2, h2) = live_run(&s, &dir, &ep, "bridge", &compressed, "32FC1", &stamps).await;
    assert_same_people("bridge", &people_of(&frames2), &want);
    check_bad_counted("bridge", &h2);

    // (b) The same messages as a ROS 2 MCAP written by rosbags, played back.
    let bag = dir.join("bag");
    let spec_b = spec(&dir, "mcap", robot_agent::ros_source::HSR_COLOR, "16UC1", &stamps, false);
    let wrote = python(&["mcap", bag.to_str().expect("utf-8"), spec_b.to_str().expect("utf-8")])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3");
    println!("mcap: {}", finish(wrote, "the rosbags writer"));
    let file = std::fs::read_dir(&bag)
        .expect("bag dir")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("an .mcap in the bag");
    let sub = s.declare_subscriber(keys::detections(SITE, SourceKind::Robot, ROBOT)).await.expect("subscriber");
    let robot = Proc::start(
        "robot-agent",
        &robot_args(&ep, &["--source", "mcap", "--mcap", file.to_str().expect("utf-8"), "--speed", "0"]),
    );
    let played = collect(&sub, FRAMES as usize, Duration::from_secs(60)).await;
    let h3 = robot_health(&s).await;
    assert!(robot.stop(), "robot-agent did not exit cleanly");
    // Played stamps are moved to now, keeping their spacing.
    assert_same_people("ROS 2 MCAP", &people_of(&played), &want);
    assert_eq!(counter(&h3, "bag_bad_messages"), 0, "{h3:?}");
    assert!(hub.stop(), "hub did not exit cleanly");
    let _ = std::fs::remove_dir_all(&dir);
}
