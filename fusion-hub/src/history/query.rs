//! History answers: a selector's `_time` range read from the store into the wire types.
//! Pure functions of the store, so a test reads what the queryables answer.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use zenoh::query::{TimeBound, TimeRange};

use super::store::{GridSum, Skipped, Store, StoredMinute};
use super::Closed;
use crate::flows::{histogram, quantile};
use crate::state::Family;
use crate::stats::{Aggregate, Sums};

const NS: u64 = 1_000_000_000;
/// The span asked for when a selector names no `_time`: the last hour.
pub const DEFAULT_SPAN: &str = "[now(-1h)..now()]";
/// The longest range one query may read: more is refused, not cut, so an answer is never
/// silently partial.
pub const MAX_SPAN_S: u64 = 400 * 86_400;

/// A half-open range of hub time, nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    pub from_ns: u64,
    pub to_ns: u64,
}

impl Span {
    /// Seconds `[from, to)` holding every whole second the span touches.
    fn seconds(&self) -> (u64, u64) {
        (self.from_ns / NS, self.to_ns.div_ceil(NS))
    }

    /// Starts of the records of length `len_s` that overlap the span: `[from, to)`.
    pub fn starts(&self, len_s: u64) -> (u64, u64) {
        let (a, b) = self.seconds();
        (a - a % len_s, b)
    }
}

fn ns_of(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Reads Zenoh's `_time` parameter (`None`: the last hour), resolving `now(...)` at the hub
/// clock's `now_ns` (on a replay, the replayed time). An open start is the epoch, an open
/// end now.
pub fn span(param: Option<&str>, now_ns: u64) -> Result<Span, String> {
    let text = param.unwrap_or(DEFAULT_SPAN);
    let range: TimeRange = text.parse().map_err(|e: <TimeRange as std::str::FromStr>::Err| {
        // Zenoh's message ends with where in its source it was raised: not the user's business.
        let why = e.to_string();
        let why = why.split(" at /").next().unwrap_or_default().to_string();
        format!("_time={text}: {why} (want e.g. [now(-2h)..now()] or [2026-12-15T12:00:00Z..2026-12-15T13:00:00Z])")
    })?;
    let now = UNIX_EPOCH + Duration::from_nanos(now_ns);
    let r = range.resolve_at(now);
    let from_ns = match r.start {
        TimeBound::Inclusive(t) => ns_of(t),
        TimeBound::Exclusive(t) => ns_of(t).saturating_add(1),
        TimeBound::Unbounded => 0,
    };
    let to_ns = match r.end {
        TimeBound::Inclusive(t) => ns_of(t).saturating_add(1),
        TimeBound::Exclusive(t) => ns_of(t),
        TimeBound::Unbounded => now_ns.saturating_add(1),
    };
    if to_ns <= from_ns {
        return Err(format!("_time={text}: the range is empty (its end is not after its start)"));
    }
    if param.is_some() && r.start != TimeBound::Unbounded && (to_ns - from_ns) / NS > MAX_SPAN_S {
        return Err(format!("_time={text}: longer than {} days", MAX_SPAN_S / 86_400));
    }
    Ok(Span { from_ns, to_ns })
}

/// RFC 3339, to the second, UTC.
pub fn rfc3339(ns: u64) -> String {
    humantime::format_rfc3339_seconds(UNIX_EPOCH + Duration::from_nanos(ns)).to_string()
}

fn mean(sum: u64, seconds: u64) -> f32 {
    if seconds == 0 {
        0.0
    } else {
        (sum as f64 / seconds as f64) as f32
    }
}

/// One stored minute on the wire.
pub fn minute_stats(start_s: u64, m: &StoredMinute) -> proto::MinuteStats {
    let a = &m.agg;
    let s = u64::from(a.seconds);
    proto::MinuteStats {
        start_ns: start_s * NS,
        seconds: a.seconds,
        people_mean: mean(a.people_sum, s),
        people_peak: a.people_peak,
        mask_share: a.mask_share(),
        posture_share: a.posture_share(),
        groups_mean: mean(a.groups_sum, s),
        group_size_max: a.max_group,
        violations_mean: mean(a.violations_sum, s),
        zones: m
            .zones
            .iter()
            .enumerate()
            .map(|(k, z)| proto::ZoneMinute {
                zone: z.clone(),
                people_mean: mean(a.zone_sum.get(k).copied().unwrap_or(0), s),
                people_peak: a.zone_peak.get(k).copied().unwrap_or(0),
                visits: a.dwell(k).len() as u32,
                dwell_median_s: quantile(a.dwell(k), 0.5),
                dwell_p90_s: quantile(a.dwell(k), 0.9),
            })
            .collect(),
        lines: a.line_stats(&m.lines),
    }
}

/// The stored minutes starting in `[a, b)` with the unwritten ones added.
fn minutes_with(
    store: &Store,
    a: u64,
    b: u64,
    unwritten: &[Closed],
) -> anyhow::Result<(Vec<(u64, StoredMinute)>, Skipped)> {
    let (mut rows, skipped) = store.minutes(a, b)?;
    for c in unwritten {
        let Closed::Minute { start_s, zones, lines, agg } = c else { continue };
        if !(a..b).contains(start_s) {
            continue;
        }
        let m = StoredMinute { zones: zones.clone(), lines: lines.clone(), agg: (**agg).clone() };
        match rows.binary_search_by_key(start_s, |(k, _)| *k) {
            Ok(at) => rows[at].1.merge(&m),
            Err(at) => rows.insert(at, (*start_s, m)),
        }
    }
    Ok((rows, skipped))
}

/// The minutes overlapping `span`, stored or `unwritten`.
pub fn stats(
    store: &Store,
    site: &str,
    span: Span,
    unwritten: &[Closed],
) -> anyhow::Result<(proto::StatsHistory, Skipped)> {
    let (a, b) = span.starts(60);
    let (rows, skipped) = minutes_with(store, a, b, unwritten)?;
    let minutes = rows.iter().map(|(start, m)| minute_stats(*start, m)).collect();
    let h = proto::StatsHistory {
        version: proto::VERSION,
        site: site.to_string(),
        from_ns: span.from_ns,
        to_ns: span.to_ns,
        minutes,
    };
    Ok((h, skipped))
}

/// Each zone's occupancy per minute over `span` and over the whole span with the visits
/// that ended in it, and each line's crossings per minute and in all.
pub fn zones(
    store: &Store,
    site: &str,
    span: Span,
    unwritten: &[Closed],
) -> anyhow::Result<(proto::ZonesHistory, Skipped)> {
    let (a, b) = span.starts(60);
    let (rows, skipped) = minutes_with(store, a, b, unwritten)?;
    // The range as one minute: zones and lines by name, everything summed.
    let mut all = StoredMinute { zones: vec![], lines: vec![], agg: Aggregate::default() };
    let mut zones: Vec<proto::ZoneSeries> = Vec::new();
    let mut lines: Vec<proto::LineSeries> = Vec::new();
    for (start, m) in &rows {
        all.merge(m);
        let secs = u64::from(m.agg.seconds);
        for (k, z) in m.zones.iter().enumerate() {
            let series = match zones.iter().position(|s| &s.zone == z) {
                Some(at) => &mut zones[at],
                None => {
                    zones.push(proto::ZoneSeries {
                        zone: z.clone(),
                        people_mean: 0.0,
                        people_peak: 0,
                        visits: 0,
                        dwell_median_s: 0.0,
                        dwell_p90_s: 0.0,
                        dwell_hist: vec![],
                        minutes: vec![],
                    });
                    zones.last_mut().expect("just pushed")
                }
            };
            series.minutes.push(proto::ZonePoint {
                start_ns: start * NS,
                people_mean: mean(m.agg.zone_sum.get(k).copied().unwrap_or(0), secs),
                people_peak: m.agg.zone_peak.get(k).copied().unwrap_or(0),
            });
        }
        for (k, l) in m.lines.iter().enumerate() {
            let series = match lines.iter().position(|s| &s.line == l) {
                Some(at) => &mut lines[at],
                None => {
                    lines.push(proto::LineSeries { line: l.clone(), entries: 0, exits: 0, minutes: vec![] });
                    lines.last_mut().expect("just pushed")
                }
            };
            series.minutes.push(proto::LinePoint {
                start_ns: start * NS,
                entries: m.agg.line_in.get(k).copied().unwrap_or(0) as u32,
                exits: m.agg.line_out.get(k).copied().unwrap_or(0) as u32,
            });
        }
    }
    let seconds = u64::from(all.agg.seconds);
    for z in &mut zones {
        let k = all.zones.iter().position(|x| x == &z.zone).unwrap_or(usize::MAX);
        let d = all.agg.dwell(k);
        z.people_mean = mean(all.agg.zone_sum.get(k).copied().unwrap_or(0), seconds);
        z.people_peak = all.agg.zone_peak.get(k).copied().unwrap_or(0);
        (z.visits, z.dwell_median_s, z.dwell_p90_s, z.dwell_hist) =
            (d.len() as u32, quantile(d, 0.5), quantile(d, 0.9), histogram(d));
    }
    for l in &mut lines {
        let k = all.lines.iter().position(|x| x == &l.line).unwrap_or(usize::MAX);
        l.entries = all.agg.line_in.get(k).copied().unwrap_or(0) as u32;
        l.exits = all.agg.line_out.get(k).copied().unwrap_or(0) as u32;
    }
    let h = proto::ZonesHistory {
        version: proto::VERSION,
        site: site.to_string(),
        from_ns: span.from_ns,
        to_ns: span.to_ns,
        seconds,
        zones,
        lines,
    };
    Ok((h, skipped))
}

/// A grid family over `span` on `geom`: heat summed over the steps, risk averaged per
/// second (as the live windows answer them). The window names the steps' own span.
pub fn grid(
    store: &Store,
    family: Family,
    span: Span,
    geom: &site::GridGeometry,
    step_s: u64,
    unwritten: &[Closed],
) -> anyhow::Result<(Option<proto::Heatmap>, Skipped)> {
    let (a, b) = span.starts(step_s);
    let (mut sum, skipped) = store.grid(family, a, b, geom.len(), step_s)?;
    for c in unwritten {
        let Closed::Grid { family: f, start_s, seconds, cells } = c else { continue };
        if *f != family || !(a..b).contains(start_s) || cells.len() != geom.len() {
            continue;
        }
        let g = sum.get_or_insert_with(|| GridSum {
            cells: vec![0.0; cells.len()],
            seconds: 0,
            steps: 0,
            from_s: *start_s,
            to_s: *start_s,
        });
        g.cells.iter_mut().zip(cells).for_each(|(x, v)| *x += v);
        g.seconds += u64::from(*seconds);
        g.steps += 1;
        g.from_s = g.from_s.min(*start_s);
        g.to_s = g.to_s.max(start_s + step_s);
    }
    let map = sum.map(|mut g| {
        if family == Family::Risk {
            let s = g.seconds.max(1) as f32;
            g.cells.iter_mut().for_each(|c| *c /= s);
        }
        proto::Heatmap {
            version: proto::VERSION,
            window: format!("{}..{}", rfc3339(g.from_s * NS), rfc3339(g.to_s * NS)),
            stamp_ns: g.to_s * NS,
            origin_m: geom.origin_m,
            resolution_m: geom.resolution_m,
            width: geom.width,
            height: geom.height,
            cells: g.cells,
        }
    });
    Ok((map, skipped))
}

#[cfg(test)]
mod tests {
    use super::*;

    const T0: u64 = 1_765_800_000 * NS; // 2025-12-15T12:00:00Z

    #[test]
    fn time_ranges_resolve_at_the_hub_clock_with_their_bounds() {
        let s = span(Some("[now(-2h)..now()]"), T0).expect("parses");
        assert_eq!(s, Span { from_ns: T0 - 7200 * NS, to_ns: T0 + 1 });
        let s = span(Some("[2025-12-15T11:00:00Z..2025-12-15T12:00:00Z["), T0).expect("parses");
        assert_eq!(s, Span { from_ns: T0 - 3600 * NS, to_ns: T0 });
        assert_eq!(s.starts(300), (1_765_796_400, 1_765_800_000));
        let s = span(None, T0).expect("the default");
        assert_eq!(s.from_ns, T0 - 3600 * NS);
        let s = span(Some("[..]"), T0).expect("unbounded");
        assert_eq!((s.from_ns, s.to_ns), (0, T0 + 1));
        assert!(span(Some("[now()..now(-1h)]"), T0).unwrap_err().contains("empty"));
        assert!(span(Some("yesterday"), T0).is_err());
        assert!(span(Some("[now(-1000d)..now()]"), T0).unwrap_err().contains("longer than"));
        assert_eq!(rfc3339(T0), "2025-12-15T12:00:00Z");
    }
}
