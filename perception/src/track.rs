//! A ByteTrack-style tracker on the floor (map frame, metres): each track is a
//! constant-velocity Kalman filter; detections are assigned to predicted tracks by the
//! Hungarian method inside a distance gate, confident detections first, then the
//! low-scored ones (a half-occluded person) to the tracks still unmatched, which keeps
//! those tracks alive without letting weak detections start tracks of their own. Tracks
//! unseen for `max_age_s` end. Ids are ephemeral: they only grow and say nothing about who
//! anyone is.

use crate::assign::assign;

/// One detection to track: map-frame position, detector confidence, and what the caller
/// wants carried along.
#[derive(Debug, Clone)]
pub struct Detection<T> {
    pub pos_m: [f64; 2],
    /// 0..1; decides the pass a detection is matched in (see `Tracker::with_scores`).
    pub score: f64,
    pub data: T,
}

/// A live track after an update: the filtered position and velocity.
#[derive(Debug, Clone)]
pub struct Tracked<T> {
    pub id: u64,
    pub pos_m: [f64; 2],
    pub vel_mps: [f64; 2],
    /// Updates this track has had, this one included.
    pub hits: u32,
    pub data: T,
}

/// Per axis: position and velocity, with their 2x2 covariance. The two floor axes are
/// independent under an isotropic model, so two 2-state filters equal one 4-state one.
#[derive(Debug, Clone, Copy)]
struct Axis {
    x: f64,
    v: f64,
    p: [[f64; 2]; 2],
}

impl Axis {
    fn new(x: f64, pos_var: f64, vel_var: f64) -> Axis {
        Axis { x, v: 0.0, p: [[pos_var, 0.0], [0.0, vel_var]] }
    }

    /// Constant velocity over `dt` with white acceleration of spectral density `q`.
    fn predict(&mut self, dt: f64, q: f64) {
        self.x += self.v * dt;
        let [[a, b], [_, d]] = self.p;
        let (dt2, dt3) = (dt * dt, dt * dt * dt);
        let p00 = a + 2.0 * dt * b + dt2 * d + q * dt3 / 3.0;
        let p01 = b + dt * d + q * dt2 / 2.0;
        let p11 = d + q * dt;
        self.p = [[p00, p01], [p01, p11]];
    }

    fn update(&mut self, z: f64, r: f64) {
        let s = self.p[0][0] + r;
        let (k0, k1) = (self.p[0][0] / s, self.p[1][0] / s);
        let y = z - self.x;
        self.x += k0 * y;
        self.v += k1 * y;
        let [[a, b], [_, d]] = self.p;
        self.p = [[(1.0 - k0) * a, (1.0 - k0) * b], [(1.0 - k0) * b, d - k1 * b]];
    }
}

#[derive(Debug, Clone)]
struct Track {
    id: u64,
    axes: [Axis; 2],
    last_s: f64,
    /// Where it was last seen (the detection, not the filter).
    seen_m: [f64; 2],
    /// The filter's position right after its last update: where the person is if they
    /// stood still since.
    still_m: [f64; 2],
    predicted_s: f64,
    hits: u32,
}

impl Track {
    fn pos(&self) -> [f64; 2] {
        [self.axes[0].x, self.axes[1].x]
    }
}

#[derive(Debug, Clone)]
pub struct Tracker {
    tracks: Vec<Track>,
    next_id: u64,
    gate_m: f64,
    max_age_s: f64,
    high_score: f64,
    low_score: f64,
    /// Measurement noise (m) and acceleration noise (m/s^2) of the filters.
    meas_sigma_m: f64,
    accel_sigma: f64,
    /// Top walking speed for the recovery pass; None: no recovery pass.
    recover_mps: Option<f64>,
}

impl Tracker {
    /// Detections farther than `gate_m` from a track's prediction never join it; a track
    /// unseen for more than `max_age_s` ends.
    pub fn new(gate_m: f64, max_age_s: f64) -> Tracker {
        Tracker {
            tracks: Vec::new(),
            next_id: 1,
            gate_m,
            max_age_s,
            high_score: 0.5,
            low_score: 0.1,
            meas_sigma_m: 0.15,
            accel_sigma: 1.0,
            recover_mps: None,
        }
    }

    /// Detections scored at least `high` are matched first and may start tracks; those
    /// from `low` up to `high` only continue tracks left unmatched; below `low` ignored.
    pub fn with_scores(mut self, high: f64, low: f64) -> Tracker {
        self.high_score = high;
        self.low_score = low.min(high);
        self
    }

    /// Measurement noise of a position (m) and the acceleration noise of walking (m/s^2).
    pub fn with_noise(mut self, meas_sigma_m: f64, accel_sigma: f64) -> Tracker {
        self.meas_sigma_m = meas_sigma_m.max(1e-3);
        self.accel_sigma = accel_sigma.max(1e-3);
        self
    }

    /// A third pass, after the confident and the weak ones (OC-SORT's observation-centric
    /// recovery): a track left unmatched is matched to a confident detection left
    /// unmatched near where the track was last *seen*, within `gate_m` plus how far a
    /// person at `top_mps` walks since. A filter whose velocity ran off on one bad
    /// measurement predicts past its person; without this pass the person starts a new
    /// track while the old one coasts, an id switch.
    pub fn with_recovery(mut self, top_mps: f64) -> Tracker {
        self.recover_mps = Some(top_mps.max(0.0));
        self
    }

    pub fn live_tracks(&self) -> usize {
        self.tracks.len()
    }

    /// Tracks this instant's detections; returns the detections that joined or started a
    /// track (low-scored ones that matched nothing are left out), in input order.
    pub fn update<T>(&mut self, t_s: f64, dets: Vec<Detection<T>>) -> Vec<Tracked<T>> {
        self.tracks.retain(|tr| t_s - tr.last_s <= self.max_age_s);
        let q = self.accel_sigma * self.accel_sigma;
        for tr in &mut self.tracks {
            let dt = (t_s - tr.predicted_s).max(0.0);
            for a in &mut tr.axes {
                a.predict(dt, q);
            }
            tr.predicted_s = tr.predicted_s.max(t_s);
        }
        let high: Vec<usize> = (0..dets.len()).filter(|&i| dets[i].score >= self.high_score).collect();
        let low: Vec<usize> =
            (0..dets.len()).filter(|&i| dets[i].score >= self.low_score && dets[i].score < self.high_score).collect();
        let mut track_of: Vec<Option<usize>> = vec![None; dets.len()];
        let all: Vec<usize> = (0..self.tracks.len()).collect();
        let left = self.match_pass(&all, &high, &dets, &mut track_of);
        let left = self.match_pass(&left, &low, &dets, &mut track_of);
        if let Some(top) = self.recover_mps {
            let free: Vec<usize> = high.iter().copied().filter(|&di| track_of[di].is_none()).collect();
            self.recover_pass(t_s, top, &left, &free, &dets, &mut track_of);
        }

        let r = self.meas_sigma_m * self.meas_sigma_m;
        let mut out = Vec::with_capacity(dets.len());
        for (di, det) in dets.into_iter().enumerate() {
            let ti = match track_of[di] {
                Some(ti) => {
                    let tr = &mut self.tracks[ti];
                    for (k, a) in tr.axes.iter_mut().enumerate() {
                        a.update(det.pos_m[k], r);
                    }
                    tr.last_s = t_s;
                    tr.seen_m = det.pos_m;
                    tr.still_m = tr.pos();
                    tr.hits += 1;
                    ti
                }
                None if det.score >= self.high_score => {
                    // Unknown speed: a walker's, about 1.5 m/s, as the velocity's spread.
                    let axes = [Axis::new(det.pos_m[0], r, 2.25), Axis::new(det.pos_m[1], r, 2.25)];
                    self.tracks.push(Track {
                        id: self.next_id,
                        axes,
                        last_s: t_s,
                        seen_m: det.pos_m,
                        still_m: det.pos_m,
                        predicted_s: t_s,
                        hits: 1,
                    });
                    self.next_id += 1;
                    self.tracks.len() - 1
                }
                None => continue,
            };
            let tr = &self.tracks[ti];
            out.push(Tracked {
                id: tr.id,
                pos_m: tr.pos(),
                vel_mps: [tr.axes[0].v, tr.axes[1].v],
                hits: tr.hits,
                data: det.data,
            });
        }
        out
    }

    /// The recovery pass (see `with_recovery`): least total distance from where each track
    /// was last seen, inside the gate grown by `top_mps` times the time since.
    fn recover_pass<T>(
        &self,
        t_s: f64,
        top_mps: f64,
        tracks: &[usize],
        cand: &[usize],
        dets: &[Detection<T>],
        track_of: &mut [Option<usize>],
    ) {
        if tracks.is_empty() || cand.is_empty() {
            return;
        }
        let cost: Vec<Vec<f64>> = tracks
            .iter()
            .map(|&ti| {
                let tr = &self.tracks[ti];
                let gate = self.gate_m + top_mps * (t_s - tr.last_s).max(0.0);
                cand.iter()
                    .map(|&di| {
                        let d = &dets[di].pos_m;
                        let dist = (tr.seen_m[0] - d[0]).hypot(tr.seen_m[1] - d[1]);
                        if dist <= gate {
                            dist
                        } else {
                            f64::INFINITY
                        }
                    })
                    .collect()
            })
            .collect();
        for (row, col) in assign(&cost).into_iter().enumerate() {
            if let Some(c) = col {
                track_of[cand[c]] = Some(tracks[row]);
            }
        }
    }

    /// Assigns `cand` detections to `tracks` (indices) by least total distance inside the
    /// gate; records matches in `track_of` and returns the tracks left unmatched.
    fn match_pass<T>(
        &self,
        tracks: &[usize],
        cand: &[usize],
        dets: &[Detection<T>],
        track_of: &mut [Option<usize>],
    ) -> Vec<usize> {
        if tracks.is_empty() || cand.is_empty() {
            return tracks.to_vec();
        }
        let cost: Vec<Vec<f64>> = tracks
            .iter()
            .map(|&ti| {
                let (p, still) = (self.tracks[ti].pos(), self.tracks[ti].still_m);
                cand.iter()
                    .map(|&di| {
                        let d = &dets[di].pos_m;
                        // Walking on at the filter's velocity or standing where it was:
                        // the nearer of the two. A velocity learnt from two noisy fixes
                        // of someone standing otherwise carries their track off to a
                        // neighbour's detection.
                        let dist = (p[0] - d[0]).hypot(p[1] - d[1]).min((still[0] - d[0]).hypot(still[1] - d[1]));
                        if dist <= self.gate_m {
                            dist
                        } else {
                            f64::INFINITY
                        }
                    })
                    .collect()
            })
            .collect();
        let mut left = Vec::new();
        for (row, col) in assign(&cost).into_iter().enumerate() {
            match col {
                Some(c) => track_of[cand[c]] = Some(tracks[row]),
                None => left.push(tracks[row]),
            }
        }
        left
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f64, y: f64) -> Detection<()> {
        Detection { pos_m: [x, y], score: 0.9, data: () }
    }

    fn ids<T>(v: &[Tracked<T>]) -> Vec<u64> {
        v.iter().map(|x| x.id).collect()
    }

    #[test]
    fn ids_follow_people_and_new_people_get_new_ids() {
        let mut t = Tracker::new(0.8, 1.0);
        assert_eq!(ids(&t.update(0.0, vec![det(0.0, 0.0), det(5.0, 0.0)])), vec![1, 2]);
        // Both move 0.1 m; order of detections swapped.
        assert_eq!(ids(&t.update(0.1, vec![det(5.1, 0.0), det(0.1, 0.0)])), vec![2, 1]);
        // Someone far from both is new.
        assert_eq!(ids(&t.update(0.2, vec![det(0.2, 0.0), det(2.5, 3.0)])), vec![1, 3]);
        // After a long absence an id is not reused.
        assert_eq!(ids(&t.update(5.0, vec![det(0.2, 0.0)])), vec![4]);
    }

    /// Deterministic pseudo-noise in [-1, 1].
    fn noise(i: u64) -> f64 {
        let h = (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64 / (1u64 << 53) as f64;
        2.0 * h - 1.0
    }

    #[test]
    fn identities_survive_crossing_paths() {
        // Two people walk 1.2 m/s on paths crossing at the origin at 40 degrees, B 0.6 s
        // behind A; C walks beside A, 0.7 m to its left, so B crosses C's path too. The
        // closest they come: A-B 0.68 m, B-C 0.44 m. Measured with 10 cm noise at 10 Hz.
        let mut t = Tracker::new(1.0, 1.0);
        let mut first: Option<Vec<u64>> = None;
        let a = 0.35f64;
        let mut closest = f64::INFINITY;
        for k in 0..80u64 {
            let s = k as f64 * 0.1;
            let (da, db) = (-4.0 + 1.2 * s, -4.0 + 1.2 * (s - 0.6));
            let pa = [da * a.cos(), da * a.sin()];
            let p = [pa, [db * a.cos(), -db * a.sin()], [pa[0] - 0.7 * a.sin(), pa[1] + 0.7 * a.cos()]];
            closest = closest.min((p[1][0] - p[2][0]).hypot(p[1][1] - p[2][1]));
            let dets: Vec<Detection<usize>> = (0..3)
                .map(|i| Detection {
                    pos_m: [p[i][0] + 0.1 * noise(k * 7 + i as u64), p[i][1] + 0.1 * noise(k * 13 + i as u64 + 99)],
                    score: 0.9,
                    data: i,
                })
                .collect();
            let out = t.update(s, dets);
            assert_eq!(out.len(), 3);
            let now: Vec<u64> = out.iter().map(|o| o.id).collect();
            match &first {
                None => first = Some(now),
                Some(f) => assert_eq!(&now, f, "identity swapped at t={s:.1}"),
            }
        }
        assert!(closest < 0.5, "the paths must really come close: {closest}");
    }

    #[test]
    fn a_standing_person_keeps_their_track_beside_a_newcomer() {
        // The robot's settings. A stands at the origin; the first fix is 0.19 m off, so the
        // filter learns a velocity of about 1 m/s toward where B turns up 0.28 m away.
        let mut t = Tracker::new(0.6, 1.5).with_noise(0.08, 0.3);
        assert_eq!(ids(&t.update(0.0, vec![det(0.0, -0.19)])), vec![1]);
        assert_eq!(ids(&t.update(0.2, vec![det(0.0, 0.0)])), vec![1]);
        let out = t.update(0.4, vec![det(0.04, 0.28), det(0.0, -0.08)]);
        assert_eq!(ids(&out), vec![2, 1], "A's track went to B");
    }

    #[test]
    fn recovery_finds_a_walker_who_turned_while_hidden() {
        // Walking east at 1 m/s for a second, hidden for 0.8 s, seen again 0.8 m north of
        // where they were last seen: 1.1 m from the prediction, out of both gates.
        let walk = |t: Tracker| {
            let mut t = t;
            for k in 0..=10u64 {
                let s = k as f64 * 0.1;
                t.update(s, vec![det(s, 0.0)]);
            }
            ids(&t.update(1.8, vec![det(1.0, 0.8)]))
        };
        assert_eq!(walk(Tracker::new(0.6, 1.5)), vec![2], "without the recovery pass: a new track");
        assert_eq!(walk(Tracker::new(0.6, 1.5).with_recovery(1.5)), vec![1]);
        // Not from farther than a walker gets: 0.6 m + 1.5 m/s x 0.8 s = 1.8 m.
        let mut t = Tracker::new(0.6, 1.5).with_recovery(1.5);
        t.update(0.0, vec![det(0.0, 0.0)]);
        assert_eq!(ids(&t.update(0.8, vec![det(0.0, 1.9)])), vec![2]);
    }

    #[test]
    fn a_low_score_detection_keeps_a_track_but_never_starts_one() {
        let mut t = Tracker::new(1.0, 1.0);
        let at = |x: f64, score: f64| Detection { pos_m: [x, 0.0], score, data: () };
        assert_eq!(ids(&t.update(0.0, vec![at(0.0, 0.9)])), vec![1]);
        assert_eq!(ids(&t.update(0.1, vec![at(0.1, 0.9)])), vec![1]);
        // Half occluded: weak, but it continues the track (second pass)...
        assert_eq!(ids(&t.update(0.2, vec![at(0.2, 0.3)])), vec![1]);
        // ...while a weak detection far from any track is dropped, not a new track.
        assert_eq!(ids(&t.update(0.3, vec![at(0.3, 0.9), at(6.0, 0.3)])), vec![1]);
        assert_eq!(t.live_tracks(), 1);
        // A confident detection beats a weak one for the same track.
        let out = t.update(
            0.4,
            vec![
                Detection { pos_m: [0.42, 0.0], score: 0.3, data: 'w' },
                Detection { pos_m: [0.45, 0.05], score: 0.9, data: 's' },
            ],
        );
        assert_eq!(out.iter().map(|o| (o.id, o.data)).collect::<Vec<_>>(), vec![(1, 's')]);
    }

    #[test]
    fn the_filter_learns_velocity_and_smooths_noise() {
        let mut t = Tracker::new(1.0, 1.0);
        let mut last = None;
        for k in 0..50u64 {
            let s = k as f64 * 0.1;
            let out = t.update(s, vec![det(1.0 * s + 0.1 * noise(k), 0.1 * noise(k + 1000))]);
            last = Some(out[0].clone());
        }
        let l = last.expect("tracked");
        assert!((l.vel_mps[0] - 1.0).abs() < 0.25 && l.vel_mps[1].abs() < 0.25, "{:?}", l.vel_mps);
        assert!((l.pos_m[0] - 4.9).abs() < 0.1, "{:?}", l.pos_m);
    }
}
