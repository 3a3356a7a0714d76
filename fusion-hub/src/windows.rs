//! Time windows over heat grids at a cost that does not grow with a window's length.
//!
//! Heat goes only into the current one-second slab. When a second ends, its slab is added
//! to every window's running sum once, and each finite window subtracts the slabs that have
//! just left it. A query returns a window's running sum plus the current slab. So an
//! observation touches one grid, a second boundary costs O(cells) per window, and nothing
//! depends on how long a window is.
//!
//! What grows with the floor grows with what changed: each slab notes which chunks of
//! `CHUNK` cells it touched, and only those are added to the sums, taken out of them,
//! shown to history and cleared; a still floor's second costs nothing. The chunks are
//! worked on in parallel (rayon's pool, `--threads`), each cell by one thread in one
//! order, so the sums are the same whatever the number of threads.

use std::collections::VecDeque;
use std::ops::Range;
use std::sync::Arc;

use rayon::prelude::*;

/// Cells per chunk: the unit of "touched" and of the parallel work.
pub const CHUNK: usize = 4096;

/// A named window: `1s`, `10s`, ... or `all` (`len_s` = None).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct WindowSpec {
    pub name: String,
    pub len_s: Option<u32>,
}

impl WindowSpec {
    pub fn finite(len_s: u32) -> WindowSpec {
        WindowSpec { name: format!("{len_s}s"), len_s: Some(len_s) }
    }

    pub fn all() -> WindowSpec {
        WindowSpec { name: "all".into(), len_s: None }
    }
}

/// Grids of `n` cells accumulated over several windows on one clock.
#[derive(Debug, Clone)]
pub struct Windows {
    specs: Vec<WindowSpec>,
    /// Per window: the sum of the completed seconds it holds, in shared chunks.
    sums: Vec<Chunked>,
    /// The second being filled, and its heat.
    current: Option<(u64, Vec<f32>)>,
    /// Completed seconds still inside the longest finite window, oldest first. A slab
    /// never changes once completed: shared (`Arc`), a snapshot takes it without a copy.
    history: VecDeque<(u64, Arc<Vec<f32>>)>,
    max_len_s: u32,
    n: usize,
    /// The chunks the current slab touched; and per slab of `history`, its. A missing or
    /// mis-sized one means every chunk.
    touched: Vec<bool>,
    history_touched: VecDeque<Vec<bool>>,
}

/// A grid of `n` cells as a snapshot keeps it: only the chunks of `CHUNK` cells it names
/// (the rest is zero), so a snapshot grows with the floor people used, not the floor.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SparseGrid {
    n: u64,
    /// (chunk index, its cells), indices increasing.
    chunks: Vec<(u32, Vec<f32>)>,
}

impl SparseGrid {
    /// The chunks of `v` that `keep(index, cells)` names.
    fn of(v: &[f32], keep: impl Fn(usize, &[f32]) -> bool) -> SparseGrid {
        let chunks =
            v.chunks(CHUNK).enumerate().filter(|(k, c)| keep(*k, c)).map(|(k, c)| (k as u32, c.to_vec())).collect();
        SparseGrid { n: v.len() as u64, chunks }
    }

    /// The chunks of `v` holding anything but zero.
    pub fn nonzero(v: &[f32]) -> SparseGrid {
        SparseGrid::of(v, |_, c| c.iter().any(|x| *x != 0.0))
    }

    /// The chunks of `v` that `touched` marks (every chunk if it is not one per chunk):
    /// a slab is zero elsewhere, so nothing else need be looked at.
    fn touched(v: &[f32], touched: &[bool]) -> SparseGrid {
        let all = touched.len() != v.len().div_ceil(CHUNK);
        SparseGrid::of(v, |k, _| all || touched[k])
    }

    /// The grid whole, if it is one of `n` cells with sound chunks.
    pub fn dense(&self, n: usize) -> Result<Vec<f32>, String> {
        if self.n != n as u64 {
            return Err(format!("snapshot grid of {} cells, the site's of {n}", self.n));
        }
        let mut out = vec![0.0; n];
        let mut next = 0usize;
        for (k, cells) in &self.chunks {
            let k = *k as usize;
            let start = k.saturating_mul(CHUNK);
            let end = (start.saturating_add(CHUNK)).min(n);
            if k < next || start >= n || cells.len() != end - start {
                return Err(format!("snapshot grid chunk {k} is out of order or of the wrong size"));
            }
            out[start..end].copy_from_slice(cells);
            next = k + 1;
        }
        Ok(out)
    }

    /// One flag per chunk: whether it is kept.
    fn flags(&self, chunks: usize) -> Vec<bool> {
        let mut f = vec![false; chunks];
        for (k, _) in &self.chunks {
            if let Some(x) = f.get_mut(*k as usize) {
                *x = true;
            }
        }
        f
    }
}

/// `Windows` as a snapshot keeps them: the running sums' used chunks, and each slab's
/// touched ones.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WindowsState {
    specs: Vec<WindowSpec>,
    max_len_s: u32,
    n: u64,
    sums: Vec<SparseGrid>,
    current: Option<(u64, SparseGrid)>,
    history: Vec<(u64, SparseGrid)>,
}

/// `Windows` as taken under the lock, to be made a `WindowsState` off it.
#[derive(Debug, Clone)]
pub struct WindowsTaken {
    specs: Vec<WindowSpec>,
    max_len_s: u32,
    n: u64,
    sums: Vec<Chunked>,
    current: Option<(u64, SparseGrid)>,
    history: Vec<(u64, Arc<Vec<f32>>, Vec<bool>)>,
}

/// A running sum of `n` cells in chunks of `CHUNK`, each shared: a snapshot takes the sum
/// by its chunks' handles, and adding to a chunk that a snapshot still holds copies that
/// chunk alone (copy on write). So what the hub's lock waits for grows with the chunks,
/// not the cells, and a second's cost with the chunks it touched.
#[derive(Debug, Clone)]
pub(crate) struct Chunked {
    n: usize,
    chunks: Vec<Arc<Vec<f32>>>,
}

impl Chunked {
    fn zeros(n: usize) -> Chunked {
        let chunks = (0..n.div_ceil(CHUNK)).map(|k| Arc::new(vec![0.0; CHUNK.min(n - k * CHUNK)])).collect();
        Chunked { n, chunks }
    }

    pub(crate) fn from_dense(v: &[f32]) -> Chunked {
        Chunked { n: v.len(), chunks: v.chunks(CHUNK).map(|c| Arc::new(c.to_vec())).collect() }
    }

    pub(crate) fn dense(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.n);
        for c in &self.chunks {
            out.extend_from_slice(c);
        }
        out
    }

    /// Whether every chunk is of its place's size and they make `n` cells.
    fn sound(&self) -> bool {
        self.chunks.len() == self.n.div_ceil(CHUNK)
            && self.chunks.iter().enumerate().all(|(k, c)| c.len() == CHUNK.min(self.n - k * CHUNK))
    }

    /// Chunk `k` of `src` (a grid of as many cells) copied in afresh wherever `marked[k]`;
    /// the others stay shared with whoever holds them.
    pub(crate) fn refresh(&mut self, src: &[f32], marked: &[bool]) {
        for (k, c) in self.chunks.iter_mut().enumerate().filter(|(k, _)| marked[*k]) {
            *c = Arc::new(src[k * CHUNK..k * CHUNK + c.len()].to_vec());
        }
    }

    /// How many chunks `self` and `other` share (tests: what a snapshot did not copy).
    #[cfg(test)]
    pub(crate) fn shared_with(&self, other: &Chunked) -> usize {
        (0..self.chunks.len()).filter(|&k| Arc::ptr_eq(&self.chunks[k], &other.chunks[k])).count()
    }

    /// The chunks holding anything but zero.
    pub(crate) fn nonzero(&self) -> SparseGrid {
        let chunks = self
            .chunks
            .iter()
            .enumerate()
            .filter(|(_, c)| c.iter().any(|x| *x != 0.0))
            .map(|(k, c)| (k as u32, c.to_vec()))
            .collect();
        SparseGrid { n: self.n as u64, chunks }
    }

    /// `self[r] += sign * src[r]` over every range (whole chunks, from `ranges`), in
    /// parallel over the chunks; a chunk a snapshot holds is copied first.
    fn add_ranges(&mut self, src: &[f32], rs: &[Range<usize>], sign: f32) {
        let mut wanted = vec![false; self.chunks.len()];
        for r in rs {
            if let Some(w) = wanted.get_mut(r.start / CHUNK) {
                *w = true;
            }
        }
        self.chunks.par_iter_mut().enumerate().filter(|(k, _)| wanted[*k]).for_each(|(k, c)| {
            let start = k * CHUNK;
            let c = Arc::make_mut(c);
            let src = &src[start..start + c.len()];
            c.iter_mut().zip(src).for_each(|(d, s)| *d += sign * s);
        });
    }
}

impl WindowsTaken {
    pub fn finish(self) -> WindowsState {
        WindowsState {
            specs: self.specs,
            max_len_s: self.max_len_s,
            n: self.n,
            sums: self.sums.iter().map(Chunked::nonzero).collect(),
            current: self.current,
            history: self.history.iter().map(|(sec, v, t)| (*sec, SparseGrid::touched(v, t))).collect(),
        }
    }
}

/// The chunks `touched` names (every chunk of `n` cells if it is not one per chunk), as
/// cell ranges.
fn ranges(n: usize, touched: Option<&Vec<bool>>) -> Vec<Range<usize>> {
    let chunks = n.div_ceil(CHUNK);
    let all = touched.is_none_or(|t| t.len() != chunks);
    (0..chunks).filter(|&k| all || touched.is_some_and(|t| t[k])).map(|k| k * CHUNK..((k + 1) * CHUNK).min(n)).collect()
}

impl Windows {
    pub fn new(n: usize, finite_s: &[u32]) -> Windows {
        let mut specs: Vec<WindowSpec> = finite_s.iter().map(|&s| WindowSpec::finite(s.max(1))).collect();
        specs.dedup();
        specs.push(WindowSpec::all());
        let max_len_s = finite_s.iter().copied().max().unwrap_or(1).max(1);
        Windows {
            sums: vec![Chunked::zeros(n); specs.len()],
            specs,
            current: None,
            history: VecDeque::new(),
            max_len_s,
            n,
            touched: vec![false; n.div_ceil(CHUNK)],
            history_touched: VecDeque::new(),
        }
    }

    /// What a snapshot keeps: costs the chunks in use, not the floor.
    pub fn state(&self) -> WindowsState {
        self.take().finish()
    }

    /// The part of `state` that must be taken under the hub's lock, as little as can be:
    /// the running sums' chunks and the completed slabs shared (no cell copied), the
    /// current slab's touched chunks copied. `WindowsTaken::finish` does the rest off the lock.
    pub fn take(&self) -> WindowsTaken {
        let front = self.history.len() - self.history_touched.len().min(self.history.len());
        WindowsTaken {
            specs: self.specs.clone(),
            max_len_s: self.max_len_s,
            n: self.n as u64,
            sums: self.sums.clone(),
            current: self.current.as_ref().map(|(sec, v)| (*sec, SparseGrid::touched(v, &self.touched))),
            // Slabs with no touched flags (`front`) count whole.
            history: self
                .history
                .iter()
                .enumerate()
                .map(|(k, (sec, v))| {
                    let flags = k.checked_sub(front).and_then(|at| self.history_touched.get(at)).cloned();
                    (*sec, v.clone(), flags.unwrap_or_default())
                })
                .collect(),
        }
    }

    /// Windows of `n` cells back from a snapshot's `state`; check them with `check_layout`.
    pub fn from_state(s: WindowsState, n: usize) -> Result<Windows, String> {
        if s.n != n as u64 {
            return Err(format!("snapshot windows of {} cells, the site's of {n}", s.n));
        }
        let chunks = n.div_ceil(CHUNK);
        let sums = s.sums.iter().map(|g| g.dense(n).map(|v| Chunked::from_dense(&v))).collect::<Result<Vec<_>, _>>()?;
        let (current, touched) = match &s.current {
            Some((sec, g)) => (Some((*sec, g.dense(n)?)), g.flags(chunks)),
            None => (None, vec![false; chunks]),
        };
        let mut history = VecDeque::new();
        let mut history_touched = VecDeque::new();
        for (sec, g) in &s.history {
            history.push_back((*sec, Arc::new(g.dense(n)?)));
            history_touched.push_back(g.flags(chunks));
        }
        Ok(Windows { specs: s.specs, sums, current, history, max_len_s: s.max_len_s, n, touched, history_touched })
    }

    pub fn specs(&self) -> &[WindowSpec] {
        &self.specs
    }

    /// Whether `self` (restored from a snapshot) has the layout of `site` (made from the
    /// site file): the same windows, cells and longest window, a running sum per window
    /// and every slab of the cell count, and no more completed seconds than the longest
    /// window holds. Anything else would answer other windows than the site names, or
    /// index past a slab.
    pub fn check_layout(&self, site: &Windows) -> Result<(), String> {
        let names = |w: &Windows| w.specs.iter().map(|s| s.name.as_str()).collect::<Vec<_>>().join(", ");
        if self.specs != site.specs || self.max_len_s != site.max_len_s {
            return Err(format!("snapshot windows [{}], the site's [{}]", names(self), names(site)));
        }
        if self.n != site.n {
            return Err(format!("snapshot windows of {} cells, the site's of {}", self.n, site.n));
        }
        if self.sums.len() != self.specs.len() {
            return Err(format!("snapshot holds {} running sums for {} windows", self.sums.len(), self.specs.len()));
        }
        if let Some(bad) = self.sums.iter().find(|s| s.n != self.n || !s.sound()) {
            return Err(format!("snapshot holds a running sum of {} cells in windows of {}", bad.n, self.n));
        }
        let slabs = self.current.iter().map(|(_, v)| v).chain(self.history.iter().map(|(_, v)| &**v));
        if let Some(bad) = slabs.map(Vec::len).find(|&len| len != self.n) {
            return Err(format!("snapshot holds a slab of {bad} cells in windows of {}", self.n));
        }
        if self.history_touched.len() > self.history.len() {
            return Err(format!(
                "snapshot notes touched chunks of {} seconds for {} held",
                self.history_touched.len(),
                self.history.len()
            ));
        }
        if self.history.len() > self.max_len_s as usize {
            return Err(format!(
                "snapshot holds {} seconds for a longest window of {} s",
                self.history.len(),
                self.max_len_s
            ));
        }
        Ok(())
    }

    /// Window `name` as of the last `advance`: its completed seconds plus the current one.
    pub fn get(&self, name: &str) -> Option<Vec<f32>> {
        let k = self.specs.iter().position(|s| s.name == name)?;
        let mut out = self.sums[k].dense();
        if let Some((_, cur)) = &self.current {
            out.iter_mut().zip(cur).for_each(|(o, c)| *o += c);
        }
        out.iter_mut().filter(|c| c.abs() < 1e-6).for_each(|c| *c = 0.0);
        Some(out)
    }

    /// Moves the clock to second `now_s`. Time never runs backwards.
    pub fn advance(&mut self, now_s: u64) {
        self.advance_with(now_s, |_, _, _| {});
    }

    /// `advance`, showing `completed` the second that just ended, its slab and the cell
    /// ranges it touched (the rest of it is zero).
    pub fn advance_with(&mut self, now_s: u64, mut completed: impl FnMut(u64, &[f32], &[Range<usize>])) {
        let Some((cur_sec, _)) = &self.current else {
            self.current = Some((now_s, vec![0.0; self.n]));
            self.touched = vec![false; self.n.div_ceil(CHUNK)];
            return;
        };
        let cur_sec = *cur_sec;
        if now_s <= cur_sec {
            return;
        }
        let chunks = self.n.div_ceil(CHUNK);
        // The current second is complete: every window takes it once.
        if let Some((sec, slab)) = self.current.take() {
            let touched = std::mem::replace(&mut self.touched, vec![false; chunks]);
            let rs = ranges(self.n, Some(&touched));
            completed(sec, &slab, &rs);
            for sum in &mut self.sums {
                sum.add_ranges(&slab, &rs, 1.0);
            }
            // A snapshot from before kept no touched chunks: its slabs count whole.
            while self.history_touched.len() < self.history.len() {
                self.history_touched.push_front(Vec::new());
            }
            self.history.push_back((sec, Arc::new(slab)));
            self.history_touched.push_back(touched);
        }
        // Window L at second `now` holds seconds (now - L, now]: slabs of seconds in
        // (cur_sec - L, now_s - L] leave it now.
        for (spec, sum) in self.specs.iter().zip(&mut self.sums) {
            let Some(len) = spec.len_s.map(u64::from) else { continue };
            for ((sec, slab), touched) in self.history.iter().zip(&self.history_touched) {
                if *sec + len > cur_sec && *sec + len <= now_s {
                    sum.add_ranges(slab, &ranges(self.n, Some(touched)), -1.0);
                }
            }
        }
        let keep_from = now_s.saturating_sub(u64::from(self.max_len_s));
        let mut recycled = None;
        while self.history.front().is_some_and(|(sec, _)| *sec <= keep_from) {
            let touched = self.history_touched.pop_front();
            // A slab a snapshot still holds is left to it; a fresh one is zero anyway.
            recycled = self.history.pop_front().and_then(|(_, v)| Arc::try_unwrap(v).ok()).map(|v| (v, touched));
        }
        let slab = match recycled {
            Some((mut slab, touched)) => {
                for r in ranges(self.n, touched.as_ref()) {
                    slab[r].iter_mut().for_each(|c| *c = 0.0);
                }
                slab
            }
            None => vec![0.0; self.n],
        };
        self.current = Some((now_s, slab));
    }

    fn touch(&mut self, cells: Range<usize>) {
        let chunks = self.n.div_ceil(CHUNK);
        if self.touched.len() != chunks {
            self.touched = vec![true; chunks];
        }
        if cells.is_empty() {
            return;
        }
        for k in cells.start / CHUNK..=((cells.end - 1) / CHUNK).min(chunks.saturating_sub(1)) {
            self.touched[k] = true;
        }
    }

    /// Adds `weight` times `splat` at the current second (call `advance` first).
    pub fn add(&mut self, splat: &[(usize, f32)], weight: f32) {
        if let Some((_, slab)) = &mut self.current {
            crate::grid::add_splat(slab, splat, weight);
            let lo = splat.iter().map(|s| s.0).min();
            let hi = splat.iter().map(|s| s.0).max();
            if let (Some(lo), Some(hi)) = (lo, hi) {
                self.touch(lo..hi + 1);
            }
        }
    }

    /// Lets `write` add to the current second's slab directly; it returns the ranges of
    /// cells it wrote.
    pub fn add_with<I: IntoIterator<Item = Range<usize>>>(&mut self, write: impl FnOnce(&mut [f32]) -> I) {
        if let Some((_, slab)) = &mut self.current {
            for r in write(slab) {
                self.touch(r);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Taking the windows for a snapshot copies no cell of the running sums: it shares
    /// their chunks. A second that then heats one chunk copies that chunk alone (in every
    /// sum it goes into), and what was taken stays as it was.
    #[test]
    fn a_snapshot_shares_the_sums_chunks_and_a_second_copies_only_those_it_touches() {
        let n = 50 * CHUNK;
        let mut w = Windows::new(n, &[1, 10]);
        for sec in 0..5u64 {
            w.advance(sec);
            w.add(&[(3 * CHUNK + 1, 1.0)], 1.0);
            w.add(&[(20 * CHUNK, 2.0)], 1.0);
        }
        let taken = w.take();
        let shared = |a: &Chunked, b: &Chunked| a.shared_with(b);
        for (a, b) in taken.sums.iter().zip(&w.sums) {
            assert_eq!(shared(a, b), 50, "every chunk shared by the taking");
        }
        let before = taken.clone().finish();
        // Seconds 5 and 6 heat chunk 40 only; second 4's heat (chunks 3 and 20) goes in
        // at 5 and leaves the 1 s window at 6.
        w.advance(5);
        w.add(&[(40 * CHUNK + 7, 1.0)], 1.0);
        w.advance(6);
        w.add(&[(40 * CHUNK + 7, 1.0)], 1.0);
        w.advance(7);
        for (k, (a, b)) in taken.sums.iter().zip(&w.sums).enumerate() {
            assert_eq!(shared(a, b), 47, "sum {k}: chunks 3, 20 and 40 copied, no other");
        }
        assert_eq!(taken.finish(), before, "what was taken is the moment it was taken");
        assert_eq!(w.get("10s").map(|g| g[40 * CHUNK + 7]), Some(2.0));
    }

    /// A snapshot of windows over a big floor with heat in one place holds that place
    /// only, and windows restored from it go on exactly as the originals; a damaged
    /// chunk list is refused.
    #[test]
    fn a_snapshot_state_keeps_the_used_chunks_only_and_restores_exactly() {
        let n = 100 * CHUNK;
        let mut a = Windows::new(n, &[1, 5]);
        for sec in 10..20u64 {
            a.advance(sec);
            a.add(&[(7 * CHUNK + 3, 1.0), (7 * CHUNK + 4, 0.5)], 1.0);
        }
        // Taken (as under the hub's lock) and finished later, after the windows have moved
        // on and recycled their slabs: the snapshot is of the moment it was taken.
        let taken = a.take();
        let state = a.state();
        let mut moved = a.clone();
        for sec in 20..40u64 {
            moved.advance(sec);
            moved.add(&[(7 * CHUNK + 3, 9.0)], 1.0);
        }
        drop(moved);
        assert_eq!(taken.finish(), state);
        let bytes = postcard::to_stdvec(&state).expect("encodes");
        assert!(bytes.len() < 20 * CHUNK * 4, "{} bytes for one used chunk of {n} cells", bytes.len());
        let mut b = Windows::from_state(state.clone(), n).expect("restores");
        b.check_layout(&Windows::new(n, &[1, 5])).expect("the same layout");
        for sec in 20..30u64 {
            for w in [&mut a, &mut b] {
                w.advance(sec);
                w.add(&[(50 * CHUNK, 2.0)], 1.0);
            }
            for name in ["1s", "5s", "all"] {
                assert_eq!(a.get(name), b.get(name), "{name} at {sec}");
            }
        }
        assert!(Windows::from_state(state.clone(), n / 2).is_err(), "another grid");
        let mut bad = state;
        if let Some((_, g)) = bad.history.first_mut() {
            g.chunks.push((0, vec![1.0; CHUNK]));
        }
        assert!(Windows::from_state(bad, n).unwrap_err().contains("out of order"));
    }

    #[test]
    fn windows_expire_heat_exactly_when_it_leaves() {
        let mut w = Windows::new(2, &[1, 5]);
        let one = [(0usize, 1.0f32)];
        // (second, add?, expected 1s, expected 5s, expected all)
        let script = [
            (100, true, 1.0, 1.0, 1.0),
            (101, true, 1.0, 2.0, 2.0),
            (102, false, 0.0, 2.0, 2.0),
            (104, false, 0.0, 2.0, 2.0),
            (105, false, 0.0, 1.0, 2.0),
            (106, true, 1.0, 1.0, 3.0),
            (106, true, 2.0, 2.0, 4.0),
            (200, false, 0.0, 0.0, 4.0),
            (201, true, 1.0, 1.0, 5.0),
        ];
        for (sec, add, e1, e5, eall) in script {
            w.advance(sec);
            if add {
                w.add(&one, 1.0);
            }
            let got = (w.get("1s").unwrap()[0], w.get("5s").unwrap()[0], w.get("all").unwrap()[0]);
            assert_eq!(got, (e1, e5, eall), "at second {sec}");
            assert_eq!(w.get("5s").unwrap()[1], 0.0);
        }
        assert!(w.get("7s").is_none());
    }

    /// Over a grid of several chunks, with heat now here and now there: every window
    /// holds exactly the sum of its seconds' heat, only touched chunks ever being worked
    /// on; and one thread or four give the same bits.
    #[test]
    fn touched_chunks_give_exact_windows_whatever_the_threads() {
        use rand::{Rng, SeedableRng};
        let n = 3 * CHUNK + 17;
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a pool");
            pool.install(|| {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
                let mut w = Windows::new(n, &[1, 5]);
                let mut log: Vec<(u64, usize, f32)> = Vec::new();
                let mut seen = Vec::new();
                for sec in 100..160u64 {
                    w.advance(sec);
                    // Quiet seconds, and seconds with heat in one chunk or across two.
                    for _ in 0..rng.gen_range(0..3) {
                        let at = if rng.gen_bool(0.5) {
                            rng.gen_range(0..n - 50)
                        } else {
                            rng.gen_range(1..3) * CHUNK - rng.gen_range(1..50)
                        };
                        let splat: Vec<(usize, f32)> = (at..at + 50).map(|k| (k, rng.gen_range(0.1..1.0))).collect();
                        w.add(&splat, 1.0);
                        log.extend(splat.iter().map(|&(k, v)| (sec, k, v)));
                    }
                    for (name, len) in [("1s", Some(1)), ("5s", Some(5)), ("all", None)] {
                        let mut want = vec![0.0f64; n];
                        for &(s, k, v) in &log {
                            if len.is_none_or(|l| s + l > sec) {
                                want[k] += f64::from(v);
                            }
                        }
                        let got = w.get(name).expect("window");
                        for k in 0..n {
                            assert!((f64::from(got[k]) - want[k]).abs() < 1e-3, "{name} cell {k} at {sec}");
                        }
                        seen.push(got.iter().map(|c| c.to_bits()).collect::<Vec<_>>());
                    }
                }
                seen
            })
        };
        assert_eq!(run(1), run(4));
    }

    /// A restored layout must be the site's: windows, cells, sums and slabs.
    #[test]
    fn a_restored_layout_must_be_the_sites() {
        let site = Windows::new(4, &[1, 5, 10]);
        let mut used = Windows::new(4, &[1, 5, 10]);
        for sec in 100..130 {
            used.advance(sec);
            used.add(&[(3, 1.0)], 1.0);
        }
        let mut short_sums = used.clone();
        short_sums.sums.pop();
        let mut short_slab = used.clone();
        Arc::make_mut(&mut short_slab.history.back_mut().expect("history").1).pop();
        let mut long_history = used.clone();
        long_history.history.extend((0..10).map(|k| (k, Arc::new(vec![0.0; 4]))));
        // (restored windows, expected error's start or None for accepted)
        let cases: [(&Windows, Option<&str>); 7] = [
            (&used, None),
            (&site, None),
            (&Windows::new(4, &[1, 5, 60]), Some("snapshot windows [1s, 5s, 60s, all], the site's [1s, 5s, 10s, all]")),
            (&Windows::new(3, &[1, 5, 10]), Some("snapshot windows of 3 cells")),
            (&short_sums, Some("snapshot holds 3 running sums for 4 windows")),
            (&short_slab, Some("snapshot holds a slab of 3 cells")),
            (&long_history, Some("snapshot holds 19 seconds")),
        ];
        for (k, (restored, want)) in cases.into_iter().enumerate() {
            match (restored.check_layout(&site), want) {
                (Ok(()), None) => {}
                (Err(e), Some(w)) => assert!(e.starts_with(w), "case {k}: {e}"),
                (got, want) => panic!("case {k}: {got:?}, want {want:?}"),
            }
        }
    }
}
