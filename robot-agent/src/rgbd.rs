//! One RGB-D frame to tracked map-frame people: per joint, depth from the window at its
//! pixel (eq. 1), back-projection through the intrinsics, and camera -> map through the
//! transform buffer at the image's timestamp; frames wait for the transform after their
//! stamp and are refused (counted) when it is stale.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Point3, Vector3};
use perception::coco;
use perception::estimate::Estimate;
use perception::track::{Detection, Tracked, Tracker};
use proto::Person;
use site::CameraModel;

use crate::depth::{DepthImage, Window};
use crate::see;
use crate::tf::{TfBuffer, TfError, BASE, MAP};

/// The depth camera sees the body's surface; the neck joint lies this far behind it along
/// the view ray (about a torso's half depth).
pub const NECK_BEHIND_SURFACE_M: f64 = 0.10;

/// Torso depths further than this from their median are not the same body.
pub const CONSISTENT_M: f64 = 0.3;

/// Pinhole intrinsics of the (depth-aligned) colour camera.
pub use site::Intrinsics;

/// One aligned colour + depth frame with its people's keypoints ((u, v, score) each).
#[derive(Debug, Clone)]
pub struct Frame {
    pub stamp_s: f64,
    /// The camera's tf frame (the image header's `frame_id`).
    pub frame_id: String,
    pub intrinsics: Intrinsics,
    pub depth: DepthImage,
    pub keypoints: Vec<[[f32; 3]; 17]>,
}

/// A person seen in 3D in one frame.
#[derive(Debug, Clone)]
pub struct Seen {
    pub est: Estimate,
    /// The neck (shoulders' midpoint) in the map, corrected from the surface to the joint;
    /// None when the shoulders were not both seen (the position then comes from the torso).
    pub neck_map: Option<Point3<f64>>,
}

/// A processed frame.
#[derive(Debug, Clone)]
pub struct Output {
    pub stamp_s: f64,
    pub map_from_camera: Isometry3<f64>,
    pub seen: Vec<Seen>,
    pub people: Vec<Person>,
}

/// Counters the health key carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub frames_in: u64,
    pub people_out: u64,
    /// Joints with a keypoint but no valid depth in their window.
    pub depth_misses: u64,
    /// Frames whose camera -> map transform was too far from their stamp.
    pub stale_transforms: u64,
    /// Frames with no chain of transforms from their camera frame to the map at all.
    pub missing_transforms: u64,
}

/// Frames that may wait for their transform at once.
pub const MAX_PENDING: usize = 8;

pub struct Perceiver {
    pub tf: TfBuffer,
    /// The map frame people are placed in, and the robot's base frame.
    pub map: String,
    pub base: String,
    tracker: Tracker,
    window: Window,
    pending: VecDeque<Frame>,
    pub counts: Counts,
}

impl Perceiver {
    pub fn new(window: Window) -> Perceiver {
        Perceiver {
            tf: TfBuffer::new(0.25, 10.0),
            map: MAP.to_string(),
            base: BASE.to_string(),
            // A 0.6 m gate: the robot sees queues and tables where people stand 0.5-0.7 m
            // apart; modest acceleration noise, as people in view mostly stand or stroll.
            tracker: Tracker::new(0.6, 1.5).with_noise(0.08, 0.3).with_recovery(1.5),
            window,
            pending: VecDeque::new(),
            counts: Counts::default(),
        }
    }

    /// Tracker thresholds for a detector's keypoint scores (see `Tracker::with_scores`):
    /// MoveNet scores real people lower than the simulator's keypoints are.
    pub fn with_scores(mut self, high: f64, low: f64) -> Perceiver {
        self.tracker = self.tracker.with_scores(high, low);
        self
    }

    /// People in `map`, the robot in `base` (a ROS robot's frames, by its flags).
    pub fn with_frames(mut self, map: &str, base: &str) -> Perceiver {
        self.map = map.to_string();
        self.base = base.to_string();
        self
    }

    /// The robot's pose in the map at `t_s`, if the transforms give one.
    pub fn map_from_base(&self, t_s: f64) -> Option<Isometry3<f64>> {
        self.tf.lookup(&self.map, &self.base, t_s).ok()
    }

    /// A frame to place once its transform is known. At most [`MAX_PENDING`] wait: past
    /// that the oldest is given up as stale (transforms that stopped coming must not
    /// queue frames without bound).
    pub fn push(&mut self, frame: Frame) {
        self.counts.frames_in += 1;
        if self.pending.len() >= MAX_PENDING {
            self.pending.pop_front();
            self.counts.stale_transforms += 1;
        }
        self.pending.push_back(frame);
    }

    /// The frames whose transform is known by now, in order; stale ones are dropped.
    pub fn poll(&mut self) -> Vec<Output> {
        let mut out = Vec::new();
        while let Some(f) = self.pending.front() {
            match self.tf.lookup(&self.map, &f.frame_id, f.stamp_s) {
                Ok(m) => {
                    let Some(f) = self.pending.pop_front() else { break };
                    out.push(self.process(f, m));
                }
                Err(TfError::NotYet) => break,
                Err(error) => {
                    tracing::debug!(%error, stamp = f.stamp_s, "Frame refused");
                    match error {
                        TfError::Unknown { .. } => self.counts.missing_transforms += 1,
                        _ => self.counts.stale_transforms += 1,
                    }
                    self.pending.pop_front();
                }
            }
        }
        out
    }

    /// At the end of input: whatever still waits for a transform is stale.
    pub fn finish(&mut self) {
        self.counts.stale_transforms += self.pending.len() as u64;
        self.pending.clear();
    }

    fn process(&mut self, f: Frame, map_from_camera: Isometry3<f64>) -> Output {
        let model = f.intrinsics.model(map_from_camera);
        let seen: Vec<Seen> = f
            .keypoints
            .iter()
            .filter_map(|k| person_3d(&model, &f.depth, k, self.window, &mut self.counts.depth_misses))
            .collect();
        let seen = one_per_body(seen);
        let dets =
            seen.iter().map(|s| Detection { pos_m: s.est.pos_m, score: s.est.conf, data: s.est.clone() }).collect();
        let people: Vec<Person> = self
            .tracker
            .update(f.stamp_s, dets)
            .into_iter()
            .map(|t: Tracked<Estimate>| perception::estimate::to_person(t))
            .collect();
        self.counts.people_out += people.len() as u64;
        Output { stamp_s: f.stamp_s, map_from_camera, seen, people }
    }
}

/// Two people's bodies cannot stand closer than this, centre to centre (a torso is about
/// 0.25 m deep; people in the tightest queues stand 0.35 m apart).
pub const ONE_BODY_M: f64 = 0.25;

/// One detection per body: a person mostly hidden behind another has the nearer one's
/// depth under their keypoints and lands on them; of detections closer than
/// [`ONE_BODY_M`] on the floor the most confident stays. Left in, the second would start
/// a ghost track beside the real one, and the two trade the person between them.
pub fn one_per_body(mut seen: Vec<Seen>) -> Vec<Seen> {
    seen.sort_by(|a, b| b.est.conf.total_cmp(&a.est.conf));
    let mut kept: Vec<Seen> = Vec::with_capacity(seen.len());
    for s in seen {
        let p = s.est.pos_m;
        if kept.iter().all(|k| (k.est.pos_m[0] - p[0]).hypot(k.est.pos_m[1] - p[1]) >= ONE_BODY_M) {
            kept.push(s);
        }
    }
    kept
}

/// One person's keypoints + the depth image to a map-frame person, or None without a
/// neck depth or enough joints.
pub fn person_3d(
    model: &CameraModel,
    depth: &DepthImage,
    k: &[[f32; 3]; 17],
    how: Window,
    misses: &mut u64,
) -> Option<Seen> {
    let m = &model.map_from_camera;
    let eye = m.translation.vector;
    let ok = |j: usize| k[j][2] >= see::MIN_SCORE;
    let at = |u: f64, v: f64, misses: &mut u64| {
        let d = depth.window(u, v, how);
        if d.is_none() {
            *misses += 1;
        }
        d.map(|d| m * model.backproject(u, v, d))
    };
    // The joints with depth, for size and facing; each at its window.
    let joints: [Option<Point3<f64>>; 17] =
        std::array::from_fn(|j| if ok(j) { at(f64::from(k[j][0]), f64::from(k[j][1]), misses) } else { None });
    // The neck: the shoulders' pixel midpoint, its own window (the paper's). Without both
    // shoulders, the torso joints that have depth stand in (a half-hidden person).
    let neck_surface = (ok(coco::L_SHOULDER) && ok(coco::R_SHOULDER))
        .then(|| {
            let u = f64::from(k[coco::L_SHOULDER][0] + k[coco::R_SHOULDER][0]) / 2.0;
            let v = f64::from(k[coco::L_SHOULDER][1] + k[coco::R_SHOULDER][1]) / 2.0;
            at(u, v, misses)
        })
        .flatten();
    // A window can see past the body (background between the shoulders of a person seen
    // edge-on) or a nearer person: the neck and the torso joints vote, and those more than
    // `CONSISTENT_M` from their median distance are left out.
    let torso: Vec<Point3<f64>> =
        [coco::L_SHOULDER, coco::R_SHOULDER, coco::L_HIP, coco::R_HIP].iter().filter_map(|&j| joints[j]).collect();
    let range = |p: &Point3<f64>| (p.x - eye.x).hypot(p.y - eye.y);
    let mut votes: Vec<f64> = torso.iter().chain(neck_surface.iter()).map(range).collect();
    if votes.is_empty() {
        return None;
    }
    votes.sort_by(f64::total_cmp);
    let mid = votes[votes.len() / 2];
    let neck_surface = neck_surface.filter(|p| (range(p) - mid).abs() <= CONSISTENT_M);
    let surface = match neck_surface {
        Some(p) => p,
        None => {
            let kept: Vec<&Point3<f64>> = torso.iter().filter(|p| (range(p) - mid).abs() <= CONSISTENT_M).collect();
            if kept.is_empty() {
                return None;
            }
            Point3::from(kept.iter().map(|p| p.coords).sum::<Vector3<f64>>() / kept.len() as f64)
        }
    };
    let ray = Vector3::new(surface.x - eye.x, surface.y - eye.y, 0.0);
    let axis = surface + ray.normalize() * NECK_BEHIND_SURFACE_M;
    let neck_map = neck_surface.map(|_| axis);
    let kp4: [[f32; 4]; 17] = std::array::from_fn(|j| [k[j][0], k[j][1], k[j][2], 0.0]);
    let mut est = see::see(&joints, &kp4)?;
    est.pos_m = [axis.x, axis.y];
    // Facing: the 3D shoulder line, front or back by the nose (eqs. 4 and 5).
    if let (Some(l), Some(r)) = (joints[coco::L_SHOULDER], joints[coco::R_SHOULDER]) {
        let to_cam = [eye.x - axis.x, eye.y - axis.y];
        let (f, c) = perception::body::facing_by_nose([l.x, l.y], [r.x, r.y], ok(coco::NOSE), to_cam, 0.42);
        est.facing_rad = f;
        est.facing_conf = 0.9 * c;
    }
    Some(Seen { est, neck_map })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seen(x: f64, y: f64, conf: f64) -> Seen {
        let est = Estimate {
            pos_m: [x, y],
            facing_rad: 0.0,
            facing_conf: 0.0,
            nose_height_m: None,
            height_m: None,
            shoulder_m: None,
            hip_m: None,
            conf,
        };
        Seen { est, neck_map: None }
    }

    #[test]
    fn one_detection_per_body_the_most_confident() {
        // A hidden person's keypoints landed on the one in front (0.05 m apart); a
        // neighbour 0.4 m away is a body of their own.
        let kept = one_per_body(vec![seen(1.0, 1.0, 0.6), seen(1.05, 1.0, 0.8), seen(1.0, 1.4, 0.7)]);
        let at: Vec<([f64; 2], f64)> = kept.iter().map(|s| (s.est.pos_m, s.est.conf)).collect();
        assert_eq!(at, vec![([1.05, 1.0], 0.8), ([1.0, 1.4], 0.7)]);
    }
}
