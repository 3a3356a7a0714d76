//! Leases: which cleaner holds which cells, the numbering of plans (hub epoch, id), the
//! plan each cleaner held just before its current one, and the lease table a restarted
//! hub takes up again (`LeaseBook`).
//!
//! Invariant: a cell is in at most one lease's `cells`. A report is taken only for cells
//! of the plan it names, and only if that plan is its sender's lease or the one just
//! before it (a cleaner reports the last cells of a plan it is switching away from).
//!
//! Plan ids grow within one epoch; the epoch is chosen at random when the hub starts, so
//! a restarted hub's plans are told apart from its predecessor's whatever its clock says.
//! A hub restored from its snapshot takes up its predecessor's leases as they were (their
//! plans keep the epoch they were made in) and numbers new plans in its own epoch, above
//! every id it took up.

use std::collections::{BTreeMap, BTreeSet};

use proto::CleaningPlan;
use serde::{Deserialize, Serialize};
use site::GridGeometry;

/// One cleaner's lease: the cells it is to spray, until it stops reporting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lease {
    pub plan: CleaningPlan,
    /// Sprayed cells not yet reported done.
    pub cells: BTreeSet<usize>,
    /// Every cell the plan sprays: its cleaner may report any of them (one done already
    /// again, after a hub restart).
    pub planned: BTreeSet<usize>,
    pub until_ns: u64,
    /// Whether its cleaner has reported progress on it.
    pub started: bool,
}

/// The plan a cleaner held before its current one (or before its lease ended).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Previous {
    pub plan_id: u64,
    pub planned: BTreeSet<usize>,
}

/// The lease table as a restarted hub takes it up.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeaseBook {
    /// Bumped whenever the shape changes; another value is refused, not misread.
    pub format: u32,
    pub site: String,
    pub grid_cells: usize,
    pub leases: BTreeMap<String, Lease>,
    pub previous: BTreeMap<String, Previous>,
}

pub const BOOK_FORMAT: u32 = 1;

/// A random epoch for this hub run, never 0 (0 is "no epoch": a plan from before epochs).
pub fn fresh_epoch() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    // `RandomState` is seeded from the OS's randomness; the time and pid add to it.
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_nanos());
    h.write_u32(std::process::id());
    h.finish().max(1)
}

/// The cells `plan` cleans on grid `g` (`CleaningPlan::cleaned_cells`), or the first one
/// off the grid.
pub fn sprayed_cells(plan: &CleaningPlan, g: &GridGeometry) -> Result<BTreeSet<usize>, [u32; 2]> {
    let mut out = BTreeSet::new();
    for [i, j] in plan.cleaned_cells() {
        if i >= g.width || j >= g.height {
            return Err([i, j]);
        }
        out.insert(g.index(i, j));
    }
    Ok(out)
}

/// Every lease, the plans before them, and the plan numbering.
#[derive(Debug)]
pub struct Leases {
    held: BTreeMap<String, Lease>,
    previous: BTreeMap<String, Previous>,
    epoch: u64,
    next_id: u64,
    /// Changed since the table was last taken to be written.
    dirty: bool,
}

impl Default for Leases {
    fn default() -> Self {
        Leases::new()
    }
}

impl Leases {
    pub fn new() -> Leases {
        Leases { held: BTreeMap::new(), previous: BTreeMap::new(), epoch: fresh_epoch(), next_id: 1, dirty: false }
    }

    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Numbers this epoch's plans from `first` on (never back).
    pub fn number_from(&mut self, first: u64) {
        self.next_id = self.next_id.max(first);
    }

    /// The (epoch, id) of the next plan.
    pub fn next_plan(&mut self) -> (u64, u64) {
        let id = self.next_id;
        self.next_id = self.next_id.saturating_add(1);
        (self.epoch, id)
    }

    pub fn get(&self, cleaner: &str) -> Option<&Lease> {
        self.held.get(cleaner)
    }

    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }

    pub fn holds(&self, cleaner: &str) -> bool {
        self.held.contains_key(cleaner)
    }

    /// The plans of every lease.
    pub fn plans(&self) -> impl Iterator<Item = &CleaningPlan> {
        self.held.values().map(|l| &l.plan)
    }

    /// The cleaners holding each leased cell.
    pub fn owners(&self) -> BTreeMap<usize, Vec<String>> {
        let mut out: BTreeMap<usize, Vec<String>> = BTreeMap::new();
        for (c, l) in &self.held {
            for &k in &l.cells {
                out.entry(k).or_default().push(c.clone());
            }
        }
        out
    }

    /// Cells leased to cleaners outside `who`.
    pub fn held_outside<'a>(&'a self, who: &'a [String]) -> impl Iterator<Item = usize> + 'a {
        self.held.iter().filter(move |(c, _)| !who.contains(c)).flat_map(|(_, l)| l.cells.iter().copied())
    }

    /// Every leased cell.
    pub fn taken(&self) -> BTreeSet<usize> {
        self.held.values().flat_map(|l| l.cells.iter().copied()).collect()
    }

    /// Ends the leases of cleaners not in `live` and those timed out; true if any went.
    pub fn drop_lost(&mut self, now_ns: u64, live: &[String]) -> bool {
        let lost: Vec<String> = self
            .held
            .iter()
            .filter(|(c, l)| l.until_ns <= now_ns || !live.contains(c))
            .map(|(c, _)| c.clone())
            .collect();
        for c in &lost {
            self.release(c);
        }
        !lost.is_empty()
    }

    /// Ends `cleaner`'s lease; its plan is kept as the one before.
    pub fn release(&mut self, cleaner: &str) -> Option<Lease> {
        let l = self.held.remove(cleaner)?;
        self.previous.insert(cleaner.to_string(), Previous { plan_id: l.plan.plan_id, planned: l.planned.clone() });
        self.dirty = true;
        Some(l)
    }

    /// Takes `cleaner`'s lease out to be put back by [`Leases::restore_lease`] or ended by
    /// [`Leases::retire`] (a split decides which).
    pub fn take(&mut self, cleaner: &str) -> Option<Lease> {
        self.held.remove(cleaner)
    }

    pub fn restore_lease(&mut self, cleaner: &str, l: Lease) {
        self.held.insert(cleaner.to_string(), l);
    }

    /// A lease taken out and not put back: its plan is the one before.
    pub fn retire(&mut self, cleaner: &str, l: &Lease) {
        self.previous.insert(cleaner.to_string(), Previous { plan_id: l.plan.plan_id, planned: l.planned.clone() });
        self.dirty = true;
    }

    /// Leases `cells` to `plan.cleaner` until `until_ns`.
    pub fn grant(&mut self, plan: CleaningPlan, cells: BTreeSet<usize>, until_ns: u64) {
        let c = plan.cleaner.clone();
        if let Some(old) = self.held.remove(&c) {
            self.retire(&c, &old);
        }
        let lease = Lease { plan, planned: cells.clone(), cells, until_ns, started: false };
        self.held.insert(c, lease);
        self.dirty = true;
    }

    /// A lease not started yet is renewed to `until_ns` and handed over as it is.
    pub fn ready(&mut self, cleaner: &str, until_ns: u64) -> Option<CleaningPlan> {
        let l = self.held.get_mut(cleaner).filter(|l| !l.started)?;
        l.until_ns = until_ns;
        self.dirty = true;
        Some(l.plan.clone())
    }

    /// The cells `cleaner` may report for plan `plan_id`: its lease's plan, or the plan it
    /// held just before. `None` when it is neither.
    pub fn claim(&self, cleaner: &str, plan_id: u64) -> Option<&BTreeSet<usize>> {
        if let Some(l) = self.held.get(cleaner).filter(|l| l.plan.plan_id == plan_id) {
            return Some(&l.planned);
        }
        self.previous.get(cleaner).filter(|p| p.plan_id == plan_id).map(|p| &p.planned)
    }

    /// `cleaner` reported `done` (cells it may report) on plan `plan_id`: they leave its
    /// lease, which is renewed to `until_ns`, and a report on the lease's own plan starts it.
    pub fn done(&mut self, cleaner: &str, plan_id: u64, done: &[usize], until_ns: u64) {
        if let Some(l) = self.held.get_mut(cleaner) {
            for k in done {
                l.cells.remove(k);
            }
            l.until_ns = until_ns;
            l.started |= l.plan.plan_id == plan_id;
            self.dirty = true;
        }
    }

    /// The table to write, when it changed since the last time it was taken.
    pub fn book(&mut self, site: &str, grid_cells: usize) -> Option<LeaseBook> {
        if !std::mem::take(&mut self.dirty) {
            return None;
        }
        Some(LeaseBook {
            format: BOOK_FORMAT,
            site: site.to_string(),
            grid_cells,
            leases: self.held.clone(),
            previous: self.previous.clone(),
        })
    }

    /// Marks the table changed again (its last write failed).
    pub fn unwritten(&mut self) {
        self.dirty = true;
    }

    /// Takes up a predecessor's table, all or nothing: every plan its key's cleaner's,
    /// every cell on the grid and among its plan's sprayed cells, no cell in two leases.
    /// Plans are numbered above every id taken up. Returns the leases taken up.
    pub fn resume(&mut self, book: LeaseBook, site: &str, g: &GridGeometry) -> Result<usize, String> {
        if book.format != BOOK_FORMAT {
            return Err(format!("lease table format {}, this hub reads {BOOK_FORMAT}", book.format));
        }
        if book.site != site || book.grid_cells != g.len() {
            return Err(format!("lease table of site {:?} ({} cells)", book.site, book.grid_cells));
        }
        let mut taken = BTreeSet::new();
        for (c, l) in &book.leases {
            if l.plan.cleaner != *c || !proto::valid_id(c) {
                return Err(format!("lease of {c:?} holds {:?}'s plan", l.plan.cleaner));
            }
            let sprayed =
                sprayed_cells(&l.plan, g).map_err(|cell| format!("{c}'s plan leaves the grid at {cell:?}"))?;
            if l.planned != sprayed || !l.cells.is_subset(&l.planned) {
                return Err(format!("{c}'s leased cells are not its plan's"));
            }
            if let Some(k) = l.cells.iter().find(|k| !taken.insert(**k)) {
                return Err(format!("cell {k} is in two leases"));
            }
        }
        if let Some((c, _)) =
            book.previous.iter().find(|(c, p)| !proto::valid_id(c) || p.planned.iter().any(|k| *k >= g.len()))
        {
            return Err(format!("{c}'s plan before leaves the grid"));
        }
        let top = book.leases.values().map(|l| l.plan.plan_id).chain(book.previous.values().map(|p| p.plan_id)).max();
        self.number_from(top.map_or(1, |t| t.saturating_add(1)));
        let n = book.leases.len();
        self.held = book.leases;
        self.previous = book.previous;
        Ok(n)
    }

    /// Holds `plan` as the live hub did when it handed it out (a replay follows the
    /// recorded plans): a plan already held is renewed as a pull renews it, another one
    /// replaces its cleaner's lease and takes its cells from any other lease, and an empty
    /// plan ends the lease.
    pub fn adopt(&mut self, plan: CleaningPlan, g: &GridGeometry, now_ns: u64, lease_ns: u64) {
        let c = plan.cleaner.clone();
        if let Some(l) = self.held.get_mut(&c) {
            if l.plan.plan_id == plan.plan_id && l.plan.hub_epoch == plan.hub_epoch {
                l.until_ns = now_ns.saturating_add(lease_ns);
                return;
            }
        }
        let Ok(cells) = sprayed_cells(&plan, g) else { return };
        if cells.is_empty() {
            self.release(&c);
            return;
        }
        for l in self.held.values_mut() {
            l.cells.retain(|k| !cells.contains(k));
        }
        let until = plan.lease_until_ns;
        self.grant(plan, cells, until);
    }
}
