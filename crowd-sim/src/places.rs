//! The places the crowd uses (doors, stall queues, seats), checked against the floor once.

use site::SimConfig;

use nav::{dist, NavGrid};

/// Queue slots are this far apart along the site's `queue_dir`.
pub const QUEUE_GAP_M: f64 = 0.7;
/// A queue holds at most this many people (counting those on their way to it).
const MAX_QUEUE: usize = 5;
/// A person walks to the free point this far outward from a chair, then steps onto it.
const APPROACH_M: f64 = 0.45;
/// Sideways shifts of an approach point tried when straight out is blocked.
const APPROACH_SHIFTS_M: [f64; 7] = [0.0, 0.1, -0.1, 0.2, -0.2, 0.3, -0.3];
/// A served person first steps this far sideways out of the queue line.
const STEP_ASIDE_M: f64 = 0.6;
/// Random destinations keep this far from queue lines, seats' approach points and doors.
const KEEP_CLEAR_M: f64 = 0.6;

pub(crate) struct Places {
    pub entrances: Vec<[f64; 2]>,
    pub stalls: Vec<Stall>,
    pub seats: Vec<SeatSpot>,
    /// Unit vector from a service point down its queue.
    pub queue_dir: [f64; 2],
    /// Facing towards the counters, opposite `queue_dir`.
    pub counter_facing: f64,
}

pub(crate) struct Stall {
    pub service: [f64; 2],
    /// How many queue slots are standable floor (at most `MAX_QUEUE`).
    pub slots: usize,
    /// Ids of the people in the queue, in the order they reached it.
    pub queue: Vec<u64>,
    /// People walking to the queue. They take their rank when they get there, so
    /// nobody has to squeeze past a faster walker who arrived first.
    pub coming: usize,
}

impl Stall {
    pub fn full(&self) -> bool {
        self.queue.len() + self.coming >= self.slots
    }
}

pub(crate) struct SeatSpot {
    pub seat: [f64; 2],
    pub facing: f64,
    /// The free floor point a person walks to before stepping onto the seat.
    pub approach: [f64; 2],
    pub taken: Option<u64>,
}

impl Places {
    /// The site's places that a body can actually use; the rest are dropped, since a
    /// point nobody can stand on would leave walkers stuck. Also keeps `nav`'s random
    /// destinations out of queues, doorways and seats' approaches.
    pub fn new(cfg: &SimConfig, nav: &mut NavGrid) -> Places {
        let qn = cfg.queue_dir[0].hypot(cfg.queue_dir[1]);
        let queue_dir = if qn > 1e-9 { [cfg.queue_dir[0] / qn, cfg.queue_dir[1] / qn] } else { [0.0, -1.0] };
        let entrances: Vec<[f64; 2]> = cfg.entrances.iter().copied().filter(|&e| nav.can_stand(e)).collect();
        let stalls: Vec<Stall> = cfg
            .stalls
            .iter()
            .map(|&service| Stall {
                service,
                slots: (0..MAX_QUEUE).take_while(|&k| nav.can_stand(slot_at(service, queue_dir, k))).count(),
                queue: Vec::new(),
                coming: 0,
            })
            .filter(|s| s.slots > 0)
            .collect();
        let seats: Vec<SeatSpot> = cfg
            .seats
            .iter()
            .filter_map(|s| {
                let (sin, cos) = s.2.sin_cos();
                // Some chairs stand close to something else (the pillar): step a little
                // farther out, or a little to the side.
                APPROACH_SHIFTS_M
                    .iter()
                    .flat_map(|&l| (0..4).map(move |k| (APPROACH_M + 0.05 * f64::from(k), l)))
                    .map(|(r, l)| [s.0 - cos * r - sin * l, s.1 - sin * r + cos * l])
                    .find(|&a| nav.can_stand(a))
                    .map(|approach| SeatSpot { seat: [s.0, s.1], facing: s.2, approach, taken: None })
            })
            .collect();
        let mut keep_clear = entrances.clone();
        for s in &stalls {
            keep_clear.extend((0..s.slots).map(|k| slot_at(s.service, queue_dir, k)));
        }
        keep_clear.extend(seats.iter().map(|s| s.approach));
        nav.restrict_floor(|p| keep_clear.iter().all(|&q| dist(p, q) >= KEEP_CLEAR_M));
        Places { entrances, stalls, seats, queue_dir, counter_facing: (-queue_dir[1]).atan2(-queue_dir[0]) }
    }

    /// Where the person of `rank` (0 = being served) stands in stall `s`'s queue.
    pub fn slot(&self, s: usize, rank: usize) -> [f64; 2] {
        slot_at(self.stalls[s].service, self.queue_dir, rank)
    }

    /// Where someone joining stall `s`'s queue now will stand once everyone on their
    /// way there has arrived.
    pub fn far_tail(&self, s: usize) -> [f64; 2] {
        self.slot(s, self.stalls[s].queue.len() + self.stalls[s].coming)
    }

    /// Where someone reaching stall `s`'s queue now stands.
    pub fn tail(&self, s: usize) -> [f64; 2] {
        self.slot(s, self.stalls[s].queue.len())
    }

    pub fn free_seats(&self) -> Vec<usize> {
        (0..self.seats.len()).filter(|&k| self.seats[k].taken.is_none()).collect()
    }

    /// A path from stall `s`'s service point to `to` that first steps sideways out of the
    /// line (on the side `to` lies), rather than walking back through the queue.
    pub fn path_out_of_queue(&self, nav: &NavGrid, from: [f64; 2], s: usize, to: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        let q = self.queue_dir;
        let side = [-q[1], q[0]];
        let towards = (to[0] - from[0]) * side[0] + (to[1] - from[1]) * side[1];
        let first = if towards >= 0.0 { 1.0 } else { -1.0 };
        let service = self.stalls[s].service;
        for k in [first, -first] {
            let aside = [service[0] + side[0] * k * STEP_ASIDE_M, service[1] + side[1] * k * STEP_ASIDE_M];
            if !nav.can_stand(aside) {
                continue;
            }
            if let Some(rest) = nav.plan(aside, to) {
                let mut path = vec![aside];
                path.extend(rest);
                return Some(path);
            }
        }
        nav.plan(from, to)
    }
}

fn slot_at(service: [f64; 2], dir: [f64; 2], rank: usize) -> [f64; 2] {
    let r = QUEUE_GAP_M * rank as f64;
    [service[0] + dir[0] * r, service[1] + dir[1] * r]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_food_courts_places_are_all_usable() {
        let site = crate::tests::foodcourt();
        let mut nav = NavGrid::new(&site.map, nav::PERSON_PLAN_CLEARANCE_M, nav::PERSON_STEP_CLEARANCE_M);
        let places = Places::new(&site.config.sim, &mut nav);
        assert_eq!(places.entrances.len(), 2);
        assert_eq!(places.seats.len(), 48);
        // The chair beside the pillar is approached a little from the side.
        let by_pillar = places.seats.iter().filter(|s| s.seat == [13.55, 5.0]);
        assert!(by_pillar.map(|s| s.approach).all(|a| a[1] != 5.0));
        let slots: Vec<usize> = places.stalls.iter().map(|s| s.slots).collect();
        assert_eq!(slots, [5; 5]);
        assert!((places.counter_facing - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // The second slot of the first stall is 0.7 m south of its service point.
        let s = places.slot(0, 1);
        assert!((s[0] - 1.8).abs() < 1e-12 && (s[1] - 9.9).abs() < 1e-12, "{s:?}");
        for seat in &places.seats {
            // The approach point is outward from the chair, opposite its facing.
            let out = [seat.approach[0] - seat.seat[0], seat.approach[1] - seat.seat[1]];
            let along = out[0] * seat.facing.cos() + out[1] * seat.facing.sin();
            assert!((-0.6..=-0.45 + 1e-9).contains(&along), "{along}");
            let aside = out[1] * seat.facing.cos() - out[0] * seat.facing.sin();
            assert!(aside.abs() <= 0.3 + 1e-9, "{aside}");
            assert!(!nav.can_stand(seat.seat), "a seat is on a chair");
        }
        let path = places.path_out_of_queue(&nav, places.slot(2, 0), 2, [9.6, 1.4]).expect("a way out");
        assert!((path[0][0] - 8.4).abs() < 1e-12 && (path[0][1] - 10.6).abs() < 1e-12, "{path:?}");
    }
}
