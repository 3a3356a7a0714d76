//! Our recordings' messages: JSON with Foxglove's schemas (and the simulator's side
//! channels), images in ROS 2 CDR (through `ros_source::decode`, as a robot's; older
//! recordings' base64 JSON images are still read), each checked; a frame is whole once its
//! depth, calibration and keypoints (or colour, for the pose model) of one timestamp are in.

use std::collections::BTreeMap;

use foxglove_json::base64_decode;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use serde_json::Value;

use super::{BagEvent, KeypointSource, Taken, CALIBRATION, COLOR, DEPTH, SIM_KEYPOINTS, SIM_TRUTH, TF, TF_STATIC};
use crate::depth::DepthImage;
use crate::image::{Colour, RawImage};
use crate::rgbd::{Frame, Intrinsics};
use crate::ros_source::{decode, ColourData, Input, Role, Stamped};
use crate::sim::Truth;
use crate::tf::CAMERA;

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

/// One part of a frame, parsed.
enum Part {
    Depth(DepthImage),
    Calibration(Intrinsics),
    Keypoints(Vec<[[f32; 3]; 17]>),
    Colour(Colour),
}

/// A CDR `sensor_msgs/msg/Image` on the colour or depth channel, with its stamp.
fn cdr_image(topic: &str, data: &[u8]) -> Result<(u64, Part), String> {
    let role = if topic == DEPTH { Role::Depth } else { Role::Color };
    match decode(role, data).map_err(|r| r.why)? {
        Input::Depth(d) => Ok((d.stamp_ns, Part::Depth(d.data))),
        Input::Color(Stamped { stamp_ns, data: ColourData::Rgb(c), .. }) => Ok((stamp_ns, Part::Colour(c))),
        _ => Err(format!("{topic}: not an image")),
    }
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

/// Frames being put together from their messages, by image timestamp.
#[derive(Default)]
pub(super) struct Frames {
    partial: BTreeMap<u64, Partial>,
}

impl Frames {
    /// One JSON message.
    pub(super) fn take(&mut self, msg: &mcap::Message, source: &mut KeypointSource) -> anyhow::Result<Taken> {
        let topic = msg.channel.topic.as_str();
        // The channel that gives keypoints is read; the other one is not.
        if (topic == COLOR || topic == SIM_KEYPOINTS) && topic != source.topic() {
            return Ok(Taken::default());
        }
        if msg.channel.message_encoding == "cdr" && (topic == COLOR || topic == DEPTH) {
            return match cdr_image(topic, &msg.data) {
                Ok((t_ns, part)) => self.part(t_ns, Ok(part), source),
                Err(why) => Ok(Taken::refused(why)),
            };
        }
        let v: Value = match serde_json::from_slice(&msg.data) {
            Ok(v) => v,
            Err(e) => return Ok(Taken::refused(format!("not JSON: {e}"))),
        };
        let Some(t_ns) = time_of(&v) else { return Ok(Taken::refused("no timestamp".into())) };
        let t_s = t_ns as f64 / 1e9;
        Ok(match topic {
            TF | TF_STATIC => match parse_transform(&v) {
                Some((parent, child, m)) => {
                    Taken::event(BagEvent::Transform { parent, child, t_s: (topic == TF).then_some(t_s), m })
                }
                None => Taken::refused("bad transform".into()),
            },
            SIM_TRUTH => match parse_truth(&v) {
                Some(people) => Taken::event(BagEvent::Truth { t_s, people }),
                None => Taken::refused("bad truth".into()),
            },
            DEPTH => self.part(t_ns, parse_depth(&v).map(Part::Depth), source)?,
            COLOR => self.part(t_ns, parse_color(&v).map(Part::Colour), source)?,
            CALIBRATION => {
                self.part(t_ns, parse_calibration(&v).map(Part::Calibration).ok_or("bad calibration".into()), source)?
            }
            SIM_KEYPOINTS => {
                self.part(t_ns, parse_keypoints(&v).map(Part::Keypoints).ok_or("bad keypoints".into()), source)?
            }
            _ => Taken::default(),
        })
    }

    /// A part of the frame at `t_ns`; the frame when it is whole.
    fn part(&mut self, t_ns: u64, part: Result<Part, String>, source: &mut KeypointSource) -> anyhow::Result<Taken> {
        let mut taken = Taken::default();
        let p = self.partial.entry(t_ns).or_default();
        match part {
            Ok(Part::Depth(d)) => p.depth = Some(d),
            Ok(Part::Calibration(c)) => p.intrinsics = Some(c),
            Ok(Part::Keypoints(k)) => p.keypoints = Some(k),
            Ok(Part::Colour(c)) => p.colour = Some(c),
            Err(why) => taken.refused.push(why),
        }
        let whole = p.depth.is_some()
            && p.intrinsics.is_some()
            && match source {
                KeypointSource::Sim => p.keypoints.is_some(),
                KeypointSource::Pose(..) => p.colour.is_some(),
            };
        if whole {
            if let Some(p) = self.partial.remove(&t_ns) {
                match p.frame(t_ns, source)? {
                    Ok(f) => taken.events.push(BagEvent::Frame(f)),
                    Err(why) => taken.refused.push(why),
                }
            }
        }
        // Parts of frames that never completed, long past, are given up.
        while self.partial.first_key_value().is_some_and(|(k, _)| k.saturating_add(2_000_000_000) < t_ns) {
            self.partial.pop_first();
            taken.refused.push("incomplete frame".into());
        }
        Ok(taken)
    }
}

impl Partial {
    /// The whole frame: sizes checked, keypoints from the side channel or the pose model.
    fn frame(self, t_ns: u64, source: &mut KeypointSource) -> anyhow::Result<Result<Frame, String>> {
        let (Some(depth), Some(intrinsics)) = (self.depth, self.intrinsics) else {
            return Ok(Err("incomplete frame".into()));
        };
        if (depth.width, depth.height) != (intrinsics.width, intrinsics.height) {
            return Ok(Err("depth and calibration sizes differ".into()));
        }
        let keypoints = match (source, self.keypoints, self.colour) {
            (KeypointSource::Sim, Some(k), _) => k,
            (KeypointSource::Pose(pose), _, Some(c)) => {
                if (c.width, c.height) != (depth.width, depth.height) {
                    return Ok(Err(format!(
                        "colour {}x{} and depth {}x{} differ: the depth must be registered to the colour camera",
                        c.width, c.height, depth.width, depth.height
                    )));
                }
                pose.keypoints(&c).map_err(|r| anyhow::anyhow!("pose model: {}", r.why))?
            }
            _ => return Ok(Err("incomplete frame".into())),
        };
        let stamp_s = t_ns as f64 / 1e9;
        Ok(Ok(Frame { stamp_s, frame_id: CAMERA.to_string(), intrinsics, depth, keypoints }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove_json::base64;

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
