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
    sim: node::SimArgs,
    #[command(flatten)]
    replay: node::ReplayArgs,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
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
            let config = robot_agent::Config {
                site_dir: r.site,
                id,
                zenoh: r.zenoh,
                source: r.source,
                clock: r.sim.clock(),
                scenario,
                seed: r.sim.seed,
                replay: r.replay,
                depth_window: r.depth,
                state: r.state,
                mcap: r.mcap,
                speed: r.speed,
                keypoints: r.keypoints,
            };
            robot_agent::run(config, node::shutdown_signal()).await
        }
    }
}
