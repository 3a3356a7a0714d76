//! `robot-agent eval`: the robot's perception against the simulator's truth. Per frame,
//! the truth people within the camera's range (and in its image) are matched to the
//! tracked people by least total distance inside a 0.5 m gate (truth within range matched
//! to a different track than within the last 1.5 s is an id switch); figures: median and 90th
//! percentile floor-position error, the median 3D neck error (per-frame, before
//! tracking), id switches per 100 truth person-frames, recall and precision.

use perception::assign::assign;
use serde::Serialize;
use std::collections::BTreeMap;

use crate::rgbd::Output;
use crate::sim::Truth;

pub const GATE_M: f64 = 0.5;
/// A truth person matched to a new track within this long of their last match counts an
/// id switch (the tracker's track lifetime).
pub const SWITCH_WINDOW_S: f64 = 1.5;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Figures {
    pub seconds: f64,
    pub frames: u64,
    pub range_m: f64,
    /// "sim" (the simulator's keypoints) or what else produced them.
    pub keypoints: String,
    pub depth_window: String,
    pub person_frames: u64,
    pub matched: u64,
    pub median_error_m: f64,
    pub p90_error_m: f64,
    pub median_neck_3d_error_m: f64,
    pub id_switches: u64,
    pub id_switches_per_100: f64,
    pub recall: f64,
    pub precision: f64,
    pub depth_misses: u64,
    pub stale_transforms: u64,
}

#[derive(Debug, Default)]
pub struct Scorer {
    range_m: f64,
    frames: u64,
    person_frames: u64,
    outputs_in_range: u64,
    outputs_matched: u64,
    errors: Vec<f64>,
    neck_errors: Vec<f64>,
    /// Per truth id: the track it was last matched to, and when.
    last_track: BTreeMap<u64, (u64, f64)>,
    switches: u64,
}

fn cost(a: &[[f64; 2]], b: &[[f64; 2]]) -> Vec<Vec<f64>> {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| {
                    let d = (p[0] - q[0]).hypot(p[1] - q[1]);
                    if d <= GATE_M {
                        d
                    } else {
                        f64::INFINITY
                    }
                })
                .collect()
        })
        .collect()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

impl Scorer {
    pub fn new(range_m: f64) -> Scorer {
        Scorer { range_m, ..Scorer::default() }
    }

    /// One processed frame and the truth at its stamp.
    pub fn add(&mut self, out: &Output, truth: &[Truth], model: &site::CameraModel) {
        self.frames += 1;
        let eye = out.map_from_camera.translation.vector;
        let dist = |p: [f64; 2]| (p[0] - eye.x).hypot(p[1] - eye.y);
        let in_range: Vec<bool> = truth
            .iter()
            .map(|t| {
                dist(t.pos_m) <= self.range_m && model.project(&t.neck).is_some_and(|(u, v, _)| model.in_image(u, v))
            })
            .collect();
        let truth_xy: Vec<[f64; 2]> = truth.iter().map(|t| t.pos_m).collect();
        let out_xy: Vec<[f64; 2]> =
            out.people.iter().map(|p| [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])]).collect();
        let m = assign(&cost(&truth_xy, &out_xy));
        let mut out_matched = vec![false; out_xy.len()];
        for (ti, oi) in m.iter().enumerate() {
            if let Some(oi) = *oi {
                out_matched[oi] = true;
                if in_range[ti] {
                    let e = (truth_xy[ti][0] - out_xy[oi][0]).hypot(truth_xy[ti][1] - out_xy[oi][1]);
                    self.errors.push(e);
                    let track = out.people[oi].track;
                    // A switch: matched to another track than a moment ago. A person who was
                    // out of view longer than a track lives comes back under a new id, as
                    // ids rotate; that is not a switch.
                    if let Some((prev, at)) = self.last_track.insert(truth[ti].id, (track, out.stamp_s)) {
                        if prev != track && out.stamp_s - at <= SWITCH_WINDOW_S {
                            self.switches += 1;
                        }
                    }
                }
            }
        }
        self.person_frames += in_range.iter().filter(|b| **b).count() as u64;
        for (oi, p) in out_xy.iter().enumerate() {
            if dist(*p) <= self.range_m {
                self.outputs_in_range += 1;
                self.outputs_matched += u64::from(out_matched[oi]);
            }
        }
        // The untracked 3D necks against the true ones.
        let necks: Vec<nalgebra::Point3<f64>> = out.seen.iter().filter_map(|s| s.neck_map).collect();
        let seen_xy: Vec<[f64; 2]> = necks.iter().map(|n| [n.x, n.y]).collect();
        for (ti, si) in assign(&cost(&truth_xy, &seen_xy)).into_iter().enumerate() {
            if let (Some(si), true) = (si, in_range[ti]) {
                self.neck_errors.push((necks[si] - truth[ti].neck).norm());
            }
        }
    }

    pub fn figures(mut self, seconds: f64, keypoints: &str, window: &str, counts: crate::rgbd::Counts) -> Figures {
        let matched = self.errors.len() as u64;
        let per = |n: u64, d: u64| if d == 0 { f64::NAN } else { n as f64 / d as f64 };
        Figures {
            seconds,
            frames: self.frames,
            range_m: self.range_m,
            keypoints: keypoints.to_string(),
            depth_window: window.to_string(),
            person_frames: self.person_frames,
            matched,
            median_error_m: quantile(&mut self.errors, 0.5),
            p90_error_m: quantile(&mut self.errors, 0.9),
            median_neck_3d_error_m: quantile(&mut self.neck_errors, 0.5),
            id_switches: self.switches,
            id_switches_per_100: 100.0 * per(self.switches, self.person_frames),
            recall: per(matched, self.person_frames),
            precision: per(self.outputs_matched, self.outputs_in_range),
            depth_misses: counts.depth_misses,
            stale_transforms: counts.stale_transforms,
        }
    }
}

impl std::fmt::Display for Figures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{:.0} s, {} frames, keypoints: {}, depth window: {} (10x10), range {:.1} m",
            self.seconds, self.frames, self.keypoints, self.depth_window, self.range_m
        )?;
        writeln!(
            f,
            "  position error (map, floor): median {:.3} m (goal < 0.15), p90 {:.3} m; 3D neck median {:.3} m",
            self.median_error_m, self.p90_error_m, self.median_neck_3d_error_m
        )?;
        writeln!(
            f,
            "  id switches: {} in {} person-frames = {:.2} per 100 (goal < 1)",
            self.id_switches, self.person_frames, self.id_switches_per_100
        )?;
        write!(
            f,
            "  recall {:.3}, precision {:.3}; depth misses {}, stale transforms {}",
            self.recall, self.precision, self.depth_misses, self.stale_transforms
        )
    }
}
