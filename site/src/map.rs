//! The site's ROS map_server occupancy map (`map.yaml` + a PGM image).

use std::path::Path;

use serde::Deserialize;

use crate::SiteError;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MapYaml {
    image: String,
    resolution: f64,
    origin: [f64; 3],
    #[serde(default)]
    negate: u8,
    occupied_thresh: f64,
    free_thresh: f64,
    #[serde(default)]
    mode: Option<String>,
}

/// Cell state of the occupancy map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Occupancy {
    Free,
    Occupied,
    Unknown,
}

/// A ROS occupancy map. Pixel row 0 is the top of the image, the map's largest y.
#[derive(Debug, Clone)]
pub struct OccupancyMap {
    pub width: u32,
    pub height: u32,
    pub resolution_m: f64,
    /// Map-frame position of the lower-left pixel's corner (x, y); yaw must be 0.
    pub origin_m: [f64; 2],
    /// Grey values as in the image, row-major from the top row.
    pub pixels: Vec<u8>,
    cells: Vec<Occupancy>,
}

impl OccupancyMap {
    /// Loads `map.yaml` and the image it names (relative to the YAML's directory).
    pub fn load(yaml_path: &Path) -> Result<OccupancyMap, SiteError> {
        let text = std::fs::read_to_string(yaml_path)
            .map_err(|source| SiteError::Io { file: yaml_path.to_path_buf(), source })?;
        let at = |line: usize, message: String| SiteError::At { file: yaml_path.to_path_buf(), line, message };
        let y: MapYaml = serde_yaml::from_str(&text).map_err(|e| {
            let line = e.location().map(|l| l.line()).unwrap_or(1);
            at(line, e.to_string())
        })?;
        let line_of = |key: &str| crate::line_of(&text, key);
        if !(y.resolution.is_finite() && y.resolution > 0.0) {
            return Err(at(line_of("resolution"), "resolution must be positive".into()));
        }
        if y.origin[2] != 0.0 {
            return Err(at(line_of("origin"), "a rotated map origin is not supported".into()));
        }
        if !(0.0..=1.0).contains(&y.free_thresh)
            || !(0.0..=1.0).contains(&y.occupied_thresh)
            || y.free_thresh >= y.occupied_thresh
        {
            return Err(at(line_of("free_thresh"), "need 0 <= free_thresh < occupied_thresh <= 1".into()));
        }
        if let Some(mode) = &y.mode {
            if mode != "trinary" {
                return Err(at(line_of("mode"), format!("map mode `{mode}` is not supported")));
            }
        }
        let dir = yaml_path.parent().unwrap_or(Path::new("."));
        let image_path = dir.join(&y.image);
        let bytes = std::fs::read(&image_path).map_err(|source| SiteError::Io { file: image_path.clone(), source })?;
        let (width, height, pixels) =
            parse_pgm(&bytes).map_err(|message| SiteError::Whole { file: image_path.clone(), message })?;
        let cells = pixels
            .iter()
            .map(|&v| {
                let occ = if y.negate == 0 { f64::from(255 - v) / 255.0 } else { f64::from(v) / 255.0 };
                if occ > y.occupied_thresh {
                    Occupancy::Occupied
                } else if occ < y.free_thresh {
                    Occupancy::Free
                } else {
                    Occupancy::Unknown
                }
            })
            .collect();
        Ok(OccupancyMap {
            width,
            height,
            resolution_m: y.resolution,
            origin_m: [y.origin[0], y.origin[1]],
            pixels,
            cells,
        })
    }

    pub fn width_m(&self) -> f64 {
        f64::from(self.width) * self.resolution_m
    }

    pub fn height_m(&self) -> f64 {
        f64::from(self.height) * self.resolution_m
    }

    /// Whether (x, y) lies on the map at all.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        self.pixel_of(x, y).is_some()
    }

    /// The image pixel (column, row) holding map point (x, y).
    pub fn pixel_of(&self, x: f64, y: f64) -> Option<(u32, u32)> {
        let fx = (x - self.origin_m[0]) / self.resolution_m;
        let fy = (y - self.origin_m[1]) / self.resolution_m;
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (px, from_bottom) = (fx.floor() as u64, fy.floor() as u64);
        if px >= u64::from(self.width) || from_bottom >= u64::from(self.height) {
            return None;
        }
        Some((px as u32, self.height - 1 - from_bottom as u32))
    }

    pub fn occupancy(&self, x: f64, y: f64) -> Occupancy {
        match self.pixel_of(x, y) {
            Some((px, py)) => self.cells[(py * self.width + px) as usize],
            None => Occupancy::Unknown,
        }
    }

    pub fn is_free(&self, x: f64, y: f64) -> bool {
        self.occupancy(x, y) == Occupancy::Free
    }

    /// Whether every map pixel within `clearance_m` of the axis-aligned box
    /// [x0, x1] x [y0, y1] is free.
    pub fn box_is_free(&self, x0: f64, y0: f64, x1: f64, y1: f64, clearance_m: f64) -> bool {
        let r = self.resolution_m;
        let (x0, y0, x1, y1) = (x0 - clearance_m, y0 - clearance_m, x1 + clearance_m, y1 + clearance_m);
        let nx = ((x1 - x0) / r).ceil().max(1.0) as usize;
        let ny = ((y1 - y0) / r).ceil().max(1.0) as usize;
        (0..=ny).all(|b| {
            let y = (y0 + b as f64 * r).min(y1 - 1e-9);
            (0..=nx).all(|a| {
                let x = (x0 + a as f64 * r).min(x1 - 1e-9);
                self.is_free(x, y)
            })
        })
    }
}

/// Parses a binary (P5) or ASCII (P2) 8-bit PGM.
fn parse_pgm(bytes: &[u8]) -> Result<(u32, u32, Vec<u8>), String> {
    let mut pos = 0usize;
    let mut token = || -> Result<String, String> {
        loop {
            while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos < bytes.len() && bytes[pos] == b'#' {
                while pos < bytes.len() && bytes[pos] != b'\n' {
                    pos += 1;
                }
                continue;
            }
            break;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        if start == pos {
            return Err("unexpected end of PGM header".into());
        }
        Ok(String::from_utf8_lossy(&bytes[start..pos]).into_owned())
    };
    let magic = token()?;
    let num = |s: String, what: &str| s.parse::<u32>().map_err(|_| format!("bad PGM {what} `{s}`"));
    let width = num(token()?, "width")?;
    let height = num(token()?, "height")?;
    let maxval = num(token()?, "maxval")?;
    if maxval != 255 {
        return Err(format!("PGM maxval {maxval} is not supported (need 255)"));
    }
    if width == 0 || height == 0 || u64::from(width) * u64::from(height) > 100_000_000 {
        return Err(format!("PGM size {width}x{height} is out of range"));
    }
    let n = (width * height) as usize;
    let pixels = match magic.as_str() {
        "P5" => {
            let start = pos + 1;
            let data = bytes.get(start..start + n).ok_or("PGM pixel data is truncated")?;
            data.to_vec()
        }
        "P2" => {
            let mut v = Vec::with_capacity(n);
            for _ in 0..n {
                let t = token()?;
                v.push(t.parse::<u8>().map_err(|_| format!("bad PGM pixel `{t}`"))?);
            }
            v
        }
        other => return Err(format!("not a PGM file (magic `{other}`)")),
    };
    Ok((width, height, pixels))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pgm_header_errors_are_reported() {
        assert!(parse_pgm(b"P6\n2 2\n255\n").is_err());
        assert!(parse_pgm(b"P5\n2 2\n255\n\x00").is_err());
        assert!(parse_pgm(b"P5\n2 2\n65535\n").is_err());
        let (w, h, px) = parse_pgm(b"P5\n# c\n2 1\n255\n\x01\x02").expect("valid pgm");
        assert_eq!((w, h, px), (2, 1, vec![1, 2]));
        let (_, _, px) = parse_pgm(b"P2\n2 1\n255\n7 9\n").expect("valid ascii pgm");
        assert_eq!(px, vec![7, 9]);
    }
}
