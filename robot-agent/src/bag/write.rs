//! Our recordings written: the simulated robot's stream as MCAP (`record-sim`), images as
//! ROS 2 `sensor_msgs/msg/Image` in CDR (binary, as a real robot's recording has them, and
//! as Foxglove reads them) and the rest with Foxglove's JSON schemas; and the `Writer`
//! tests use to make recordings.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;
use foxglove_json::{self as fx, stamp};
use nalgebra::Isometry3;
use serde_json::{json, Value};

use super::{
    CALIBRATION, COLOR, DEPTH, SIM_KEYPOINTS, SIM_KEYPOINTS_SCHEMA, SIM_TRUTH, SIM_TRUTH_SCHEMA, TF, TF_STATIC,
};
use crate::rgbd::Intrinsics;
use crate::sim::{SimEvent, SimRig};
use crate::tf::{BASE, CAMERA, MAP};

/// The depth image's encoding in a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthFormat {
    /// 16UC1, millimetres.
    Mm16,
    /// 32FC1, metres.
    M32,
}

pub(super) fn ns(t_s: f64) -> u64 {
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

/// An MCAP file of the robot's channels (images in CDR, the rest JSON with Foxglove's
/// schemas): what `record-sim` writes and `--source mcap` reads.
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
        let image = out.w.add_schema(ros2::types::IMAGE.name, "ros2msg", ros2::types::IMAGE_DEFINITION.as_bytes())?;
        for topic in [COLOR, DEPTH] {
            let cid = out.w.add_channel(image, topic, "cdr", &BTreeMap::new())?;
            out.channels.insert(topic, cid);
        }
        for (topic, schema) in [
            (TF, fx::FRAME_TRANSFORM),
            (TF_STATIC, fx::FRAME_TRANSFORM),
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

    /// A `sensor_msgs/msg/Image` (`rgb8`, `16UC1`, `32FC1`, little endian) of rows `step`
    /// bytes apart, in CDR.
    pub fn image(
        &mut self,
        topic: &'static str,
        t_ns: u64,
        (width, height): (u32, u32),
        encoding: &str,
        step: u32,
        data: &[u8],
    ) -> anyhow::Result<()> {
        let m = ros2::msg::Image {
            header: ros2::msg::Header { stamp: ros2::msg::Time::from_ns(t_ns), frame_id: CAMERA.to_string() },
            height,
            width,
            encoding: encoding.to_string(),
            is_bigendian: 0,
            step,
            data: data.to_vec(),
        };
        self.put_bytes(topic, t_ns, &ros2::encode(&m))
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
        self.put_bytes(topic, t_ns, &serde_json::to_vec(v)?)
    }

    fn put_bytes(&mut self, topic: &'static str, t_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        let channel_id = *self.channels.get(topic).context("unknown topic")?;
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.seq, log_time: t_ns, publish_time: t_ns };
        self.seq = self.seq.wrapping_add(1);
        self.w.write_to_known_channel(&header, data)?;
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
