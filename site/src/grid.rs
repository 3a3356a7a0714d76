//! The heat grid's geometry: cell (i, j) centred at origin + ((i+0.5)·res, (j+0.5)·res).

use crate::OccupancyMap;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridGeometry {
    pub origin_m: [f64; 2],
    pub resolution_m: f64,
    pub width: u32,
    pub height: u32,
}

impl GridGeometry {
    /// A grid of `resolution_m` cells covering the whole map.
    pub fn over_map(map: &OccupancyMap, resolution_m: f64) -> GridGeometry {
        GridGeometry {
            origin_m: map.origin_m,
            resolution_m,
            width: (map.width_m() / resolution_m - 1e-9).ceil() as u32,
            height: (map.height_m() / resolution_m - 1e-9).ceil() as u32,
        }
    }

    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cell holding map point (x, y).
    pub fn cell_of(&self, x: f64, y: f64) -> Option<(u32, u32)> {
        let fi = (x - self.origin_m[0]) / self.resolution_m;
        let fj = (y - self.origin_m[1]) / self.resolution_m;
        if !(fi >= 0.0 && fj >= 0.0 && fi < f64::from(self.width) && fj < f64::from(self.height)) {
            return None;
        }
        Some((fi as u32, fj as u32))
    }

    pub fn index(&self, i: u32, j: u32) -> usize {
        j as usize * self.width as usize + i as usize
    }

    pub fn centre(&self, i: u32, j: u32) -> [f64; 2] {
        [
            self.origin_m[0] + (f64::from(i) + 0.5) * self.resolution_m,
            self.origin_m[1] + (f64::from(j) + 0.5) * self.resolution_m,
        ]
    }

    /// Which cells are free floor: every map pixel inside the cell is free.
    pub fn free_cells(&self, map: &OccupancyMap) -> Vec<bool> {
        let h = self.resolution_m / 2.0;
        (0..self.height)
            .flat_map(|j| (0..self.width).map(move |i| (i, j)))
            .map(|(i, j)| {
                let [x, y] = self.centre(i, j);
                map.box_is_free(x - h + 1e-6, y - h + 1e-6, x + h - 1e-6, y + h - 1e-6, 0.0)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_and_centres_agree() {
        let g = GridGeometry { origin_m: [1.0, -2.0], resolution_m: 0.1, width: 10, height: 5 };
        assert_eq!(g.cell_of(1.05, -1.95), Some((0, 0)));
        assert_eq!(g.cell_of(1.99, -1.51), Some((9, 4)));
        assert_eq!(g.cell_of(2.01, -1.9), None);
        assert_eq!(g.cell_of(0.99, -1.9), None);
        let c = g.centre(3, 2);
        assert!((c[0] - 1.35).abs() < 1e-12 && (c[1] + 1.75).abs() < 1e-12);
        assert_eq!(g.index(3, 2), 23);
    }
}
