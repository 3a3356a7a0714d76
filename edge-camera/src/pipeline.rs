//! The per-frame work of a camera, whatever its keypoints' origin: each person placed on
//! the floor through the camera's model, tracked, given a posture and a mask state, and
//! left out when placed off the site's map.

use std::collections::HashMap;

use perception::estimate::to_person;
use perception::track::{Detection, Tracked, Tracker};
use proto::{Person, Posture};
use site::{CameraModel, GridGeometry};

use crate::locate::{self, SeatHint};
use crate::{mask, posture};

/// Keypoints to tracked map-frame people: the per-frame work of a camera, whatever the
/// keypoints' origin (the simulator's virtual camera or a pose model).
pub struct Pipeline {
    model: CameraModel,
    tracker: Tracker,
    /// Per track: the seat, and the posture and mask votes along it.
    seats: HashMap<u64, (Seat, posture::PostureVote, mask::MaskVote)>,
    /// The site's grid: people placed off it are not published (the hub would refuse
    /// the whole frame).
    floor: Option<GridGeometry>,
    /// Each track's last published person, velocity and time, for frames without pose.
    last: HashMap<u64, (Person, [f64; 2], f64)>,
}

/// How long a track is carried without pose before it is left out, seconds.
pub const CARRY_S: f64 = 0.5;

/// Whether a track sits, smoothed over frames: one frame's nose height is noisy near the
/// seated threshold, and a person who flipped between feet and seat every frame would jump
/// half a metre, break their track and be counted twice across cameras.
#[derive(Debug, Clone, Copy)]
struct Seat {
    /// Running share of recent frames that said seated.
    score: f64,
    seated: bool,
    /// Smoothed hips-minus-feet offset while seated.
    offset_m: Option<[f64; 2]>,
    last_s: f64,
}

impl Seat {
    /// Weight of the newest frame in the running share.
    const ALPHA: f64 = 0.25;
    /// Hysteresis: sits above `UP`, stands below `DOWN`.
    const UP: f64 = 0.6;
    const DOWN: f64 = 0.4;

    fn new(hint: SeatHint, t_s: f64) -> Seat {
        let score = if hint.seated { 1.0 } else { 0.0 };
        Seat { score, seated: hint.seated, offset_m: hint.seat_offset_m, last_s: t_s }
    }

    fn update(&mut self, hint: SeatHint, t_s: f64) {
        self.score += Self::ALPHA * (f64::from(u8::from(hint.seated)) - self.score);
        self.seated = if self.seated { self.score >= Self::DOWN } else { self.score > Self::UP };
        if let Some(o) = hint.seat_offset_m {
            self.offset_m = Some(match self.offset_m {
                Some(m) => [m[0] + 0.3 * (o[0] - m[0]), m[1] + 0.3 * (o[1] - m[1])],
                None => o,
            });
        }
        self.last_s = t_s;
    }
}

impl Pipeline {
    pub fn new(model: CameraModel) -> Pipeline {
        Pipeline { model, tracker: Tracker::new(1.0, 1.0), seats: HashMap::new(), floor: None, last: HashMap::new() }
    }

    /// Places people through `model` from now on (a refined calibration).
    pub fn set_model(&mut self, model: CameraModel) {
        self.model = model;
    }

    /// Tracks with `tracker` instead of the default one (a pose model's scores run lower
    /// than the simulator's).
    pub fn with_tracker(mut self, tracker: Tracker) -> Pipeline {
        self.tracker = tracker;
        self
    }

    /// Drops people placed off `floor`, reporting them as `off_map`.
    pub fn within(mut self, floor: GridGeometry) -> Pipeline {
        self.floor = Some(floor);
        self
    }

    /// One frame at time `t_s`; people that cannot be placed are reported to `unplaced`.
    pub fn process<'a>(
        &mut self,
        t_s: f64,
        keypoints: impl Iterator<Item = &'a [[f32; 3]; 17]>,
        unplaced: impl FnMut(locate::Unplaced),
    ) -> Vec<Person> {
        self.process_observed(t_s, keypoints.map(|k| (k, None)), unplaced)
    }

    /// One frame at time `t_s` with each person's P(mask) from their head crop, if any.
    pub fn process_observed<'a>(
        &mut self,
        t_s: f64,
        people_seen: impl Iterator<Item = (&'a [[f32; 3]; 17], Option<f32>)>,
        mut unplaced: impl FnMut(locate::Unplaced),
    ) -> Vec<Person> {
        let mut found = Vec::new();
        for (k, p_mask) in people_seen {
            match locate::locate(&self.model, k) {
                Ok((l, hint)) => {
                    let ev = posture::evidence(k, hint.seated, l.nose_height_m);
                    found.push(Detection { pos_m: l.pos_m, score: l.conf, data: (l, hint, ev, p_mask) })
                }
                Err(why) => unplaced(why),
            }
        }
        let tracked = self.tracker.update(t_s, found);
        let mut people = Vec::with_capacity(tracked.len());
        for tr in tracked {
            let (estimate, hint, ev, p_mask) = tr.data;
            let speed = tr.vel_mps[0].hypot(tr.vel_mps[1]);
            let (seat, vote, masks) = *self
                .seats
                .entry(tr.id)
                .and_modify(|(s, v, m)| {
                    s.update(hint, t_s);
                    v.add(ev, speed);
                    m.add(p_mask);
                })
                .or_insert_with(|| {
                    let (mut v, mut m) = (posture::PostureVote::default(), mask::MaskVote::default());
                    v.add(ev, speed);
                    m.add(p_mask);
                    (Seat::new(hint, t_s), v, m)
                });
            let mut person =
                to_person(Tracked { id: tr.id, pos_m: tr.pos_m, vel_mps: tr.vel_mps, hits: tr.hits, data: estimate });
            if let (true, Some(o)) = (seat.seated, seat.offset_m) {
                person.pos_map_m = [(tr.pos_m[0] + o[0]) as f32, (tr.pos_m[1] + o[1]) as f32];
            }
            match vote.state() {
                Posture::Unknown if seat.seated => person.posture = Posture::Sitting,
                Posture::Unknown => {}
                p => person.posture = p,
            }
            person.mask = masks.state();
            let [x, y] = person.pos_map_m;
            if self.floor.is_some_and(|g| g.cell_of(f64::from(x), f64::from(y)).is_none()) {
                tracing::debug!(x, y, "Placed off the map");
                unplaced(locate::Unplaced::OffMap);
                continue;
            }
            self.last.insert(tr.id, (person.clone(), tr.vel_mps, t_s));
            people.push(person);
        }
        // Tracks the tracker has let go of (ids never come back).
        self.seats.retain(|_, (s, _, _)| t_s - s.last_s <= 5.0);
        self.last.retain(|_, (_, _, t)| t_s - *t <= CARRY_S);
        people
    }

    /// A frame without pose (`--pose-every N`): the tracks seen in the last `CARRY_S`
    /// moved on at their tracked velocity (the Kalman filter's constant-velocity
    /// prediction), everything else as last published; off-map ones are left out.
    pub fn carry(&self, t_s: f64) -> Vec<Person> {
        let mut out: Vec<Person> = self
            .last
            .values()
            .filter(|(_, _, t)| (0.0..=CARRY_S).contains(&(t_s - t)))
            .filter_map(|(p, v, t)| {
                let dt = t_s - t;
                let mut p = p.clone();
                p.pos_map_m = [p.pos_map_m[0] + (v[0] * dt) as f32, p.pos_map_m[1] + (v[1] * dt) as f32];
                let [x, y] = p.pos_map_m;
                let on = self.floor.is_none_or(|g| g.cell_of(f64::from(x), f64::from(y)).is_some());
                on.then_some(p)
            })
            .collect();
        out.sort_by_key(|p| p.track);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crowd_sim::{skeleton, SimPerson};
    use proto::MaskState;
    use site::Site;

    fn cam1() -> (CameraModel, GridGeometry) {
        let site = Site::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt")).expect("site");
        (CameraModel::from_config(&site.config.cameras[0]), site.grid)
    }

    /// The keypoints cam-1 sees of `p`, with a deterministic +-1.5 px wobble per frame.
    fn seen(model: &CameraModel, p: &SimPerson, n: u32) -> [[f32; 3]; 17] {
        let mut k = [[0.0f32; 3]; 17];
        for (j, pt) in skeleton(p).iter().enumerate() {
            let (u, v, _) = model.project(pt).expect("in front of the camera");
            let w = f64::from((n * 7 + j as u32 * 13) % 7) / 2.0 - 1.5;
            k[j] = [(u + w) as f32, (v - w) as f32, 0.9];
        }
        k
    }

    fn person(posture: Posture) -> SimPerson {
        SimPerson {
            id: 1,
            pos_m: [6.0, 5.0],
            facing_rad: std::f64::consts::PI,
            speed_mps: 0.0,
            height_m: 1.7,
            shoulder_m: 0.4,
            hip_m: 0.3,
            posture,
            mask: MaskState::Unknown,
        }
    }

    /// Seated, a person is placed at their seat, not at their feet half a metre ahead, and
    /// stays seated from frame to frame; standing, at their feet.
    #[test]
    fn seated_people_are_placed_on_their_seat() {
        let (model, grid) = cam1();
        for (posture, want) in [(Posture::Sitting, Posture::Sitting), (Posture::Standing, Posture::Standing)] {
            let p = person(posture);
            let mut pipe = Pipeline::new(model.clone()).within(grid);
            for n in 0..30 {
                let k = seen(&model, &p, n);
                let out = pipe.process(f64::from(n) * 0.1, std::iter::once(&k), |why| panic!("unplaced: {why:?}"));
                assert_eq!(out.len(), 1);
                let q = &out[0];
                let err = (f64::from(q.pos_map_m[0]) - p.pos_m[0]).hypot(f64::from(q.pos_map_m[1]) - p.pos_m[1]);
                assert!(err < 0.15, "{posture:?} frame {n}: placed {err:.2} m from the truth");
                assert_eq!(q.posture, want, "frame {n}");
                assert_eq!(q.track, out[0].track);
            }
            // The feet alone would be wrong for the seated person.
            let (feet, hint) = locate::locate(&model, &seen(&model, &p, 0)).expect("placed");
            let off = (feet.pos_m[0] - p.pos_m[0]).hypot(feet.pos_m[1] - p.pos_m[1]);
            assert_eq!(hint.seated, posture == Posture::Sitting);
            assert_eq!(off > 0.3, posture == Posture::Sitting, "feet {off:.2} m from the seat");
        }
    }

    /// Frames without pose carry a walker on at the tracked velocity, for `CARRY_S` only.
    #[test]
    fn frames_without_pose_carry_tracks_briefly() {
        let (model, grid) = cam1();
        let mut pipe = Pipeline::new(model.clone()).within(grid);
        let mut p = person(Posture::Walking);
        p.facing_rad = 0.0;
        for n in 0..20 {
            p.pos_m = [4.0 + 0.12 * f64::from(n), 5.0];
            pipe.process(f64::from(n) * 0.1, std::iter::once(&seen(&model, &p, n)), |_| {});
        }
        let last_s = 1.9;
        let carried = pipe.carry(last_s + 0.3);
        assert_eq!(carried.len(), 1);
        let x = f64::from(carried[0].pos_map_m[0]);
        let want = p.pos_m[0] + 1.2 * 0.3;
        assert!((x - want).abs() < 0.15, "carried to x {x:.2}, walker would be at {want:.2}");
        assert!(pipe.carry(last_s + CARRY_S + 0.1).is_empty(), "a track is carried for CARRY_S only");
    }

    /// Someone the calibration places off the site's map is not published, and is counted.
    #[test]
    fn people_off_the_map_are_dropped_and_counted() {
        let (model, grid) = cam1();
        let mut p = person(Posture::Standing);
        p.pos_m = [-0.5, 5.0];
        let mut pipe = Pipeline::new(model.clone()).within(grid);
        let mut why = Vec::new();
        let out = pipe.process(0.0, std::iter::once(&seen(&model, &p, 0)), |w| why.push(w));
        assert!(out.is_empty());
        assert_eq!(why, vec![locate::Unplaced::OffMap]);
    }
}
