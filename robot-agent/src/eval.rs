//! `robot-agent eval`: the robot's perception against the simulator's truth. Per frame,
//! the truth people within the camera's range (and in its image) are matched to the
//! tracked people inside a 0.5 m gate by the CLEAR MOT rule (a correspondence still in the
//! gate is kept, the rest by least total distance; truth within range matched to a
//! different track than within the last 1.5 s is an id switch); figures: median and 90th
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

    /// Truth to output by the CLEAR MOT rule (Bernardin and Stiefelhagen, 2008): a truth
    /// person still within the gate of the track they were matched to last keeps it; the
    /// rest are matched by least total distance. Without the first step, two people close
    /// together whose tracks are right would count switches whenever the per-frame
    /// nearest match flipped between them.
    fn correspond(
        &self,
        out: &Output,
        truth: &[Truth],
        truth_xy: &[[f64; 2]],
        out_xy: &[[f64; 2]],
    ) -> Vec<Option<usize>> {
        let mut m: Vec<Option<usize>> = vec![None; truth.len()];
        let mut taken = vec![false; out_xy.len()];
        for (ti, t) in truth.iter().enumerate() {
            let Some(&(track, _)) = self.last_track.get(&t.id) else { continue };
            let Some(oi) = out.people.iter().position(|p| p.track == track) else { continue };
            let d = (truth_xy[ti][0] - out_xy[oi][0]).hypot(truth_xy[ti][1] - out_xy[oi][1]);
            if d <= GATE_M && !taken[oi] {
                m[ti] = Some(oi);
                taken[oi] = true;
            }
        }
        let rest_t: Vec<usize> = (0..truth.len()).filter(|&ti| m[ti].is_none()).collect();
        let rest_o: Vec<usize> = (0..out_xy.len()).filter(|&oi| !taken[oi]).collect();
        let a: Vec<[f64; 2]> = rest_t.iter().map(|&ti| truth_xy[ti]).collect();
        let b: Vec<[f64; 2]> = rest_o.iter().map(|&oi| out_xy[oi]).collect();
        for (k, o) in assign(&cost(&a, &b)).into_iter().enumerate() {
            m[rest_t[k]] = o.map(|o| rest_o[o]);
        }
        m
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
        let m = self.correspond(out, truth, &truth_xy, &out_xy);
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
                            let prev_alive = out.people.iter().any(|p| p.track == prev);
                            tracing::debug!(
                                truth = truth[ti].id,
                                prev,
                                track,
                                prev_alive,
                                stamp = out.stamp_s,
                                "Id switch"
                            );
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
        if self.person_frames == 0 {
            return write!(
                f,
                "  no one was in view within {:.1} m: nothing to score (a longer run or a busier scenario)",
                self.range_m
            );
        }
        if self.matched == 0 {
            writeln!(f, "  position error: no one tracked was matched to the truth (recall 0)")?;
        } else {
            let neck = if self.median_neck_3d_error_m.is_nan() {
                "no neck seen".to_string()
            } else {
                format!("{:.3} m", self.median_neck_3d_error_m)
            };
            writeln!(
                f,
                "  position error (map, floor): median {:.3} m (goal < 0.15), p90 {:.3} m; 3D neck median {neck}",
                self.median_error_m, self.p90_error_m
            )?;
        }
        writeln!(
            f,
            "  id switches: {} in {} person-frames = {:.2} per 100 (goal < 1)",
            self.id_switches, self.person_frames, self.id_switches_per_100
        )?;
        let precision =
            if self.precision.is_nan() { "none output".to_string() } else { format!("{:.3}", self.precision) };
        write!(
            f,
            "  recall {:.3}, precision {}; depth misses {}, stale transforms {}",
            self.recall, precision, self.depth_misses, self.stale_transforms
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3};
    use proto::{MaskState, Person};

    fn frame(t: f64, people: &[(u64, [f32; 2])]) -> Output {
        Output {
            stamp_s: t,
            map_from_camera: Isometry3::identity(),
            seen: Vec::new(),
            people: people.iter().map(|&(id, p)| Person::standing(id, p, MaskState::Unknown, 0.9)).collect(),
        }
    }

    fn truth(id: u64, p: [f64; 2]) -> Truth {
        Truth { id, pos_m: p, neck: Point3::new(p[0], p[1], 1.4) }
    }

    /// Scores frames straight through `correspond` (the switch rule without the camera's
    /// range test), returning the switches.
    fn switches(frames: &[(Output, Vec<Truth>)]) -> u64 {
        let mut s = Scorer::new(4.0);
        for (out, truth) in frames {
            let truth_xy: Vec<[f64; 2]> = truth.iter().map(|t| t.pos_m).collect();
            let out_xy: Vec<[f64; 2]> =
                out.people.iter().map(|p| [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])]).collect();
            for (ti, oi) in s.correspond(out, truth, &truth_xy, &out_xy).into_iter().enumerate() {
                let Some(oi) = oi else { continue };
                let track = out.people[oi].track;
                if let Some((prev, _)) = s.last_track.insert(truth[ti].id, (track, out.stamp_s)) {
                    s.switches += u64::from(prev != track);
                }
            }
        }
        s.switches
    }

    #[test]
    fn a_kept_correspondence_is_no_switch_but_a_swap_is() {
        // Two people 0.3 m apart; the tracks follow them with 0.1 m errors toward each
        // other, so the nearest match would flip in the second frame.
        let t = vec![truth(1, [0.0, 0.0]), truth(2, [0.3, 0.0])];
        let right = [
            (frame(0.0, &[(10, [0.0, 0.0]), (11, [0.3, 0.0])]), t.clone()),
            (frame(0.2, &[(10, [0.2, 0.0]), (11, [0.1, 0.0])]), t.clone()),
        ];
        assert_eq!(switches(&right), 0);
        // The tracks really trade the two people: each track is out of its gate.
        let swapped = [
            (frame(0.0, &[(10, [0.0, 0.0]), (11, [0.3, 0.0])]), t.clone()),
            (frame(0.2, &[(10, [0.9, 0.0]), (11, [0.0, 0.0])]), vec![truth(1, [0.0, 0.0]), truth(2, [0.9, 0.0])]),
        ];
        assert_eq!(switches(&swapped), 2);
    }
}
