//! MCAP recording and deterministic replay, across real processes, read by the official
//! `mcap` Python package (`tests/py/check_mcap.py`).
//!
//! 1. A hub records (`--record`) a real camera, a real patrol robot, a real cleaner and a
//!    seated, unmasked group the test injects (which raises a risk alert), plus one JSON
//!    frame and one malformed payload. Python finds every channel with its Foxglove
//!    schema, the summary and chunk indexes, and exactly as many detection and progress
//!    messages as the hub counted in. Two replays of the file (one grid thread, three)
//!    are byte-identical, and their `all` heatmap is the live hub's `heatmap_all.json`
//!    (one thread per core), byte for byte.
//! 2. A recording hub killed with SIGKILL leaves a file Python reads up to the kill,
//!    holding every frame the hub had taken in a flush interval before, and `replay`
//!    replays it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use proto::{keys, DetectionFrame, Format, MaskState, Person, Posture, Source, SourceKind};
use serde_json::Value;
use tests::{bin, client, free_port, get, root, Proc};

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("proxemap-record-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

/// Runs the Python checker on `file`.
fn python_read(file: &Path) -> Value {
    let out = Command::new("python3")
        .arg(root().join("tests/py/check_mcap.py"))
        .arg(file)
        .output()
        .expect("python3 runs (deploy/setup-python installs mcap)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "check_mcap.py failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(stdout.trim()).expect("one JSON line")
}

/// Runs `fusion-hub --threads T replay file --out dir` and returns its report.
fn replay(file: &Path, out: &Path, threads: u32) -> Value {
    let site = tests::foodcourt();
    let o = Command::new(bin("fusion-hub"))
        .args(["--site", site.to_str().expect("utf-8"), "--threads", &threads.to_string(), "replay"])
        .arg(file)
        .arg("--out")
        .arg(out)
        .current_dir(root())
        .output()
        .expect("fusion-hub replay runs");
    assert!(o.status.success(), "replay failed: {}", String::from_utf8_lossy(&o.stderr));
    assert!(o.stderr.iter().all(|b| *b != b'\r'), "a progress bar drew off a terminal");
    serde_json::from_slice(&o.stdout).expect("replay prints its report")
}

/// Message counts per channel kind: (topic prefix or name, encoding) summed.
fn count(py: &Value, pred: impl Fn(&Value) -> bool) -> u64 {
    py["channels"]
        .as_object()
        .expect("channels")
        .values()
        .filter(|c| pred(c))
        .map(|c| c["count"].as_u64().unwrap_or(0))
        .sum()
}

fn schema_of(py: &Value, topic: &str) -> String {
    py["channels"]
        .as_object()
        .expect("channels")
        .values()
        .find(|c| c["topic"] == topic)
        .map(|c| c["schema"].as_str().unwrap_or_default().to_string())
        .unwrap_or_default()
}

fn group_frame(seq: u64) -> DetectionFrame {
    // Four seated, unmasked people a metre apart in the seating zone: every pair violates.
    let people = [[4.0, 4.0], [5.0, 4.0], [4.0, 5.0], [5.0, 5.0]]
        .iter()
        .enumerate()
        .map(|(k, p)| Person {
            track: k as u64 + 1,
            pos_map_m: *p,
            facing_rad: 0.0,
            facing_conf: 0.8,
            height_m: None,
            shoulder_m: None,
            hip_m: None,
            posture: Posture::Sitting,
            mask: MaskState::Unmasked,
            conf: 0.9,
        })
        .collect();
    DetectionFrame {
        version: proto::VERSION,
        source: Source { kind: SourceKind::Camera, id: "cam-2".into() },
        seq,
        stamp_ns: node::now_ns(),
        robot_pose: None,
        people,
    }
}

async fn put(s: &zenoh::Session, key: &str, bytes: Vec<u8>, f: Format) {
    s.put(key, bytes).encoding(zenoh::bytes::Encoding::from(f.mime())).await.expect("put");
}

/// The hub's health counters.
async fn health(s: &zenoh::Session) -> proto::Health {
    get(s, &keys::health("foodcourt", keys::HUB_PROCESS), None, Duration::from_secs(20)).await
}

// Long by design: record, read in Python, replay twice and compare with the live hub: one
// recording's life in order.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_recording_reads_in_python_and_replays_to_the_live_heatmap() {
    let dir = scratch("live");
    let file = dir.join("live.mcap");
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let site = tests::foodcourt();
    let site_s = site.to_str().expect("utf-8 path");
    let (file_s, live_s) = (file.to_str().expect("utf-8"), dir.join("live"));
    let hub = Proc::start(
        "fusion-hub",
        &["--site", site_s, "--listen", &ep, "--record", file_s, "--out", live_s.to_str().expect("utf-8")],
    );
    let s = client(&ep).await;
    let _ = health(&s).await;
    let epoch = node::now_ns().to_string();
    let sim = ["--site", site_s, "--connect", &ep, "--time-scale", "4", "--sim-epoch-ns", &epoch];
    let cam =
        Proc::start("edge-camera", &[&["--id", "cam-1", "--scenario", "walk:4.5,1.2;12.5,1.2@1.2"], &sim[..]].concat());
    let robot = Proc::start("robot-agent", &[&["--id", "hsr-1"], &sim[..]].concat());
    let cleaner = Proc::start(
        "cleaner-agent",
        &["--id", "cleaner-1", "--site", site_s, "--connect", &ep, "--time-scale", "50", "--poll-s", "0.5"],
    );

    // 12 s of the injected group at 5 Hz, one JSON frame, one payload that is not a frame.
    let group_key = keys::detections("foodcourt", SourceKind::Camera, "cam-2");
    for seq in 1..=60 {
        put(&s, &group_key, proto::encode(&group_frame(seq), Format::Postcard), Format::Postcard).await;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let mut json_frame = group_frame(1);
    json_frame.source.id = "json".into();
    let json_key = keys::detections("foodcourt", SourceKind::Camera, "json");
    put(&s, &json_key, proto::encode(&json_frame, Format::Json), Format::Json).await;
    put(&s, &keys::detections("foodcourt", SourceKind::Camera, "junk"), vec![0xff; 7], Format::Postcard).await;
    tokio::time::sleep(Duration::from_secs(2)).await;

    // Sources stop first, so the hub's counters are final when it stops.
    assert!(cam.stop() && robot.stop() && cleaner.stop(), "a source did not exit cleanly");
    tokio::time::sleep(Duration::from_secs(1)).await;
    let h = health(&s).await;
    assert!(hub.stop(), "fusion-hub did not exit cleanly");

    let py = python_read(&file);
    assert_eq!(py["ended"], "clean", "{py}");
    assert_eq!(py["problems"], serde_json::json!([]), "{py}");
    let summary = &py["summary"];
    assert!(summary["chunks"].as_u64().unwrap_or(0) >= 2, "not chunked: {summary}");
    assert_eq!(summary["messages"], py["messages"], "summary and linear read disagree");
    // Every frame the hub took in is in the file, in its own encoding, each kind its channel.
    let detections = count(&py, |c| c["type"] == "DetectionFrame");
    assert_eq!(detections, h.frames_in, "detections recorded vs received");
    let json = count(&py, |c| c["type"] == "DetectionFrame" && c["encoding"] == "json");
    assert_eq!(json, 1, "the JSON frame keeps its encoding");
    let progress = count(&py, |c| c["type"] == "Progress");
    let progress_in = h.counters.get("progress_in").copied().unwrap_or(0);
    assert_eq!(progress, progress_in, "progress recorded vs received");
    assert!(h.rejected.values().sum::<u64>() >= 1, "the junk payload was not refused: {h:?}");
    for ty in ["RobotPose", "CleaningPlan", "Alert"] {
        assert!(
            count(&py, |c| c["type"] == ty && c["encoding"] == "postcard") > 0,
            "no {ty} on the wire channels: {py}"
        );
    }
    // The Foxglove views, each under its well-known schema.
    for (topic, schema) in [
        ("/people", "foxglove.SceneUpdate"),
        ("/plans", "foxglove.SceneUpdate"),
        ("/tf", "foxglove.FrameTransform"),
        ("/robots/hsr-1/pose", "foxglove.PoseInFrame"),
        ("/cleaners/cleaner-1/pose", "foxglove.PoseInFrame"),
        ("/heatmap/all", "foxglove.Grid"),
        ("/risk/10s", "foxglove.Grid"),
        ("/alerts", "foxglove.Log"),
    ] {
        assert_eq!(schema_of(&py, topic), schema, "channel {topic}: {py}");
    }
    let alerts = count(&py, |c| c["topic"] == "/alerts");
    assert!(alerts >= 1, "the seated group raised no alert");
    assert_eq!(py["indexed_alerts"].as_u64(), Some(alerts), "indexed read by topic disagrees");

    // Two replays, one on one grid thread and one on three, byte for byte; the `all`
    // heatmap is the live one.
    let (r1, r2) = (dir.join("r1"), dir.join("r2"));
    let rep1 = replay(&file, &r1, 1);
    let rep2 = replay(&file, &r2, 3);
    assert_eq!(rep1, rep2);
    let live: Value =
        serde_json::from_slice(&std::fs::read(live_s.join("report.json")).expect("live report")).expect("json");
    assert_eq!(rep1["detections"].as_u64(), Some(h.frames_in));
    assert_eq!(rep1["accepted"], live["frames_accepted"], "{rep1}");
    let live_rejected: BTreeMap<String, u64> = serde_json::from_value(live["rejected"].clone()).expect("rejected");
    let replay_rejected: BTreeMap<String, u64> = serde_json::from_value(rep1["rejected"].clone()).expect("rejected");
    assert_eq!(replay_rejected, live_rejected, "refusals differ");
    assert!(rep1["alerts"].as_u64().unwrap_or(0) >= 1);
    let mut names: Vec<String> = std::fs::read_dir(&r1)
        .expect("replay dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for want in
        ["heatmap_1s.png", "heatmap_all.json", "risk_10s.json", "risk_all.png", "stats_5s.json", "stats_all.json"]
    {
        assert!(names.iter().any(|n| n == want), "{want} missing from {names:?}");
    }
    for n in &names {
        let (a, b) = (std::fs::read(r1.join(n)).expect("r1"), std::fs::read(r2.join(n)).expect("r2"));
        assert!(a == b, "{n} differs between two replays");
    }
    let live_heat = std::fs::read(live_s.join("heatmap_all.json")).expect("live heatmap");
    let replay_heat = std::fs::read(r1.join("heatmap_all.json")).expect("replay heatmap");
    let total: f64 = serde_json::from_slice::<proto::Heatmap>(&live_heat)
        .expect("heatmap")
        .cells
        .iter()
        .map(|c| f64::from(*c))
        .sum();
    assert!(total > 0.0, "the live hub saw no heat");
    assert!(live_heat == replay_heat, "the replay's `all` heatmap is not the live hub's");
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_recorder_leaves_what_it_wrote_readable() {
    let dir = scratch("kill");
    let file = dir.join("killed.mcap");
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let site = tests::foodcourt();
    let mut hub = Proc::start(
        "fusion-hub",
        &["--site", site.to_str().expect("utf-8"), "--listen", &ep, "--record", file.to_str().expect("utf-8")],
    );
    let s = client(&ep).await;
    let _ = health(&s).await;
    let key = keys::detections("foodcourt", SourceKind::Camera, "cam-2");
    for seq in 1..=25 {
        put(&s, &key, proto::encode(&group_frame(seq), Format::Postcard), Format::Postcard).await;
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    let taken = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            let h = health(&s).await;
            if h.frames_in >= 25 {
                return h.frames_in;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
    .expect("the hub took the frames in");
    // Several flush intervals, then no chance to finish the file.
    tokio::time::sleep(fusion_hub::record::FLUSH_EVERY * 4).await;
    hub.kill();

    let py = python_read(&file);
    assert!(py["summary"].is_null(), "a killed recorder cannot have written its summary: {py}");
    assert_eq!(count(&py, |c| c["type"] == "DetectionFrame"), taken, "{py}");
    assert_eq!(schema_of(&py, "/people"), "foxglove.SceneUpdate");
    let rep = replay(&file, &dir.join("replay"), 2);
    assert_eq!(rep["detections"].as_u64(), Some(taken));
    assert_eq!(rep["accepted"].as_u64(), Some(taken), "{rep}");
    let _ = std::fs::remove_dir_all(&dir);
}
