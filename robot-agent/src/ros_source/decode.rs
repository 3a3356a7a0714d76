//! Step 1: one CDR message of a topic's role to what it gives, or the reason it was refused.

use nalgebra::Isometry3;
use ros2::msg::{CameraInfo, CompressedImage, Image, Message, TfMessage};

use super::Role;
use crate::depth::DepthImage;
use crate::image::{Colour, RawImage, Refused};
use crate::rgbd::Intrinsics;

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
                let (parent, child, m) = ros2::tf::rigid(&t).map_err(|e| Refused::new("transform", e))?;
                let t_s = match role {
                    Role::TfStatic => None,
                    _ => Some(stamp_ns(t.header.stamp)? as f64 / 1e9),
                };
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

#[cfg(test)]
mod tests {
    use super::*;
    use ros2::msg::{Header, Time, TransformStamped};

    fn header(ns: u64, frame: &str) -> Header {
        Header { stamp: Time::from_ns(ns), frame_id: frame.into() }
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
