//! The `robot-agent` binary: parses flags, sets up tracing, and runs the robot (the default),
//! `eval` (accuracy against the simulator's truth) or `record-sim` (the simulated RGB-D
//! stream to an MCAP file).

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use robot_agent::{bag, depth};

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap patrol robot: zig-zag patrol, RGB-D people in the map frame")]
#[command(args_conflicts_with_subcommands = true)]
struct Args {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    run: RunArgs,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// This robot's id, as in site.toml.
    #[arg(long)]
    id: Option<String>,
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    source: robot_agent::SourceMode,
    /// `--source mcap`: the recording.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// `--source mcap`: times recorded speed; 0 plays as fast as it goes.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// `--source mcap`: where colour keypoints come from (`sim`: the recording's side
    /// channel; `pose`: the pose model on its colour frames).
    #[arg(long, value_enum)]
    keypoints: Option<bag::Keypoints>,
    /// How the 10x10 depth window becomes one depth.
    #[arg(long, value_enum, default_value = "median")]
    depth: depth::Window,
    /// The patrol's state file; a restart resumes the patrol from it.
    #[arg(long)]
    state: Option<PathBuf>,
    #[command(flatten)]
    ros: RosArgs,
    #[command(flatten)]
    sim: node::SimArgs,
    #[command(flatten)]
    replay: node::ReplayArgs,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
}

/// A ROS 2 robot's topics and frames: `--source ros2`, and ROS 2 recordings.
#[derive(Debug, clap::Args)]
struct RosArgs {
    #[command(flatten)]
    wire: ros2::MappingArgs,
    /// Colour images: `sensor_msgs/Image` (rgb8, bgr8, mono8) or `CompressedImage` (JPEG,
    /// PNG; over bridge keys, a topic ending `/compressed`).
    #[arg(long, default_value = robot_agent::ros_source::HSR_COLOR)]
    color_topic: String,
    /// Depth registered to the colour camera: 16UC1 (mm) or 32FC1 (m).
    #[arg(long, default_value = robot_agent::ros_source::HSR_DEPTH)]
    depth_topic: String,
    #[arg(long, default_value = robot_agent::ros_source::HSR_CAMERA_INFO)]
    camera_info_topic: String,
    #[arg(long, default_value = "/tf")]
    tf_topic: String,
    #[arg(long, default_value = "/tf_static")]
    tf_static_topic: String,
    /// The frame people are placed in.
    #[arg(long, default_value = "map")]
    map_frame: String,
    /// The robot's base frame (its pose is map -> base).
    #[arg(long, default_value = "base_footprint")]
    base_frame: String,
    /// Colour and depth at most this far apart in stamp are one RGB-D frame, ms.
    #[arg(long, default_value_t = robot_agent::ros_source::PAIR_TOLERANCE_MS)]
    pair_tolerance_ms: u64,
}

impl RosArgs {
    fn parse(self) -> anyhow::Result<robot_agent::ros_source::Ros2Args> {
        let mapping = self.wire.mapping()?;
        let topics = robot_agent::ros_source::Topics {
            color: self.color_topic,
            depth: self.depth_topic,
            camera_info: self.camera_info_topic,
            tf: self.tf_topic,
            tf_static: self.tf_static_topic,
        };
        // Every topic a key now, so a bad name is a clear error at the start.
        for (t, role) in topics.subscriptions(true) {
            mapping.subscribe_key(&t, &role.ros_type())?;
        }
        Ok(robot_agent::ros_source::Ros2Args {
            mapping,
            topics,
            map_frame: self.map_frame.trim_start_matches('/').to_string(),
            base_frame: self.base_frame.trim_start_matches('/').to_string(),
            pair_tolerance: std::time::Duration::from_millis(self.pair_tolerance_ms),
        })
    }
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Accuracy against the simulator's truth: position error, id switches, recall, precision.
    Eval {
        #[command(flatten)]
        run: SimRun,
        #[arg(long, default_value_t = 120.0)]
        seconds: f64,
        #[arg(long, value_enum, default_value = "median")]
        depth: depth::Window,
        /// Score a sim recording (its `/sim/truth` channel) instead of a live simulation.
        #[arg(long)]
        mcap: Option<PathBuf>,
        #[arg(long, value_enum, default_value = "sim")]
        keypoints: bag::Keypoints,
        #[arg(long)]
        json: bool,
    },
    /// Records the simulated robot's RGB-D stream (Foxglove schemas) into an MCAP file.
    RecordSim {
        #[command(flatten)]
        run: SimRun,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        #[arg(long, value_enum, default_value = "mm16")]
        depth_format: bag::DepthFormat,
    },
}

/// The simulated run that `eval` scores and `record-sim` records.
#[derive(Debug, clap::Args)]
struct SimRun {
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    /// The robot (default: the site's first).
    #[arg(long)]
    id: Option<String>,
    /// Simulated seconds of crowd before the robot starts (the site fills up).
    #[arg(long, default_value_t = 600.0)]
    warmup: f64,
    /// Seed of the simulated crowd (default: the site's).
    #[arg(long)]
    seed: Option<u64>,
    /// `crowd`, or one walker: `walk:x0,y0;x1,y1;...[@speed]`.
    #[arg(long, default_value = "crowd")]
    scenario: String,
}

fn main() -> anyhow::Result<()> {
    node::run_main(main_async())
}

async fn main_async() -> anyhow::Result<()> {
    node::init_tracing();
    let a = Args::parse();
    match a.cmd {
        Some(Cmd::Eval { run: SimRun { site, id, warmup, seed, scenario }, seconds, depth, mcap, keypoints, json }) => {
            let scenario = crowd_sim::Scenario::parse(&scenario)?;
            let f = match mcap {
                Some(path) => {
                    let s = site::Site::load(&site)?;
                    let range = s.config.robots.first().map_or(4.0, |r| r.range_m).min(5.0);
                    bag::eval_mcap(&path, keypoints, depth, range)?
                }
                None => robot_agent::eval_sim(&site, id.as_deref(), warmup, seconds, seed, scenario, depth)?,
            };
            if json {
                println!("{}", serde_json::to_string_pretty(&f)?);
            } else {
                println!("{f}");
            }
            Ok(())
        }
        Some(Cmd::RecordSim { run: SimRun { site, id, warmup, seed, scenario }, out, seconds, depth_format }) => {
            let scenario = crowd_sim::Scenario::parse(&scenario)?;
            let r = bag::record_sim(&site, id.as_deref(), warmup, seconds, seed, scenario, depth_format, &out)?;
            println!(
                "{}: {} RGB-D frames, {} transforms, {:.1} MB",
                out.display(),
                r.frames,
                r.transforms,
                r.bytes as f64 / 1e6
            );
            Ok(())
        }
        None => {
            let r = a.run;
            let id = r.id.ok_or_else(|| anyhow::anyhow!("--id is required to run a robot"))?;
            let scenario = crowd_sim::Scenario::parse(&r.sim.scenario)?;
            // A real robot stamps its messages with its own (Unix) clock; that is ours too.
            let clock = match r.source {
                robot_agent::SourceMode::Ros2 => node::SimClock { epoch_ns: 0, time_scale: 1.0 },
                _ => r.sim.clock(),
            };
            let config = robot_agent::Config {
                site_dir: r.site,
                id,
                zenoh: r.zenoh,
                source: r.source,
                clock,
                scenario,
                seed: r.sim.seed,
                replay: r.replay,
                depth_window: r.depth,
                state: r.state,
                mcap: r.mcap,
                speed: r.speed,
                keypoints: r.keypoints,
                ros2: r.ros.parse()?,
            };
            robot_agent::run(config, node::shutdown_signal()).await
        }
    }
}
