//! Checks of the hub's windows and alert rules against the rest of `site.toml`: a rule
//! naming a family, window or zone that does not exist would be skipped every second
//! without a word, so it is refused at load, at the line of the value it is about.

use std::collections::HashSet;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use crate::{SiteConfig, SiteError};

/// The map families an alert rule can watch.
const ALERT_FAMILIES: [&str; 2] = ["heatmap", "risk"];

/// The same file read again for where its values are (the schema itself was checked by
/// the strict parse before this one; unknown keys are ignored here).
#[derive(Deserialize)]
struct Located {
    #[serde(default)]
    hub: Option<LocatedHub>,
    #[serde(default)]
    zones: Vec<LocatedZone>,
    #[serde(default)]
    alerts: Vec<LocatedRule>,
}

#[derive(Deserialize)]
struct LocatedHub {
    #[serde(default)]
    windows_s: Option<Vec<Spanned<u32>>>,
}

#[derive(Deserialize)]
struct LocatedZone {
    id: Spanned<String>,
}

#[derive(Deserialize)]
struct LocatedRule {
    family: Spanned<String>,
    window: Spanned<String>,
    #[serde(default)]
    zone: Option<Spanned<String>>,
    raise: Spanned<f64>,
    #[serde(default)]
    hold_s: Option<Spanned<f64>>,
}

/// The names of the windows a hub on `config` keeps: each of `windows_s` as `<n>s`, and `all`.
fn window_names(config: &SiteConfig) -> Vec<String> {
    config.hub.windows_s.iter().map(|s| format!("{s}s")).chain(["all".to_string()]).collect()
}

/// Refuses windows of no length or named twice, duplicate zone ids, and alert rules whose
/// family, window or zone does not exist, whose `raise` is not above `clear`, or whose
/// `hold_s` is negative.
pub(crate) fn check(config: &SiteConfig, text: &str, file: &Path) -> Result<(), SiteError> {
    let located: Located = toml::from_str(text)
        .map_err(|e| SiteError::Whole { file: file.to_path_buf(), message: e.message().to_string() })?;
    let at = |start: usize, message: String| SiteError::At {
        file: file.to_path_buf(),
        line: crate::line_at(text, start),
        message,
    };
    let mut seen = HashSet::new();
    for w in located.hub.and_then(|h| h.windows_s).unwrap_or_default() {
        let s = *w.get_ref();
        if s == 0 {
            return Err(at(w.span().start, "windows_s holds 0 (a window needs at least 1 s)".into()));
        }
        if !seen.insert(s) {
            return Err(at(w.span().start, format!("windows_s names {s} twice")));
        }
    }
    if let Some(why) = config.history.problem() {
        return Err(SiteError::Whole { file: file.to_path_buf(), message: why });
    }
    let mut lines = HashSet::new();
    for l in &config.lines {
        if !proto::valid_id(&l.id) || !lines.insert(l.id.as_str()) {
            let message = format!("line id `{}` is named twice or is not 1-64 of [A-Za-z0-9_.-]", l.id);
            return Err(SiteError::Whole { file: file.to_path_buf(), message });
        }
        if let Some(why) = l.problem() {
            return Err(SiteError::Whole { file: file.to_path_buf(), message: why });
        }
    }
    let mut zones = HashSet::new();
    for z in &located.zones {
        if !zones.insert(z.id.get_ref().as_str()) {
            return Err(at(z.id.span().start, format!("duplicate zone id `{}`", z.id.get_ref())));
        }
    }
    let windows = window_names(config);
    for (rule, r) in located.alerts.iter().zip(&config.alerts) {
        if !ALERT_FAMILIES.contains(&r.family.as_str()) {
            let want = ALERT_FAMILIES.join(" or ");
            return Err(at(rule.family.span().start, format!("alert family `{}` (want {want})", r.family)));
        }
        if !windows.contains(&r.window) {
            let want = windows.join(", ");
            return Err(at(rule.window.span().start, format!("alert window `{}` is not one of {want}", r.window)));
        }
        if let (Some(z), Some(span)) = (&r.zone, &rule.zone) {
            if !zones.contains(z.as_str()) {
                return Err(at(span.span().start, format!("alert zone `{z}` is not a zone of this file")));
            }
        }
        if !(r.raise.is_finite() && r.clear.is_finite() && r.raise > r.clear) {
            let message = format!("alert raise = {} must be above clear = {} (both finite)", r.raise, r.clear);
            return Err(at(rule.raise.span().start, message));
        }
        if !(r.hold_s.is_finite() && r.hold_s >= 0.0) {
            let start = rule.hold_s.as_ref().map_or(rule.raise.span().start, |h| h.span().start);
            return Err(at(start, format!("alert hold_s = {} (want 0 s or more)", r.hold_s)));
        }
    }
    Ok(())
}
