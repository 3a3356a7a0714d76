//! RGB-D recordings as MCAP, images binary in ROS 2 CDR and the rest JSON with Foxglove's
//! schemas (`foxglove_json`): `record-sim` writes the simulated robot's stream,
//! `--source mcap` and `eval --mcap` read one back.
//!
//! Channels: `/tf` and `/tf_static` (`foxglove.FrameTransform`: map -> base_link at 10 Hz,
//! base_link -> camera once), `/camera/color/image` (`sensor_msgs/msg/Image` in CDR, rgb8;
//! recordings before it was binary have `foxglove.RawImage` JSON, still read),
//! `/camera/depth/image` (the same, 16UC1 millimetres or 32FC1 metres),
//! `/camera/calibration` (`foxglove.CameraCalibration`), and from the simulator only:
//! `/sim/keypoints` (`proxemap.SimKeypoints`: the keypoint side channel) and `/sim/truth`
//! (`proxemap.SimTruth`: where everyone really was).

//!
//! `write` makes our recordings, `json` reads their messages, ROS 2 recordings' CDR goes
//! through `ros_source` as live, and `play` paces a recording into the robot's outputs.

mod json;
mod play;
mod write;

use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::Path;

use anyhow::Context;
use nalgebra::Isometry3;

use crate::depth::Window;
use crate::rgbd::Frame;
use crate::sim::Truth;

pub use play::{eval_mcap, play};
pub use write::{record_sim, DepthFormat, Recorded, Writer};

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
    header_is_ros2(&mut f, path)
}

/// [`is_ros2`] on an open file at its start.
fn header_is_ros2(f: &mut impl Read, path: &Path) -> anyhow::Result<bool> {
    let mut head = [0u8; 8 + 1 + 8 + 4];
    f.read_exact(&mut head).with_context(|| format!("{} is too short for an MCAP file", path.display()))?;
    anyhow::ensure!(head[..8] == mcap::MAGIC[..] && head[8] == 0x01, "{} is not an MCAP file", path.display());
    let n = u32::from_le_bytes([head[17], head[18], head[19], head[20]]) as usize;
    let mut profile = vec![0u8; n.min(64)];
    f.read_exact(&mut profile).with_context(|| format!("reading {}", path.display()))?;
    Ok(n == 4 && profile == b"ros2")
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

/// What one message gave: events to hand on, and refusals to count.
#[derive(Default)]
struct Taken {
    events: Vec<BagEvent>,
    refused: Vec<String>,
}

impl Taken {
    fn event(e: BagEvent) -> Taken {
        Taken { events: vec![e], refused: Vec::new() }
    }

    fn refused(why: String) -> Taken {
        Taken { events: Vec::new(), refused: vec![why] }
    }
}

/// A ROS 2 recording's message (CDR), by the topic flags, as `--source ros2` takes it.
fn take_ros2(
    msg: &mcap::Message,
    ros: &crate::ros_source::Ros2Args,
    pairer: &mut crate::ros_source::Pairer,
    source: &mut KeypointSource,
) -> anyhow::Result<Taken> {
    use crate::ros_source::{decode, Input};
    let ty = msg.channel.schema.as_ref().map(|s| s.name.as_str());
    let Some(role) = ros.topics.role(&msg.channel.topic, ty) else { return Ok(Taken::default()) };
    Ok(match decode(role, &msg.data) {
        Err(r) => Taken::refused(r.to_string()),
        Ok(Input::Transforms(ts)) => Taken {
            events: ts
                .into_iter()
                .map(|t| BagEvent::Transform { parent: t.parent, child: t.child, t_s: t.t_s, m: t.m })
                .collect(),
            refused: Vec::new(),
        },
        Ok(other) => {
            let Some(pair) = pairer.push(other) else { return Ok(Taken::default()) };
            let KeypointSource::Pose(pose) = source else {
                anyhow::bail!("a ROS 2 recording has no keypoint side channel (--keypoints pose)")
            };
            match pair.frame(pose) {
                Ok(frame) => Taken::event(BagEvent::Frame(frame)),
                Err(r) => Taken::refused(r.to_string()),
            }
        }
    })
}

/// The messages of an MCAP file, streamed (a recording of RGB-D frames runs to
/// gigabytes), and whether it is a ROS 2 recording ([`is_ros2`]). No record is longer than
/// the file, which bounds what a corrupt length can make it allocate.
fn messages(path: &Path) -> anyhow::Result<(mcap::io::MessageReader<BufReader<File>>, bool)> {
    let opened = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let len = opened.metadata().with_context(|| format!("reading {}", path.display()))?.len();
    let mut file = BufReader::new(opened);
    let ros2 = header_is_ros2(&mut file, path)?;
    file.rewind().with_context(|| format!("reading {}", path.display()))?;
    let limit = usize::try_from(len).unwrap_or(usize::MAX);
    let options = mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(limit);
    Ok((mcap::io::MessageReader::new_with_options(file, options), ros2))
}

/// Reads `path` and calls `f` with (log time ns, event) in log-time order: our recordings'
/// messages, or a ROS 2 recording's (profile `ros2`) by the topic flags of `ros`. Bad messages are
/// counted in `bad` and skipped with a warning; a file that is no MCAP is an error, and so
/// is `--keypoints pose` without a pose model.
pub fn read(
    path: &Path,
    keypoints: Keypoints,
    ros: &crate::ros_source::Ros2Args,
    bad: &mut u64,
    mut f: impl FnMut(u64, BagEvent) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut source = KeypointSource::open(keypoints)?;
    let mut frames = json::Frames::default();
    let mut pairer = crate::ros_source::Pairer::new(ros.pair_tolerance);
    let mut warned = false;
    // Ours also hold CDR (the images), so the file's profile tells which reading it takes.
    let (messages, ros2) = messages(path)?;
    for msg in messages {
        let msg = msg.with_context(|| format!("reading {}", path.display()))?;
        let taken = if ros2 {
            take_ros2(&msg, ros, &mut pairer, &mut source).with_context(|| path.display().to_string())?
        } else {
            frames.take(&msg, &mut source)?
        };
        for why in taken.refused {
            *bad += 1;
            if !warned {
                tracing::warn!(topic = msg.channel.topic, %why, "Bad message in the recording (further ones only counted)");
                warned = true;
            }
        }
        for e in taken.events {
            f(msg.log_time, e)?;
        }
    }
    Ok(())
}
