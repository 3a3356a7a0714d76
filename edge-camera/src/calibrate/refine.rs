//! Calibration that keeps refining while the camera runs, and the CSV files `calibrate`
//! reads (head/feet points, pixel/floor pairs).

use super::{auto, centred, head_error, AutoOptions, Calibration, HeadFeet, PixelFloor};

/// Calibration that goes on refining while the camera runs: the standing people it sees
/// are kept (the newest `capacity`), and every `every` new ones Algorithm 1 runs again on
/// them. A refit replaces the calibration in use when it re-projects those people's heads
/// from their feet (the paper's Δ) at least as well; a manual calibration is never replaced. `residual` and `samples` of the calibration in use say how sure it is.
#[derive(Debug, Clone)]
pub struct Refiner {
    pub current: Calibration,
    points: std::collections::VecDeque<HeadFeet>,
    fresh: usize,
    every: usize,
    capacity: usize,
    options: AutoOptions,
    pub refits: u64,
    pub adopted: u64,
}

impl Refiner {
    pub fn new(current: Calibration, options: AutoOptions, every: usize, capacity: usize) -> Refiner {
        Refiner {
            current,
            points: std::collections::VecDeque::new(),
            fresh: 0,
            every: every.max(1),
            capacity: capacity.max(every.max(1)),
            options,
            refits: 0,
            adopted: 0,
        }
    }

    /// Takes one standing person; returns the new calibration when a refit was adopted.
    pub fn add(&mut self, p: HeadFeet) -> Option<&Calibration> {
        if self.current.method != "auto" {
            return None;
        }
        if self.points.len() == self.capacity {
            self.points.pop_front();
        }
        self.points.push_back(p);
        self.fresh += 1;
        if self.fresh < self.every {
            return None;
        }
        self.fresh = 0;
        self.refits += 1;
        let pts: Vec<HeadFeet> = self.points.iter().copied().collect();
        let new = auto(&pts, self.current.width, self.current.height, &self.options).ok()?;
        // Both judged on the same people, the newest: heads re-projected from their feet.
        let people = centred(&pts, self.current.width, self.current.height);
        let err = |c: &Calibration| {
            head_error(&people, c.focal_px, c.tilt_rad, c.height_m, self.options.head_height_m).unwrap_or(f64::INFINITY)
        };
        let c = &self.current;
        if err(&new) <= err(c) {
            let (pos_m, yaw_rad) = (c.pos_m, c.yaw_rad);
            self.current = Calibration { pos_m, yaw_rad, ..new };
            self.adopted += 1;
            return Some(&self.current);
        }
        None
    }
}

/// Head/feet rows of a `frame,track,head_u,head_v,feet_u,feet_v` CSV.
pub fn read_points_csv(text: &str) -> Result<Vec<HeadFeet>, String> {
    let rows = csv_rows(text, &["frame", "track", "head_u", "head_v", "feet_u", "feet_v"])?;
    Ok(rows.into_iter().map(|r| HeadFeet { head: [r[2], r[3]], feet: [r[4], r[5]] }).collect())
}

/// Pixel/floor rows of a `u,v,x_m,y_m` CSV.
pub fn read_pairs_csv(text: &str) -> Result<Vec<PixelFloor>, String> {
    let rows = csv_rows(text, &["u", "v", "x_m", "y_m"])?;
    Ok(rows.into_iter().map(|r| ([r[0], r[1]], [r[2], r[3]])).collect())
}

fn csv_rows(text: &str, header: &[&str]) -> Result<Vec<Vec<f64>>, String> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (_, head) = lines.next().ok_or("empty file")?;
    let got: Vec<&str> = head.split(',').map(str::trim).collect();
    if got != header {
        return Err(format!("line 1: header must be `{}`, found `{}`", header.join(","), head.trim()));
    }
    lines
        .map(|(i, l)| {
            let vals: Result<Vec<f64>, _> = l.split(',').map(|v| v.trim().parse::<f64>()).collect();
            match vals {
                Ok(v) if v.len() == header.len() && v.iter().all(|x| x.is_finite()) => Ok(v),
                Ok(v) => Err(format!("line {}: {} finite numbers expected, found {}", i + 1, header.len(), v.len())),
                Err(e) => Err(format!("line {}: {e}", i + 1)),
            }
        })
        .collect()
}
