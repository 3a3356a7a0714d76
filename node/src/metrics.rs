//! Renders a process's `Health` in the Prometheus text exposition format, so that the
//! hub's `/metrics` and every process's health key carry the same counters.

use std::fmt::Write;

use crate::health::{FRAMES_ACCEPTED_PREFIX, FRAMES_IN_PREFIX, LATENCY_BUCKET_PREFIX, LATENCY_COUNT, LATENCY_SUM_US};

/// `h` as Prometheus text: frames in (total and by source), frames out, drops, rejects by
/// reason, the latency histogram, uptime, and every other counter as `proxemap_<name>`.
pub fn prometheus_text(h: &proto::Health) -> String {
    let p = label(&h.process);
    let mut out = String::new();
    let mut metric = |name: &str, kind: &str, help: &str, rows: &[(String, String)]| {
        let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
        for (labels, value) in rows {
            let _ = writeln!(out, "{name}{{{labels}}} {value}");
        }
    };
    let one = |v: String| vec![(format!("process=\"{p}\""), v)];
    metric("proxemap_frames_in_total", "counter", "Frames received.", &one(h.frames_in.to_string()));
    let by_source: Vec<(String, String)> = h
        .counters
        .iter()
        .filter_map(|(k, v)| {
            let source = k.strip_prefix(FRAMES_IN_PREFIX)?;
            Some((format!("process=\"{p}\",source=\"{}\"", label(source)), v.to_string()))
        })
        .collect();
    metric("proxemap_frames_in_by_source_total", "counter", "Frames received, by source.", &by_source);
    let accepted: Vec<(String, String)> = h
        .counters
        .iter()
        .filter_map(|(k, v)| {
            let source = k.strip_prefix(FRAMES_ACCEPTED_PREFIX)?;
            Some((format!("process=\"{p}\",source=\"{}\"", label(source)), v.to_string()))
        })
        .collect();
    if !accepted.is_empty() {
        metric("proxemap_frames_accepted_by_source_total", "counter", "Frames accepted, by source.", &accepted);
    }
    metric("proxemap_frames_out_total", "counter", "Frames sent.", &one(h.frames_out.to_string()));
    metric("proxemap_drops_total", "counter", "Inputs or outputs dropped.", &one(h.drops.to_string()));
    let rejected: Vec<(String, String)> = h
        .rejected
        .iter()
        .map(|(reason, v)| (format!("process=\"{p}\",reason=\"{}\"", label(reason)), v.to_string()))
        .collect();
    metric("proxemap_rejected_total", "counter", "Rejected inputs, by reason.", &rejected);
    let count = h.counters.get(LATENCY_COUNT).copied().unwrap_or(0);
    let mut hist: Vec<(String, String)> = crate::LATENCY_BUCKETS_MS
        .iter()
        .map(|b| {
            let n = h.counters.get(&format!("{LATENCY_BUCKET_PREFIX}{b}")).copied().unwrap_or(0);
            (format!("process=\"{p}\",le=\"{}\"", *b as f64 / 1e3), n.to_string())
        })
        .collect();
    hist.push((format!("process=\"{p}\",le=\"+Inf\""), count.to_string()));
    let _ = writeln!(
        out,
        "# HELP proxemap_latency_seconds Stamp-to-arrival latency of frames (hub), or per-frame work (sources).\n\
         # TYPE proxemap_latency_seconds histogram"
    );
    for (labels, v) in &hist {
        let _ = writeln!(out, "proxemap_latency_seconds_bucket{{{labels}}} {v}");
    }
    let sum_s = h.counters.get(LATENCY_SUM_US).copied().unwrap_or(0) as f64 / 1e6;
    let _ = writeln!(out, "proxemap_latency_seconds_sum{{process=\"{p}\"}} {sum_s}");
    let _ = writeln!(out, "proxemap_latency_seconds_count{{process=\"{p}\"}} {count}");
    let _ = writeln!(
        out,
        "# HELP proxemap_uptime_seconds Seconds since the process started.\n# TYPE proxemap_uptime_seconds gauge\n\
         proxemap_uptime_seconds{{process=\"{p}\"}} {}",
        h.uptime_s
    );
    for (k, v) in &h.counters {
        if k.starts_with(FRAMES_IN_PREFIX) || k.starts_with(FRAMES_ACCEPTED_PREFIX) || k.starts_with("latency_") {
            continue;
        }
        let name = format!("proxemap_{}", metric_name(k));
        let _ = writeln!(out, "# TYPE {name} untyped\n{name}{{process=\"{p}\"}} {v}");
    }
    out
}

/// A Prometheus label value: backslash, quote and newline escaped.
pub(crate) fn label(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

/// A Prometheus metric name part: anything outside `[a-zA-Z0-9_]` becomes `_`.
fn metric_name(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect()
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    #[test]
    fn health_renders_as_prometheus_text() {
        let h = crate::Health::new("fusion-hub");
        h.frame_in_from("camera/cam-1");
        h.frame_in_from("camera/cam-1");
        h.frame_in_from("robot/hsr-1");
        h.reject("malformed_json");
        h.dropped(2);
        h.latency(Duration::from_millis(3));
        h.latency(Duration::from_millis(700));
        h.set("people_now", 4);
        let text = prometheus_text(&h.snapshot());
        let want = [
            "proxemap_frames_in_total{process=\"fusion-hub\"} 3",
            "proxemap_frames_in_by_source_total{process=\"fusion-hub\",source=\"camera/cam-1\"} 2",
            "proxemap_frames_in_by_source_total{process=\"fusion-hub\",source=\"robot/hsr-1\"} 1",
            "proxemap_rejected_total{process=\"fusion-hub\",reason=\"malformed_json\"} 1",
            "proxemap_drops_total{process=\"fusion-hub\"} 2",
            "proxemap_latency_seconds_bucket{process=\"fusion-hub\",le=\"0.002\"} 0",
            "proxemap_latency_seconds_bucket{process=\"fusion-hub\",le=\"0.005\"} 1",
            "proxemap_latency_seconds_bucket{process=\"fusion-hub\",le=\"1\"} 2",
            "proxemap_latency_seconds_bucket{process=\"fusion-hub\",le=\"+Inf\"} 2",
            "proxemap_latency_seconds_sum{process=\"fusion-hub\"} 0.703",
            "proxemap_latency_seconds_count{process=\"fusion-hub\"} 2",
            "proxemap_people_now{process=\"fusion-hub\"} 4",
        ];
        for line in want {
            assert!(text.lines().any(|l| l == line), "missing {line:?} in\n{text}");
        }
        assert_eq!(label("a\"b\\c"), "a\\\"b\\\\c");
    }
}
