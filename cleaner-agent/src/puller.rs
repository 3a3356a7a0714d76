//! The plan side of a cleaner: it asks the hub for a plan while the executor is idle
//! (every `poll_s`, or at once when it becomes idle), and hears the revised plans the hub
//! publishes on its plan key. Both go to the executor as offers; the executor decides
//! which it takes.

use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use node::Health;
use proto::{keys, CleaningPlan, Format, Limits, PlanRequest};
use tokio::sync::{mpsc, watch};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

/// A plan for the executor: pulled (its answer to asking when idle) or revised (published
/// by the hub on the plan key).
#[derive(Debug, Clone, PartialEq)]
pub struct Offer {
    pub plan: CleaningPlan,
    pub revised: bool,
}

/// Where the executor is when it is idle and wants a plan; `None` while it is busy.
pub type Idle = watch::Receiver<Option<[f64; 2]>>;

pub struct Puller {
    session: zenoh::Session,
    site_id: String,
    id: String,
    poll: Duration,
    health: Arc<Health>,
    revisions: Subscriber<FifoChannelHandler<Sample>>,
}

impl Puller {
    /// Subscribes to this cleaner's plan key (before the first pull, so no revision made
    /// in between is missed).
    pub async fn new(
        session: &zenoh::Session,
        site_id: &str,
        id: &str,
        poll_s: f64,
        health: Arc<Health>,
    ) -> anyhow::Result<Puller> {
        let revisions =
            session.declare_subscriber(keys::plan(site_id, id)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Puller {
            session: session.clone(),
            site_id: site_id.to_string(),
            id: id.to_string(),
            poll: Duration::from_secs_f64(poll_s.max(0.05)),
            health,
            revisions,
        })
    }

    /// Pulls while the executor is idle and passes every plan on, until the executor is
    /// gone.
    pub async fn run(self, offers: mpsc::Sender<Offer>, mut idle: Idle) {
        loop {
            let at = *idle.borrow_and_update();
            if let Some(pos) = at {
                if let Some(plan) = self.pull(pos).await {
                    if offers.send(Offer { plan, revised: false }).await.is_err() {
                        return;
                    }
                }
            }
            tokio::select! {
                s = self.revisions.recv_async() => {
                    let Ok(s) = s else { return };
                    if let Some(plan) = self.revision(&s) {
                        if offers.send(Offer { plan, revised: true }).await.is_err() {
                            return;
                        }
                    }
                }
                changed = idle.changed() => if changed.is_err() { return },
                _ = tokio::time::sleep(self.poll) => {}
            }
        }
    }

    /// A revised plan published on the plan key, if it is a good one for this cleaner.
    fn revision(&self, s: &Sample) -> Option<CleaningPlan> {
        match node::decode_bytes::<CleaningPlan>(s.payload(), s.encoding(), &Limits::default()) {
            Ok(p) if p.cleaner == self.id => Some(p),
            Ok(_) => {
                self.health.reject("source_mismatch");
                None
            }
            Err(error) => {
                tracing::warn!(%error, "Rejected revised plan");
                self.health.reject(error.reason());
                None
            }
        }
    }

    /// Asks once; failures are counted and logged. Latency is the plan's round trip.
    async fn pull(&self, pos: [f64; 2]) -> Option<CleaningPlan> {
        let asked = Instant::now();
        match fetch_plan(&self.session, &self.site_id, &self.id, pos, &self.health).await {
            Ok(Some(p)) => {
                self.health.latency(asked.elapsed());
                Some(p)
            }
            Ok(None) => None,
            Err(error) => {
                self.health.reject(error_reason(&error));
                tracing::warn!(%error, "No plan");
                None
            }
        }
    }
}

fn error_reason(e: &anyhow::Error) -> &'static str {
    match e.downcast_ref::<proto::DecodeError>() {
        Some(d) => d.reason(),
        None => "no_reply",
    }
}

/// Asks the hub for this cleaner's plan. `Ok(None)`: nobody answered with one (an error
/// reply, such as the hub's to a cleaner it does not see as live, is no plan).
async fn fetch_plan(
    session: &zenoh::Session,
    site: &str,
    id: &str,
    pos: [f64; 2],
    health: &Health,
) -> anyhow::Result<Option<CleaningPlan>> {
    let req = PlanRequest {
        version: proto::VERSION,
        cleaner: id.to_string(),
        pos_map_m: Some([pos[0] as f32, pos[1] as f32]),
    };
    let replies = session
        .get(keys::plan(site, id))
        .payload(proto::encode(&req, Format::Postcard))
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        // The hub splits the whole floor among the cleaners: seconds on a loaded machine.
        .timeout(Duration::from_secs(30))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .context("querying the plan")?;
    // The first good plan; a bad reply (another queryable on the key, say) is counted and
    // the others are still read.
    while let Ok(reply) = replies.recv_async().await {
        let sample = match reply.result() {
            Ok(s) => s,
            Err(e) => {
                tracing::debug!(reply = ?e.payload().try_to_string().ok(), "The hub refused a plan");
                continue;
            }
        };
        match node::decode_bytes::<CleaningPlan>(sample.payload(), sample.encoding(), &Limits::default()) {
            Ok(plan) if plan.cleaner == id => return Ok(Some(plan)),
            Ok(plan) => {
                health.reject("plan_for_another_cleaner");
                tracing::warn!(for_cleaner = %plan.cleaner, "A plan for another cleaner; ignored");
            }
            Err(e) => {
                health.reject(e.reason());
                tracing::warn!(error = %e, "A plan reply that does not decode; ignored");
            }
        }
    }
    Ok(None)
}
