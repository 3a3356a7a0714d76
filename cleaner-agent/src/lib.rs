//! cleaner-agent: one cleaning robot. When idle it pulls `proxemap/<site>/plan/<id>`;
//! it also follows that key, where the hub publishes revised plans, and switches to a
//! revised plan at the next cell boundary. It drives the plan on its base model (the
//! planner's simulator, time-scaled) or on a real ROS 2 base (`ros2_base`: Nav2's
//! FollowPath, dose metered from the measured motion), sprays the cells whose step says so, and reports
//! progress (cells, litres, time, position) through an outbox that survives the hub
//! being away. A state file lets it resume its plan after a restart.
//!
//! Three parts, each a type with its own task: the [`puller::Puller`] (plans asked for
//! and heard), the [`executor::Executor`] (the plan carried out, the state file) and the
//! [`outbox::Sender`] (progress to the hub).

pub mod exec;
pub mod executor;
pub mod meter;
pub mod outbox;
pub mod puller;
pub mod ros2_base;
pub mod state;

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use executor::Executor;
use node::{Health, Role};
use proto::keys;
use puller::Puller;
use site::Site;

#[derive(Debug, Clone)]
pub struct Config {
    pub site_dir: PathBuf,
    pub id: String,
    pub zenoh: node::ZenohArgs,
    /// Simulated seconds per wall second.
    pub time_scale: f64,
    /// Wall seconds between plan requests while there is nothing to do.
    pub poll_s: f64,
    /// The state file; default `<temp dir>/proxemap-<site>-<id>.json`.
    pub state: Option<PathBuf>,
    /// A state file older than this (wall seconds) is not resumed.
    pub resume_max_s: f64,
    /// What carries the plan out.
    pub base: Base,
}

/// What carries a plan out: the planner's own simulator (time-scaled), or a real ROS 2
/// base over Zenoh (Nav2's FollowPath, a speed limit, the spray command, `/tf`).
#[derive(Debug, Clone, PartialEq)]
pub enum Base {
    Sim,
    Ros2(Box<ros2_base::RosConfig>),
}

/// Offers waiting for the executor's next cell boundary.
const OFFERS: usize = 16;

/// How long the shutdown waits for the outbox to drain (the rest stays in the state file).
const OUTBOX_DRAIN: Duration = Duration::from_secs(1);

pub async fn run(config: Config, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let site = Site::load(&config.site_dir)?;
    let (site_id, id) = (site.id(), config.id.as_str());
    anyhow::ensure!(proto::valid_id(id), "bad cleaner id `{id}`");
    let health = Health::new(keys::cleaner_process(id));
    let mut executor = Executor::new(&config, &site, health.clone());
    let session = config.zenoh.open(Role::Node).await?;
    let _token = node::serve_health(&session, site_id, health.clone()).await?;
    let sender = outbox::Sender::new(&session, site_id, id, executor.outbox(), health.clone()).await?;
    let puller = Puller::new(&session, site_id, id, config.poll_s, health.clone()).await?;
    let (offers, offered) = tokio::sync::mpsc::channel(OFFERS);
    let (idle, idle_at) = tokio::sync::watch::channel(None);
    let ros = match &config.base {
        Base::Sim => None,
        Base::Ros2(cfg) => Some(ros2_base::RosBase::declare(&session, (**cfg).clone(), id).await?),
    };
    let tasks = [tokio::spawn(sender.run()), tokio::spawn(puller.run(offers, idle_at))];
    match ros {
        None => tokio::select! {
            _ = shutdown => {}
            _ = executor.run(offered, idle) => {}
        },
        Some(base) => tokio::select! {
            _ = shutdown => {}
            _ = executor.run_ros(base, offered, idle) => {}
        },
    }
    // Give the outbox a moment to drain; what is left is in the state file. Not a phase
    // that can overrun: a hub that is away is no fault of the shutdown.
    let down = node::Shutdown::begin(node::NODE_SHUTDOWN);
    down.enter("outbox", OUTBOX_DRAIN);
    executor.outbox().drain(OUTBOX_DRAIN).await;
    tasks.iter().for_each(|t| t.abort());
    down.enter("state", Duration::ZERO);
    executor.save();
    down.close_session(&session, node::SESSION_CLOSE).await?;
    down.finish()
}
