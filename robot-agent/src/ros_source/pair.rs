//! Steps 2 and 3: colour and depth paired by header stamp, then a pair to the RGB-D frame
//! the perceiver places (the pose model on its colour).

use std::collections::VecDeque;
use std::time::Duration;

use anyhow::Context;

use super::{ColourData, Input, Stamped};
use crate::depth::DepthImage;
use crate::image::{Colour, Refused};
use crate::rgbd::{Frame, Intrinsics};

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
