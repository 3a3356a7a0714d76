//! Virtual sensors: what a fixed camera or a robot's RGB-D head would detect as 2D / 3D
//! keypoints, with noise, field of view, dropout and person-person occlusion.

use nalgebra::{Isometry3, Point3};
use rand_chacha::ChaCha8Rng;
use site::{CameraModel, Intrinsics};

use rand::SeedableRng;

use crate::person::SimPerson;
use crate::random;
use crate::skeleton::skeleton;
use crate::world::World;

/// People farther than this from a sensor are never reported.
pub const MAX_RANGE_M: f64 = 25.0;
/// Probability that a visible joint is missed anyway.
pub const DEFAULT_DROPOUT: f64 = 0.05;
/// Pixel noise of the RGB-D sensor's keypoint detector unless set otherwise.
pub const DEFAULT_RGBD_NOISE_PX: f64 = 1.0;
/// A person with fewer visible joints than this is not reported.
pub const MIN_JOINTS: usize = 5;
/// Scores of visible joints are drawn from this range.
const SCORE: (f64, f64) = (0.6, 0.95);
/// An occluder's image box is shrunk by this fraction of its size on every side, because
/// a box around a skeleton covers more than the body does.
const BOX_SHRINK: f64 = 0.1;

/// One person as a 2D keypoint detector reports them.
#[derive(Debug, Clone, PartialEq)]
pub struct Observed2d {
    pub truth_id: u64,
    /// (u, v, score) per COCO joint, pixels; all zero for a joint not seen.
    pub keypoints: [[f32; 3]; 17],
}

/// One person as an RGB-D keypoint detector reports them.
#[derive(Debug, Clone, PartialEq)]
pub struct Observed3d {
    pub truth_id: u64,
    /// (u, v, score, depth_m along the optical axis) per COCO joint; all zero if not seen.
    pub keypoints: [[f32; 4]; 17],
}

/// A fixed camera watching the world.
pub struct VirtualCamera {
    model: CameraModel,
    noise_px: f64,
    dropout: f64,
    rng: ChaCha8Rng,
}

impl VirtualCamera {
    pub fn new(model: CameraModel, noise_px: f64, seed: u64) -> VirtualCamera {
        VirtualCamera { model, noise_px, dropout: DEFAULT_DROPOUT, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    /// Sets the random per-joint miss probability (default `DEFAULT_DROPOUT`).
    pub fn with_dropout(mut self, dropout: f64) -> VirtualCamera {
        self.dropout = dropout;
        self
    }

    pub fn model(&self) -> &CameraModel {
        &self.model
    }

    /// The people this camera detects now, in id order.
    pub fn observe(&mut self, world: &World) -> Vec<Observed2d> {
        let lens = Lens {
            model: &self.model,
            noise_px: self.noise_px,
            dropout: self.dropout,
            range_m: f64::INFINITY,
            noise_depth_m: 0.0,
            self_occlude_face: false,
        };
        lens.look(world.people(), &mut self.rng)
            .into_iter()
            .map(|(truth_id, joints)| Observed2d { truth_id, keypoints: joints.map(|j| [j[0], j[1], j[2]]) })
            .collect()
    }
}

/// A moving RGB-D camera (a robot's head); its pose is given per observation.
pub struct VirtualRgbd {
    pub intrinsics: Intrinsics,
    noise_depth_m: f64,
    range_m: f64,
    noise_px: f64,
    dropout: f64,
    rng: ChaCha8Rng,
    /// The depth image's noise and dropouts, a stream apart from the keypoints'.
    depth_rng: ChaCha8Rng,
}

impl VirtualRgbd {
    /// Pinhole intrinsics, depth noise (standard deviation) and the depth range.
    pub fn new(intrinsics: Intrinsics, noise_depth_m: f64, range_m: f64, seed: u64) -> VirtualRgbd {
        VirtualRgbd {
            intrinsics,
            noise_depth_m,
            range_m,
            noise_px: DEFAULT_RGBD_NOISE_PX,
            dropout: DEFAULT_DROPOUT,
            rng: ChaCha8Rng::seed_from_u64(seed),
            depth_rng: ChaCha8Rng::seed_from_u64(seed ^ 0xde97_4d3e),
        }
    }

    /// The depth (16UC1, mm) and colour (rgb8) images seen from `map_from_camera` now,
    /// ray-cast from the people's body shapes, the floor and `scene`'s obstacles.
    pub fn render(
        &mut self,
        world: &World,
        scene: &crate::render::Scene,
        map_from_camera: &Isometry3<f64>,
    ) -> crate::render::RgbdImage {
        let model = self.model_at(map_from_camera);
        crate::render::render(&model, scene, world.people(), &mut self.depth_rng)
    }

    /// Sets the keypoint pixel noise (default `DEFAULT_RGBD_NOISE_PX`).
    pub fn with_noise_px(mut self, noise_px: f64) -> VirtualRgbd {
        self.noise_px = noise_px;
        self
    }

    /// Sets the random per-joint miss probability (default `DEFAULT_DROPOUT`).
    pub fn with_dropout(mut self, dropout: f64) -> VirtualRgbd {
        self.dropout = dropout;
        self
    }

    /// The camera model at pose `map_from_camera` (OpenCV axes, as `site::camera_pose`).
    pub fn model_at(&self, map_from_camera: &Isometry3<f64>) -> CameraModel {
        self.intrinsics.model(*map_from_camera)
    }

    /// The people seen from `map_from_camera` now, in id order. Map obstacles do not
    /// occlude (the food court's furniture is below head height and its walls enclose it).
    pub fn observe(&mut self, world: &World, map_from_camera: &Isometry3<f64>) -> Vec<Observed3d> {
        let model = self.model_at(map_from_camera);
        let lens = Lens {
            model: &model,
            noise_px: self.noise_px,
            dropout: self.dropout,
            range_m: self.range_m,
            noise_depth_m: self.noise_depth_m,
            self_occlude_face: true,
        };
        lens.look(world.people(), &mut self.rng)
            .into_iter()
            .map(|(truth_id, keypoints)| Observed3d { truth_id, keypoints })
            .collect()
    }
}

/// What both sensors share: projection and the visibility rules.
struct Lens<'a> {
    model: &'a CameraModel,
    noise_px: f64,
    dropout: f64,
    range_m: f64,
    noise_depth_m: f64,
    /// The nose and eyes are hidden on people facing away from the camera (the RGB-D
    /// head's detector; the fixed cameras' keep their earlier behaviour).
    self_occlude_face: bool,
}

/// A person's projected joints: (u, v, depth) for the joints in front of the camera.
struct Projected {
    id: u64,
    joints: [Option<(f64, f64, f64)>; 17],
    depth_m: f64,
    /// (u0, v0, u1, v1), already shrunk.
    occluding_box: Option<[f64; 4]>,
    /// Whether the person's face is turned away from the camera.
    facing_away: bool,
}

impl Lens<'_> {
    /// (truth id, [u, v, score, depth] per joint) for everyone reported.
    fn look(&self, people: &[SimPerson], rng: &mut ChaCha8Rng) -> Vec<(u64, [[f32; 4]; 17])> {
        let eye = self.model.map_from_camera.translation.vector;
        let near: Vec<Projected> = people
            .iter()
            .filter(|p| (p.pos_m[0] - eye.x).hypot(p.pos_m[1] - eye.y) <= MAX_RANGE_M)
            .map(|p| self.project(p))
            .collect();
        let mut out = Vec::new();
        for (a, pa) in near.iter().enumerate() {
            let mut joints = [[0.0f32; 4]; 17];
            let mut seen = 0;
            for (j, proj) in pa.joints.iter().enumerate() {
                let Some((u, v, z)) = *proj else { continue };
                if !self.model.in_image(u, v) || z > self.range_m {
                    continue;
                }
                if self.self_occlude_face && pa.facing_away && j <= 2 {
                    continue;
                }
                let hidden = near.iter().enumerate().any(|(b, pb)| {
                    b != a
                        && pb.depth_m < pa.depth_m
                        && pb.occluding_box.is_some_and(|r| u >= r[0] && u <= r[2] && v >= r[1] && v <= r[3])
                });
                if hidden || random::chance(rng, self.dropout) {
                    continue;
                }
                let un = u + self.noise_px * random::normal(rng);
                let vn = v + self.noise_px * random::normal(rng);
                let zn = z + self.noise_depth_m * random::normal(rng);
                let score = random::uniform(rng, SCORE.0, SCORE.1);
                if !self.model.in_image(un, vn) {
                    continue;
                }
                let depth = if zn > 0.0 { zn as f32 } else { 0.0 };
                joints[j] = [un as f32, vn as f32, score as f32, depth];
                seen += 1;
            }
            if seen >= MIN_JOINTS {
                out.push((pa.id, joints));
            }
        }
        out
    }

    fn project(&self, p: &SimPerson) -> Projected {
        let joints = skeleton(p).map(|k: Point3<f64>| self.model.project(&k));
        let front: Vec<(f64, f64, f64)> = joints.iter().flatten().copied().collect();
        let depth_m =
            if front.is_empty() { f64::INFINITY } else { front.iter().map(|j| j.2).sum::<f64>() / front.len() as f64 };
        // A person with joints behind the camera has no sensible image box.
        let occluding_box = (front.len() == 17).then(|| {
            let (mut u0, mut v0, mut u1, mut v1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for &(u, v, _) in &front {
                u0 = u0.min(u);
                v0 = v0.min(v);
                u1 = u1.max(u);
                v1 = v1.max(v);
            }
            let (du, dv) = ((u1 - u0) * BOX_SHRINK, (v1 - v0) * BOX_SHRINK);
            [u0 + du, v0 + dv, u1 - du, v1 - dv]
        });
        let eye = self.model.map_from_camera.translation.vector;
        let facing_away = p.facing_rad.cos() * (eye.x - p.pos_m[0]) + p.facing_rad.sin() * (eye.y - p.pos_m[1]) < 0.0;
        Projected { id: p.id, joints, depth_m, occluding_box, facing_away }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::ANKLE_Z_M;
    use crate::tests::{foodcourt, scripted};
    use site::CameraConfig;

    const VGA: Intrinsics = Intrinsics { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 320.0, cy: 240.0 };

    const L_ANKLE: usize = 15;
    const R_ANKLE: usize = 16;

    /// The demo site's first camera, in the south-west corner looking north-east.
    fn cam1(site: &site::Site) -> CameraModel {
        CameraModel::from_config(&site.config.cameras[0])
    }

    /// A point `d` metres from cam-1 along its heading.
    fn ahead_of_cam1(d: f64) -> [f64; 2] {
        let yaw: f64 = 0.6541;
        [0.5 + d * yaw.cos(), 0.5 + d * yaw.sin()]
    }

    fn visible(o: &Observed2d) -> usize {
        o.keypoints.iter().filter(|k| k[2] > 0.0).count()
    }

    #[test]
    fn noiseless_keypoints_reproject_onto_the_truth() {
        let site = foodcourt();
        // Apart in the image, so nobody hides anybody.
        let spots = [[5.0, 4.0], [9.0, 3.0], [4.0, 7.0]];
        let paths: Vec<&[[f64; 2]]> = spots.iter().map(std::slice::from_ref).collect();
        let world = scripted(&site, &paths, 1.0, false);
        let mut cam = VirtualCamera::new(cam1(&site), 0.0, 3).with_dropout(0.0);
        let seen = cam.observe(&world);
        assert_eq!(seen.iter().map(|o| o.truth_id).collect::<Vec<_>>(), [1, 2, 3]);
        for (o, p) in seen.iter().zip(world.people()) {
            let truth = skeleton(p);
            for j in [L_ANKLE, R_ANKLE] {
                let [u, v, score] = o.keypoints[j];
                assert!((0.6..=0.95).contains(&score), "{score} {j} {o:?}");
                let back =
                    cam.model().pixel_to_plane(f64::from(u), f64::from(v), ANKLE_Z_M).expect("hits the ankle plane");
                assert!((back - truth[j]).norm() < 0.01, "{back} {}", truth[j]);
            }
            // The feet pixel (between the ankles) lands on the person's floor position.
            let u = f64::from(o.keypoints[L_ANKLE][0] + o.keypoints[R_ANKLE][0]) / 2.0;
            let v = f64::from(o.keypoints[L_ANKLE][1] + o.keypoints[R_ANKLE][1]) / 2.0;
            let feet = cam.model().pixel_to_plane(u, v, ANKLE_Z_M).expect("floor");
            let err = (feet.x - p.pos_m[0]).hypot(feet.y - p.pos_m[1]);
            assert!(err < 0.05, "{err} for {p:?}");
        }
    }

    #[test]
    fn noise_moves_keypoints_by_about_noise_px() {
        let site = foodcourt();
        let world = scripted(&site, &[&[[6.0, 5.0]]], 1.0, false);
        let mut exact = VirtualCamera::new(cam1(&site), 0.0, 1).with_dropout(0.0);
        let mut noisy = VirtualCamera::new(cam1(&site), 2.0, 1).with_dropout(0.0);
        let truth = exact.observe(&world).remove(0);
        let mut sq = 0.0;
        let mut n = 0;
        for _ in 0..200 {
            let o = noisy.observe(&world).remove(0);
            for (a, b) in o.keypoints.iter().zip(&truth.keypoints) {
                sq += f64::from((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2));
                n += 2;
            }
        }
        let rms = (sq / f64::from(n)).sqrt();
        assert!((rms - 2.0).abs() < 0.2, "{rms}");
    }

    #[test]
    fn the_nearer_person_hides_the_farther_ones_lower_body() {
        let site = foodcourt();
        // Nearer than about 3.4 m, cam-1 cannot see feet.
        let (near, far) = (ahead_of_cam1(4.5), ahead_of_cam1(8.0));
        let alone = scripted(&site, &[&[far]], 1.0, false);
        let both = scripted(&site, &[&[far], &[near]], 1.0, false);
        let mut cam = VirtualCamera::new(cam1(&site), 0.0, 5).with_dropout(0.0);
        let seen_alone = cam.observe(&alone);
        assert_eq!(seen_alone.len(), 1);
        assert_eq!(visible(&seen_alone[0]), 17);
        let seen = cam.observe(&both);
        let near_obs = seen.iter().find(|o| o.truth_id == 2).expect("near person seen");
        assert_eq!(visible(near_obs), 17, "nobody hides the near person");
        // Seen from above, the far person's head rises above the near one's; the legs do not.
        if let Some(far_obs) = seen.iter().find(|o| o.truth_id == 1) {
            assert!(visible(far_obs) < 17, "{far_obs:?}");
            assert_eq!(far_obs.keypoints[L_ANKLE], [0.0; 3]);
            assert_eq!(far_obs.keypoints[R_ANKLE], [0.0; 3]);
        }
    }

    #[test]
    fn people_out_of_view_or_range_are_not_reported() {
        let site = foodcourt();
        // Behind the camera, 45 degrees left of its heading (the half field of view is 38),
        // and 30 m away along the axis.
        let side = 0.6541 + std::f64::consts::FRAC_PI_4;
        let left = [0.5 + 5.0 * side.cos(), 0.5 + 5.0 * side.sin()];
        let spots = [[0.2, 0.2], left, ahead_of_cam1(30.0), ahead_of_cam1(5.0)];
        let paths: Vec<&[[f64; 2]]> = spots.iter().map(std::slice::from_ref).collect();
        let world = scripted(&site, &paths, 1.0, false);
        let mut cam = VirtualCamera::new(cam1(&site), 0.0, 5).with_dropout(0.0);
        let ids: Vec<u64> = cam.observe(&world).iter().map(|o| o.truth_id).collect();
        assert_eq!(ids, [4]);
    }

    #[test]
    fn dropout_misses_about_its_share_and_the_same_seed_repeats() {
        let site = foodcourt();
        let world = scripted(&site, &[&[[6.0, 5.0]]], 1.0, false);
        let mut a = VirtualCamera::new(cam1(&site), 1.5, 77);
        let mut b = VirtualCamera::new(cam1(&site), 1.5, 77);
        let mut missed = 0;
        for _ in 0..400 {
            let oa = a.observe(&world);
            assert_eq!(oa, b.observe(&world));
            missed += 17 - oa.first().map_or(0, visible);
        }
        let share = missed as f64 / (400.0 * 17.0);
        assert!((share - DEFAULT_DROPOUT).abs() < 0.015, "{share}");
    }

    #[test]
    fn rgbd_depth_is_along_the_optical_axis_and_range_limited() {
        let site = foodcourt();
        // The robot's head at 1.0 m looks north, level (`site` builds the pose from a
        // camera config, as `site::camera_pose` is not exported).
        let head = CameraConfig {
            id: "head".into(),
            pos_map_m: [7.5, 1.2, 1.0],
            yaw_rad: std::f64::consts::FRAC_PI_2,
            pitch_rad: 0.0,
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 525.0,
            cx: 320.0,
            cy: 240.0,
            fps: 5.0,
            source: "sim".into(),
            sees: Vec::new(),
        };
        let pose = CameraModel::from_config(&head).map_from_camera;
        let world = scripted(&site, &[&[[7.5, 4.0]], &[[7.5, 7.0]]], 1.0, false);
        let mut rgbd = VirtualRgbd::new(VGA, 0.0, 4.0, 9).with_noise_px(0.0).with_dropout(0.0);
        let seen = rgbd.observe(&world, &pose);
        assert_eq!(seen.len(), 1, "the person 5.8 m away is beyond range");
        let o = &seen[0];
        assert_eq!(o.truth_id, 1);
        let model = rgbd.model_at(&pose);
        let truth = skeleton(&world.people()[0]);
        let mut seen_joints = 0;
        for (k, t) in o.keypoints.iter().zip(&truth) {
            if k[2] == 0.0 {
                assert_eq!(*k, [0.0; 4]);
                continue;
            }
            seen_joints += 1;
            // Looking along +y, depth is the y distance.
            assert!((f64::from(k[3]) - (t.y - 1.2)).abs() < 1e-4, "{k:?} {t}");
            let cam_pt = model.backproject(f64::from(k[0]), f64::from(k[1]), f64::from(k[3]));
            assert!((pose * cam_pt - t).norm() < 1e-3);
        }
        // From 1 m high at 2.8 m, a 58 degree field of view sees about 1.8 m: feet and
        // head are at the edges, so most but perhaps not all joints are in the image.
        assert!(seen_joints >= 12, "{seen_joints}");
        let mut noisy = VirtualRgbd::new(VGA, 0.05, 4.0, 9);
        let depths: Vec<f64> = (0..100)
            .flat_map(|_| noisy.observe(&world, &pose))
            .filter(|o| o.keypoints[11][2] > 0.0)
            .map(|o| f64::from(o.keypoints[11][3]) - (truth[11].y - 1.2))
            .collect();
        let rms = (depths.iter().map(|d| d * d).sum::<f64>() / depths.len() as f64).sqrt();
        assert!((rms - 0.05).abs() < 0.015, "{rms}");
    }
}
