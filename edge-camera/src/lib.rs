//! edge-camera: one fixed CCTV camera. Keypoints in, map-frame people out: feet through
//! the camera's calibration to the floor, facing from the shoulder line, posture from head
//! height, tracked, and published as a `DetectionFrame`. No image leaves the process.

pub mod locate;

use std::future::Future;
use std::path::PathBuf;

use anyhow::Context;
use crowd_sim::{Scenario, VirtualCamera, World};
use node::{Health, Role, SimClock};
use perception::track::Tracker;
use proto::{keys, DetectionFrame, Format, Person, Source, SourceKind};
use site::{CameraModel, Site};
use zenoh::qos::CongestionControl;

/// Where keypoints come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceMode {
    /// The crowd simulator's virtual camera, at this camera's pose and intrinsics.
    Sim,
}

#[derive(Debug, Clone)]
pub struct Config {
    pub site_dir: PathBuf,
    pub id: String,
    pub zenoh: node::ZenohArgs,
    pub source: SourceMode,
    pub clock: SimClock,
    pub scenario: Scenario,
    /// Overrides the site's simulator seed.
    pub seed: Option<u64>,
    /// Pixel noise of the virtual camera.
    pub noise_px: f64,
}

pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let site = Site::load(&config.site_dir)?;
    let site_id = site.id().to_string();
    let cam_cfg = site
        .config
        .cameras
        .iter()
        .find(|c| c.id == config.id)
        .with_context(|| format!("camera `{}` is not in {}", config.id, config.site_dir.display()))?
        .clone();
    let model = CameraModel::from_config(&cam_cfg);
    let session = config.zenoh.open(Role::Node).await?;
    let health = Health::new(keys::camera_process(&config.id));
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;
    let key = keys::detections(&site_id, SourceKind::Camera, &config.id);
    let publisher = node::publisher(&session, &key, CongestionControl::Block).await?;
    let seed = config.seed.unwrap_or(site.config.sim.seed);
    let mut world = World::new(&site, config.scenario.clone(), seed);
    let mut eye = VirtualCamera::new(model.clone(), config.noise_px, seed ^ fnv(&config.id));
    let mut pipeline = Pipeline::new(model.clone());
    let period_s = 1.0 / cam_cfg.fps.max(0.1);
    let source = Source { kind: SourceKind::Camera, id: config.id.clone() };
    let mut seq = 0u64;
    let mut t = (config.clock.sim_now_s() / period_s).ceil() * period_s;
    tracing::info!(camera = %config.id, %key, fps = cam_cfg.fps, "Camera running");
    let work = async {
        loop {
            config.clock.sleep_until(t).await;
            // A process that falls behind skips frames rather than drifting: counted.
            let (caught_up, skipped) = config.clock.catch_up(t, period_s);
            health.dropped(skipped);
            t = caught_up;
            world.advance_to(t);
            let people = pipeline
                .process(t, eye.observe(&world).iter().map(|o| &o.keypoints), |why| health.add(why.reason(), 1));
            seq += 1;
            let frame = DetectionFrame {
                version: proto::VERSION,
                source: source.clone(),
                seq,
                stamp_ns: config.clock.stamp_ns(t),
                robot_pose: None,
                people,
            };
            match publisher.put(proto::encode(&frame, Format::Postcard)).await {
                Ok(()) => health.frame_out(),
                Err(error) => {
                    health.dropped(1);
                    tracing::warn!(%error, "Frame not published");
                }
            }
            t += period_s;
        }
    };
    tokio::select! {
        _ = shutdown => {}
        _ = work => {}
    }
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// Keypoints to tracked map-frame people: the per-frame work of a camera, whatever the
/// keypoints' origin (the simulator's virtual camera or a pose model).
pub struct Pipeline {
    model: CameraModel,
    tracker: Tracker,
}

impl Pipeline {
    pub fn new(model: CameraModel) -> Pipeline {
        Pipeline { model, tracker: Tracker::new(1.0, 1.0) }
    }

    /// One frame at time `t_s`; people that cannot be placed are reported to `unplaced`.
    pub fn process<'a>(
        &mut self,
        t_s: f64,
        keypoints: impl Iterator<Item = &'a [[f32; 3]; 17]>,
        mut unplaced: impl FnMut(locate::Unplaced),
    ) -> Vec<Person> {
        let mut found = Vec::new();
        for k in keypoints {
            match locate::locate(&self.model, k) {
                Ok(l) => found.push(l),
                Err(why) => unplaced(why),
            }
        }
        perception::estimate::track_people(&mut self.tracker, t_s, found)
    }
}

/// A stable 64-bit hash of an id, to give each virtual sensor its own noise stream.
pub fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}
