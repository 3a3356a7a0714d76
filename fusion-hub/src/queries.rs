//! The hub's queryables: the maps, statistics, tracks and plans, each family shed past its
//! queue (`node::queryable`) and answered at most `QUERIES_IN_FLIGHT` at a time.

use std::future::Future;
use std::sync::Arc;

use node::Health;
use proto::keys;
use site::Site;
use zenoh::bytes::Encoding;
use zenoh::key_expr::KeyExpr;
use zenoh::query::Query;

use crate::hub::{lock, Shared};
use crate::state::Family;

/// What the queryables answer from.
pub(crate) struct Queries {
    pub(crate) session: zenoh::Session,
    pub(crate) hub: Shared,
    pub(crate) site: Site,
    pub(crate) health: Arc<Health>,
    /// The operators' views, told of every plan handed out.
    pub(crate) views: Arc<crate::views::Views>,
    /// What the history queryables read.
    pub(crate) history: Arc<crate::history::store::Store>,
}

impl Queries {
    /// Declares every family's queryable and starts answering.
    pub(crate) async fn serve(self) -> anyhow::Result<()> {
        let site_id = self.site.id().to_string();
        for family in [Family::Heat, Family::Risk] {
            let (every, shed) = match family {
                Family::Heat => (keys::heatmap(&site_id, "*"), "queries_shed.heatmap"),
                Family::Risk => (keys::risk(&site_id, "*"), "queries_shed.risk"),
            };
            let (hub, site) = (self.hub.clone(), self.site.clone());
            self.spawn(&every, shed, move |query: Query| {
                let (hub, site) = (hub.clone(), site.clone());
                async move { answer_map(&query, &hub, &site, family).await }
            })
            .await?;
        }
        let (hub, id) = (self.hub.clone(), site_id.clone());
        self.spawn(&keys::stats(&site_id, "*"), "queries_shed.stats", move |query: Query| {
            let (hub, id) = (hub.clone(), id.clone());
            async move {
                let all = lock(&hub).stats();
                for (name, stats) in all.iter() {
                    let key = keys::stats(&id, name);
                    if intersects(&query, &key) {
                        node::reply(&query, &key, stats).await;
                    }
                }
            }
        })
        .await?;
        for what in keys::HISTORY {
            let key = keys::history(&site_id, what);
            let (hub, site, store, health, k) =
                (self.hub.clone(), self.site.clone(), self.history.clone(), self.health.clone(), key.clone());
            self.spawn(&key, "queries_shed.history", move |query: Query| {
                let (hub, site, store, health, k) =
                    (hub.clone(), site.clone(), store.clone(), health.clone(), k.clone());
                async move { crate::history::task::answer(&query, &k, what, &hub, &site, store, &health).await }
            })
            .await?;
        }
        let (hub, id) = (self.hub.clone(), site_id.clone());
        self.spawn(&keys::tracks(&site_id), "queries_shed.tracks", move |query: Query| {
            let (hub, id) = (hub.clone(), id.clone());
            async move {
                let tracks = lock(&hub).state.tracks();
                node::reply(&query, &keys::tracks(&id), &tracks).await;
            }
        })
        .await?;
        let (hub, site, health, session, views) =
            (self.hub.clone(), self.site.clone(), self.health.clone(), self.session.clone(), self.views.clone());
        self.spawn(&keys::plan(&site_id, "*"), "queries_shed.plan", move |query: Query| {
            let (hub, site, health, session, views) =
                (hub.clone(), site.clone(), health.clone(), session.clone(), views.clone());
            async move {
                let limits = proto::Limits::default();
                if let Some(plan) = crate::cleaning::answer_plan(&query, &hub, &site, &health, &session, &limits).await
                {
                    views.plan(&plan);
                }
            }
        })
        .await
    }

    /// Serves each query on `key` with `f`, at most `QUERIES_IN_FLIGHT` at a time; past
    /// the queryable's queue they are shed, counted as `shed`.
    async fn spawn<F, Fut>(&self, key: &str, shed: &'static str, f: F) -> anyhow::Result<()>
    where
        F: Fn(Query) -> Fut + Send + 'static,
        Fut: Future<Output = ()> + Send + 'static,
    {
        let (queryable, mut queries) = node::queryable(&self.session, key, self.health.clone(), shed).await?;
        let permits = Arc::new(tokio::sync::Semaphore::new(QUERIES_IN_FLIGHT));
        tokio::spawn(async move {
            let _queryable = queryable;
            while let Some(query) = queries.recv().await {
                let Ok(permit) = permits.clone().acquire_owned().await else { return };
                let work = f(query);
                tokio::spawn(async move {
                    work.await;
                    drop(permit);
                });
            }
        });
        Ok(())
    }
}

/// Queries of one key family answered at once; the rest wait in the queryable's queue,
/// so a flood of queries costs a bounded amount of work and memory.
const QUERIES_IN_FLIGHT: usize = 4;

fn intersects(query: &Query, key: &str) -> bool {
    KeyExpr::try_from(key).map(|k| query.key_expr().intersects(&k)).unwrap_or(false)
}

/// Answers a map family's query: every window whose key the selector matches, as the
/// wire format asked for, or as a PNG for `format=png` (scale `min`/`max` parameters
/// fix the colour scale; the default is the map's own min-to-max).
async fn answer_map(query: &Query, hub: &Shared, site: &Site, family: Family) {
    let names = lock(hub).state.window_names();
    for name in names {
        let key = match family {
            Family::Heat => keys::heatmap(site.id(), &name),
            Family::Risk => keys::risk(site.id(), &name),
        };
        if !intersects(query, &key) {
            continue;
        }
        let Some(map) = lock(hub).state.map(family, &name) else { continue };
        reply_map(query, &key, site, &map).await;
    }
}

/// Replies `map` on `key` in the wire format asked for, or as a PNG over the site's map
/// for `format=png` (`min`/`max` parameters fix the colour scale; the default is the
/// map's own min to max).
pub(crate) async fn reply_map(query: &Query, key: &str, site: &Site, map: &proto::Heatmap) {
    if query.parameters().get("format") == Some("png") {
        let num = |k: &str| query.parameters().get(k).and_then(|v| v.parse::<f32>().ok()).filter(|v| v.is_finite());
        let scale = crate::render::Scale { min: num("min"), max: num("max") };
        let png = crate::render::render_png(&site.map, &site.grid, &map.cells, scale);
        if let Err(error) = query.reply(key, png).encoding(Encoding::IMAGE_PNG).await {
            tracing::debug!(%key, %error, "Reply not sent");
        }
    } else {
        node::reply(query, key, map).await;
    }
}
