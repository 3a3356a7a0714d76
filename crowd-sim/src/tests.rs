//! Shared test fixtures, and whole-world tests: determinism, the crowd's invariants,
//! scripted walkers and the truth heat map.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use proto::{MaskState, Posture};
use site::Site;

use crate::{Scenario, SimPerson, Walker, World, MAX_PEOPLE, TRUTH_SIGMA_M};

pub(crate) fn foodcourt_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")
}

pub(crate) fn foodcourt() -> Site {
    Site::load(foodcourt_dir()).expect("the demo site loads")
}

/// One scripted walker per waypoint list, all from t = 0 at `speed` m/s.
pub(crate) fn scripted(site: &Site, paths: &[&[[f64; 2]]], speed: f64, repeat: bool) -> World {
    let walkers =
        paths.iter().map(|w| Walker { waypoints: w.to_vec(), speed_mps: speed, start_s: 0.0, repeat }).collect();
    World::new(site, Scenario::Scripted(walkers), 1)
}

fn snapshot(w: &World) -> Vec<(u64, [u64; 2], u64)> {
    w.people()
        .iter()
        .map(|p| {
            let pos = [p.pos_m[0].to_bits(), p.pos_m[1].to_bits()];
            (p.id, pos, p.facing_rad.to_bits())
        })
        .collect()
}

#[test]
fn the_same_seed_gives_the_same_crowd_and_another_seed_does_not() {
    let site = foodcourt();
    let mut a = World::new(&site, Scenario::Crowd, 42);
    let mut b = World::new(&site, Scenario::Crowd, 42);
    let mut c = World::new(&site, Scenario::Crowd, 43);
    let mut differed = false;
    for _ in 0..3000 {
        a.step();
        b.step();
        c.step();
        assert_eq!(snapshot(&a), snapshot(&b), "at {} s", a.time_s());
        differed |= snapshot(&a) != snapshot(&c);
    }
    assert!(differed);
    assert!(!a.people().is_empty());
    let bits = |w: &World| w.truth_density().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b));
    assert_eq!(a.time_s(), 300.0);
}

#[test]
fn a_ten_minute_crowd_keeps_every_invariant() {
    let site = foodcourt();
    let sim = &site.config.sim;
    let mut w = World::new(&site, Scenario::Crowd, sim.seed);
    let (mut max_seated, mut max_queueing, mut max_walking) = (0, 0, 0);
    let mut ids_seen = BTreeSet::new();
    let mut masked = 0usize;
    let counter_facing = std::f64::consts::FRAC_PI_2;
    while w.time_s() < 600.0 {
        w.step();
        let people = w.people();
        assert!(people.len() <= MAX_PEOPLE);
        assert!(people.windows(2).all(|p| p[0].id < p[1].id), "id order");
        for p in people {
            check_body(p);
            if ids_seen.insert(p.id) && p.mask == MaskState::Masked {
                masked += 1;
            }
            match p.posture {
                // Seats are on chairs, which are obstacles; a sitter is on a seat.
                Posture::Sitting => {
                    let seat = sim
                        .seats
                        .iter()
                        .find(|s| (s.0 - p.pos_m[0]).hypot(s.1 - p.pos_m[1]) < 1e-9)
                        .expect("a sitter is on a seat");
                    assert_eq!(p.facing_rad, seat.2);
                    assert_eq!(p.speed_mps, 0.0);
                }
                Posture::Walking | Posture::Standing => {
                    assert!(
                        site.map.is_free(p.pos_m[0], p.pos_m[1]),
                        "person {} in an obstacle at {:?}, t = {}",
                        p.id,
                        p.pos_m,
                        w.time_s()
                    );
                    assert!(p.speed_mps <= 1.4 + 1e-9, "{p:?}");
                }
                other => panic!("unexpected posture {other:?}"),
            }
        }
        let sitting_seats: BTreeSet<_> = people
            .iter()
            .filter(|p| p.posture == Posture::Sitting)
            .map(|p| (p.pos_m[0].to_bits(), p.pos_m[1].to_bits()))
            .collect();
        let c = w.census();
        assert_eq!(sitting_seats.len(), c.seated, "one sitter per seat");
        max_seated = max_seated.max(c.seated);
        max_queueing = max_queueing.max(c.queueing);
        max_walking = max_walking.max(c.walking);
        // Someone standing at a service point faces the counter.
        for p in people.iter().filter(|p| p.posture == Posture::Standing) {
            if sim.stalls.iter().any(|s| (s[0] - p.pos_m[0]).hypot(s[1] - p.pos_m[1]) < 1e-9) {
                assert!((p.facing_rad - counter_facing).abs() < 1e-9, "{p:?}");
            }
        }
    }
    assert!(max_seated >= 10, "{max_seated}");
    assert!(max_queueing >= 5, "{max_queueing}");
    assert!(max_walking >= 5, "{max_walking}");
    let total = w.people_total();
    // 14 a minute for 10 minutes, Poisson: well inside 100..180.
    assert!((100..180).contains(&total), "{total}");
    assert_eq!(ids_seen.len() as u64, total);
    assert_eq!(ids_seen.iter().next_back().copied(), Some(total));
    let share = masked as f64 / total as f64;
    assert!((0.3..0.7).contains(&share), "{share}");
    // People leave: not everyone who came is still here.
    assert!((w.people().len() as u64) < total / 2);
}

fn check_body(p: &SimPerson) {
    assert!((1.50..=1.90).contains(&p.height_m), "{p:?}");
    assert!((0.36..=0.48).contains(&p.shoulder_m), "{p:?}");
    assert!((0.28..=0.38).contains(&p.hip_m), "{p:?}");
    assert!(p.facing_rad.is_finite() && p.pos_m.iter().all(|v| v.is_finite()));
}

/// Distance from `p` to the polyline through `pts`.
fn off_path(p: [f64; 2], pts: &[[f64; 2]]) -> f64 {
    pts.windows(2)
        .map(|s| {
            let (a, b) = (s[0], s[1]);
            let ab = [b[0] - a[0], b[1] - a[1]];
            let t = (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / (ab[0] * ab[0] + ab[1] * ab[1])).clamp(0.0, 1.0);
            (p[0] - a[0] - t * ab[0]).hypot(p[1] - a[1] - t * ab[1])
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn a_scripted_walker_follows_its_path_and_stops_at_the_end() {
    let site = foodcourt();
    let path = [[2.0, 1.0], [6.0, 1.0], [6.0, 4.0]];
    let mut w = scripted(&site, &[&path], 1.0, false);
    assert_eq!(w.people()[0].pos_m, path[0]);
    let mut max_off: f64 = 0.0;
    while w.time_s() < 10.0 {
        w.step();
        let p = &w.people()[0];
        assert_eq!(p.id, 1);
        max_off = max_off.max(off_path(p.pos_m, &path));
        let t = w.time_s();
        if t < 3.95 {
            // Along the first leg at 1 m/s, facing +x.
            assert!((p.pos_m[0] - (2.0 + t)).abs() < 1e-9, "{t} {p:?}");
            assert_eq!(p.posture, Posture::Walking);
            assert!(p.facing_rad.abs() < 1e-12);
        }
        if t > 7.05 {
            assert!((p.pos_m[0] - 6.0).abs() < 1e-9 && (p.pos_m[1] - 4.0).abs() < 1e-9);
            assert_eq!(p.posture, Posture::Standing);
            assert_eq!(p.speed_mps, 0.0);
        }
    }
    assert!(max_off < 0.01, "{max_off}");
}

#[test]
fn a_repeating_walker_goes_back_and_forth_and_late_starters_appear_late() {
    let site = foodcourt();
    let path = [[3.0, 9.0], [7.0, 9.0]];
    let walkers = vec![
        Walker { waypoints: path.to_vec(), speed_mps: 2.0, start_s: 0.0, repeat: true },
        Walker { waypoints: vec![[10.0, 9.0]], speed_mps: 1.0, start_s: 1.0, repeat: false },
    ];
    let mut w = World::new(&site, Scenario::Scripted(walkers), 9);
    assert_eq!(w.people().len(), 1);
    // Out in 2 s, back in 2 s: at 3 s it is at x = 5 walking -x.
    w.advance_to(3.0);
    assert!((w.time_s() - 3.0).abs() < 1e-9);
    let ids: Vec<u64> = w.people().iter().map(|p| p.id).collect();
    assert_eq!(ids, [1, 2]);
    let p = &w.people()[0];
    assert!((p.pos_m[0] - 5.0).abs() < 1e-9 && (p.pos_m[1] - 9.0).abs() < 1e-9, "{p:?}");
    assert!((p.facing_rad.cos() + 1.0).abs() < 1e-9);
    assert_eq!(w.people()[1].posture, Posture::Standing);
    w.advance_to(8.0);
    assert!((w.people()[0].pos_m[0] - 3.0).abs() < 1e-9);
    assert_eq!(w.people_total(), 2);
    assert_eq!(w.census().walking, 1);
}

#[test]
fn the_truth_heat_integrates_to_person_seconds() {
    let site = foodcourt();
    let mut w = scripted(&site, &[&[[4.0, 9.0], [12.0, 9.0]], &[[8.0, 4.0]]], 1.0, true);
    w.advance_to(30.0);
    let person_s = 2.0 * 30.0;
    let res = site.grid.resolution_m;
    let volume: f64 = w.truth_density().iter().map(|&v| f64::from(v)).sum::<f64>() * res * res;
    let per_person_s = std::f64::consts::TAU * TRUTH_SIGMA_M.powi(2) * (1.0 - (-4.5f64).exp());
    assert!((volume / (person_s * per_person_s) - 1.0).abs() < 0.01, "{volume}");
    // The standing person's cell has 30 person-seconds of peak-1 kernel.
    let (i, j) = site.grid.cell_of(8.0, 4.0).expect("on the grid");
    let at = f64::from(w.truth_density()[site.grid.index(i, j)]);
    let d2 = |c: [f64; 2]| (c[0] - 8.0).powi(2) + (c[1] - 4.0).powi(2);
    let expected = 30.0 * (-d2(site.grid.centre(i, j)) / (2.0 * 0.09)).exp();
    assert!((at - expected).abs() < 1e-3, "{at} {expected}");
    assert_eq!(w.truth_density().len(), site.grid.len());
}
