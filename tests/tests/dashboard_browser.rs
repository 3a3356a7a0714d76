//! The live dashboard in a real headless Chromium (Debian's `chromium`, installed by
//! `deploy/setup-chromium`), driven over the DevTools protocol: a real hub with `--http`,
//! a scene injected over Zenoh; the page loads, the heatmap canvas shows heat where the
//! group sits and none far from it, switching the window to 1 s changes that, the risk
//! alert appears in the page, the cleaner's progress is listed, the history view shows
//! the hour's heat and zones from the hub's history keys, and `/metrics` counts the
//! frames. The screenshots it takes are the README's (`docs/img/dashboard.png`,
//! `docs/img/dashboard-history.png`).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use base64::Engine;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tests::scene::{self, GROUP_AT};
use tests::{client, free_port, http_get_raw, root, Proc};
use tokio_tungstenite::tungstenite::Message;

/// A DevTools connection to one page.
struct Page {
    ws: tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    next_id: u64,
}

impl Page {
    /// Sends one command and waits for its answer (events in between are skipped).
    async fn call(&mut self, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let msg = json!({"id": id, "method": method, "params": params}).to_string();
        self.ws.send(Message::Text(msg)).await.expect("CDP send");
        let until = Instant::now() + Duration::from_secs(30);
        loop {
            let left = until.saturating_duration_since(Instant::now());
            let m = tokio::time::timeout(left, self.ws.next()).await.expect("CDP answer in time");
            let m = m.expect("CDP socket open").expect("CDP message");
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).expect("CDP JSON");
                if v["id"] == id {
                    assert!(v.get("error").is_none(), "{method} failed: {v}");
                    return v["result"].clone();
                }
            }
        }
    }

    /// Evaluates `expr` in the page and returns its value.
    async fn eval(&mut self, expr: &str) -> Value {
        let r = self.call("Runtime.evaluate", json!({"expression": expr, "returnByValue": true})).await;
        assert!(r.get("exceptionDetails").is_none(), "{expr} threw: {r}");
        r["result"]["value"].clone()
    }

    /// Evaluates `expr` until it is true, or fails after `deadline` naming `what`.
    async fn wait_for(&mut self, expr: &str, deadline: Duration, what: &str) {
        let until = Instant::now() + deadline;
        while self.eval(expr).await != json!(true) {
            assert!(Instant::now() < until, "{what}: not seen within {deadline:?}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// Waits until the heat canvas shows heat at `p` (`want`) or none, or fails after
    /// `deadline` naming `what` and the colour last seen.
    async fn wait_heat(&mut self, p: [f32; 2], want: bool, deadline: Duration, what: &str) {
        let until = Instant::now() + deadline;
        loop {
            let c = self.heat_rgb(p).await;
            if is_heat(c) == want {
                return;
            }
            assert!(Instant::now() < until, "{what}: {c:?} at {p:?} after {deadline:?}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// Takes a screenshot of the page into `path` (a PNG).
    async fn screenshot(&mut self, path: &std::path::Path) {
        let shot = self.call("Page.captureScreenshot", json!({"format": "png"})).await;
        let png =
            base64::engine::general_purpose::STANDARD.decode(shot["data"].as_str().expect("data")).expect("base64");
        assert!(png.starts_with(b"\x89PNG"), "screenshot is not a PNG");
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).expect("screenshot directory");
        }
        std::fs::write(path, &png).expect("screenshot written");
    }

    /// The heat canvas's colour where map point `p` is drawn.
    async fn heat_rgb(&mut self, p: [f32; 2]) -> [i64; 3] {
        let v = self
            .eval(&format!(
                "(() => {{ const [x, y] = dashboard.toPixel({}, {}); \
                 const d = document.getElementById('heat').getContext('2d')\
                 .getImageData(Math.floor(x), Math.floor(y), 1, 1).data; return [d[0], d[1], d[2]]; }})()",
                p[0], p[1]
            ))
            .await;
        let c: Vec<i64> = v.as_array().expect("rgb").iter().map(|x| x.as_i64().expect("byte")).collect();
        [c[0], c[1], c[2]]
    }
}

/// Floor is drawn grey (r = g = b); heat in the saturated colours of the ramp.
fn is_heat(c: [i64; 3]) -> bool {
    c.iter().max().unwrap_or(&0) - c.iter().min().unwrap_or(&0) > 60
}

/// A GET that must answer 200; the body.
async fn http_get(port: u16, path: &str) -> String {
    let (status, body) = http_get_raw(port, path).await.unwrap_or_else(|| panic!("GET {path}: no answer"));
    assert!(status.contains(" 200"), "GET {path}: {status}\n{body}");
    body
}

/// Launches headless Chromium on `url` and connects to its page over DevTools.
async fn open_browser(url: &str) -> (Proc, Page) {
    let cdp_port = free_port();
    let profile = std::env::temp_dir().join(format!("proxemap-chromium-{}-{cdp_port}", std::process::id()));
    let chromium = Proc::start_external(
        "chromium",
        &[
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--hide-scrollbars",
            "--remote-allow-origins=*",
            "--window-size=1680,1060",
            &format!("--remote-debugging-port={cdp_port}"),
            &format!("--user-data-dir={}", profile.display()),
            url,
        ],
    );
    let until = Instant::now() + Duration::from_secs(60);
    let ws_url = loop {
        if let Some((_, body)) = http_get_raw(cdp_port, "/json/list").await {
            let list: Value = serde_json::from_str(&body).unwrap_or(Value::Null);
            let page = list.as_array().and_then(|l| l.iter().find(|t| t["type"] == "page").cloned());
            if let Some(u) = page.and_then(|p| p["webSocketDebuggerUrl"].as_str().map(str::to_string)) {
                break u;
            }
        }
        assert!(Instant::now() < until, "chromium's DevTools port did not answer (deploy/setup-chromium installs it)");
        tokio::time::sleep(Duration::from_millis(250)).await;
    };
    let ws_url = ws_url.replace("ws://localhost:", "ws://127.0.0.1:");
    let (ws, _) = tokio_tungstenite::connect_async(ws_url.as_str()).await.expect("DevTools websocket");
    (chromium, Page { ws, next_id: 0 })
}

// Long by design: one page in one browser, checked as an operator would use it, step by
// step on what the last step showed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_shows_live_heat_windows_and_alerts_in_chromium() {
    let (zport, hport) = (free_port(), free_port());
    let ep = format!("tcp/127.0.0.1:{zport}");
    let site = tests::foodcourt();
    let hub = Proc::start(
        "fusion-hub",
        &["--site", site.to_str().expect("utf-8"), "--listen", &ep, "--http", &format!("127.0.0.1:{hport}")],
    );
    let s = client(&ep).await;
    let _: proto::Health =
        tests::get(&s, &proto::keys::health("foodcourt", "fusion-hub"), None, Duration::from_secs(30)).await;

    let (_chromium, mut page) = open_browser(&format!("http://127.0.0.1:{hport}/")).await;
    page.wait_for("typeof dashboard === 'object' && dashboard.views > 0", Duration::from_secs(30), "first view").await;
    assert_eq!(page.eval("document.title").await, json!("Proxemap dashboard"));
    assert!(!is_heat(page.heat_rgb(GROUP_AT).await), "heat before any frame");

    let (group, stop) = (Arc::new(AtomicBool::new(true)), Arc::new(AtomicBool::new(false)));
    let player = tokio::spawn(scene::play(s.clone(), "foodcourt", group.clone(), stop.clone()));

    // Window `all`: heat where the group sits, none on free floor far from anyone.
    page.wait_heat(GROUP_AT, true, Duration::from_secs(30), "no heat drawn at the group").await;
    let far = [3.0, 3.0];
    assert!(!is_heat(page.heat_rgb(far).await), "heat drawn far from anyone: {:?}", page.heat_rgb(far).await);

    // The risk alert of the packed, seated, unmasked group appears in the page.
    page.wait_for(
        "[...document.querySelectorAll('#alerts li.alert')].some(l => l.textContent.includes('seating'))",
        Duration::from_secs(30),
        "risk alert for the seating zone",
    )
    .await;
    page.wait_for(
        "document.getElementById('movers').textContent.includes('cleaner-1')",
        Duration::from_secs(10),
        "cleaner progress",
    )
    .await;
    // People dots, the group ring and the robot trail are drawn; then the README's picture.
    tokio::time::sleep(Duration::from_secs(2)).await;
    let dir = root().join("docs/img");
    page.screenshot(&dir.join("dashboard.png")).await;

    // The usual screen widths: the two maps side by side, filling the width left of the
    // side panel (no blank column), nothing wider than the window.
    for (w, h) in [(1280, 800), (1920, 1080)] {
        let metrics = json!({"width": w, "height": h, "deviceScaleFactor": 1, "mobile": false});
        page.call("Emulation.setDeviceMetricsOverride", metrics).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let v = page
            .eval(
                "(() => { const r = (q) => document.querySelector(q).getBoundingClientRect();                  const [a, b] = [...document.querySelectorAll('.maps figure')].map(f => f.getBoundingClientRect());                  const heat = r('#heat'), over = r('#heat-overlay'), side = r('aside');                  return [a.top, b.top, a.right, b.left, b.right, side.left, side.right,                    document.documentElement.scrollWidth, heat.width, over.width, heat.height, over.height]; })()",
            )
            .await;
        let n: Vec<f64> = v.as_array().expect("numbers").iter().map(|x| x.as_f64().expect("a number")).collect();
        let [a_top, b_top, a_right, b_left, b_right, side_left, side_right, scroll_w, hw, ow, hh, oh] = n[..] else {
            panic!("{v}")
        };
        assert!((a_top - b_top).abs() < 1.0 && a_right <= b_left, "{w} px: the maps are not side by side: {v}");
        assert!(side_left - b_right < 40.0, "{w} px: a blank column between the maps and the panel: {v}");
        assert!(side_right <= f64::from(w) && scroll_w <= f64::from(w), "{w} px: wider than the window: {v}");
        assert!((hw - ow).abs() < 0.5 && (hh - oh).abs() < 0.5, "{w} px: the overlay is off the map: {v}");
    }
    page.call("Emulation.clearDeviceMetricsOverride", json!({})).await;

    // The group sits still, so it was plotted once, more than a second ago: the 1 s
    // window has no heat there, while `all` keeps it.
    page.eval("document.querySelector('#windows button[data-window=\"1s\"]').click()").await;
    page.wait_for("dashboard.window === '1s'", Duration::from_secs(10), "window 1s shown").await;
    page.wait_heat(GROUP_AT, false, Duration::from_secs(10), "window 1s still shows the group's old plot").await;
    page.eval("document.querySelector('#windows button[data-window=\"all\"]').click()").await;
    page.wait_for("dashboard.window === 'all'", Duration::from_secs(10), "window all shown").await;
    page.wait_heat(GROUP_AT, true, Duration::from_secs(10), "window all lost the group's heat").await;

    // History, as an operator picks it: the page offers the hour the hub's clock is in;
    // the test widens it to the hour before too (a run across an hour's edge). The heat
    // over the range is where the group sat and none far off, the seating zone's
    // occupancy is listed with a plot per zone, no person is drawn (history keeps none),
    // and the live views that keep coming do not replace it until "Back to live".
    page.wait_for("document.getElementById('h-day').value !== ''", Duration::from_secs(5), "a default history day")
        .await;
    page.eval(
        "(() => { const n = new Date(); document.getElementById('h-day').value = n.toISOString().slice(0, 10); \
         document.getElementById('h-from').value = String(Math.max(0, n.getUTCHours() - 1)); \
         document.getElementById('h-to').value = String(n.getUTCHours() + 1); \
         document.getElementById('h-show').click(); })()",
    )
    .await;
    page.wait_for(
        "dashboard.mode === 'history' && dashboard.histories === 1",
        Duration::from_secs(15),
        "history shown",
    )
    .await;
    assert!(
        is_heat(page.heat_rgb(GROUP_AT).await),
        "no heat at the group over the hour: {:?}",
        page.heat_rgb(GROUP_AT).await
    );
    assert!(!is_heat(page.heat_rgb(far).await), "history heat far from anyone");
    let rows = page
        .eval("[...document.querySelectorAll('#h-zones tbody tr')].map(r => [...r.cells].map(c => c.textContent))")
        .await;
    let seating = rows
        .as_array()
        .expect("rows")
        .iter()
        .find(|r| r[0] == "seating")
        .unwrap_or_else(|| panic!("no seating row in the history table: {rows}"));
    let peak: u64 = seating[2].as_str().and_then(|p| p.parse().ok()).unwrap_or(0);
    assert!(peak >= scene::GROUP_SIZE, "the seating zone's peak over the hour: {seating}");
    let zones = rows.as_array().map_or(0, Vec::len);
    assert_eq!(page.eval("document.querySelectorAll('#h-occupancy canvas').length").await, json!(zones));
    assert_eq!(page.eval("document.querySelectorAll('#h-dwell canvas').length").await, json!(zones));
    assert!(page.eval("dashboard.history.minutes.length").await.as_u64() >= Some(1), "no minute in the history");
    assert_eq!(page.eval("document.getElementById('status').textContent").await, json!("history"));
    let received = page.eval("dashboard.received").await.as_u64().unwrap_or(0);
    page.wait_for(&format!("dashboard.received > {received}"), Duration::from_secs(10), "live views go on").await;
    assert_eq!(page.eval("dashboard.mode").await, json!("history"), "a live view replaced the history");
    assert!(is_heat(page.heat_rgb(GROUP_AT).await), "the history map was redrawn");
    tokio::time::sleep(Duration::from_millis(500)).await;
    page.screenshot(&dir.join("dashboard-history.png")).await;
    page.eval("document.getElementById('h-live').click()").await;
    page.wait_for(
        "dashboard.mode === 'live' && document.getElementById('history').hidden",
        Duration::from_secs(10),
        "back to live",
    )
    .await;
    // A range that is not one is refused with the reason, before any query.
    let (status, body) = http_get_raw(hport, "/api/history?time=yesterday").await.expect("an answer");
    assert!(status.contains(" 400") && body.contains("_time"), "{status} {body}");

    // `/metrics` on the same port: the frames by source, the alert, the latency histogram.
    let metrics = http_get(hport, "/metrics").await;
    let value = |prefix: &str| -> f64 {
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(prefix).and_then(|v| v.trim().parse().ok()))
            .unwrap_or_else(|| panic!("no {prefix} in /metrics:\n{metrics}"))
    };
    assert!(value("proxemap_frames_in_by_source_total{process=\"fusion-hub\",source=\"camera/cam-1\"}") >= 10.0);
    assert!(value("proxemap_alerts_active") >= 1.0);
    assert!(value("proxemap_latency_seconds_count{process=\"fusion-hub\"}") >= 10.0);
    assert_eq!(value("proxemap_cleaner_cells_total{cleaner=\"cleaner-1\"}"), 40.0);

    stop.store(true, Ordering::Relaxed);
    player.await.expect("scene player");
    group.store(false, Ordering::Relaxed);
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
}

/// Head office's page (`fusion-hub dashboard --sites A,B`, no hub of its own): both sites'
/// present statistics side by side, a site selector, and each site's maps on its own.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_head_office_dashboard_compares_sites_and_switches_between_them() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _router = tests::deploy::start_plain_router(&[&ep]);
    let (a, b) = (tests::foodcourt(), tests::site_copy("foodcourt-b", "id = \"foodcourt\"", "id = \"foodcourt-b\""));
    let (a_s, b_s) = (a.to_str().expect("utf-8"), b.to_str().expect("utf-8"));
    let client_of = ["--mode", "client", "--connect", ep.as_str(), "--listen", "tcp/127.0.0.1:0"];
    let hub_a = Proc::start("fusion-hub", &[&["--site", a_s][..], &client_of].concat());
    let hub_b = Proc::start("fusion-hub", &[&["--site", b_s][..], &client_of].concat());
    let hport = free_port();
    let http = format!("127.0.0.1:{hport}");
    let sites = format!("{a_s},{b_s}");
    let dash = Proc::start(
        "fusion-hub",
        &["--mode", "client", "--connect", &ep, "dashboard", "--sites", &sites, "--http", &http],
    );
    let s = client(&ep).await;
    for site in ["foodcourt", "foodcourt-b"] {
        let _: proto::Health =
            tests::get(&s, &proto::keys::health(site, "fusion-hub"), None, Duration::from_secs(30)).await;
    }
    let (group, stop) = (Arc::new(AtomicBool::new(true)), Arc::new(AtomicBool::new(false)));
    let player = tokio::spawn(scene::play(s.clone(), "foodcourt", group.clone(), stop.clone()));

    let (_chromium, mut page) = open_browser(&format!("http://127.0.0.1:{hport}/")).await;
    page.wait_for("typeof dashboard === 'object' && dashboard.views > 0", Duration::from_secs(30), "first view").await;
    assert_eq!(
        page.eval("[...document.querySelectorAll('#site-select option')].map(o => o.value)").await,
        json!(["foodcourt", "foodcourt-b"])
    );
    assert_eq!(page.eval("document.getElementById('site-select').hidden").await, json!(false));
    // Both sites side by side: the food court with its group, the other answering empty.
    page.wait_for(
        &format!(
            "(() => {{ const o = dashboard.overview; if (!o) return false; \
             const [a, b] = ['foodcourt', 'foodcourt-b'].map(id => o.sites.find(s => s.site === id)); \
             return !!a && !!b && a.answered && b.answered && a.people_now >= {} && b.people_now === 0 \
               && document.querySelectorAll('#overview .card').length === 2; }})()",
            scene::GROUP_SIZE
        ),
        Duration::from_secs(30),
        "both sites in the overview",
    )
    .await;
    page.wait_heat(GROUP_AT, true, Duration::from_secs(30), "no heat at the group on the food court").await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    page.screenshot(&root().join("docs/img/dashboard-head-office.png")).await;

    // The other site: its own page, empty, live.
    page.eval(
        "(() => { const s = document.getElementById('site-select'); s.value = 'foodcourt-b'; \
               s.dispatchEvent(new Event('change')); })()",
    )
    .await;
    page.wait_for("dashboard.site === 'foodcourt-b'", Duration::from_secs(10), "foodcourt-b shown").await;
    let received = page.eval("dashboard.received").await.as_u64().unwrap_or(0);
    page.wait_for(&format!("dashboard.received > {received} + 1"), Duration::from_secs(10), "foodcourt-b's views")
        .await;
    assert!(!is_heat(page.heat_rgb(GROUP_AT).await), "foodcourt-b shows the food court's heat");
    assert_eq!(page.eval("document.getElementById('site').textContent").await, json!("foodcourt-b"));
    // Back by its card.
    page.eval("document.querySelector('#overview .card[data-site=\"foodcourt\"]').click()").await;
    page.wait_for("dashboard.site === 'foodcourt'", Duration::from_secs(10), "the food court again").await;
    page.wait_heat(GROUP_AT, true, Duration::from_secs(10), "the food court's heat did not come back").await;
    // A site this page does not serve is a 404 naming the ones it does.
    let (status, body) = http_get_raw(hport, "/api/view?site=mall&window=all").await.expect("an answer");
    assert!(status.contains(" 404") && body.contains("foodcourt-b"), "{status} {body}");

    stop.store(true, Ordering::Relaxed);
    player.await.expect("scene player");
    group.store(false, Ordering::Relaxed);
    assert!(dash.stop(), "the dashboard did not exit cleanly");
    assert!(hub_a.stop() && hub_b.stop(), "a hub did not exit cleanly");
    let _ = std::fs::remove_dir_all(&b);
}
