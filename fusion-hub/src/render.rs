//! Heatmap pictures: the heat over the site's map image, with a colour scale labelled with
//! its minimum and maximum.

use site::{GridGeometry, OccupancyMap};

/// Map pixels are drawn this many screen pixels wide.
const SCALE: u32 = 2;
const BAR_W: u32 = 70;

/// The colour scale: each end fixed, or (None) the grid's own min (of non-zero cells) and max.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Scale {
    pub min: Option<f32>,
    pub max: Option<f32>,
}

/// Renders `cells` (in `geom`) over `map` as an RGB PNG. By default the colour scale spans
/// the grid's min-to-max interval (the robot paper's rendering); zero heat is transparent.
pub fn render_png(map: &OccupancyMap, geom: &GridGeometry, cells: &[f32], scale: Scale) -> Vec<u8> {
    let (mw, mh) = (map.width * SCALE, map.height * SCALE);
    let (w, h) = (mw + BAR_W, mh.max(120));
    let mut rgb = vec![255u8; (w * h * 3) as usize];
    let max = scale.max.unwrap_or_else(|| cells.iter().copied().fold(0.0f32, f32::max));
    let min = cells.iter().copied().filter(|c| *c > 0.0).fold(f32::INFINITY, f32::min);
    let min = scale.min.unwrap_or(if min.is_finite() { min } else { 0.0 });
    for py in 0..mh {
        for px in 0..mw {
            let (mx, my) = (px / SCALE, py / SCALE);
            let grey = f32::from(map.pixels[(my * map.width + mx) as usize]);
            // The map-frame point at this pixel's centre (image row 0 is the top).
            let x = map.origin_m[0] + (f64::from(mx) + 0.5) * map.resolution_m;
            let y = map.origin_m[1] + (f64::from(map.height - 1 - my) + 0.5) * map.resolution_m;
            let heat = geom.cell_of(x, y).map(|(i, j)| cells[geom.index(i, j)]).unwrap_or(0.0);
            let base = [grey * 0.85 + 30.0; 3];
            let c = if heat > 0.0 && max > 0.0 {
                let t = if max > min { (heat - min) / (max - min) } else { 1.0 };
                let col = colour(t);
                // Faint heat stays faint: opacity grows with the square root of the level.
                let a = 0.9 * t.clamp(0.0, 1.0).sqrt();
                [0, 1, 2].map(|k| base[k] * (1.0 - a) + col[k] * a)
            } else {
                base
            };
            put(&mut rgb, w, px, py, c.map(|v| v.clamp(0.0, 255.0) as u8));
        }
    }
    // Colour bar: max at the top, min at the bottom.
    let (bx, by0, by1) = (mw + 10, 16u32, mh.max(120) - 16);
    for py in by0..by1 {
        let t = 1.0 - (py - by0) as f32 / (by1 - by0 - 1).max(1) as f32;
        let c = colour(t).map(|v| v as u8);
        for px in bx..bx + 16 {
            put(&mut rgb, w, px, py, c);
        }
    }
    draw_text(&mut rgb, w, bx, 4, &label(max));
    draw_text(&mut rgb, w, bx, by1 + 4, &label(min));
    encode_png(w, h, &rgb)
}

/// Sets pixel (x, y) of a `w`-wide RGB image; outside it, nothing.
pub fn put(rgb: &mut [u8], w: u32, x: u32, y: u32, c: [u8; 3]) {
    let k = ((y * w + x) * 3) as usize;
    if k + 3 <= rgb.len() {
        rgb[k..k + 3].copy_from_slice(&c);
    }
}

fn label(v: f32) -> String {
    if v >= 100.0 {
        format!("{v:.0}")
    } else if v >= 1.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.4}")
    }
}

/// An inferno-like ramp from dark purple through red to yellow.
fn colour(t: f32) -> [f32; 3] {
    const STOPS: [[f32; 3]; 5] =
        [[40.0, 11.0, 84.0], [120.0, 28.0, 109.0], [212.0, 72.0, 66.0], [250.0, 155.0, 6.0], [252.0, 255.0, 164.0]];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let k = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - k as f32;
    [0, 1, 2].map(|c| STOPS[k][c] * (1.0 - f) + STOPS[k + 1][c] * f)
}

/// A 3x5 pixel font for digits, '.', '-' and 'e', drawn at 2x.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'e' => [0, 7, 7, 4, 7],
        _ => [0; 5],
    }
}

/// `s` in the 3x5 font at 2x, its top left at (x0, y0).
pub fn draw_text(rgb: &mut [u8], w: u32, x0: u32, y0: u32, s: &str) {
    for (n, c) in s.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3u32 {
                if bits & (4 >> col) != 0 {
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        put(rgb, w, x0 + n as u32 * 8 + col * 2 + dx, y0 + row as u32 * 2 + dy, [0, 0, 0]);
                    }
                }
            }
        }
    }
}

/// An RGB image as PNG (empty, logged, if encoding fails).
pub fn encode_png(w: u32, h: u32, rgb: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let written = enc.write_header().and_then(|mut wr| wr.write_image_data(rgb));
        if let Err(error) = written {
            tracing::error!(%error, "PNG encoding failed");
            return Vec::new();
        }
    }
    out
}

/// `fusion-hub render`: reads a heatmap JSON file, checks it against the site's grid and
/// writes the PNG.
pub fn render_file(
    site_dir: &std::path::Path,
    heatmap: &std::path::Path,
    png: &std::path::Path,
    min: Option<f32>,
    max: Option<f32>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let site = site::Site::load(site_dir)?;
    let bytes = std::fs::read(heatmap).with_context(|| format!("reading {}", heatmap.display()))?;
    let map: proto::Heatmap =
        proto::decode(&bytes, proto::Format::Json).with_context(|| format!("{}", heatmap.display()))?;
    let g = site.grid;
    anyhow::ensure!(
        map.width == g.width && map.height == g.height && (map.resolution_m - g.resolution_m).abs() < 1e-9,
        "{}: a {}x{} grid at {} m does not fit site `{}` ({}x{} at {} m)",
        heatmap.display(),
        map.width,
        map.height,
        map.resolution_m,
        site.id(),
        g.width,
        g.height,
        g.resolution_m
    );
    std::fs::write(png, render_png(&site.map, &g, &map.cells, Scale { min, max }))
        .with_context(|| format!("writing {}", png.display()))
}
