//! From one person's 2D keypoints to a map-frame person, through the camera's calibration:
//! feet on the floor, head height above the feet, shoulders and hips on their planes.

use perception::body::{
    self, ANKLE_HEIGHT_M, HIP_OVER_STATURE, NOSE_OVER_STATURE, NOSE_TO_SHOULDER_M, REFERENCE_STATURE_M, SEATED_HIP_M,
};
use perception::coco;
use proto::Posture;
use site::CameraModel;

/// Keypoints scored below this are treated as unseen.
pub const MIN_SCORE: f32 = 0.3;

/// A person placed on the floor, before tracking.
pub type Located = perception::estimate::Estimate;

/// Why a detection could not be placed (counted in health).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unplaced {
    NoFeet,
    OffFloor,
    /// Placed, but outside the site's map.
    OffMap,
}

impl Unplaced {
    pub fn reason(self) -> &'static str {
        match self {
            Unplaced::NoFeet => "no_feet",
            Unplaced::OffFloor => "off_floor",
            Unplaced::OffMap => "off_map",
        }
    }
}

fn seen(k: &[[f32; 3]; 17], i: usize) -> Option<(f64, f64)> {
    (k[i][2] >= MIN_SCORE).then(|| (f64::from(k[i][0]), f64::from(k[i][1])))
}

/// The map-frame (x, y) where the ray through joint `i` meets height `z_m`.
fn on_plane(cam: &CameraModel, k: &[[f32; 3]; 17], i: usize, z_m: f64) -> Option<[f64; 2]> {
    let (u, v) = seen(k, i)?;
    cam.pixel_to_plane(u, v, z_m).map(|p| [p.x, p.y])
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// What one frame says about whether a person sits, and where their seat is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeatHint {
    /// This frame's nose height says seated.
    pub seated: bool,
    /// Seated, the hips on the seat plane minus the feet: the feet are half a metre ahead
    /// of the chair, and the person is where they sit (the simulator's truth and the robot's
    /// neck agree on that). `None` when the hips are unseen or the frame says upright.
    pub seat_offset_m: Option<[f64; 2]>,
}

/// Places one person: the feet on the floor (the position the tracker follows, stable
/// whatever the posture), and the seat hint the pipeline smooths per track.
pub fn locate(cam: &CameraModel, k: &[[f32; 3]; 17]) -> Result<(Located, SeatHint), Unplaced> {
    let feet: Vec<(f64, f64)> = [coco::L_ANKLE, coco::R_ANKLE].iter().filter_map(|&i| seen(k, i)).collect();
    if feet.is_empty() {
        return Err(Unplaced::NoFeet);
    }
    let n = feet.len() as f64;
    let (u, v) = (feet.iter().map(|f| f.0).sum::<f64>() / n, feet.iter().map(|f| f.1).sum::<f64>() / n);
    let foot = cam.pixel_to_plane(u, v, ANKLE_HEIGHT_M).ok_or(Unplaced::OffFloor)?;
    let nose_height_m = seen(k, coco::NOSE).and_then(|(u, v)| cam.height_above(u, v, &foot));
    let nose_height_m = nose_height_m.filter(|h| (0.2..2.6).contains(h));
    let seated = body::posture(nose_height_m, REFERENCE_STATURE_M, 0.0) == Posture::Sitting;
    // Stature only from someone upright: a seated nose says nothing about height.
    let height_m = nose_height_m.filter(|_| !seated).map(|h| h / NOSE_OVER_STATURE);
    let shoulder_z = nose_height_m.map(|h| h - NOSE_TO_SHOULDER_M).unwrap_or(1.35);
    let hip_z = if seated { SEATED_HIP_M } else { height_m.unwrap_or(REFERENCE_STATURE_M) * HIP_OVER_STATURE };
    let shoulders = on_plane(cam, k, coco::L_SHOULDER, shoulder_z).zip(on_plane(cam, k, coco::R_SHOULDER, shoulder_z));
    let hips = on_plane(cam, k, coco::L_HIP, hip_z).zip(on_plane(cam, k, coco::R_HIP, hip_z));
    let (facing_rad, facing_conf) = match (shoulders, hips) {
        (Some((l, r)), _) => body::facing_from_shoulders(l, r, 0.42),
        (None, Some((l, r))) => {
            let (f, c) = body::facing_from_shoulders(l, r, 0.33);
            (f, c * 0.7)
        }
        (None, None) => (0.0, 0.0),
    };
    let shoulder_m = shoulders.map(|(l, r)| dist(l, r)).filter(|w| (0.2..0.7).contains(w));
    let hip_m = hips.map(|(l, r)| dist(l, r)).filter(|w| (0.15..0.6).contains(w));
    let scores: Vec<f64> = k.iter().filter(|j| j[2] >= MIN_SCORE).map(|j| f64::from(j[2])).collect();
    let conf = if scores.is_empty() { 0.0 } else { scores.iter().sum::<f64>() / scores.len() as f64 };
    let seat_offset_m =
        hips.filter(|_| seated).map(|(l, r)| [(l[0] + r[0]) / 2.0 - foot.x, (l[1] + r[1]) / 2.0 - foot.y]);
    let seat_offset_m = seat_offset_m.filter(|o| o[0].hypot(o[1]) < 1.0);
    let located = Located {
        pos_m: [foot.x, foot.y],
        facing_rad,
        facing_conf: facing_conf * 0.9,
        nose_height_m,
        height_m,
        shoulder_m,
        hip_m,
        conf,
    };
    Ok((located, SeatHint { seated, seat_offset_m }))
}
