//! Time windows over heat grids at a cost that does not grow with a window's length:
//! heat goes into the current one-second slab and every window's running sum; when a
//! second passes, each window subtracts the slab that just left it.

use std::collections::VecDeque;

/// A named window: `1s`, `10s`, ... or `all` (`len_s` = None).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WindowSpec {
    pub name: String,
    pub len_s: Option<u32>,
}

impl WindowSpec {
    pub fn finite(len_s: u32) -> WindowSpec {
        WindowSpec {
            name: format!("{len_s}s"),
            len_s: Some(len_s),
        }
    }

    pub fn all() -> WindowSpec {
        WindowSpec {
            name: "all".into(),
            len_s: None,
        }
    }
}

/// Grids of `n` cells accumulated over several windows on one clock.
#[derive(Debug, Clone)]
pub struct Windows {
    specs: Vec<WindowSpec>,
    sums: Vec<Vec<f32>>,
    /// Newest last; slab k covers second `slabs[k].0`.
    slabs: VecDeque<(u64, Vec<f32>)>,
    max_len_s: u32,
    n: usize,
}

impl Windows {
    pub fn new(n: usize, finite_s: &[u32]) -> Windows {
        let mut specs: Vec<WindowSpec> = finite_s
            .iter()
            .map(|&s| WindowSpec::finite(s.max(1)))
            .collect();
        specs.push(WindowSpec::all());
        let max_len_s = finite_s.iter().copied().max().unwrap_or(1).max(1);
        Windows {
            sums: vec![vec![0.0; n]; specs.len()],
            specs,
            slabs: VecDeque::new(),
            max_len_s,
            n,
        }
    }

    pub fn specs(&self) -> &[WindowSpec] {
        &self.specs
    }

    /// The grid of window `name`, as of the last `advance`.
    pub fn get(&self, name: &str) -> Option<&[f32]> {
        let k = self.specs.iter().position(|s| s.name == name)?;
        Some(&self.sums[k])
    }

    /// Moves the clock to second `now_s`, expiring slabs. Time never runs backwards.
    pub fn advance(&mut self, now_s: u64) {
        let newest = self.slabs.back().map(|s| s.0);
        match newest {
            Some(t) if now_s <= t => return,
            Some(t) if now_s - t >= u64::from(self.max_len_s) => {
                // Everything finite has expired: reset rather than step second by second.
                for (spec, sum) in self.specs.iter().zip(&mut self.sums) {
                    if spec.len_s.is_some() {
                        sum.iter_mut().for_each(|c| *c = 0.0);
                    }
                }
                self.slabs.clear();
            }
            _ => {}
        }
        let start = self.slabs.back().map(|s| s.0 + 1).unwrap_or(now_s);
        for sec in start..=now_s {
            // Each window of length L holds seconds (sec - L, sec]; the slab of second
            // sec - L leaves it now.
            for (spec, sum) in self.specs.iter().zip(&mut self.sums) {
                let Some(len) = spec.len_s else { continue };
                let Some(leaving) = sec.checked_sub(u64::from(len)) else {
                    continue;
                };
                if let Some((_, slab)) = self.slabs.iter().find(|s| s.0 == leaving) {
                    sum.iter_mut().zip(slab).for_each(|(c, v)| *c -= v);
                }
            }
            let recycled = if self.slabs.len() >= self.max_len_s as usize {
                self.slabs.pop_front().map(|(_, mut v)| {
                    v.iter_mut().for_each(|c| *c = 0.0);
                    v
                })
            } else {
                None
            };
            self.slabs
                .push_back((sec, recycled.unwrap_or_else(|| vec![0.0; self.n])));
        }
        // Float subtraction leaves tiny residues; clamp them so empty means zero.
        for sum in &mut self.sums {
            sum.iter_mut()
                .filter(|c| c.abs() < 1e-6)
                .for_each(|c| *c = 0.0);
        }
    }

    /// Adds heat at the current second (call `advance` first).
    pub fn add(&mut self, splat: &[(usize, f32)], weight: f32) {
        if let Some((_, slab)) = self.slabs.back_mut() {
            crate::grid::add_splat(slab, splat, weight);
        }
        for sum in &mut self.sums {
            crate::grid::add_splat(sum, splat, weight);
        }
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
            (200, false, 0.0, 0.0, 3.0),
        ];
        for (sec, add, e1, e5, eall) in script {
            w.advance(sec);
            if add {
                w.add(&one, 1.0);
            }
            let got = (
                w.get("1s").unwrap()[0],
                w.get("5s").unwrap()[0],
                w.get("all").unwrap()[0],
            );
            assert_eq!(got, (e1, e5, eall), "at second {sec}");
            assert_eq!(w.get("5s").unwrap()[1], 0.0);
        }
        assert!(w.get("7s").is_none());
    }
}
