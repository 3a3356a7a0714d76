//! The simulated world: a fixed-step clock, the people present, and the truth heat map.

use proto::Posture;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use site::{GridGeometry, Site};

use crate::crowd::{Census, Crowd};
use crate::density::Density;
use crate::person::{Body, SimPerson};
use crate::scenario::{Scenario, Walker};

/// The simulation step, seconds.
pub const DT_S: f64 = 0.1;

/// A deterministic crowd: the same site, scenario and seed give bit-identical people and
/// heat in every process, because all randomness comes from one seeded ChaCha8 stream
/// consumed in a fixed order, and nothing iterates a hash map or reads a clock.
pub struct World {
    steps: u64,
    rng: ChaCha8Rng,
    people: Vec<SimPerson>,
    density: Density,
    mode: Mode,
}

enum Mode {
    Crowd(Box<Crowd>),
    Scripted(Vec<Scripted>),
}

struct Scripted {
    id: u64,
    walker: Walker,
    body: Body,
}

impl World {
    pub fn new(site: &Site, scenario: Scenario, seed: u64) -> World {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let sim = &site.config.sim;
        let mode = match scenario {
            Scenario::Crowd => Mode::Crowd(Box::new(Crowd::new(&site.map, sim, &mut rng))),
            Scenario::Scripted(walkers) => Mode::Scripted(
                walkers
                    .into_iter()
                    .zip(1u64..)
                    .map(|(walker, id)| Scripted { id, walker, body: Body::draw(&mut rng, sim.mask_share) })
                    .collect(),
            ),
        };
        let mut world = World { steps: 0, rng, people: Vec::new(), density: Density::new(site.grid), mode };
        if let Mode::Scripted(walkers) = &world.mode {
            world.people = scripted_people(walkers, 0.0);
        }
        world
    }

    /// Simulated seconds since the start.
    pub fn time_s(&self) -> f64 {
        // Counting steps rather than summing DT_S keeps long runs free of drift.
        self.steps as f64 * DT_S
    }

    /// Everyone present now, in id order.
    pub fn people(&self) -> &[SimPerson] {
        &self.people
    }

    /// Person-seconds heat, laid out like `site.grid` (row-major, x fastest).
    pub fn truth_density(&self) -> &[f32] {
        self.density.cells()
    }

    /// The geometry of `truth_density`: the site's grid.
    pub fn grid(&self) -> &GridGeometry {
        self.density.geometry()
    }

    /// How many distinct people have been present so far.
    pub fn people_total(&self) -> u64 {
        match &self.mode {
            Mode::Crowd(c) => c.people_total(),
            Mode::Scripted(walkers) => {
                let t = self.time_s();
                walkers.iter().filter(|w| w.walker.start_s <= t).count() as u64
            }
        }
    }

    /// What the people present are doing.
    pub fn census(&self) -> Census {
        match &self.mode {
            Mode::Crowd(c) => c.census(&self.people),
            Mode::Scripted(_) => Census {
                present: self.people.len(),
                walking: self.people.iter().filter(|p| p.posture == Posture::Walking).count(),
                ..Census::default()
            },
        }
    }

    /// Advances one `DT_S` step, then adds each person's footprint to the heat.
    pub fn step(&mut self) {
        self.steps += 1;
        let now_s = self.time_s();
        match &mut self.mode {
            Mode::Crowd(c) => c.step(&mut self.people, now_s, &mut self.rng),
            Mode::Scripted(walkers) => self.people = scripted_people(walkers, now_s),
        }
        for p in &self.people {
            self.density.deposit(p.pos_m, DT_S);
        }
    }

    /// Steps until `time_s() >= t_s` (to within a nanosecond, so that whole multiples of
    /// `DT_S` are not overshot by rounding).
    pub fn advance_to(&mut self, t_s: f64) {
        while self.time_s() < t_s - 1e-9 {
            self.step();
        }
    }
}

fn scripted_people(walkers: &[Scripted], t_s: f64) -> Vec<SimPerson> {
    walkers
        .iter()
        .filter(|w| w.walker.start_s <= t_s)
        .map(|w| {
            let pose = pose_along(&w.walker, t_s - w.walker.start_s);
            let mut p = w.body.person(w.id, pose.pos_m, pose.facing_rad);
            if pose.moving {
                p.posture = Posture::Walking;
                p.speed_mps = w.walker.speed_mps;
            }
            p
        })
        .collect()
}

struct Pose {
    pos_m: [f64; 2],
    facing_rad: f64,
    moving: bool,
}

/// Where a scripted walker is `dt_s` after its start, computed from the distance walked
/// (not integrated), so it stays exactly on its segments however long it runs.
fn pose_along(w: &Walker, dt_s: f64) -> Pose {
    let pts = &w.waypoints;
    let Some(&first) = pts.first() else {
        return Pose { pos_m: [0.0, 0.0], facing_rad: 0.0, moving: false };
    };
    let lens: Vec<f64> = pts.windows(2).map(|s| (s[1][0] - s[0][0]).hypot(s[1][1] - s[0][1])).collect();
    let total: f64 = lens.iter().sum();
    let speed = w.speed_mps.max(0.0);
    if total < 1e-9 || speed == 0.0 {
        let facing_rad = lens.iter().position(|&l| l > 0.0).map_or(0.0, |k| heading(pts[k], pts[k + 1]));
        return Pose { pos_m: first, facing_rad, moving: false };
    }
    let s = speed * dt_s.max(0.0);
    let (s, backwards, moving) = if w.repeat {
        let m = s % (2.0 * total);
        if m <= total {
            (m, false, true)
        } else {
            (2.0 * total - m, true, true)
        }
    } else if s >= total {
        (total, false, false)
    } else {
        (s, false, true)
    };
    let mut left = s;
    for (k, &l) in lens.iter().enumerate() {
        let is_last = k + 1 == lens.len();
        if l <= 0.0 || (left > l && !is_last) {
            left -= l;
            continue;
        }
        let t = (left / l).clamp(0.0, 1.0);
        let (a, b) = (pts[k], pts[k + 1]);
        let mut facing_rad = heading(a, b);
        if backwards {
            facing_rad += std::f64::consts::PI;
        }
        return Pose { pos_m: [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t], facing_rad, moving };
    }
    // Only reached when every segment but a zero-length last one was consumed.
    Pose { pos_m: pts[pts.len() - 1], facing_rad: 0.0, moving: false }
}

fn heading(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[1] - a[1]).atan2(b[0] - a[0])
}
