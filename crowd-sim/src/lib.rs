//! A deterministic, seeded crowd simulator of a Proxemap site, and virtual sensors on it.
//!
//! `World` steps a crowd (or a script of walkers) at `DT_S` on the site's map, keeping a
//! ground-truth person-seconds heat map on the site's grid. `skeleton` turns a person into
//! COCO keypoints; `VirtualCamera` and `VirtualRgbd` turn the world into the detections a
//! keypoint model would report. Everything is in the map frame, metres, angles CCW from +x.

mod crowd;
mod density;
mod person;
mod places;
mod random;
pub mod render;
mod run;
mod scenario;
mod sensors;
mod skeleton;
mod steer;
mod world;

pub use crowd::{Census, MAX_PEOPLE};
pub use density::TRUTH_SIGMA_M;
pub use person::SimPerson;
pub use places::QUEUE_GAP_M;
pub use run::{run, RunConfig, RunError, Summary};
pub use scenario::{Scenario, ScenarioError, Walker, DEFAULT_WALK_SPEED_MPS};
pub use sensors::{
    Observed2d, Observed3d, VirtualCamera, VirtualRgbd, DEFAULT_DROPOUT, DEFAULT_RGBD_NOISE_PX, MAX_RANGE_M, MIN_JOINTS,
};
pub use skeleton::{skeleton, ANKLE_Z_M, COCO_NAMES, SEATED_HIP_Z_M};
pub use world::{World, DT_S};

#[cfg(test)]
mod tests;
