//! `history-bench`: how large a month of the food court's history is, and how fast it is
//! read back (issue 20's goals: a day of per-minute statistics in under 200 ms, the heat
//! over any past hour in under 500 ms, 30 days under 200 MB).
//!
//! One busy hour is simulated (the crowd simulator's truth fed to a real `HubState` on the
//! source clock, so its minutes and grid steps are what the hub's history recorder makes),
//! then written into a real store as every opening hour of `days` days; the other hours
//! hold the minutes and grid steps of an empty floor, as a hub running all night writes
//! them. Then the store's file size, and the median time of `reads` reads of one day's
//! statistics and of one hour's heat and risk.

use std::path::Path;
use std::time::Instant;

use fusion_hub::history::{query, store::Store, Closed};
use fusion_hub::state::{Family, HubState};
use fusion_hub::ClockMode;
use proto::SourceKind;
use site::Site;

const NS: u64 = 1_000_000_000;
/// 2027-01-15T00:00:00Z, where the month starts.
const DAY0_S: u64 = 1_800_000_000 - 1_800_000_000 % 86_400;

#[derive(Debug, Clone, serde::Serialize)]
pub struct Report {
    pub days: u32,
    pub open_hours: u32,
    pub people_mean_busy_hour: f32,
    pub minutes_stored: u64,
    pub grid_steps_stored: u64,
    pub store_mb: f64,
    pub write_s: f64,
    pub day_stats_ms: f64,
    pub hour_heat_ms: f64,
    pub hour_risk_ms: f64,
    pub busy_step_bytes: f64,
}

/// One simulated busy hour's closed history records, starting at second 0.
fn busy_hour(site: &Site, seed: u64) -> anyhow::Result<(Vec<Closed>, f32)> {
    let mut world = crowd_sim::World::new(site, crowd_sim::Scenario::parse("crowd")?, seed);
    // The truth is a source no site file names.
    let mut truth_site = site.clone();
    truth_site.config.hub.accept_unknown_sources = true;
    let mut hub = HubState::new(&truth_site, ClockMode::Source);
    // Warm up 20 minutes so the floor is as full as it gets, then record an hour (and a
    // few seconds more, so the last grid step closes).
    let (warm, hour) = (20 * 600u64, 60 * 600u64);
    let mut records = Vec::new();
    let bar = progress_bar::bar(Some(warm + hour + 20), "busy hour");
    for n in 1..=warm + hour + 20 {
        bar.inc(1);
        let t = n as f64 * 0.1;
        world.advance_to(t);
        let f = accuracy::frame(SourceKind::Camera, "truth", n, t, accuracy::truth_people(&world));
        let src = f.source.clone();
        hub.ingest(&f, &src, 0).map_err(|e| anyhow::anyhow!("truth frame refused: {e}"))?;
        records.extend(hub.history.take());
    }
    bar.finish_and_clear();
    // The hour after the warm-up (on a grid step: the simulated clock starts on one),
    // shifted to start at second 0.
    let start = accuracy::EPOCH_S + warm / 10;
    let mut out = Vec::new();
    let mut people = (0u64, 0u64);
    for mut r in records {
        let s = r.start_s();
        if s < start || s >= start + 3600 {
            continue;
        }
        match &mut r {
            Closed::Minute { start_s, agg, .. } => {
                *start_s -= start;
                people = (people.0 + agg.people_sum, people.1 + u64::from(agg.seconds));
            }
            Closed::Grid { start_s, .. } => *start_s -= start,
        }
        out.push(r);
    }
    let steps = out.iter().filter(|r| matches!(r, Closed::Grid { .. })).count() as u64;
    let want = 2 * 3600 / u64::from(site.config.history.grid_step_s);
    anyhow::ensure!(steps == want, "the busy hour holds {steps} grid steps, not {want}");
    Ok((out, people.0 as f32 / people.1.max(1) as f32))
}

/// An empty hour as a hub running all night writes it.
fn quiet_hour(site: &Site, step_s: u64) -> Vec<Closed> {
    let zones: Vec<String> = site.config.zones.iter().map(|z| z.id.clone()).collect();
    let lines: Vec<String> = site.config.lines.iter().map(|l| l.id.clone()).collect();
    let mut out: Vec<Closed> = (0..60)
        .map(|m| {
            let agg = fusion_hub::stats::Aggregate {
                seconds: 60,
                zone_sum: vec![0; zones.len()],
                zone_peak: vec![0; zones.len()],
                ..Default::default()
            };
            Closed::Minute { start_s: m * 60, zones: zones.clone(), lines: lines.clone(), agg: Box::new(agg) }
        })
        .collect();
    for k in 0..3600 / step_s {
        for family in [Family::Heat, Family::Risk] {
            out.push(Closed::Grid {
                family,
                start_s: k * step_s,
                seconds: step_s as u32,
                cells: vec![0.0; site.grid.len()],
            });
        }
    }
    out
}

fn shifted(records: &[Closed], by_s: u64) -> Vec<Closed> {
    records
        .iter()
        .cloned()
        .map(|mut r| {
            match &mut r {
                Closed::Minute { start_s, .. } | Closed::Grid { start_s, .. } => *start_s += by_s,
            }
            r
        })
        .collect()
}

fn median_ms(reads: usize, mut f: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<f64> {
    let mut t = Vec::with_capacity(reads);
    for _ in 0..reads.max(1) {
        let at = Instant::now();
        f()?;
        t.push(at.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok(t[t.len() / 2])
}

/// Builds `days` days (open `open_hours` a day from 10:00) in a store at `path` and reads it.
pub fn bench(site_dir: &Path, path: &Path, days: u32, open_hours: u32, reads: usize) -> anyhow::Result<Report> {
    let site = Site::load(site_dir)?;
    let step_s = u64::from(site.config.history.grid_step_s);
    let (busy, people_mean) = busy_hour(&site, site.config.sim.seed)?;
    let quiet = quiet_hour(&site, step_s);
    let busy_grids: Vec<usize> = busy
        .iter()
        .filter_map(|r| match r {
            Closed::Grid { seconds, cells, .. } => {
                Some(fusion_hub::history::codec::encode(*seconds, site.grid.width as usize, cells).len())
            }
            Closed::Minute { .. } => None,
        })
        .collect();
    let _ = std::fs::remove_file(path);
    let store = Store::open(path)?;
    let width = site.grid.width as usize;
    let at = Instant::now();
    let bar = progress_bar::bar(Some(u64::from(days) * 24), "history-bench: writing");
    for day in 0..u64::from(days) {
        for hour in 0..24u64 {
            bar.inc(1);
            let open = (10..10 + u64::from(open_hours)).contains(&hour);
            let by = DAY0_S + day * 86_400 + hour * 3600;
            store.write(&shifted(if open { &busy } else { &quiet }, by), width, 0)?;
        }
    }
    bar.finish_and_clear();
    let write_s = at.elapsed().as_secs_f64();
    let (minutes, _) = store.minutes(0, u64::MAX)?;
    let day = u64::from(days / 2);
    let span = |from_s: u64, len_s: u64| query::Span { from_ns: from_s * NS, to_ns: (from_s + len_s) * NS };
    let day_span = span(DAY0_S + day * 86_400, 86_400);
    let hour_span = span(DAY0_S + day * 86_400 + 12 * 3600, 3600);
    let day_stats_ms = median_ms(reads, || {
        let (h, _) = query::stats(&store, site.id(), day_span, &[])?;
        anyhow::ensure!(h.minutes.len() == 1440, "a day holds {} minutes", h.minutes.len());
        let _ = serde_json::to_vec(&h)?;
        Ok(())
    })?;
    let grid_ms = |family: Family| {
        median_ms(reads, || {
            let (m, _) = query::grid(&store, family, hour_span, &site.grid, step_s, &[])?;
            anyhow::ensure!(m.is_some(), "no grid over the hour");
            Ok(())
        })
    };
    let (hour_heat_ms, hour_risk_ms) = (grid_ms(Family::Heat)?, grid_ms(Family::Risk)?);
    let steps = u64::from(days) * 24 * (3600 / step_s) * 2;
    Ok(Report {
        days,
        open_hours,
        people_mean_busy_hour: people_mean,
        minutes_stored: minutes.len() as u64,
        grid_steps_stored: steps,
        store_mb: store.bytes() as f64 / 1e6,
        write_s,
        day_stats_ms,
        hour_heat_ms,
        hour_risk_ms,
        busy_step_bytes: busy_grids.iter().sum::<usize>() as f64 / busy_grids.len().max(1) as f64,
    })
}

pub fn table(r: &Report) -> String {
    format!(
        "history-bench: {} days, open {} h a day (a simulated busy hour, {:.1} people on average)\n\
         store                 {:>8.1} MB  (goal < 200)   {} minutes, {} grid steps, a busy step {:.0} B\n\
         write all             {:>8.1} s\n\
         a day's statistics    {:>8.1} ms  (goal < 200)\n\
         an hour's heat        {:>8.1} ms  (goal < 500)\n\
         an hour's risk        {:>8.1} ms\n",
        r.days,
        r.open_hours,
        r.people_mean_busy_hour,
        r.store_mb,
        r.minutes_stored,
        r.grid_steps_stored,
        r.busy_step_bytes,
        r.write_s,
        r.day_stats_ms,
        r.hour_heat_ms,
        r.hour_risk_ms
    )
}
