//! From RGB-D keypoints to a map-frame person, as the robot paper does: each joint's depth
//! back-projected through the intrinsics and moved camera -> map; position at the neck
//! (the shoulders' midpoint), size from the 3D joints (its eq. 3 inputs), facing from the
//! 3D shoulder line.

use nalgebra::{Isometry3, Point3};
use perception::body::{self, NOSE_OVER_STATURE, REFERENCE_STATURE_M};
use perception::coco;
use site::CameraModel;

pub const MIN_SCORE: f32 = 0.3;

/// A person seen in 3D, before tracking.
pub type Seen3d = perception::estimate::Estimate;

/// Map-frame 3D joints (None where unseen or without depth).
pub fn joints_in_map(
    model: &CameraModel,
    map_from_camera: &Isometry3<f64>,
    k: &[[f32; 4]; 17],
) -> [Option<Point3<f64>>; 17] {
    std::array::from_fn(|i| {
        let [u, v, s, d] = k[i];
        (s >= MIN_SCORE && d > 0.0)
            .then(|| map_from_camera * model.backproject(f64::from(u), f64::from(v), f64::from(d)))
    })
}

pub fn see(j: &[Option<Point3<f64>>; 17], k: &[[f32; 4]; 17]) -> Option<Seen3d> {
    let xy = |p: &Point3<f64>| [p.x, p.y];
    let pair = |a: usize, b: usize| j[a].zip(j[b]);
    let shoulders = pair(coco::L_SHOULDER, coco::R_SHOULDER);
    let hips = pair(coco::L_HIP, coco::R_HIP);
    let pos_m = match (shoulders, hips) {
        (Some((l, r)), _) | (None, Some((l, r))) => [(l.x + r.x) / 2.0, (l.y + r.y) / 2.0],
        _ => {
            let seen: Vec<&Point3<f64>> = j.iter().flatten().collect();
            if seen.len() < 3 {
                return None;
            }
            let n = seen.len() as f64;
            [seen.iter().map(|p| p.x).sum::<f64>() / n, seen.iter().map(|p| p.y).sum::<f64>() / n]
        }
    };
    let (facing_rad, facing_conf) = match (shoulders, hips) {
        (Some((l, r)), _) => body::facing_from_shoulders(xy(&l), xy(&r), 0.42),
        (None, Some((l, r))) => {
            let (f, c) = body::facing_from_shoulders(xy(&l), xy(&r), 0.33);
            (f, 0.7 * c)
        }
        _ => (0.0, 0.0),
    };
    let nose_height_m = j[coco::NOSE].map(|p| p.z).filter(|z| (0.2..2.6).contains(z));
    let seated = body::posture(nose_height_m, REFERENCE_STATURE_M, 0.0) == proto::Posture::Sitting;
    let height_m = nose_height_m.filter(|_| !seated).map(|z| z / NOSE_OVER_STATURE);
    let shoulder_m = shoulders.map(|(l, r)| (l - r).norm()).filter(|w| (0.2..0.7).contains(w));
    let hip_m = hips.map(|(l, r)| (l - r).norm()).filter(|w| (0.15..0.6).contains(w));
    let scores: Vec<f64> = k.iter().filter(|p| p[2] >= MIN_SCORE).map(|p| f64::from(p[2])).collect();
    let conf = scores.iter().sum::<f64>() / (scores.len().max(1) as f64);
    Some(Seen3d { pos_m, facing_rad, facing_conf: 0.9 * facing_conf, nose_height_m, height_m, shoulder_m, hip_m, conf })
}
