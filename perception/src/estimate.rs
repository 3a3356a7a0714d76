//! A person estimated from one frame's keypoints, before tracking, and the wire person it
//! becomes once tracked. Shared by the camera (2D + calibration) and the robot (RGB-D).

use proto::{MaskState, Person};

use crate::body;
use crate::track::{Detection, Tracked, Tracker};

/// What one frame says about one person, in the map frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    pub pos_m: [f64; 2],
    pub facing_rad: f64,
    pub facing_conf: f64,
    pub nose_height_m: Option<f64>,
    pub height_m: Option<f64>,
    pub shoulder_m: Option<f64>,
    pub hip_m: Option<f64>,
    pub conf: f64,
}

/// Tracks one frame's estimates at time `t_s` and turns them into wire people: ids from
/// the tracker, posture from head height and tracked speed.
pub fn track_people(tracker: &mut Tracker, t_s: f64, estimates: Vec<Estimate>) -> Vec<Person> {
    let dets = estimates.into_iter().map(|e| Detection { pos_m: e.pos_m, score: e.conf, data: e }).collect();
    tracker.update(t_s, dets).into_iter().map(to_person).collect()
}

/// A tracked estimate as a wire person; posture from head height and tracked speed.
pub fn to_person(tr: Tracked<Estimate>) -> Person {
    let e = tr.data;
    let speed = tr.vel_mps[0].hypot(tr.vel_mps[1]);
    Person {
        track: tr.id,
        pos_map_m: [tr.pos_m[0] as f32, tr.pos_m[1] as f32],
        facing_rad: e.facing_rad as f32,
        facing_conf: e.facing_conf.clamp(0.0, 1.0) as f32,
        height_m: e.height_m.map(|v| v as f32),
        shoulder_m: e.shoulder_m.map(|v| v as f32),
        hip_m: e.hip_m.map(|v| v as f32),
        posture: body::posture(e.nose_height_m, body::REFERENCE_STATURE_M, speed),
        mask: MaskState::Unknown,
        conf: e.conf.clamp(0.0, 1.0) as f32,
    }
}
