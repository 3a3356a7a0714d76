//! Depth at a keypoint, as the robot paper's eq. 1: the depth values of a 10x10 window
//! centred on the joint's pixel, averaged over the valid pixels only (0, NaN and
//! out-of-range values are not depth). A median over the same window is the robust
//! alternative (`eval --depth median` measures both).

/// A depth image: 16UC1 millimetres or 32FC1 metres, row-major.
#[derive(Debug, Clone, PartialEq)]
pub enum DepthData {
    Mm16(Vec<u16>),
    M32(Vec<f32>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: DepthData,
}

/// How the window's valid values become one depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Window {
    /// The paper's eq. 1: the mean of the valid pixels.
    Mean,
    /// The median of the valid pixels.
    Median,
}

/// The paper's window side, pixels.
pub const WINDOW_PX: i64 = 10;
/// A window with fewer valid pixels than this gives no depth.
pub const MIN_VALID: usize = 10;
/// Depth values outside this range are not valid.
pub const VALID_M: (f64, f64) = (0.2, 20.0);

impl DepthImage {
    /// Metres at pixel (i, j), None when invalid or off the image.
    pub fn at(&self, i: i64, j: i64) -> Option<f64> {
        if i < 0 || j < 0 || i >= i64::from(self.width) || j >= i64::from(self.height) {
            return None;
        }
        let k = (j * i64::from(self.width) + i) as usize;
        let m = match &self.data {
            DepthData::Mm16(v) => f64::from(*v.get(k)?) / 1000.0,
            DepthData::M32(v) => f64::from(*v.get(k)?),
        };
        (m.is_finite() && m >= VALID_M.0 && m <= VALID_M.1).then_some(m)
    }

    /// Depth at the continuous pixel position (u, v): the `WINDOW_PX` square whose centre
    /// is nearest (u, v), reduced by `how` over its valid pixels.
    pub fn window(&self, u: f64, v: f64, how: Window) -> Option<f64> {
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        let half = WINDOW_PX / 2;
        let (i0, j0) = ((u.round() as i64) - half, (v.round() as i64) - half);
        let mut vals = Vec::with_capacity((WINDOW_PX * WINDOW_PX) as usize);
        for j in j0..j0 + WINDOW_PX {
            for i in i0..i0 + WINDOW_PX {
                if let Some(d) = self.at(i, j) {
                    vals.push(d);
                }
            }
        }
        if vals.len() < MIN_VALID {
            return None;
        }
        Some(match how {
            Window::Mean => vals.iter().sum::<f64>() / vals.len() as f64,
            Window::Median => {
                vals.sort_by(f64::total_cmp);
                let n = vals.len();
                if n % 2 == 1 {
                    vals[n / 2]
                } else {
                    (vals[n / 2 - 1] + vals[n / 2]) / 2.0
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(f: impl Fn(u32, u32) -> u16) -> DepthImage {
        let (w, h) = (40u32, 30u32);
        DepthImage { width: w, height: h, data: DepthData::Mm16((0..w * h).map(|k| f(k % w, k / w)).collect()) }
    }

    #[test]
    fn the_window_is_ten_by_ten_and_skips_invalid_pixels() {
        // 2 m everywhere except a 3x3 hole of zeros at (20, 15): the mean stays 2 m.
        let img = image(|i, j| if (19..22).contains(&i) && (14..17).contains(&j) { 0 } else { 2000 });
        assert_eq!(img.window(20.0, 15.0, Window::Mean), Some(2.0));
        // A value 1 px outside the 10x10 window never counts; one just inside does.
        // Window at (20, 15): columns 15..25, rows 10..20.
        let edge = |ci: u32| image(move |i, j| if i == ci && j == 12 { 3000 } else { 2000 });
        assert_eq!(edge(25).window(20.0, 15.0, Window::Mean), Some(2.0));
        let inside = edge(24).window(20.0, 15.0, Window::Mean).expect("depth");
        assert!((inside - 2.01).abs() < 1e-9, "{inside}");
        // All but 9 invalid: no depth.
        let sparse = image(|i, j| if (19..22).contains(&i) && (14..17).contains(&j) { 2000 } else { 0 });
        assert_eq!(sparse.window(20.0, 15.0, Window::Mean), None);
        // 32FC1 metres, NaN invalid.
        let f = DepthImage { width: 20, height: 20, data: DepthData::M32(vec![f32::NAN; 400]) };
        assert_eq!(f.window(10.0, 10.0, Window::Median), None);
    }

    #[test]
    fn the_median_ignores_background_a_mean_is_pulled_by() {
        // The left 30 % of the window sees a wall 6 m back, the rest a body at 2 m.
        let img = image(|i, _| if i < 18 { 6000 } else { 2000 });
        let mean = img.window(20.0, 15.0, Window::Mean).expect("mean");
        let median = img.window(20.0, 15.0, Window::Median).expect("median");
        assert!((mean - 3.2).abs() < 1e-9, "{mean}");
        assert_eq!(median, 2.0);
    }
}
