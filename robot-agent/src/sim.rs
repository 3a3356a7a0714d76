//! The simulated robot: the crowd simulator's world, the patrolling base, and the virtual
//! RGB-D head. It steps in `SUB_S` ticks; on odd ticks it emits the base's map -> base_link
//! transform (10 Hz, as localisation would) and every `1 / fps` an image pair, stamped
//! between two transforms, so the consumer must interpolate.

use anyhow::Context;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use site::Site;

use crate::depth::{DepthData, DepthImage};
use crate::rgbd::{Frame, Intrinsics};
use crate::{head_camera, Patrol, CAM_PITCH_RAD};
use crowd_sim::render::{RgbdImage, Scene};
use crowd_sim::{Scenario, VirtualRgbd, World};

/// One tick of the simulated base.
pub const SUB_S: f64 = 0.05;

/// A simulated person's truth at a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub id: u64,
    pub pos_m: [f64; 2],
    /// The shoulders' midpoint.
    pub neck: Point3<f64>,
}

/// An image pair with its keypoints (from the simulator) and the truth.
pub struct SimFrame {
    pub frame: Frame,
    pub image: RgbdImage,
    /// The truth id of each keypoint set in `frame.keypoints`.
    pub keypoint_ids: Vec<u64>,
    pub truth: Vec<Truth>,
}

pub enum SimEvent {
    /// map -> base_link at a time.
    Tf(f64, Isometry3<f64>),
    Frame(Box<SimFrame>),
}

pub struct SimRig {
    pub world: World,
    pub patrol: Patrol,
    eye: VirtualRgbd,
    scene: Scene,
    camera_height_m: f64,
    pub t: f64,
    tick: u64,
    frame_every: u64,
}

impl SimRig {
    pub fn new(site: &Site, rc: &site::RobotConfig, scenario: Scenario, seed: u64, t0: f64) -> anyhow::Result<SimRig> {
        let patrol = Patrol::new(site, rc)?;
        let frame_every = (((1.0 / rc.fps.max(0.1)) / SUB_S).round() as u64).max(2) / 2 * 2;
        let tick0 = (t0 / SUB_S).ceil() as u64;
        Ok(SimRig {
            world: World::new(site, scenario, seed),
            patrol,
            eye: head_camera(rc, seed),
            scene: Scene::new(&site.map),
            camera_height_m: rc.camera_height_m,
            t: tick0 as f64 * SUB_S,
            tick: tick0,
            frame_every,
        })
    }

    /// The rig of `robot` (default: the site's first) with the crowd of `seed` (default:
    /// the site's), the robot starting at `t0`; also the robot's configuration.
    pub fn of_robot(
        site: &Site,
        robot: Option<&str>,
        scenario: Scenario,
        seed: Option<u64>,
        t0: f64,
    ) -> anyhow::Result<(site::RobotConfig, SimRig)> {
        let rc = match robot {
            Some(id) => site.config.robots.iter().find(|r| r.id == id),
            None => site.config.robots.first(),
        }
        .context("no such robot in the site")?
        .clone();
        let rig = SimRig::new(site, &rc, scenario, seed.unwrap_or(site.config.sim.seed), t0)?;
        Ok((rc, rig))
    }

    /// The head camera on the base: up `camera_height_m`, pitched down.
    pub fn base_from_camera(&self) -> Isometry3<f64> {
        site::camera_pose(Vector3::new(0.0, 0.0, self.camera_height_m), 0.0, CAM_PITCH_RAD)
    }

    pub fn map_from_base(&self) -> Isometry3<f64> {
        planar(self.patrol.base.pos[0], self.patrol.base.pos[1], self.patrol.base.yaw)
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.eye.intrinsics
    }

    /// Jumps ahead to the tick at or after `t_s` (a robot fallen behind its clock catches
    /// up instead of drifting); the base stands where it was, the crowd moves on at the
    /// next frame. Never moves back.
    pub fn skip_to(&mut self, t_s: f64) {
        let tick = (t_s / SUB_S).ceil() as u64;
        if tick > self.tick {
            self.tick = tick;
            self.t = tick as f64 * SUB_S;
        }
    }

    /// One tick: drives the base; returns the distance driven and what the robot emits.
    pub fn step(&mut self, unreachable: impl FnMut()) -> (f64, Vec<SimEvent>) {
        let odo = self.patrol.step(SUB_S, unreachable);
        self.tick += 1;
        self.t = self.tick as f64 * SUB_S;
        let mut out = Vec::new();
        if self.tick % 2 == 1 {
            out.push(SimEvent::Tf(self.t, self.map_from_base()));
        }
        if self.tick.is_multiple_of(self.frame_every) {
            out.push(SimEvent::Frame(Box::new(self.capture())));
        }
        (odo, out)
    }

    fn capture(&mut self) -> SimFrame {
        self.world.advance_to(self.t);
        let cam = self.map_from_base() * self.base_from_camera();
        let image = self.eye.render(&self.world, &self.scene, &cam);
        let seen = self.eye.observe(&self.world, &cam);
        let keypoints = seen.iter().map(|o| o.keypoints.map(|k| [k[0], k[1], k[2]])).collect();
        let keypoint_ids = seen.iter().map(|o| o.truth_id).collect();
        let truth = self
            .world
            .people()
            .iter()
            .map(|p| {
                let k = crowd_sim::skeleton(p);
                Truth { id: p.id, pos_m: p.pos_m, neck: Point3::from((k[5].coords + k[6].coords) / 2.0) }
            })
            .collect();
        let depth =
            DepthImage { width: image.width, height: image.height, data: DepthData::Mm16(image.depth_mm.clone()) };
        SimFrame {
            frame: Frame {
                stamp_s: self.t,
                frame_id: crate::tf::CAMERA.to_string(),
                intrinsics: self.intrinsics(),
                depth,
                keypoints,
            },
            image,
            keypoint_ids,
            truth,
        }
    }
}

/// A planar pose as an isometry (z up).
pub fn planar(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skipping_ahead_moves_the_stamps_of_what_follows() {
        let site = site::Site::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt")).expect("site");
        let rc = site.config.robots[0].clone();
        let mut rig = SimRig::new(&site, &rc, crowd_sim::Scenario::Crowd, 7, 10.0).expect("rig");
        rig.step(|| {});
        rig.skip_to(25.0);
        rig.skip_to(20.0);
        let (_, events) = rig.step(|| {});
        let stamps: Vec<f64> = events
            .iter()
            .map(|e| match e {
                SimEvent::Tf(t, _) => *t,
                SimEvent::Frame(f) => f.frame.stamp_s,
            })
            .collect();
        assert!(!stamps.is_empty() && stamps.iter().all(|t| (t - (25.0 + SUB_S)).abs() < 1e-9), "{stamps:?}");
    }

    #[test]
    fn the_chain_map_base_camera_is_the_site_camera_pose() {
        let base = planar(3.0, 4.0, 0.7);
        let b_c = site::camera_pose(Vector3::new(0.0, 0.0, 1.0), 0.0, CAM_PITCH_RAD);
        let direct = site::camera_pose(Vector3::new(3.0, 4.0, 1.0), 0.7, CAM_PITCH_RAD);
        let chained = base * b_c;
        assert!((chained.translation.vector - direct.translation.vector).norm() < 1e-12);
        assert!(chained.rotation.angle_to(&direct.rotation) < 1e-12);
    }
}
