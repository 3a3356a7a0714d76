//! The hub's shared state behind one lock: the ingest state, the planner and the recorder,
//! with what the ticker and the queries do to them as methods.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use node::Health;

use crate::plan::Planner;
use crate::record::{Event, Recorder};
use crate::state::HubState;

pub(crate) struct Hub {
    pub(crate) state: HubState,
    pub(crate) planner: Planner,
    /// Ticker rounds so far (every `TICK`): statistics are computed at most once per round.
    pub(crate) round: u64,
    /// Every window's statistics as of a round.
    stats: Option<(u64, Arc<BTreeMap<String, proto::Stats>>)>,
    /// Every input is recorded while this lock is held, so the file has the state's order.
    pub(crate) rec: Arc<Recorder>,
}

pub(crate) type Shared = Arc<Mutex<Hub>>;

/// The hub's lock. Events recorded while it is held are handed to the recorder's writer
/// when it is released, so a slow disk never holds the lock (`Recorder::deliver`).
pub(crate) struct HubGuard<'a> {
    guard: Option<MutexGuard<'a, Hub>>,
}

impl std::ops::Deref for HubGuard<'_> {
    type Target = Hub;
    fn deref(&self) -> &Hub {
        self.guard.as_deref().expect("held until dropped")
    }
}

impl std::ops::DerefMut for HubGuard<'_> {
    fn deref_mut(&mut self) -> &mut Hub {
        self.guard.as_deref_mut().expect("held until dropped")
    }
}

impl Drop for HubGuard<'_> {
    fn drop(&mut self) {
        if let Some(g) = self.guard.take() {
            let rec = g.rec.clone();
            drop(g);
            rec.deliver();
        }
    }
}

/// Takes the hub's lock (`node::sync`'s policy: a lock poisoned by a panic ends the
/// process, which restarts from its snapshot).
pub(crate) fn lock(h: &Shared) -> HubGuard<'_> {
    HubGuard { guard: Some(node::sync::lock(h)) }
}

impl Hub {
    pub(crate) fn new(state: HubState, planner: Planner, rec: Arc<Recorder>) -> Hub {
        Hub { state, planner, round: 0, stats: None, rec }
    }

    /// Moves the state's clock to `now_ns`, recorded.
    pub(crate) fn tick(&mut self, now_ns: u64) {
        self.rec.send(Event::Tick { now_ns });
        self.state.tick(now_ns);
    }

    /// The state's figures on the health key (`queued`: frames waiting in the intake).
    pub(crate) fn report(&self, health: &Health, queued: u64) {
        let s = &self.state;
        health.set("fused_tracks_opened", s.fusion.opened());
        health.set("fused_tracks_merged", s.fusion.merged());
        health.set("second_tick_us", s.second_us);
        health.set("second_tick_us_max", s.second_us_max);
        health.set("late_frames", s.late_frames);
        health.set("clock_resyncs", s.resyncs());
        health.set("seq_resets", s.seq_resets());
        health.set("sources_forgotten", s.sources_forgotten);
        health.set("sources", s.source_count() as u64);
        health.set("fused_tracks", s.fusion.tracks().len() as u64);
        health.set("fusion_capped", s.fusion.capped());
        health.set_rss();
        health.set("max_clock_skew_ms", (s.max_skew_s() * 1e3) as u64);
        let totals = self.planner.totals();
        health.set("people_now", u64::from(s.people_now()));
        health.set("cells_cleaned", totals.cells_cleaned);
        health.set("cleaning_time_ms", (totals.cleaning_time_s * 1e3) as u64);
        health.set("frames_accepted", s.frames);
        health.set("intake_queued", queued);
    }

    /// The alerts raised or cleared since the last call, recorded as sent on `key`.
    pub(crate) fn take_alerts(&mut self, key: &str) -> Vec<proto::Alert> {
        let alerts = std::mem::take(&mut self.state.outbox);
        for alert in &alerts {
            self.rec.send(Event::Alert { key: key.to_string(), alert: alert.clone() });
        }
        alerts
    }

    /// Every window's statistics, computed at most once per ticker round (DBSCAN and the
    /// zone sums are not rerun per query).
    pub(crate) fn stats(&mut self) -> Arc<BTreeMap<String, proto::Stats>> {
        match &self.stats {
            Some((round, all)) if *round == self.round => all.clone(),
            _ => {
                let all: BTreeMap<String, proto::Stats> = self
                    .state
                    .window_names()
                    .into_iter()
                    .filter_map(|w| self.state.stats(&w).map(|s| (w, s)))
                    .collect();
                let all = Arc::new(all);
                self.stats = Some((self.round, all.clone()));
                all
            }
        }
    }
}
