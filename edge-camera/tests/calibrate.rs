//! Calibration recovers a camera whose true parameters are known: the crowd simulator's
//! people seen by the site's virtual camera (cam-1: f 620 px, tilt 0.35 rad, 3.2 m) and by a
//! steeper one, from head tops and feet with pixel noise; distances between people come out
//! within the 5 %. A manual calibration from floor pairs recovers the pose too.

use std::path::PathBuf;

use crowd_sim::{Scenario, World};
use edge_camera::calibrate::{self, AutoOptions, HeadFeet};
use nalgebra::{Point3, Vector3};
use proto::Posture;
use site::{CameraModel, Site};

fn site() -> Site {
    Site::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("site")
}

/// Deterministic noise, roughly normal (sum of uniforms), sd `sd`.
fn noise(i: u64, sd: f64) -> f64 {
    let u = |k: u64| {
        ((i.wrapping_mul(6364136223846793005).wrapping_add(k * 1442695040888963407)) >> 11) as f64 / (1u64 << 53) as f64
    };
    (u(1) + u(2) + u(3) + u(4) - 2.0) * sd * 3f64.sqrt()
}

/// Standing and walking people over a minute of the crowd: (frame, head, feet, floor pos).
fn sightings(cam: &CameraModel, noise_px: f64) -> Vec<(u64, HeadFeet, [f64; 2])> {
    let site = site();
    let mut world = World::new(&site, Scenario::Crowd, 7);
    let mut out = Vec::new();
    let mut n = 0u64;
    for frame in 0..120u64 {
        world.advance_to(30.0 + frame as f64 * 0.5);
        for p in world.people() {
            if !matches!(p.posture, Posture::Standing | Posture::Walking) {
                continue;
            }
            let feet = cam.project(&Point3::new(p.pos_m[0], p.pos_m[1], 0.0));
            let head = cam.project(&Point3::new(p.pos_m[0], p.pos_m[1], p.height_m));
            let (Some(f), Some(h)) = (feet, head) else { continue };
            if !(cam.in_image(f.0, f.1) && cam.in_image(h.0, h.1)) {
                continue;
            }
            n += 1;
            let jitter = |k: u64| noise(n * 4 + k, noise_px);
            let hf = HeadFeet { head: [h.0 + jitter(0), h.1 + jitter(1)], feet: [f.0 + jitter(2), f.1 + jitter(3)] };
            out.push((frame, hf, p.pos_m));
        }
    }
    out
}

/// Median relative error of the distances between people seen in the same frame.
fn distance_error(cal: &calibrate::Calibration, seen: &[(u64, HeadFeet, [f64; 2])]) -> f64 {
    let mut errs = Vec::new();
    for (i, a) in seen.iter().enumerate() {
        for b in &seen[i + 1..] {
            if a.0 != b.0 {
                continue;
            }
            let truth = (a.2[0] - b.2[0]).hypot(a.2[1] - b.2[1]);
            if truth < 0.5 {
                continue;
            }
            let (pa, pb) = (cal.to_ground(a.1.feet[0], a.1.feet[1]), cal.to_ground(b.1.feet[0], b.1.feet[1]));
            let (Some(pa), Some(pb)) = (pa, pb) else { continue };
            errs.push(((pa[0] - pb[0]).hypot(pa[1] - pb[1]) - truth).abs() / truth);
        }
    }
    assert!(errs.len() > 100, "{} pairs", errs.len());
    errs.sort_by(f64::total_cmp);
    errs[errs.len() / 2]
}

fn check_auto(cam: &CameraModel, tilt: f64, height: f64) -> (calibrate::Calibration, f64) {
    let seen = sightings(cam, 1.5);
    let pts: Vec<HeadFeet> = seen.iter().map(|s| s.1).collect();
    assert!(pts.len() > 200, "{} sightings", pts.len());
    // Statures vary (sd 9 cm around 1.70 m): the flag's 1.70 m is the crowd's mean.
    let cal = calibrate::auto(&pts, cam.width, cam.height, &AutoOptions::default()).expect("calibrates");
    let err = distance_error(&cal, &seen);
    eprintln!(
        "f {:.1} (true {:.1}) tilt {:.4} ({tilt:.4}) height {:.3} ({height:.3}) from {} people; distance error {:.2} %",
        cal.focal_px,
        cam.fx,
        cal.tilt_rad,
        cal.height_m,
        cal.samples,
        100.0 * err
    );
    assert!((cal.focal_px / cam.fx - 1.0).abs() < 0.08, "focal {}", cal.focal_px);
    assert!((cal.tilt_rad - tilt).abs() < 0.04, "tilt {}", cal.tilt_rad);
    assert!((cal.height_m / height - 1.0).abs() < 0.08, "height {}", cal.height_m);
    assert!(err < 0.05, "median distance error {err}");
    (cal, err)
}

#[test]
fn auto_calibration_recovers_the_site_camera() {
    let s = site();
    let cfg = s.config.cameras.iter().find(|c| c.id == "cam-1").expect("cam-1");
    let cam = CameraModel::from_config(cfg);
    let (cal, _) = check_auto(&cam, cfg.pitch_rad, cfg.pos_map_m[2]);
    // Placed with site.toml's pose, the calibrated model puts floor points where they are.
    let model = cal.camera_model(cfg);
    for p in [[6.0, 4.0], [10.0, 8.0], [3.0, 6.0]] {
        let (u, v, _) = cam.project(&Point3::new(p[0], p[1], 0.0)).expect("in front");
        let back = model.pixel_to_plane(u, v, 0.0).expect("floor");
        let d = (back.x - p[0]).hypot(back.y - p[1]);
        assert!(d < 0.08 * (p[0] - 0.5f64).hypot(p[1] - 0.5), "{p:?} -> {back:?}");
    }
}

#[test]
fn auto_calibration_recovers_a_steep_high_camera() {
    let cam = CameraModel {
        width: 1280,
        height: 720,
        fx: 900.0,
        fy: 900.0,
        cx: 640.0,
        cy: 360.0,
        map_from_camera: site::camera_pose(Vector3::new(1.0, 6.0, 5.0), 0.0, 0.6),
    };
    check_auto(&cam, 0.6, 5.0);
}

#[test]
fn manual_calibration_recovers_the_pose_from_floor_pairs() {
    let s = site();
    let cfg = s.config.cameras.iter().find(|c| c.id == "cam-2").expect("cam-2");
    let cam = CameraModel::from_config(cfg);
    let floor = [[8.0, 3.0], [12.0, 4.0], [6.0, 7.0], [10.0, 9.0], [4.0, 4.5], [13.0, 7.5]];
    let pairs: Vec<([f64; 2], [f64; 2])> = floor
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (u, v, _) = cam.project(&Point3::new(p[0], p[1], 0.0)).expect("in front");
            assert!(cam.in_image(u, v));
            ([u + noise(i as u64 * 2, 0.3), v + noise(i as u64 * 2 + 1, 0.3)], *p)
        })
        .collect();
    let cal = calibrate::manual(&pairs, cfg.width, cfg.height).expect("calibrates");
    eprintln!("manual: {cal:?}");
    assert!((cal.focal_px / cfg.fx - 1.0).abs() < 0.05, "focal {}", cal.focal_px);
    assert!((cal.tilt_rad - cfg.pitch_rad).abs() < 0.02, "tilt {}", cal.tilt_rad);
    assert!((cal.height_m - cfg.pos_map_m[2]).abs() < 0.15, "height {}", cal.height_m);
    let pos = cal.pos_m.expect("pose");
    assert!((pos[0] - cfg.pos_map_m[0]).hypot(pos[1] - cfg.pos_map_m[1]) < 0.25, "{pos:?}");
    let yaw = cal.yaw_rad.expect("yaw");
    assert!((yaw - cfg.yaw_rad).abs() < 0.02, "yaw {yaw}");
    assert!(cal.residual < 0.05, "floor residual {}", cal.residual);
}

/// The camera keeps refining: started from a calibration fitted to the first few people
/// only, the people it goes on seeing bring the distance error down, and a manual
/// calibration is never replaced.
#[test]
fn calibration_refines_while_the_camera_runs() {
    let s = site();
    let cfg = s.config.cameras.iter().find(|c| c.id == "cam-1").expect("cam-1");
    let cam = CameraModel::from_config(cfg);
    let seen = sightings(&cam, 1.5);
    let pts: Vec<HeadFeet> = seen.iter().map(|s| s.1).collect();
    let o = AutoOptions::default();
    let first = calibrate::auto(&pts[..5], cam.width, cam.height, &o).expect("calibrates on five");
    let before = distance_error(&first, &seen);
    let mut r = calibrate::Refiner::new(first.clone(), o, 100, 2000);
    for p in &pts[5..] {
        r.add(*p);
    }
    let after = distance_error(&r.current, &seen);
    eprintln!(
        "{} refits, {} adopted: distance error {:.2} % from {} people -> {:.2} % from {}",
        r.refits,
        r.adopted,
        100.0 * before,
        first.samples,
        100.0 * after,
        r.current.samples
    );
    assert!(r.adopted >= 1 && r.current.samples > first.samples, "never refined: {} refits", r.refits);
    assert!(after < 0.05 && after < before, "error {before} -> {after}");
    // A manual calibration stays as the installer made it.
    let manual = calibrate::Calibration { method: "points".into(), ..first };
    let mut m = calibrate::Refiner::new(manual.clone(), o, 100, 2000);
    for p in &pts {
        m.add(*p);
    }
    assert_eq!((m.current, m.refits), (manual, 0));
}
