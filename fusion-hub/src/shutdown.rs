//! The hub's shutdown, phase by phase, each under a deadline (`node::Shutdown`).
//!
//! The session closes first: peers see the hub go at once, and no query or input waits
//! on the hub's lock while the outputs are made. Then the snapshot, then the outputs with
//! the end of the recording (under one lock, so a replay of the file ends in the state
//! the outputs show), then the recording's summary. A phase that overruns is abandoned,
//! the next one still runs, and the process exits non-zero naming it.
//!
//! The outputs are the long phase: `report.json`'s `cleaning` object runs the three
//! planners and the split over the whole run's heat, about 12 s of CPU in the test build
//! (`plan-bench`'s work): 13-27 s of the recording test's shutdown on a 2-core machine
//! under a load of 7.5, 29-45 s with two more busy loops (it had made that test fail its
//! 10 s wait for a clean exit).

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use node::Health;
use site::Site;

use crate::hub::{lock, Shared};
use crate::record::Recorder;
use crate::serve::{write_outputs, write_snapshot};

/// The default of `--shutdown-s`, under the 105 s systemd gives the hub's unit to stop.
/// Of it the outputs have 6/8, the snapshot and the recording 2/8 each, the session 1/8.
pub const DEFAULT_SHUTDOWN_S: f64 = 90.0;

/// `--shutdown-s`: finite seconds from 1 to 3600.
pub(crate) fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (1.0..=3600.0).contains(&v) => Ok(v),
        _ => Err(format!("`{s}` is not a number of seconds from 1 to 3600")),
    }
}

/// What the hub shuts down.
pub(crate) struct Stopping {
    pub(crate) site: Site,
    pub(crate) hub: Shared,
    pub(crate) health: Arc<Health>,
    pub(crate) rec: Arc<Recorder>,
    pub(crate) session: zenoh::Session,
    /// The hub's own tasks (ticker, revisions, intake, snapshots): aborted first.
    pub(crate) tasks: Vec<tokio::task::JoinHandle<()>>,
    pub(crate) snapshot: Option<PathBuf>,
    /// The history store, its retention (s) and the records' publisher: the open minute
    /// and steps are published (before the session closes) and written.
    pub(crate) history: Option<History>,
    pub(crate) out: Option<PathBuf>,
    pub(crate) record: Option<PathBuf>,
    /// The overall deadline, seconds (`--shutdown-s`, default `DEFAULT_SHUTDOWN_S`).
    pub(crate) deadline_s: Option<f64>,
}

pub(crate) type History = (Arc<crate::history::store::Store>, u64, Option<Arc<crate::history::task::Records>>);

/// Shuts the hub down within `s.deadline_s`; the first error of any phase, or an
/// overrun, is the result.
pub(crate) async fn stop(s: Stopping) -> anyhow::Result<()> {
    let overall = Duration::from_secs_f64(
        s.deadline_s.filter(|v| v.is_finite()).unwrap_or(DEFAULT_SHUTDOWN_S).clamp(1.0, 3600.0),
    );
    let share = |k: u32| overall / 8 * k;
    let down = node::Shutdown::begin(overall);
    down.enter("tasks", Duration::ZERO);
    s.tasks.iter().for_each(|t| t.abort());
    let mut first_error: Option<anyhow::Error> = None;
    let mut keep = |e: anyhow::Error| {
        tracing::error!(error = %format!("{e:#}"), "Shutdown step failed");
        first_error.get_or_insert(e);
    };
    let left = s.history.as_ref().map(|_| crate::history::task::close_all(&s.hub));
    if let (Some(left), Some((_, _, Some(records)))) = (&left, &s.history) {
        down.phase("history-publish", share(1) / 4, records.publish(&left.records, left.step_s, &s.health)).await;
    }
    if let Err(e) = down.close_session(&s.session, share(1)).await {
        keep(e);
    }
    if let Some(path) = &s.snapshot {
        down.phase("snapshot", share(2), write_snapshot(path, &s.hub, &s.health)).await;
    }
    if let (Some((store, retention_s, _)), Some(left)) = (s.history, left) {
        match down.blocking("history", share(1), move || crate::history::task::flush(&left, &store, retention_s)).await
        {
            Some(Ok(n)) => tracing::info!(records = n, "History written"),
            Some(Err(e)) => keep(e.context("writing history")),
            None => {}
        }
    }
    let (hub, site, health, out) = (s.hub.clone(), s.site, s.health.clone(), s.out);
    let outputs = down.blocking("outputs", share(6), move || {
        let h = lock(&hub);
        let written = out.as_ref().map(|out| {
            use anyhow::Context;
            write_outputs(out, &site, &h, &health).with_context(|| format!("writing outputs to {}", out.display()))
        });
        h.rec.maps(&h.state);
        h.rec.close();
        written
    });
    if let Some(Some(Err(e))) = outputs.await {
        keep(e);
    }
    if let Some(path) = s.record {
        let rec = s.rec.clone();
        match down.blocking("recording", share(2), move || rec.finish()).await {
            Some(Ok(n)) => tracing::info!(file = %path.display(), messages = n, "Recording finished"),
            Some(Err(e)) => keep(e.context(format!("recording to {}", path.display()))),
            None => {}
        }
    }
    let finished = down.finish();
    match first_error {
        Some(e) => Err(e),
        None => finished,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shutdown_seconds_are_finite_and_in_range() {
        let cases = [("8", Some(8.0)), ("1", Some(1.0)), ("3600", Some(3600.0)), ("0.5", None), ("0", None)];
        let more = [("3601", None), ("-5", None), ("nan", None), ("inf", None), ("soon", None)];
        for (text, want) in cases.into_iter().chain(more) {
            assert_eq!(parse_seconds(text).ok(), want, "{text}");
        }
    }
}
