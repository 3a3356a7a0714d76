//! edge-camera: one fixed CCTV camera. Keypoints in, map-frame people out: feet through
//! the camera's calibration to the floor, facing from the shoulder line, posture from the
//! keypoints and the track's speed, mask from a classifier on the head crop, tracked, and
//! published as a `DetectionFrame`. No image leaves the process.

pub mod calibrate;
pub mod draw;
pub mod locate;
pub mod mask;
pub mod overlay;
pub mod posture;
pub mod tools;
pub mod video;
/// The pose models live in the shared `perception` crate (the robot runs them too).
pub use perception::{pose, yolo};

use std::collections::HashMap;
use std::future::Future;
use std::path::PathBuf;

use anyhow::Context;
use crowd_sim::{Scenario, VirtualCamera, World};
use locate::SeatHint;
use node::{Health, Role, SimClock};
use perception::estimate::to_person;
use perception::track::{Detection, Tracked, Tracker};
use proto::{keys, DetectionFrame, Format, Person, Posture, Source, SourceKind};
use site::{CameraModel, GridGeometry, Site};
use zenoh::qos::CongestionControl;

/// Where keypoints come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceMode {
    /// The crowd simulator's virtual camera, at this camera's pose and intrinsics.
    Sim,
    /// Real video (`--video`, else site.toml's `source`): ffmpeg, pose, the calibration.
    Video,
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
    /// Video source overriding site.toml's `source` (file, image folder, rtsp:// URL).
    pub video: Option<String>,
    /// Calibration file (from `edge-camera calibrate`); without one a video camera
    /// calibrates itself from its first frames (files and folders only).
    pub calibration: Option<PathBuf>,
    /// How frames are cut for the pose model (`pose::PoseConfig::parse`).
    pub pose: pose::PoseConfig,
    /// The replay buffer's depth and an optional frame budget.
    pub replay: node::ReplayArgs,
    /// Run the mask classifier on every Nth pose frame (0: never; masks stay unknown).
    pub mask_every: u32,
    /// Local debugging only: head crops are written here as PPM files. Off by default;
    /// nothing of it is ever published.
    pub debug_dir: Option<PathBuf>,
    /// Run pose on every Nth frame (1: all); the frames between carry the tracks.
    pub pose_every: u32,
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
    if config.source == SourceMode::Video {
        return run_video(config, site, cam_cfg, shutdown).await;
    }
    let model = CameraModel::from_config(&cam_cfg);
    let session = config.zenoh.open(Role::Node).await?;
    let health = Health::new(keys::camera_process(&config.id));
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;
    let key = keys::detections(&site_id, SourceKind::Camera, &config.id);
    // Block: a detection is never dropped on the sending side; the replay buffer covers
    // what a dead link or router loses after it left.
    let publisher =
        node::replay_publisher(&session, &key, CongestionControl::Block, config.replay.replay_frames).await?;
    let seed = config.seed.unwrap_or(site.config.sim.seed);
    let mut world = World::new(&site, config.scenario.clone(), seed);
    let mut eye = VirtualCamera::new(model.clone(), config.noise_px, seed ^ fnv(&config.id));
    let mut pipeline = Pipeline::new(model.clone()).within(site.grid);
    let period_s = 1.0 / cam_cfg.fps.max(0.1);
    let source = Source { kind: SourceKind::Camera, id: config.id.clone() };
    let (base, mut sent) = (node::seq_base(), 0u64);
    let mut t = (config.clock.sim_now_s() / period_s).ceil() * period_s;
    tracing::info!(camera = %config.id, %key, fps = cam_cfg.fps, "Camera running");
    let work = async {
        loop {
            if config.replay.max_frames.is_some_and(|m| sent >= m) {
                tracing::info!(frames = sent, "Frame budget spent; serving the replay buffer until stopped");
                std::future::pending::<()>().await;
            }
            config.clock.sleep_until(t).await;
            // A process that falls behind skips frames rather than drifting: counted.
            let (caught_up, skipped) = config.clock.catch_up(t, period_s);
            health.dropped(skipped);
            // Latency here is the frame's work: simulate, perceive, encode and publish.
            let started = std::time::Instant::now();
            t = caught_up;
            world.advance_to(t);
            let people = pipeline
                .process(t, eye.observe(&world).iter().map(|o| &o.keypoints), |why| health.add(why.reason(), 1));
            sent += 1;
            let frame = DetectionFrame {
                version: proto::VERSION,
                source: source.clone(),
                seq: base + sent,
                stamp_ns: config.clock.stamp_ns(t),
                robot_pose: None,
                people,
            };
            match publisher.put(proto::encode(&frame, Format::Postcard)).await {
                Ok(()) => {
                    health.frame_out();
                    health.latency(started.elapsed());
                }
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

/// One pose result handed from the video thread to the publishing side.
struct PoseFrame {
    stamp_ns: u64,
    /// A refined calibration, adopted from this frame on.
    calibration: Option<calibrate::Calibration>,
    t_s: f64,
    keypoints: Vec<[[f32; 3]; 17]>,
    /// No pose ran on this frame (`pose_every`): the pipeline carries the tracks.
    carried: bool,
    /// P(mask) per person, where the head could be classified this frame.
    p_mask: Vec<Option<f32>>,
}

/// The real-video camera: a thread reads frames (ffmpeg) and runs pose; this task places,
/// tracks and publishes. Frames the thread cannot keep up with are dropped and counted.
async fn run_video(
    config: Config,
    site: Site,
    cam_cfg: site::CameraConfig,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    let site_id = site.id().to_string();
    let src = config.video.clone().unwrap_or_else(|| cam_cfg.source.clone());
    if src == "sim" {
        anyhow::bail!("camera `{}` has source \"sim\": give --video FILE|DIR|rtsp://..", config.id);
    }
    let input = video::VideoInput::parse(&src);
    let cal = match &config.calibration {
        Some(p) => tools::load_calibration(p)?,
        None if !input.is_stream() => {
            let out = std::env::temp_dir().join(format!("proxemap-{}-calibration.json", config.id));
            let from = tools::CalibrateFrom::Video { path: PathBuf::from(&src), frames: 300, pose: config.pose };
            tokio::task::block_in_place(|| tools::calibrate(from, body_stature(), &out))?
        }
        None => anyhow::bail!("a stream needs --calibration FILE (edge-camera calibrate)"),
    };
    tracing::info!(focal_px = cal.focal_px, tilt_rad = cal.tilt_rad, height_m = cal.height_m, "Calibration");
    let mut cam_at = cam_cfg.clone();
    (cam_at.width, cam_at.height) = (cal.width, cal.height);
    let model = cal.camera_model(&cam_at);
    let session = config.zenoh.open(Role::Node).await?;
    let health = Health::new(keys::camera_process(&config.id));
    let _token = node::serve_health(&session, &site_id, health.clone()).await?;
    let key = keys::detections(&site_id, SourceKind::Camera, &config.id);
    let publisher = node::publisher(&session, &key, CongestionControl::Block).await?;
    let opts = video::VideoOptions {
        size: Some((cal.width, cal.height)),
        realtime: !input.is_stream(),
        // A file plays at the simulation's pace, so its stamps keep up with the other sources'.
        rate: if input.is_stream() { 1.0 } else { config.clock.time_scale },
        loop_file: !input.is_stream(),
        ..video::VideoOptions::default()
    };
    let (is_stream, clock) = (input.is_stream(), config.clock);
    // Refits every 200 standing people over the newest 2000 (a manual calibration stays).
    let mut refiner = calibrate::Refiner::new(cal.clone(), tools::pose_auto_options(body_stature()), 200, 2000);
    let report_calibration = |c: &calibrate::Calibration| {
        health.set("calibration_samples", c.samples as u64);
        health.set("calibration_residual_cpx", (c.residual * 100.0).round() as u64);
    };
    report_calibration(&cal);
    let mut reader = video::VideoReader::new(input, opts);
    let stats = reader.stats();
    let stop = reader.stop_flag();
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Result<PoseFrame, String>>(2);
    let pose_cfg = config.pose;
    let (mask_every, debug_dir, pose_every) = (config.mask_every, config.debug_dir.clone(), config.pose_every.max(1));
    let mut n_read = 0u64;
    let skipped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let skipped_w = skipped.clone();
    let pose_thread = std::thread::spawn(move || {
        let mut model = match pose::PoseModel::from_env(2) {
            Ok(m) => m,
            Err(e) => {
                let _ = tx.blocking_send(Err(e.to_string()));
                return;
            }
        };
        let mut masks = match mask_every {
            0 => None,
            _ => match mask::MaskModel::from_env(1) {
                Ok(m) => Some(m),
                Err(e) => {
                    tracing::warn!(error = %e, "No mask classifier: masks stay unknown (deploy/setup-models)");
                    None
                }
            },
        };
        let mut n_frame = 0u64;
        let (mut opening, mut anchor) = (0u64, (0u64, 0.0f64));
        loop {
            let f = match reader.next_frame() {
                Ok(Some(f)) => f,
                Ok(None) => break,
                Err(e) => {
                    let _ = tx.blocking_send(Err(e.to_string()));
                    break;
                }
            };
            // Stream time, anchored at each opening's first frame: a live stream to the wall
            // clock, a file (played at the simulation's pace) to the simulation clock.
            if f.opening != opening {
                let now = if is_stream { node::now_ns() } else { clock.stamp_ns(clock.sim_now_s()) };
                (opening, anchor) = (f.opening, (now, f.pts_s));
            }
            let stamp_ns = anchor.0 + ((f.pts_s - anchor.1).max(0.0) * 1e9) as u64;
            n_read += 1;
            // A frame more than a second old is not worth pose: a camera that cannot keep up
            // drops frames (counted) rather than falling ever further behind.
            let now = if is_stream { node::now_ns() } else { clock.stamp_ns(clock.sim_now_s()) };
            if now > stamp_ns + 1_000_000_000 {
                skipped_w.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                continue;
            }
            if !(n_read - 1).is_multiple_of(u64::from(pose_every)) {
                let t_s = stamp_ns as f64 / 1e9;
                let pf = PoseFrame {
                    stamp_ns,
                    calibration: None,
                    t_s,
                    keypoints: Vec::new(),
                    carried: true,
                    p_mask: Vec::new(),
                };
                if tx.try_send(Ok(pf)).is_err() {
                    skipped_w.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
                continue;
            }
            let found = match model.detect(&f.rgb, f.width, f.height, &pose_cfg) {
                Ok(found) => found,
                Err(e) => {
                    tracing::warn!(error = %e, "Pose failed on a frame");
                    continue;
                }
            };
            // Standing people keep refining the calibration.
            let mut calibration = None;
            for hf in found.iter().filter_map(tools::head_feet) {
                if let Some(c) = refiner.add(hf) {
                    calibration = Some(c.clone());
                }
            }
            let keypoints: Vec<[[f32; 3]; 17]> = found.into_iter().map(|d| d.keypoints).collect();
            n_frame += 1;
            let mut p_mask = vec![None; keypoints.len()];
            if let Some(m) = masks.as_mut().filter(|_| n_frame.is_multiple_of(u64::from(mask_every.max(1)))) {
                match m.for_people(&f.rgb, f.width, f.height, &keypoints) {
                    Ok(p) => p_mask = p,
                    Err(e) => tracing::warn!(error = %e, "Mask classifier failed on a frame"),
                }
                if let Some(dir) = &debug_dir {
                    tools::write_head_crops(dir, n_frame, &f.rgb, f.width, f.height, &keypoints, &p_mask);
                }
            }
            let t_s = stamp_ns as f64 / 1e9;
            match tx.try_send(Ok(PoseFrame { stamp_ns, calibration, t_s, keypoints, carried: false, p_mask })) {
                Ok(()) => {}
                Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => {
                    skipped_w.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
                Err(_) => break,
            }
        }
    });
    // MoveNet's keypoint scores run lower than the simulator's: a lower bar for confident.
    let mut pipeline = Pipeline::new(model).within(site.grid);
    pipeline.tracker = Tracker::new(1.0, 1.0).with_scores(0.35, 0.15);
    let source = Source { kind: SourceKind::Camera, id: config.id.clone() };
    let mut seq = node::seq_base();
    tracing::info!(camera = %config.id, %key, source = %src, "Video camera running");
    let work = async {
        while let Some(item) = rx.recv().await {
            let pf = match item {
                Ok(pf) => pf,
                Err(e) => return Err(anyhow::anyhow!(e)),
            };
            let ord = std::sync::atomic::Ordering::Relaxed;
            health.set("video_frames", stats.frames.load(ord));
            health.set("video_lost", stats.lost.load(ord));
            health.set("video_reopened", stats.reopened.load(ord));
            health.set("frames_skipped", skipped.load(ord));
            if let Some(c) = &pf.calibration {
                pipeline.set_model(c.camera_model(&cam_at));
                health.add("calibration_updates", 1);
                report_calibration(c);
                tracing::info!(
                    focal_px = c.focal_px,
                    tilt_rad = c.tilt_rad,
                    height_m = c.height_m,
                    samples = c.samples,
                    "Calibration refined"
                );
            }
            let people = if pf.carried {
                pipeline.carry(pf.t_s)
            } else {
                let seen = pf.keypoints.iter().zip(pf.p_mask.iter().copied());
                pipeline.process_observed(pf.t_s, seen, |why| health.add(why.reason(), 1))
            };
            seq += 1;
            let frame = DetectionFrame {
                version: proto::VERSION,
                source: source.clone(),
                seq,
                stamp_ns: pf.stamp_ns,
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
        }
        Ok(())
    };
    let result = tokio::select! {
        _ = shutdown => Ok(()),
        r = work => r,
    };
    // The pose thread ends at its next frame; wait for it so no inference runs while the
    // process tears ONNX Runtime down.
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = tokio::task::spawn_blocking(move || pose_thread.join()).await;
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    result
}

fn body_stature() -> f64 {
    perception::body::REFERENCE_STATURE_M
}

/// Keypoints to tracked map-frame people: the per-frame work of a camera, whatever the
/// keypoints' origin (the simulator's virtual camera or a pose model).
pub struct Pipeline {
    model: CameraModel,
    tracker: Tracker,
    /// Per track: the seat, and the posture and mask votes along it.
    seats: HashMap<u64, (Seat, posture::PostureVote, mask::MaskVote)>,
    /// The site's grid: people placed off it are not published (the hub would refuse
    /// the whole frame).
    floor: Option<GridGeometry>,
    /// Each track's last published person, velocity and time, for frames without pose.
    last: HashMap<u64, (Person, [f64; 2], f64)>,
}

/// How long a track is carried without pose before it is left out, seconds.
pub const CARRY_S: f64 = 0.5;

/// Whether a track sits, smoothed over frames: one frame's nose height is noisy near the
/// seated threshold, and a person who flipped between feet and seat every frame would jump
/// half a metre, break their track and be counted twice across cameras.
#[derive(Debug, Clone, Copy)]
struct Seat {
    /// Running share of recent frames that said seated.
    score: f64,
    seated: bool,
    /// Smoothed hips-minus-feet offset while seated.
    offset_m: Option<[f64; 2]>,
    last_s: f64,
}

impl Seat {
    /// Weight of the newest frame in the running share.
    const ALPHA: f64 = 0.25;
    /// Hysteresis: sits above `UP`, stands below `DOWN`.
    const UP: f64 = 0.6;
    const DOWN: f64 = 0.4;

    fn new(hint: SeatHint, t_s: f64) -> Seat {
        let score = if hint.seated { 1.0 } else { 0.0 };
        Seat { score, seated: hint.seated, offset_m: hint.seat_offset_m, last_s: t_s }
    }

    fn update(&mut self, hint: SeatHint, t_s: f64) {
        self.score += Self::ALPHA * (f64::from(u8::from(hint.seated)) - self.score);
        self.seated = if self.seated { self.score >= Self::DOWN } else { self.score > Self::UP };
        if let Some(o) = hint.seat_offset_m {
            self.offset_m = Some(match self.offset_m {
                Some(m) => [m[0] + 0.3 * (o[0] - m[0]), m[1] + 0.3 * (o[1] - m[1])],
                None => o,
            });
        }
        self.last_s = t_s;
    }
}

impl Pipeline {
    /// Places people through `model` from now on (a refined calibration).
    pub fn set_model(&mut self, model: CameraModel) {
        self.model = model;
    }

    pub fn new(model: CameraModel) -> Pipeline {
        Pipeline { model, tracker: Tracker::new(1.0, 1.0), seats: HashMap::new(), floor: None, last: HashMap::new() }
    }

    /// Drops people placed off `floor`, reporting them as `off_map`.
    pub fn within(mut self, floor: GridGeometry) -> Pipeline {
        self.floor = Some(floor);
        self
    }

    /// One frame at time `t_s`; people that cannot be placed are reported to `unplaced`.
    pub fn process<'a>(
        &mut self,
        t_s: f64,
        keypoints: impl Iterator<Item = &'a [[f32; 3]; 17]>,
        unplaced: impl FnMut(locate::Unplaced),
    ) -> Vec<Person> {
        self.process_observed(t_s, keypoints.map(|k| (k, None)), unplaced)
    }

    /// One frame at time `t_s` with each person's P(mask) from their head crop, if any.
    pub fn process_observed<'a>(
        &mut self,
        t_s: f64,
        people_seen: impl Iterator<Item = (&'a [[f32; 3]; 17], Option<f32>)>,
        mut unplaced: impl FnMut(locate::Unplaced),
    ) -> Vec<Person> {
        let mut found = Vec::new();
        for (k, p_mask) in people_seen {
            match locate::locate(&self.model, k) {
                Ok((l, hint)) => {
                    let ev = posture::evidence(k, hint.seated, l.nose_height_m);
                    found.push(Detection { pos_m: l.pos_m, score: l.conf, data: (l, hint, ev, p_mask) })
                }
                Err(why) => unplaced(why),
            }
        }
        let tracked = self.tracker.update(t_s, found);
        let mut people = Vec::with_capacity(tracked.len());
        for tr in tracked {
            let (estimate, hint, ev, p_mask) = tr.data;
            let speed = tr.vel_mps[0].hypot(tr.vel_mps[1]);
            let (seat, vote, masks) = *self
                .seats
                .entry(tr.id)
                .and_modify(|(s, v, m)| {
                    s.update(hint, t_s);
                    v.add(ev, speed);
                    m.add(p_mask);
                })
                .or_insert_with(|| {
                    let (mut v, mut m) = (posture::PostureVote::default(), mask::MaskVote::default());
                    v.add(ev, speed);
                    m.add(p_mask);
                    (Seat::new(hint, t_s), v, m)
                });
            let mut person =
                to_person(Tracked { id: tr.id, pos_m: tr.pos_m, vel_mps: tr.vel_mps, hits: tr.hits, data: estimate });
            if let (true, Some(o)) = (seat.seated, seat.offset_m) {
                person.pos_map_m = [(tr.pos_m[0] + o[0]) as f32, (tr.pos_m[1] + o[1]) as f32];
            }
            match vote.state() {
                Posture::Unknown if seat.seated => person.posture = Posture::Sitting,
                Posture::Unknown => {}
                p => person.posture = p,
            }
            person.mask = masks.state();
            let [x, y] = person.pos_map_m;
            if self.floor.is_some_and(|g| g.cell_of(f64::from(x), f64::from(y)).is_none()) {
                tracing::debug!(x, y, "Placed off the map");
                unplaced(locate::Unplaced::OffMap);
                continue;
            }
            self.last.insert(tr.id, (person.clone(), tr.vel_mps, t_s));
            people.push(person);
        }
        // Tracks the tracker has let go of (ids never come back).
        self.seats.retain(|_, (s, _, _)| t_s - s.last_s <= 5.0);
        self.last.retain(|_, (_, _, t)| t_s - *t <= CARRY_S);
        people
    }

    /// A frame without pose (`--pose-every N`): the tracks seen in the last `CARRY_S`
    /// moved on at their tracked velocity (the Kalman filter's constant-velocity
    /// prediction), everything else as last published; off-map ones are left out.
    pub fn carry(&self, t_s: f64) -> Vec<Person> {
        let mut out: Vec<Person> = self
            .last
            .values()
            .filter(|(_, _, t)| (0.0..=CARRY_S).contains(&(t_s - t)))
            .filter_map(|(p, v, t)| {
                let dt = t_s - t;
                let mut p = p.clone();
                p.pos_map_m = [p.pos_map_m[0] + (v[0] * dt) as f32, p.pos_map_m[1] + (v[1] * dt) as f32];
                let [x, y] = p.pos_map_m;
                let on = self.floor.is_none_or(|g| g.cell_of(f64::from(x), f64::from(y)).is_some());
                on.then_some(p)
            })
            .collect();
        out.sort_by_key(|p| p.track);
        out
    }
}

/// A stable 64-bit hash of an id, to give each virtual sensor its own noise stream.
pub fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crowd_sim::{skeleton, SimPerson};
    use proto::MaskState;

    fn cam1() -> (CameraModel, GridGeometry) {
        let site = Site::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt")).expect("site");
        (CameraModel::from_config(&site.config.cameras[0]), site.grid)
    }

    /// The keypoints cam-1 sees of `p`, with a deterministic +-1.5 px wobble per frame.
    fn seen(model: &CameraModel, p: &SimPerson, n: u32) -> [[f32; 3]; 17] {
        let mut k = [[0.0f32; 3]; 17];
        for (j, pt) in skeleton(p).iter().enumerate() {
            let (u, v, _) = model.project(pt).expect("in front of the camera");
            let w = f64::from((n * 7 + j as u32 * 13) % 7) / 2.0 - 1.5;
            k[j] = [(u + w) as f32, (v - w) as f32, 0.9];
        }
        k
    }

    fn person(posture: Posture) -> SimPerson {
        SimPerson {
            id: 1,
            pos_m: [6.0, 5.0],
            facing_rad: std::f64::consts::PI,
            speed_mps: 0.0,
            height_m: 1.7,
            shoulder_m: 0.4,
            hip_m: 0.3,
            posture,
            mask: MaskState::Unknown,
        }
    }

    /// Seated, a person is placed at their seat, not at their feet half a metre ahead, and
    /// stays seated from frame to frame; standing, at their feet.
    #[test]
    fn seated_people_are_placed_on_their_seat() {
        let (model, grid) = cam1();
        for (posture, want) in [(Posture::Sitting, Posture::Sitting), (Posture::Standing, Posture::Standing)] {
            let p = person(posture);
            let mut pipe = Pipeline::new(model.clone()).within(grid);
            for n in 0..30 {
                let k = seen(&model, &p, n);
                let out = pipe.process(f64::from(n) * 0.1, std::iter::once(&k), |why| panic!("unplaced: {why:?}"));
                assert_eq!(out.len(), 1);
                let q = &out[0];
                let err = (f64::from(q.pos_map_m[0]) - p.pos_m[0]).hypot(f64::from(q.pos_map_m[1]) - p.pos_m[1]);
                assert!(err < 0.15, "{posture:?} frame {n}: placed {err:.2} m from the truth");
                assert_eq!(q.posture, want, "frame {n}");
                assert_eq!(q.track, out[0].track);
            }
            // The feet alone would be wrong for the seated person.
            let (feet, hint) = locate::locate(&model, &seen(&model, &p, 0)).expect("placed");
            let off = (feet.pos_m[0] - p.pos_m[0]).hypot(feet.pos_m[1] - p.pos_m[1]);
            assert_eq!(hint.seated, posture == Posture::Sitting);
            assert_eq!(off > 0.3, posture == Posture::Sitting, "feet {off:.2} m from the seat");
        }
    }

    /// Frames without pose carry a walker on at the tracked velocity, for `CARRY_S` only.
    #[test]
    fn frames_without_pose_carry_tracks_briefly() {
        let (model, grid) = cam1();
        let mut pipe = Pipeline::new(model.clone()).within(grid);
        let mut p = person(Posture::Walking);
        p.facing_rad = 0.0;
        for n in 0..20 {
            p.pos_m = [4.0 + 0.12 * f64::from(n), 5.0];
            pipe.process(f64::from(n) * 0.1, std::iter::once(&seen(&model, &p, n)), |_| {});
        }
        let last_s = 1.9;
        let carried = pipe.carry(last_s + 0.3);
        assert_eq!(carried.len(), 1);
        let x = f64::from(carried[0].pos_map_m[0]);
        let want = p.pos_m[0] + 1.2 * 0.3;
        assert!((x - want).abs() < 0.15, "carried to x {x:.2}, walker would be at {want:.2}");
        assert!(pipe.carry(last_s + CARRY_S + 0.1).is_empty(), "a track is carried for CARRY_S only");
    }

    /// Someone the calibration places off the site's map is not published, and is counted.
    #[test]
    fn people_off_the_map_are_dropped_and_counted() {
        let (model, grid) = cam1();
        let mut p = person(Posture::Standing);
        p.pos_m = [-0.5, 5.0];
        let mut pipe = Pipeline::new(model.clone()).within(grid);
        let mut why = Vec::new();
        let out = pipe.process(0.0, std::iter::once(&seen(&model, &p, 0)), |w| why.push(w));
        assert!(out.is_empty());
        assert_eq!(why, vec![locate::Unplaced::OffMap]);
    }
}
