//! What cleaning has done, and what the hub keeps per cleaner, bounded whatever ids a
//! peer invents: only cleaners it knows (site.toml's, live ones up to
//! `MAX_OTHER_CLEANERS`, and lease holders) get a book: a position, a window of progress
//! sequence numbers (a high-water mark and the `SEQ_WINDOW` below it), and its latest
//! report on each of its last `PLANS_KEPT` leased plans. Per cell: how often it was
//! cleaned (saturating) and how much soiling cleaning removed.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use planner::Floor;
use site::Site;

use crate::state::HubState;

/// Live cleaners beyond site.toml's that get a book and a place in the split.
pub const MAX_OTHER_CLEANERS: usize = 64;
/// Sequence numbers below the high-water mark still told apart (seen or not).
pub const SEQ_WINDOW: u64 = 1024;
/// Plans per cleaner whose latest report is kept; older ones are folded into the totals.
pub const PLANS_KEPT: usize = 8;
/// Reports in a row below a cleaner's window after which its window starts again (its
/// sequence numbers were started over, from a clock set back).
pub const SEQ_RESYNC_AFTER: u32 = 20;

/// What a progress sequence number is to its cleaner's window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seq {
    New,
    Duplicate,
    /// Below the window: it cannot be told whether it was seen.
    TooOld,
}

/// A high-water mark and a bitmap of the `SEQ_WINDOW` numbers up to it.
#[derive(Debug, Clone, Default)]
struct SeqWindow {
    high: Option<u64>,
    bits: Vec<u64>,
    too_old_in_a_row: u32,
}

impl SeqWindow {
    fn bit(seq: u64) -> (usize, u64) {
        let b = seq % SEQ_WINDOW;
        ((b / 64) as usize, 1 << (b % 64))
    }

    fn start(&mut self, seq: u64) {
        self.bits = vec![0; (SEQ_WINDOW / 64) as usize];
        self.high = Some(seq);
        let (w, m) = Self::bit(seq);
        self.bits[w] |= m;
        self.too_old_in_a_row = 0;
    }

    /// Takes `seq`; `resynced` is set when a run of old numbers started the window over.
    fn admit(&mut self, seq: u64, resynced: &mut bool) -> Seq {
        let Some(high) = self.high else {
            self.start(seq);
            return Seq::New;
        };
        if seq > high {
            // Numbers skipped over are unseen: clear their bits (all of them past a window).
            let mut s = high.saturating_add(1);
            while s < seq && s - high <= SEQ_WINDOW {
                let (w, m) = Self::bit(s);
                self.bits[w] &= !m;
                s += 1;
            }
            let (w, m) = Self::bit(seq);
            if seq - high > SEQ_WINDOW {
                self.bits.iter_mut().for_each(|b| *b = 0);
            }
            self.bits[w] |= m;
            self.high = Some(seq);
            self.too_old_in_a_row = 0;
            return Seq::New;
        }
        if high - seq >= SEQ_WINDOW {
            self.too_old_in_a_row += 1;
            if self.too_old_in_a_row >= SEQ_RESYNC_AFTER {
                *resynced = true;
                self.start(seq);
                return Seq::New;
            }
            return Seq::TooOld;
        }
        self.too_old_in_a_row = 0;
        let (w, m) = Self::bit(seq);
        if self.bits[w] & m != 0 {
            return Seq::Duplicate;
        }
        self.bits[w] |= m;
        Seq::New
    }
}

/// A cleaner's latest figures on one plan.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Report {
    pub litres: f64,
    pub seconds: f64,
    pub cells_done: u32,
}

/// What the hub keeps for one cleaner it knows.
#[derive(Debug, Clone, Default)]
struct Book {
    position: Option<[f64; 2]>,
    seqs: SeqWindow,
    plans: VecDeque<(u64, Report)>,
}

/// Counts of what cleaners reported, by what became of it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub cells_cleaned: u64,
    pub duplicates: u64,
    /// Positions off the floor and cells off the grid that cleaners reported.
    pub off_floor: u64,
    /// Cells in a report that are not its sender's to report (not in the plan it names,
    /// that plan not its lease, or the same cell twice in one report).
    pub refused_cells: u64,
    /// Reports from a cleaner the hub does not know.
    pub unknown_cleaner: u64,
    /// Reports below their cleaner's sequence window.
    pub too_old: u64,
    /// Windows started over after a run of old sequence numbers.
    pub seq_resyncs: u64,
    /// Cleanings of a cell that had been cleaned before and was needy again.
    pub recurrences: u64,
    /// Live cleaners beyond `MAX_OTHER_CLEANERS`, at the last count (not split, no book).
    pub over_limit: u64,
    /// Cells of plans their cleaner ended before cleaning them (a goal its base aborted or
    /// refused), given back to be planned again.
    pub returned: u64,
}

/// Per-cleaner books and per-cell accounting.
pub struct Ledger {
    /// site.toml's cleaners and where they start.
    site: BTreeMap<String, [f64; 2]>,
    /// Live cleaners not in site.toml, at most `MAX_OTHER_CLEANERS`.
    others: BTreeSet<String>,
    books: BTreeMap<String, Book>,
    /// Plans folded out of the books: (litres, seconds, plans).
    folded: (f64, f64, u64),
    clean_count: Vec<u32>,
    cleared: Vec<f32>,
    pub counts: Counts,
}

impl Ledger {
    pub fn new(site: &Site) -> Ledger {
        let n = site.grid.len();
        Ledger {
            site: site.config.cleaners.iter().map(|c| (c.id.clone(), c.start)).collect(),
            others: BTreeSet::new(),
            books: BTreeMap::new(),
            folded: (0.0, 0.0, 0),
            clean_count: vec![0; n],
            cleared: vec![0.0; n],
            counts: Counts::default(),
        }
    }

    /// Takes the live cleaners; returns the ones the hub plans for (sorted): site.toml's
    /// and the first `MAX_OTHER_CLEANERS` others. Books of cleaners no longer known (not in
    /// the site, not live, holding no lease by `holds`) are folded into the totals.
    pub fn set_live(&mut self, live: &[String], holds: impl Fn(&str) -> bool) -> Vec<String> {
        let mut who: BTreeSet<String> = live.iter().filter(|c| self.site.contains_key(*c)).cloned().collect();
        let others: BTreeSet<String> = live.iter().filter(|c| !self.site.contains_key(*c)).cloned().collect();
        self.counts.over_limit = others.len().saturating_sub(MAX_OTHER_CLEANERS) as u64;
        self.others = others.into_iter().take(MAX_OTHER_CLEANERS).collect();
        who.extend(self.others.iter().cloned());
        let gone: Vec<String> = self.books.keys().filter(|c| !self.knows(c, holds(c))).cloned().collect();
        for c in gone {
            if let Some(b) = self.books.remove(&c) {
                b.plans.iter().for_each(|(_, r)| self.fold(r));
            }
        }
        who.into_iter().collect()
    }

    /// Takes `cleaner`, live as a plan query found it, among the cleaners planned for;
    /// false when it is not in the site and `MAX_OTHER_CLEANERS` others already are.
    pub fn admit_live(&mut self, cleaner: &str) -> bool {
        if self.site.contains_key(cleaner) || self.others.contains(cleaner) {
            return true;
        }
        if self.others.len() >= MAX_OTHER_CLEANERS {
            return false;
        }
        self.others.insert(cleaner.to_string());
        true
    }

    /// The cleaners of `live` that are planned for (site.toml's and the others taken), sorted.
    pub fn plannable(&self, live: &[String]) -> Vec<String> {
        let who: BTreeSet<&String> =
            live.iter().filter(|c| self.site.contains_key(*c) || self.others.contains(*c)).collect();
        who.into_iter().cloned().collect()
    }

    /// Whether `cleaner` gets a book: in the site, live, or holding a lease.
    pub fn knows(&self, cleaner: &str, holds_lease: bool) -> bool {
        holds_lease || self.site.contains_key(cleaner) || self.others.contains(cleaner)
    }

    fn fold(&mut self, r: &Report) {
        self.folded.0 += r.litres;
        self.folded.1 += r.seconds;
        self.folded.2 = self.folded.2.saturating_add(1);
    }

    /// Takes a report's `seq` for a cleaner the caller checked it knows.
    pub fn admit(&mut self, cleaner: &str, seq: u64) -> Seq {
        let book = self.books.entry(cleaner.to_string()).or_default();
        let mut resynced = false;
        let got = book.seqs.admit(seq, &mut resynced);
        self.counts.seq_resyncs += u64::from(resynced);
        match got {
            Seq::Duplicate => self.counts.duplicates += 1,
            Seq::TooOld => self.counts.too_old += 1,
            Seq::New => {}
        }
        got
    }

    /// Where a known `cleaner` says it is, kept only if it is on (or beside) the floor: a
    /// plan cannot start anywhere else, and one such start would fail the split of every
    /// cleaner. Others are counted in `off_floor`.
    pub fn place(&mut self, cleaner: &str, p: [f32; 2], floor: &Floor) {
        let p = [f64::from(p[0]), f64::from(p[1])];
        if floor.snap(p).is_some() {
            self.books.entry(cleaner.to_string()).or_default().position = Some(p);
        } else {
            self.counts.off_floor += 1;
        }
    }

    /// Where `cleaner` was last placed, else its start in the site, else the grid's middle.
    pub fn position(&self, cleaner: &str, floor: &Floor) -> [f64; 2] {
        self.books.get(cleaner).and_then(|b| b.position).or_else(|| self.site.get(cleaner).copied()).unwrap_or_else(
            || {
                let g = floor.grid();
                g.centre(g.width / 2, g.height / 2)
            },
        )
    }

    /// Keeps `r` as `cleaner`'s latest report on leased plan `plan_id` (a later report
    /// with fewer cells done is an old one arriving late and changes nothing).
    pub fn account(&mut self, cleaner: &str, plan_id: u64, r: Report) {
        let book = self.books.entry(cleaner.to_string()).or_default();
        match book.plans.iter_mut().find(|(id, _)| *id == plan_id) {
            Some((_, e)) if r.cells_done >= e.cells_done => *e = r,
            Some(_) => {}
            None => {
                book.plans.push_back((plan_id, r));
                if book.plans.len() > PLANS_KEPT {
                    if let Some((_, old)) = book.plans.pop_front() {
                        self.fold(&old);
                    }
                }
            }
        }
    }

    /// Plans whose latest report `cleaner`'s book keeps.
    pub fn plans_kept(&self, cleaner: &str) -> usize {
        self.books.get(cleaner).map_or(0, |b| b.plans.len())
    }

    /// Cleaners with a book.
    pub fn cleaners_kept(&self) -> usize {
        self.books.len()
    }

    /// Cells (indices) cleaned by a taken report: their soiling goes, their counts rise.
    pub fn clean(&mut self, state: &mut HubState, cells: &[usize], min_soil: f64) {
        let g = state.geom;
        for &k in cells {
            if self.clean_count[k] > 0 && f64::from(state.soil[k]) >= min_soil {
                self.counts.recurrences += 1;
            }
            self.clean_count[k] = self.clean_count[k].saturating_add(1);
            self.cleared[k] += state.soil[k];
        }
        let w = g.width as usize;
        let ij: Vec<[u32; 2]> = cells.iter().map(|&k| [(k % w) as u32, (k / w) as u32]).collect();
        state.cleaned(&ij);
        self.counts.cells_cleaned = self.counts.cells_cleaned.saturating_add(cells.len() as u64);
    }

    #[cfg(test)]
    pub fn set_clean_count(&mut self, k: usize, n: u32) {
        self.clean_count[k] = n;
    }

    /// Every bit of dwell the hub has seen: the soiling plus what cleaning removed.
    pub fn total_heat(&self, state: &HubState) -> Vec<f64> {
        state.soil.iter().zip(&self.cleared).map(|(s, c)| f64::from(*s) + f64::from(*c)).collect()
    }

    /// (litres, seconds, plans) over every book and what was folded out of them.
    pub fn reported(&self) -> (f64, f64, u64) {
        let kept = self.books.values().flat_map(|b| b.plans.iter().map(|(_, r)| r));
        kept.fold(self.folded, |(l, s, n), r| (l + r.litres, s + r.seconds, n.saturating_add(1)))
    }

    /// Distinct cells cleaned more than once, and the most cleaned (i, j, times), most
    /// first, at most five.
    pub fn most_cleaned(&self, width: u32) -> (u64, Vec<[u32; 3]>) {
        let mut most: Vec<[u32; 3]> = (0..self.clean_count.len())
            .filter(|&k| self.clean_count[k] > 1)
            .map(|k| [(k as u32) % width, (k as u32) / width, self.clean_count[k]])
            .collect();
        let recurring = most.len() as u64;
        most.sort_by(|a, b| b[2].cmp(&a[2]).then(a.cmp(b)));
        most.truncate(5);
        (recurring, most)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sequence_window_tells_seen_from_new_and_stays_bounded() {
        let mut w = SeqWindow::default();
        let mut r = false;
        // (seq, what it is)
        let cases = [
            (100, Seq::New),
            (100, Seq::Duplicate),
            (103, Seq::New),
            (101, Seq::New),
            (101, Seq::Duplicate),
            (102, Seq::New),
            (103, Seq::Duplicate),
            (103 + SEQ_WINDOW, Seq::New),
            // 103 has left the window; 104 was skipped over and never seen.
            (103, Seq::TooOld),
            (104, Seq::New),
            (104, Seq::Duplicate),
            (u64::MAX, Seq::New),
            (u64::MAX, Seq::Duplicate),
        ];
        for (seq, want) in cases {
            assert_eq!(w.admit(seq, &mut r), want, "seq {seq}");
        }
        assert_eq!(w.bits.len() as u64 * 64, SEQ_WINDOW);
        // A cleaner whose numbers started over far below: refused, then taken again.
        let got: Vec<Seq> = (0..SEQ_RESYNC_AFTER as u64).map(|s| w.admit(5 + s, &mut r)).collect();
        assert!(got[..got.len() - 1].iter().all(|s| *s == Seq::TooOld) && got[got.len() - 1] == Seq::New);
        assert!(r);
        assert_eq!(w.admit(5 + SEQ_RESYNC_AFTER as u64, &mut r), Seq::New);
    }
}
