//! RGB-D recordings as MCAP with Foxglove's JSON schemas (`proto::foxglove`):
//! `record-sim` writes the simulated robot's stream, `--source mcap` and `eval --mcap`
//! read one back.
//!
//! Channels: `/tf` and `/tf_static` (`foxglove.FrameTransform`: map -> base_link at 10 Hz,
//! base_link -> camera once), `/camera/color/image` (`foxglove.RawImage`, rgb8),
//! `/camera/depth/image` (`foxglove.RawImage`, 16UC1 millimetres or 32FC1 metres),
//! `/camera/calibration` (`foxglove.CameraCalibration`), and from the simulator only:
//! `/sim/keypoints` (`proxemap.SimKeypoints`: the keypoint side channel) and `/sim/truth`
//! (`proxemap.SimTruth`: where everyone really was).

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek};
use std::path::Path;

use anyhow::Context;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use proto::foxglove::{self as fx, base64, base64_decode, stamp};
use serde_json::{json, Value};

use crate::depth::{DepthImage, Window};
use crate::image::{Colour, RawImage};
use crate::rgbd::{Frame, Intrinsics};
use crate::sim::{SimEvent, SimRig, Truth};
use crate::tf::{BASE, CAMERA, MAP};

pub const TF: &str = "/tf";
pub const TF_STATIC: &str = "/tf_static";
pub const COLOR: &str = "/camera/color/image";
pub const DEPTH: &str = "/camera/depth/image";
pub const CALIBRATION: &str = "/camera/calibration";
pub const SIM_KEYPOINTS: &str = "/sim/keypoints";
pub const SIM_TRUTH: &str = "/sim/truth";
const SIM_KEYPOINTS_SCHEMA: &str = "proxemap.SimKeypoints";
const SIM_TRUTH_SCHEMA: &str = "proxemap.SimTruth";

/// Where the colour keypoints of a recording come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Keypoints {
    /// The simulator's keypoint side channel (`/sim/keypoints`); only sim recordings have it.
    Sim,
    /// The pose model (MoveNet MultiPose by default, as the cameras run it) on the
    /// recording's colour frames, at [`POSE_INPUT`]; the depth must be registered to the
    /// colour camera (the same size, as RealSense's aligned depth is).
    Pose,
}

impl Keypoints {
    pub fn label(self) -> &'static str {
        match self {
            Keypoints::Sim => "sim (recorded side channel)",
            Keypoints::Pose => "pose model on the colour frames",
        }
    }
}

/// The perceiver for keypoints from `k`: the pose model's people start tracks from the
/// score the cameras use for it (0.35; weak ones down to 0.15 continue tracks).
pub fn perceiver(window: Window, k: Keypoints) -> crate::rgbd::Perceiver {
    let p = crate::rgbd::Perceiver::new(window);
    match k {
        Keypoints::Sim => p,
        Keypoints::Pose => p.with_scores(0.35, 0.15),
    }
}

/// How the pose model cuts a colour frame: one whole-frame run 512 px wide (the input the
/// cameras' bench found best for people 2-6 m away).
pub const POSE_INPUT: &str = "full=512";

/// Where a recording's keypoints come from, as `read` runs it.
enum KeypointSource {
    Sim,
    Pose(Box<crate::ros_source::Pose>),
}

impl KeypointSource {
    fn open(k: Keypoints) -> anyhow::Result<KeypointSource> {
        Ok(match k {
            Keypoints::Sim => KeypointSource::Sim,
            Keypoints::Pose => {
                KeypointSource::Pose(Box::new(crate::ros_source::Pose::open().context("--keypoints pose")?))
            }
        })
    }

    /// The topic that gives a frame its keypoints.
    fn topic(&self) -> &'static str {
        match self {
            KeypointSource::Sim => SIM_KEYPOINTS,
            KeypointSource::Pose(..) => COLOR,
        }
    }
}

/// Whether `path` is a ROS 2 recording (`ros2 bag record -s mcap`: its header's profile
/// is `ros2`), read by the ROS 2 topic flags, rather than one of ours.
pub fn is_ros2(path: &Path) -> anyhow::Result<bool> {
    let mut f = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut head = [0u8; 8 + 1 + 8 + 4];
    f.read_exact(&mut head).with_context(|| format!("{} is too short for an MCAP file", path.display()))?;
    anyhow::ensure!(head[..8] == mcap::MAGIC[..] && head[8] == 0x01, "{} is not an MCAP file", path.display());
    let n = u32::from_le_bytes([head[17], head[18], head[19], head[20]]) as usize;
    let mut profile = vec![0u8; n.min(64)];
    f.read_exact(&mut profile).with_context(|| format!("reading {}", path.display()))?;
    Ok(n == 4 && profile == b"ros2")
}

/// A `foxglove.RawImage`'s fields, checked as [`RawImage`] checks any image.
fn parse_raw<'a>(v: &'a Value, what: &str, data: &'a [u8]) -> Result<RawImage<'a>, String> {
    let n = |k: &str| v.get(k).and_then(Value::as_u64).ok_or(format!("no {k}"));
    let (width, height, step) = (n("width")?, n("height")?, n("step")?);
    let enc = v.get("encoding").and_then(Value::as_str).ok_or("no encoding")?;
    RawImage::new(what, (width, height), enc, false, step, data).map_err(|r| r.why)
}

fn image_data(v: &Value) -> Result<Vec<u8>, String> {
    Ok(base64_decode(v.get("data").and_then(Value::as_str).ok_or("no data")?).ok_or("data not base64")?)
}

/// A colour `foxglove.RawImage` as packed RGB.
fn parse_color(v: &Value) -> Result<Colour, String> {
    let data = image_data(v)?;
    Ok(parse_raw(v, "colour", &data)?.colour())
}

/// The depth image's encoding in a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthFormat {
    /// 16UC1, millimetres.
    Mm16,
    /// 32FC1, metres.
    M32,
}

fn ns(t_s: f64) -> u64 {
    (t_s * 1e9).round().max(0.0) as u64
}

fn transform_json(t_ns: u64, parent: &str, child: &str, m: &Isometry3<f64>) -> Value {
    let (v, q) = (m.translation.vector, m.rotation.quaternion());
    json!({
        "timestamp": stamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
        "translation": {"x": v.x, "y": v.y, "z": v.z},
        "rotation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
    })
}

fn proxemap_schema(name: &str) -> Value {
    let time = json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}});
    match name {
        SIM_KEYPOINTS_SCHEMA => json!({
            "title": name, "type": "object",
            "properties": {"timestamp": time, "people": {"type": "array", "items": {"type": "object", "properties": {
                "truth_id": {"type": "integer"},
                "keypoints": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
            }}}},
        }),
        _ => json!({
            "title": name, "type": "object",
            "properties": {"timestamp": time, "people": {"type": "array", "items": {"type": "object", "properties": {
                "id": {"type": "integer"}, "x": {"type": "number"}, "y": {"type": "number"},
                "neck": {"type": "array", "items": {"type": "number"}},
            }}}},
        }),
    }
}

/// An MCAP file of the robot's channels (JSON messages, Foxglove schemas): what
/// `record-sim` writes and `--source mcap` reads.
pub struct Writer {
    w: mcap::Writer<BufWriter<File>>,
    channels: HashMap<&'static str, u16>,
    seq: u32,
}

impl Writer {
    pub fn create(path: &Path) -> anyhow::Result<Writer> {
        let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let w = mcap::WriteOptions::new()
            .compression(None)
            .disable_seeking(true)
            .profile("")
            .library(concat!("proxemap robot-agent ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(f))?;
        let mut out = Writer { w, channels: HashMap::new(), seq: 0 };
        for (topic, schema) in [
            (TF, fx::FRAME_TRANSFORM),
            (TF_STATIC, fx::FRAME_TRANSFORM),
            (COLOR, fx::RAW_IMAGE),
            (DEPTH, fx::RAW_IMAGE),
            (CALIBRATION, fx::CAMERA_CALIBRATION),
            (SIM_KEYPOINTS, SIM_KEYPOINTS_SCHEMA),
            (SIM_TRUTH, SIM_TRUTH_SCHEMA),
        ] {
            let body = fx::schema(schema).unwrap_or_else(|| proxemap_schema(schema));
            let sid = out.w.add_schema(schema, "jsonschema", &serde_json::to_vec(&body)?)?;
            let cid = out.w.add_channel(sid, topic, "json", &BTreeMap::new())?;
            out.channels.insert(topic, cid);
        }
        Ok(out)
    }

    /// A `foxglove.FrameTransform` on `/tf` (or `/tf_static`).
    pub fn transform(
        &mut self,
        topic: &'static str,
        t_ns: u64,
        parent: &str,
        child: &str,
        m: &Isometry3<f64>,
    ) -> anyhow::Result<()> {
        self.put(topic, t_ns, &transform_json(t_ns, parent, child, m))
    }

    /// A `foxglove.RawImage` (`rgb8`, `16UC1`, `32FC1`) of rows `step` bytes apart.
    pub fn image(
        &mut self,
        topic: &'static str,
        t_ns: u64,
        (width, height): (u32, u32),
        encoding: &str,
        step: u32,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let v = json!({"timestamp": stamp(t_ns), "frame_id": CAMERA, "width": width, "height": height,
                       "encoding": encoding, "step": step, "data": base64(data)});
        self.put(topic, t_ns, &v)
    }

    /// The pinhole `foxglove.CameraCalibration` of `i` on `/camera/calibration`.
    pub fn calibration(&mut self, t_ns: u64, i: &Intrinsics) -> anyhow::Result<()> {
        let v = json!({"timestamp": stamp(t_ns), "frame_id": CAMERA, "width": i.width, "height": i.height,
                       "distortion_model": "plumb_bob", "D": [0.0, 0.0, 0.0, 0.0, 0.0],
                       "K": [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0],
                       "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                       "P": [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0]});
        self.put(CALIBRATION, t_ns, &v)
    }

    pub fn finish(mut self) -> anyhow::Result<()> {
        self.w.finish()?;
        Ok(())
    }

    fn put(&mut self, topic: &'static str, t_ns: u64, v: &Value) -> anyhow::Result<()> {
        let channel_id = *self.channels.get(topic).context("unknown topic")?;
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.seq, log_time: t_ns, publish_time: t_ns };
        self.seq = self.seq.wrapping_add(1);
        self.w.write_to_known_channel(&header, &serde_json::to_vec(v)?)?;
        Ok(())
    }
}

/// What `record_sim` wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Recorded {
    pub frames: u64,
    pub transforms: u64,
    pub bytes: u64,
}

/// Runs the simulated robot for `seconds` after `warmup_s` of crowd (as fast as it
/// computes) and records its stream.
#[allow(clippy::too_many_arguments)] // One flag each of the command.
pub fn record_sim(
    site_dir: &Path,
    robot: Option<&str>,
    warmup_s: f64,
    seconds: f64,
    seed: Option<u64>,
    scenario: crowd_sim::Scenario,
    depth_format: DepthFormat,
    out: &Path,
) -> anyhow::Result<Recorded> {
    let site = site::Site::load(site_dir)?;
    let (_, mut rig) = SimRig::of_robot(&site, robot, scenario, seed, warmup_s)?;
    let mut w = Writer::create(out)?;
    let t0 = ns(rig.t);
    w.transform(TF_STATIC, t0, BASE, CAMERA, &rig.base_from_camera())?;
    let mut rec = Recorded { frames: 0, transforms: 0, bytes: 0 };
    while rig.t < warmup_s + seconds {
        let (_, events) = rig.step(|| {});
        for ev in events {
            match ev {
                SimEvent::Tf(t, m) => {
                    w.transform(TF, ns(t), MAP, BASE, &m)?;
                    rec.transforms += 1;
                }
                SimEvent::Frame(f) => {
                    let t = ns(f.frame.stamp_s);
                    let i = f.frame.intrinsics;
                    let (enc, step, bytes) = match depth_format {
                        DepthFormat::Mm16 => (
                            "16UC1",
                            i.width * 2,
                            f.image.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect::<Vec<u8>>(),
                        ),
                        DepthFormat::M32 => (
                            "32FC1",
                            i.width * 4,
                            f.image
                                .depth_mm
                                .iter()
                                .flat_map(|&d| if d == 0 { f32::NAN } else { f32::from(d) / 1000.0 }.to_le_bytes())
                                .collect(),
                        ),
                    };
                    let size = (i.width, i.height);
                    w.image(DEPTH, t, size, enc, step, &bytes)?;
                    w.image(COLOR, t, size, "rgb8", i.width * 3, &f.image.rgb)?;
                    w.calibration(t, &i)?;
                    let people: Vec<Value> = f
                        .keypoint_ids
                        .iter()
                        .zip(&f.frame.keypoints)
                        .map(|(id, k)| json!({"truth_id": id, "keypoints": k.to_vec()}))
                        .collect();
                    w.put(SIM_KEYPOINTS, t, &json!({"timestamp": stamp(t), "people": people}))?;
                    let truth: Vec<Value> = f
                        .truth
                        .iter()
                        .map(|p| json!({"id": p.id, "x": p.pos_m[0], "y": p.pos_m[1], "neck": [p.neck.x, p.neck.y, p.neck.z]}))
                        .collect();
                    w.put(SIM_TRUTH, t, &json!({"timestamp": stamp(t), "people": truth}))?;
                    rec.frames += 1;
                }
            }
        }
    }
    w.finish()?;
    rec.bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    Ok(rec)
}

/// What a recording yields, in log-time order.
#[derive(Debug, Clone)]
pub enum BagEvent {
    /// `t_s` None: a static transform.
    Transform {
        parent: String,
        child: String,
        t_s: Option<f64>,
        m: Isometry3<f64>,
    },
    Frame(Frame),
    Truth {
        t_s: f64,
        people: Vec<Truth>,
    },
}

/// A message's parts gathered per image timestamp until a frame is whole.
#[derive(Default)]
struct Partial {
    depth: Option<DepthImage>,
    intrinsics: Option<Intrinsics>,
    keypoints: Option<Vec<[[f32; 3]; 17]>>,
    colour: Option<Colour>,
}

fn time_of(v: &Value) -> Option<u64> {
    let t = v.get("timestamp")?;
    t.get("sec")?.as_u64()?.checked_mul(1_000_000_000)?.checked_add(t.get("nsec")?.as_u64()?)
}

fn f64s(v: &Value) -> Option<Vec<f64>> {
    v.as_array()?.iter().map(Value::as_f64).collect()
}

fn parse_transform(v: &Value) -> Option<(String, String, Isometry3<f64>)> {
    let tr = v.get("translation")?;
    let r = v.get("rotation")?;
    let g = |o: &Value, k: &str| o.get(k).and_then(Value::as_f64);
    let q = Quaternion::new(g(r, "w")?, g(r, "x")?, g(r, "y")?, g(r, "z")?);
    if !(q.norm() > 0.5 && q.norm() < 1.5) {
        return None;
    }
    let m = Isometry3::from_parts(
        Translation3::new(g(tr, "x")?, g(tr, "y")?, g(tr, "z")?),
        UnitQuaternion::from_quaternion(q),
    );
    Some((v.get("parent_frame_id")?.as_str()?.to_string(), v.get("child_frame_id")?.as_str()?.to_string(), m))
}

fn parse_depth(v: &Value) -> Result<DepthImage, String> {
    let data = image_data(v)?;
    Ok(parse_raw(v, "depth", &data)?.depth())
}

fn parse_calibration(v: &Value) -> Option<Intrinsics> {
    let k = f64s(v.get("K")?)?;
    if k.len() != 9 || k[0] <= 0.0 || k[4] <= 0.0 {
        return None;
    }
    Some(Intrinsics {
        width: v.get("width")?.as_u64()? as u32,
        height: v.get("height")?.as_u64()? as u32,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    })
}

fn parse_keypoints(v: &Value) -> Option<Vec<[[f32; 3]; 17]>> {
    v.get("people")?
        .as_array()?
        .iter()
        .map(|p| {
            let k = p.get("keypoints")?.as_array()?;
            if k.len() != 17 {
                return None;
            }
            let mut out = [[0.0f32; 3]; 17];
            for (o, j) in out.iter_mut().zip(k) {
                let j = f64s(j)?;
                if j.len() != 3 || !j.iter().all(|x| x.is_finite()) {
                    return None;
                }
                *o = [j[0] as f32, j[1] as f32, j[2] as f32];
            }
            Some(out)
        })
        .collect()
}

fn parse_truth(v: &Value) -> Option<Vec<Truth>> {
    v.get("people")?
        .as_array()?
        .iter()
        .map(|p| {
            let n = f64s(p.get("neck")?)?;
            (n.len() == 3).then_some(())?;
            Some(Truth {
                id: p.get("id")?.as_u64()?,
                pos_m: [p.get("x")?.as_f64()?, p.get("y")?.as_f64()?],
                neck: Point3::new(n[0], n[1], n[2]),
            })
        })
        .collect()
}

/// Reads `path` and calls `f` with (log time ns, event) in log-time order. Bad messages
/// are counted in `bad` and skipped with a warning; a file that is no MCAP is an error, and
/// so is `--keypoints pose` without a pose model.
pub fn read(
    path: &Path,
    keypoints: Keypoints,
    ros: &crate::ros_source::Ros2Args,
    bad: &mut u64,
    mut f: impl FnMut(u64, BagEvent) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut source = KeypointSource::open(keypoints)?;
    // Streamed from the file: a recording of RGB-D frames runs to gigabytes. No record
    // is longer than the file, which bounds what a corrupt length can make it allocate.
    let opened = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let len = opened.metadata().with_context(|| format!("reading {}", path.display()))?.len();
    let mut file = BufReader::new(opened);
    let mut magic = [0u8; 8];
    let is_mcap = file.read_exact(&mut magic).is_ok() && magic == mcap::MAGIC;
    anyhow::ensure!(is_mcap, "{} is not an MCAP file", path.display());
    file.rewind().with_context(|| format!("reading {}", path.display()))?;
    let limit = usize::try_from(len).unwrap_or(usize::MAX);
    let options = mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(limit);
    let stream = mcap::io::MessageReader::new_with_options(file, options);
    let mut partial: BTreeMap<u64, Partial> = BTreeMap::new();
    let mut warned = false;
    let kp_topic = source.topic();
    let mut pairer = crate::ros_source::Pairer::new(ros.pair_tolerance);
    for msg in stream {
        let msg = msg.with_context(|| format!("reading {}", path.display()))?;
        let topic = msg.channel.topic.as_str();
        let mut refuse = |why: String| {
            *bad += 1;
            if !warned {
                tracing::warn!(topic, %why, "Bad message in the recording (further ones only counted)");
                warned = true;
            }
        };
        // A ROS 2 recording's messages: CDR, by the topic flags, as `--source ros2` takes them.
        if msg.channel.message_encoding == "cdr" {
            use crate::ros_source::{decode, Input};
            let ty = msg.channel.schema.as_ref().map(|s| s.name.as_str());
            let Some(role) = ros.topics.role(topic, ty) else { continue };
            match decode(role, &msg.data) {
                Err(r) => refuse(r.to_string()),
                Ok(Input::Transforms(ts)) => {
                    for t in ts {
                        f(msg.log_time, BagEvent::Transform { parent: t.parent, child: t.child, t_s: t.t_s, m: t.m })?;
                    }
                }
                Ok(other) => {
                    let Some(pair) = pairer.push(other) else { continue };
                    let KeypointSource::Pose(pose) = &mut source else {
                        anyhow::bail!(
                            "{}: a ROS 2 recording has no keypoint side channel (--keypoints pose)",
                            path.display()
                        )
                    };
                    match pair.frame(pose) {
                        Ok(frame) => f(msg.log_time, BagEvent::Frame(frame))?,
                        Err(r) => refuse(r.to_string()),
                    }
                }
            }
            continue;
        }
        if topic == COLOR && kp_topic != COLOR {
            continue;
        }
        let v: Value = match serde_json::from_slice(&msg.data) {
            Ok(v) => v,
            Err(e) => {
                refuse(format!("not JSON: {e}"));
                continue;
            }
        };
        let Some(t_ns) = time_of(&v) else {
            refuse("no timestamp".into());
            continue;
        };
        let t_s = t_ns as f64 / 1e9;
        match topic {
            TF | TF_STATIC => match parse_transform(&v) {
                Some((parent, child, m)) => {
                    let t_s = (topic == TF).then_some(t_s);
                    f(msg.log_time, BagEvent::Transform { parent, child, t_s, m })?
                }
                None => refuse("bad transform".into()),
            },
            SIM_TRUTH => match parse_truth(&v) {
                Some(people) => f(msg.log_time, BagEvent::Truth { t_s, people })?,
                None => refuse("bad truth".into()),
            },
            DEPTH | CALIBRATION | SIM_KEYPOINTS | COLOR => {
                if topic == SIM_KEYPOINTS && kp_topic != SIM_KEYPOINTS {
                    continue;
                }
                let p = partial.entry(t_ns).or_default();
                match topic {
                    DEPTH => match parse_depth(&v) {
                        Ok(d) => p.depth = Some(d),
                        Err(why) => refuse(why),
                    },
                    CALIBRATION => match parse_calibration(&v) {
                        Some(c) => p.intrinsics = Some(c),
                        None => refuse("bad calibration".into()),
                    },
                    COLOR => match parse_color(&v) {
                        Ok(c) => p.colour = Some(c),
                        Err(why) => refuse(why),
                    },
                    _ => match parse_keypoints(&v) {
                        Some(k) => p.keypoints = Some(k),
                        None => refuse("bad keypoints".into()),
                    },
                }
                let whole = p.depth.is_some()
                    && p.intrinsics.is_some()
                    && match source {
                        KeypointSource::Sim => p.keypoints.is_some(),
                        KeypointSource::Pose(..) => p.colour.is_some(),
                    };
                if whole {
                    let Some(p) = partial.remove(&t_ns) else { continue };
                    let (Some(depth), Some(intrinsics)) = (p.depth, p.intrinsics) else { continue };
                    if (depth.width, depth.height) != (intrinsics.width, intrinsics.height) {
                        refuse("depth and calibration sizes differ".into());
                        continue;
                    }
                    let keypoints = match (&mut source, p.keypoints, p.colour) {
                        (KeypointSource::Sim, Some(k), _) => k,
                        (KeypointSource::Pose(pose), _, Some(c)) => {
                            if (c.width, c.height) != (depth.width, depth.height) {
                                refuse(format!(
                                    "colour {}x{} and depth {}x{} differ: the depth must be registered to the colour camera",
                                    c.width, c.height, depth.width, depth.height
                                ));
                                continue;
                            }
                            pose.keypoints(&c).map_err(|r| anyhow::anyhow!("pose model: {}", r.why))?
                        }
                        _ => continue,
                    };
                    f(
                        msg.log_time,
                        BagEvent::Frame(Frame {
                            stamp_s: t_s,
                            frame_id: CAMERA.to_string(),
                            intrinsics,
                            depth,
                            keypoints,
                        }),
                    )?;
                }
                // Parts of frames that never completed, long past, are given up.
                while partial.first_key_value().is_some_and(|(k, _)| k.saturating_add(2_000_000_000) < t_ns) {
                    partial.pop_first();
                    refuse("incomplete frame".into());
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// `eval --mcap`: scores a sim recording against its own truth channel.
pub fn eval_mcap(
    path: &Path,
    keypoints: Keypoints,
    window: Window,
    range_m: f64,
) -> anyhow::Result<crate::eval::Figures> {
    let mut perceiver = perceiver(window, keypoints);
    let mut scorer = crate::eval::Scorer::new(range_m);
    let mut truths: BTreeMap<u64, Vec<Truth>> = BTreeMap::new();
    let mut intr: BTreeMap<u64, Intrinsics> = BTreeMap::new();
    let (mut first, mut last) = (None, 0.0f64);
    let mut bad = 0;
    let mut score = |perceiver: &mut crate::rgbd::Perceiver,
                     truths: &mut BTreeMap<u64, Vec<Truth>>,
                     intr: &mut BTreeMap<u64, Intrinsics>| {
        for o in perceiver.poll() {
            let k = ns(o.stamp_s);
            if let (Some(t), Some(i)) = (truths.remove(&k), intr.remove(&k)) {
                scorer.add(&o, &t, &i.model(o.map_from_camera));
            }
        }
    };
    read(path, keypoints, &crate::ros_source::Ros2Args::default(), &mut bad, |_, ev| {
        match ev {
            BagEvent::Transform { parent, child, t_s, m } => perceiver.tf.insert(&parent, &child, t_s, m),
            BagEvent::Truth { t_s, people } => {
                truths.insert(ns(t_s), people);
            }
            BagEvent::Frame(f) => {
                first.get_or_insert(f.stamp_s);
                last = f.stamp_s;
                intr.insert(ns(f.stamp_s), f.intrinsics);
                perceiver.push(f);
            }
        }
        score(&mut perceiver, &mut truths, &mut intr);
        Ok(())
    })?;
    perceiver.finish();
    anyhow::ensure!(first.is_some(), "{}: no complete RGB-D frame", path.display());
    let seconds = last - first.unwrap_or(last);
    let name = format!("{window:?}").to_lowercase();
    let mut fig = scorer.figures(seconds, keypoints.label(), &name, perceiver.counts);
    fig.depth_misses = perceiver.counts.depth_misses;
    if bad > 0 {
        tracing::warn!(bad, "Bad messages skipped");
    }
    Ok(fig)
}

/// A log time this far past the last one is wild, not a pause of the recording.
const MAX_GAP_NS: u64 = 3_600_000_000_000;

/// `--source mcap`: plays a recording into the robot's outputs at `speed` times recorded
/// speed (0: as fast as it goes).
pub async fn play(
    path: &Path,
    speed: f64,
    keypoints: Keypoints,
    window: Window,
    ros: &crate::ros_source::Ros2Args,
    health: &node::Health,
    out: &mut crate::Outlet,
) -> anyhow::Result<crate::rgbd::Counts> {
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(u64, BagEvent)>(16);
    let p = path.to_path_buf();
    let is_ros = is_ros2(path)?;
    let r2 = ros.clone();
    let reader = std::thread::spawn(move || {
        let mut bad = 0u64;
        let r = read(&p, keypoints, &r2, &mut bad, |t, ev| {
            tx.blocking_send((t, ev)).map_err(|_| anyhow::anyhow!("player stopped"))
        });
        (r, bad)
    });
    // A ROS 2 recording names its frames as the robot does; ours are map and base_link.
    let mut perceiver = perceiver(window, keypoints);
    if is_ros {
        perceiver = perceiver.with_frames(&ros.map_frame, &ros.base_frame);
    }
    let start = tokio::time::Instant::now();
    let (mut last_log, mut played_ns, mut time_jumps): (Option<u64>, u64, u64) = (None, 0, 0);
    let shift_s = out.sim_now_s();
    let mut first_stamp: Option<f64> = None;
    while let Some((log_ns, ev)) = rx.recv().await {
        // Static transforms hold for all time: they neither pace playback nor move stamps.
        if let BagEvent::Transform { parent, child, t_s: None, m } = &ev {
            perceiver.tf.insert(parent, child, None, *m);
            continue;
        }
        // Paced by the recording's log times; a log time more than `MAX_GAP_NS` past the
        // last one is wild (no recording pauses that long): it is counted, not waited for,
        // and the next message is paced from the last sane time.
        let gap = last_log.map_or(0, |l| log_ns.saturating_sub(l));
        if gap > MAX_GAP_NS {
            if time_jumps == 0 {
                tracing::warn!(gap_s = gap as f64 / 1e9, "A message's log time jumps ahead; not waited for");
            }
            time_jumps += 1;
        } else {
            played_ns += gap;
            last_log = Some(log_ns);
        }
        if speed > 0.0 {
            let due = std::time::Duration::from_secs_f64(played_ns as f64 / 1e9 / speed);
            tokio::time::sleep_until(start + due).await;
        }
        // Recorded stamps are moved to now, keeping their spacing.
        let s0 = *first_stamp.get_or_insert(match &ev {
            BagEvent::Transform { t_s, .. } => t_s.unwrap_or(log_ns as f64 / 1e9),
            BagEvent::Frame(f) => f.stamp_s,
            BagEvent::Truth { t_s, .. } => *t_s,
        });
        let shift = |t: f64| t - s0 + shift_s;
        match ev {
            BagEvent::Transform { parent, child, t_s, m } => perceiver.tf.insert(&parent, &child, t_s.map(shift), m),
            BagEvent::Frame(mut f) => {
                health.frame_in();
                f.stamp_s = shift(f.stamp_s);
                perceiver.push(f);
            }
            BagEvent::Truth { .. } => {}
        }
        let started = std::time::Instant::now();
        for o in perceiver.poll() {
            let pose = perceiver.map_from_base(o.stamp_s);
            out.frame(&o, pose, 0.0, started).await;
        }
        out.counts(&perceiver.counts);
    }
    perceiver.finish();
    out.counts(&perceiver.counts);
    let (r, bad) = reader.join().map_err(|_| anyhow::anyhow!("MCAP reader panicked"))?;
    health.add("bag_bad_messages", bad);
    health.add("bag_time_jumps", time_jumps);
    r?;
    Ok(perceiver.counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(encoding: &str, width: u64, height: u64, step: u64, data: &[u8]) -> Value {
        serde_json::json!({"timestamp": {"sec": 1, "nsec": 0}, "frame_id": "camera", "width": width,
            "height": height, "encoding": encoding, "step": step, "data": base64(data)})
    }

    #[test]
    fn images_are_read_row_by_row() {
        // Two rows of one pixel, each row padded to 4 bytes.
        let d = parse_depth(&image("16UC1", 1, 2, 4, &[0xe8, 0x03, 0, 0, 0xd0, 0x07, 0, 0])).expect("depth");
        assert_eq!((d.width, d.height), (1, 2));
        let c = parse_color(&image("bgr8", 1, 2, 4, &[1, 2, 3, 0, 4, 5, 6, 0])).expect("colour");
        assert_eq!(c.rgb, vec![3, 2, 1, 6, 5, 4]);
    }

    #[test]
    fn images_whose_sizes_do_not_add_up_are_refused_not_a_panic() {
        let four = [0u8; 4];
        for (enc, bpp) in [("16UC1", 2), ("rgb8", 3)] {
            let cases = [
                // A step whose product with the height overflows.
                image(enc, 1, 2, 1 << 63, &four),
                // A width past u32 that `as u32` would have cut to 640.
                image(enc, (1 << 32) + 640, 1, 2 * bpp, &four),
                // A sliver: a 1x20000 colour frame would have asked the pose model for gigabytes.
                image(enc, 1, 20_000, bpp, &vec![0u8; 20_000 * bpp as usize]),
                image(enc, 100, 1000, 100 * bpp, &vec![0u8; 100_000 * bpp as usize]),
                image(enc, 0, 2, bpp, &four),
                // A step shorter than a row, and data shorter than the rows.
                image(enc, 2, 1, bpp, &[0u8; 8]),
                image(enc, 1, 2, bpp, &vec![0u8; bpp as usize]),
            ];
            for v in cases {
                let r = if enc == "rgb8" { parse_color(&v).map(|_| ()) } else { parse_depth(&v).map(|_| ()) };
                assert!(r.is_err(), "{v}");
            }
        }
    }

    #[test]
    fn a_timestamp_past_u64_nanoseconds_is_no_timestamp() {
        let t = |sec: u64, nsec: u64| serde_json::json!({"timestamp": {"sec": sec, "nsec": nsec}});
        assert_eq!(time_of(&t(2, 5)), Some(2_000_000_005));
        assert_eq!(time_of(&t(18_446_744_074, 0)), None);
        assert_eq!(time_of(&t(18_446_744_073, 709_551_616)), None);
    }
}
