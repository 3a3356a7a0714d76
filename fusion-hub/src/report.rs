//! `fusion-hub report`: a directory an operator opens, made from history.
//!
//! - `index.html`: the range, each line's entries and exits, each zone's occupancy and
//!   visits (median and 90th-percentile dwell), and every picture below;
//! - `heat-<hour>.png`, `risk-<hour>.png`: the heat and the risk over each hour, over the
//!   floor plan;
//! - `occupancy.svg`: people per zone, minute by minute; `dwell.svg`: each zone's visits
//!   per dwell bin;
//! - `minutes.csv`: the per-minute statistics, one row a minute.
//!
//! It is made from the wire answers (`StatsHistory`, `ZonesHistory`, `Heatmap`), read from
//! the embedded store (`--history`) or from any Zenoh peer that answers `history/*` (a
//! live hub, or a head office's storage) by endpoint (`--connect`), so both give the same
//! report.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use proto::{keys, Heatmap, StatsHistory, ZonesHistory, DWELL_BINS_S};
use site::Site;

use crate::history::query::{self, rfc3339, Span};
use crate::history::store::Store;
use crate::state::Family;

const NS: u64 = 1_000_000_000;
const HOUR_S: u64 = 3600;

/// Where the history comes from.
pub enum Origin<'a> {
    Store(&'a Store),
    Zenoh(&'a zenoh::Session),
}

impl Origin<'_> {
    async fn stats(&self, site: &Site, span: Span) -> anyhow::Result<StatsHistory> {
        match self {
            Origin::Store(s) => Ok(query::stats(s, site.id(), span, &[])?.0),
            Origin::Zenoh(z) => Ok(get(z, &keys::history(site.id(), "stats"), span)
                .await?
                .context("no hub or history storage answered")?),
        }
    }

    async fn zones(&self, site: &Site, span: Span) -> anyhow::Result<ZonesHistory> {
        match self {
            Origin::Store(s) => Ok(query::zones(s, site.id(), span, &[])?.0),
            Origin::Zenoh(z) => Ok(get(z, &keys::history(site.id(), "zones"), span)
                .await?
                .context("no hub or history storage answered")?),
        }
    }

    async fn grid(&self, site: &Site, family: Family, span: Span) -> anyhow::Result<Option<Heatmap>> {
        let step = u64::from(site.config.history.grid_step_s);
        match self {
            Origin::Store(s) => Ok(query::grid(s, family, span, &site.grid, step, &[])?.0),
            Origin::Zenoh(z) => get(z, &keys::history(site.id(), family.name()), span).await,
        }
    }
}

/// One history answer over `span`, the fullest of those that came (see
/// `history::ask`); `None` when every peer answers that it holds nothing, or when nobody
/// answers (a Zenoh storage holding nothing for the range sends no reply).
async fn get<T: serde::de::DeserializeOwned + proto::Validate + crate::history::ask::Held>(
    s: &zenoh::Session,
    key: &str,
    span: Span,
) -> anyhow::Result<Option<T>> {
    let sel = format!("{key}?_time=[{}..{}[", rfc3339_ns(span.from_ns), rfc3339_ns(span.to_ns));
    crate::history::ask::most_held(s, &sel, Duration::from_secs(30)).await.map_err(|e| anyhow::anyhow!(e))
}

/// RFC 3339 with nanoseconds, so a range given on the command line is kept exactly.
fn rfc3339_ns(ns: u64) -> String {
    humantime::format_rfc3339_nanos(std::time::UNIX_EPOCH + Duration::from_nanos(ns)).to_string()
}

/// What a report found, for the command's one-line answer.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Made {
    pub from: String,
    pub to: String,
    pub minutes: usize,
    pub hours: usize,
    pub files: Vec<String>,
}

/// Writes the report of `[from_ns, to_ns)` into `out`.
pub async fn make(site: &Site, from: &Origin<'_>, from_ns: u64, to_ns: u64, out: &Path) -> anyhow::Result<Made> {
    anyhow::ensure!(to_ns > from_ns, "the report's end {} is not after its start {}", rfc3339(to_ns), rfc3339(from_ns));
    std::fs::create_dir_all(out).with_context(|| format!("making {}", out.display()))?;
    let span = Span { from_ns, to_ns };
    let stats = from.stats(site, span).await?;
    let zones = from.zones(site, span).await?;
    let mut files = Vec::new();
    let mut write = |name: &str, bytes: &[u8]| -> anyhow::Result<()> {
        std::fs::write(out.join(name), bytes).with_context(|| format!("writing {}", out.join(name).display()))?;
        files.push(name.to_string());
        Ok(())
    };
    write("minutes.csv", csv(&stats).as_bytes())?;
    write("occupancy.svg", occupancy_svg(&zones).as_bytes())?;
    write("dwell.svg", dwell_svg(&zones).as_bytes())?;
    // Hour by hour, from the hour the range starts in.
    let first = from_ns / NS / HOUR_S * HOUR_S;
    let hours: Vec<u64> = (first..to_ns.div_ceil(NS)).step_by(HOUR_S as usize).collect();
    let bar = progress_bar::bar(Some(hours.len() as u64), "report: hours");
    let mut pictures = Vec::new();
    for &h in &hours {
        bar.inc(1);
        let hour = Span { from_ns: (h * NS).max(from_ns), to_ns: ((h + HOUR_S) * NS).min(to_ns) };
        let mut row = (h, None, None);
        for family in [Family::Heat, Family::Risk] {
            let Some(map) = from.grid(site, family, hour).await? else { continue };
            let png = crate::render::render_png(&site.map, &site.grid, &map.cells, crate::render::Scale::default());
            let name = format!("{}-{}.png", family.name().replace("heatmap", "heat"), stamp(h));
            write(&name, &png)?;
            match family {
                Family::Heat => row.1 = Some(name),
                Family::Risk => row.2 = Some(name),
            }
        }
        pictures.push(row);
    }
    bar.finish_and_clear();
    write("index.html", html(site, span, &stats, &zones, &pictures).as_bytes())?;
    Ok(Made { from: rfc3339(from_ns), to: rfc3339(to_ns), minutes: stats.minutes.len(), hours: hours.len(), files })
}

/// `2026-12-15T12` for the hour starting at `s`.
fn stamp(s: u64) -> String {
    rfc3339(s * NS)[..13].to_string()
}

fn csv(h: &StatsHistory) -> String {
    let zones: Vec<String> =
        h.minutes.first().map(|m| m.zones.iter().map(|z| z.zone.clone()).collect()).unwrap_or_default();
    let lines: Vec<String> =
        h.minutes.first().map(|m| m.lines.iter().map(|l| l.line.clone()).collect()).unwrap_or_default();
    let mut out = String::from(
        "start,seconds,people_mean,people_peak,groups_mean,group_size_max,violations_mean,masked,unmasked,mask_unknown",
    );
    zones.iter().for_each(|z| {
        let _ = write!(out, ",{z}.people_mean,{z}.people_peak,{z}.visits,{z}.dwell_median_s");
    });
    lines.iter().for_each(|l| {
        let _ = write!(out, ",{l}.entries,{l}.exits");
    });
    out.push('\n');
    for m in &h.minutes {
        let _ = write!(
            out,
            "{},{},{:.3},{},{:.3},{},{:.3},{:.3},{:.3},{:.3}",
            rfc3339(m.start_ns),
            m.seconds,
            m.people_mean,
            m.people_peak,
            m.groups_mean,
            m.group_size_max,
            m.violations_mean,
            m.mask_share.masked,
            m.mask_share.unmasked,
            m.mask_share.unknown
        );
        for z in &zones {
            match m.zones.iter().find(|x| &x.zone == z) {
                Some(x) => {
                    let _ = write!(out, ",{:.3},{},{},{:.1}", x.people_mean, x.people_peak, x.visits, x.dwell_median_s);
                }
                None => out.push_str(",,,,"),
            }
        }
        for l in &lines {
            match m.lines.iter().find(|x| &x.line == l) {
                Some(x) => {
                    let _ = write!(out, ",{},{}", x.entries, x.exits);
                }
                None => out.push_str(",,"),
            }
        }
        out.push('\n');
    }
    out
}

const COLOURS: [&str; 6] = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf"];
const W: f64 = 900.0;
const H: f64 = 300.0;
const PAD: f64 = 50.0;

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// People per zone, minute by minute: one line a zone.
fn occupancy_svg(z: &ZonesHistory) -> String {
    let (t0, t1) = (z.from_ns as f64, z.to_ns.max(z.from_ns + 1) as f64);
    let peak = z.zones.iter().flat_map(|s| s.minutes.iter().map(|p| p.people_mean)).fold(1.0f32, f32::max);
    let x = |ns: u64| PAD + (ns as f64 - t0) / (t1 - t0) * (W - 2.0 * PAD);
    let y = |v: f32| H - PAD - f64::from(v) / f64::from(peak) * (H - 2.0 * PAD);
    let mut svg = axes("people per zone, mean per minute", peak, &rfc3339(z.from_ns), &rfc3339(z.to_ns));
    for (k, s) in z.zones.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let pts: Vec<String> =
            s.minutes.iter().map(|p| format!("{:.1},{:.1}", x(p.start_ns + 30 * NS), y(p.people_mean))).collect();
        let _ = write!(svg, r#"<polyline fill="none" stroke="{c}" stroke-width="2" points="{}"/>"#, pts.join(" "));
    }
    legend(svg, z)
}

/// Each zone's ended visits per dwell bin, side by side.
fn dwell_svg(z: &ZonesHistory) -> String {
    let bins = DWELL_BINS_S.len() + 1;
    let peak = z.zones.iter().flat_map(|s| s.dwell_hist.iter().copied()).max().unwrap_or(1).max(1);
    let group = (W - 2.0 * PAD) / bins as f64;
    let bar_w = group / (z.zones.len().max(1) as f64 + 1.0);
    let mut svg = axes("visits per dwell time", peak as f32, "", "");
    for b in 0..bins {
        let label = match DWELL_BINS_S.get(b) {
            Some(&e) if e < 60 => format!("≤{e}s"),
            Some(&e) => format!("≤{}m", e / 60),
            None => format!(">{}m", DWELL_BINS_S[bins - 2] / 60),
        };
        let _ = write!(
            svg,
            r#"<text x="{:.1}" y="{}" font-size="11">{label}</text>"#,
            PAD + group * b as f64 + 4.0,
            H - PAD + 30.0
        );
        for (k, s) in z.zones.iter().enumerate() {
            let v = s.dwell_hist.get(b).copied().unwrap_or(0);
            let h = f64::from(v) / f64::from(peak) * (H - 2.0 * PAD);
            let _ = write!(
                svg,
                r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}"/>"#,
                PAD + group * b as f64 + bar_w * k as f64,
                H - PAD - h,
                bar_w * 0.9,
                h,
                COLOURS[k % COLOURS.len()]
            );
        }
    }
    legend(svg, z)
}

/// Names each zone in its colour right of the plot, and closes the picture.
fn legend(mut svg: String, z: &ZonesHistory) -> String {
    for (k, s) in z.zones.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let _ = write!(
            svg,
            r#"<text x="{}" y="{}" fill="{c}">{}</text>"#,
            W - PAD + 5.0,
            PAD + 16.0 * k as f64,
            escape(&s.zone)
        );
    }
    svg.push_str("</svg>\n");
    svg
}

fn axes(title: &str, peak: f32, left: &str, right: &str) -> String {
    let mut svg = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{}" height="{H}" font-family="sans-serif" font-size="12">"#,
        W + 80.0
    );
    let _ = write!(svg, r#"<text x="{PAD}" y="20" font-size="14">{}</text>"#, escape(title));
    let _ = write!(
        svg,
        r#"<line x1="{PAD}" y1="{b}" x2="{r}" y2="{b}" stroke="black"/><line x1="{PAD}" y1="{PAD}" x2="{PAD}" y2="{b}" stroke="black"/>"#,
        b = H - PAD,
        r = W - PAD
    );
    let _ = write!(svg, r#"<text x="5" y="{}">{peak:.1}</text><text x="5" y="{}">0</text>"#, PAD + 4.0, H - PAD);
    let _ = write!(svg, r#"<text x="{PAD}" y="{}">{left}</text>"#, H - PAD + 16.0);
    let _ = write!(svg, r#"<text x="{}" y="{}" text-anchor="end">{right}</text>"#, W - PAD, H - PAD + 16.0);
    svg
}

fn html(
    site: &Site,
    span: Span,
    stats: &StatsHistory,
    zones: &ZonesHistory,
    pictures: &[(u64, Option<String>, Option<String>)],
) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>Proxemap report: {site} {from} to {to}</title>\
         <style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:4px 8px;text-align:right}}\
         th:first-child,td:first-child{{text-align:left}}img{{max-width:48%;margin:4px}}</style></head><body>\
         <h1>{site}: {from} to {to}</h1><p>{n} minutes of statistics ({secs} s sampled). <a href=\"minutes.csv\">minutes.csv</a></p>",
        site = escape(site.id()),
        from = rfc3339(span.from_ns),
        to = rfc3339(span.to_ns),
        n = stats.minutes.len(),
        secs = zones.seconds,
    );
    h.push_str("<h2>Lines</h2><table><tr><th>line</th><th>entries</th><th>exits</th></tr>");
    for l in &zones.lines {
        let _ = write!(h, "<tr><td>{}</td><td>{}</td><td>{}</td></tr>", escape(&l.line), l.entries, l.exits);
    }
    h.push_str("</table><h2>Zones</h2><table><tr><th>zone</th><th>people (mean)</th><th>peak</th><th>visits</th><th>dwell median s</th><th>dwell p90 s</th></tr>");
    for z in &zones.zones {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{:.1}</td><td>{}</td><td>{}</td><td>{:.0}</td><td>{:.0}</td></tr>",
            escape(&z.zone),
            z.people_mean,
            z.people_peak,
            z.visits,
            z.dwell_median_s,
            z.dwell_p90_s
        );
    }
    h.push_str("</table><h2>Occupancy and dwell</h2><img src=\"occupancy.svg\" alt=\"occupancy\"><img src=\"dwell.svg\" alt=\"dwell\">");
    h.push_str("<h2>Heat and risk by hour</h2>");
    for (hour, heat, risk) in pictures {
        let _ = write!(h, "<h3>{}</h3>", rfc3339(hour * NS));
        for (what, f) in [("heat", heat), ("risk", risk)] {
            match f {
                Some(f) => {
                    let _ = write!(h, "<img src=\"{f}\" alt=\"{what}\">");
                }
                None => {
                    let _ = write!(h, "<p>no {what} stored for this hour</p>");
                }
            }
        }
    }
    h.push_str("</body></html>\n");
    h
}

/// Parses an RFC 3339 instant (`2026-12-15T12:00:00Z`) to nanoseconds since the epoch.
pub fn parse_instant(s: &str) -> anyhow::Result<u64> {
    let t = humantime::parse_rfc3339_weak(s)
        .with_context(|| format!("`{s}` is not an RFC 3339 instant such as 2026-12-15T12:00:00Z"))?;
    let d = t.duration_since(std::time::UNIX_EPOCH).context("before 1970")?;
    Ok(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// `fusion-hub report`: from the store file at `history` (its whole span unless `from` or
/// `to` say otherwise), or from the Zenoh peers `zenoh` reaches (both bounds needed).
pub async fn run(
    site_dir: &Path,
    history: Option<&Path>,
    zenoh: &node::ZenohArgs,
    from: Option<&str>,
    to: Option<&str>,
    out: &Path,
) -> anyhow::Result<Made> {
    let site = Site::load(site_dir)?;
    let (from_ns, to_ns) = (from.map(parse_instant).transpose()?, to.map(parse_instant).transpose()?);
    match history {
        Some(path) => {
            anyhow::ensure!(path.is_file(), "no history store at {}", path.display());
            let store = Store::open(path)?;
            let span = store.span()?.with_context(|| format!("{} holds no minute", path.display()))?;
            let from_ns = from_ns.unwrap_or(span.0 * NS);
            let to_ns = to_ns.unwrap_or((span.1 + 60) * NS);
            make(&site, &Origin::Store(&store), from_ns, to_ns, out).await
        }
        None => {
            let (Some(from_ns), Some(to_ns)) = (from_ns, to_ns) else {
                anyhow::bail!("a report over Zenoh needs --from and --to (or --history FILE)")
            };
            let session = zenoh.open(node::Role::Node).await?;
            let made = make(&site, &Origin::Zenoh(&session), from_ns, to_ns, out).await;
            let _ = session.close().await;
            made
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::history::Closed;
    use crate::stats::Aggregate;

    #[tokio::test]
    async fn a_report_of_two_hours_has_its_pictures_table_and_page() {
        let site = Site::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("site");
        let store = Store::in_memory().expect("store");
        let t0 = 1_800_000_000u64; // on an hour
        let mut records = Vec::new();
        for m in 0..120u64 {
            let agg = Aggregate {
                seconds: 60,
                people_sum: 600,
                people_peak: 12,
                zone_sum: vec![120, 300, 0],
                zone_peak: vec![3, 6, 0],
                zone_dwell: vec![vec![], vec![40, 400], vec![]],
                line_in: vec![1, 0],
                line_out: vec![0, 1],
                ..Default::default()
            };
            let zones = site.config.zones.iter().map(|z| z.id.clone()).collect();
            let lines = site.config.lines.iter().map(|l| l.id.clone()).collect();
            records.push(Closed::Minute { start_s: t0 + m * 60, zones, lines, agg: Box::new(agg) });
        }
        let mut cells = vec![0.0; site.grid.len()];
        cells[500] = 7.0;
        records.push(Closed::Grid { family: Family::Heat, start_s: t0, seconds: 300, cells });
        store.write(&records, site.grid.width as usize, 0).expect("written");
        let out = std::env::temp_dir().join(format!("proxemap-report-{}", std::process::id()));
        let made = make(&site, &Origin::Store(&store), t0 * NS, (t0 + 7200) * NS, &out).await.expect("report");
        assert_eq!((made.minutes, made.hours), (120, 2));
        assert!(made.files.contains(&"heat-2027-01-15T08.png".to_string()), "{:?}", made.files);
        assert!(!made.files.iter().any(|f| f.starts_with("heat-2027-01-15T09")), "no heat stored in the second hour");
        let csv = std::fs::read_to_string(out.join("minutes.csv")).expect("csv");
        assert_eq!(csv.lines().count(), 121);
        assert!(csv.lines().nth(1).expect("a row").starts_with("2027-01-15T08:00:00Z,60,10.000,12,"), "{csv:.300}");
        let page = std::fs::read_to_string(out.join("index.html")).expect("html");
        assert!(page.contains("<td>south-door</td><td>120</td><td>0</td>"), "the door's 120 entries");
        assert!(page.contains("no heat stored for this hour"));
        let svg = std::fs::read_to_string(out.join("occupancy.svg")).expect("svg");
        assert_eq!(svg.matches("<polyline").count(), 3);
        let _ = std::fs::remove_dir_all(&out);
    }
}
