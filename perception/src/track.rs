//! A map-frame tracker: constant-velocity prediction, greedy nearest-neighbour assignment
//! inside a gate, tracks dropped after a short absence. Ids are ephemeral and only grow.

/// One detection to track: map-frame position plus what the caller wants carried along.
#[derive(Debug, Clone)]
pub struct Detection<T> {
    pub pos_m: [f64; 2],
    pub data: T,
}

/// A live track after an update.
#[derive(Debug, Clone)]
pub struct Tracked<T> {
    pub id: u64,
    pub pos_m: [f64; 2],
    pub vel_mps: [f64; 2],
    pub data: T,
}

#[derive(Debug, Clone)]
struct Track {
    id: u64,
    pos: [f64; 2],
    vel: [f64; 2],
    last_s: f64,
}

#[derive(Debug, Clone)]
pub struct Tracker {
    tracks: Vec<Track>,
    next_id: u64,
    gate_m: f64,
    max_age_s: f64,
}

impl Tracker {
    pub fn new(gate_m: f64, max_age_s: f64) -> Tracker {
        Tracker { tracks: Vec::new(), next_id: 1, gate_m, max_age_s }
    }

    /// Assigns this instant's detections to tracks; returns one `Tracked` per detection.
    pub fn update<T>(&mut self, t_s: f64, dets: Vec<Detection<T>>) -> Vec<Tracked<T>> {
        self.tracks.retain(|tr| t_s - tr.last_s <= self.max_age_s);
        let predicted: Vec<[f64; 2]> = self
            .tracks
            .iter()
            .map(|tr| {
                let dt = (t_s - tr.last_s).max(0.0);
                [tr.pos[0] + tr.vel[0] * dt, tr.pos[1] + tr.vel[1] * dt]
            })
            .collect();
        // All (distance, track, detection) pairs inside the gate, closest first.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, p) in predicted.iter().enumerate() {
            for (di, d) in dets.iter().enumerate() {
                let dist = ((p[0] - d.pos_m[0]).powi(2) + (p[1] - d.pos_m[1]).powi(2)).sqrt();
                if dist <= self.gate_m {
                    pairs.push((dist, ti, di));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut track_of: Vec<Option<usize>> = vec![None; dets.len()];
        let mut used = vec![false; self.tracks.len()];
        for (_, ti, di) in pairs {
            if !used[ti] && track_of[di].is_none() {
                used[ti] = true;
                track_of[di] = Some(ti);
            }
        }
        let mut out = Vec::with_capacity(dets.len());
        for (di, det) in dets.into_iter().enumerate() {
            let ti = match track_of[di] {
                Some(ti) => {
                    let tr = &mut self.tracks[ti];
                    let dt = t_s - tr.last_s;
                    if dt > 1e-6 {
                        // Smoothed velocity: noisy positions must not make it jump.
                        for k in 0..2 {
                            let v = (det.pos_m[k] - tr.pos[k]) / dt;
                            tr.vel[k] = 0.7 * tr.vel[k] + 0.3 * v;
                        }
                    }
                    tr.pos = det.pos_m;
                    tr.last_s = t_s;
                    ti
                }
                None => {
                    self.tracks.push(Track { id: self.next_id, pos: det.pos_m, vel: [0.0; 2], last_s: t_s });
                    self.next_id += 1;
                    self.tracks.len() - 1
                }
            };
            let tr = &self.tracks[ti];
            out.push(Tracked { id: tr.id, pos_m: tr.pos, vel_mps: tr.vel, data: det.data });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f64, y: f64) -> Detection<()> {
        Detection { pos_m: [x, y], data: () }
    }

    #[test]
    fn ids_follow_people_and_new_people_get_new_ids() {
        let mut t = Tracker::new(0.8, 1.0);
        let a = t.update(0.0, vec![det(0.0, 0.0), det(5.0, 0.0)]);
        let ids0: Vec<u64> = a.iter().map(|x| x.id).collect();
        assert_eq!(ids0, vec![1, 2]);
        // Both move 0.1 m; order of detections swapped.
        let b = t.update(0.1, vec![det(5.1, 0.0), det(0.1, 0.0)]);
        assert_eq!(b.iter().map(|x| x.id).collect::<Vec<_>>(), vec![2, 1]);
        // Someone far from both is new.
        let c = t.update(0.2, vec![det(0.2, 0.0), det(2.5, 3.0)]);
        assert_eq!(c.iter().map(|x| x.id).collect::<Vec<_>>(), vec![1, 3]);
        // After a long absence an id is not reused.
        let d = t.update(5.0, vec![det(0.2, 0.0)]);
        assert_eq!(d[0].id, 4);
    }
}
