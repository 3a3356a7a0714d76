//! Shared parts of the tests that run the real video camera: the real CCTV clip (vtest.avi,
//! from deploy/setup-video), the food court with a camera listed for it, and the camera's
//! own automatic calibration of the clip, placed so that the clip's people land on the map.

use std::path::{Path, PathBuf};

use crate::bin;

/// The clip: `$PROXEMAP_VTEST`, else the cache deploy/setup-video fills.
pub fn vtest() -> PathBuf {
    let p = std::env::var_os("PROXEMAP_VTEST").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var_os("HOME").expect("HOME")).join(".cache/proxemap/video/vtest.avi")
    });
    assert!(p.is_file(), "{}: run deploy/setup-video (deploy/test does)", p.display());
    p
}

/// The food court with one more camera, `cam-v`, for vtest.avi, in `dir/site` (the site
/// needs it listed; its place comes from the calibration, see [`calibrate_vtest`]).
pub fn site_with_video_camera(dir: &Path) -> PathBuf {
    let site = dir.join("site");
    std::fs::create_dir_all(&site).expect("site dir");
    for f in ["site.toml", "map.pgm", "map.yaml"] {
        std::fs::copy(crate::foodcourt().join(f), site.join(f)).expect("copy the site");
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

/// The camera's own automatic calibration of the clip's first 120 frames, written to
/// `dir/vtest-calibration.json` (its path is returned).
pub fn calibrate_vtest(dir: &Path) -> PathBuf {
    let cal = dir.join("vtest-calibration.json");
    let st = std::process::Command::new(bin("edge-camera"))
        .args(["calibrate", "--video"])
        .arg(vtest())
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
    cal
}

/// `edge-camera` flags playing the clip as camera `id` of `site`, placed by `calibration`,
/// a client of `router` with the deploy configuration for a plain-TCP site; then `extra`.
pub fn video_camera_args(site: &Path, id: &str, calibration: &Path, router: &str, extra: &[&str]) -> Vec<String> {
    let device = crate::deploy::deploy_config("device-plain.json5");
    let mut args: Vec<String> = [
        "--id",
        id,
        "--site",
        site.to_str().expect("utf-8"),
        "--source",
        "video",
        "--video",
        vtest().to_str().expect("utf-8"),
        "--calibration",
        calibration.to_str().expect("utf-8"),
        "--config",
        device.to_str().expect("utf-8"),
        "--connect",
        router,
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}
