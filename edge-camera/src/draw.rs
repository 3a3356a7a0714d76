//! Local pictures on the camera node: skeletons and boxes (`detect --overlay`), and the
//! hub's heat or risk drawn back onto the camera's own frames (`overlay`). They are written
//! to local files only; nothing here is ever published.

use std::path::Path;

use anyhow::Context;
use perception::coco;
use proto::Heatmap;
use site::CameraModel;

/// COCO's limbs, as keypoint index pairs.
const LIMBS: [(usize, usize); 16] = [
    (coco::NOSE, 1),
    (coco::NOSE, 2),
    (1, 3),
    (2, 4),
    (coco::L_SHOULDER, coco::R_SHOULDER),
    (coco::L_SHOULDER, 7),
    (7, 9),
    (coco::R_SHOULDER, 8),
    (8, 10),
    (coco::L_SHOULDER, coco::L_HIP),
    (coco::R_SHOULDER, coco::R_HIP),
    (coco::L_HIP, coco::R_HIP),
    (coco::L_HIP, 13),
    (13, coco::L_ANKLE),
    (coco::R_HIP, 14),
    (14, coco::R_ANKLE),
];

/// An RGB picture to draw on.
#[derive(Debug, Clone)]
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// A canvas over a copy of a decoded frame (`rgb` is `width * height * 3` bytes).
    pub fn from_rgb(rgb: &[u8], width: u32, height: u32) -> anyhow::Result<Canvas> {
        anyhow::ensure!(rgb.len() == (width * height * 3) as usize, "frame is not {width}x{height} RGB");
        Ok(Canvas { width, height, rgb: rgb.to_vec() })
    }

    /// Mixes `c` into pixel (x, y) with weight `alpha` (0 keeps the pixel, 1 replaces it).
    pub fn blend(&mut self, x: i64, y: i64, c: [u8; 3], alpha: f32) {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return;
        }
        let k = ((y as u32 * self.width + x as u32) * 3) as usize;
        let a = alpha.clamp(0.0, 1.0);
        for (i, ch) in c.iter().enumerate() {
            let old = f32::from(self.rgb[k + i]);
            self.rgb[k + i] = (old + (f32::from(*ch) - old) * a).round() as u8;
        }
    }

    /// A line `w` pixels thick.
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], c: [u8; 3], w: i64) {
        let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as i64).clamp(1, 10_000);
        for s in 0..=n {
            let t = s as f64 / n as f64;
            let (x, y) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
            for dy in -(w / 2)..=(w - 1) / 2 {
                for dx in -(w / 2)..=(w - 1) / 2 {
                    self.blend(x.round() as i64 + dx, y.round() as i64 + dy, c, 1.0);
                }
            }
        }
    }

    /// A filled disc of radius `r` pixels.
    pub fn disc(&mut self, centre: [f64; 2], r: f64, c: [u8; 3], alpha: f32) {
        let (cx, cy) = (centre[0].round() as i64, centre[1].round() as i64);
        let ri = r.ceil() as i64;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                if ((dx * dx + dy * dy) as f64) <= r * r {
                    self.blend(cx + dx, cy + dy, c, alpha);
                }
            }
        }
    }

    /// The outline of a box [x0, y0, x1, y1].
    pub fn rect(&mut self, b: [f32; 4], c: [u8; 3]) {
        let [x0, y0, x1, y1] = b.map(f64::from);
        for (p, q) in [([x0, y0], [x1, y0]), ([x1, y0], [x1, y1]), ([x1, y1], [x0, y1]), ([x0, y1], [x0, y0])] {
            self.line(p, q, c, 2);
        }
    }

    /// A pose: the limbs between keypoints scored at least `min_score`, and the keypoints.
    pub fn skeleton(&mut self, k: &[[f32; 3]; 17], min_score: f32, c: [u8; 3]) {
        let xy = |i: usize| [f64::from(k[i][0]), f64::from(k[i][1])];
        for (a, b) in LIMBS {
            if k[a][2] >= min_score && k[b][2] >= min_score {
                self.line(xy(a), xy(b), c, 2);
            }
        }
        for (i, p) in k.iter().enumerate() {
            if p[2] >= min_score {
                self.disc(xy(i), 2.5, [255, 255, 255], 1.0);
            }
        }
    }

    /// Writes the canvas as an RGB PNG.
    pub fn save_png(&self, path: &Path) -> anyhow::Result<()> {
        let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().with_context(|| format!("writing {}", path.display()))?;
        w.write_image_data(&self.rgb).with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }
}

/// Per image pixel, the heatmap cell the floor under it falls in (None: sky, walls above
/// the horizon, or off the grid). The camera is fixed, so this is worked out once per map
/// geometry: the floor point of a pixel is where its ray meets z = 0, the inverse of the
/// camera's ground homography.
#[derive(Debug, Clone)]
pub struct FloorLookup {
    width: u32,
    cells: Vec<Option<u32>>,
    key: (u32, u32, u64, u64, u64),
}

impl FloorLookup {
    pub fn new(model: &CameraModel, map: &Heatmap) -> FloorLookup {
        let (w, h) = (model.width, model.height);
        let mut cells = Vec::with_capacity((w * h) as usize);
        for v in 0..h {
            for u in 0..w {
                let cell = model.pixel_to_plane(f64::from(u) + 0.5, f64::from(v) + 0.5, 0.0).and_then(|p| {
                    let i = ((p.x - map.origin_m[0]) / map.resolution_m).floor();
                    let j = ((p.y - map.origin_m[1]) / map.resolution_m).floor();
                    let inside = i >= 0.0 && j >= 0.0 && i < f64::from(map.width) && j < f64::from(map.height);
                    inside.then(|| j as u32 * map.width + i as u32)
                });
                cells.push(cell);
            }
        }
        FloorLookup { width: w, cells, key: Self::key_of(map) }
    }

    fn key_of(map: &Heatmap) -> (u32, u32, u64, u64, u64) {
        (map.width, map.height, map.origin_m[0].to_bits(), map.origin_m[1].to_bits(), map.resolution_m.to_bits())
    }

    /// Whether `map` has the grid this lookup was made for.
    pub fn fits(&self, map: &Heatmap) -> bool {
        self.key == Self::key_of(map) && map.cells.len() == (map.width * map.height) as usize
    }

    /// The cell under pixel (u, v).
    pub fn cell(&self, u: u32, v: u32) -> Option<u32> {
        self.cells.get((v * self.width + u) as usize).copied().flatten()
    }
}

/// Draws `map` over the floor the canvas shows: each cell's heat over the grid's maximum on
/// an inferno-like ramp, more opaque where hotter; zero heat leaves the frame as it is.
pub fn heat(canvas: &mut Canvas, lookup: &FloorLookup, map: &Heatmap) {
    let max = map.cells.iter().copied().fold(0.0f32, f32::max);
    if max <= 0.0 || !lookup.fits(map) {
        return;
    }
    for v in 0..canvas.height {
        for u in 0..canvas.width {
            let Some(c) = lookup.cell(u, v) else { continue };
            let x = map.cells[c as usize] / max;
            if x > 0.0 {
                canvas.blend(i64::from(u), i64::from(v), ramp(x), 0.25 + 0.45 * x);
            }
        }
    }
}

/// An inferno-like ramp from dark purple through red to yellow, for `t` in [0, 1].
pub fn ramp(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] =
        [[40.0, 11.0, 84.0], [120.0, 28.0, 109.0], [212.0, 72.0, 66.0], [250.0, 155.0, 6.0], [252.0, 255.0, 164.0]];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let k = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - k as f32;
    [0, 1, 2].map(|c| (STOPS[k][c] * (1.0 - f) + STOPS[k + 1][c] * f).round() as u8)
}

/// A colour per group label, and grey for people in no group.
pub fn group_colour(label: Option<usize>) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 6] =
        [[0, 200, 255], [120, 255, 80], [255, 120, 220], [255, 230, 0], [160, 120, 255], [0, 255, 180]];
    label.map_or([200, 200, 200], |g| PALETTE[g % PALETTE.len()])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraModel {
        let site = site::Site::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"))
            .expect("site");
        CameraModel::from_config(&site.config.cameras[0])
    }

    fn grid(cells: Vec<f32>, w: u32, h: u32) -> Heatmap {
        Heatmap {
            version: 1,
            window: "all".into(),
            stamp_ns: 0,
            origin_m: [0.0, 0.0],
            resolution_m: 1.0,
            width: w,
            height: h,
            cells,
        }
    }

    #[test]
    fn a_hot_cell_lands_where_the_camera_sees_its_floor() {
        let model = cam();
        let (w, h) = (16u32, 12u32);
        let mut cells = vec![0.0; (w * h) as usize];
        let hot = [5.5, 4.5];
        cells[(4 * w + 5) as usize] = 3.0;
        let map = grid(cells, w, h);
        let lookup = FloorLookup::new(&model, &map);
        let mut canvas = Canvas {
            width: model.width,
            height: model.height,
            rgb: vec![0; (model.width * model.height * 3) as usize],
        };
        heat(&mut canvas, &lookup, &map);
        // The cell's centre, projected: coloured; a pixel far from it: untouched.
        let (u, v, _) = model.project(&nalgebra::Point3::new(hot[0], hot[1], 0.0)).expect("in view");
        let k = ((v as u32 * model.width + u as u32) * 3) as usize;
        assert!(canvas.rgb[k..k + 3].iter().any(|&c| c > 0), "the hot cell was not drawn at its floor");
        let lit = canvas.rgb.chunks(3).filter(|p| p.iter().any(|&c| c > 0)).count();
        let total = (model.width * model.height) as usize;
        assert!(lit > 0 && lit < total / 4, "{lit} of {total} pixels coloured for one cell");
        // Every coloured pixel's floor point is in that cell.
        for v in 0..model.height {
            for u in 0..model.width {
                let k = ((v * model.width + u) * 3) as usize;
                if canvas.rgb[k..k + 3].iter().any(|&c| c > 0) {
                    assert_eq!(lookup.cell(u, v), Some(4 * w + 5));
                }
            }
        }
        // A heatmap on another grid is not drawn through this lookup.
        let other = grid(vec![1.0; 4], 2, 2);
        assert!(!lookup.fits(&other));
    }

    #[test]
    fn blending_and_lines_stay_inside_the_picture() {
        let mut c = Canvas { width: 10, height: 5, rgb: vec![100; 150] };
        c.blend(-1, 0, [255, 0, 0], 1.0);
        c.blend(0, 0, [200, 100, 0], 0.5);
        assert_eq!(&c.rgb[0..3], &[150, 100, 50]);
        c.line([-5.0, 2.0], [20.0, 2.0], [0, 0, 255], 1);
        assert!((0..10).all(|x| c.rgb[((2 * 10 + x) * 3 + 2) as usize] == 255));
        assert_eq!(ramp(0.0), [40, 11, 84]);
        assert_eq!(ramp(1.0), [252, 255, 164]);
    }
}
