//! Time windows over heat grids at a cost that does not grow with a window's length.
//!
//! Heat goes only into the current one-second slab. When a second ends, its slab is added
//! to every window's running sum once, and each finite window subtracts the slabs that have
//! just left it. A query returns a window's running sum plus the current slab. So an
//! observation touches one grid, a second boundary costs O(cells) per window, and nothing
//! depends on how long a window is.

use std::collections::VecDeque;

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
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Windows {
    specs: Vec<WindowSpec>,
    /// Per window: the sum of the completed seconds it holds.
    sums: Vec<Vec<f32>>,
    /// The second being filled, and its heat.
    current: Option<(u64, Vec<f32>)>,
    /// Completed seconds still inside the longest finite window, oldest first.
    history: VecDeque<(u64, Vec<f32>)>,
    max_len_s: u32,
    n: usize,
}

impl Windows {
    pub fn new(n: usize, finite_s: &[u32]) -> Windows {
        let mut specs: Vec<WindowSpec> = finite_s.iter().map(|&s| WindowSpec::finite(s.max(1))).collect();
        specs.dedup();
        specs.push(WindowSpec::all());
        let max_len_s = finite_s.iter().copied().max().unwrap_or(1).max(1);
        Windows { sums: vec![vec![0.0; n]; specs.len()], specs, current: None, history: VecDeque::new(), max_len_s, n }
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
        let slabs =
            self.sums.iter().chain(self.current.iter().map(|(_, v)| v)).chain(self.history.iter().map(|(_, v)| v));
        if let Some(bad) = slabs.map(Vec::len).find(|&len| len != self.n) {
            return Err(format!("snapshot holds a slab of {bad} cells in windows of {}", self.n));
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
        let mut out = self.sums[k].clone();
        if let Some((_, cur)) = &self.current {
            out.iter_mut().zip(cur).for_each(|(o, c)| *o += c);
        }
        out.iter_mut().filter(|c| c.abs() < 1e-6).for_each(|c| *c = 0.0);
        Some(out)
    }

    /// Moves the clock to second `now_s`. Time never runs backwards.
    pub fn advance(&mut self, now_s: u64) {
        self.advance_with(now_s, |_, _| {});
    }

    /// `advance`, showing `completed` the second that just ended and its slab.
    pub fn advance_with(&mut self, now_s: u64, mut completed: impl FnMut(u64, &[f32])) {
        let Some((cur_sec, _)) = &self.current else {
            self.current = Some((now_s, vec![0.0; self.n]));
            return;
        };
        let cur_sec = *cur_sec;
        if now_s <= cur_sec {
            return;
        }
        // The current second is complete: every window takes it once.
        if let Some((sec, slab)) = self.current.take() {
            completed(sec, &slab);
            for sum in &mut self.sums {
                sum.iter_mut().zip(&slab).for_each(|(s, v)| *s += v);
            }
            self.history.push_back((sec, slab));
        }
        // Window L at second `now` holds seconds (now - L, now]: slabs of seconds in
        // (cur_sec - L, now_s - L] leave it now.
        for (spec, sum) in self.specs.iter().zip(&mut self.sums) {
            let Some(len) = spec.len_s.map(u64::from) else { continue };
            for (sec, slab) in &self.history {
                if *sec + len > cur_sec && *sec + len <= now_s {
                    sum.iter_mut().zip(slab).for_each(|(s, v)| *s -= v);
                }
            }
        }
        let keep_from = now_s.saturating_sub(u64::from(self.max_len_s));
        let mut recycled = None;
        while self.history.front().is_some_and(|(sec, _)| *sec <= keep_from) {
            recycled = self.history.pop_front().map(|(_, v)| v);
        }
        let mut slab = recycled.unwrap_or_else(|| vec![0.0; self.n]);
        slab.iter_mut().for_each(|c| *c = 0.0);
        self.current = Some((now_s, slab));
    }

    /// Adds `weight` times `splat` at the current second (call `advance` first).
    pub fn add(&mut self, splat: &[(usize, f32)], weight: f32) {
        if let Some((_, slab)) = &mut self.current {
            crate::grid::add_splat(slab, splat, weight);
        }
    }

    /// The current second's slab, for splatting code that writes cells directly.
    pub fn current_mut(&mut self) -> Option<&mut [f32]> {
        self.current.as_mut().map(|(_, v)| v.as_mut_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        short_slab.history.back_mut().expect("history").1.pop();
        let mut long_history = used.clone();
        long_history.history.extend((0..10).map(|k| (k, vec![0.0; 4])));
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
