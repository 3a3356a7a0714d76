//! robot-agent: one patrol robot. It drives a zig-zag patrol over the site's free floor on
//! a simulated base, sees people with its RGB-D head camera, places them in the map frame,
//! tracks them, and publishes its pose and detection frames (with its own pose in them).

pub mod alarm;
pub mod bag;
pub mod depth;
pub mod eval;
pub mod image;
pub mod patrol;
pub mod rgbd;
pub mod ros_source;
pub mod see;
pub mod sim;
pub mod state;
/// The transform buffer lives in the `ros2` crate: the cleaner's ROS 2 base reads `/tf` too.
pub use ros2::tf;

use std::future::Future;
use std::path::PathBuf;

use anyhow::Context;
use crowd_sim::{Scenario, VirtualRgbd};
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
    /// An MCAP recording (`--mcap FILE`, `--speed`, `--keypoints`): our own (Foxglove
    /// schemas, JSON) or what `ros2 bag record -s mcap` writes (profile `ros2`, CDR), the
    /// latter read by the ROS 2 topic and frame flags.
    Mcap,
    /// A real robot's ROS 2 topics, live on Zenoh (rmw_zenoh or zenoh-bridge-ros2dds
    /// keys): RGB-D, camera info, `/tf` and `/tf_static`.
    Ros2,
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
    /// Mean (the paper's eq. 1) or median over the 10x10 depth window.
    pub depth_window: depth::Window,
    /// The patrol's state file (resume after a restart).
    pub state: Option<PathBuf>,
    /// `--source mcap`: the file, the playback speed (0 = as fast as possible), and where
    /// the colour keypoints come from.
    pub mcap: Option<PathBuf>,
    pub speed: f64,
    pub keypoints: Option<bag::Keypoints>,
    /// `--source ros2` and ROS 2 recordings: key mapping, topics, frames.
    pub ros2: ros_source::Ros2Args,
}

/// The head camera's image size; its focal length follows from the site's field of view.
const CAM_W: u32 = 640;
const CAM_H: u32 = 480;
/// Head camera tilt below horizontal.
pub const CAM_PITCH_RAD: f64 = 0.15;
/// Base clearance from obstacles when planning.
const ROBOT_CLEARANCE_M: f64 = 0.35;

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
    let mut out = Outlet::new(&session, &site, &config, health.clone()).await?;
    let window = config.depth_window;
    let work = async {
        match &config.source {
            SourceMode::Sim => run_sim(&config, &site, &rc, &health, &mut out, window).await,
            SourceMode::Mcap => {
                let path = config.mcap.as_ref().context("--source mcap needs --mcap FILE")?;
                let ros = bag::is_ros2(path)?;
                let keypoints = match (config.keypoints, ros) {
                    (Some(k), _) => k,
                    // A ROS 2 recording has only the camera's images: the pose model.
                    (None, true) => bag::Keypoints::Pose,
                    (None, false) => anyhow::bail!("--source mcap needs --keypoints"),
                };
                let counts = bag::play(path, config.speed, keypoints, window, &config.ros2, &health, &mut out).await?;
                tracing::info!(?counts, "Recording played; serving the replay buffer until stopped");
                std::future::pending::<anyhow::Result<()>>().await
            }
            SourceMode::Ros2 => ros_source::run(&session, &config.ros2, &config.id, window, &health, &mut out).await,
        }
    };
    tokio::select! {
        _ = shutdown => {}
        r = work => r?,
    }
    let down = node::Shutdown::begin(node::NODE_SHUTDOWN);
    down.close_session(&session, node::SESSION_CLOSE).await?;
    down.finish()
}

/// The simulated robot driven in (simulated) real time.
async fn run_sim(
    config: &Config,
    site: &Site,
    rc: &site::RobotConfig,
    health: &Health,
    out: &mut Outlet,
    window: depth::Window,
) -> anyhow::Result<()> {
    let seed = config.seed.unwrap_or(site.config.sim.seed);
    let t0 = config.clock.sim_now_s();
    let mut rig = sim::SimRig::new(site, rc, config.scenario.clone(), seed, t0)?;
    let mut keeper = match &config.state {
        Some(p) => Some(state::Keeper::open(p.clone(), &mut rig.patrol, health)),
        None => None,
    };
    if let Some(k) = &keeper {
        out.seq = out.seq.max(k.resume_seq);
    }
    tracing::info!(robot = %config.id, waypoints = rig.patrol.waypoints.len(), next = rig.patrol.next_wp, "Patrol planned");
    let resumed_at = out.seq;
    let mut perceiver = rgbd::Perceiver::new(window);
    perceiver.tf.insert(tf::BASE, tf::CAMERA, None, rig.base_from_camera());
    let mut odo_m = 0.0f64;
    loop {
        if config.replay.max_frames.is_some_and(|m| out.seq >= m + resumed_at) {
            tracing::info!(frames = out.seq, "Frame budget spent; serving the replay buffer until stopped");
            std::future::pending::<()>().await;
        }
        config.clock.sleep_until(rig.t + sim::SUB_S).await;
        let (d, events) = rig.step(|| health.add("unreachable_waypoints", 1));
        odo_m += d;
        let started = std::time::Instant::now();
        for ev in events {
            match ev {
                sim::SimEvent::Tf(t, m) => perceiver.tf.insert(tf::MAP, tf::BASE, Some(t), m),
                sim::SimEvent::Frame(f) => {
                    health.frame_in();
                    perceiver.push(f.frame);
                }
            }
        }
        for o in perceiver.poll() {
            let pose = perceiver.map_from_base(o.stamp_s);
            out.frame(&o, pose, rig.patrol.base.speed, started).await;
        }
        out.counts(&perceiver.counts);
        health.set("odometry_cm", (odo_m * 100.0) as u64);
        health.set("waypoints_done", rig.patrol.next_wp as u64);
        if let Some(k) = &mut keeper {
            k.save(&rig.patrol, out.seq, health);
        }
        // Falling far behind simulated time: jump rather than drift, and count it.
        let (caught_up, skipped) = config.clock.catch_up(rig.t, sim::SUB_S);
        if caught_up > rig.t + sim::SUB_S / 2.0 {
            health.dropped(skipped);
            rig.skip_to(caught_up);
        }
    }
}

/// Where a robot's results go: detections, its pose, its alarms.
pub struct Outlet {
    det_pub: zenoh_ext::AdvancedPublisher<'static>,
    pose_pub: zenoh_ext::AdvancedPublisher<'static>,
    alert_pub: zenoh::pubsub::Publisher<'static>,
    alert_sub: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    alarms: alarm::Alarms,
    health: std::sync::Arc<Health>,
    clock: SimClock,
    source: Source,
    robot: String,
    limits: proto::Limits,
    pub seq: u64,
}

impl Outlet {
    pub async fn new(
        session: &zenoh::Session,
        site: &Site,
        config: &Config,
        health: std::sync::Arc<Health>,
    ) -> anyhow::Result<Outlet> {
        let site_id = site.id().to_string();
        let det_key = keys::detections(&site_id, SourceKind::Robot, &config.id);
        let pose_key = keys::robot_pose(&site_id, &config.id);
        let depth = config.replay.replay_frames;
        // Block: detections are never dropped on the sending side; the replay buffer covers
        // what a dead link or router loses after they left.
        let det_pub = node::replay_publisher(session, &det_key, CongestionControl::Block, depth).await?;
        // Poses are a state stream: a late one is worthless, so they may be dropped.
        // They still go through a replay buffer, so a subscriber can fetch the recent track.
        let pose_pub = node::replay_publisher(session, &pose_key, CongestionControl::Drop, depth).await?;
        // Alerts: the hub's are heard, the robot's own alarms go out on the same key.
        let alert_key = keys::alerts(&site_id);
        let alert_sub = session.declare_subscriber(&alert_key).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        let alert_pub = node::publisher(session, &alert_key, CongestionControl::Block).await?;
        let alarms = alarm::Alarms::new(
            &site.config,
            keys::robot_process(&config.id),
            alarm::AlarmConfig::default(),
            node::now_ns() / 1_000,
        );
        Ok(Outlet {
            det_pub,
            pose_pub,
            alert_pub,
            alert_sub,
            alarms,
            health,
            clock: config.clock,
            source: Source { kind: SourceKind::Robot, id: config.id.clone() },
            robot: config.id.clone(),
            limits: proto::Limits::default(),
            seq: node::seq_base(),
        })
    }

    /// Simulated "now" of the robot's clock, seconds.
    pub fn sim_now_s(&self) -> f64 {
        self.clock.sim_now_s()
    }

    /// The perception counters on the health key.
    pub fn counts(&self, c: &rgbd::Counts) {
        self.health.set("people_out", c.people_out);
        self.health.set("depth_misses", c.depth_misses);
        self.health.set("stale_transforms", c.stale_transforms);
        self.health.set("missing_transforms", c.missing_transforms);
    }

    /// Publishes one processed frame, the robot's pose at its stamp, and any alarms.
    pub async fn frame(
        &mut self,
        o: &rgbd::Output,
        map_from_base: Option<nalgebra::Isometry3<f64>>,
        speed_mps: f64,
        started: std::time::Instant,
    ) {
        let t = o.stamp_s;
        let pose = map_from_base.map(|m| Pose2 {
            pos_map_m: [m.translation.x as f32, m.translation.y as f32],
            yaw_rad: wrap(m.rotation.euler_angles().2) as f32,
        });
        let mut events = Vec::new();
        while let Ok(Some(sample)) = self.alert_sub.try_recv() {
            match node::decode_bytes::<proto::Alert>(sample.payload(), sample.encoding(), &self.limits) {
                Ok(a) => events.extend(self.alarms.heard(a)),
                Err(e) => self.health.reject(e.reason()),
            }
        }
        if let Some(p) = pose {
            let here = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
            let ids: Vec<u64> = o.people.iter().map(|p| p.track).collect();
            events.extend(self.alarms.step(t, here, &ids));
        }
        for mut ev in events {
            ev.stamp_ns = self.clock.stamp_ns(t);
            match ev.state {
                proto::AlertState::Raised => {
                    tracing::warn!(id = ev.id, "{}", ev.message);
                    if alarm::speak(&ev.message) {
                        self.health.add("alarms_spoken", 1);
                    }
                    self.health.add("alarms_raised", 1);
                }
                proto::AlertState::Cleared => tracing::info!(id = ev.id, "{}", ev.message),
            }
            if let Err(error) = self.alert_pub.put(proto::encode(&ev, Format::Postcard)).await {
                self.health.dropped(1);
                tracing::warn!(%error, "Alarm not published");
            }
        }
        self.seq += 1;
        let frame = DetectionFrame {
            version: proto::VERSION,
            source: self.source.clone(),
            seq: self.seq,
            stamp_ns: self.clock.stamp_ns(t),
            robot_pose: pose,
            people: o.people.clone(),
        };
        match self.det_pub.put(proto::encode(&frame, Format::Postcard)).await {
            Ok(()) => {
                self.health.frame_out();
                self.health.latency(started.elapsed());
            }
            Err(error) => {
                self.health.dropped(1);
                tracing::warn!(%error, "Frame not published");
            }
        }
        if let Some(pose) = pose {
            let rp = RobotPose {
                version: proto::VERSION,
                robot: self.robot.clone(),
                stamp_ns: self.clock.stamp_ns(t),
                pose,
                speed_mps: speed_mps as f32,
            };
            if let Err(error) = self.pose_pub.put(proto::encode(&rp, Format::Postcard)).await {
                tracing::debug!(%error, "Pose not published");
            }
        }
    }
}

/// `robot-agent eval`: the simulated robot, run as fast as it computes, scored against
/// the simulator's truth.
pub fn eval_sim(
    site_dir: &std::path::Path,
    robot: Option<&str>,
    warmup_s: f64,
    seconds: f64,
    seed: Option<u64>,
    scenario: Scenario,
    window: depth::Window,
) -> anyhow::Result<eval::Figures> {
    let site = Site::load(site_dir)?;
    // The crowd fills the site for `warmup_s` before the robot starts.
    let (rc, mut rig) = sim::SimRig::of_robot(&site, robot, scenario, seed, warmup_s)?;
    let mut perceiver = rgbd::Perceiver::new(window);
    perceiver.tf.insert(tf::BASE, tf::CAMERA, None, rig.base_from_camera());
    let range_m = rc.range_m.min(5.0);
    let mut scorer = eval::Scorer::new(range_m);
    let mut truths = std::collections::VecDeque::new();
    let intr = rig.intrinsics();
    while rig.t < warmup_s + seconds {
        let (_, events) = rig.step(|| {});
        for ev in events {
            match ev {
                sim::SimEvent::Tf(t, m) => perceiver.tf.insert(tf::MAP, tf::BASE, Some(t), m),
                sim::SimEvent::Frame(f) => {
                    truths.push_back((f.frame.stamp_s, f.truth.clone()));
                    perceiver.push(f.frame);
                }
            }
        }
        for o in perceiver.poll() {
            while truths.front().is_some_and(|(s, _)| *s < o.stamp_s) {
                truths.pop_front();
            }
            if let Some((_, truth)) = truths.front() {
                scorer.add(&o, truth, &intr.model(o.map_from_camera));
            }
        }
    }
    perceiver.finish();
    let name = format!("{window:?}").to_lowercase();
    Ok(scorer.figures(seconds, "sim", &name, perceiver.counts))
}

/// The robot's simulated head camera: its intrinsics follow from the site's field of view.
pub fn head_camera(rc: &site::RobotConfig, seed: u64) -> VirtualRgbd {
    let fx = f64::from(CAM_W) / 2.0 / (rc.hfov_rad / 2.0).tan();
    let intrinsics = site::Intrinsics {
        width: CAM_W,
        height: CAM_H,
        fx,
        fy: fx,
        cx: f64::from(CAM_W) / 2.0,
        cy: f64::from(CAM_H) / 2.0,
    };
    VirtualRgbd::new(intrinsics, 0.02, rc.range_m, seed ^ 0x5eed_0b07)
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

/// Keypoints that carry their own exact depth (the simulator's `Observed3d`) to tracked
/// map-frame people. The fleet accuracy harness (`accuracy/`) uses it; robot-agent itself
/// takes depth from the rendered depth image (`rgbd`).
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
