//! The simulated camera: the crowd simulator's virtual camera at this camera's pose and
//! intrinsics, stepped at its frame rate on the shared simulation clock, through the
//! pipeline and out through the `FramePublisher`.

use std::future::Future;
use std::time::Instant;

use crowd_sim::{VirtualCamera, World};
use node::{Health, Role, SimClock};
use proto::keys;
use site::{CameraConfig, CameraModel, Site};

use crate::pipeline::Pipeline;
use crate::publish::FramePublisher;
use crate::{fnv, Config};

/// Runs the simulated camera `cam` of `site` until `shutdown`.
pub(crate) async fn run(
    config: &Config,
    site: &Site,
    cam: &CameraConfig,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    let session = config.zenoh.open(Role::Node).await?;
    let health = Health::new(keys::camera_process(&config.id));
    let _token = node::serve_health(&session, site.id(), health.clone()).await?;
    let mut out = FramePublisher::declare(&session, site.id(), &config.id, health.clone(), &config.replay).await?;
    let mut camera = SimCamera::new(config, site, cam);
    tracing::info!(camera = %config.id, key = %out.key(), fps = cam.fps, "Camera running");
    tokio::select! {
        _ = shutdown => {}
        _ = camera.run(&mut out, &health) => {}
    }
    let down = node::Shutdown::begin(node::NODE_SHUTDOWN);
    down.close_session(&session, node::SESSION_CLOSE).await?;
    down.finish()
}

/// The simulated world, the virtual camera looking at it, and the pipeline, stepped frame
/// by frame on the simulation clock.
struct SimCamera {
    world: World,
    eye: VirtualCamera,
    pipeline: Pipeline,
    clock: SimClock,
    period_s: f64,
    /// Simulated time of the next frame.
    t_s: f64,
}

impl SimCamera {
    fn new(config: &Config, site: &Site, cam: &CameraConfig) -> SimCamera {
        let model = CameraModel::from_config(cam);
        let seed = config.seed.unwrap_or(site.config.sim.seed);
        let period_s = 1.0 / cam.fps.max(0.1);
        SimCamera {
            world: World::new(site, config.scenario.clone(), seed),
            eye: VirtualCamera::new(model.clone(), config.noise_px, seed ^ fnv(&config.id)),
            pipeline: Pipeline::new(model).within(site.grid),
            clock: config.clock,
            period_s,
            t_s: (config.clock.sim_now_s() / period_s).ceil() * period_s,
        }
    }

    /// Publishes a frame every period until the budget is spent, then serves the replay
    /// buffer; never returns.
    async fn run(&mut self, out: &mut FramePublisher, health: &Health) {
        while !out.spent() {
            self.clock.sleep_until(self.t_s).await;
            // A process that falls behind skips frames rather than drifting: counted.
            let (caught_up, skipped) = self.clock.catch_up(self.t_s, self.period_s);
            health.dropped(skipped);
            // Latency here is the frame's work: simulate, perceive, encode and publish.
            let started = Instant::now();
            self.t_s = caught_up;
            self.world.advance_to(self.t_s);
            let seen = self.eye.observe(&self.world);
            let people =
                self.pipeline.process(self.t_s, seen.iter().map(|o| &o.keypoints), |why| health.add(why.reason(), 1));
            out.publish(self.clock.stamp_ns(self.t_s), people, started).await;
            self.t_s += self.period_s;
        }
        out.serve_replay().await;
    }
}
