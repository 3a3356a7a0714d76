//! The state file: the plan being carried out, where in it the cleaner is, and the
//! progress not yet sent, so a restarted cleaner resumes its plan. Written atomically
//! (a temporary file renamed over it) at every progress report.

use std::path::Path;

use anyhow::Context;

use crate::exec::Run;
use crate::outbox::Outbox;

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Saved {
    pub site: String,
    pub cleaner: String,
    /// Wall time of writing, Unix nanoseconds.
    pub saved_ns: u64,
    pub pos_map_m: [f64; 2],
    pub seq: u64,
    pub run: Option<Run>,
    pub outbox: Outbox,
}

pub fn save(path: &Path, s: &Saved) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec(s)?).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(())
}

/// The saved state, if there is one for this site and cleaner no older than `max_age_s`.
/// A file that cannot be read is an error for the caller to report; it is not used.
pub fn load(path: &Path, site: &str, cleaner: &str, now_ns: u64, max_age_s: f64) -> anyhow::Result<Option<Saved>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let s: Saved = serde_json::from_slice(&bytes).with_context(|| format!("parsing {}", path.display()))?;
    let fresh = now_ns.saturating_sub(s.saved_ns) as f64 / 1e9 <= max_age_s;
    let valid = s.run.as_ref().is_none_or(|r| r.next <= r.plan.steps.len() && r.done_s.len() == r.plan.steps.len());
    anyhow::ensure!(valid, "{}: the saved plan is inconsistent", path.display());
    Ok((s.site == site && s.cleaner == cleaner && fresh).then_some(s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trips_and_stale_or_foreign_files_are_ignored() {
        let dir = std::env::temp_dir().join(format!("cleaner-state-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("c.json");
        let s = Saved {
            site: "foodcourt".into(),
            cleaner: "c".into(),
            saved_ns: 100_000_000_000,
            pos_map_m: [1.0, 2.0],
            seq: 42,
            run: None,
            outbox: Outbox::default(),
        };
        save(&path, &s).expect("save");
        // (site, cleaner, now, max age, resumed)
        let cases = [
            ("foodcourt", "c", 101_000_000_000, 60.0, true),
            ("foodcourt", "c", 200_000_000_000, 60.0, false),
            ("other", "c", 101_000_000_000, 60.0, false),
            ("foodcourt", "d", 101_000_000_000, 60.0, false),
        ];
        for (site, cleaner, now, age, want) in cases {
            let got = load(&path, site, cleaner, now, age).expect("readable");
            assert_eq!(got.is_some(), want, "{site} {cleaner} {now}");
        }
        assert_eq!(load(&path, "foodcourt", "c", 101_000_000_000, 60.0).expect("ok").map(|s| s.seq), Some(42));
        std::fs::write(&path, b"{not json").expect("write");
        assert!(load(&path, "foodcourt", "c", 0, 60.0).is_err());
        assert!(load(&dir.join("missing.json"), "foodcourt", "c", 0, 60.0).expect("ok").is_none());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_state_file_from_before_hub_epochs_still_resumes() {
        let dir = std::env::temp_dir().join(format!("cleaner-state-old-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("c.json");
        let plan = proto::CleaningPlan {
            version: proto::VERSION,
            plan_id: 12,
            hub_epoch: 4242,
            cleaner: "c".into(),
            stamp_ns: 0,
            lease_until_ns: 0,
            resolution_m: 0.1,
            steps: vec![proto::PlanStep { cell: [1, 0], pos_map_m: [0.15, 0.05], dwell_s: 0.2, speed_mps: 0.5 }],
            tool: None,
            targets: vec![],
        };
        let run = Run::new(plan, &planner::DoseModel::default(), [0.05, 0.05]);
        let s = Saved {
            site: "foodcourt".into(),
            cleaner: "c".into(),
            saved_ns: 100_000_000_000,
            pos_map_m: [1.0, 2.0],
            seq: 42,
            run: Some(run),
            outbox: Outbox::default(),
        };
        // The file as a cleaner wrote it before plans carried their hub's epoch.
        let json = String::from_utf8(serde_json::to_vec(&s).expect("json")).expect("utf-8");
        let old = json.replace(r#""hub_epoch":4242,"#, "");
        assert_ne!(old, json);
        std::fs::write(&path, old).expect("write");
        let back = load(&path, "foodcourt", "c", 101_000_000_000, 60.0).expect("readable").expect("resumed");
        let plan = back.run.expect("the plan").plan;
        assert_eq!((plan.plan_id, plan.hub_epoch, back.seq), (12, 0, 42));
        std::fs::remove_dir_all(&dir).ok();
    }
}
