//! Every key expression Proxemap uses, built here and nowhere else.
//!
//! Layout (`<site>` is the site id, `foodcourt` for the demo):
//! - published: `proxemap/<site>/detections/{camera,robot}/<id>`, `proxemap/<site>/robot/<id>/pose`,
//!   `proxemap/<site>/cleaner/<id>/progress`, `proxemap/<site>/alerts`
//! - hub queryables: `proxemap/<site>/heatmap/<window>`, `proxemap/<site>/risk/<window>`,
//!   `proxemap/<site>/stats/<window>`, `proxemap/<site>/tracks`, `proxemap/<site>/plan/<cleaner>`
//! - hub history queryables (Zenoh's `_time` selector parameter picks the range):
//!   `proxemap/<site>/history/{stats,zones,heatmap,risk}`; the hub publishes what it closes
//!   on `proxemap/<site>/history/records` for a head office's storage
//! - every process: queryable `proxemap/<site>/health/<process>` and a liveliness token on
//!   the same key.

use crate::msg::SourceKind;

const ROOT: &str = "proxemap";

/// The hub's process name, the `<process>` of its health key.
pub const HUB_PROCESS: &str = "fusion-hub";

/// `<process>` of an edge camera's health key.
pub fn camera_process(id: &str) -> String {
    format!("edge-camera-{id}")
}

/// `<process>` of a robot agent's health key.
pub fn robot_process(id: &str) -> String {
    format!("robot-agent-{id}")
}

const CLEANER_PREFIX: &str = "cleaner-agent-";

/// `<process>` of a cleaner agent's health key.
pub fn cleaner_process(id: &str) -> String {
    format!("{CLEANER_PREFIX}{id}")
}

/// Payload: `DetectionFrame`, published by the source named in it.
pub fn detections(site: &str, kind: SourceKind, id: &str) -> String {
    format!("{ROOT}/{site}/detections/{}/{id}", kind.as_str())
}

/// Every detection key of a site (subscriber side).
pub fn detections_any(site: &str) -> String {
    format!("{ROOT}/{site}/detections/*/*")
}

/// Splits a detection key into the source kind and id it names.
pub fn parse_detections(site: &str, key: &str) -> Option<(SourceKind, String)> {
    let rest = key.strip_prefix(&format!("{ROOT}/{site}/detections/"))?;
    let (kind, id) = rest.split_once('/')?;
    let kind = match kind {
        "camera" => SourceKind::Camera,
        "robot" => SourceKind::Robot,
        _ => return None,
    };
    crate::valid_id(id).then(|| (kind, id.to_string()))
}

/// Payload: `RobotPose`.
pub fn robot_pose(site: &str, robot: &str) -> String {
    format!("{ROOT}/{site}/robot/{robot}/pose")
}

/// Every robot pose key of a site.
pub fn robot_pose_any(site: &str) -> String {
    format!("{ROOT}/{site}/robot/*/pose")
}

/// Payload: `Progress`.
pub fn progress(site: &str, cleaner: &str) -> String {
    format!("{ROOT}/{site}/cleaner/{cleaner}/progress")
}

/// Every cleaner progress key of a site.
pub fn progress_any(site: &str) -> String {
    format!("{ROOT}/{site}/cleaner/*/progress")
}

/// The cleaner id a progress key names.
pub fn parse_progress(site: &str, key: &str) -> Option<String> {
    let rest = key.strip_prefix(&format!("{ROOT}/{site}/cleaner/"))?;
    let id = rest.strip_suffix("/progress")?;
    crate::valid_id(id).then(|| id.to_string())
}

/// Payload: `Alert`.
pub fn alerts(site: &str) -> String {
    format!("{ROOT}/{site}/alerts")
}

/// Queryable (hub), one reply per alert raised and not yet cleared, payload `Alert`, on
/// `proxemap/<site>/alerts/active/<raised_by>/<id>`; `alerts_active(site, "**")` selects all.
pub fn alerts_active(site: &str, rest: &str) -> String {
    format!("{ROOT}/{site}/alerts/active/{rest}")
}

/// Queryable (hub), read-only, reply payload `CleaningPlan`: the plan last handed to
/// `cleaner` (asking `plan` itself hands out a new lease).
pub fn plan_current(site: &str, cleaner: &str) -> String {
    format!("{ROOT}/{site}/plan/{cleaner}/current")
}

/// Queryable, reply payload `Heatmap`: the person-density map over `window`.
pub fn heatmap(site: &str, window: &str) -> String {
    format!("{ROOT}/{site}/heatmap/{window}")
}

/// Queryable, reply payload `Heatmap`: the risk-density map over `window`.
pub fn risk(site: &str, window: &str) -> String {
    format!("{ROOT}/{site}/risk/{window}")
}

/// Queryable, reply payload `Stats`.
pub fn stats(site: &str, window: &str) -> String {
    format!("{ROOT}/{site}/stats/{window}")
}

/// The history families the hub answers with `_time=[from..to]`: `stats` and `zones`
/// (`StatsHistory`, `ZonesHistory`), `heatmap` and `risk` (`Heatmap` over the range).
pub const HISTORY: [&str; 4] = ["stats", "zones", "heatmap", "risk"];

/// Queryable (hub), reply payload by `what` (one of `HISTORY`); the selector's `_time`
/// parameter (Zenoh's time range syntax) picks the span, the last hour without it.
pub fn history(site: &str, what: &str) -> String {
    format!("{ROOT}/{site}/history/{what}")
}

/// Published by the hub, payload `HistoryRecord`: the history it closed, for a storage
/// (the head-office router's) that answers `history(site, _)` in its stead.
pub fn history_records(site: &str) -> String {
    format!("{ROOT}/{site}/history/records")
}

/// Queryable, reply payload `Tracks`.
pub fn tracks(site: &str) -> String {
    format!("{ROOT}/{site}/tracks")
}

/// Queryable, query payload `PlanRequest`, reply payload `CleaningPlan`; also the key the
/// hub publishes a revised plan on.
pub fn plan(site: &str, cleaner: &str) -> String {
    format!("{ROOT}/{site}/plan/{cleaner}")
}

/// Queryable, reply payload `Health`; also the process's liveliness token.
pub fn health(site: &str, process: &str) -> String {
    format!("{ROOT}/{site}/health/{process}")
}

/// The liveliness selector matching every cleaner agent's token.
pub fn cleaners_alive(site: &str) -> String {
    format!("{ROOT}/{site}/health/{CLEANER_PREFIX}$*")
}

/// The cleaner id a cleaner agent's health or liveliness key names.
pub fn parse_cleaner_alive(site: &str, key: &str) -> Option<String> {
    let rest = key.strip_prefix(&format!("{ROOT}/{site}/health/{CLEANER_PREFIX}"))?;
    (!rest.is_empty() && !rest.contains('/')).then(|| rest.to_string())
}

/// The last chunk of a family key (`heatmap/<window>` gives `<window>`).
pub fn last_chunk(key: &str) -> &str {
    key.rsplit('/').next().unwrap_or(key)
}

/// Everything under a site, for recorders.
pub fn site_all(site: &str) -> String {
    format!("{ROOT}/{site}/**")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_have_the_documented_layout() {
        let cases = [
            (detections("foodcourt", SourceKind::Camera, "cam-1"), "proxemap/foodcourt/detections/camera/cam-1"),
            (detections("foodcourt", SourceKind::Robot, "hsr-1"), "proxemap/foodcourt/detections/robot/hsr-1"),
            (robot_pose("foodcourt", "hsr-1"), "proxemap/foodcourt/robot/hsr-1/pose"),
            (progress("foodcourt", "cleaner-1"), "proxemap/foodcourt/cleaner/cleaner-1/progress"),
            (alerts("foodcourt"), "proxemap/foodcourt/alerts"),
            (heatmap("foodcourt", "all"), "proxemap/foodcourt/heatmap/all"),
            (stats("foodcourt", "10s"), "proxemap/foodcourt/stats/10s"),
            (tracks("foodcourt"), "proxemap/foodcourt/tracks"),
            (history("foodcourt", "stats"), "proxemap/foodcourt/history/stats"),
            (plan("foodcourt", "cleaner-1"), "proxemap/foodcourt/plan/cleaner-1"),
            (plan_current("foodcourt", "cleaner-1"), "proxemap/foodcourt/plan/cleaner-1/current"),
            (alerts_active("foodcourt", "fusion-hub/3"), "proxemap/foodcourt/alerts/active/fusion-hub/3"),
            (health("foodcourt", HUB_PROCESS), "proxemap/foodcourt/health/fusion-hub"),
        ];
        for (got, want) in cases {
            assert_eq!(got, want);
        }
    }

    #[test]
    fn parsers_invert_builders() {
        let k = detections("s", SourceKind::Robot, "r-2");
        assert_eq!(parse_detections("s", &k), Some((SourceKind::Robot, "r-2".into())));
        assert_eq!(parse_detections("s", "proxemap/s/detections/drone/x"), None);
        assert_eq!(parse_detections("t", &k), None);
        assert_eq!(parse_progress("s", &progress("s", "c-1")), Some("c-1".into()));
        // Ids that are not valid ids are no keys of ours, whatever a peer puts there.
        let long = "x".repeat(65);
        for bad in [long.as_str(), "a b", "a*", ""] {
            assert_eq!(parse_detections("s", &format!("proxemap/s/detections/camera/{bad}")), None, "{bad:?}");
            assert_eq!(parse_progress("s", &format!("proxemap/s/cleaner/{bad}/progress")), None, "{bad:?}");
        }
        assert_eq!(parse_cleaner_alive("s", &health("s", &cleaner_process("c-9"))), Some("c-9".into()));
        assert_eq!(parse_cleaner_alive("s", &health("s", HUB_PROCESS)), None);
        // A sub-chunk wildcard: `*` alone would be a literal inside a chunk.
        assert_eq!(cleaners_alive("s"), "proxemap/s/health/cleaner-agent-$*");
        assert_eq!(last_chunk(&heatmap("s", "5s")), "5s");
    }
}
