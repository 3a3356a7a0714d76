//! Posture (standing, sitting, walking, lying, other) from one person's keypoints and the
//! track's ground speed, averaged along the track. One frame gives evidence: the torso's
//! lean in the picture (hips to shoulders against the image vertical), the knee bend
//! (hip-knee-ankle angle), the keypoints' box aspect and the calibrated nose height (which
//! says seated, or lying when it is near the floor). The track turns evidence into a state:
//! a running share per class, and for upright people the smoothed ground speed with
//! hysteresis decides walking from standing.

use perception::coco;
use proto::Posture;

/// Keypoints scored below this are unseen.
const MIN_SCORE: f32 = 0.3;
/// Torso lean from the image vertical: upright below, lying above (degrees).
const UPRIGHT_DEG: f64 = 30.0;
const LYING_DEG: f64 = 60.0;
/// A knee bent tighter than this (hip-knee-ankle, degrees) is a seated knee.
const SEATED_KNEE_DEG: f64 = 125.0;
/// Nose this close to the floor (metres, from the calibration) is someone lying.
const LYING_NOSE_M: f64 = 0.7;

/// What one frame says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Evidence {
    Upright,
    Sitting,
    Lying,
    /// Bent over, crouching: neither upright nor lying.
    Other,
}

fn seen(k: &[[f32; 3]; 17], i: usize) -> Option<[f64; 2]> {
    (k[i][2] >= MIN_SCORE).then(|| [f64::from(k[i][0]), f64::from(k[i][1])])
}

fn mid(k: &[[f32; 3]; 17], a: usize, b: usize) -> Option<[f64; 2]> {
    match (seen(k, a), seen(k, b)) {
        (Some(p), Some(q)) => Some([(p[0] + q[0]) / 2.0, (p[1] + q[1]) / 2.0]),
        (p, q) => p.or(q),
    }
}

/// The angle at `b` of the path a-b-c, degrees.
fn angle_deg(a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> f64 {
    let (u, v) = ([a[0] - b[0], a[1] - b[1]], [c[0] - b[0], c[1] - b[1]]);
    let n = u[0].hypot(u[1]) * v[0].hypot(v[1]);
    if n <= 0.0 {
        return 180.0;
    }
    ((u[0] * v[0] + u[1] * v[1]) / n).clamp(-1.0, 1.0).acos().to_degrees()
}

/// The torso's lean from the image vertical, degrees (0 upright, 90 lying across).
pub fn torso_lean_deg(k: &[[f32; 3]; 17]) -> Option<f64> {
    let s = mid(k, coco::L_SHOULDER, coco::R_SHOULDER)?;
    let h = mid(k, coco::L_HIP, coco::R_HIP)?;
    let (dx, dy) = (s[0] - h[0], h[1] - s[1]);
    (dx.hypot(dy) > 1.0).then(|| dx.abs().atan2(dy).to_degrees())
}

/// The tighter knee bend of the two legs seen whole, degrees.
pub fn knee_deg(k: &[[f32; 3]; 17]) -> Option<f64> {
    [(coco::L_HIP, coco::L_KNEE, coco::L_ANKLE), (coco::R_HIP, coco::R_KNEE, coco::R_ANKLE)]
        .iter()
        .filter_map(|&(h, n, a)| Some(angle_deg(seen(k, h)?, seen(k, n)?, seen(k, a)?)))
        .min_by(f64::total_cmp)
}

/// One frame's evidence; `seated` is the calibrated nose height's own verdict and
/// `nose_height_m` that height. `None` when the frame shows too little of the body.
pub fn evidence(k: &[[f32; 3]; 17], seated: bool, nose_height_m: Option<f64>) -> Option<Evidence> {
    let lean = torso_lean_deg(k);
    let pts: Vec<[f64; 2]> = (0..17).filter_map(|i| seen(k, i)).collect();
    let aspect = if pts.len() >= 4 {
        let (x0, x1) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[0]), b.max(p[0])));
        let (y0, y1) = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[1]), b.max(p[1])));
        Some((x1 - x0) / (y1 - y0).max(1.0))
    } else {
        None
    };
    let low_nose = nose_height_m.is_some_and(|h| h < LYING_NOSE_M);
    match lean {
        Some(l) if l > LYING_DEG => Some(Evidence::Lying),
        Some(l) if l > UPRIGHT_DEG && (low_nose || aspect.is_some_and(|a| a > 1.2)) => Some(Evidence::Lying),
        Some(l) if l > UPRIGHT_DEG => Some(Evidence::Other),
        Some(_) if low_nose && aspect.is_some_and(|a| a > 1.0) => Some(Evidence::Lying),
        Some(_) if seated || knee_deg(k).is_some_and(|d| d < SEATED_KNEE_DEG) => Some(Evidence::Sitting),
        Some(_) => Some(Evidence::Upright),
        None if seated => Some(Evidence::Sitting),
        None => None,
    }
}

/// A track's posture: running shares of the evidence and the smoothed ground speed.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PostureVote {
    /// Upright, sitting, lying, other.
    share: [f64; 4],
    speed_mps: Option<f64>,
    walking: bool,
    seen: bool,
}

impl PostureVote {
    /// Weight of the newest frame.
    const ALPHA: f64 = 0.2;
    /// Upright people walk above `WALK`, stand again below `STAND` (m/s, smoothed).
    pub const WALK_MPS: f64 = 0.4;
    pub const STAND_MPS: f64 = 0.25;

    pub fn add(&mut self, e: Option<Evidence>, speed_mps: f64) {
        if let Some(e) = e {
            let i = e as usize;
            if !self.seen {
                self.share[i] = 1.0;
                self.seen = true;
            } else {
                for (j, s) in self.share.iter_mut().enumerate() {
                    *s += Self::ALPHA * (f64::from(u8::from(i == j)) - *s);
                }
            }
        }
        if speed_mps.is_finite() {
            let v = match self.speed_mps {
                Some(v) => v + 0.3 * (speed_mps - v),
                None => speed_mps,
            };
            self.speed_mps = Some(v);
            self.walking = if self.walking { v > Self::STAND_MPS } else { v > Self::WALK_MPS };
        }
    }

    pub fn state(&self) -> Posture {
        if !self.seen {
            return if self.walking { Posture::Walking } else { Posture::Unknown };
        }
        let best = (0..4).max_by(|&a, &b| self.share[a].total_cmp(&self.share[b])).unwrap_or(0);
        match best {
            0 if self.walking => Posture::Walking,
            0 => Posture::Standing,
            1 => Posture::Sitting,
            2 => Posture::Lying,
            _ => Posture::Other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stick figure in pixels: head at top, feet at bottom, from (x, y) joint positions.
    fn figure(pts: &[(usize, f32, f32)]) -> [[f32; 3]; 17] {
        let mut k = [[0.0f32; 3]; 17];
        for &(i, x, y) in pts {
            k[i] = [x, y, 0.9];
        }
        k
    }

    fn standing() -> [[f32; 3]; 17] {
        use coco::*;
        figure(&[
            (NOSE, 100.0, 10.0),
            (L_SHOULDER, 90.0, 30.0),
            (R_SHOULDER, 110.0, 30.0),
            (L_HIP, 94.0, 80.0),
            (R_HIP, 106.0, 80.0),
            (L_KNEE, 94.0, 120.0),
            (R_KNEE, 106.0, 120.0),
            (L_ANKLE, 94.0, 160.0),
            (R_ANKLE, 106.0, 160.0),
        ])
    }

    /// `standing` turned by `deg` about the ankles (clockwise on screen).
    fn turned(deg: f32) -> [[f32; 3]; 17] {
        let (s, c) = deg.to_radians().sin_cos();
        let mut k = standing();
        for j in k.iter_mut().filter(|j| j[2] > 0.0) {
            let (dx, dy) = (j[0] - 100.0, j[1] - 160.0);
            j[0] = 100.0 + dx * c - dy * s;
            j[1] = 160.0 + dx * s + dy * c;
        }
        k
    }

    fn seated_knees() -> [[f32; 3]; 17] {
        let mut k = standing();
        // Thighs forward (to the right in the picture), shins down.
        for (knee, ankle) in [(coco::L_KNEE, coco::L_ANKLE), (coco::R_KNEE, coco::R_ANKLE)] {
            k[knee][0] += 40.0;
            k[knee][1] = 82.0;
            k[ankle][0] += 40.0;
            k[ankle][1] = 125.0;
        }
        k
    }

    #[test]
    fn one_frame_evidence_follows_lean_knees_and_nose_height() {
        // (keypoints, seated by nose height, nose height, expected)
        let cases = [
            (standing(), false, Some(1.55), Some(Evidence::Upright)),
            (turned(10.0), false, Some(1.5), Some(Evidence::Upright)),
            (standing(), true, Some(1.1), Some(Evidence::Sitting)),
            (seated_knees(), false, None, Some(Evidence::Sitting)),
            (turned(45.0), false, Some(1.0), Some(Evidence::Other)),
            (turned(45.0), false, Some(0.4), Some(Evidence::Lying)),
            (turned(85.0), false, None, Some(Evidence::Lying)),
            (turned(-90.0), false, Some(0.2), Some(Evidence::Lying)),
            (figure(&[(coco::NOSE, 1.0, 1.0)]), false, None, None),
            (figure(&[(coco::NOSE, 1.0, 1.0)]), true, Some(1.1), Some(Evidence::Sitting)),
        ];
        for (i, (k, seated, nose, want)) in cases.into_iter().enumerate() {
            assert_eq!(evidence(&k, seated, nose), want, "case {i}: lean {:?}", torso_lean_deg(&k));
        }
    }

    #[test]
    fn the_track_smooths_evidence_and_speed() {
        use Evidence::*;
        type Frames<'a> = &'a [(Option<Evidence>, f64)];
        // (evidence and speed per frame, expected state after them)
        let cases: [(Frames, Posture); 6] = [
            (&[(Some(Upright), 0.0); 5], Posture::Standing),
            (&[(Some(Upright), 1.2); 5], Posture::Walking),
            // One noisy frame of lying does not flip a standing track.
            (
                &[(Some(Upright), 0.0), (Some(Upright), 0.0), (Some(Lying), 0.0), (Some(Upright), 0.0)],
                Posture::Standing,
            ),
            (
                &[(Some(Upright), 0.0), (Some(Lying), 0.0), (Some(Lying), 0.0), (Some(Lying), 0.0), (Some(Lying), 0.0)],
                Posture::Lying,
            ),
            // Between the walking and standing speeds, a walker keeps walking.
            (
                &[(Some(Upright), 1.0), (Some(Upright), 1.0), (Some(Upright), 0.3), (Some(Upright), 0.3)],
                Posture::Walking,
            ),
            (&[(None, 0.0); 3], Posture::Unknown),
        ];
        for (frames, want) in cases {
            let mut v = PostureVote::default();
            frames.iter().for_each(|(e, s)| v.add(*e, *s));
            assert_eq!(v.state(), want, "{frames:?}");
        }
    }
}
