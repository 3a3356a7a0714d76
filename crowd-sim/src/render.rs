//! The virtual RGB-D camera's images: a depth image (millimetres, 16UC1) and an aligned
//! colour image (rgb8) ray-cast from simple body shapes (a capsule per limb, the torso and
//! neck, a sphere for the head) of every simulated person, the floor plane, and the map's
//! occupied cells as boxes. Depth carries a range-dependent axial noise, random pixel
//! dropouts and a maximum range, as a structured-light sensor does; 0 means "no depth".

use nalgebra::{Point3, Vector3};
use rand_chacha::ChaCha8Rng;
use site::{CameraModel, Occupancy, OccupancyMap};

use crate::person::SimPerson;
use crate::random;
use crate::skeleton::skeleton;

/// Height of the map's obstacles as boxes (the food court's counters and tables; its walls
/// enclose the floor, so nothing is seen over them that matters).
pub const OBSTACLE_HEIGHT_M: f64 = 0.75;
/// Depth is returned from this near distance to this far one (along the optical axis).
pub const DEPTH_MIN_M: f64 = 0.4;
pub const DEPTH_MAX_M: f64 = 8.0;
/// Share of pixels with no depth return.
pub const DEPTH_DROPOUT: f64 = 0.03;
/// Radii of the body shapes, metres.
pub const TORSO_R_M: f64 = 0.11;
pub const HEAD_R_M: f64 = 0.10;
const NECK_R_M: f64 = 0.055;
const SHOULDER_R_M: f64 = 0.06;
const ARM_R_M: f64 = 0.045;
const THIGH_R_M: f64 = 0.07;
const SHIN_R_M: f64 = 0.05;

/// Axial depth noise (standard deviation, metres) at `z_m`: Nguyen et al. (2012)'s fit
/// for a structured-light RGB-D sensor.
pub fn depth_sigma_m(z_m: f64) -> f64 {
    0.0012 + 0.0019 * (z_m - 0.4).powi(2)
}

/// One frame of the RGB-D camera: row-major, `width` pixels a row.
#[derive(Debug, Clone, PartialEq)]
pub struct RgbdImage {
    pub width: u32,
    pub height: u32,
    /// Depth along the optical axis in millimetres; 0 where there is no return.
    pub depth_mm: Vec<u16>,
    /// rgb8, three bytes a pixel.
    pub rgb: Vec<u8>,
}

/// The static part of the scene: the map's obstacles as boxes (row runs of occupied
/// cells), built once per map.
#[derive(Debug, Clone)]
pub struct Scene {
    /// (x0, y0, x1, y1) per box; every box stands from the floor to `OBSTACLE_HEIGHT_M`.
    boxes: Vec<[f64; 4]>,
}

impl Scene {
    pub fn new(map: &OccupancyMap) -> Scene {
        let r = map.resolution_m;
        let mut boxes: Vec<[f64; 4]> = Vec::new();
        // Runs of the row below (bottom-up) still open for merging: (c0, c1) -> box index.
        let mut open: std::collections::HashMap<(u32, u32), usize> = std::collections::HashMap::new();
        for from_bottom in 0..map.height {
            let y0 = map.origin_m[1] + f64::from(from_bottom) * r;
            let mut runs = Vec::new();
            let mut run: Option<u32> = None;
            for col in 0..=map.width {
                let occ = col < map.width && {
                    let x = map.origin_m[0] + (f64::from(col) + 0.5) * r;
                    map.occupancy(x, y0 + 0.5 * r) == Occupancy::Occupied
                };
                match (occ, run) {
                    (true, None) => run = Some(col),
                    (false, Some(c0)) => {
                        runs.push((c0, col));
                        run = None;
                    }
                    _ => {}
                }
            }
            // A run exactly over one of the row below extends that box upwards.
            let mut next = std::collections::HashMap::new();
            for (c0, c1) in runs {
                let k = match open.get(&(c0, c1)) {
                    Some(&k) => {
                        boxes[k][3] = y0 + r;
                        k
                    }
                    None => {
                        boxes.push([
                            map.origin_m[0] + f64::from(c0) * r,
                            y0,
                            map.origin_m[0] + f64::from(c1) * r,
                            y0 + r,
                        ]);
                        boxes.len() - 1
                    }
                };
                next.insert((c0, c1), k);
            }
            open = next;
        }
        Scene { boxes }
    }

    /// The obstacle boxes, (x0, y0, x1, y1).
    pub fn boxes(&self) -> &[[f64; 4]] {
        &self.boxes
    }
}

/// A surface hit: depth along the optical axis and its colour.
#[derive(Clone, Copy)]
struct Hit {
    z: f64,
    rgb: [u8; 3],
}

/// Ray casts the scene as seen by `model`. `rng` draws the depth noise and dropouts.
///
/// Long by design: the ray caster's per-pixel loop (floor, walls, furniture, people); split, the
/// hot loop would pass a dozen locals around.
pub fn render(model: &CameraModel, scene: &Scene, people: &[SimPerson], rng: &mut ChaCha8Rng) -> RgbdImage {
    let (w, h) = (model.width as usize, model.height as usize);
    let mut best: Vec<Option<Hit>> = vec![None; w * h];
    let cam_from_map = model.map_from_camera.inverse();
    let eye = model.map_from_camera.translation.vector;
    // Camera-frame direction of a pixel centre's ray (z = 1, so t is the depth).
    let ray = |i: usize, j: usize| {
        Vector3::new((i as f64 + 0.5 - model.cx) / model.fx, (j as f64 + 0.5 - model.cy) / model.fy, 1.0)
    };
    // Floor: z = 0 in the map.
    let rot = model.map_from_camera.rotation;
    for j in 0..h {
        for i in 0..w {
            let d = rot * ray(i, j);
            if d.z < -1e-9 {
                let t = -eye.z / d.z;
                let p = eye + d * t;
                // A faint checkerboard, so the floor has texture in the colour image.
                let check = ((p.x.floor() + p.y.floor()) as i64).rem_euclid(2) as u8;
                best[j * w + i] = Some(Hit { z: t, rgb: [120 + 20 * check, 120 + 20 * check, 115 + 20 * check] });
            }
        }
    }
    // Obstacles: boxes near enough to be seen.
    for b in &scene.boxes {
        let (cx, cy) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
        if (cx - eye.x).hypot(cy - eye.y) > DEPTH_MAX_M + 1.0 {
            continue;
        }
        let corners: Vec<Point3<f64>> = (0..8)
            .map(|k| {
                Point3::new(
                    if k & 1 == 0 { b[0] } else { b[2] },
                    if k & 2 == 0 { b[1] } else { b[3] },
                    if k & 4 == 0 { 0.0 } else { OBSTACLE_HEIGHT_M },
                )
            })
            .collect();
        let Some(rect) = pixel_rect(model, &cam_from_map, &corners) else { continue };
        let lo = Vector3::new(b[0], b[1], 0.0);
        let hi = Vector3::new(b[2], b[3], OBSTACLE_HEIGHT_M);
        for j in rect[1]..rect[3] {
            for i in rect[0]..rect[2] {
                let d = rot * ray(i, j);
                if let Some(t) = ray_box(eye, d, lo, hi) {
                    keep(&mut best[j * w + i], Hit { z: t, rgb: [150, 110, 70] });
                }
            }
        }
    }
    // People, in the camera frame.
    for p in people {
        if (p.pos_m[0] - eye.x).hypot(p.pos_m[1] - eye.y) > DEPTH_MAX_M + 1.0 {
            continue;
        }
        for (a, b, r, rgb) in shapes(p) {
            let (ca, cb) = (cam_from_map * a, cam_from_map * b);
            let mut corners = Vec::with_capacity(16);
            for c in [ca, cb] {
                for k in 0..8 {
                    let s = |bit: usize| if k & bit == 0 { -r } else { r };
                    corners.push(c + Vector3::new(s(1), s(2), s(4)));
                }
            }
            let Some(rect) = pixel_rect_cam(model, &corners) else { continue };
            for j in rect[1]..rect[3] {
                for i in rect[0]..rect[2] {
                    let d = ray(i, j);
                    let n = d.norm();
                    if let Some(s) = ray_capsule(d / n, ca.coords, cb.coords, r) {
                        keep(&mut best[j * w + i], Hit { z: s / n, rgb });
                    }
                }
            }
        }
    }
    let mut depth_mm = vec![0u16; w * h];
    let mut rgb = vec![0u8; w * h * 3];
    for (k, hit) in best.iter().enumerate() {
        let Some(hit) = hit else { continue };
        rgb[3 * k..3 * k + 3].copy_from_slice(&hit.rgb);
        if hit.z < DEPTH_MIN_M || hit.z > DEPTH_MAX_M || random::chance(rng, DEPTH_DROPOUT) {
            continue;
        }
        let z = hit.z + depth_sigma_m(hit.z) * random::normal(rng);
        depth_mm[k] = (z * 1000.0).round().clamp(1.0, f64::from(u16::MAX)) as u16;
    }
    RgbdImage { width: model.width, height: model.height, depth_mm, rgb }
}

fn keep(slot: &mut Option<Hit>, hit: Hit) {
    if slot.is_none_or(|s| hit.z < s.z) {
        *slot = Some(hit);
    }
}

/// A capsule: its two ends, radius and colour; a sphere is a capsule of one point.
type Capsule = (Point3<f64>, Point3<f64>, f64, [u8; 3]);

/// The body as capsules.
fn shapes(p: &SimPerson) -> Vec<Capsule> {
    let k = skeleton(p);
    let mid = |a: usize, b: usize| Point3::from((k[a].coords + k[b].coords) / 2.0);
    let neck = mid(5, 6);
    let pelvis = mid(11, 12);
    let head = mid(3, 4);
    // A shirt colour per person, trousers a darker shade.
    let hsh = p.id.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let shirt = [60 + (hsh >> 8) as u8 % 160, 60 + (hsh >> 16) as u8 % 160, 60 + (hsh >> 24) as u8 % 160];
    let trousers = shirt.map(|c| c / 2);
    let skin = [224, 180, 150];
    let torso_top = neck - Vector3::new(0.0, 0.0, 0.04);
    let torso_bottom = pelvis + Vector3::new(0.0, 0.0, 0.05);
    vec![
        (head, head, HEAD_R_M, skin),
        (neck, head, NECK_R_M, skin),
        (torso_top, torso_bottom, TORSO_R_M, shirt),
        (k[5], k[6], SHOULDER_R_M, shirt),
        (k[5], k[7], ARM_R_M, shirt),
        (k[6], k[8], ARM_R_M, shirt),
        (k[7], k[9], ARM_R_M, skin),
        (k[8], k[10], ARM_R_M, skin),
        (k[11], k[12], THIGH_R_M, trousers),
        (k[11], k[13], THIGH_R_M, trousers),
        (k[12], k[14], THIGH_R_M, trousers),
        (k[13], k[15], SHIN_R_M, trousers),
        (k[14], k[16], SHIN_R_M, trousers),
    ]
}

/// The pixel rectangle [i0, j0, i1, j1) covering map points `pts`; None if off-image
/// or wholly behind the camera. Points behind the camera widen it to the whole image.
fn pixel_rect(model: &CameraModel, cam_from_map: &nalgebra::Isometry3<f64>, pts: &[Point3<f64>]) -> Option<[usize; 4]> {
    let cam: Vec<Point3<f64>> = pts.iter().map(|p| cam_from_map * p).collect();
    pixel_rect_cam(model, &cam)
}

fn pixel_rect_cam(model: &CameraModel, cam: &[Point3<f64>]) -> Option<[usize; 4]> {
    if cam.iter().all(|p| p.z <= 1e-3) {
        return None;
    }
    let (w, h) = (f64::from(model.width), f64::from(model.height));
    let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    if cam.iter().any(|p| p.z <= 1e-3) {
        (u0, v0, u1, v1) = (0.0, 0.0, w, h);
    } else {
        for p in cam {
            let (u, v) = (model.fx * p.x / p.z + model.cx, model.fy * p.y / p.z + model.cy);
            u0 = u0.min(u);
            v0 = v0.min(v);
            u1 = u1.max(u);
            v1 = v1.max(v);
        }
    }
    let i0 = u0.floor().clamp(0.0, w) as usize;
    let j0 = v0.floor().clamp(0.0, h) as usize;
    let i1 = (u1.ceil() + 1.0).clamp(0.0, w) as usize;
    let j1 = (v1.ceil() + 1.0).clamp(0.0, h) as usize;
    (i0 < i1 && j0 < j1).then_some([i0, j0, i1, j1])
}

/// The ray parameter of the first hit of `o + t d` on an axis-aligned box (slabs).
fn ray_box(o: Vector3<f64>, d: Vector3<f64>, lo: Vector3<f64>, hi: Vector3<f64>) -> Option<f64> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        t0 = t0.max(ta);
        t1 = t1.min(tb);
        if t0 > t1 {
            return None;
        }
    }
    (t0 > 1e-6).then_some(t0)
}

/// Distance along the unit ray from the origin with direction `rd` to a capsule from `a`
/// to `b` of radius `r` (Quílez's closed form).
fn ray_capsule(rd: Vector3<f64>, a: Vector3<f64>, b: Vector3<f64>, r: f64) -> Option<f64> {
    let ba = b - a;
    let oa = -a;
    let baba = ba.dot(&ba);
    let sphere = |c: Vector3<f64>| {
        let oc = -c;
        let bb = rd.dot(&oc);
        let cc = oc.dot(&oc) - r * r;
        let hh = bb * bb - cc;
        (hh > 0.0).then(|| -bb - hh.sqrt()).filter(|t| *t > 0.0)
    };
    if baba < 1e-12 {
        return sphere(a);
    }
    let bard = ba.dot(&rd);
    let baoa = ba.dot(&oa);
    let rdoa = rd.dot(&oa);
    let oaoa = oa.dot(&oa);
    let qa = baba - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let hh = qb * qb - qa * qc;
    if hh < 0.0 {
        return None;
    }
    if qa.abs() > 1e-12 {
        let t = (-qb - hh.sqrt()) / qa;
        let y = baoa + t * bard;
        if y > 0.0 && y < baba {
            return (t > 0.0).then_some(t);
        }
    }
    let y = baoa + ((-qb - hh.sqrt()) / qa.max(1e-12)) * bard;
    sphere(if y <= 0.0 { a } else { b })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::{foodcourt, scripted};
    use rand::SeedableRng;

    #[test]
    fn capsule_and_box_hits_are_where_geometry_says() {
        // A capsule along y at z = 3, radius 0.1: the ray along +z meets it at 2.9.
        let rd = Vector3::new(0.0, 0.0, 1.0);
        let t = ray_capsule(rd, Vector3::new(0.0, -1.0, 3.0), Vector3::new(0.0, 1.0, 3.0), 0.1).expect("hit");
        assert!((t - 2.9).abs() < 1e-9, "{t}");
        // Past its end cap: the cap sphere.
        let t = ray_capsule(rd, Vector3::new(0.0, 0.0, 3.0), Vector3::new(0.0, 1.0, 3.0), 0.1).expect("cap");
        assert!((t - 2.9).abs() < 1e-9, "{t}");
        assert!(ray_capsule(rd, Vector3::new(0.5, -1.0, 3.0), Vector3::new(0.5, 1.0, 3.0), 0.1).is_none());
        let t = ray_box(Vector3::zeros(), rd, Vector3::new(-1.0, -1.0, 2.0), Vector3::new(1.0, 1.0, 4.0));
        assert_eq!(t, Some(2.0));
    }

    #[test]
    fn obstacle_boxes_cover_exactly_the_occupied_cells_and_merge_walls() {
        let site = foodcourt();
        let scene = Scene::new(&site.map);
        let map = &site.map;
        let r = map.resolution_m;
        let mut occupied = 0usize;
        for row in 0..map.height {
            for col in 0..map.width {
                let x = map.origin_m[0] + (f64::from(col) + 0.5) * r;
                let y = map.origin_m[1] + (f64::from(map.height - 1 - row) + 0.5) * r;
                let occ = map.occupancy(x, y) == Occupancy::Occupied;
                occupied += usize::from(occ);
                let inside = scene.boxes().iter().any(|b| x > b[0] && x < b[2] && y > b[1] && y < b[3]);
                assert_eq!(occ, inside, "cell at ({x}, {y})");
            }
        }
        assert!(scene.boxes().len() * 20 < occupied, "{} boxes for {occupied} cells", scene.boxes().len());
    }

    #[test]
    fn a_person_in_front_reads_at_their_body_surface() {
        let site = foodcourt();
        let world = scripted(&site, &[&[[7.5, 4.2]]], 1.0, false);
        let p = &world.people()[0];
        // Eye level 1.0 m at 7.5, 1.2 looking north, level: depth is the y distance.
        let model = CameraModel {
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 525.0,
            cx: 320.0,
            cy: 240.0,
            map_from_camera: site::camera_pose(Vector3::new(7.5, 1.2, 1.0), std::f64::consts::FRAC_PI_2, 0.0),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let img = render(&model, &Scene::new(&site.map), world.people(), &mut rng);
        // The pelvis height (about 0.53 stature) is below eye level; find the pixel.
        let pelvis = Point3::new(p.pos_m[0], p.pos_m[1], 0.53 * p.height_m);
        let (u, v, _) = model.project(&pelvis).expect("in front");
        let (i, j) = (u as usize, v as usize);
        let mut vals: Vec<f64> = Vec::new();
        for dj in 0..5 {
            for di in 0..5 {
                let d = img.depth_mm[(j + dj) * 640 + i + di];
                if d > 0 {
                    vals.push(f64::from(d) / 1000.0);
                }
            }
        }
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        // Standing still facing east, seen from the side: the near hip's end of the pelvis
        // capsule, half a hip width and its radius in front of the body axis 3.0 m away.
        assert!(p.facing_rad.abs() < 1e-9, "{}", p.facing_rad);
        let want = 3.0 - p.hip_m / 2.0 - THIGH_R_M;
        assert!((mean - want).abs() < 0.03, "{mean} {want}");
        // Below the horizon and far from people, the floor; above it, nothing.
        let floor = img.depth_mm[470 * 640 + 5];
        assert!(floor > 0 || img.depth_mm[470 * 640 + 6] > 0);
        assert_eq!(img.rgb.len(), 640 * 480 * 3);
    }
}
