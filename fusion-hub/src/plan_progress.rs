//! A cleaner's progress taken against its lease and accounted once (`ledger.rs`), and the
//! cleaning totals the statistics show: the accounting half of [`Planner`].

use std::collections::BTreeSet;

use proto::Progress;

use super::Planner;
use crate::ledger::{Report, Seq};
use crate::state::HubState;

/// Why a cleaner's progress report was refused whole.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProgressRefused {
    #[error("progress from unknown cleaner {0:?}")]
    UnknownCleaner(String),
    #[error("progress seq {seq} of {cleaner} is long past")]
    TooOld { cleaner: String, seq: u64 },
}

impl ProgressRefused {
    pub fn reason(&self) -> &'static str {
        match self {
            ProgressRefused::UnknownCleaner(_) => "unknown_cleaner",
            ProgressRefused::TooOld { .. } => "progress_too_old",
        }
    }
}

/// Totals over every cleaner and plan.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CleaningTotals {
    pub cells_cleaned: u64,
    pub cleaning_time_s: f64,
    pub liquid_l: f64,
    pub plans: u64,
    pub revised_plans: u64,
    pub duplicate_progress: u64,
    /// Positions off the floor and cells off the grid in cleaners' reports, not used.
    pub off_floor_reports: u64,
    /// Cells in reports that were not their sender's to report, not used.
    pub refused_cells: u64,
    /// Reports from cleaners the hub does not know, not used.
    pub unknown_cleaner_reports: u64,
    /// Cells of plans ended unfinished (`Done` with cells left), planned again.
    pub returned_cells: u64,
    /// Distinct cells cleaned more than once: heat that keeps coming back.
    pub recurring_cells: u64,
    pub recurrences: u64,
    /// The cells cleaned most often, as (i, j, times), most first, at most five.
    pub most_cleaned: Vec<[u32; 3]>,
}

impl Planner {
    /// Takes a cleaner's progress. Refused whole (an error naming its counter) when the
    /// hub does not know the cleaner, or its `seq` is below what the hub can still tell
    /// apart; a re-sent report (same cleaner and `seq`) is counted and ignored (`Ok(false)`).
    /// Otherwise only the cells of the plan it names, when that plan is its lease's or the
    /// one just before, are cleaned and leave its lease, which is renewed; the others are
    /// counted (`refused_cells`). A cleaner working on a plan the hub does not hold for it
    /// is revised at the next tick. A `Done` report on its lease's plan ends the lease:
    /// cells it did not clean (its base aborted or refused the path) go back at once
    /// (`returned_cells`) for any cleaner's next plan.
    pub fn progress(&mut self, state: &mut HubState, p: &Progress) -> Result<bool, ProgressRefused> {
        if !self.ledger.knows(&p.cleaner, self.leases.holds(&p.cleaner)) {
            self.ledger.counts.unknown_cleaner += 1;
            return Err(ProgressRefused::UnknownCleaner(p.cleaner.clone()));
        }
        match self.ledger.admit(&p.cleaner, p.seq) {
            Seq::New => {}
            Seq::Duplicate => return Ok(false),
            Seq::TooOld => return Err(ProgressRefused::TooOld { cleaner: p.cleaner.clone(), seq: p.seq }),
        }
        self.ledger.place(&p.cleaner, p.pos_map_m, &self.floor);
        let g = state.geom;
        let claim = self.leases.claim(&p.cleaner, p.plan_id);
        let mut cells = Vec::with_capacity(p.cells_done_new.len().min(4096));
        let mut seen = BTreeSet::new();
        for &[i, j] in &p.cells_done_new {
            if i >= g.width || j >= g.height {
                self.ledger.counts.off_floor += 1;
                continue;
            }
            let k = g.index(i, j);
            if claim.is_some_and(|c| c.contains(&k)) && seen.insert(k) {
                cells.push(k);
            } else {
                self.ledger.counts.refused_cells += 1;
            }
        }
        let claimed = claim.is_some();
        self.ledger.clean(state, &cells, self.cfg.min_soil);
        if claimed {
            let until = state.now_ns.saturating_add(self.lease_ns());
            self.leases.done(&p.cleaner, p.plan_id, &cells, until);
            let r =
                Report { litres: f64::from(p.litres_used), seconds: f64::from(p.elapsed_s), cells_done: p.cells_done };
            self.ledger.account(&p.cleaner, p.plan_id, r);
            let ended = self.leases.get(&p.cleaner).is_some_and(|l| l.plan.plan_id == p.plan_id);
            if p.state == proto::CleanerState::Done && ended {
                if let Some(l) = self.leases.release(&p.cleaner) {
                    self.ledger.counts.returned += l.cells.len() as u64;
                }
            }
        } else if p.state == proto::CleanerState::Cleaning {
            self.orphans.insert(p.cleaner.clone());
        }
        Ok(true)
    }

    pub fn totals(&self) -> CleaningTotals {
        let (recurring_cells, most_cleaned) = self.ledger.most_cleaned(self.floor.grid().width);
        let (litres, seconds, plans) = self.ledger.reported();
        let c = self.ledger.counts;
        CleaningTotals {
            cells_cleaned: c.cells_cleaned,
            cleaning_time_s: seconds + 0.0,
            liquid_l: litres + 0.0,
            plans,
            revised_plans: self.revisions,
            duplicate_progress: c.duplicates,
            off_floor_reports: c.off_floor,
            refused_cells: c.refused_cells,
            unknown_cleaner_reports: c.unknown_cleaner,
            returned_cells: c.returned,
            recurring_cells,
            recurrences: c.recurrences,
            most_cleaned,
        }
    }
}
