//! Privacy on the wire: the real edge-camera on real CCTV video (vtest.avi, from
//! deploy/setup-video) with the real pose model and mask classifier (deploy/setup-models),
//! through the real router. Everything published anywhere (`**`) is looked at: every sample
//! must be a strictly decoded `DetectionFrame` (numbers only: no image, crop or embedding
//! field exists in it, and the decoder refuses trailing bytes) on the camera's own key,
//! far smaller than any picture; the camera's health answers decode too.

use std::time::{Duration, Instant};

use proto::{keys, DetectionFrame, Format, Health, SourceKind};
use tests::deploy::start_plain_router;
use tests::video::{calibrate_vtest, site_with_video_camera, video_camera_args};
use tests::{client, free_port, get, Proc};

/// The smallest picture anyone would send, a 32x32 grey crop, is larger than this.
const MAX_FRAME_BYTES: usize = 1024;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_video_camera_publishes_only_numbers() {
    let dir = std::env::temp_dir().join(format!("proxemap-privacy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let cal = calibrate_vtest(&dir);
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let router = start_plain_router(&[&ep]);
    let s = client(&ep).await;
    let sub = s.declare_subscriber("**").await.expect("subscribe **");
    let site = site_with_video_camera(&dir);
    let args = video_camera_args(&site, "cam-v", &cal, &ep, &["--mask-every", "1"]);
    let mut cam = Proc::start("edge-camera", &args.iter().map(String::as_str).collect::<Vec<_>>());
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
