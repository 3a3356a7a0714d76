// Proxemap's live dashboard. Plain JavaScript, no build step, no network beyond the hub:
// /api/site once, then one server-sent `view` event per refresh for the chosen window;
// or, in the history view, /api/history for a day's hour range (the hub's history keys).
"use strict";

const SCALE = 4; // canvas pixels per heat-grid cell
// Turbo-like ramp, low to high (the same stops as the legend in style.css).
const RAMP = [[48, 18, 59], [70, 98, 215], [26, 228, 182], [164, 252, 60], [250, 186, 57], [228, 70, 10], [122, 4, 3]];
const FREE = [250, 250, 250];
const WALL = [120, 124, 130];

const state = {
  site: null, free: null, window: "all", source: null, shown: null, views: 0, last: null,
  mode: "live", history: null, histories: 0, received: 0, siteId: null, sites: [], overview: null, overviews: 0,
};

function $(id) { return document.getElementById(id); }

function decode(b64) {
  const s = atob(b64);
  const out = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
  return out;
}

function ramp(v) { // v in (0, 1]
  const x = Math.min(Math.max(v, 0), 1) * (RAMP.length - 1);
  const i = Math.min(Math.floor(x), RAMP.length - 2);
  const f = x - i;
  return RAMP[i].map((c, k) => Math.round(c + (RAMP[i + 1][k] - c) * f));
}

// Map metres to canvas pixels: the map's +y is up, the canvas's is down.
function toPixel(x, y) {
  const s = state.site;
  const i = (x - s.origin_m[0]) / s.resolution_m;
  const j = (y - s.origin_m[1]) / s.resolution_m;
  return [i * SCALE, (s.height - j) * SCALE];
}

function setupCanvases() {
  const s = state.site;
  for (const id of ["heat", "heat-overlay", "risk", "risk-overlay"]) {
    const c = $(id);
    c.width = s.width * SCALE;
    c.height = s.height * SCALE;
  }
  drawGrid("heat", null);
  drawGrid("risk", null);
}

// The floor plan with a map family's cells over it (grid: {width, height, cells_b64}).
function drawGrid(id, grid) {
  const s = state.site;
  const ctx = $(id).getContext("2d");
  const img = ctx.createImageData(s.width * SCALE, s.height * SCALE);
  const cells = grid ? decode(grid.cells_b64) : null;
  for (let j = 0; j < s.height; j++) {
    for (let i = 0; i < s.width; i++) {
      const k = j * s.width + i;
      const v = cells ? cells[k] : 0;
      let rgb = state.free[k] ? FREE : WALL;
      if (v > 0) {
        const c = ramp(v / 255);
        const a = 0.45 + 0.55 * (v / 255);
        rgb = rgb.map((b, n) => Math.round(b * (1 - a) + c[n] * a));
      }
      const py0 = (s.height - 1 - j) * SCALE;
      for (let dy = 0; dy < SCALE; dy++) {
        let p = ((py0 + dy) * s.width * SCALE + i * SCALE) * 4;
        for (let dx = 0; dx < SCALE; dx++, p += 4) {
          img.data[p] = rgb[0]; img.data[p + 1] = rgb[1]; img.data[p + 2] = rgb[2]; img.data[p + 3] = 255;
        }
      }
    }
  }
  ctx.putImageData(img, 0, 0);
}

function drawOverlay(id, v) {
  const c = $(id);
  const ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  const m = SCALE / state.site.resolution_m; // pixels per metre
  // Zones.
  ctx.setLineDash([6, 4]);
  ctx.strokeStyle = "#868e96";
  ctx.lineWidth = 1;
  ctx.font = "11px DejaVu Sans, sans-serif";
  for (const z of state.site.zones) {
    ctx.beginPath();
    z.polygon.forEach(([x, y], n) => { const [px, py] = toPixel(x, y); n ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.closePath();
    ctx.stroke();
    const [px, py] = toPixel(z.polygon[0][0], z.polygon[0][1]);
    ctx.fillStyle = "#495057";
    ctx.fillText(z.id, px + 3, py - 4);
  }
  ctx.setLineDash([]);
  const tracks = v.tracks || [];
  const byId = new Map(tracks.map((t) => [t.id, t]));
  const stats = v.stats || {};
  // Groups: a ring around the members' centroid.
  ctx.strokeStyle = "#7048e8";
  ctx.lineWidth = 2;
  for (const g of stats.groups_now || []) {
    const [px, py] = toPixel(g.centroid_m[0], g.centroid_m[1]);
    let r = 0.6;
    for (const id of g.members) {
      const t = byId.get(id);
      if (t) r = Math.max(r, Math.hypot(t.pos_map_m[0] - g.centroid_m[0], t.pos_map_m[1] - g.centroid_m[1]) + 0.35);
    }
    ctx.beginPath(); ctx.arc(px, py, r * m, 0, 2 * Math.PI); ctx.stroke();
  }
  // Pairs too close.
  ctx.strokeStyle = "#e03131";
  ctx.lineWidth = 1.5;
  for (const [a, b] of stats.violations_now || []) {
    const ta = byId.get(a), tb = byId.get(b);
    if (!ta || !tb) continue;
    const [ax, ay] = toPixel(ta.pos_map_m[0], ta.pos_map_m[1]);
    const [bx, by] = toPixel(tb.pos_map_m[0], tb.pos_map_m[1]);
    ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
  }
  // People, with their facing.
  for (const t of tracks) {
    const [px, py] = toPixel(t.pos_map_m[0], t.pos_map_m[1]);
    ctx.fillStyle = "#1864ab";
    ctx.beginPath(); ctx.arc(px, py, 4, 0, 2 * Math.PI); ctx.fill();
    if (t.facing_conf > 0) {
      ctx.strokeStyle = "#1864ab"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(px, py);
      ctx.lineTo(px + Math.cos(t.facing_rad) * 0.45 * m, py - Math.sin(t.facing_rad) * 0.45 * m);
      ctx.stroke();
    }
  }
  drawMovers(ctx, v.robots || {}, "#087f5b", m, false);
  drawMovers(ctx, v.cleaners || {}, "#e8590c", m, true);
  // Active alerts: a ring where they were read.
  ctx.strokeStyle = "#e03131";
  ctx.lineWidth = 3;
  for (const a of v.alerts_active || []) {
    const [px, py] = toPixel(a.pos_map_m[0], a.pos_map_m[1]);
    ctx.beginPath(); ctx.arc(px, py, 14, 0, 2 * Math.PI); ctx.stroke();
  }
}

function drawMovers(ctx, movers, colour, m, cleaner) {
  for (const [id, r] of Object.entries(movers)) {
    ctx.strokeStyle = colour; ctx.lineWidth = 1.5; ctx.globalAlpha = 0.6;
    ctx.beginPath();
    r.trail.forEach(([x, y], n) => { const [px, py] = toPixel(x, y); n ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.stroke();
    ctx.globalAlpha = 1;
    const [px, py] = toPixel(r.pos_map_m[0], r.pos_map_m[1]);
    ctx.fillStyle = colour;
    ctx.fillRect(px - 5, py - 5, 10, 10);
    if (r.yaw_rad !== null && r.yaw_rad !== undefined) {
      ctx.beginPath(); ctx.moveTo(px, py);
      ctx.lineTo(px + Math.cos(r.yaw_rad) * 0.6 * m, py - Math.sin(r.yaw_rad) * 0.6 * m);
      ctx.stroke();
    }
    ctx.fillStyle = "#212529";
    const label = cleaner && r.cells_total ? `${id} ${r.cells_done}/${r.cells_total}` : id;
    ctx.fillText(label, px + 7, py - 7);
  }
}

function bars(el, shares) {
  el.innerHTML = "";
  for (const [name, share] of Object.entries(shares)) {
    const row = document.createElement("div");
    row.innerHTML = `<span class="name"></span><span class="bar"></span><span class="pct"></span>`;
    row.children[0].textContent = name;
    row.children[1].style.width = `${Math.round(share * 160)}px`;
    row.children[2].textContent = `${Math.round(share * 100)}%`;
    el.appendChild(row);
  }
}

function plot(id, history, field) {
  plotValues($(id), history.map((h) => h[field]));
}

// A small line plot of `vals` on canvas `c`, labelled with the last value and the max.
function plotValues(c, vals, label = "") {
  const ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  const num = (v) => (Number.isInteger(v) ? String(v) : v.toFixed(1));
  if (vals.length < 2) {
    ctx.fillStyle = "#495057"; ctx.font = "10px DejaVu Sans, sans-serif";
    ctx.fillText(`${label}${vals.length ? num(vals[0]) : "no data"}`, 4, 10);
    return;
  }
  const max = Math.max(1, ...vals);
  ctx.strokeStyle = "#1c7ed6"; ctx.lineWidth = 1.5;
  ctx.beginPath();
  vals.forEach((v, n) => {
    const x = (n / (vals.length - 1)) * (c.width - 2) + 1;
    const y = c.height - 2 - (v / max) * (c.height - 12);
    n ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
  });
  ctx.stroke();
  ctx.fillStyle = "#495057"; ctx.font = "10px DejaVu Sans, sans-serif";
  ctx.fillText(`${label}${num(vals[vals.length - 1])} (max ${num(max)})`, 4, 10);
}

// Bars of `counts` (one per bin) on canvas `c`, `labels` under them.
function barValues(c, counts, labels) {
  const ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  const max = Math.max(1, ...counts);
  const w = (c.width - 2) / Math.max(counts.length, 1);
  ctx.font = "9px DejaVu Sans, sans-serif";
  counts.forEach((n, k) => {
    const h = (n / max) * (c.height - 24);
    ctx.fillStyle = "#4dabf7";
    ctx.fillRect(1 + k * w + 1, c.height - 12 - h, w - 2, h);
    ctx.fillStyle = "#495057";
    if (n) ctx.fillText(String(n), 1 + k * w + 2, c.height - 14 - h);
    ctx.fillText(labels[k], 1 + k * w + 1, c.height - 2);
  });
}

function renderStats(v) {
  const s = v.stats;
  if (!s) return;
  const counts = [
    ["people now", s.people_now], ["mean", s.people_mean.toFixed(1)], ["peak", s.people_peak],
    ["groups", s.groups_now.length], ["too close", s.violators_now], ["sources", s.sources],
  ];
  $("counts").innerHTML = counts.map(([k, n]) => `<div><b>${n}</b>${k}</div>`).join("");
  bars($("masks"), s.mask_share);
  bars($("postures"), s.posture_share);
  $("zones").tBodies[0].innerHTML = s.zones
    .map((z) => `<tr><td>${z.zone}</td><td>${z.people_now}</td><td>${z.people_mean.toFixed(1)}</td><td>${z.people_peak}</td></tr>`)
    .join("");
  const h = v.history || [];
  plot("plot-people", h, "people");
  plot("plot-violators", h, "violators");
  plot("plot-groups", h, "groups");
}

function renderAlerts(v) {
  const list = $("alerts");
  const active = v.alerts_active || [];
  $("alert-count").textContent = active.length;
  $("alert-count").classList.toggle("hot", active.length > 0);
  list.innerHTML = "";
  if (!active.length) {
    list.innerHTML = `<li class="none">none active</li>`;
    return;
  }
  for (const a of active) {
    const li = document.createElement("li");
    li.className = "alert";
    li.textContent = `${a.zone || "site"}: ${a.message}`;
    list.appendChild(li);
  }
}

function renderMovers(v) {
  const items = [];
  for (const [id, c] of Object.entries(v.cleaners || {})) {
    items.push(`<li>cleaner <b>${id}</b> ${c.state || ""} plan ${c.plan_id ?? "-"} ` +
      `<progress max="${Math.max(c.cells_total, 1)}" value="${c.cells_done}"></progress> ${c.cells_done}/${c.cells_total}</li>`);
  }
  for (const [id, r] of Object.entries(v.robots || {})) {
    items.push(`<li>robot <b>${id}</b> at (${r.pos_map_m[0].toFixed(1)}, ${r.pos_map_m[1].toFixed(1)})</li>`);
  }
  $("movers").innerHTML = items.join("") || "<li>none seen</li>";
}

function render(v) {
  state.last = v;
  state.received += 1;
  if (v.stamp_ns) defaultHistoryRange(v.stamp_ns);
  if (state.mode !== "live") return;
  drawGrid("heat", v.heat);
  drawGrid("risk", v.risk);
  drawOverlay("heat-overlay", v);
  drawOverlay("risk-overlay", v);
  $("heat-max").textContent = v.heat ? v.heat.max.toFixed(2) : "0";
  $("risk-max").textContent = v.risk ? v.risk.max.toFixed(2) : "0";
  for (const e of document.querySelectorAll(".win")) e.textContent = v.window;
  if (v.stamp_ns) $("clock").textContent = new Date(v.stamp_ns / 1e6).toISOString().slice(11, 19) + " UTC";
  renderStats(v);
  renderAlerts(v);
  renderMovers(v);
  state.shown = v.window;
  state.views += 1;
}

function choose(w) {
  state.window = w;
  showLive();
  for (const b of document.querySelectorAll("#windows button")) b.classList.toggle("on", b.dataset.window === w);
  if (state.source) state.source.close();
  const site = state.siteId;
  const src = new EventSource(`/events?site=${encodeURIComponent(site)}&window=${encodeURIComponent(w)}`);
  src.addEventListener("view", (e) => {
    if (state.window !== w || state.siteId !== site) return;
    render(JSON.parse(e.data));
    if (state.mode !== "live") return;
    $("status").textContent = "live";
    $("status").classList.add("live");
  });
  src.onerror = () => { $("status").textContent = "reconnecting…"; $("status").classList.remove("live"); };
  state.source = src;
}

// History: the range the controls pick, as Zenoh's `_time` takes it.
function pad(n) { return String(n).padStart(2, "0"); }

function historyRange() {
  const day = $("h-day").value;
  const from = Number($("h-from").value), to = Number($("h-to").value);
  if (!day) return null;
  const end = to === 24 ? `${nextDay(day)}T00:00:00Z` : `${day}T${pad(to)}:00:00Z`;
  return { time: `[${day}T${pad(from)}:00:00Z..${end}]`, label: `${day} ${pad(from)}:00–${pad(to)}:00 UTC` };
}

function nextDay(day) {
  const d = new Date(`${day}T00:00:00Z`);
  d.setUTCDate(d.getUTCDate() + 1);
  return d.toISOString().slice(0, 10);
}

// Until the operator picks one: the hour the hub's clock is in (on a replay, the
// replayed time), on its day.
function defaultHistoryRange(stampNs) {
  if ($("h-day").value) return;
  const t = new Date(stampNs / 1e6);
  $("h-day").value = t.toISOString().slice(0, 10);
  $("h-from").value = String(t.getUTCHours());
  $("h-to").value = String(t.getUTCHours() + 1);
}

function showLive() {
  state.mode = "live";
  $("history").hidden = true;
  $("h-live").hidden = true;
  $("status").classList.remove("history");
  if (state.last) render(state.last);
}

async function showHistory() {
  const r = historyRange();
  if (!r) return;
  $("status").textContent = "loading history…";
  let h;
  try {
    const resp = await fetch(`/api/history?site=${encodeURIComponent(state.siteId)}&time=${encodeURIComponent(r.time)}`);
    if (!resp.ok) throw new Error(await resp.text());
    h = await resp.json();
  } catch (e) {
    $("history").hidden = false;
    $("h-error").hidden = false;
    $("h-error").textContent = String(e.message || e);
    $("status").textContent = state.mode === "live" ? "live" : "history";
    return;
  }
  state.mode = "history";
  state.history = h;
  renderHistory(h, r.label);
  state.histories += 1;
}

function renderHistory(h, label) {
  $("h-error").hidden = true;
  $("history").hidden = false;
  $("h-live").hidden = false;
  $("status").textContent = "history";
  $("status").classList.remove("live");
  $("status").classList.add("history");
  drawGrid("heat", h.heat);
  drawGrid("risk", h.risk);
  // Zones only: history keeps no person.
  drawOverlay("heat-overlay", {});
  drawOverlay("risk-overlay", {});
  $("heat-max").textContent = h.heat ? h.heat.max.toFixed(2) : "0";
  $("risk-max").textContent = h.risk ? h.risk.max.toFixed(2) : "0";
  for (const e of document.querySelectorAll(".win")) e.textContent = label;
  $("h-range").textContent = label;
  const minutes = h.minutes || [];
  const mean = minutes.length ? minutes.reduce((a, m) => a + m.people_mean, 0) / minutes.length : 0;
  const peak = Math.max(0, ...minutes.map((m) => m.people_peak));
  const counts = [["minutes", minutes.length], ["people mean", mean.toFixed(1)], ["peak", peak]];
  $("h-counts").innerHTML = counts.map(([k, n]) => `<div><b>${n}</b>${k}</div>`).join("");
  plotValues($("h-people"), minutes.map((m) => m.people_mean));
  const zones = h.zones || [];
  const fmt = (s) => (s >= 60 ? `${(s / 60).toFixed(1)} min` : `${Math.round(s)} s`);
  $("h-zones").tBodies[0].innerHTML = zones
    .map((z) => `<tr><td>${z.zone}</td><td>${z.people_mean.toFixed(1)}</td><td>${z.people_peak}</td>` +
      `<td>${z.visits}</td><td>${z.visits ? fmt(z.dwell_median_s) : "-"}</td><td>${z.visits ? fmt(z.dwell_p90_s) : "-"}</td></tr>`)
    .join("");
  const bins = h.dwell_bins_s || [];
  const binLabels = bins.map((s) => (s < 60 ? `${s}s` : `${s / 60}m`)).concat([`>${bins.length ? bins[bins.length - 1] / 60 : 0}m`]);
  for (const [box, draw] of [["h-occupancy", (c, z) => plotValues(c, z.minutes.map((m) => m.people_mean), `${z.zone}: `)],
    ["h-dwell", (c, z) => barValues(c, z.dwell_hist, binLabels)]]) {
    const el = $(box);
    el.innerHTML = "";
    for (const z of zones) {
      const l = document.createElement("label");
      l.textContent = z.zone;
      const c = document.createElement("canvas");
      c.width = 280; c.height = box === "h-dwell" ? 60 : 48;
      c.dataset.zone = z.zone;
      l.appendChild(c);
      el.appendChild(l);
      draw(c, z);
    }
  }
  $("h-lines").tBodies[0].innerHTML = (h.lines || [])
    .map((l) => `<tr><td>${l.line}</td><td>${l.entries}</td><td>${l.exits}</td></tr>`).join("") ||
    `<tr><td colspan="3">no counting lines</td></tr>`;
}

// One site's page: its map, windows and canvases; live on the window shown.
async function loadSite(id) {
  const site = await (await fetch(`/api/site?site=${encodeURIComponent(id)}`)).json();
  state.siteId = site.site;
  state.site = site;
  state.free = decode(site.free_b64);
  state.last = null;
  $("site").textContent = site.site;
  $("site-select").value = site.site;
  $("windows").innerHTML = "";
  for (const w of site.windows) {
    const b = document.createElement("button");
    b.textContent = w;
    b.dataset.window = w;
    b.onclick = () => choose(w);
    $("windows").appendChild(b);
  }
  setupCanvases();
  choose(site.windows.includes(state.window) ? state.window : "all");
  renderOverview();
}

// Every site's present statistics (one query for all of them), when there is more than
// this one to compare.
async function refreshOverview() {
  try {
    const resp = await fetch("/api/overview");
    if (resp.ok) {
      state.overview = await resp.json();
      state.overviews += 1;
      renderOverview();
    }
  } catch (e) { /* the next round tries again */ }
}

function renderOverview() {
  const o = state.overview;
  const el = $("overview");
  const sites = o ? o.sites : [];
  el.hidden = state.sites.length < 2;
  if (el.hidden) return;
  el.innerHTML = "";
  for (const s of sites) {
    const card = document.createElement("div");
    card.className = "card";
    card.dataset.site = s.site;
    card.classList.toggle("on", s.site === state.siteId);
    card.classList.toggle("hot", (s.alerts_active || 0) > 0);
    const n = (v, f = (x) => x) => (s.answered ? f(v) : "–");
    card.innerHTML = `<h2></h2><div class="nums"><span><b>${n(s.people_now)}</b>now</span>` +
      `<span><b>${n(s.people_mean, (x) => x.toFixed(1))}</b>mean 10s</span><span><b>${n(s.people_peak)}</b>peak</span>` +
      `<span><b>${n(s.violators_now)}</b>too close</span><span><b>${n(s.groups_now)}</b>groups</span>` +
      `<span><b>${s.alerts_active}</b>alerts</span></div>`;
    card.querySelector("h2").textContent = s.answered ? s.site : `${s.site} (no answer)`;
    card.onclick = () => loadSite(s.site);
    el.appendChild(card);
  }
}

async function start() {
  const { sites } = await (await fetch("/api/sites")).json();
  state.sites = sites;
  for (const id of sites) {
    const o = document.createElement("option");
    o.value = id; o.textContent = id;
    $("site-select").appendChild(o);
  }
  $("site-select").hidden = sites.length < 2;
  $("site-select").onchange = (e) => loadSite(e.target.value);
  for (let hr = 0; hr <= 24; hr++) {
    for (const [id, ok] of [["h-from", hr < 24], ["h-to", hr > 0]]) {
      if (!ok) continue;
      const o = document.createElement("option");
      o.value = String(hr); o.textContent = `${pad(hr)}:00`;
      $(id).appendChild(o);
    }
  }
  $("h-show").onclick = showHistory;
  $("h-live").onclick = () => choose(state.window);
  await loadSite(sites[0]);
  refreshOverview();
  setInterval(refreshOverview, 2000);
}

// For tests and the console: where a map point is drawn, and what is shown.
window.dashboard = {
  toPixel, get window() { return state.shown; }, get views() { return state.views; },
  get received() { return state.received; }, get site() { return state.siteId; },
  get overviews() { return state.overviews; }, get overview() { return state.overview; }, get mode() { return state.mode; }, get histories() { return state.histories; }, get history() { return state.history; },
};
start();
