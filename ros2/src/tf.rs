//! A small transform buffer, as ROS tf does it: timestamped transforms per (parent, child)
//! edge, looked up at an image's timestamp by interpolating the two transforms around it
//! (translation lerp, rotation slerp) and chained map -> base_link -> camera. A lookup
//! with no transform close enough in time is refused as stale rather than guessed.

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Isometry3, Translation3};

pub const MAP: &str = "map";
pub const BASE: &str = "base_link";
pub const CAMERA: &str = "camera";

/// Why a lookup gave no transform.
#[derive(Debug, Clone, PartialEq)]
pub enum TfError {
    /// No transform of this edge at all.
    Unknown { parent: String, child: String },
    /// Transforms exist but none near enough `t` (the gap around it is too wide, or `t`
    /// lies before the first or too far after the last).
    Stale { child: String, gap_s: f64 },
    /// `t` is after the newest transform, but only a little: ask again once the next one
    /// has arrived.
    NotYet,
}

impl std::fmt::Display for TfError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TfError::Unknown { parent, child } => write!(f, "no transform {parent} -> {child}"),
            TfError::Stale { child, gap_s } => write!(f, "stale transform to {child}: nearest {gap_s:.3} s away"),
            TfError::NotYet => write!(f, "transform not yet received"),
        }
    }
}

#[derive(Debug, Clone)]
struct Edge {
    parent: String,
    /// (time_s, parent_from_child), time-ordered; a static edge has one entry at -inf.
    history: VecDeque<(f64, Isometry3<f64>)>,
    is_static: bool,
}

#[derive(Debug, Clone)]
pub struct TfBuffer {
    /// By child frame: every frame has one parent.
    edges: BTreeMap<String, Edge>,
    /// Two transforms further apart than this are not interpolated between.
    max_gap_s: f64,
    /// How long history is kept.
    keep_s: f64,
    /// Transforms refused because they would add a frame past [`MAX_FRAMES`].
    pub refused: u64,
}

/// The most frames a buffer holds: a robot has tens; a peer inventing frame names must
/// not grow it without bound.
pub const MAX_FRAMES: usize = 1024;
/// The most transforms one edge keeps (10 s at 100 Hz), however densely a peer stamps them.
pub const MAX_HISTORY: usize = 1000;

impl TfBuffer {
    pub fn new(max_gap_s: f64, keep_s: f64) -> TfBuffer {
        TfBuffer { edges: BTreeMap::new(), max_gap_s, keep_s, refused: 0 }
    }

    /// A transform of `child` in `parent` at time `t_s`. Out-of-order ones are inserted in
    /// place; a transform with `t_s` = None is static.
    pub fn insert(&mut self, parent: &str, child: &str, t_s: Option<f64>, parent_from_child: Isometry3<f64>) {
        if self.edges.len() >= MAX_FRAMES && !self.edges.contains_key(child) {
            self.refused += 1;
            return;
        }
        let e = self.edges.entry(child.to_string()).or_insert_with(|| Edge {
            parent: parent.to_string(),
            history: VecDeque::new(),
            is_static: t_s.is_none(),
        });
        e.parent = parent.to_string();
        match t_s {
            None => {
                e.is_static = true;
                e.history.clear();
                e.history.push_back((f64::NEG_INFINITY, parent_from_child));
            }
            Some(t) => {
                e.is_static = false;
                let at = e.history.partition_point(|(s, _)| *s < t);
                if e.history.get(at).is_some_and(|(s, _)| *s == t) {
                    e.history[at].1 = parent_from_child;
                } else {
                    e.history.insert(at, (t, parent_from_child));
                }
                let newest = e.history.back().map_or(t, |(s, _)| *s);
                while e.history.front().is_some_and(|(s, _)| *s < newest - self.keep_s) || e.history.len() > MAX_HISTORY
                {
                    e.history.pop_front();
                }
            }
        }
    }

    /// `parent_from_child` of one edge at `t_s`.
    fn edge_at(&self, child: &str, t_s: f64) -> Result<(String, Isometry3<f64>), TfError> {
        let e =
            self.edges.get(child).ok_or_else(|| TfError::Unknown { parent: "?".into(), child: child.to_string() })?;
        if e.is_static {
            return Ok((e.parent.clone(), e.history[0].1));
        }
        let h = &e.history;
        let at = h.partition_point(|(s, _)| *s < t_s);
        let stale = |gap_s: f64| TfError::Stale { child: child.to_string(), gap_s };
        if at < h.len() && h[at].0 == t_s {
            return Ok((e.parent.clone(), h[at].1));
        }
        if at == 0 {
            let gap = h.front().map_or(f64::INFINITY, |(s, _)| s - t_s);
            return Err(stale(gap));
        }
        if at == h.len() {
            let (s, last) = h[at - 1];
            let gap = t_s - s;
            // Just past the newest: within the gap it may still be bracketed by the next.
            return if gap <= self.max_gap_s {
                let _ = last;
                Err(TfError::NotYet)
            } else {
                Err(stale(gap))
            };
        }
        let (t0, a) = h[at - 1];
        let (t1, b) = h[at];
        if t1 - t0 > self.max_gap_s {
            return Err(stale((t_s - t0).min(t1 - t_s)));
        }
        Ok((e.parent.clone(), interpolate(&a, &b, (t_s - t0) / (t1 - t0))))
    }

    /// `target_from_source` at `t_s`, walking up from `source` to `target`.
    pub fn lookup(&self, target: &str, source: &str, t_s: f64) -> Result<Isometry3<f64>, TfError> {
        let mut out = Isometry3::identity();
        let mut frame = source.to_string();
        for _ in 0..16 {
            if frame == target {
                return Ok(out);
            }
            let (parent, p_from_c) = self.edge_at(&frame, t_s).map_err(|e| match e {
                TfError::Unknown { child, .. } => TfError::Unknown { parent: target.to_string(), child },
                other => other,
            })?;
            out = p_from_c * out;
            frame = parent;
        }
        Err(TfError::Unknown { parent: target.to_string(), child: source.to_string() })
    }
}

impl TfBuffer {
    /// `target_from_source` from the newest transform of every edge on the way (what tf2
    /// gives for time zero), with the stamp of the first moving edge up from `source`: a
    /// base's pose is as new as its odometry, however seldom localisation moves `odom`
    /// (`None` when every edge is static).
    pub fn latest(&self, target: &str, source: &str) -> Result<(Option<f64>, Isometry3<f64>), TfError> {
        let mut out = Isometry3::identity();
        let (mut frame, mut stamp) = (source.to_string(), None::<f64>);
        for _ in 0..16 {
            if frame == target {
                return Ok((stamp, out));
            }
            let unknown = || TfError::Unknown { parent: target.to_string(), child: frame.clone() };
            let e = self.edges.get(&frame).ok_or_else(unknown)?;
            let &(t, p_from_c) = e.history.back().ok_or_else(unknown)?;
            if !e.is_static && stamp.is_none() {
                stamp = Some(t);
            }
            out = p_from_c * out;
            frame = e.parent.clone();
        }
        Err(TfError::Unknown { parent: target.to_string(), child: source.to_string() })
    }
}

/// One `TransformStamped` as (parent, child, parent_from_child), frames as tf2 names them
/// (no leading slash); refused when it is not a rigid transform between two named frames.
pub fn rigid(t: &crate::msg::TransformStamped) -> Result<(String, String, Isometry3<f64>), String> {
    let (v, q) = (t.transform.translation, t.transform.rotation);
    let q = nalgebra::Quaternion::new(q.w, q.x, q.y, q.z);
    let finite = [v.x, v.y, v.z].iter().all(|x| x.is_finite());
    if !(finite && q.norm() > 0.5 && q.norm() < 1.5) {
        return Err(format!("{} -> {}: not a rigid transform", t.header.frame_id, t.child_frame_id));
    }
    let name = |s: &str| s.trim_start_matches('/').to_string();
    let (parent, child) = (name(&t.header.frame_id), name(&t.child_frame_id));
    if parent.is_empty() || child.is_empty() || parent == child {
        return Err(format!("frames `{parent}` -> `{child}`"));
    }
    let m = Isometry3::from_parts(Translation3::new(v.x, v.y, v.z), nalgebra::UnitQuaternion::from_quaternion(q));
    Ok((parent, child, m))
}

/// Translation lerp and rotation slerp, `s` in [0, 1].
pub fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation.slerp(&b.rotation, s);
    Isometry3::from_parts(Translation3::from(t), r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn planar(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, y, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw))
    }

    #[test]
    fn interpolates_between_stamps_and_chains_the_static_camera() {
        let mut tf = TfBuffer::new(0.25, 5.0);
        tf.insert(BASE, CAMERA, None, Isometry3::translation(0.1, 0.0, 1.0));
        tf.insert(MAP, BASE, Some(1.0), planar(0.0, 0.0, 0.0));
        tf.insert(MAP, BASE, Some(1.2), planar(0.2, 0.0, 0.4));
        let m = tf.lookup(MAP, CAMERA, 1.05).expect("bracketed");
        // A quarter of the way: x 0.05, yaw 0.1; the camera 0.1 ahead along that yaw.
        let yaw = m.rotation.euler_angles().2;
        assert!((yaw - 0.1).abs() < 1e-9, "{yaw}");
        let want = Vector3::new(0.05 + 0.1 * 0.1f64.cos(), 0.1 * 0.1f64.sin(), 1.0);
        assert!((m.translation.vector - want).norm() < 1e-9, "{}", m.translation.vector);
        // Exactly on a stamp.
        assert!((tf.lookup(MAP, BASE, 1.2).expect("on").translation.x - 0.2).abs() < 1e-12);
        // Slerp goes the short way across +-pi.
        let mid = interpolate(&planar(0.0, 0.0, 3.0), &planar(0.0, 0.0, -3.0), 0.5);
        assert!((mid.rotation.euler_angles().2.abs() - std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn refuses_stale_and_waits_for_the_next() {
        let mut tf = TfBuffer::new(0.25, 5.0);
        tf.insert(BASE, CAMERA, None, Isometry3::identity());
        tf.insert(MAP, BASE, Some(1.0), planar(0.0, 0.0, 0.0));
        tf.insert(MAP, BASE, Some(2.0), planar(1.0, 0.0, 0.0));
        // A 1 s hole: nothing in it is interpolated.
        assert!(matches!(tf.lookup(MAP, CAMERA, 1.5), Err(TfError::Stale { .. })));
        // Before the first transform: stale. Just after the last: not yet; long after: stale.
        assert!(matches!(tf.lookup(MAP, CAMERA, 0.5), Err(TfError::Stale { .. })));
        assert_eq!(tf.lookup(MAP, CAMERA, 2.1), Err(TfError::NotYet));
        assert!(matches!(tf.lookup(MAP, CAMERA, 3.0), Err(TfError::Stale { .. })));
        // An out-of-order transform fills the hole.
        tf.insert(MAP, BASE, Some(1.4), planar(0.4, 0.0, 0.0));
        tf.insert(MAP, BASE, Some(1.6), planar(0.6, 0.0, 0.0));
        assert!((tf.lookup(MAP, CAMERA, 1.5).expect("filled").translation.x - 0.5).abs() < 1e-12);
        assert!(matches!(tf.lookup(MAP, "nope", 1.5), Err(TfError::Unknown { .. })));
    }

    #[test]
    fn invented_frames_and_dense_stamps_are_bounded() {
        let mut tf = TfBuffer::new(0.25, 5.0);
        for k in 0..MAX_FRAMES + 10 {
            tf.insert(MAP, &format!("f{k}"), None, Isometry3::identity());
        }
        assert_eq!((tf.edges.len(), tf.refused), (MAX_FRAMES, 10));
        // A known frame is still updated when full.
        tf.insert(MAP, "f0", Some(1.0), planar(1.0, 0.0, 0.0));
        for k in 0..5 * MAX_HISTORY {
            tf.insert(MAP, "f0", Some(1.0 + k as f64 * 1e-4), planar(1.0, 0.0, 0.0));
        }
        assert_eq!(tf.edges["f0"].history.len(), MAX_HISTORY);
        assert_eq!(tf.refused, 10);
    }
}
