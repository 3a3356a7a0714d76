//! The calibrate command as users call it: a points CSV from the simulator's virtual camera
//! in, the JSON out, and a calibration file written.

use std::path::PathBuf;
use std::process::Command;

use crowd_sim::{Scenario, World};
use nalgebra::Point3;
use site::{CameraModel, Site};

#[test]
fn calibrate_points_prints_the_json_and_writes_the_file() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let site = Site::load(root.join("deploy/sites/foodcourt")).expect("site");
    let cfg = &site.config.cameras[0];
    let cam = CameraModel::from_config(cfg);
    let mut world = World::new(&site, Scenario::Crowd, 3);
    let mut csv = String::from("frame,track,head_u,head_v,feet_u,feet_v\n");
    for frame in 0..60 {
        world.advance_to(40.0 + f64::from(frame));
        for p in world.people().iter().filter(|p| p.speed_mps > 0.1) {
            let feet = cam.project(&Point3::new(p.pos_m[0], p.pos_m[1], 0.0));
            let head = cam.project(&Point3::new(p.pos_m[0], p.pos_m[1], p.height_m));
            if let (Some(f), Some(h)) = (feet, head) {
                if cam.in_image(f.0, f.1) && cam.in_image(h.0, h.1) {
                    csv += &format!("{frame},{},{:.2},{:.2},{:.2},{:.2}\n", p.id, h.0, h.1, f.0, f.1);
                }
            }
        }
    }
    let dir = std::env::temp_dir().join(format!("proxemap-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let (pts, out) = (dir.join("points.csv"), dir.join("cal.json"));
    std::fs::write(&pts, csv).expect("csv");
    let run = Command::new(env!("CARGO_BIN_EXE_edge-camera"))
        .args(["calibrate", "--points"])
        .arg(&pts)
        .args(["--image-size", &format!("{}x{}", cfg.width, cfg.height), "--json", "--out"])
        .arg(&out)
        .output()
        .expect("runs");
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let v: serde_json::Value = serde_json::from_slice(&run.stdout).expect("json");
    // The four keys as they always were, and beside them how the fit was made and how
    // sure it is (issue 21).
    let obj = v.as_object().expect("object");
    for k in ["focal_px", "tilt_rad", "height_m", "image_to_ground", "algorithm", "uncertainty", "notes"] {
        assert!(obj.contains_key(k), "no {k}: {v}");
    }
    assert_eq!(v["algorithm"], "paper");
    let u = &v["uncertainty"];
    for k in ["focal_px", "tilt_rad", "height_m", "centre_span_sd_m"] {
        assert!(u[k].as_f64().is_some_and(|x| x.is_finite() && x >= 0.0), "uncertainty.{k}: {v}");
    }
    let f = v["focal_px"].as_f64().expect("focal");
    assert!((f / cfg.fx - 1.0).abs() < 0.08, "{v}");
    assert!((v["tilt_rad"].as_f64().expect("tilt") - cfg.pitch_rad).abs() < 0.04, "{v}");
    assert!((v["height_m"].as_f64().expect("h") / cfg.pos_map_m[2] - 1.0).abs() < 0.08, "{v}");
    let h = v["image_to_ground"].as_array().expect("3x3");
    assert!(h.len() == 3 && h.iter().all(|r| r.as_array().map(Vec::len) == Some(3)), "{v}");
    let file = edge_camera::tools::load_calibration(&out).expect("calibration file");
    assert_eq!(file.focal_px, f);
    // A bad file is a clear error, not a crash.
    std::fs::write(&pts, "frame,track,head_u\n1,2,3\n").expect("csv");
    let bad = Command::new(env!("CARGO_BIN_EXE_edge-camera"))
        .args(["calibrate", "--points"])
        .arg(&pts)
        .args(["--image-size", "960x540"])
        .output()
        .expect("runs");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("header"), "{}", String::from_utf8_lossy(&bad.stderr));
}
