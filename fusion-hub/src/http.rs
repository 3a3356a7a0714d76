//! The hub's optional HTTP side (`--http ADDR`): the live dashboard (static files from
//! `dashboard/`, embedded), its server-sent event stream, and `/metrics` in Prometheus text.
//!
//! The dashboard reads the hub the way any operator does: through the hub's own Zenoh
//! queryables and the published keys (robot poses, cleaner progress, alerts), on the
//! hub's session. So what the page shows is what the public interface answers.

use std::collections::{BTreeMap, VecDeque};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use base64::Engine;
use node::Health;
use proto::{keys, Alert, Heatmap, Limits, Progress, RobotPose, Stats, StatsHistory, Tracks, ZonesHistory};
use serde::Serialize;
use serde_json::{json, Value};
use site::Site;
use tokio::sync::watch;

use crate::views::Views;

const INDEX_HTML: &str = include_str!("../dashboard/index.html");
const APP_JS: &str = include_str!("../dashboard/app.js");
const STYLE_CSS: &str = include_str!("../dashboard/style.css");

/// How often the dashboard's view of the hub is refreshed and pushed to browsers.
const REFRESH: Duration = Duration::from_millis(500);
/// Points kept per robot or cleaner trail, and per-second samples kept for the plots.
const TRAIL_LEN: usize = 600;
const HISTORY_LEN: usize = 300;
const ALERT_LOG_LEN: usize = 20;

/// Binds `addr` and serves the dashboard and `/metrics` until the session closes, for
/// each of `sites` (the hub: its own; head office: every site it has the files of), each
/// with the alerts it follows. Returns the bound address (the port is chosen by the
/// system for port 0).
pub async fn spawn(
    addr: SocketAddr,
    session: zenoh::Session,
    sites: &[(&Site, Arc<Views>)],
    health: Arc<Health>,
) -> anyhow::Result<SocketAddr> {
    let first =
        sites.first().map(|(s, _)| s.id().to_string()).ok_or_else(|| anyhow::anyhow!("a dashboard of no site"))?;
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|e| anyhow::anyhow!("binding the dashboard's HTTP port {addr}: {e}"))?;
    let bound = listener.local_addr()?;
    let mut by_id = BTreeMap::new();
    for (site, views) in sites {
        let (tx, rx) = watch::channel(Arc::new(BTreeMap::new()));
        let app = Arc::new(SiteApp {
            board: Mutex::new(Board::default()),
            site_json: site_json(site),
            site_id: site.id().to_string(),
            windows: window_names(site),
            health: health.clone(),
            alerts: views.clone(),
            views: rx,
            session: session.clone(),
        });
        watch_published(&session, &app).await?;
        tokio::spawn(refresh_loop(session.clone(), app.clone(), tx));
        if by_id.insert(site.id().to_string(), app).is_some() {
            anyhow::bail!("site {} is named twice", site.id());
        }
    }
    let app = Arc::new(App { sites: by_id, first, health, session: session.clone() });
    let router = Router::new()
        .route("/", get(|| async { page(INDEX_HTML, "text/html; charset=utf-8") }))
        .route("/app.js", get(|| async { page(APP_JS, "text/javascript; charset=utf-8") }))
        .route("/style.css", get(|| async { page(STYLE_CSS, "text/css; charset=utf-8") }))
        .route("/api/sites", get(sites_list))
        .route("/api/site", get(site_info))
        .route("/api/overview", get(overview))
        .route("/api/view", get(view))
        .route("/api/history", get(history))
        .route("/events", get(events))
        .route("/metrics", get(metrics))
        .with_state(app);
    tokio::spawn(async move {
        let closed = async move {
            while !session.is_closed() {
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        };
        if let Err(error) = axum::serve(listener, router).with_graceful_shutdown(closed).await {
            tracing::warn!(%error, "Dashboard HTTP server stopped");
        }
    });
    tracing::info!(addr = %bound, "Dashboard on http://{bound}/");
    Ok(bound)
}

/// `fusion-hub dashboard`: the dashboard alone, for one site or several (head office,
/// with every site's files), reading each through its Zenoh keys on a session of its
/// own, until `shutdown`. What the ACL keeps on a site (tracks, poses, progress) is simply
/// not shown.
pub async fn serve_alone(
    site_dirs: &[std::path::PathBuf],
    zenoh: &node::ZenohArgs,
    addr: SocketAddr,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let sites = site_dirs.iter().map(Site::load).collect::<Result<Vec<Site>, _>>()?;
    let session = zenoh.open(node::Role::Node).await?;
    let health = Health::new("dashboard");
    let mut with_alerts = Vec::with_capacity(sites.len());
    for site in &sites {
        with_alerts.push((site, crate::views::follow(&session, site.id(), health.clone()).await?));
    }
    let bound = spawn(addr, session.clone(), &with_alerts, health).await?;
    println!("dashboard on http://{bound}/ for {}", sites.iter().map(Site::id).collect::<Vec<_>>().join(", "));
    shutdown.await;
    session.close().await.map_err(|e| anyhow::anyhow!("closing the session: {e}"))?;
    Ok(())
}

/// The dashboard's sites, and what they share.
struct App {
    sites: BTreeMap<String, Arc<SiteApp>>,
    /// The site shown when a request names none.
    first: String,
    health: Arc<Health>,
    session: zenoh::Session,
}

impl App {
    /// The site `?site=` names (the first by default), or a 404 naming the ones served.
    fn site(&self, name: Option<&str>) -> Result<&Arc<SiteApp>, Response> {
        let name = name.unwrap_or(&self.first);
        self.sites.get(name).ok_or_else(|| {
            let known: Vec<&String> = self.sites.keys().collect();
            (StatusCode::NOT_FOUND, format!("no site {name:?} here; one of {known:?}")).into_response()
        })
    }
}

struct SiteApp {
    board: Mutex<Board>,
    site_json: Value,
    site_id: String,
    windows: Vec<String>,
    health: Arc<Health>,
    /// Active alerts (and plans handed out), kept by the hub whether or not HTTP is on.
    alerts: Arc<Views>,
    /// The latest view of each window, as the JSON an event carries.
    views: watch::Receiver<Arc<BTreeMap<String, String>>>,
    /// The hub's session: history is asked of the hub's own queryables.
    session: zenoh::Session,
}

impl SiteApp {
    fn board(&self) -> MutexGuard<'_, Board> {
        node::sync::lock(&self.board)
    }
}

/// What the published keys told: robots, cleaners, alerts, and the plots' history.
#[derive(Default)]
struct Board {
    robots: BTreeMap<String, Mover>,
    cleaners: BTreeMap<String, Mover>,
    /// The latest alert events, raised or cleared.
    log: VecDeque<Alert>,
    history: VecDeque<Value>,
    last_history_sec: u64,
}

/// A robot or cleaner: where it is, where it went, and (cleaners) its plan's progress.
#[derive(Default, Serialize)]
struct Mover {
    pos_map_m: [f32; 2],
    yaw_rad: Option<f32>,
    trail: VecDeque<[f32; 2]>,
    state: Option<String>,
    plan_id: Option<u64>,
    cells_done: u32,
    cells_total: u32,
    litres_used: f32,
    stamp_ns: u64,
}

impl Mover {
    fn moved(&mut self, pos: [f32; 2], stamp_ns: u64) {
        let far = self.trail.back().is_none_or(|p| (p[0] - pos[0]).hypot(p[1] - pos[1]) >= 0.05);
        if far {
            if self.trail.len() == TRAIL_LEN {
                self.trail.pop_front();
            }
            self.trail.push_back(pos);
        }
        self.pos_map_m = pos;
        self.stamp_ns = stamp_ns;
    }
}

fn page(body: &'static str, mime: &'static str) -> Response {
    ([(header::CONTENT_TYPE, mime), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

fn json_response(body: String) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], body).into_response()
}

#[derive(serde::Deserialize)]
struct WindowParam {
    site: Option<String>,
    window: Option<String>,
}

#[derive(serde::Deserialize)]
struct SiteParam {
    site: Option<String>,
}

/// The sites this dashboard shows, the default first.
async fn sites_list(State(app): State<Arc<App>>) -> Response {
    let mut ids: Vec<&String> = vec![&app.first];
    ids.extend(app.sites.keys().filter(|k| **k != app.first));
    json_response(json!({ "sites": ids }).to_string())
}

/// What the page needs once per site: its grid, free cells, zones and windows.
async fn site_info(State(app): State<Arc<App>>, Query(p): Query<SiteParam>) -> Response {
    match app.site(p.site.as_deref()) {
        Ok(site) => json_response(site.site_json.to_string()),
        Err(r) => r,
    }
}

/// Every site's present statistics side by side: each site's `stats/10s`, all asked at
/// once. One query per site, not one over `proxemap/*/...`: a router's ACL lets a query
/// through only where one rule includes all of it, and a site router's rules name their
/// own site.
async fn overview(State(app): State<Arc<App>>) -> Response {
    let t0 = std::time::Instant::now();
    let session = &app.session;
    let asks = app.sites.values().map(|site| async move {
        let stats: Option<Stats> = get_all(session, &keys::stats(&site.site_id, "10s")).await.into_values().next();
        (site, stats)
    });
    let answers = futures_util::future::join_all(asks).await;
    let sites: Vec<Value> = answers
        .into_iter()
        .map(|(site, stats)| {
            let mut v = json!({"site": site.site_id, "answered": stats.is_some(),
                               "alerts_active": site.alerts.active().len()});
            if let Some(s) = stats {
                v["stamp_ns"] = json!(s.stamp_ns);
                v["people_now"] = json!(s.people_now);
                v["people_mean"] = json!(s.people_mean);
                v["people_peak"] = json!(s.people_peak);
                v["violators_now"] = json!(s.violators_now);
                v["groups_now"] = json!(s.groups_now.len());
                v["sources"] = json!(s.sources);
            }
            v
        })
        .collect();
    json_response(json!({ "window": "10s", "asked_ms": t0.elapsed().as_secs_f64() * 1e3, "sites": sites }).to_string())
}

impl SiteApp {
    fn window(&self, p: &WindowParam) -> Result<String, Response> {
        let w = p.window.clone().unwrap_or_else(|| "all".to_string());
        if self.windows.contains(&w) {
            Ok(w)
        } else {
            Err((StatusCode::BAD_REQUEST, format!("unknown window {w:?}; one of {:?}", self.windows)).into_response())
        }
    }
}

/// The latest view of one window as JSON (what each event carries).
async fn view(State(app): State<Arc<App>>, Query(p): Query<WindowParam>) -> Response {
    let app = match app.site(p.site.as_deref()) {
        Ok(a) => a,
        Err(r) => return r,
    };
    let w = match app.window(&p) {
        Ok(w) => w,
        Err(r) => return r,
    };
    let body = app.views.borrow().get(&w).cloned();
    match body {
        Some(b) => json_response(b),
        None => (StatusCode::SERVICE_UNAVAILABLE, "no view yet").into_response(),
    }
}

#[derive(serde::Deserialize)]
struct HistoryParam {
    site: Option<String>,
    /// Zenoh's `_time` range, as the history keys take it.
    time: Option<String>,
}

/// A past range for the page's history view, asked of the hub's `history/*` queryables
/// with Zenoh's `_time` selector: the heat and risk over the range (as the live maps are
/// sent), every zone's occupancy per minute and dwell, and the site's people per minute.
async fn history(State(app): State<Arc<App>>, Query(p): Query<HistoryParam>) -> Response {
    let app = match app.site(p.site.as_deref()) {
        Ok(a) => a.clone(),
        Err(r) => return r,
    };
    let Some(time) = p.time.filter(|t| !t.is_empty()) else {
        return (StatusCode::BAD_REQUEST, "want ?time=[FROM..TO] (Zenoh's _time range)").into_response();
    };
    // Parsed here so a malformed range is a clear 400, and nothing but a range (no `;`
    // starting another parameter) reaches the selector.
    if time.contains([';', '&']) || time.parse::<zenoh::query::TimeRange>().is_err() {
        return (
            StatusCode::BAD_REQUEST,
            format!("time={time:?} is not a Zenoh _time range (e.g. [2026-12-15T12:00:00Z..2026-12-15T13:00:00Z])"),
        )
            .into_response();
    }
    let site = &app.site_id;
    let sel = |what: &str| format!("{}?_time={time}", keys::history(site, what));
    let [heat_sel, risk_sel, zones_sel, stats_sel] = ["heatmap", "risk", "zones", "stats"].map(sel);
    // The site's hub and head office's storage may both answer: the fullest answer wins.
    use crate::history::ask::most_held;
    let t = Duration::from_secs(5);
    let (heat, risk, zones, stats) = tokio::join!(
        most_held::<Heatmap>(&app.session, &heat_sel, t),
        most_held::<Heatmap>(&app.session, &risk_sel, t),
        most_held::<ZonesHistory>(&app.session, &zones_sel, t),
        most_held::<StatsHistory>(&app.session, &stats_sel, t),
    );
    let (heat, risk, zones, stats) = match (heat, risk, zones, stats) {
        (Ok(h), Ok(r), Ok(z), Ok(s)) => (h, r, z, s),
        (Err(e), ..) | (_, Err(e), ..) | (_, _, Err(e), _) | (.., Err(e)) => {
            return (StatusCode::BAD_GATEWAY, e).into_response();
        }
    };
    let people: Vec<Value> = stats
        .iter()
        .flat_map(|s| &s.minutes)
        .map(|m| {
            json!({"start_ns": m.start_ns, "people_mean": m.people_mean, "people_peak": m.people_peak,
                   "violations_mean": m.violations_mean, "groups_mean": m.groups_mean})
        })
        .collect();
    let body = json!({
        "time": time,
        "heat": heat.as_ref().map(grid_json),
        "risk": risk.as_ref().map(grid_json),
        "zones": zones.as_ref().map(|z| json!(z.zones)),
        "lines": zones.as_ref().map(|z| json!(z.lines)),
        "seconds": zones.as_ref().map(|z| z.seconds),
        "dwell_bins_s": proto::DWELL_BINS_S,
        "minutes": people,
    });
    json_response(body.to_string())
}

/// Server-sent events: one `view` event per refresh for the chosen window.
async fn events(State(app): State<Arc<App>>, Query(p): Query<WindowParam>) -> Response {
    let app = match app.site(p.site.as_deref()) {
        Ok(a) => a,
        Err(r) => return r,
    };
    let w = match app.window(&p) {
        Ok(w) => w,
        Err(r) => return r,
    };
    let mut rx = app.views.clone();
    rx.mark_changed();
    let stream = futures_util::stream::unfold((rx, w), |(mut rx, w)| async move {
        loop {
            rx.changed().await.ok()?;
            let body = rx.borrow_and_update().get(&w).cloned();
            if let Some(body) = body {
                let event = Event::default().event("view").data(body);
                return Some((Ok::<_, std::convert::Infallible>(event), (rx, w)));
            }
        }
    });
    Sse::new(stream).keep_alive(KeepAlive::default()).into_response()
}

/// The hub's health counters in Prometheus text, plus what the dashboard sees published:
/// active and raised alerts, and each cleaner's plan progress.
/// A metric the dashboard adds: name, help, type, and its value from one `T`.
type Series<T, V> = (&'static str, &'static str, &'static str, fn(&T) -> V);

async fn metrics(State(app): State<Arc<App>>) -> Response {
    let mut text = node::prometheus_text(&app.health.snapshot());
    // One site: the labels as they always were; several: each series names its site too.
    let several = app.sites.len() > 1;
    let labels = |site: &str, cleaner: Option<&str>| -> String {
        let mut pairs = Vec::new();
        if several {
            pairs.push(format!("site=\"{}\"", label(site)));
        }
        if let Some(c) = cleaner {
            pairs.push(format!("cleaner=\"{}\"", label(c)));
        }
        if pairs.is_empty() {
            String::new()
        } else {
            format!("{{{}}}", pairs.join(","))
        }
    };
    let alerts: [Series<Views, u64>; 2] = [
        ("proxemap_alerts_active", "Alerts raised and not yet cleared.", "gauge", |v| v.active().len() as u64),
        ("proxemap_alerts_raised_total", "Alerts raised, seen on the alerts key.", "counter", Views::raised_total),
    ];
    for (name, help, kind, value) in alerts {
        text.push_str(&format!("# HELP {name} {help}\n# TYPE {name} {kind}\n"));
        for (id, a) in &app.sites {
            text.push_str(&format!("{name}{} {}\n", labels(id, None), value(&a.alerts)));
        }
    }
    let cleaners: [Series<Mover, u32>; 2] = [
        ("proxemap_cleaner_cells_done", "Cells done of the cleaner's current plan.", "gauge", |c| c.cells_done),
        ("proxemap_cleaner_cells_total", "Cells of the cleaner's current plan.", "gauge", |c| c.cells_total),
    ];
    for (name, help, kind, value) in cleaners {
        text.push_str(&format!("# HELP {name} {help}\n# TYPE {name} {kind}\n"));
        for (id, a) in &app.sites {
            for (cleaner, c) in &a.board().cleaners {
                text.push_str(&format!("{name}{} {}\n", labels(id, Some(cleaner)), value(c)));
            }
        }
    }
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], text).into_response()
}

fn label(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

/// Robots and cleaners the dashboard shows at most (each of its own key): ids past these
/// are not kept, so made-up ids cannot grow it without end.
const MAX_SHOWN: usize = 256;

/// Subscribes to robot poses, cleaner progress and alerts; each updates the board.
async fn watch_published(session: &zenoh::Session, app: &Arc<SiteApp>) -> anyhow::Result<()> {
    let limits = Limits::default();
    // Shedding (counted as `dashboard_shed`), never holding up Zenoh's reading of the
    // link: the board shows the newest of each anyway.
    let sub = |key: String| {
        let (session, health) = (session.clone(), app.health.clone());
        async move { node::subscriber(&session, &key, 1024, health, "dashboard_shed").await }
    };
    let (poses_sub, mut poses) = sub(keys::robot_pose_any(&app.site_id)).await?;
    let a = app.clone();
    tokio::spawn(async move {
        let _sub = poses_sub;
        while let Some(s) = poses.recv().await {
            match node::decode_bytes::<RobotPose>(s.payload(), s.encoding(), &limits) {
                Ok(p) if s.key_expr().as_str() == keys::robot_pose(&a.site_id, &p.robot) => {
                    let mut b = a.board();
                    if b.robots.len() >= MAX_SHOWN && !b.robots.contains_key(&p.robot) {
                        continue;
                    }
                    let r = b.robots.entry(p.robot.clone()).or_default();
                    r.yaw_rad = Some(p.pose.yaw_rad);
                    r.moved(p.pose.pos_map_m, p.stamp_ns);
                }
                Ok(p) => {
                    tracing::debug!(key = %s.key_expr(), robot = %p.robot, "Dashboard skipped a pose on another robot's key")
                }
                Err(error) => tracing::debug!(key = %s.key_expr(), %error, "Dashboard skipped a robot pose"),
            }
        }
    });
    let (progress_sub, mut progress) = sub(keys::progress_any(&app.site_id)).await?;
    let a = app.clone();
    tokio::spawn(async move {
        let _sub = progress_sub;
        while let Some(s) = progress.recv().await {
            match node::decode_bytes::<Progress>(s.payload(), s.encoding(), &limits) {
                Ok(p) if s.key_expr().as_str() == keys::progress(&a.site_id, &p.cleaner) => {
                    let mut b = a.board();
                    if b.cleaners.len() >= MAX_SHOWN && !b.cleaners.contains_key(&p.cleaner) {
                        continue;
                    }
                    let c = b.cleaners.entry(p.cleaner.clone()).or_default();
                    c.state = serde_json::to_value(p.state).ok().and_then(|v| v.as_str().map(str::to_string));
                    c.plan_id = Some(p.plan_id);
                    c.cells_done = p.cells_done;
                    c.cells_total = p.cells_total;
                    c.litres_used = p.litres_used;
                    c.moved(p.pos_map_m, p.stamp_ns);
                }
                Ok(p) => {
                    tracing::debug!(key = %s.key_expr(), cleaner = %p.cleaner, "Dashboard skipped progress on another cleaner's key")
                }
                Err(error) => tracing::debug!(key = %s.key_expr(), %error, "Dashboard skipped a progress message"),
            }
        }
    });
    let (alerts_sub, mut alerts) = sub(keys::alerts(&app.site_id)).await?;
    let a = app.clone();
    tokio::spawn(async move {
        let _sub = alerts_sub;
        while let Some(s) = alerts.recv().await {
            match node::decode_bytes::<Alert>(s.payload(), s.encoding(), &limits) {
                Ok(alert) => {
                    let mut b = a.board();
                    if b.log.len() == ALERT_LOG_LEN {
                        b.log.pop_front();
                    }
                    b.log.push_back(alert);
                }
                Err(error) => tracing::debug!(key = %s.key_expr(), %error, "Dashboard skipped an alert"),
            }
        }
    });
    Ok(())
}

/// Every `REFRESH`, asks the hub's queryables for every window's maps and statistics and
/// the tracks, and publishes one view per window to the browsers.
async fn refresh_loop(session: zenoh::Session, app: Arc<SiteApp>, tx: watch::Sender<Arc<BTreeMap<String, String>>>) {
    let site = app.site_id.clone();
    while !session.is_closed() {
        let heat: BTreeMap<String, Heatmap> = get_all(&session, &keys::heatmap(&site, "*")).await;
        let risk: BTreeMap<String, Heatmap> = get_all(&session, &keys::risk(&site, "*")).await;
        let stats: BTreeMap<String, Stats> = get_all(&session, &keys::stats(&site, "*")).await;
        let tracks: Option<Tracks> = get_all(&session, &keys::tracks(&site)).await.into_values().next();
        let health = app.health.snapshot();
        let mut views = BTreeMap::new();
        {
            let mut b = app.board();
            if let Some(s) = stats.get(app.windows.first().map(String::as_str).unwrap_or("1s")) {
                b.sample(s);
            }
            let shared = json!({
                "tracks": tracks.as_ref().map(|t| &t.tracks),
                "robots": &b.robots,
                "cleaners": &b.cleaners,
                "alerts_active": app.alerts.active(),
                "alerts_log": &b.log,
                "history": &b.history,
                "health": {"frames_in": health.frames_in, "rejected": health.rejected, "drops": health.drops,
                           "uptime_s": health.uptime_s},
            });
            for w in &app.windows {
                let mut v = shared.clone();
                v["window"] = json!(w);
                v["stamp_ns"] = json!(stats.get(w).map(|s| s.stamp_ns));
                v["heat"] = heat.get(w).map(grid_json).unwrap_or(Value::Null);
                v["risk"] = risk.get(w).map(grid_json).unwrap_or(Value::Null);
                v["stats"] = stats.get(w).map(|s| json!(s)).unwrap_or(Value::Null);
                views.insert(w.clone(), v.to_string());
            }
        }
        if !views.is_empty() {
            tx.send_replace(Arc::new(views));
        }
        tokio::time::sleep(REFRESH).await;
    }
}

impl Board {
    /// One point of the plots per second of hub time.
    fn sample(&mut self, s: &Stats) {
        let sec = s.stamp_ns / 1_000_000_000;
        if sec == self.last_history_sec {
            return;
        }
        self.last_history_sec = sec;
        if self.history.len() == HISTORY_LEN {
            self.history.pop_front();
        }
        self.history.push_back(json!({
            "t_s": sec,
            "people": s.people_now,
            "violators": s.violators_now,
            "groups": s.groups_now.len(),
            "masked_share": s.mask_share.masked,
        }));
    }
}

/// Every good reply to `selector`, by the last chunk of its key (the window).
async fn get_all<T: serde::de::DeserializeOwned + proto::Validate>(
    session: &zenoh::Session,
    selector: &str,
) -> BTreeMap<String, T> {
    let mut out = BTreeMap::new();
    let Ok(replies) = session.get(selector).timeout(Duration::from_secs(2)).await else { return out };
    while let Ok(reply) = replies.recv_async().await {
        let Ok(sample) = reply.result() else { continue };
        match node::decode_bytes::<T>(sample.payload(), sample.encoding(), &Limits::default()) {
            Ok(v) => {
                out.insert(keys::last_chunk(sample.key_expr().as_str()).to_string(), v);
            }
            Err(error) => tracing::warn!(key = %sample.key_expr(), %error, "Dashboard got a bad reply"),
        }
    }
    out
}

/// A map for the browser: cells scaled to 0..=255 of the map's maximum (any positive
/// cell at least 1, so faint heat still shows), base64.
fn grid_json(m: &Heatmap) -> Value {
    let max = m.cells.iter().copied().fold(0.0f32, f32::max);
    let bytes: Vec<u8> = m
        .cells
        .iter()
        .map(|&c| if max > 0.0 && c > 0.0 { ((c / max) * 255.0).round().clamp(1.0, 255.0) as u8 } else { 0 })
        .collect();
    json!({
        "window": m.window, "max": max, "width": m.width, "height": m.height,
        "cells_b64": base64::engine::general_purpose::STANDARD.encode(bytes),
    })
}

/// The window names the hub serves: `<n>s` for each configured window, then `all`.
fn window_names(site: &Site) -> Vec<String> {
    let mut v: Vec<String> = site.config.hub.windows_s.iter().map(|s| format!("{s}s")).collect();
    v.push("all".to_string());
    v
}

/// What the page needs once: the grid over the map, free cells, zones, sources.
fn site_json(site: &Site) -> Value {
    let g = site.grid;
    let free: Vec<u8> = g.free_cells(&site.map).iter().map(|&f| u8::from(f)).collect();
    json!({
        "site": site.id(),
        "origin_m": g.origin_m, "resolution_m": g.resolution_m, "width": g.width, "height": g.height,
        "free_b64": base64::engine::general_purpose::STANDARD.encode(free),
        "zones": site.config.zones.iter().map(|z| json!({"id": z.id, "polygon": z.polygon})).collect::<Vec<_>>(),
        "windows": window_names(site),
    })
}
