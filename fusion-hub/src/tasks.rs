//! The hub's long-running tasks, one type each (the shape of tokio's mini-redis): what it
//! needs is its fields, its work is its methods, `spawn` starts it.
//!
//! - [`Detections`]: drains the per-source intake lanes into the state.
//! - [`Progress`]: cleaners' progress reports into the planner.
//! - [`Ticker`]: moves the wall clock, publishes alerts, sets health, logs a status line.
//! - [`Snapshots`]: writes the state's snapshot every so often.

use std::sync::Arc;
use std::time::Duration;

use node::Health;
use proto::{Format, Limits};
use tokio::task::JoinHandle;

use crate::clock::HubClock;
use crate::hub::{lock, Hub, Shared};
use crate::intake::Lanes;
use crate::record::Event;
use crate::ClockMode;

/// How often the ticker moves the wall clock, publishes alerts and sets health.
pub(crate) const TICK: Duration = Duration::from_millis(200);

/// Detection frames from the intake lanes into the state, each counted once handled.
pub(crate) struct Detections {
    pub(crate) hub: Shared,
    pub(crate) health: Arc<Health>,
    pub(crate) lanes: Arc<Lanes>,
    pub(crate) clock: ClockMode,
    pub(crate) hub_clock: HubClock,
}

impl Detections {
    pub(crate) fn spawn(self) -> JoinHandle<()> {
        let lanes = self.lanes.clone();
        tokio::spawn(lanes.drain(move |sample| self.take(&sample)))
    }

    fn take(&self, sample: &zenoh::sample::Sample) {
        let outcome = self.ingest(sample);
        // Counted once handled, so a reader of health sees its effect too.
        match &outcome {
            Err(refused) => {
                tracing::debug!(key = %sample.key_expr(), error = %refused, "Rejected detection frame");
                self.health.reject(refused.reason());
            }
            // Stamp to arrival means something only when stamps are wall time.
            Ok(stamp_ns) if self.clock == ClockMode::Wall => {
                self.health.latency(Duration::from_nanos(node::now_ns().saturating_sub(*stamp_ns)))
            }
            Ok(_) => {}
        }
        // Sources of the site file have their own counters; every other key shares one,
        // so invented ids cannot grow the health reply.
        let counter = self.lanes.counter_of(sample.key_expr().as_str());
        if outcome.is_ok() {
            self.health.accepted_from(&counter);
        }
        self.health.frame_in_from(&counter);
    }

    /// Decodes, validates and ingests one detection sample, giving its stamp. One arrival
    /// time serves both the clock and the frame, and it is what gets recorded.
    fn ingest(&self, sample: &zenoh::sample::Sample) -> Result<u64, crate::input::Refused> {
        let key = sample.key_expr().as_str();
        let (payload, format) = (sample.payload().to_bytes(), node::format_of(sample.encoding()));
        let publisher = sample.source_info().map(|i| format!("{}:{}", i.source_id().zid(), i.source_id().eid()));
        let mut h = lock(&self.hub);
        let arrival_ns = self.hub_clock.now_ns();
        if h.rec.is_on() {
            h.rec.send(Event::Detection {
                key: key.to_string(),
                format,
                payload: payload.to_vec(),
                arrival_ns,
                publisher: publisher.clone(),
            });
        }
        let a = crate::input::Arrived { key, payload: &payload, format, arrival_ns, publisher: publisher.as_deref() };
        crate::input::detection(&mut h.state, a, self.clock, &Limits::default())
    }
}

/// Cleaners' progress, from the progress lanes into the planner.
pub(crate) struct Progress {
    pub(crate) hub: Shared,
    pub(crate) health: Arc<Health>,
    pub(crate) hub_clock: HubClock,
    pub(crate) lanes: crate::progress_lanes::ProgressLanes,
}

impl Progress {
    pub(crate) fn spawn(self) -> JoinHandle<()> {
        tokio::spawn(async move {
            while let Ok(sample) = self.lanes.recv_async().await {
                self.take(&sample);
            }
        })
    }

    fn take(&self, sample: &zenoh::sample::Sample) {
        let key = sample.key_expr().as_str();
        let (payload, format) = (sample.payload().to_bytes(), node::format_of(sample.encoding()));
        let outcome = {
            let mut h = lock(&self.hub);
            let Hub { state, planner, rec, .. } = &mut *h;
            if rec.is_on() {
                let arrival_ns = self.hub_clock.now_ns();
                rec.send(Event::Progress { key: key.to_string(), format, payload: payload.to_vec(), arrival_ns });
            }
            crate::input::progress(state, planner, key, &payload, format, &Limits::default())
        };
        match outcome {
            Ok(()) => self.health.add("progress_in", 1),
            Err(refused) => {
                static THROTTLE: node::Throttle = node::Throttle::new();
                if let Some(held_back) = THROTTLE.allow() {
                    tracing::warn!(%key, error = %refused, held_back, "Rejected progress");
                }
                self.health.reject(refused.reason());
            }
        }
    }
}

/// The wall clock moves windows even when no frame arrives; alerts go out; health is set;
/// a status line every 5 s.
pub(crate) struct Ticker {
    pub(crate) hub: Shared,
    pub(crate) health: Arc<Health>,
    pub(crate) session: zenoh::Session,
    pub(crate) alert_key: String,
    pub(crate) clock: ClockMode,
    pub(crate) hub_clock: HubClock,
    pub(crate) lanes: Arc<Lanes>,
}

impl Ticker {
    pub(crate) fn spawn(self) -> JoinHandle<()> {
        tokio::spawn(async move {
            for n in 1u64.. {
                tokio::time::sleep(TICK).await;
                let (status, alerts) = self.round();
                for alert in alerts {
                    tracing::info!(alert = alert.id, state = ?alert.state, zone = ?alert.zone, level = alert.level, "{}", alert.message);
                    match node::publish(&self.session, &self.alert_key, &alert, Format::Postcard).await {
                        Ok(()) => self.health.add("alerts_out", 1),
                        Err(error) => tracing::warn!(%error, "Alert not published"),
                    }
                }
                if n.is_multiple_of(25) {
                    let (frames, people_now, cells_cleaned) = status;
                    let rejected = self.health.rejected_total();
                    tracing::info!(frames, people_now, rejected, cells_cleaned, "status");
                }
            }
        })
    }

    /// One round under the lock: (frames, people now, cells cleaned), and the alerts to send.
    fn round(&self) -> ((u64, u32, u64), Vec<proto::Alert>) {
        let mut h = lock(&self.hub);
        h.round += 1;
        if self.clock == ClockMode::Wall {
            h.tick(self.hub_clock.now_ns());
        }
        h.rec.views(&h.state);
        h.report(&self.health, self.lanes.queued());
        let alerts = h.take_alerts(&self.alert_key);
        ((h.state.frames, h.state.people_now(), h.planner.totals().cells_cleaned), alerts)
    }
}

/// The state's snapshot, written every `every`.
pub(crate) struct Snapshots {
    pub(crate) hub: Shared,
    pub(crate) health: Arc<Health>,
    pub(crate) path: std::path::PathBuf,
    pub(crate) every: Duration,
}

impl Snapshots {
    pub(crate) fn spawn(self) -> JoinHandle<()> {
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(self.every).await;
                crate::serve::write_snapshot(&self.path, &self.hub, &self.health).await;
            }
        })
    }
}
