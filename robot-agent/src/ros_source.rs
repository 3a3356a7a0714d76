//! A real robot's ROS 2 sensors in: `--source ros2` live on Zenoh (rmw_zenoh or
//! zenoh-bridge-ros2dds keys), and `--source mcap` on what `ros2 bag record -s mcap`
//! writes. Both go through the same three steps, so they give the same people:
//!
//! 1. [`decode`]: one message of a topic's [`Role`] (CDR) to an [`Input`], or a reason it
//!    was refused (bad CDR, an unknown encoding, sizes that do not add up).
//! 2. [`Pairer`]: colour and depth paired by header stamp within a tolerance; the camera
//!    info's intrinsics kept. Images left unpaired are bounded and counted.
//! 3. [`Pair::frame`]: the pose model on the pair's colour, then the usual RGB-D frame for
//!    [`crate::rgbd::Perceiver`], placed through whatever tf chain the robot publishes from
//!    the image's `frame_id` to the map.
//!
//! Live ([`run`]), the pose model runs on the newest pair only: a pair that a newer one
//! replaces before the model got to it is dropped and counted (`stale_pairs`), so nothing
//! queues while the model is busy.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::Context;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use ros2::msg::{CameraInfo, CompressedImage, Image, Message, TfMessage};
use ros2::{types, Mapping};

use crate::depth::{DepthImage, Window};
use crate::image::{Colour, RawImage, Refused};
use crate::rgbd::{Frame, Intrinsics, Output, Perceiver};

/// An HSR's head RGB-D camera, as its ROS 2 driver names the topics.
pub use ros2::hsr::{CAMERA_INFO as HSR_CAMERA_INFO, COLOR as HSR_COLOR, DEPTH as HSR_DEPTH};

/// The topics a robot's RGB-D camera and transforms come on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    pub color: String,
    pub depth: String,
    pub camera_info: String,
    pub tf: String,
    pub tf_static: String,
}

impl Default for Topics {
    fn default() -> Topics {
        Topics {
            color: HSR_COLOR.into(),
            depth: HSR_DEPTH.into(),
            camera_info: HSR_CAMERA_INFO.into(),
            tf: "/tf".into(),
            tf_static: "/tf_static".into(),
        }
    }
}

/// What a topic carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `sensor_msgs/Image`, colour.
    Color,
    /// `sensor_msgs/CompressedImage` (JPEG or PNG), colour.
    CompressedColor,
    /// `sensor_msgs/Image`, depth registered to the colour camera.
    Depth,
    CameraInfo,
    Tf,
    TfStatic,
}

impl Role {
    pub fn ros_type(self) -> ros2::RosType {
        match self {
            Role::Color | Role::Depth => Image::TYPE,
            Role::CompressedColor => CompressedImage::TYPE,
            Role::CameraInfo => CameraInfo::TYPE,
            Role::Tf | Role::TfStatic => TfMessage::TYPE,
        }
    }
}

impl Topics {
    /// The role of a message on `topic` whose type is `type_name` (`pkg/msg/Name`, from a
    /// recording's schema or an rmw_zenoh key; None when the key does not say, as the
    /// bridge's do: then a colour topic ending `/compressed` is compressed, as
    /// image_transport names them).
    pub fn role(&self, topic: &str, type_name: Option<&str>) -> Option<Role> {
        let t = topic.trim_end_matches('/');
        let same = |want: &str| want.trim_end_matches('/') == t;
        if same(&self.color) {
            let compressed = match type_name {
                Some(n) => n == types::COMPRESSED_IMAGE.name,
                None => t.ends_with("/compressed"),
            };
            Some(if compressed { Role::CompressedColor } else { Role::Color })
        } else if same(&self.depth) {
            Some(Role::Depth)
        } else if same(&self.camera_info) {
            Some(Role::CameraInfo)
        } else if same(&self.tf) {
            Some(Role::Tf)
        } else if same(&self.tf_static) {
            Some(Role::TfStatic)
        } else {
            None
        }
    }

    /// Every (topic, role) to subscribe to: the colour topic as both raw and compressed
    /// when the keys carry the type, as the one its name says when not.
    pub fn subscriptions(&self, keys_carry_type: bool) -> Vec<(String, Role)> {
        let colour = if keys_carry_type {
            vec![(self.color.clone(), Role::Color), (self.color.clone(), Role::CompressedColor)]
        } else {
            vec![(self.color.clone(), self.role(&self.color, None).unwrap_or(Role::Color))]
        };
        colour
            .into_iter()
            .chain([
                (self.depth.clone(), Role::Depth),
                (self.camera_info.clone(), Role::CameraInfo),
                (self.tf.clone(), Role::Tf),
                (self.tf_static.clone(), Role::TfStatic),
            ])
            .collect()
    }
}

/// One transform of a TFMessage; `t_s` None for a static one.
#[derive(Debug, Clone)]
pub struct Transform {
    pub parent: String,
    pub child: String,
    pub t_s: Option<f64>,
    pub m: Isometry3<f64>,
}

/// An image with its header.
#[derive(Debug, Clone)]
pub struct Stamped<T> {
    pub stamp_ns: u64,
    pub frame_id: String,
    pub data: T,
}

/// Colour as it came: raw images are converted on arrival, compressed ones only when the
/// pose model takes them (a pair dropped as stale costs no decoding).
#[derive(Debug, Clone)]
pub enum ColourData {
    Rgb(Colour),
    Compressed(Vec<u8>),
}

/// What one message gives.
#[derive(Debug, Clone)]
pub enum Input {
    Transforms(Vec<Transform>),
    Color(Stamped<ColourData>),
    Depth(Stamped<DepthImage>),
    Info(Stamped<Intrinsics>),
}

/// A tf frame's name as tf2 takes it: no leading slash.
fn frame_name(s: &str) -> String {
    s.trim_start_matches('/').to_string()
}

fn stamp_ns(t: ros2::msg::Time) -> Result<u64, Refused> {
    t.to_ns().ok_or_else(|| Refused::new("stamp", format!("stamp {}.{:09} before the epoch", t.sec, t.nanosec)))
}

fn cdr<M: Message>(bytes: &[u8]) -> Result<M, Refused> {
    ros2::decode::<M>(bytes).map_err(|e| Refused::new(e.reason(), e.to_string()))
}

/// One CDR message of `role` to what it gives.
pub fn decode(role: Role, bytes: &[u8]) -> Result<Input, Refused> {
    match role {
        Role::Tf | Role::TfStatic => {
            let m: TfMessage = cdr(bytes)?;
            let mut out = Vec::with_capacity(m.transforms.len());
            for t in m.transforms {
                let (v, q) = (t.transform.translation, t.transform.rotation);
                let q = Quaternion::new(q.w, q.x, q.y, q.z);
                let finite = [v.x, v.y, v.z].iter().all(|x| x.is_finite());
                if !(finite && q.norm() > 0.5 && q.norm() < 1.5) {
                    return Err(Refused::new(
                        "transform",
                        format!("{} -> {}: not a rigid transform", t.header.frame_id, t.child_frame_id),
                    ));
                }
                let (parent, child) = (frame_name(&t.header.frame_id), frame_name(&t.child_frame_id));
                if parent.is_empty() || child.is_empty() || parent == child {
                    return Err(Refused::new("transform", format!("frames `{parent}` -> `{child}`")));
                }
                let t_s = match role {
                    Role::TfStatic => None,
                    _ => Some(stamp_ns(t.header.stamp)? as f64 / 1e9),
                };
                let m = Isometry3::from_parts(Translation3::new(v.x, v.y, v.z), UnitQuaternion::from_quaternion(q));
                out.push(Transform { parent, child, t_s, m });
            }
            Ok(Input::Transforms(out))
        }
        Role::Color | Role::Depth => {
            let m: Image = cdr(bytes)?;
            let what = if role == Role::Depth { "depth" } else { "colour" };
            let raw = RawImage::new(
                what,
                (u64::from(m.width), u64::from(m.height)),
                &m.encoding,
                m.is_bigendian != 0,
                u64::from(m.step),
                &m.data,
            )?;
            let (stamp_ns, frame_id) = (stamp_ns(m.header.stamp)?, frame_name(&m.header.frame_id));
            Ok(if role == Role::Depth {
                Input::Depth(Stamped { stamp_ns, frame_id, data: raw.depth() })
            } else {
                Input::Color(Stamped { stamp_ns, frame_id, data: ColourData::Rgb(raw.colour()) })
            })
        }
        Role::CompressedColor => {
            let m: CompressedImage = cdr(bytes)?;
            let (stamp_ns, frame_id) = (stamp_ns(m.header.stamp)?, frame_name(&m.header.frame_id));
            Ok(Input::Color(Stamped { stamp_ns, frame_id, data: ColourData::Compressed(m.data) }))
        }
        Role::CameraInfo => {
            let m: CameraInfo = cdr(bytes)?;
            let k = m.k;
            let (width, height) = crate::image::check_sides(u64::from(m.width), u64::from(m.height))?;
            let ok = k.iter().all(|x| x.is_finite()) && k[0] > 0.0 && k[4] > 0.0;
            if !ok {
                return Err(Refused::new("camera_info", format!("K {k:?} is no pinhole camera")));
            }
            // Binning shrinks the image the intrinsics are for (0 and 1 mean none).
            let (bx, by) = (f64::from(m.binning_x.max(1)), f64::from(m.binning_y.max(1)));
            let intr = Intrinsics {
                width: (f64::from(width) / bx) as u32,
                height: (f64::from(height) / by) as u32,
                fx: k[0] / bx,
                fy: k[4] / by,
                cx: k[2] / bx,
                cy: k[5] / by,
            };
            Ok(Input::Info(Stamped {
                stamp_ns: stamp_ns(m.header.stamp)?,
                frame_id: frame_name(&m.header.frame_id),
                data: intr,
            }))
        }
    }
}

/// A colour image and the depth image of the same instant.
#[derive(Debug, Clone)]
pub struct Pair {
    pub colour: Stamped<ColourData>,
    pub depth: Stamped<DepthImage>,
    pub intrinsics: Option<Intrinsics>,
}

/// Images of either kind kept while they wait for their partner.
pub const KEEP: usize = 4;

/// Colour and depth paired by header stamp.
#[derive(Debug)]
pub struct Pairer {
    tolerance_ns: u64,
    colours: VecDeque<Stamped<ColourData>>,
    depths: VecDeque<Stamped<DepthImage>>,
    intrinsics: Option<Intrinsics>,
    /// Images given up without a partner.
    pub unpaired: u64,
}

impl Pairer {
    pub fn new(tolerance: Duration) -> Pairer {
        Pairer {
            tolerance_ns: u64::try_from(tolerance.as_nanos()).unwrap_or(u64::MAX),
            colours: VecDeque::new(),
            depths: VecDeque::new(),
            intrinsics: None,
            unpaired: 0,
        }
    }

    /// Takes one input; a pair when it completes one. Transforms are not its business.
    pub fn push(&mut self, input: Input) -> Option<Pair> {
        match input {
            Input::Info(i) => {
                self.intrinsics = Some(i.data);
                None
            }
            Input::Color(c) => {
                let at = nearest(&self.depths, c.stamp_ns, self.tolerance_ns);
                match at {
                    Some(k) => {
                        self.unpaired += k as u64;
                        let depth = self.depths.drain(..=k).next_back()?;
                        self.drop_older_colours(c.stamp_ns);
                        Some(Pair { colour: c, depth, intrinsics: self.intrinsics })
                    }
                    None => {
                        keep(&mut self.colours, c, &mut self.unpaired);
                        None
                    }
                }
            }
            Input::Depth(d) => match nearest(&self.colours, d.stamp_ns, self.tolerance_ns) {
                Some(k) => {
                    self.unpaired += k as u64;
                    let colour = self.colours.drain(..=k).next_back()?;
                    let before = self.depths.len();
                    self.depths.retain(|x| x.stamp_ns > d.stamp_ns);
                    self.unpaired += (before - self.depths.len()) as u64;
                    Some(Pair { colour, depth: d, intrinsics: self.intrinsics })
                }
                None => {
                    keep(&mut self.depths, d, &mut self.unpaired);
                    None
                }
            },
            Input::Transforms(_) => None,
        }
    }

    fn drop_older_colours(&mut self, stamp_ns: u64) {
        let before = self.colours.len();
        self.colours.retain(|x| x.stamp_ns > stamp_ns);
        self.unpaired += (before - self.colours.len()) as u64;
    }
}

/// The index of the image nearest `t` within `tol`.
fn nearest<T>(q: &VecDeque<Stamped<T>>, t: u64, tol: u64) -> Option<usize> {
    q.iter()
        .enumerate()
        .filter(|(_, x)| x.stamp_ns.abs_diff(t) <= tol)
        .min_by_key(|(_, x)| x.stamp_ns.abs_diff(t))
        .map(|(k, _)| k)
}

/// Keeps `x` in stamp order, at most [`KEEP`]; the oldest beyond is given up.
fn keep<T>(q: &mut VecDeque<Stamped<T>>, x: Stamped<T>, unpaired: &mut u64) {
    let at = q.partition_point(|y| y.stamp_ns <= x.stamp_ns);
    q.insert(at, x);
    while q.len() > KEEP {
        q.pop_front();
        *unpaired += 1;
    }
}

/// The pose model as a ROS 2 source runs it.
pub struct Pose {
    model: perception::pose::PoseModel,
    cfg: perception::pose::PoseConfig,
}

impl Pose {
    pub fn open() -> anyhow::Result<Pose> {
        let model = perception::pose::PoseModel::from_env(2).context("the pose model (run deploy/setup-models)")?;
        let cfg = perception::pose::PoseConfig::parse(crate::bag::POSE_INPUT).map_err(anyhow::Error::msg)?;
        Ok(Pose { model, cfg })
    }

    /// Keypoints of the people on a packed-RGB image.
    pub fn keypoints(&mut self, c: &Colour) -> Result<Vec<[[f32; 3]; 17]>, Refused> {
        let found = self
            .model
            .detect(&c.rgb, c.width, c.height, &self.cfg)
            .map_err(|e| Refused::new("pose_model", e.to_string()))?;
        Ok(found.into_iter().map(|d| d.keypoints).collect())
    }
}

impl Pair {
    /// The RGB-D frame of this pair: colour decoded, sizes checked against each other and
    /// the camera info, keypoints from the pose model. Stamped and framed as the colour.
    pub fn frame(self, pose: &mut Pose) -> Result<Frame, Refused> {
        let intrinsics = self.intrinsics.ok_or_else(|| Refused::new("no_camera_info", "no camera info yet"))?;
        let colour = match self.colour.data {
            ColourData::Rgb(c) => c,
            ColourData::Compressed(bytes) => crate::image::decode_compressed(&bytes)?,
        };
        let d = &self.depth.data;
        if (colour.width, colour.height) != (d.width, d.height) {
            return Err(Refused::new(
                "sizes_differ",
                format!(
                    "colour {}x{} and depth {}x{} differ: the depth must be registered to the colour camera",
                    colour.width, colour.height, d.width, d.height
                ),
            ));
        }
        if (intrinsics.width, intrinsics.height) != (d.width, d.height) {
            return Err(Refused::new(
                "sizes_differ",
                format!(
                    "camera info {}x{} and images {}x{} differ",
                    intrinsics.width, intrinsics.height, d.width, d.height
                ),
            ));
        }
        let keypoints = pose.keypoints(&colour)?;
        Ok(Frame {
            stamp_s: self.colour.stamp_ns as f64 / 1e9,
            frame_id: self.colour.frame_id,
            intrinsics,
            depth: self.depth.data,
            keypoints,
        })
    }
}

/// The flags of `--source ros2` (and of a ROS 2 recording's topics and frames).
#[derive(Debug, Clone)]
pub struct Ros2Args {
    pub mapping: Mapping,
    pub topics: Topics,
    pub map_frame: String,
    pub base_frame: String,
    pub pair_tolerance: Duration,
}

impl Default for Ros2Args {
    /// An HSR on rmw_zenoh, domain 0.
    fn default() -> Ros2Args {
        Ros2Args {
            mapping: Mapping::RmwZenoh { domain_id: 0 },
            topics: Topics::default(),
            map_frame: "map".into(),
            base_frame: "base_footprint".into(),
            pair_tolerance: Duration::from_millis(PAIR_TOLERANCE_MS),
        }
    }
}

/// Colour and depth this close in stamp are one instant: under half a frame at 15 Hz.
pub const PAIR_TOLERANCE_MS: u64 = 30;

/// What the receiving side shares with the pose thread.
struct Live {
    pairer: Pairer,
    perceiver: Perceiver,
    /// The newest pair not yet taken by the pose model, and when it was whole.
    newest: Option<(Pair, Instant)>,
    stopped: bool,
}

struct Shared {
    live: Mutex<Live>,
    wake: Condvar,
    health: Arc<node::Health>,
    warn: node::Throttle,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Live> {
        // A panic while holding the lock leaves the state as consistent as its last
        // update; receiving goes on.
        self.live.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn refuse(&self, topic: &str, r: &Refused) {
        self.health.reject(&format!("ros2_{}", r.reason));
        if let Some(held) = self.warn.allow() {
            tracing::warn!(topic, reason = r.reason, why = %r.why, held, "ROS 2 message refused (counted; warnings throttled)");
        }
    }

    /// One sample of `topic` (of `role`).
    fn take(&self, topic: &str, role: Role, bytes: &[u8]) {
        let input = match decode(role, bytes) {
            Ok(i) => i,
            Err(r) => return self.refuse(topic, &r),
        };
        let mut live = self.lock();
        match input {
            Input::Transforms(ts) => {
                let before = live.perceiver.tf.refused;
                for t in ts {
                    live.perceiver.tf.insert(&t.parent, &t.child, t.t_s, t.m);
                }
                for _ in before..live.perceiver.tf.refused {
                    self.health.reject("ros2_tf_frames_full");
                }
            }
            other => {
                let before = live.pairer.unpaired;
                if let Some(pair) = live.pairer.push(other) {
                    if live.newest.replace((pair, Instant::now())).is_some() {
                        self.health.add("stale_pairs", 1);
                    }
                    self.health.frame_in();
                }
                let unpaired = live.pairer.unpaired - before;
                if unpaired > 0 {
                    self.health.add("unpaired_images", unpaired);
                }
            }
        }
        drop(live);
        self.wake.notify_one();
    }
}

/// A processed frame, the robot's pose at its stamp, and when its pair was whole.
type Out = (Output, Option<Isometry3<f64>>, Instant);

/// The pose thread: the newest pair through the model, then placed and tracked; frames
/// waiting for their transform are tried again as transforms arrive.
fn pose_thread(shared: Arc<Shared>, mut pose: Pose, tx: tokio::sync::mpsc::Sender<(Vec<Out>, crate::rgbd::Counts)>) {
    loop {
        let (pair, arrived) = {
            let mut live = shared.lock();
            loop {
                if live.stopped {
                    return;
                }
                if let Some(p) = live.newest.take() {
                    break (Some(p.0), p.1);
                }
                // Woken by every message: frames waiting for a transform are polled then.
                let (l, _) = shared
                    .wake
                    .wait_timeout(live, Duration::from_millis(100))
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
                live = l;
                let outs = poll(&mut live, Instant::now());
                if !outs.is_empty() {
                    let counts = live.perceiver.counts;
                    drop(live);
                    if tx.blocking_send((outs, counts)).is_err() {
                        return;
                    }
                    live = shared.lock();
                }
            }
        };
        let Some(pair) = pair else { continue };
        let frame = pair.frame(&mut pose);
        let mut live = shared.lock();
        match frame {
            Ok(f) => live.perceiver.push(f),
            Err(r) => shared.refuse("pair", &r),
        }
        let outs = poll(&mut live, arrived);
        let counts = live.perceiver.counts;
        drop(live);
        if tx.blocking_send((outs, counts)).is_err() {
            return;
        }
    }
}

fn poll(live: &mut Live, arrived: Instant) -> Vec<Out> {
    let outs = live.perceiver.poll();
    outs.into_iter()
        .map(|o| {
            let pose = live.perceiver.map_from_base(o.stamp_s);
            (o, pose, arrived)
        })
        .collect()
}

/// `--source ros2`: subscribes to the robot's topics on `session` and publishes its
/// people through `out` until stopped.
pub async fn run(
    session: &zenoh::Session,
    args: &Ros2Args,
    robot: &str,
    window: Window,
    health: &Arc<node::Health>,
    out: &mut crate::Outlet,
) -> anyhow::Result<()> {
    let pose = Pose::open()?;
    let perceiver =
        crate::bag::perceiver(window, crate::bag::Keypoints::Pose).with_frames(&args.map_frame, &args.base_frame);
    let shared = Arc::new(Shared {
        live: Mutex::new(Live { pairer: Pairer::new(args.pair_tolerance), perceiver, newest: None, stopped: false }),
        wake: Condvar::new(),
        health: health.clone(),
        warn: node::Throttle::new(),
    });
    // The node and its subscriptions in the ROS 2 graph, so `ros2 node list` sees us.
    let node = match args.mapping.domain_id() {
        Some(d) => Some(ros2::Node::declare(session, d, "", &format!("proxemap_{}", robot.replace('-', "_"))).await?),
        None => None,
    };
    let keys_carry_type = matches!(args.mapping, Mapping::RmwZenoh { .. });
    let mut subs = Vec::new();
    let mut adv = Vec::new();
    let mut tokens = Vec::new();
    for (topic, role) in args.topics.subscriptions(keys_carry_type) {
        let ty = role.ros_type();
        let key = args.mapping.subscribe_key(&topic, &ty)?;
        let (sh, t) = (shared.clone(), topic.clone());
        let handler = move |s: zenoh::sample::Sample| sh.take(&t, role, &s.payload().to_bytes());
        if role == Role::TfStatic {
            // Transient local: a late joiner still gets the robot's static transforms, from
            // the publishers' caches (rmw_zenoh's transient-local publishers).
            use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};
            let s = session
                .declare_subscriber(key.clone())
                .callback(handler)
                .advanced()
                .history(HistoryConfig::default().detect_late_publishers())
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
            adv.push(s);
        } else {
            let s = session
                .declare_subscriber(key.clone())
                .callback(handler)
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
            subs.push(s);
        }
        if let Some(n) = &node {
            let qos = if role == Role::TfStatic { ros2::Qos::LATCHED } else { ros2::Qos::STREAM };
            let tk = n.endpoint_key(n.next_entity(), "MS", &topic, &ty, &qos.token());
            tokens.push(session.liveliness().declare_token(tk).await.map_err(|e| anyhow::anyhow!("{e}"))?);
        }
        tracing::info!(%topic, ?role, %key, "Subscribed");
    }
    // Ready: every subscription is declared (a supervisor or test may wait for this).
    health.set("ros2_subscriptions", (subs.len() + adv.len()) as u64);
    let (tx, mut rx) = tokio::sync::mpsc::channel(4);
    let sh = shared.clone();
    let thread = std::thread::Builder::new().name("ros2-pose".into()).spawn(move || pose_thread(sh, pose, tx))?;
    struct Stop(Arc<Shared>);
    impl Drop for Stop {
        fn drop(&mut self) {
            self.0.lock().stopped = true;
            self.0.wake.notify_all();
        }
    }
    let _stop = Stop(shared.clone());
    while let Some((outs, counts)) = rx.recv().await {
        for (o, pose, arrived) in outs {
            out.frame(&o, pose, 0.0, arrived).await;
        }
        out.counts(&counts);
    }
    drop((subs, adv, tokens));
    thread.join().map_err(|_| anyhow::anyhow!("the ROS 2 pose thread panicked"))?;
    anyhow::bail!("the ROS 2 pose thread stopped")
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2::msg::{Header, Time, TransformStamped};

    fn header(ns: u64, frame: &str) -> Header {
        Header { stamp: Time::from_ns(ns), frame_id: frame.into() }
    }

    fn depth(ns: u64) -> Input {
        Input::Depth(Stamped {
            stamp_ns: ns,
            frame_id: "cam".into(),
            data: DepthImage { width: 1, height: 1, data: crate::depth::DepthData::Mm16(vec![1000]) },
        })
    }

    fn colour(ns: u64) -> Input {
        Input::Color(Stamped {
            stamp_ns: ns,
            frame_id: "cam".into(),
            data: ColourData::Rgb(Colour { width: 1, height: 1, rgb: vec![0; 3] }),
        })
    }

    #[test]
    fn colour_and_depth_pair_by_stamp_within_the_tolerance() {
        let mut p = Pairer::new(Duration::from_millis(10));
        assert!(p.push(depth(1_000_000_000)).is_none());
        // 5 ms apart: a pair, stamped as the colour.
        let pair = p.push(colour(1_005_000_000)).expect("pair");
        assert_eq!((pair.colour.stamp_ns, pair.depth.stamp_ns), (1_005_000_000, 1_000_000_000));
        // 50 ms apart: none; the colour waits, and the next depth near it pairs.
        assert!(p.push(depth(2_000_000_000)).is_none());
        assert!(p.push(colour(2_050_000_000)).is_none());
        let pair = p.push(depth(2_052_000_000)).expect("pair");
        assert_eq!(pair.colour.stamp_ns, 2_050_000_000);
        // The depth at 2.000 s is older than the pair: given up, counted.
        assert_eq!(p.unpaired, 1);
        // A burst of depths with no colour is bounded.
        for k in 0..10 {
            assert!(p.push(depth(3_000_000_000 + k * 100_000_000)).is_none());
        }
        assert_eq!(p.depths.len(), KEEP);
        assert_eq!(p.unpaired, 1 + 10 - KEEP as u64);
    }

    #[test]
    fn roles_follow_topics_and_types() {
        let t = Topics::default();
        assert_eq!(t.role(HSR_COLOR, Some("sensor_msgs/msg/Image")), Some(Role::Color));
        assert_eq!(t.role(HSR_COLOR, Some("sensor_msgs/msg/CompressedImage")), Some(Role::CompressedColor));
        let c = Topics { color: "/cam/image/compressed".into(), ..Topics::default() };
        assert_eq!(c.role("/cam/image/compressed", None), Some(Role::CompressedColor));
        assert_eq!(c.subscriptions(false)[0].1, Role::CompressedColor);
        assert_eq!(t.subscriptions(true).len(), 6);
        assert_eq!(t.role("/other", None), None);
    }

    #[test]
    fn messages_decode_or_are_refused_by_reason() {
        let tf = TfMessage {
            transforms: vec![TransformStamped {
                header: header(1_500_000_000, "/map"),
                child_frame_id: "base_footprint".into(),
                transform: ros2::msg::Transform::default(),
            }],
        };
        let Ok(Input::Transforms(ts)) = decode(Role::Tf, &ros2::encode(&tf)) else { panic!("transforms") };
        assert_eq!((ts[0].parent.as_str(), ts[0].child.as_str(), ts[0].t_s), ("map", "base_footprint", Some(1.5)));
        let Ok(Input::Transforms(ts)) = decode(Role::TfStatic, &ros2::encode(&tf)) else { panic!("static") };
        assert_eq!(ts[0].t_s, None);
        let mut bad = tf.clone();
        bad.transforms[0].transform.rotation = ros2::msg::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        assert_eq!(decode(Role::Tf, &ros2::encode(&bad)).err().map(|r| r.reason), Some("transform"));

        let img = |enc: &str, w: u32, step: u32, n: usize| Image {
            header: header(2_000_000_000, "cam"),
            height: 2,
            width: w,
            encoding: enc.into(),
            is_bigendian: 0,
            step,
            data: vec![0; n],
        };
        assert!(matches!(decode(Role::Depth, &ros2::encode(&img("16UC1", 2, 4, 8))), Ok(Input::Depth(_))));
        assert!(matches!(decode(Role::Color, &ros2::encode(&img("bgr8", 2, 6, 12))), Ok(Input::Color(_))));
        let reason = |role, bytes: &[u8]| decode(role, bytes).err().map(|r| r.reason);
        assert_eq!(reason(Role::Color, &ros2::encode(&img("yuv422", 2, 4, 8))), Some("image_encoding"));
        assert_eq!(reason(Role::Depth, &ros2::encode(&img("16UC1", 2, 4, 7))), Some("image_size"));
        assert_eq!(reason(Role::Depth, &[0, 1, 0, 0, 9, 9]), Some("cdr_malformed"));
        assert_eq!(reason(Role::Depth, &[0, 9, 0, 0, 9, 9]), Some("cdr_encapsulation"));
        assert_eq!(reason(Role::Tf, &[0]), Some("cdr_short"));
        let info = CameraInfo { header: header(1, "cam"), width: 640, height: 480, ..CameraInfo::default() };
        assert_eq!(reason(Role::CameraInfo, &ros2::encode(&info)), Some("camera_info"));
        let mut k = [0.0; 9];
        (k[0], k[2], k[4], k[5], k[8]) = (500.0, 320.0, 500.0, 240.0, 1.0);
        let Ok(Input::Info(i)) =
            decode(Role::CameraInfo, &ros2::encode(&CameraInfo { k, binning_x: 2, binning_y: 2, ..info }))
        else {
            panic!("info")
        };
        assert_eq!((i.data.width, i.data.height, i.data.fx, i.data.cx), (320, 240, 250.0, 160.0));
    }
}
