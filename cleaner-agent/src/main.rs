//! The `cleaner-agent` binary: parses flags, sets up tracing, calls `cleaner_agent::run`.
//! (The paper's Table 1 is `proxemap-tools table1`.)

use std::path::PathBuf;

use clap::Parser;

#[derive(Debug, Parser)]
#[command(version, about = "Proxemap cleaner: pulls its dwell-time plan and carries it out")]
struct Args {
    /// This cleaner's id, as in site.toml.
    #[arg(long)]
    id: Option<String>,
    #[arg(long, default_value = "deploy/sites/foodcourt")]
    site: PathBuf,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    time_scale: f64,
    /// Wall seconds between plan requests while idle.
    #[arg(long, default_value_t = 2.0)]
    poll_s: f64,
    /// State file to resume from after a restart (default in the temp directory).
    #[arg(long)]
    state: Option<PathBuf>,
    /// Wall seconds a state file stays worth resuming.
    #[arg(long, default_value_t = 300.0)]
    resume_max_s: f64,
    /// What carries the plan out: the planner's simulator, or a ROS 2 base (Nav2) over Zenoh.
    #[arg(long, value_enum, default_value = "sim")]
    base: BaseKind,
    #[command(flatten)]
    ros: RosArgs,
    #[command(flatten)]
    zenoh: node::ZenohArgs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BaseKind {
    Sim,
    Ros2,
}

/// `--base ros2`: how the base's ROS 2 topics are put on Zenoh, their names and frames.
#[derive(Debug, clap::Args)]
struct RosArgs {
    #[command(flatten)]
    wire: ros2::MappingArgs,
    /// Nav2's path-following action (the controller server's).
    #[arg(long, default_value = "/follow_path")]
    follow_path: String,
    /// Where the speed each stretch needs goes (`nav2_msgs/msg/SpeedLimit`, m/s).
    #[arg(long, default_value = "/speed_limit")]
    speed_limit_topic: String,
    /// Where the spray command goes (`std_msgs/msg/Float32MultiArray`, L/min per section).
    #[arg(long, default_value = "/sprayer/flow_lpm")]
    spray_topic: String,
    #[arg(long, default_value = "/tf")]
    tf_topic: String,
    #[arg(long, default_value = "/tf_static")]
    tf_static_topic: String,
    #[arg(long, default_value = "map")]
    map_frame: String,
    #[arg(long, default_value = "base_link")]
    base_frame: String,
    /// Nav2's controller, goal checker and progress checker plugins (empty: the server's default).
    #[arg(long, default_value = "")]
    controller_id: String,
    #[arg(long, default_value = "")]
    goal_checker_id: String,
    #[arg(long, default_value = "")]
    progress_checker_id: String,
}

impl RosArgs {
    fn parse(self) -> anyhow::Result<cleaner_agent::ros2_base::RosConfig> {
        let mapping = self.wire.mapping()?;
        // Every name checked now, not at the first plan.
        for t in [&self.follow_path, &self.speed_limit_topic, &self.spray_topic, &self.tf_topic, &self.tf_static_topic]
        {
            mapping.subscribe_key(t, &ros2::types::TF_MESSAGE)?;
        }
        Ok(cleaner_agent::ros2_base::RosConfig {
            mapping,
            follow_path: self.follow_path,
            speed_limit: self.speed_limit_topic,
            spray: self.spray_topic,
            tf: self.tf_topic,
            tf_static: self.tf_static_topic,
            map_frame: self.map_frame,
            base_frame: self.base_frame,
            controller_id: self.controller_id,
            goal_checker_id: self.goal_checker_id,
            progress_checker_id: self.progress_checker_id,
        })
    }
}

fn main() -> anyhow::Result<()> {
    node::run_main(main_async())
}

async fn main_async() -> anyhow::Result<()> {
    node::init_tracing();
    let a = Args::parse();
    let config = cleaner_agent::Config {
        site_dir: a.site,
        id: a.id.ok_or_else(|| anyhow::anyhow!("--id is required"))?,
        zenoh: a.zenoh,
        time_scale: a.time_scale,
        poll_s: a.poll_s,
        state: a.state,
        resume_max_s: a.resume_max_s,
        base: match a.base {
            BaseKind::Sim => cleaner_agent::Base::Sim,
            BaseKind::Ros2 => cleaner_agent::Base::Ros2(Box::new(a.ros.parse()?)),
        },
    };
    cleaner_agent::run(config, node::shutdown_signal()).await
}
