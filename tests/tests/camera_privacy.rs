//! Privacy on the wire: the real edge-camera on real CCTV video (vtest.avi, from
//! deploy/setup-video) with the real pose model and mask classifier (deploy/setup-models),
//! through the real router. Everything published anywhere (`**`) is looked at: every sample
//! must be a strictly decoded `DetectionFrame` (numbers only: no image, crop or embedding
//! field exists in it, and the decoder refuses trailing bytes) on the camera's own key,
//! far smaller than any picture; the camera's health answers decode too.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use proto::{keys, DetectionFrame, Format, Health, SourceKind};
use tests::deploy::{deploy_config, start_plain_router};
use tests::{bin, client, free_port, get, Proc};

fn vtest() -> PathBuf {
    let p = std::env::var_os("PROXEMAP_VTEST").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var_os("HOME").expect("HOME")).join(".cache/proxemap/video/vtest.avi")
    });
    assert!(p.is_file(), "{}: run deploy/setup-video (deploy/test does)", p.display());
    p
}

/// The food court with one more camera, `cam-v`, for vtest.avi (the site needs it listed;
/// its place comes from the calibration, see below).
fn site_with_video_camera(dir: &std::path::Path) -> PathBuf {
    let site = dir.join("site");
    std::fs::create_dir_all(&site).expect("site dir");
    for f in ["site.toml", "map.pgm", "map.yaml"] {
        std::fs::copy(tests::foodcourt().join(f), site.join(f)).expect("copy the site");
    }
    let mut toml = std::fs::read_to_string(site.join("site.toml")).expect("site.toml");
    toml.push_str(
        "\n[[cameras]]\nid = \"cam-v\"\npos_map_m = [0.2, 0.2, 3.2]\nyaw_rad = 0.655\npitch_rad = 0.3\n\
         width = 768\nheight = 576\nfx = 1400.0\nfy = 1400.0\ncx = 384.0\ncy = 288.0\nfps = 10.0\n\
         source = \"sim\"\nsees = [[0.0, 0.2], [16.0, 0.2], [16.0, 12.3], [0.0, 12.3]]\n",
    );
    std::fs::write(site.join("site.toml"), toml).expect("write site.toml");
    site
}

/// The smallest picture anyone would send, a 32x32 grey crop, is larger than this.
const MAX_FRAME_BYTES: usize = 1024;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_video_camera_publishes_only_numbers() {
    let video = vtest();
    let dir = std::env::temp_dir().join(format!("proxemap-privacy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let cal = dir.join("vtest-calibration.json");
    // The camera's own automatic calibration, on the first 120 frames.
    let st = std::process::Command::new(bin("edge-camera"))
        .args(["calibrate", "--video"])
        .arg(&video)
        .args(["--frames", "120", "--pose", "full=256", "--out"])
        .arg(&cal)
        .status()
        .expect("edge-camera calibrate");
    assert!(st.success(), "edge-camera calibrate failed");
    // The plaza's people stand 20-30 m from its camera, more than the food court's 16 m:
    // the calibration places the camera 12 m west of the map looking east, so they land on it.
    let mut c: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cal).expect("read")).expect("json");
    c["pos_m"] = serde_json::json!([-12.0, 6.15]);
    c["yaw_rad"] = serde_json::json!(0.0);
    std::fs::write(&cal, c.to_string()).expect("write calibration");

    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let router = start_plain_router(&[&ep]);
    let s = client(&ep).await;
    let sub = s.declare_subscriber("**").await.expect("subscribe **");
    let device = deploy_config("device-plain.json5");
    let site = site_with_video_camera(&dir);
    let mut cam = Proc::start(
        "edge-camera",
        &[
            "--id",
            "cam-v",
            "--site",
            site.to_str().expect("utf-8"),
            "--source",
            "video",
            "--video",
            video.to_str().expect("utf-8"),
            "--calibration",
            cal.to_str().expect("utf-8"),
            "--mask-every",
            "1",
            "--config",
            device.to_str().expect("utf-8"),
            "--connect",
            &ep,
        ],
    );
    let want = keys::detections("foodcourt", SourceKind::Camera, "cam-v");
    let (mut frames, mut people, mut bytes_max) = (0u32, 0usize, 0usize);
    let until = Instant::now() + Duration::from_secs(90);
    while Instant::now() < until && (frames < 40 || people < 20) && !(frames >= 100 && people == 0) {
        let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_secs(5), sub.recv_async()).await else {
            assert!(cam.is_running(), "edge-camera exited");
            continue;
        };
        let key = sample.key_expr().as_str().to_string();
        let payload = sample.payload().to_bytes();
        assert_eq!(key, want, "something other than the camera's detections was published");
        assert!(payload.len() <= MAX_FRAME_BYTES, "{key}: a {} byte payload", payload.len());
        let f: DetectionFrame = proto::decode(&payload, Format::Postcard)
            .unwrap_or_else(|e| panic!("{key}: payload is not a DetectionFrame: {e}"));
        assert_eq!(f.source.id, "cam-v");
        bytes_max = bytes_max.max(payload.len());
        frames += 1;
        people += f.people.len();
    }
    let h: Health =
        get(&s, &keys::health("foodcourt", &keys::camera_process("cam-v")), None, Duration::from_secs(20)).await;
    println!("{frames} frames, {people} people, largest payload {bytes_max} bytes; health {h:?}");
    assert!(frames >= 40, "only {frames} frames in 90 s");
    assert!(people >= 20, "only {people} people placed in {frames} frames of real video");
    assert!(h.frames_out >= u64::from(frames) / 2, "health says {} frames out", h.frames_out);
    assert!(cam.stop(), "edge-camera did not exit cleanly");
    assert!(router.stop(), "proxemap-router did not exit cleanly");
    // Without --debug-dir no crop was written: the working files are the calibration only.
    let mut files: Vec<_> = std::fs::read_dir(&dir).expect("dir").flatten().map(|e| e.file_name()).collect();
    files.sort();
    assert_eq!(files, ["site", "vtest-calibration.json"].map(std::ffi::OsString::from));
    let _ = std::fs::remove_dir_all(&dir);
}
