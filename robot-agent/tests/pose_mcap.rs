//! The real pose model on a recording's real colour frames: an MCAP holding one vtest.avi
//! frame (six people counted by hand) as `/camera/color/image`, a registered depth image
//! and the transform chain, read with `--keypoints pose`, gives six people in the map
//! frame, each where its neck's depth and the chain put it. Needs `deploy/setup-models`
//! (deploy/test runs it).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use robot_agent::bag::{self, BagEvent, Keypoints, Writer};
use robot_agent::depth::Window;
use robot_agent::rgbd::Intrinsics;
use robot_agent::tf::{BASE, CAMERA, MAP};

const W: u32 = 512;
const H: u32 = 384;

/// The depth of image row `v`: 6.6 m at the top to 2 m at the bottom, as a floor seen by a
/// camera looks (farther up the image), so people higher in the frame are farther away.
fn depth_mm(v: u32) -> u16 {
    (2000 + (H - v) * 12) as u16
}

#[test]
fn people_on_a_real_colour_frame_land_in_the_map() {
    let (model, _) = perception::pose::default_paths();
    let rgb = std::fs::read(model.parent().expect("cache").join("reference/vtest-f660-384x512.rgb"))
        .unwrap_or_else(|e| panic!("{e} (run deploy/setup-models)"));
    assert_eq!(rgb.len(), (W * H * 3) as usize);
    let dir = std::env::temp_dir().join(format!("robot-pose-mcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("real.mcap");

    // The robot at (10, 5) facing +y; its camera 1.2 m up, level.
    let intr = Intrinsics { width: W, height: H, fx: 420.0, fy: 420.0, cx: 256.0, cy: 192.0 };
    let base_from_camera = site::camera_pose(Vector3::new(0.0, 0.0, 1.2), 0.0, 0.0);
    let map_from_base = Isometry3::from_parts(
        Translation3::new(10.0, 5.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    );
    let depth: Vec<u8> = (0..H).flat_map(|v| (0..W).flat_map(move |_| depth_mm(v).to_le_bytes())).collect();
    let t = 1_100_000_000u64;
    let mut w = Writer::create(&path).expect("create");
    w.transform(bag::TF_STATIC, 0, BASE, CAMERA, &base_from_camera).expect("tf static");
    w.transform(bag::TF, 1_000_000_000, MAP, BASE, &map_from_base).expect("tf");
    w.image(bag::DEPTH, t, (W, H), "16UC1", W * 2, &depth).expect("depth");
    w.image(bag::COLOR, t, (W, H), "rgb8", W * 3, &rgb).expect("colour");
    w.calibration(t, &intr).expect("calibration");
    w.transform(bag::TF, 1_200_000_000, MAP, BASE, &map_from_base).expect("tf");
    w.finish().expect("finish");

    let mut perceiver = bag::perceiver(Window::Median, Keypoints::Pose);
    let mut outputs = Vec::new();
    let mut frames = Vec::new();
    let mut bad = 0;
    bag::read(&path, Keypoints::Pose, &Default::default(), &mut bad, |_, ev| {
        match ev {
            BagEvent::Transform { parent, child, t_s, m } => perceiver.tf.insert(&parent, &child, t_s, m),
            BagEvent::Frame(f) => {
                frames.push(f.keypoints.clone());
                perceiver.push(f);
            }
            BagEvent::Truth { .. } => {}
        }
        outputs.extend(perceiver.poll());
        Ok(())
    })
    .expect("read");
    assert_eq!(bad, 0);
    assert_eq!(frames.len(), 1, "one whole RGB-D frame");
    assert_eq!(frames[0].len(), 6, "the pose model's people on the colour frame (six by hand)");
    assert_eq!(outputs.len(), 1);
    let out = &outputs[0];
    assert_eq!(out.seen.len(), 6, "every one of them in 3D");
    assert_eq!(out.people.len(), 6, "{:?}", out.people);

    // Each person is ahead of the robot (+y), at the range its neck row's depth gives.
    for s in &out.seen {
        let p = s.est.pos_m;
        let neck = s.neck_map.expect("shoulders seen");
        let cam = (map_from_base * base_from_camera).inverse_transform_point(&neck);
        let (u, v) = (intr.fx * cam.x / cam.z + intr.cx, intr.fy * cam.y / cam.z + intr.cy);
        assert!((0.0..f64::from(W)).contains(&u) && (0.0..f64::from(H)).contains(&v), "{u} {v}");
        let want = f64::from(depth_mm(v.round() as u32)) / 1000.0;
        assert!((cam.z - want).abs() < 0.15, "neck at depth {} where its row says {want}", cam.z);
        assert!(p[1] > 5.0 + 1.8 && p[1] < 5.0 + 7.0, "ahead of the robot: {p:?}");
        assert!((p[0] - 10.0).abs() < (p[1] - 5.0), "inside the view: {p:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
