//! The crowd scenario: Poisson arrivals, stall queues, seats, lingering and leaving.

use proto::Posture;
use rand_chacha::ChaCha8Rng;
use site::SimConfig;

use crate::nav::{dist, NavGrid};
use crate::person::{Body, SimPerson};
use crate::random;
use crate::steer::{step_towards, Manners, MIN_SEPARATION_M};
use crate::world::DT_S;

/// No arrivals are let in while this many people are present.
pub const MAX_PEOPLE: usize = 80;
/// Queue slots are this far apart along the site's `queue_dir`.
pub const QUEUE_GAP_M: f64 = 0.7;
/// A queue holds at most this many people (counting those on their way to it).
const MAX_QUEUE: usize = 5;
/// A person walks to the free point this far outward from a chair, then steps onto it.
const APPROACH_M: f64 = 0.45;
/// Share of arrivals who come to eat; the rest walk through or stand around.
const STALL_SHARE: f64 = 0.7;
const SERVE_S: (f64, f64) = (20.0, 60.0);
const SPEED_MPS: (f64, f64) = (1.0, 1.4);
/// How long people who stand around (rather than walk through) stay.
const LINGER_S: (f64, f64) = (10.0, 90.0);
/// How long people who found no seat eat standing.
const NO_SEAT_S: (f64, f64) = (30.0, 120.0);
/// An intermediate waypoint counts as reached this close.
const WAYPOINT_M: f64 = 0.1;
/// A person who has hardly moved for this long plans again from where they are.
const REPLAN_AFTER_S: f64 = 1.5;
/// A person stuck this long squeezes past others for `GHOST_FOR_S`, so nobody waits forever.
const GHOST_AFTER_S: f64 = 4.0;
const GHOST_FOR_S: f64 = 2.0;
/// A served person first steps this far sideways out of the queue line.
const STEP_ASIDE_M: f64 = 0.6;
/// People leaving are gone once this close to the entrance.
const OUT_OF_DOOR_M: f64 = 0.4;
/// Random destinations keep this far from queue lines, seats' approach points and doors.
const KEEP_CLEAR_M: f64 = 0.6;
/// Stands in for a seated person's position in the list of people on their feet.
const FAR: [f64; 2] = [1e9, 1e9];
/// A queueing person this close to their slot stands on it.
const AT_SLOT_M: f64 = 0.03;

/// Counts of what the people present are doing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Census {
    pub present: usize,
    pub seated: usize,
    /// Standing in (or moving up) a stall queue, or being served.
    pub queueing: usize,
    pub walking: usize,
}

pub(crate) struct Crowd {
    nav: NavGrid,
    entrances: Vec<[f64; 2]>,
    stalls: Vec<Stall>,
    seats: Vec<SeatSpot>,
    queue_dir: [f64; 2],
    /// Facing towards the counters, opposite `queue_dir`.
    counter_facing: f64,
    mean_gap_s: f64,
    sit_mean_s: f64,
    mask_share: f64,
    next_arrival_s: f64,
    next_id: u64,
    /// Parallel to the world's people, same order.
    agents: Vec<Agent>,
}

struct Stall {
    service: [f64; 2],
    /// How many queue slots are standable floor (at most `MAX_QUEUE`).
    slots: usize,
    /// Ids in queue order, including people still walking to the queue.
    queue: Vec<u64>,
}

struct SeatSpot {
    seat: [f64; 2],
    facing: f64,
    approach: [f64; 2],
    taken: Option<u64>,
}

struct Agent {
    pref_speed: f64,
    entrance: usize,
    /// How long the person has hardly moved while meaning to.
    stuck_s: f64,
    replanned: bool,
    /// Remaining time the person may ignore others' personal space.
    ghost_s: f64,
    activity: Activity,
}

enum Activity {
    Walk {
        path: Vec<[f64; 2]>,
        next: usize,
        goal: Goal,
    },
    Queue {
        stall: usize,
        served_until: Option<f64>,
    },
    Sit {
        seat: usize,
        until_s: f64,
    },
    /// Standing still, then leaving by another entrance if `through`.
    Wait {
        until_s: f64,
        through: bool,
    },
}

#[derive(Debug, Clone, Copy)]
enum Goal {
    Queue(usize),
    Seat(usize),
    Linger { wait_s: f64 },
    Leave,
}

/// What became of a person after their step.
enum Fate {
    Stays(Activity),
    Leaves,
}

impl Crowd {
    pub fn new(map: &site::OccupancyMap, cfg: &SimConfig, rng: &mut ChaCha8Rng) -> Crowd {
        let mut nav = NavGrid::new(map);
        let qn = cfg.queue_dir[0].hypot(cfg.queue_dir[1]);
        let queue_dir = if qn > 1e-9 {
            [cfg.queue_dir[0] / qn, cfg.queue_dir[1] / qn]
        } else {
            [0.0, -1.0]
        };
        // Points nobody can stand on would leave walkers stuck, so they are dropped here.
        let entrances: Vec<[f64; 2]> = cfg
            .entrances
            .iter()
            .copied()
            .filter(|&e| nav.can_stand(e))
            .collect();
        let stalls = cfg
            .stalls
            .iter()
            .map(|&service| {
                let slots = (0..MAX_QUEUE)
                    .take_while(|&k| nav.can_stand(slot_at(service, queue_dir, k)))
                    .count();
                Stall {
                    service,
                    slots,
                    queue: Vec::new(),
                }
            })
            .filter(|s| s.slots > 0)
            .collect();
        let seats = cfg
            .seats
            .iter()
            .filter_map(|s| {
                let (c, si) = (s.2.cos(), s.2.sin());
                // Some chairs stand close to something else; step a little farther out.
                (0..4)
                    .map(|k| APPROACH_M + 0.05 * f64::from(k))
                    .map(|r| [s.0 - c * r, s.1 - si * r])
                    .find(|&a| nav.can_stand(a))
                    .map(|approach| SeatSpot {
                        seat: [s.0, s.1],
                        facing: s.2,
                        approach,
                        taken: None,
                    })
            })
            .collect();
        // People standing around should not stand in a queue, a doorway or a seat's way.
        let mut keep_clear: Vec<[f64; 2]> = entrances.clone();
        for s in &stalls {
            keep_clear.extend((0..s.slots).map(|k| slot_at(s.service, queue_dir, k)));
        }
        keep_clear.extend(seats.iter().map(|s: &SeatSpot| s.approach));
        nav.restrict_floor(|p| keep_clear.iter().all(|&q| dist(p, q) >= KEEP_CLEAR_M));
        let mean_gap_s = if cfg.arrivals_per_min > 0.0 && !entrances.is_empty() {
            60.0 / cfg.arrivals_per_min
        } else {
            f64::INFINITY
        };
        let next_arrival_s = if mean_gap_s.is_finite() {
            random::exponential(rng, mean_gap_s)
        } else {
            f64::INFINITY
        };
        Crowd {
            nav,
            entrances,
            stalls,
            seats,
            queue_dir,
            counter_facing: (-queue_dir[1]).atan2(-queue_dir[0]),
            mean_gap_s,
            sit_mean_s: cfg.sit_min.max(0.0) * 60.0,
            mask_share: cfg.mask_share,
            next_arrival_s,
            next_id: 1,
            agents: Vec::new(),
        }
    }

    /// How many people have entered so far.
    pub fn people_total(&self) -> u64 {
        self.next_id - 1
    }

    pub fn census(&self, people: &[SimPerson]) -> Census {
        let mut c = Census {
            present: people.len(),
            ..Census::default()
        };
        for (p, a) in people.iter().zip(&self.agents) {
            match (&a.activity, p.posture) {
                (Activity::Sit { .. }, _) => c.seated += 1,
                (Activity::Queue { .. }, _) => c.queueing += 1,
                (_, Posture::Walking) => c.walking += 1,
                _ => {}
            }
        }
        c
    }

    /// Advances everyone to time `now_s` (the end of this step).
    pub fn step(&mut self, people: &mut Vec<SimPerson>, now_s: f64, rng: &mut ChaCha8Rng) {
        while self.next_arrival_s <= now_s {
            // Someone in every doorway holds the arrival back to the next step.
            if people.len() < MAX_PEOPLE && !self.arrive(people, rng) {
                break;
            }
            self.next_arrival_s += random::exponential(rng, self.mean_gap_s);
        }
        // Positions are updated in place, person by person in id order, so that two
        // people can never step into the same gap at once.
        let mut on_feet: Vec<[f64; 2]> = people.iter().map(feet).collect();
        let mut agents = std::mem::take(&mut self.agents);
        let mut leaving = Vec::new();
        for (k, (p, a)) in people.iter_mut().zip(agents.iter_mut()).enumerate() {
            let activity = std::mem::replace(
                &mut a.activity,
                Activity::Wait {
                    until_s: 0.0,
                    through: false,
                },
            );
            match self.update(p, a, activity, &on_feet, now_s, rng) {
                Fate::Stays(next) => a.activity = next,
                Fate::Leaves => leaving.push(k),
            }
            on_feet[k] = feet(p);
        }
        for &k in leaving.iter().rev() {
            people.remove(k);
            agents.remove(k);
        }
        self.agents = agents;
    }

    /// Lets one person in; `false` if every entrance has someone standing in it.
    fn arrive(&mut self, people: &mut Vec<SimPerson>, rng: &mut ChaCha8Rng) -> bool {
        let n = self.entrances.len();
        let first = random::index(rng, n);
        let free = |e: &usize| {
            let at = self.entrances[*e];
            people
                .iter()
                .all(|p| p.posture == Posture::Sitting || dist(p.pos_m, at) >= MIN_SEPARATION_M)
        };
        let Some(entrance) = (0..n).map(|k| (first + k) % n).find(free) else {
            return false;
        };
        let start = self.entrances[entrance];
        let body = Body::draw(rng, self.mask_share);
        let pref_speed = random::uniform(rng, SPEED_MPS.0, SPEED_MPS.1);
        let id = self.next_id;
        let mut plan = None;
        if !self.stalls.is_empty() && random::chance(rng, STALL_SHARE) {
            let mut s = random::index(rng, self.stalls.len());
            if self.queue_full(s) {
                // A full queue sends people to the shortest one instead.
                s = (0..self.stalls.len())
                    .min_by_key(|&k| self.stalls[k].queue.len())
                    .unwrap_or(s);
            }
            if !self.queue_full(s) {
                let slot = self.slot(s, self.stalls[s].queue.len());
                if let Some(path) = self.nav.plan(start, slot) {
                    self.stalls[s].queue.push(id);
                    plan = Some((path, Goal::Queue(s)));
                }
            }
        }
        if plan.is_none() {
            let wait_s = if random::chance(rng, 0.5) {
                0.0
            } else {
                random::uniform(rng, LINGER_S.0, LINGER_S.1)
            };
            plan = self
                .nav
                .random_floor(rng)
                .and_then(|to| self.nav.plan(start, to))
                .map(|path| (path, Goal::Linger { wait_s }));
        }
        let Some((path, goal)) = plan else {
            return true;
        };
        self.next_id += 1;
        let facing = path
            .first()
            .map_or(0.0, |q| (q[1] - start[1]).atan2(q[0] - start[0]));
        let mut person = body.person(id, start, facing);
        person.posture = Posture::Walking;
        people.push(person);
        self.agents.push(Agent {
            pref_speed,
            entrance,
            stuck_s: 0.0,
            replanned: false,
            ghost_s: 0.0,
            activity: Activity::Walk {
                path,
                next: 0,
                goal,
            },
        });
        true
    }

    fn update(
        &mut self,
        p: &mut SimPerson,
        a: &mut Agent,
        activity: Activity,
        on_feet: &[[f64; 2]],
        now_s: f64,
        rng: &mut ChaCha8Rng,
    ) -> Fate {
        match activity {
            Activity::Walk {
                mut path,
                mut next,
                goal,
            } => {
                let Some(&target) = path.get(next) else {
                    return self.reach(p, a, goal, now_s, rng);
                };
                let last = next + 1 == path.len();
                self.walk(p, a, target, on_feet, Manners::Dodge);
                let d = dist(p.pos_m, target);
                let arrived = match goal {
                    _ if !last => d < WAYPOINT_M,
                    Goal::Leave => d < OUT_OF_DOOR_M,
                    _ => d < 1e-6,
                };
                if arrived {
                    next += 1;
                }
                if next == path.len() {
                    return self.reach(p, a, goal, now_s, rng);
                }
                if a.stuck_s > REPLAN_AFTER_S && !a.replanned {
                    a.replanned = true;
                    if let Some(end) = path.last().copied() {
                        if let Some(fresh) = self.nav.plan(p.pos_m, end) {
                            path = fresh;
                            next = 0;
                        }
                    }
                }
                Fate::Stays(Activity::Walk { path, next, goal })
            }
            Activity::Queue {
                stall,
                served_until,
            } => {
                let rank = self.stalls[stall]
                    .queue
                    .iter()
                    .position(|&id| id == p.id)
                    .unwrap_or(0);
                let slot = self.slot(stall, rank);
                if dist(p.pos_m, slot) > AT_SLOT_M {
                    self.walk(p, a, slot, on_feet, Manners::Follow);
                    p.facing_rad = self.counter_facing;
                    return Fate::Stays(Activity::Queue {
                        stall,
                        served_until,
                    });
                }
                stand(p, slot, self.counter_facing);
                match served_until {
                    _ if rank > 0 => Fate::Stays(Activity::Queue {
                        stall,
                        served_until,
                    }),
                    None => Fate::Stays(Activity::Queue {
                        stall,
                        served_until: Some(now_s + random::uniform(rng, SERVE_S.0, SERVE_S.1)),
                    }),
                    Some(t) if now_s < t => Fate::Stays(Activity::Queue {
                        stall,
                        served_until,
                    }),
                    Some(_) => {
                        self.stalls[stall].queue.retain(|&id| id != p.id);
                        self.to_seat(p, a, stall, rng)
                    }
                }
            }
            Activity::Sit { seat, until_s } if now_s < until_s => {
                Fate::Stays(Activity::Sit { seat, until_s })
            }
            Activity::Sit { seat, .. } => {
                let spot = &mut self.seats[seat];
                spot.taken = None;
                let (approach, facing) = (spot.approach, spot.facing);
                stand(p, approach, facing + std::f64::consts::PI);
                self.leave(p, a, false, rng)
            }
            Activity::Wait { until_s, through } if now_s < until_s => {
                Fate::Stays(Activity::Wait { until_s, through })
            }
            Activity::Wait { through, .. } => self.leave(p, a, through, rng),
        }
    }

    /// One step towards `target`, setting posture and facing, and keeping count of how
    /// long the person has been stuck.
    fn walk(
        &self,
        p: &mut SimPerson,
        a: &mut Agent,
        target: [f64; 2],
        on_feet: &[[f64; 2]],
        manners: Manners,
    ) {
        let max_step = a.pref_speed * DT_S;
        let ghost = a.ghost_s > 0.0;
        let new = step_towards(&self.nav, p.pos_m, target, max_step, on_feet, manners, ghost);
        let moved = dist(new, p.pos_m);
        a.ghost_s = (a.ghost_s - DT_S).max(0.0);
        if moved < 0.05 * max_step.min(dist(p.pos_m, target)) {
            a.stuck_s += DT_S;
            if a.stuck_s > GHOST_AFTER_S {
                a.ghost_s = GHOST_FOR_S;
                a.stuck_s = 0.0;
            }
        } else {
            a.stuck_s = 0.0;
            a.replanned = false;
        }
        if moved > 1e-6 {
            p.facing_rad = (new[1] - p.pos_m[1]).atan2(new[0] - p.pos_m[0]);
            p.posture = Posture::Walking;
        } else {
            p.posture = Posture::Standing;
        }
        p.pos_m = new;
        p.speed_mps = moved / DT_S;
    }

    /// The end of a walk.
    fn reach(
        &mut self,
        p: &mut SimPerson,
        a: &mut Agent,
        goal: Goal,
        now_s: f64,
        rng: &mut ChaCha8Rng,
    ) -> Fate {
        match goal {
            Goal::Queue(stall) => Fate::Stays(Activity::Queue {
                stall,
                served_until: None,
            }),
            Goal::Seat(seat) => {
                let spot = &self.seats[seat];
                p.pos_m = spot.seat;
                p.facing_rad = spot.facing;
                p.speed_mps = 0.0;
                p.posture = Posture::Sitting;
                let until_s = now_s + random::exponential(rng, self.sit_mean_s);
                Fate::Stays(Activity::Sit { seat, until_s })
            }
            Goal::Linger { wait_s } if wait_s > 0.0 => {
                stand(p, p.pos_m, p.facing_rad);
                Fate::Stays(Activity::Wait {
                    until_s: now_s + wait_s,
                    through: false,
                })
            }
            Goal::Linger { .. } => self.leave(p, a, true, rng),
            Goal::Leave => Fate::Leaves,
        }
    }

    /// Served: off to a free seat, or, with none, to eat standing somewhere.
    fn to_seat(
        &mut self,
        p: &mut SimPerson,
        a: &mut Agent,
        stall: usize,
        rng: &mut ChaCha8Rng,
    ) -> Fate {
        let free: Vec<usize> = (0..self.seats.len())
            .filter(|&k| self.seats[k].taken.is_none())
            .collect();
        if !free.is_empty() {
            let seat = free[random::index(rng, free.len())];
            if let Some(path) = self.leave_queue(p.pos_m, stall, self.seats[seat].approach) {
                self.seats[seat].taken = Some(p.id);
                return Fate::Stays(Activity::Walk {
                    path,
                    next: 0,
                    goal: Goal::Seat(seat),
                });
            }
        }
        let wait_s = random::uniform(rng, NO_SEAT_S.0, NO_SEAT_S.1);
        let path = self
            .nav
            .random_floor(rng)
            .and_then(|to| self.leave_queue(p.pos_m, stall, to));
        match path {
            Some(path) => Fate::Stays(Activity::Walk {
                path,
                next: 0,
                goal: Goal::Linger { wait_s },
            }),
            None => self.leave(p, a, false, rng),
        }
    }

    /// A path from the service point to `to` that first steps sideways out of the line
    /// (on the side `to` lies), rather than walking back through the people queueing.
    fn leave_queue(&self, from: [f64; 2], stall: usize, to: [f64; 2]) -> Option<Vec<[f64; 2]>> {
        let q = self.queue_dir;
        let side = [-q[1], q[0]];
        let towards = (to[0] - from[0]) * side[0] + (to[1] - from[1]) * side[1];
        let first = if towards >= 0.0 { 1.0 } else { -1.0 };
        let service = self.stalls[stall].service;
        for s in [first, -first] {
            let aside = [
                service[0] + side[0] * s * STEP_ASIDE_M,
                service[1] + side[1] * s * STEP_ASIDE_M,
            ];
            if !self.nav.can_stand(aside) {
                continue;
            }
            if let Some(rest) = self.nav.plan(aside, to) {
                let mut path = vec![aside];
                path.extend(rest);
                return Some(path);
            }
        }
        self.nav.plan(from, to)
    }

    /// Heads for an entrance (another one than they came by, if `through` and possible).
    fn leave(&self, p: &SimPerson, a: &Agent, through: bool, rng: &mut ChaCha8Rng) -> Fate {
        let n = self.entrances.len();
        let e = if through && n > 1 {
            (a.entrance + 1 + random::index(rng, n - 1)) % n
        } else {
            random::index(rng, n)
        };
        match self.nav.plan(p.pos_m, self.entrances[e]) {
            Some(path) => Fate::Stays(Activity::Walk {
                path,
                next: 0,
                goal: Goal::Leave,
            }),
            // Unreachable exits do not exist on a sane site; leaving at once beats a
            // person stuck forever.
            None => Fate::Leaves,
        }
    }

    fn queue_full(&self, s: usize) -> bool {
        self.stalls[s].queue.len() >= self.stalls[s].slots
    }

    fn slot(&self, s: usize, rank: usize) -> [f64; 2] {
        slot_at(self.stalls[s].service, self.queue_dir, rank)
    }
}

fn slot_at(service: [f64; 2], dir: [f64; 2], rank: usize) -> [f64; 2] {
    let r = QUEUE_GAP_M * rank as f64;
    [service[0] + dir[0] * r, service[1] + dir[1] * r]
}

/// Where a person counts as being on their feet, for others keeping their distance.
fn feet(p: &SimPerson) -> [f64; 2] {
    if p.posture == Posture::Sitting {
        FAR
    } else {
        p.pos_m
    }
}

fn stand(p: &mut SimPerson, at: [f64; 2], facing: f64) {
    p.pos_m = at;
    p.facing_rad = facing;
    p.speed_mps = 0.0;
    p.posture = Posture::Standing;
}
