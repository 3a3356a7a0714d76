//! robot-agent: one patrol robot. It drives a zig-zag patrol over the site's free floor on
//! a simulated base, sees people with its RGB-D head camera, places them in the map frame,
//! tracks them, and publishes its pose and detection frames (with its own pose in them).

pub mod alarm;
pub mod patrol;
pub mod see;

use std::future::Future;
use std::path::PathBuf;

use anyhow::Context;
use crowd_sim::{Scenario, VirtualRgbd, World};
use nalgebra::Vector3;
use node::{Health, Role, SimClock};
use patrol::Base;
use perception::track::Tracker;
use proto::{keys, DetectionFrame, Format, Person, Pose2, RobotPose, Source, SourceKind};
use site::Site;
use zenoh::qos::CongestionControl;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceMode {
    /// The crowd simulator's virtual RGB-D camera on a simulated base.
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
    pub seed: Option<u64>,
    /// The replay buffer's depth and an optional frame budget.
    pub replay: node::ReplayArgs,
}

/// The head camera's image size; its focal length follows from the site's field of view.
const CAM_W: u32 = 640;
const CAM_H: u32 = 480;
/// Head camera tilt below horizontal.
const CAM_PITCH_RAD: f64 = 0.15;
/// Base clearance from obstacles when planning.
const ROBOT_CLEARANCE_M: f64 = 0.35;
/// Simulation step of the base.
const STEP_S: f64 = 0.1;

pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let site = Site::load(&config.site_dir)?;
    let site_id = site.id().to_string();
    let rc = site
        .config
        .robots
        .iter()
        .find(|r| r.id == config.id)
        .with_context(|| format!("robot `{}` is not in {}", config.id, config.site_dir.display()))?
        .clone();
    let session = config.zenoh.open(Role::Node).await?;
    let health = Health::new(keys::robot_process(&config.id));
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;
    let det_key = keys::detections(&site_id, SourceKind::Robot, &config.id);
    let pose_key = keys::robot_pose(&site_id, &config.id);
    let depth = config.replay.replay_frames;
    // Block: detections are never dropped on the sending side; the replay buffer covers
    // what a dead link or router loses after they left.
    let det_pub = node::replay_publisher(&session, &det_key, CongestionControl::Block, depth).await?;
    // Poses are a state stream: a late one is worthless, so they may be dropped.
    // They still go through a replay buffer, so a subscriber can fetch the recent track.
    let pose_pub = node::replay_publisher(&session, &pose_key, CongestionControl::Drop, depth).await?;
    // Alerts: the hub's are heard, the robot's own alarms go out on the same key.
    let alert_key = keys::alerts(&site_id);
    let alert_sub = session.declare_subscriber(&alert_key).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let alert_pub = node::publisher(&session, &alert_key, CongestionControl::Block).await?;
    let mut alarms = alarm::Alarms::new(
        &site.config,
        keys::robot_process(&config.id),
        alarm::AlarmConfig::default(),
        node::now_ns() / 1_000,
    );
    let limits = proto::Limits::default();

    let mut patrol = Patrol::new(&site, &rc)?;
    tracing::info!(robot = %config.id, waypoints = patrol.waypoints.len(), "Patrol planned");
    let seed = config.seed.unwrap_or(site.config.sim.seed);
    let mut world = World::new(&site, config.scenario.clone(), seed);
    let mut eye = head_camera(&rc, seed);
    let mut tracker = Tracker::new(1.0, 1.5);
    let source = Source { kind: SourceKind::Robot, id: config.id.clone() };
    let frame_every = ((1.0 / rc.fps.max(0.1)) / STEP_S).round().max(1.0) as u64;
    let mut t = (config.clock.sim_now_s() / STEP_S).ceil() * STEP_S;
    let (mut step_n, mut seq, mut odo_m) = (0u64, 0u64, 0.0f64);
    let work = async {
        loop {
            if config.replay.max_frames.is_some_and(|m| seq >= m) {
                tracing::info!(frames = seq, "Frame budget spent; serving the replay buffer until stopped");
                std::future::pending::<()>().await;
            }
            config.clock.sleep_until(t).await;
            odo_m += patrol.step(STEP_S, || health.add("unreachable_waypoints", 1));
            step_n += 1;
            if step_n % frame_every == 0 {
                // Latency here is the frame's work: simulate, perceive, encode and publish.
                let started = std::time::Instant::now();
                world.advance_to(t);
                let cam_pose = patrol.camera_pose(rc.camera_height_m);
                let seen = eye.observe(&world, &cam_pose);
                let people = perceive(&mut tracker, t, &eye.model_at(&cam_pose), &cam_pose, &seen);
                let pose = patrol.pose();
                let mut events = Vec::new();
                while let Ok(Some(sample)) = alert_sub.try_recv() {
                    match node::decode_bytes::<proto::Alert>(sample.payload(), sample.encoding(), &limits) {
                        Ok(a) => events.extend(alarms.heard(a)),
                        Err(e) => health.reject(e.reason()),
                    }
                }
                let here = [patrol.base.pos[0], patrol.base.pos[1]];
                let ids: Vec<u64> = people.iter().map(|p| p.track).collect();
                events.extend(alarms.step(t, here, &ids));
                for mut ev in events {
                    ev.stamp_ns = config.clock.stamp_ns(t);
                    match ev.state {
                        proto::AlertState::Raised => {
                            tracing::warn!(id = ev.id, "{}", ev.message);
                            if alarm::speak(&ev.message) {
                                health.add("alarms_spoken", 1);
                            }
                            health.add("alarms_raised", 1);
                        }
                        proto::AlertState::Cleared => tracing::info!(id = ev.id, "{}", ev.message),
                    }
                    if let Err(error) = alert_pub.put(proto::encode(&ev, Format::Postcard)).await {
                        health.dropped(1);
                        tracing::warn!(%error, "Alarm not published");
                    }
                }
                seq += 1;
                let frame = DetectionFrame {
                    version: proto::VERSION,
                    source: source.clone(),
                    seq,
                    stamp_ns: config.clock.stamp_ns(t),
                    robot_pose: Some(pose),
                    people,
                };
                match det_pub.put(proto::encode(&frame, Format::Postcard)).await {
                    Ok(()) => {
                        health.frame_out();
                        health.latency(started.elapsed());
                    }
                    Err(error) => {
                        health.dropped(1);
                        tracing::warn!(%error, "Frame not published");
                    }
                }
                let rp = RobotPose {
                    version: proto::VERSION,
                    robot: config.id.clone(),
                    stamp_ns: config.clock.stamp_ns(t),
                    pose,
                    speed_mps: patrol.base.speed as f32,
                };
                if let Err(error) = pose_pub.put(proto::encode(&rp, Format::Postcard)).await {
                    tracing::debug!(%error, "Pose not published");
                }
                health.set("odometry_cm", (odo_m * 100.0) as u64);
                health.set("waypoints_done", patrol.next_wp as u64);
            }
            t += STEP_S;
            // Falling far behind simulated time: jump rather than drift, and count it.
            let (caught_up, skipped) = config.clock.catch_up(t, STEP_S);
            health.dropped(skipped);
            t = caught_up;
        }
    };
    tokio::select! {
        _ = shutdown => {}
        _ = work => {}
    }
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// The robot's simulated head camera: its intrinsics follow from the site's field of view.
pub fn head_camera(rc: &site::RobotConfig, seed: u64) -> VirtualRgbd {
    let fx = f64::from(CAM_W) / 2.0 / (rc.hfov_rad / 2.0).tan();
    VirtualRgbd::new(
        CAM_W,
        CAM_H,
        fx,
        fx,
        f64::from(CAM_W) / 2.0,
        f64::from(CAM_H) / 2.0,
        0.02,
        rc.range_m,
        seed ^ 0x5eed_0b07,
    )
}

/// A robot on patrol: the zig-zag waypoints, the path to the next one, and the base.
pub struct Patrol {
    grid: nav::NavGrid,
    pub waypoints: Vec<[f64; 2]>,
    pub next_wp: usize,
    path: Vec<[f64; 2]>,
    pub base: Base,
}

impl Patrol {
    /// Lanes spaced by what the head camera sees across (70 % of its width at range).
    pub fn new(site: &Site, rc: &site::RobotConfig) -> anyhow::Result<Patrol> {
        let grid = nav::NavGrid::new(&site.map, ROBOT_CLEARANCE_M, ROBOT_CLEARANCE_M - 0.1);
        let lateral = 2.0 * rc.range_m * (rc.hfov_rad / 2.0).tan();
        let spacing = (0.7 * lateral).clamp(1.0, 2.0 * rc.range_m);
        let waypoints = patrol::zigzag_waypoints(&grid, spacing);
        anyhow::ensure!(!waypoints.is_empty(), "no free floor to patrol");
        let base = Base {
            pos: [rc.start[0], rc.start[1]],
            yaw: rc.start[2],
            speed: 0.0,
            max_speed: rc.max_speed_mps,
            accel: rc.accel_mps2,
            yaw_rate: 1.5,
        };
        Ok(Patrol { grid, waypoints, next_wp: 0, path: Vec::new(), base })
    }

    /// Drives for `dt_s`; returns the distance covered. `unreachable` hears of skipped
    /// waypoints.
    pub fn step(&mut self, dt_s: f64, mut unreachable: impl FnMut()) -> f64 {
        if self.path.is_empty() {
            let goal = self.waypoints[self.next_wp % self.waypoints.len()];
            self.next_wp += 1;
            match self.grid.plan(self.base.pos, goal) {
                Some(p) => self.path = p,
                None => unreachable(),
            }
        }
        self.base.step(&mut self.path, dt_s)
    }

    pub fn pose(&self) -> Pose2 {
        Pose2 { pos_map_m: [self.base.pos[0] as f32, self.base.pos[1] as f32], yaw_rad: wrap(self.base.yaw) as f32 }
    }

    /// The head camera's pose in the map.
    pub fn camera_pose(&self, height_m: f64) -> nalgebra::Isometry3<f64> {
        site::camera_pose(Vector3::new(self.base.pos[0], self.base.pos[1], height_m), self.base.yaw, CAM_PITCH_RAD)
    }
}

/// RGB-D keypoints seen from `cam_pose` at time `t_s` to tracked map-frame people: the
/// per-frame work of a robot, whatever the keypoints' origin.
pub fn perceive(
    tracker: &mut Tracker,
    t_s: f64,
    model: &site::CameraModel,
    cam_pose: &nalgebra::Isometry3<f64>,
    seen: &[crowd_sim::Observed3d],
) -> Vec<Person> {
    let found = seen
        .iter()
        .filter_map(|o| see::see(&see::joints_in_map(model, cam_pose, &o.keypoints), &o.keypoints))
        .collect();
    perception::estimate::track_people(tracker, t_s, found)
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}
