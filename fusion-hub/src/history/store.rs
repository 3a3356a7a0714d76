//! The hub's history on disk: an embedded database, `redb`.
//!
//! Why redb: pure Rust (no C library to build or to link on a robot's or a hub's image),
//! one file, ACID transactions on copy-on-write B-trees (a crash or a power cut loses at
//! most the commit in flight, never the file), ordered integer keys (a time range is one
//! B-tree range scan), a stable file format, and no background threads or compaction to
//! tune. SQLite would bring a C build and SQL for what is two ordered maps; sled is beta
//! and unmaintained; RocksDB is a large C++ build.
//!
//! Tables: `minutes` (minute start, s → postcard `StoredMinute`), `grids` ((family, step
//! start s) → `codec` bytes). A record written for a minute or step the store already
//! holds (the hub stopped and started within it) is added to it. Records older than the
//! retention are deleted as new ones are written.

use std::path::{Path, PathBuf};

use redb::{ReadableDatabase, ReadableTable, TableDefinition};

use super::{codec, Closed};
use crate::state::Family;
use crate::stats::{Aggregate, Sums};

const MINUTES: TableDefinition<u64, &[u8]> = TableDefinition::new("minutes");
const GRIDS: TableDefinition<(u8, u64), &[u8]> = TableDefinition::new("grids");

/// A minute as stored: the zones and lines its `agg.zone_*` and `agg.line_*` columns are.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StoredMinute {
    pub zones: Vec<String>,
    pub lines: Vec<String>,
    pub agg: Aggregate,
}

/// Where `name` is in `names`, added at the end if missing.
fn column(names: &mut Vec<String>, name: &str) -> usize {
    match names.iter().position(|x| x == name) {
        Some(at) => at,
        None => {
            names.push(name.to_string());
            names.len() - 1
        }
    }
}

fn at_least<T: Clone + Default>(v: &mut Vec<T>, len: usize) {
    if v.len() < len {
        v.resize(len, T::default());
    }
}

impl StoredMinute {
    /// Adds `o` (another part of the same minute), zones and lines by name.
    pub fn merge(&mut self, o: &StoredMinute) {
        let mut agg = o.agg.clone();
        let zone_sum = std::mem::take(&mut agg.zone_sum);
        let zone_peak = std::mem::take(&mut agg.zone_peak);
        let zone_dwell = std::mem::take(&mut agg.zone_dwell);
        let (line_in, line_out) = (std::mem::take(&mut agg.line_in), std::mem::take(&mut agg.line_out));
        self.agg.merge(&agg);
        let a = &mut self.agg;
        for (k, z) in o.zones.iter().enumerate() {
            let at = column(&mut self.zones, z);
            let n = self.zones.len();
            at_least(&mut a.zone_sum, n);
            at_least(&mut a.zone_peak, n);
            at_least(&mut a.zone_dwell, n);
            a.zone_sum[at] += zone_sum.get(k).copied().unwrap_or(0);
            a.zone_peak[at] = a.zone_peak[at].max(zone_peak.get(k).copied().unwrap_or(0));
            let room = crate::stats::MAX_DWELL.saturating_sub(a.zone_dwell[at].len());
            a.zone_dwell[at].extend(zone_dwell.get(k).into_iter().flatten().take(room));
        }
        for (k, l) in o.lines.iter().enumerate() {
            let at = column(&mut self.lines, l);
            let n = self.lines.len();
            at_least(&mut a.line_in, n);
            at_least(&mut a.line_out, n);
            a.line_in[at] += line_in.get(k).copied().unwrap_or(0);
            a.line_out[at] += line_out.get(k).copied().unwrap_or(0);
        }
    }
}

/// A grid family summed over a range of steps.
#[derive(Debug, Clone, PartialEq)]
pub struct GridSum {
    pub cells: Vec<f32>,
    /// Seconds summed.
    pub seconds: u64,
    pub steps: u32,
    /// The first step's start and the last step's end, seconds.
    pub from_s: u64,
    pub to_s: u64,
}

/// What a read found, besides its answer: stored records it could not read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Skipped {
    pub unreadable: u64,
    /// Grid steps of another cell count than asked (the site's grid changed).
    pub other_grid: u64,
}

pub fn family_byte(f: Family) -> u8 {
    match f {
        Family::Heat => 0,
        Family::Risk => 1,
    }
}

/// The history database.
pub struct Store {
    db: redb::Database,
    path: Option<PathBuf>,
    /// Held by the writer from a write to the hub's note of it (`Recorder::written`), and
    /// by a history answer from its look at what is unwritten to its read of the store: a
    /// record is then in exactly one of the two for the answer.
    gate: std::sync::Mutex<()>,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("path", &self.path).finish()
    }
}

impl Store {
    /// See [`Store`]'s `gate`.
    pub fn gate(&self) -> std::sync::MutexGuard<'_, ()> {
        self.gate.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Opens the store at `path`, making it (and its directory) if missing.
    pub fn open(path: &Path) -> anyhow::Result<Store> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        let db = redb::Database::create(path).map_err(|e| anyhow::anyhow!("history store {}: {e}", path.display()))?;
        Store::init(db, Some(path.to_path_buf()))
    }

    /// A store in memory, for a hub started without `--history`: the same queries answer,
    /// for as long as the process runs.
    pub fn in_memory() -> anyhow::Result<Store> {
        let db = redb::Database::builder().create_with_backend(redb::backends::InMemoryBackend::new())?;
        Store::init(db, None)
    }

    fn init(db: redb::Database, path: Option<PathBuf>) -> anyhow::Result<Store> {
        let tx = db.begin_write()?;
        tx.open_table(MINUTES)?;
        tx.open_table(GRIDS)?;
        tx.commit()?;
        Ok(Store { db, path, gate: std::sync::Mutex::new(()) })
    }

    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// The file's size in bytes (0 in memory).
    pub fn bytes(&self) -> u64 {
        self.path.as_ref().and_then(|p| std::fs::metadata(p).ok()).map_or(0, |m| m.len())
    }

    /// Writes `records` in one transaction, adding each to what the store holds for the
    /// same minute or step, and deletes everything that starts before `keep_from_s`.
    /// Returns how many stored records could not be read to be added to (replaced).
    pub fn write(&self, records: &[Closed], width: usize, keep_from_s: u64) -> anyhow::Result<u64> {
        self.write_as(records, width, keep_from_s, true)
    }

    /// `write`, but each record replaces what the store holds for its minute or step
    /// (a record that is already the whole of it: a re-send).
    pub fn replace(&self, records: &[Closed], width: usize, keep_from_s: u64) -> anyhow::Result<u64> {
        self.write_as(records, width, keep_from_s, false)
    }

    fn write_as(&self, records: &[Closed], width: usize, keep_from_s: u64, add: bool) -> anyhow::Result<u64> {
        let tx = self.db.begin_write()?;
        let mut replaced = 0;
        {
            let mut minutes = tx.open_table(MINUTES)?;
            let mut grids = tx.open_table(GRIDS)?;
            for r in records {
                match r {
                    Closed::Minute { start_s, zones, lines, agg } => {
                        let mut m = StoredMinute { zones: zones.clone(), lines: lines.clone(), agg: (**agg).clone() };
                        if let Some(old) = minutes.get(*start_s)?.filter(|_| add) {
                            match postcard::from_bytes::<StoredMinute>(old.value()) {
                                Ok(mut old) => {
                                    old.merge(&m);
                                    m = old;
                                }
                                Err(_) => replaced += 1,
                            }
                        }
                        minutes.insert(*start_s, postcard::to_allocvec(&m)?.as_slice())?;
                    }
                    Closed::Grid { family, start_s, seconds, cells } => {
                        let key = (family_byte(*family), *start_s);
                        let (mut seconds, mut cells) = (*seconds, cells.clone());
                        if let Some(old) = grids.get(key)?.filter(|_| add) {
                            match codec::decode(old.value()) {
                                Ok((s, c)) if c.len() == cells.len() => {
                                    seconds += s;
                                    cells.iter_mut().zip(c).for_each(|(a, b)| *a += b);
                                }
                                _ => replaced += 1,
                            }
                        }
                        grids.insert(key, codec::encode(seconds, width, &cells).as_slice())?;
                    }
                }
            }
            minutes.retain_in(..keep_from_s, |_, _| false)?;
            for f in [Family::Heat, Family::Risk] {
                let b = family_byte(f);
                grids.retain_in((b, 0)..(b, keep_from_s), |_, _| false)?;
            }
        }
        tx.commit()?;
        Ok(replaced)
    }

    /// Every stored minute starting in `[from_s, to_s)`, oldest first.
    pub fn minutes(&self, from_s: u64, to_s: u64) -> anyhow::Result<(Vec<(u64, StoredMinute)>, Skipped)> {
        let tx = self.db.begin_read()?;
        let t = tx.open_table(MINUTES)?;
        let (mut out, mut skipped) = (Vec::new(), Skipped::default());
        for row in t.range(from_s..to_s.max(from_s))? {
            let (k, v) = row?;
            match postcard::from_bytes::<StoredMinute>(v.value()) {
                Ok(m) => out.push((k.value(), m)),
                Err(_) => skipped.unreadable += 1,
            }
        }
        Ok((out, skipped))
    }

    /// `family` summed over the steps starting in `[from_s, to_s)`, for a grid of `cells`
    /// cells; `None` when no step is stored there.
    pub fn grid(
        &self,
        family: Family,
        from_s: u64,
        to_s: u64,
        cells: usize,
        step_s: u64,
    ) -> anyhow::Result<(Option<GridSum>, Skipped)> {
        let tx = self.db.begin_read()?;
        let t = tx.open_table(GRIDS)?;
        let b = family_byte(family);
        let (mut sum, mut skipped): (Option<GridSum>, Skipped) = (None, Skipped::default());
        for row in t.range((b, from_s)..(b, to_s.max(from_s)))? {
            let (k, v) = row?;
            let start = k.value().1;
            match codec::decode(v.value()) {
                Ok((seconds, c)) if c.len() == cells => {
                    let s = sum.get_or_insert_with(|| GridSum {
                        cells: vec![0.0; cells],
                        seconds: 0,
                        steps: 0,
                        from_s: start,
                        to_s: start,
                    });
                    s.cells.iter_mut().zip(c).for_each(|(a, b)| *a += b);
                    s.seconds += u64::from(seconds);
                    s.steps += 1;
                    s.to_s = start + step_s;
                }
                Ok(_) => skipped.other_grid += 1,
                Err(_) => skipped.unreadable += 1,
            }
        }
        Ok((sum, skipped))
    }

    /// Every stored step of `family` starting in `[from_s, to_s)`, each as a record, oldest
    /// first; with how many could not be read.
    pub fn steps(&self, family: Family, from_s: u64, to_s: u64) -> anyhow::Result<(Vec<Closed>, Skipped)> {
        let tx = self.db.begin_read()?;
        let t = tx.open_table(GRIDS)?;
        let b = family_byte(family);
        let (mut out, mut skipped) = (Vec::new(), Skipped::default());
        for row in t.range((b, from_s)..(b, to_s.max(from_s)))? {
            let (k, v) = row?;
            match codec::decode(v.value()) {
                Ok((seconds, cells)) => out.push(Closed::Grid { family, start_s: k.value().1, seconds, cells }),
                Err(_) => skipped.unreadable += 1,
            }
        }
        Ok((out, skipped))
    }

    /// The oldest and newest minute starts held.
    pub fn span(&self) -> anyhow::Result<Option<(u64, u64)>> {
        let tx = self.db.begin_read()?;
        let t = tx.open_table(MINUTES)?;
        let first = t.first()?.map(|(k, _)| k.value());
        let last = t.last()?.map(|(k, _)| k.value());
        Ok(first.zip(last))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn minute(start_s: u64, seconds: u32, people: u64) -> Closed {
        let agg = Aggregate {
            seconds,
            people_sum: people,
            people_peak: 3,
            zone_sum: vec![people],
            zone_peak: vec![3],
            ..Default::default()
        };
        Closed::Minute { start_s, zones: vec!["seating".into()], lines: vec![], agg: Box::new(agg) }
    }

    #[test]
    fn minutes_and_grids_come_back_by_range_and_parts_of_one_minute_add_up() {
        let dir = std::env::temp_dir().join(format!("proxemap-history-{}", std::process::id()));
        let path = dir.join("h.redb");
        let _ = std::fs::remove_file(&path);
        {
            let s = Store::open(&path).expect("opens");
            let heat = |start_s, v| Closed::Grid { family: Family::Heat, start_s, seconds: 300, cells: vec![v; 4] };
            s.write(&[minute(0, 60, 60), minute(60, 30, 30), heat(0, 1.0), heat(300, 2.0)], 2, 0).expect("writes");
            // The hub restarted inside minute 60: its second part is added to the first.
            s.write(&[minute(60, 30, 90)], 2, 0).expect("writes");
        }
        let s = Store::open(&path).expect("opens again: the history outlived the store");
        let (m, skipped) = s.minutes(0, 120).expect("reads");
        assert_eq!(skipped, Skipped::default());
        assert_eq!(m.iter().map(|(k, _)| *k).collect::<Vec<_>>(), vec![0, 60]);
        assert_eq!((m[1].1.agg.seconds, m[1].1.agg.people_sum, m[1].1.agg.zone_sum.clone()), (60, 120, vec![120]));
        let (g, _) = s.grid(Family::Heat, 0, 600, 4, 300).expect("reads");
        let g = g.expect("two steps");
        assert_eq!((g.seconds, g.steps, g.from_s, g.to_s), (600, 2, 0, 600));
        assert!(g.cells.iter().all(|c| (c - 3.0).abs() < 1e-3), "{:?}", g.cells);
        let (none, _) = s.grid(Family::Risk, 0, 600, 4, 300).expect("reads");
        assert!(none.is_none());
        let (other, skipped) = s.grid(Family::Heat, 0, 600, 9, 300).expect("reads");
        assert!(other.is_none());
        assert_eq!(skipped.other_grid, 2, "steps of another grid are skipped and counted");
        // Retention: writing with keep_from 60 deletes what starts before it.
        s.write(&[minute(120, 60, 60)], 2, 60).expect("writes");
        assert_eq!(s.span().expect("reads"), Some((60, 120)));
        let (g, _) = s.grid(Family::Heat, 0, 600, 4, 300).expect("reads");
        assert_eq!(g.map(|g| g.from_s), Some(300), "the step at 0 is gone");
        drop(s);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn zones_merge_by_name_when_the_site_file_changed_inside_a_minute() {
        let mut a = StoredMinute {
            lines: vec![],
            zones: vec!["a".into(), "b".into()],
            agg: Aggregate { seconds: 10, zone_sum: vec![1, 2], zone_peak: vec![1, 1], ..Default::default() },
        };
        let b = StoredMinute {
            lines: vec![],
            zones: vec!["b".into(), "c".into()],
            agg: Aggregate { seconds: 10, zone_sum: vec![5, 7], zone_peak: vec![2, 3], ..Default::default() },
        };
        a.merge(&b);
        assert_eq!(a.zones, vec!["a", "b", "c"]);
        assert_eq!(
            (a.agg.seconds, a.agg.zone_sum.clone(), a.agg.zone_peak.clone()),
            (20, vec![1, 7, 7], vec![1, 2, 3])
        );
    }

    #[test]
    fn an_in_memory_store_answers_the_same() {
        let s = Store::in_memory().expect("in memory");
        s.write(&[minute(600, 60, 120)], 2, 0).expect("writes");
        let (m, _) = s.minutes(0, u64::MAX).expect("reads");
        assert_eq!(m.len(), 1);
        assert_eq!(s.bytes(), 0);
    }
}
