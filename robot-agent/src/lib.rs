//! robot-agent: one patrol robot. It drives a zig-zag patrol over the site's free floor on
//! a simulated base, sees people with its RGB-D head camera, places them in the map frame,
//! tracks them, and publishes its pose and detection frames (with its own pose in them).

pub mod patrol;
pub mod see;

use std::future::Future;
use std::path::PathBuf;

use anyhow::Context;
use crowd_sim::{Scenario, VirtualRgbd, World};
use nalgebra::Vector3;
use node::{Health, Role, SimClock};
use patrol::Base;
use perception::body;
use perception::track::{Detection, Tracker};
use proto::{keys, DetectionFrame, Format, MaskState, Person, Pose2, RobotPose, Source, SourceKind};
use site::Site;
use zenoh::bytes::Encoding;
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
    let det_pub = session
        .declare_publisher(det_key.clone())
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        .congestion_control(CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("declaring publisher {det_key}: {e}"))?;
    // Poses are a state stream: a late one is worthless, so they may be dropped.
    let pose_pub = session
        .declare_publisher(pose_key.clone())
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        .congestion_control(CongestionControl::Drop)
        .await
        .map_err(|e| anyhow::anyhow!("declaring publisher {pose_key}: {e}"))?;

    let grid = nav::NavGrid::new(&site.map, ROBOT_CLEARANCE_M, ROBOT_CLEARANCE_M - 0.1);
    let lateral = 2.0 * rc.range_m * (rc.hfov_rad / 2.0).tan();
    let spacing = (0.7 * lateral).clamp(1.0, 2.0 * rc.range_m);
    let waypoints = patrol::zigzag_waypoints(&grid, spacing);
    anyhow::ensure!(!waypoints.is_empty(), "no free floor to patrol");
    tracing::info!(robot = %config.id, lanes_spacing_m = spacing, waypoints = waypoints.len(), "Patrol planned");

    let fx = f64::from(CAM_W) / 2.0 / (rc.hfov_rad / 2.0).tan();
    let seed = config.seed.unwrap_or(site.config.sim.seed);
    let mut world = World::new(&site, config.scenario.clone(), seed);
    let mut eye = VirtualRgbd::new(
        CAM_W,
        CAM_H,
        fx,
        fx,
        f64::from(CAM_W) / 2.0,
        f64::from(CAM_H) / 2.0,
        0.02,
        rc.range_m,
        seed ^ 0x5eed_0b07,
    );
    let mut base = Base {
        pos: [rc.start[0], rc.start[1]],
        yaw: rc.start[2],
        speed: 0.0,
        max_speed: rc.max_speed_mps,
        accel: rc.accel_mps2,
        yaw_rate: 1.5,
    };
    let mut tracker = Tracker::new(1.0, 1.5);
    let source = Source { kind: SourceKind::Robot, id: config.id.clone() };
    let frame_every = ((1.0 / rc.fps.max(0.1)) / STEP_S).round().max(1.0) as u64;
    let (mut next_wp, mut path): (usize, Vec<[f64; 2]>) = (0, Vec::new());
    let mut t = (config.clock.sim_now_s() / STEP_S).ceil() * STEP_S;
    let (mut step_n, mut seq, mut odo_m) = (0u64, 0u64, 0.0f64);
    let work = async {
        loop {
            config.clock.sleep_until(t).await;
            if path.is_empty() {
                let goal = waypoints[next_wp % waypoints.len()];
                next_wp += 1;
                match grid.plan(base.pos, goal) {
                    Some(p) => path = p,
                    None => health.add("unreachable_waypoints", 1),
                }
            }
            odo_m += base.step(&mut path, STEP_S);
            step_n += 1;
            if step_n % frame_every == 0 {
                world.advance_to(t);
                let cam_pose = site::camera_pose(
                    Vector3::new(base.pos[0], base.pos[1], rc.camera_height_m),
                    base.yaw,
                    CAM_PITCH_RAD,
                );
                let model = eye.model_at(&cam_pose);
                let dets: Vec<Detection<see::Seen3d>> = eye
                    .observe(&world, &cam_pose)
                    .iter()
                    .filter_map(|o| see::see(&see::joints_in_map(&model, &cam_pose, &o.keypoints), &o.keypoints))
                    .map(|s| Detection { pos_m: s.pos_m, data: s })
                    .collect();
                let people = tracker
                    .update(t, dets)
                    .into_iter()
                    .map(|tr| {
                        let s = tr.data;
                        let speed = tr.vel_mps[0].hypot(tr.vel_mps[1]);
                        Person {
                            track: tr.id,
                            pos_map_m: [tr.pos_m[0] as f32, tr.pos_m[1] as f32],
                            facing_rad: s.facing_rad as f32,
                            facing_conf: s.facing_conf.clamp(0.0, 1.0) as f32,
                            height_m: s.height_m.map(|v| v as f32),
                            shoulder_m: s.shoulder_m.map(|v| v as f32),
                            hip_m: s.hip_m.map(|v| v as f32),
                            posture: body::posture(s.nose_height_m, body::REFERENCE_STATURE_M, speed),
                            mask: MaskState::Unknown,
                            conf: s.conf.clamp(0.0, 1.0) as f32,
                        }
                    })
                    .collect();
                let pose =
                    Pose2 { pos_map_m: [base.pos[0] as f32, base.pos[1] as f32], yaw_rad: wrap(base.yaw) as f32 };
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
                    Ok(()) => health.frame_out(),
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
                    speed_mps: base.speed as f32,
                };
                if let Err(error) = pose_pub.put(proto::encode(&rp, Format::Postcard)).await {
                    tracing::debug!(%error, "Pose not published");
                }
                health.set("odometry_cm", (odo_m * 100.0) as u64);
                health.set("waypoints_done", next_wp as u64);
            }
            t += STEP_S;
            // Falling far behind simulated time: jump rather than drift, and count it.
            let now = config.clock.sim_now_s();
            if now - t > 1.0 {
                let skip = ((now - t) / STEP_S).floor();
                health.dropped(skip as u64);
                t += skip * STEP_S;
            }
        }
    };
    tokio::select! {
        _ = shutdown => {}
        _ = work => {}
    }
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}
