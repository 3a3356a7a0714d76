//! The `crowd-sim` command: run a site's crowd as fast as possible and write the truth.

use std::io::Write;
use std::path::PathBuf;

use serde::Serialize;
use site::Site;

use crate::scenario::Scenario;
use crate::world::{World, DT_S};

/// What `run` does.
#[derive(Debug, Clone)]
pub struct RunConfig {
    pub site_dir: PathBuf,
    pub minutes: f64,
    /// `None`: the site's `[sim] seed`.
    pub seed: Option<u64>,
    pub scenario: Scenario,
    /// Where to write `truth.json`; `None` writes nothing.
    pub out_dir: Option<PathBuf>,
}

/// A finished run's totals.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub minutes: f64,
    pub people_total: u64,
    /// Most people present at once.
    pub peak: usize,
    /// People present, averaged over all steps.
    pub mean_present: f64,
}

/// A refused run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Site(#[from] site::SiteError),
    #[error("minutes must be a non-negative number, not {0}")]
    Minutes(f64),
    #[error("{path}: cannot write: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    #[error("cannot write the report: {0}")]
    Report(std::io::Error),
}

#[derive(Serialize)]
struct Truth<'a> {
    #[serde(flatten)]
    summary: &'a Summary,
    density: DensityJson<'a>,
}

#[derive(Serialize)]
struct DensityJson<'a> {
    origin_m: [f64; 2],
    resolution_m: f64,
    width: u32,
    height: u32,
    cells: &'a [f32],
}

/// Runs the simulation, writing one line per simulated minute to `report`, then writes
/// `out_dir/truth.json` if asked to.
pub fn run(config: &RunConfig, report: &mut dyn Write) -> Result<Summary, RunError> {
    if !(config.minutes.is_finite() && config.minutes >= 0.0) {
        return Err(RunError::Minutes(config.minutes));
    }
    let site = Site::load(&config.site_dir)?;
    let seed = config.seed.unwrap_or(site.config.sim.seed);
    let mut world = World::new(&site, config.scenario.clone(), seed);
    let steps = (config.minutes * 60.0 / DT_S - 1e-9).ceil().max(0.0) as u64;
    let steps_per_min = (60.0 / DT_S).round() as u64;
    let (mut peak, mut present_sum) = (0usize, 0u64);
    let bar = progress_bar::bar(Some(steps), "crowd-sim");
    for k in 1..=steps {
        bar.inc(1);
        world.step();
        let n = world.people().len();
        peak = peak.max(n);
        present_sum += n as u64;
        if k % steps_per_min == 0 {
            let c = world.census();
            writeln!(
                report,
                "minute {:>3}: present {:>2}  seated {:>2}  queueing {:>2}  walking {:>2}",
                k / steps_per_min,
                c.present,
                c.seated,
                c.queueing,
                c.walking
            )
            .map_err(RunError::Report)?;
        }
    }
    bar.finish_and_clear();
    let summary = Summary {
        minutes: config.minutes,
        people_total: world.people_total(),
        peak,
        mean_present: if steps > 0 { present_sum as f64 / steps as f64 } else { 0.0 },
    };
    writeln!(
        report,
        "total {} people, peak {}, mean present {:.1}",
        summary.people_total, summary.peak, summary.mean_present
    )
    .map_err(RunError::Report)?;
    if let Some(dir) = &config.out_dir {
        let path = dir.join("truth.json");
        let g = world.grid();
        let truth = Truth {
            summary: &summary,
            density: DensityJson {
                origin_m: g.origin_m,
                resolution_m: g.resolution_m,
                width: g.width,
                height: g.height,
                cells: world.truth_density(),
            },
        };
        let write = |source| RunError::Write { path: path.clone(), source };
        std::fs::create_dir_all(dir).map_err(write)?;
        let json = serde_json::to_vec(&truth).map_err(|e| write(e.into()))?;
        std::fs::write(&path, json).map_err(write)?;
        writeln!(report, "wrote {}", path.display()).map_err(RunError::Report)?;
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_run_writes_truth_json() {
        let out = std::env::temp_dir().join(format!("crowd-sim-run-{}", std::process::id()));
        let config = RunConfig {
            site_dir: crate::tests::foodcourt_dir(),
            minutes: 2.0,
            seed: Some(5),
            scenario: Scenario::Crowd,
            out_dir: Some(out.clone()),
        };
        let mut report = Vec::new();
        let summary = run(&config, &mut report).expect("runs");
        let text = String::from_utf8(report).expect("utf-8");
        assert_eq!(text.lines().filter(|l| l.starts_with("minute")).count(), 2, "{text}");
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("truth.json")).expect("written")).expect("json");
        assert_eq!(json["minutes"], 2.0);
        assert_eq!(json["people_total"], summary.people_total);
        assert_eq!(json["density"]["width"], 160);
        assert_eq!(json["density"]["resolution_m"], 0.1);
        let cells = json["density"]["cells"].as_array().expect("cells");
        assert_eq!(cells.len(), 160 * 125);
        assert!(summary.people_total > 5 && summary.peak > 0, "{summary:?}");
        std::fs::remove_dir_all(&out).ok();
        let bad = RunConfig { minutes: -1.0, ..config };
        assert!(matches!(run(&bad, &mut Vec::new()), Err(RunError::Minutes(_))));
    }
}
