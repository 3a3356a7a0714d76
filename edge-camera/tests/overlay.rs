//! `edge-camera overlay` on real video: the heat is drawn on the floor where the camera
//! sees it, and people found by the camera's own pipeline are marked. Needs
//! `deploy/setup-models` and `deploy/setup-video` (deploy/test runs them).

use std::path::PathBuf;

use edge_camera::calibrate::Calibration;
use edge_camera::overlay::{overlay, HeatFrom, OverlayArgs};
use edge_camera::video::{VideoInput, VideoOptions, VideoReader};

fn vtest() -> PathBuf {
    let p = std::env::var_os("PROXEMAP_VTEST").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(std::env::var_os("HOME").expect("HOME")).join(".cache/proxemap/video/vtest.avi")
    });
    assert!(p.is_file(), "{}: run deploy/setup-video (deploy/test does)", p.display());
    p
}

fn png_rgb(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).expect("png")));
    let mut r = dec.read_info().expect("png header");
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).expect("png data");
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[tokio::test]
async fn heat_lands_on_the_floor_and_people_are_marked() {
    let dir = std::env::temp_dir().join(format!("proxemap-overlay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    // vtest.avi's automatic calibration (as `edge-camera calibrate --video` found it),
    // in the camera's own ground frame: X ahead, Y to the left.
    let calibration = Calibration {
        focal_px: 1373.0,
        tilt_rad: 0.4314,
        height_m: 10.907,
        image_to_ground: [
            [0.0, -0.014595235288835074, 47.7384374258253],
            [-0.03490601524964843, 0.0, 13.403909855864997],
            [0.0, 0.0029071010046793043, 1.0],
        ],
        width: 768,
        height: 576,
        method: "auto".into(),
        pos_m: Some([0.0, 0.0]),
        yaw_rad: Some(0.0),
        samples: 55,
        residual: 5.8,
        algorithm: Some("paper".into()),
        uncertainty: None,
        notes: Vec::new(),
    };
    // One hot cell 18 m ahead, 2 m to the left: the lawn in the front left of the view.
    let (ox, oy, res, w, h) = (10.0, -12.0, 0.5, 60u32, 48u32);
    let mut cells = vec![0.0f32; (w * h) as usize];
    let hot = [18.0, 2.0];
    let (i, j) = (((hot[0] - ox) / res) as u32, ((hot[1] - oy) / res) as u32);
    cells[(j * w + i) as usize] = 5.0;
    let map = proto::Heatmap {
        version: 1,
        window: "10s".into(),
        stamp_ns: 0,
        origin_m: [ox, oy],
        resolution_m: res,
        width: w,
        height: h,
        cells,
    };
    let heat = dir.join("heat.json");
    std::fs::write(&heat, serde_json::to_string(&map).expect("json")).expect("write heat");
    let site = site::Site::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"))
        .expect("site");
    let args = OverlayArgs {
        video: vtest(),
        out: dir.join("pics"),
        site,
        camera: "cam-1".into(),
        calibration,
        pose: edge_camera::pose::PoseConfig::parse("full=512").expect("pose"),
        frames: 14,
        every: 7,
        group_eps_m: 1.0,
        group_min: 2,
        violation_m: 1.6,
    };
    let out = overlay(&args, &HeatFrom::File(heat)).await.expect("overlay runs");
    assert_eq!((out.written, out.without_heat), (2, 0), "{out:?}");
    assert!(out.people > 0, "no person marked: {out:?}");
    // The drawn picture differs from the raw frame at the hot cell's floor point, and
    // is the raw frame far from it (the sky over the buildings).
    let mut reader = VideoReader::new(VideoInput::File(vtest()), VideoOptions::default());
    let raw = reader.next_frame().expect("decode").expect("a frame");
    let (pw, ph, drawn) = png_rgb(&args.out.join("frame-000001.png"));
    assert_eq!((pw, ph), (raw.width, raw.height));
    let mut cam = args.site.config.cameras[0].clone();
    (cam.width, cam.height) = (768, 576);
    let model = args.calibration.camera_model(&cam);
    let centre = [ox + (f64::from(i) + 0.5) * res, oy + (f64::from(j) + 0.5) * res];
    let (u, v, _) = model.project(&nalgebra::Point3::new(centre[0], centre[1], 0.0)).expect("in view");
    let at = |x: u32, y: u32| ((y * pw + x) * 3) as usize;
    let k = at(u as u32, v as u32);
    assert_ne!(&drawn[k..k + 3], &raw.rgb[k..k + 3], "no heat at ({u:.0}, {v:.0})");
    let sky = at(20, 5);
    assert_eq!(&drawn[sky..sky + 3], &raw.rgb[sky..sky + 3], "heat drawn in the sky");
    let _ = std::fs::remove_dir_all(&dir);
}
