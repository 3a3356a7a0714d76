//! The crowd scenario: Poisson arrivals, stall queues, seats, lingering and leaving.

use crate::random::RandomFloor;
use proto::Posture;
use rand_chacha::ChaCha8Rng;
use site::SimConfig;

use crate::person::{Body, SimPerson};
use crate::places::Places;
use crate::random;
use crate::steer::{step_towards, Manners, MIN_SEPARATION_M};
use crate::world::DT_S;
use nav::{dist, NavGrid};

/// No arrivals are let in while this many people are present.
pub const MAX_PEOPLE: usize = 80;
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
/// People leaving are gone once this close to the entrance.
const OUT_OF_DOOR_M: f64 = 0.4;
/// Someone walking to a queue joins it once this close to its end.
const JOIN_M: f64 = 1.0;
/// A queueing person this close to their slot stands on it.
const AT_SLOT_M: f64 = 0.03;
/// Moving this far counts as getting somewhere; dithering on the spot does not.
const PROGRESS_M: f64 = 0.3;
/// A person who has got nowhere for this long plans again from where they are.
const REPLAN_AFTER_S: f64 = 2.0;
/// A person who has got nowhere for this long squeezes past others for `GHOST_FOR_S`,
/// so no crowd can deadlock.
const GHOST_AFTER_S: f64 = 4.0;
const GHOST_FOR_S: f64 = 2.0;
/// Stands in for a seated person's position in the list of people on their feet.
const FAR: [f64; 2] = [1e9, 1e9];

/// Counts of what the people present are doing.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Census {
    pub present: usize,
    pub seated: usize,
    /// In a stall queue (standing or moving up) or being served.
    pub queueing: usize,
    /// Posture `Walking`, queueing people excepted.
    pub walking: usize,
}

pub(crate) struct Crowd {
    nav: NavGrid,
    places: Places,
    mean_gap_s: f64,
    sit_mean_s: f64,
    mask_share: f64,
    next_arrival_s: f64,
    next_id: u64,
    /// Parallel to the world's people, same order.
    agents: Vec<Agent>,
}

struct Agent {
    pref_speed: f64,
    entrance: usize,
    progress: Progress,
    activity: Activity,
}

/// Whether a person on the move is getting anywhere.
#[derive(Default)]
struct Progress {
    anchor: [f64; 2],
    last_step_s: f64,
    stalled_s: f64,
    replanned: bool,
    /// Remaining time the person may ignore others' personal space.
    ghost_s: f64,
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

fn walk_to(path: Vec<[f64; 2]>, goal: Goal) -> Fate {
    Fate::Stays(Activity::Walk { path, next: 0, goal })
}

impl Crowd {
    pub fn new(map: &site::OccupancyMap, cfg: &SimConfig, rng: &mut ChaCha8Rng) -> Crowd {
        let mut nav = NavGrid::new(map, nav::PERSON_PLAN_CLEARANCE_M, nav::PERSON_STEP_CLEARANCE_M);
        let places = Places::new(cfg, &mut nav);
        let mean_gap_s = if cfg.arrivals_per_min > 0.0 && !places.entrances.is_empty() {
            60.0 / cfg.arrivals_per_min
        } else {
            f64::INFINITY
        };
        let next_arrival_s = if mean_gap_s.is_finite() { random::exponential(rng, mean_gap_s) } else { f64::INFINITY };
        Crowd {
            nav,
            places,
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
        let mut c = Census { present: people.len(), ..Census::default() };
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
            let placeholder = Activity::Wait { until_s: 0.0, through: false };
            let activity = std::mem::replace(&mut a.activity, placeholder);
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
        let doors = &self.places.entrances;
        let first = random::index(rng, doors.len());
        let clear = |e: &usize| {
            people.iter().all(|p| p.posture == Posture::Sitting || dist(p.pos_m, doors[*e]) >= MIN_SEPARATION_M)
        };
        let Some(entrance) = (0..doors.len()).map(|k| (first + k) % doors.len()).find(clear) else {
            return false;
        };
        let start = doors[entrance];
        let body = Body::draw(rng, self.mask_share);
        let pref_speed = random::uniform(rng, SPEED_MPS.0, SPEED_MPS.1);
        let mut plan = None;
        let stalls = &self.places.stalls;
        if !stalls.is_empty() && random::chance(rng, STALL_SHARE) {
            let mut s = random::index(rng, stalls.len());
            if stalls[s].full() {
                // A full queue sends people to the shortest one instead.
                s = (0..stalls.len()).min_by_key(|&k| stalls[k].queue.len() + stalls[k].coming).unwrap_or(s);
            }
            if !stalls[s].full() {
                if let Some(path) = self.nav.plan(start, self.places.far_tail(s)) {
                    self.places.stalls[s].coming += 1;
                    plan = Some((path, Goal::Queue(s)));
                }
            }
        }
        if plan.is_none() {
            let wait_s = if random::chance(rng, 0.5) { 0.0 } else { random::uniform(rng, LINGER_S.0, LINGER_S.1) };
            plan = self
                .nav
                .random_floor_with(rng)
                .and_then(|to| self.nav.plan(start, to))
                .map(|path| (path, Goal::Linger { wait_s }));
        }
        let Some((path, goal)) = plan else {
            return true;
        };
        let facing = path.first().map_or(0.0, |q| (q[1] - start[1]).atan2(q[0] - start[0]));
        let mut person = body.person(self.next_id, start, facing);
        self.next_id += 1;
        person.posture = Posture::Walking;
        people.push(person);
        self.agents.push(Agent {
            pref_speed,
            entrance,
            progress: Progress::default(),
            activity: Activity::Walk { path, next: 0, goal },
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
            Activity::Walk { mut path, mut next, goal } => {
                let Some(&target) = path.get(next) else {
                    return self.reach(p, a, goal, now_s, rng);
                };
                let last = next + 1 == path.len();
                self.walk(p, a, target, on_feet, Manners::Dodge, now_s);
                let d = dist(p.pos_m, target);
                let arrived = match goal {
                    Goal::Queue(s) if dist(p.pos_m, self.places.tail(s)) < JOIN_M => {
                        return self.reach(p, a, goal, now_s, rng);
                    }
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
                if a.progress.stalled_s > REPLAN_AFTER_S && !a.progress.replanned {
                    a.progress.replanned = true;
                    let end = path.last().copied().unwrap_or(target);
                    if let Some(fresh) = self.nav.plan(p.pos_m, end) {
                        path = fresh;
                        next = 0;
                    }
                }
                Fate::Stays(Activity::Walk { path, next, goal })
            }
            Activity::Queue { stall, served_until } => {
                let queue = &self.places.stalls[stall].queue;
                let rank = queue.iter().position(|&id| id == p.id).unwrap_or(0);
                let slot = self.places.slot(stall, rank);
                let facing = self.places.counter_facing;
                let stays = |served_until| Fate::Stays(Activity::Queue { stall, served_until });
                if dist(p.pos_m, slot) > AT_SLOT_M {
                    self.walk(p, a, slot, on_feet, Manners::Follow, now_s);
                    p.facing_rad = facing;
                    return stays(served_until);
                }
                stand(p, slot, facing);
                match served_until {
                    _ if rank > 0 => stays(served_until),
                    None => stays(Some(now_s + random::uniform(rng, SERVE_S.0, SERVE_S.1))),
                    Some(t) if now_s < t => stays(served_until),
                    Some(_) => {
                        self.places.stalls[stall].queue.retain(|&id| id != p.id);
                        self.head_for_seat(p, a, stall, rng)
                    }
                }
            }
            Activity::Sit { seat, until_s } if now_s < until_s => Fate::Stays(Activity::Sit { seat, until_s }),
            Activity::Sit { seat, .. } => {
                let spot = &mut self.places.seats[seat];
                spot.taken = None;
                let (approach, facing) = (spot.approach, spot.facing);
                stand(p, approach, wrap(facing + std::f64::consts::PI));
                self.leave(p, a, false, rng)
            }
            Activity::Wait { until_s, through } if now_s < until_s => Fate::Stays(Activity::Wait { until_s, through }),
            Activity::Wait { through, .. } => self.leave(p, a, through, rng),
        }
    }

    /// One step towards `target`, setting posture and facing, and keeping track of
    /// whether the person is getting anywhere.
    fn walk(
        &self,
        p: &mut SimPerson,
        a: &mut Agent,
        target: [f64; 2],
        on_feet: &[[f64; 2]],
        manners: Manners,
        now_s: f64,
    ) {
        let g = &mut a.progress;
        if now_s - g.last_step_s > 1.5 * DT_S {
            // A fresh start after standing or sitting.
            *g = Progress { anchor: p.pos_m, ..Progress::default() };
        }
        g.last_step_s = now_s;
        let max_step = a.pref_speed * DT_S;
        let ghost = g.ghost_s > 0.0;
        let new = step_towards(&self.nav, p.pos_m, target, max_step, on_feet, manners, ghost);
        g.ghost_s = (g.ghost_s - DT_S).max(0.0);
        if dist(new, g.anchor) >= PROGRESS_M {
            g.anchor = new;
            g.stalled_s = 0.0;
            g.replanned = false;
        } else {
            g.stalled_s += DT_S;
            if g.stalled_s > GHOST_AFTER_S {
                g.ghost_s = GHOST_FOR_S;
                g.stalled_s = 0.0;
            }
        }
        let moved = dist(new, p.pos_m);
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
    fn reach(&mut self, p: &mut SimPerson, a: &mut Agent, goal: Goal, now_s: f64, rng: &mut ChaCha8Rng) -> Fate {
        match goal {
            Goal::Queue(stall) => {
                let s = &mut self.places.stalls[stall];
                s.coming = s.coming.saturating_sub(1);
                s.queue.push(p.id);
                Fate::Stays(Activity::Queue { stall, served_until: None })
            }
            Goal::Seat(seat) => {
                let spot = &self.places.seats[seat];
                p.pos_m = spot.seat;
                p.facing_rad = spot.facing;
                p.speed_mps = 0.0;
                p.posture = Posture::Sitting;
                let until_s = now_s + random::exponential(rng, self.sit_mean_s);
                Fate::Stays(Activity::Sit { seat, until_s })
            }
            Goal::Linger { wait_s } if wait_s > 0.0 => {
                stand(p, p.pos_m, p.facing_rad);
                Fate::Stays(Activity::Wait { until_s: now_s + wait_s, through: false })
            }
            Goal::Linger { .. } => self.leave(p, a, true, rng),
            Goal::Leave => Fate::Leaves,
        }
    }

    /// Served: off to a free seat, or, with none, to eat standing somewhere.
    fn head_for_seat(&mut self, p: &mut SimPerson, a: &mut Agent, stall: usize, rng: &mut ChaCha8Rng) -> Fate {
        let free = self.places.free_seats();
        if !free.is_empty() {
            let seat = free[random::index(rng, free.len())];
            let to = self.places.seats[seat].approach;
            if let Some(path) = self.places.path_out_of_queue(&self.nav, p.pos_m, stall, to) {
                self.places.seats[seat].taken = Some(p.id);
                return walk_to(path, Goal::Seat(seat));
            }
        }
        let wait_s = random::uniform(rng, NO_SEAT_S.0, NO_SEAT_S.1);
        let path =
            self.nav.random_floor_with(rng).and_then(|to| self.places.path_out_of_queue(&self.nav, p.pos_m, stall, to));
        match path {
            Some(path) => walk_to(path, Goal::Linger { wait_s }),
            None => self.leave(p, a, false, rng),
        }
    }

    /// Heads for an entrance (another one than they came by, if `through` and possible).
    fn leave(&self, p: &SimPerson, a: &Agent, through: bool, rng: &mut ChaCha8Rng) -> Fate {
        let n = self.places.entrances.len();
        let e = if through && n > 1 { (a.entrance + 1 + random::index(rng, n - 1)) % n } else { random::index(rng, n) };
        match self.nav.plan(p.pos_m, self.places.entrances[e]) {
            Some(path) => walk_to(path, Goal::Leave),
            // Unreachable exits do not exist on a sane site; leaving at once beats a
            // person stuck forever.
            None => Fate::Leaves,
        }
    }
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

/// An angle in (-pi, pi].
fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}
