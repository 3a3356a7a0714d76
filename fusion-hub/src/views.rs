//! Read-only views for operators that the hub's other keys cannot give without a side
//! effect: the alerts raised and not yet cleared (alerts are only published), and the plan
//! last handed to each cleaner (asking `plan/<cleaner>` hands out a new lease).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};

use proto::{keys, Alert, AlertState, CleaningPlan, Limits};
use zenoh::key_expr::KeyExpr;

/// Active alerts by (raiser, id), and the last plan per cleaner.
#[derive(Debug, Default)]
pub struct Views {
    active: Mutex<BTreeMap<(String, u64), Alert>>,
    raised_total: Mutex<u64>,
    plans: Mutex<BTreeMap<String, CleaningPlan>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Views {
    /// Takes one alert event: `raised` adds it, `cleared` (same raiser and id) removes it.
    pub fn alert(&self, alert: &Alert) {
        let key = (alert.raised_by.clone(), alert.id);
        match alert.state {
            AlertState::Raised => {
                *lock(&self.raised_total) += 1;
                lock(&self.active).insert(key, alert.clone());
            }
            AlertState::Cleared => {
                lock(&self.active).remove(&key);
            }
        }
    }

    pub fn active(&self) -> Vec<Alert> {
        lock(&self.active).values().cloned().collect()
    }

    pub fn raised_total(&self) -> u64 {
        *lock(&self.raised_total)
    }

    /// Remembers the plan just handed to its cleaner.
    pub fn plan(&self, plan: &CleaningPlan) {
        lock(&self.plans).insert(plan.cleaner.clone(), plan.clone());
    }
}

/// Subscribes to every raiser's alerts and declares the two read-only queryables.
pub async fn serve(session: &zenoh::Session, site: &str, health: Arc<node::Health>) -> anyhow::Result<Arc<Views>> {
    let views = Arc::new(Views::default());
    let alerts = session
        .declare_subscriber(keys::alerts(site))
        .await
        .map_err(|e| anyhow::anyhow!("subscribing to alerts: {e}"))?;
    let v = views.clone();
    let h = health.clone();
    tokio::spawn(async move {
        while let Ok(s) = alerts.recv_async().await {
            match node::decode_bytes::<Alert>(s.payload(), s.encoding(), &Limits::default()) {
                Ok(a) => v.alert(&a),
                Err(error) => {
                    tracing::warn!(key = %s.key_expr(), %error, "Rejected alert");
                    h.reject(error.reason());
                }
            }
        }
    });
    let active_q = session
        .declare_queryable(keys::alerts_active(site, "**"))
        .await
        .map_err(|e| anyhow::anyhow!("declaring the active-alerts queryable: {e}"))?;
    let (v, site_a) = (views.clone(), site.to_string());
    tokio::spawn(async move {
        while let Ok(query) = active_q.recv_async().await {
            for a in v.active() {
                let key = keys::alerts_active(&site_a, &format!("{}/{}", a.raised_by, a.id));
                if KeyExpr::try_from(key.as_str()).is_ok_and(|k| query.key_expr().intersects(&k)) {
                    node::reply(&query, &key, &a).await;
                }
            }
        }
    });
    let plan_q = session
        .declare_queryable(keys::plan_current(site, "*"))
        .await
        .map_err(|e| anyhow::anyhow!("declaring the current-plan queryable: {e}"))?;
    let (v, site_p) = (views.clone(), site.to_string());
    tokio::spawn(async move {
        while let Ok(query) = plan_q.recv_async().await {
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
