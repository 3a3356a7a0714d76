//! The soiling map: every present person's kernel each second (person-seconds since each
//! cell was last cleaned), less what cleaners report cleaned. Read as a slice of cells;
//! written only through its methods, which mark the chunks of `CHUNK` cells they write.
//! So a snapshot copies under the hub's lock only the chunks written since the last one,
//! and shares the rest with it (on a mall's floor the whole map is 8 MB a second).

use std::ops::Range;
use std::sync::Arc;

use site::GridGeometry;

use crate::kernel::Stencil;
use crate::windows::{Chunked, CHUNK};

#[derive(Debug)]
pub struct Soil {
    cells: Vec<f32>,
    /// The last snapshot's copy (none before the first).
    taken: Option<Chunked>,
    /// Per chunk: written since that copy.
    dirty: Vec<bool>,
}

impl Soil {
    pub fn zeros(n: usize) -> Soil {
        Soil { cells: vec![0.0; n], taken: None, dirty: vec![true; n.div_ceil(CHUNK)] }
    }

    /// Adds `stencils` (a second's present people) at `weight` (see `kernel::add_stencils`).
    pub fn add_stencils(&mut self, geom: &GridGeometry, stencils: &[(u32, u32, Arc<Stencil>)], weight: f32) {
        let wrote = crate::kernel::add_stencils(geom, stencils, weight, &mut self.cells);
        self.mark(&wrote);
    }

    /// Cell `k` cleaned.
    pub fn clear(&mut self, k: usize) {
        self.cells[k] = 0.0;
        self.dirty[k / CHUNK] = true;
    }

    /// Every cell from `cells` (a restored snapshot; of this map's size, checked by the
    /// caller).
    pub fn replace(&mut self, cells: Vec<f32>) {
        *self = Soil { dirty: vec![true; cells.len().div_ceil(CHUNK)], cells, taken: None };
    }

    /// Sets cell `k` (tests building a soiling by hand).
    #[cfg(test)]
    pub fn set(&mut self, k: usize, v: f32) {
        self.cells[k] = v;
        self.dirty[k / CHUNK] = true;
    }

    fn mark(&mut self, wrote: &[Range<usize>]) {
        for r in wrote.iter().filter(|r| !r.is_empty()) {
            for c in &mut self.dirty[r.start / CHUNK..=(r.end - 1) / CHUNK] {
                *c = true;
            }
        }
    }

    /// The map in chunks, for a snapshot under the hub's lock: only the chunks written
    /// since the last take are copied; the others are the last take's, shared.
    pub(crate) fn take(&mut self) -> Chunked {
        let taken = match self.taken.take() {
            Some(mut t) => {
                t.refresh(&self.cells, &self.dirty);
                t
            }
            None => self.copy(),
        };
        self.dirty.iter_mut().for_each(|d| *d = false);
        self.taken.insert(taken).clone()
    }

    /// The map in chunks, every one copied (marks untouched).
    pub(crate) fn copy(&self) -> Chunked {
        Chunked::from_dense(&self.cells)
    }
}

impl std::ops::Deref for Soil {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &self.cells
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Whatever was written since, a take is the map as it is, and chunks nobody wrote
    /// are the last take's own (not copied again).
    #[test]
    fn a_take_is_the_map_now_and_shares_the_chunks_nobody_wrote() {
        let site = site::Site::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt")).expect("site");
        let g = site.grid;
        let mut soil = Soil::zeros(g.len());
        let first = soil.take();
        assert_eq!(first.dense(), vec![0.0; g.len()]);
        let hub = &site.config.hub;
        let mut cache = crate::kernel::StencilCache::new(
            g.resolution_m,
            crate::kernel::Sigmas { head_m: hub.sigma_head_m, side_m: hub.sigma_side_m, rear_m: hub.sigma_rear_m },
            hub.size_factor_min,
            hub.size_factor_max,
        );
        // One person near the start of the map, one cell cleaned near its end.
        soil.add_stencils(&g, &[(20, 10, cache.get(0.3, 1.0, false))], 1.0);
        let last = g.len() - 1;
        soil.clear(last);
        soil.set(last - 1, 5.0);
        let second = soil.take();
        assert_eq!(second.dense(), soil.to_vec());
        assert!(soil.iter().take(CHUNK * 2).any(|&c| c > 0.0), "the kernel landed");
        let n = g.len().div_ceil(CHUNK);
        let shared = first.shared_with(&second);
        assert!(shared > 0 && shared < n, "{shared} of {n} chunks shared");
        // Nothing written: the same chunks again.
        assert_eq!(second.shared_with(&soil.take()), n);
        // Restored whole: copied whole.
        soil.replace(vec![1.0; g.len()]);
        assert_eq!(soil.take().dense(), vec![1.0; g.len()]);
    }
}
