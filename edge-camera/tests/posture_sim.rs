//! Posture against the crowd simulator's truth: the food court's busy scenario seen by
//! cam-1's virtual camera (its true pose and intrinsics, 1.5 px keypoint noise), through the
//! camera's own pipeline; each published person is matched to the nearest simulated person
//! and the confusion of posture is tallied. People lying on the floor, which the simulator
//! never makes, are its standing skeletons laid down along their facing.

use std::collections::BTreeMap;

use crowd_sim::{skeleton, Scenario, SimPerson, VirtualCamera, World};
use edge_camera::Pipeline;
use nalgebra::Point3;
use proto::{MaskState, Posture};
use site::{CameraModel, Site};

fn site() -> Site {
    Site::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt")).expect("site")
}

#[test]
fn posture_matches_the_simulators_truth() {
    let site = site();
    let model = CameraModel::from_config(&site.config.cameras[0]);
    let mut world = World::new(&site, Scenario::parse("crowd").expect("scenario"), 7);
    let mut eye = VirtualCamera::new(model.clone(), 1.5, 11);
    let mut pipe = Pipeline::new(model).within(site.grid);
    let mut confusion: BTreeMap<(String, String), u32> = BTreeMap::new();
    let (mut right, mut total) = (0u32, 0u32);
    for n in 0..900 {
        let t = f64::from(n) * 0.1;
        world.advance_to(t);
        let seen = eye.observe(&world);
        let out = pipe.process(t, seen.iter().map(|o| &o.keypoints), |_| {});
        // The first seconds of the run: tracks are new and their votes young.
        if t < 10.0 {
            continue;
        }
        for p in &out {
            let near = world.people().iter().min_by(|a, b| {
                let d = |q: &SimPerson| {
                    (q.pos_m[0] - f64::from(p.pos_map_m[0])).hypot(q.pos_m[1] - f64::from(p.pos_map_m[1]))
                };
                d(a).total_cmp(&d(b))
            });
            let Some(truth) = near else { continue };
            let d = (truth.pos_m[0] - f64::from(p.pos_map_m[0])).hypot(truth.pos_m[1] - f64::from(p.pos_map_m[1]));
            if d > 0.5 {
                continue;
            }
            *confusion.entry((format!("{:?}", truth.posture), format!("{:?}", p.posture))).or_default() += 1;
            total += 1;
            right += u32::from(truth.posture == p.posture);
        }
    }
    let acc = f64::from(right) / f64::from(total.max(1));
    println!("posture on the simulator (truth -> published: count): {confusion:?}");
    println!("posture accuracy {acc:.3} over {total} person-frames");
    assert!(total > 1000, "too few matched people: {total}");
    assert!(acc > 0.85, "accuracy {acc:.3}: {confusion:?}");
    for truth in ["Standing", "Walking", "Sitting"] {
        let row: u32 = confusion.iter().filter(|((t, _), _)| t == truth).map(|(_, c)| c).sum();
        let hit = confusion.get(&(truth.to_string(), truth.to_string())).copied().unwrap_or(0);
        if row > 50 {
            let recall = f64::from(hit) / f64::from(row);
            assert!(recall > 0.7, "{truth}: recall {recall:.2} of {row}: {confusion:?}");
        }
    }
}

/// The simulator's standing skeleton of `p` laid on the floor: each joint's height becomes
/// its distance along the facing from the feet, and every joint lies 0.1-0.2 m up.
fn lying(p: &SimPerson) -> Vec<Point3<f64>> {
    let (s, c) = p.facing_rad.sin_cos();
    skeleton(p)
        .iter()
        .map(|q| {
            let (dx, dy) = (q.x - p.pos_m[0], q.y - p.pos_m[1]);
            let along = q.z;
            Point3::new(p.pos_m[0] + dx + c * along, p.pos_m[1] + dy + s * along, 0.1 + 0.05 * (dx * c + dy * s))
        })
        .collect()
}

#[test]
fn people_laid_on_the_floor_are_lying() {
    let site = site();
    let model = CameraModel::from_config(&site.config.cameras[0]);
    let (mut right, mut total) = (0, 0);
    for (i, (x, y, facing)) in [(5.0, 5.0, 0.0), (8.0, 6.0, 1.6), (6.0, 8.0, 3.1), (10.0, 7.0, -0.8)].iter().enumerate()
    {
        let p = SimPerson {
            id: i as u64,
            pos_m: [*x, *y],
            facing_rad: *facing,
            speed_mps: 0.0,
            height_m: 1.7,
            shoulder_m: 0.4,
            hip_m: 0.3,
            posture: Posture::Standing,
            mask: MaskState::Unknown,
        };
        let mut k = [[0.0f32; 3]; 17];
        let mut ok = true;
        for (j, q) in lying(&p).iter().enumerate() {
            match model.project(q) {
                Some((u, v, _)) => k[j] = [u as f32, v as f32, 0.9],
                None => ok = false,
            }
        }
        if !ok {
            continue;
        }
        let mut pipe = Pipeline::new(model.clone()).within(site.grid);
        let mut last = None;
        for n in 0..20 {
            let out = pipe.process(f64::from(n) * 0.1, std::iter::once(&k), |_| {});
            last = out.first().map(|q| q.posture);
        }
        total += 1;
        right += usize::from(last == Some(Posture::Lying));
        println!("lying at ({x}, {y}) facing {facing}: published {last:?}");
    }
    assert!(total >= 3, "the camera saw only {total} of the lying people");
    assert!(right * 4 >= total * 3, "{right} of {total} lying people published as lying");
}
