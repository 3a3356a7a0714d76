//! `proxemap-tools ros2-robot-bench`: plays a robot's RGB-D stream at a live
//! `robot-agent --source ros2` over rmw_zenoh keys and measures how late its people come.
//!
//! Colour is real video (frames of a file through ffmpeg, scaled to the size asked for);
//! depth is a flat 3 m (no real depth is at hand here), the camera info a pinhole of 60°
//! across, `/tf` map -> base_footprint at every frame's stamp and `/tf_static` base ->
//! camera. Each frame is stamped when it is sent; a detection frame carries the stamp of
//! its colour, so its lateness on arrival is the whole path: Zenoh both ways, pairing, the
//! pose model, placing, tracking, publishing. Frames the robot drops as stale (a newer pair
//! came while the model ran) have no detection frame; the robot's health counts them.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{keys, DetectionFrame, Limits, SourceKind};
use ros2::msg::{
    CameraInfo, Header, Image, Message, Quaternion, TfMessage, Time, Transform, TransformStamped, Vector3,
};
use ros2::{Mapping, Publisher, Qos};

#[derive(Debug, Clone, clap::Args)]
pub struct RobotBenchArgs {
    /// The video whose frames are the colour images.
    #[arg(long)]
    pub video: std::path::PathBuf,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    #[arg(long, default_value_t = 15.0)]
    pub hz: f64,
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// The robot-agent's id (its detection key).
    #[arg(long, default_value = "hsr-1")]
    pub robot: String,
    #[arg(long, default_value_t = 0)]
    pub ros_domain_id: u32,
    #[arg(long)]
    pub json: bool,
}

/// What the bench saw.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RobotBench {
    pub frames_sent: u64,
    pub frames_published: u64,
    pub people_seen: u64,
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    pub latency_max_ms: f64,
    /// The robot's own counters at the end: pairs dropped as stale, and so on.
    pub robot_counters: std::collections::BTreeMap<String, u64>,
}

/// Up to `n` frames of `video` as packed RGB at `w`x`h`.
fn frames(video: &Path, w: u32, h: u32, n: usize) -> anyhow::Result<Vec<Vec<u8>>> {
    let mut child = std::process::Command::new("ffmpeg")
        .args(["-loglevel", "error", "-i"])
        .arg(video)
        .args([
            "-vf",
            &format!("scale={w}:{h}"),
            "-frames:v",
            &n.to_string(),
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-",
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .context("running ffmpeg (deploy/setup-video installs it)")?;
    let mut out = Vec::new();
    child.stdout.take().context("ffmpeg stdout")?.read_to_end(&mut out)?;
    child.wait()?;
    let size = w as usize * h as usize * 3;
    let frames: Vec<Vec<u8>> = out.chunks_exact(size).map(<[u8]>::to_vec).collect();
    anyhow::ensure!(!frames.is_empty(), "no frames from {}", video.display());
    Ok(frames)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The played robot: its publishers, and what every frame repeats.
struct Robot {
    colour: Publisher,
    depth: Publisher,
    info: Publisher,
    tf: Publisher,
    _tf_static: Publisher,
    _node: ros2::Node,
    video: Vec<Vec<u8>>,
    depth_mm: Vec<u8>,
    k: [f64; 9],
    size: (u32, u32),
}

fn transform(ns: u64, parent: &str, child: &str, t: Transform) -> TransformStamped {
    TransformStamped {
        header: Header { stamp: Time::from_ns(ns), frame_id: parent.into() },
        child_frame_id: child.into(),
        transform: t,
    }
}

impl Robot {
    async fn declare(session: &zenoh::Session, a: &RobotBenchArgs) -> anyhow::Result<Robot> {
        let (w, h) = (a.width, a.height);
        let video = frames(&a.video, w, h, 150)?;
        let m = Mapping::RmwZenoh { domain_id: a.ros_domain_id };
        let node = ros2::Node::declare(session, a.ros_domain_id, "", "proxemap_robot_bench").await?;
        let publisher = |topic: &'static str, ty, qos| Publisher::declare(session, &m, Some(&node), topic, ty, qos);
        let colour = publisher(ros2::hsr::COLOR, Image::TYPE, Qos::STREAM).await?;
        let depth = publisher(ros2::hsr::DEPTH, Image::TYPE, Qos::STREAM).await?;
        let info = publisher(ros2::hsr::CAMERA_INFO, CameraInfo::TYPE, Qos::STREAM).await?;
        let tf = publisher("/tf", TfMessage::TYPE, Qos::STREAM).await?;
        let tf_static = publisher("/tf_static", TfMessage::TYPE, Qos::LATCHED).await?;
        // The camera 1.2 m up on the base, looking along its x (an optical frame).
        let optical = Transform {
            translation: Vector3 { x: 0.0, y: 0.0, z: 1.2 },
            rotation: Quaternion { x: -0.5, y: 0.5, z: -0.5, w: 0.5 },
        };
        let statics = TfMessage { transforms: vec![transform(0, "base_footprint", "camera_optical", optical)] };
        tf_static.put(&statics, node::now_ns()).await?;
        let f = f64::from(w) / 2.0 / (30f64).to_radians().tan();
        let mut k = [0.0; 9];
        (k[0], k[2], k[4], k[5], k[8]) = (f, f64::from(w) / 2.0, f, f64::from(h) / 2.0, 1.0);
        let depth_mm: Vec<u8> = std::iter::repeat_n(3000u16.to_le_bytes(), (w * h) as usize).flatten().collect();
        Ok(Robot { colour, depth, info, tf, _tf_static: tf_static, _node: node, video, depth_mm, k, size: (w, h) })
    }

    /// Frame `i` stamped `ns`: the base's transform, camera info, depth, colour.
    async fn send(&self, i: usize, ns: u64) -> anyhow::Result<()> {
        let (w, h) = self.size;
        let header = Header { stamp: Time::from_ns(ns), frame_id: "camera_optical".into() };
        let base = Transform {
            translation: Vector3 { x: 10.0, y: 5.0, z: 0.0 },
            rotation: Quaternion::from_yaw(std::f64::consts::FRAC_PI_2),
        };
        self.tf.put(&TfMessage { transforms: vec![transform(ns, "map", "base_footprint", base)] }, ns).await?;
        let d = vec![0.0; 5];
        let cam = CameraInfo {
            header: header.clone(),
            height: h,
            width: w,
            distortion_model: "plumb_bob".into(),
            d,
            k: self.k,
            ..CameraInfo::default()
        };
        self.info.put(&cam, ns).await?;
        let img = |encoding: &str, step: u32, data: Vec<u8>| Image {
            header: header.clone(),
            height: h,
            width: w,
            encoding: encoding.into(),
            is_bigendian: 0,
            step,
            data,
        };
        self.depth.put(&img("16UC1", w * 2, self.depth_mm.clone()), ns).await?;
        self.colour.put(&img("rgb8", w * 3, self.video[i % self.video.len()].clone()), ns).await
    }
}

/// Detection frames as they arrive: how late each was, and the people in them.
#[derive(Default)]
struct Arrivals {
    lateness_ms: Vec<f64>,
    people: u64,
}

impl Arrivals {
    fn take(&mut self, s: &zenoh::sample::Sample) {
        if let Ok(f) = node::decode_bytes::<DetectionFrame>(s.payload(), s.encoding(), &Limits::default()) {
            self.lateness_ms.push(node::now_ns().saturating_sub(f.stamp_ns) as f64 / 1e6);
            self.people += f.people.len() as u64;
        }
    }
}

/// The robot's health counters (none when it does not answer).
async fn robot_counters(session: &zenoh::Session, site: &str, robot: &str) -> HashMap<String, u64> {
    let Ok(r) = session.get(keys::health(site, &keys::robot_process(robot))).timeout(Duration::from_secs(3)).await
    else {
        return HashMap::new();
    };
    let Some(s) = r.recv_async().await.ok().and_then(|r| r.result().ok().cloned()) else { return HashMap::new() };
    node::decode_bytes::<proto::Health>(s.payload(), s.encoding(), &Limits::default())
        .map(|h| h.counters.into_iter().collect())
        .unwrap_or_default()
}

pub async fn run(session: &zenoh::Session, site: &str, a: &RobotBenchArgs) -> anyhow::Result<RobotBench> {
    let robot = Robot::declare(session, a).await?;
    let det_key = keys::detections(site, SourceKind::Robot, &a.robot);
    let sub = session.declare_subscriber(&det_key).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut seen = Arrivals::default();
    let period = Duration::from_secs_f64(1.0 / a.hz.max(0.1));
    let start = Instant::now();
    let n = (a.seconds * a.hz).round() as u64;
    let bar = progress_bar::bar(Some(n), "RGB-D frames");
    for i in 0..n {
        tokio::time::sleep_until((start + period.mul_f64(i as f64)).into()).await;
        robot.send(i as usize, node::now_ns()).await?;
        bar.inc(1);
        while let Ok(Some(s)) = sub.try_recv() {
            seen.take(&s);
        }
    }
    bar.finish_and_clear();
    // The last pair's people.
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await {
            seen.take(&s);
        }
    }
    let counters = robot_counters(session, site, &a.robot).await;
    let mut late = seen.lateness_ms;
    late.sort_by(f64::total_cmp);
    Ok(RobotBench {
        frames_sent: n,
        frames_published: late.len() as u64,
        people_seen: seen.people,
        latency_p50_ms: percentile(&late, 0.5),
        latency_p99_ms: percentile(&late, 0.99),
        latency_max_ms: late.last().copied().unwrap_or(f64::NAN),
        robot_counters: counters.into_iter().filter(|(k, _)| !k.starts_with("latency")).collect(),
    })
}
