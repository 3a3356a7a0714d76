//! Read-only views for operators that the hub's other keys cannot give without a side
//! effect: the alerts raised and not yet cleared (alerts are only published), and the plan
//! last handed to each cleaner (asking `plan/<cleaner>` hands out a new lease).
//!
//! Active alerts are bounded whatever raisers a peer invents: an alert goes when it is
//! cleared, when its raiser's liveliness token (`health/<raiser>`) goes, or `ALERT_TTL`
//! after it was last raised by a raiser other than the hub (the hub clears its own); at
//! most `MAX_ACTIVE` are kept, a raise past that is refused and counted (`alerts_capped`).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use proto::{keys, Alert, AlertState, CleaningPlan, Limits};
use zenoh::key_expr::KeyExpr;
use zenoh::sample::SampleKind;

/// Alerts kept raised at most.
pub const MAX_ACTIVE: usize = 1024;
/// How long another raiser's alert stays active without being raised again.
pub const ALERT_TTL: Duration = Duration::from_secs(600);
/// Plans kept for `plan/<cleaner>/current` at most (one per cleaner).
pub const MAX_PLANS: usize = 256;

/// Active alerts by (raiser, id), and the last plan per cleaner.
#[derive(Debug)]
pub struct Views {
    active: Mutex<BTreeMap<(String, u64), (Alert, Instant)>>,
    raised_total: Mutex<u64>,
    plans: Mutex<BTreeMap<String, CleaningPlan>>,
    health: Arc<node::Health>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    node::sync::lock(m)
}

impl Views {
    pub fn new(health: Arc<node::Health>) -> Views {
        Views {
            active: Mutex::new(BTreeMap::new()),
            raised_total: Mutex::new(0),
            plans: Mutex::new(BTreeMap::new()),
            health,
        }
    }

    /// Takes one alert event at `now`: `raised` adds it, `cleared` (same raiser and id)
    /// removes it.
    pub fn alert(&self, alert: &Alert, now: Instant) {
        let key = (alert.raised_by.clone(), alert.id);
        match alert.state {
            AlertState::Raised => {
                let mut active = lock(&self.active);
                expire(&mut active, now);
                if active.len() >= MAX_ACTIVE && !active.contains_key(&key) {
                    self.health.add("alerts_capped", 1);
                    return;
                }
                *lock(&self.raised_total) += 1;
                active.insert(key, (alert.clone(), now));
            }
            AlertState::Cleared => {
                lock(&self.active).remove(&key);
            }
        }
    }

    /// A raiser's liveliness token went: its alerts are no longer raised by anyone.
    pub fn raiser_gone(&self, raiser: &str) {
        let mut active = lock(&self.active);
        let before = active.len();
        active.retain(|(r, _), _| r != raiser);
        self.health.add("alerts_expired", (before - active.len()) as u64);
    }

    /// The alerts still raised at `now`.
    pub fn active_at(&self, now: Instant) -> Vec<Alert> {
        let mut active = lock(&self.active);
        let before = active.len();
        expire(&mut active, now);
        self.health.add("alerts_expired", (before - active.len()) as u64);
        active.values().map(|(a, _)| a.clone()).collect()
    }

    pub fn active(&self) -> Vec<Alert> {
        self.active_at(Instant::now())
    }

    pub fn raised_total(&self) -> u64 {
        *lock(&self.raised_total)
    }

    /// Remembers the plan just handed to its cleaner.
    pub fn plan(&self, plan: &CleaningPlan) {
        let mut plans = lock(&self.plans);
        if plans.len() >= MAX_PLANS && !plans.contains_key(&plan.cleaner) {
            self.health.add("plan_views_capped", 1);
            return;
        }
        plans.insert(plan.cleaner.clone(), plan.clone());
    }
}

/// Drops other raisers' alerts not raised again within `ALERT_TTL`.
fn expire(active: &mut BTreeMap<(String, u64), (Alert, Instant)>, now: Instant) {
    active.retain(|(raiser, _), (_, at)| raiser == keys::HUB_PROCESS || now.saturating_duration_since(*at) < ALERT_TTL);
}

/// Follows `site`'s alerts (every raiser's, on `keys::alerts`) and its raisers'
/// liveliness: the active alerts as the hub keeps them, for the hub itself and for a
/// dashboard elsewhere (head office), where only the alerts cross.
pub async fn follow(session: &zenoh::Session, site: &str, health: Arc<node::Health>) -> anyhow::Result<Arc<Views>> {
    let views = Arc::new(Views::new(health.clone()));
    let (sub, mut alerts) = node::subscriber(session, &keys::alerts(site), 1024, health.clone(), "alerts_shed").await?;
    let v = views.clone();
    let h = health.clone();
    tokio::spawn(async move {
        let _sub = sub;
        while let Some(s) = alerts.recv().await {
            match node::decode_bytes::<Alert>(s.payload(), s.encoding(), &Limits::default()) {
                Ok(a) => v.alert(&a, Instant::now()),
                Err(error) => {
                    static THROTTLE: node::Throttle = node::Throttle::new();
                    if let Some(held_back) = THROTTLE.allow() {
                        tracing::warn!(key = %s.key_expr(), %error, held_back, "Rejected alert");
                    }
                    h.reject(error.reason());
                }
            }
        }
    });
    // Liveliness changes queue deep: a raiser going away must not be lost to a flood.
    let (on_token, mut tokens) = node::shedding(8192, health.clone(), "liveliness_shed");
    let sub = session
        .liveliness()
        .declare_subscriber(keys::health(site, "*"))
        .callback(on_token)
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to liveliness: {e}"))?;
    let v = views.clone();
    tokio::spawn(async move {
        let _sub = sub;
        while let Some(s) = tokens.recv().await {
            if s.kind() == SampleKind::Delete {
                v.raiser_gone(keys::last_chunk(s.key_expr().as_str()));
            }
        }
    });
    Ok(views)
}

/// Subscribes to every raiser's alerts and declares the two read-only queryables.
pub async fn serve(session: &zenoh::Session, site: &str, health: Arc<node::Health>) -> anyhow::Result<Arc<Views>> {
    let views = follow(session, site, health.clone()).await?;
    let (active_q, mut queries) =
        node::queryable(session, &keys::alerts_active(site, "**"), health.clone(), "queries_shed.alerts").await?;
    let (v, site_a) = (views.clone(), site.to_string());
    tokio::spawn(async move {
        let _queryable = active_q;
        while let Some(query) = queries.recv().await {
            for a in v.active() {
                let key = keys::alerts_active(&site_a, &format!("{}/{}", a.raised_by, a.id));
                if KeyExpr::try_from(key.as_str()).is_ok_and(|k| query.key_expr().intersects(&k)) {
                    node::reply(&query, &key, &a).await;
                }
            }
        }
    });
    let (plan_q, mut queries) =
        node::queryable(session, &keys::plan_current(site, "*"), health.clone(), "queries_shed.plan_current").await?;
    let (v, site_p) = (views.clone(), site.to_string());
    tokio::spawn(async move {
        let _queryable = plan_q;
        while let Some(query) = queries.recv().await {
            let plans: Vec<CleaningPlan> = lock(&v.plans).values().cloned().collect();
            for p in plans {
                let key = keys::plan_current(&site_p, &p.cleaner);
                if KeyExpr::try_from(key.as_str()).is_ok_and(|k| query.key_expr().intersects(&k)) {
                    node::reply(&query, &key, &p).await;
                }
            }
        }
    });
    Ok(views)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::AlertState;

    fn alert(raiser: &str, id: u64, state: AlertState) -> Alert {
        Alert {
            version: proto::VERSION,
            id,
            stamp_ns: 1,
            raised_by: raiser.into(),
            state,
            zone: None,
            pos_map_m: [1.0, 1.0],
            level: 2.0,
            threshold: 1.0,
            window: "10s".into(),
            message: "m".into(),
            family: "risk".into(),
            people: vec![],
        }
    }

    #[test]
    fn active_alerts_expire_with_their_raiser_or_ttl_and_are_capped() {
        let v = Views::new(node::Health::new("test"));
        let t0 = Instant::now();
        v.alert(&alert(keys::HUB_PROCESS, 1, AlertState::Raised), t0);
        v.alert(&alert("robot-agent-hsr-1", 2, AlertState::Raised), t0);
        v.alert(&alert("robot-agent-hsr-2", 3, AlertState::Raised), t0);
        assert_eq!(v.active_at(t0).len(), 3);
        // hsr-1's token goes: its alert with it.
        v.raiser_gone("robot-agent-hsr-1");
        assert_eq!(v.active_at(t0).iter().map(|a| a.id).collect::<Vec<_>>(), [1, 3]);
        // Past the TTL another raiser's alert goes; the hub's stays until it clears it.
        let later = t0 + ALERT_TTL + Duration::from_secs(1);
        assert_eq!(v.active_at(later).iter().map(|a| a.id).collect::<Vec<_>>(), [1]);
        // Ten thousand invented raisers: at most MAX_ACTIVE kept, the rest counted.
        for k in 0..10_000u64 {
            v.alert(&alert(&format!("x{k}"), k, AlertState::Raised), later);
        }
        assert_eq!(v.active_at(later).len(), MAX_ACTIVE);
        let h = v.health.snapshot();
        assert_eq!(h.counters.get("alerts_capped").copied(), Some(10_000 - MAX_ACTIVE as u64 + 1));
    }
}
