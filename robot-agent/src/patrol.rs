//! The zig-zag patrol: lanes across the free floor, spaced by what the head camera can
//! see, joined by paths planned on the occupancy grid, driven under speed and acceleration
//! limits.

use nav::NavGrid;

/// Lane y-positions and, per lane, its free stretches' end points, alternating direction.
pub fn zigzag_waypoints(grid: &NavGrid, spacing_m: f64) -> Vec<[f64; 2]> {
    let (x0, y0, x1, y1) = grid.bounds();
    let spacing = spacing_m.max(0.3);
    let mut out = Vec::new();
    let mut y = y0 + spacing / 2.0;
    let mut forward = true;
    while y < y1 {
        let mut stretches = grid.free_stretches_x(y);
        stretches.retain(|(a, b)| b - a >= 0.5);
        if !stretches.is_empty() {
            if !forward {
                stretches.reverse();
            }
            for (a, b) in stretches {
                let (s, e) = if forward { (a, b) } else { (b, a) };
                out.push([s, y]);
                out.push([e, y]);
            }
            forward = !forward;
        }
        y += spacing;
    }
    let _ = (x0, x1);
    out
}

/// A planar base following a path under limits, stepped in simulated time.
#[derive(Debug, Clone)]
pub struct Base {
    pub pos: [f64; 2],
    pub yaw: f64,
    pub speed: f64,
    pub max_speed: f64,
    pub accel: f64,
    pub yaw_rate: f64,
}

impl Base {
    /// Moves toward `path[0]` for `dt` seconds, popping reached points. Returns the
    /// distance travelled. The base turns on the spot when facing far off its target and
    /// brakes so as to stop at the path's last point.
    pub fn step(&mut self, path: &mut Vec<[f64; 2]>, dt: f64) -> f64 {
        let Some(&target) = path.first() else {
            self.speed = 0.0;
            return 0.0;
        };
        let (dx, dy) = (target[0] - self.pos[0], target[1] - self.pos[1]);
        let d = dx.hypot(dy);
        // Corners are passed within 5 cm; the last point only once slow enough to stop.
        if d < 0.05 && (path.len() > 1 || self.speed <= self.accel * dt + 1e-9) {
            path.remove(0);
            if path.is_empty() {
                self.speed = 0.0;
            }
            return 0.0;
        }
        let want = if d < 1e-6 { self.yaw } else { dy.atan2(dx) };
        let err = (want - self.yaw + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        let turn = err.clamp(-self.yaw_rate * dt, self.yaw_rate * dt);
        self.yaw += turn;
        let remaining: f64 = d + path.windows(2).map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1])).sum::<f64>();
        let v_cap = if err.abs() > 0.5 { 0.0 } else { self.max_speed };
        // Brake to arrive within the 5 cm tolerance at no more than one step's worth of
        // speed, so stopping never exceeds the acceleration limit.
        let v_stop = (2.0 * self.accel * (remaining - 0.05).max(0.0)).sqrt().max(self.accel * dt);
        let target_v = v_cap.min(v_stop);
        self.speed = if self.speed < target_v {
            (self.speed + self.accel * dt).min(target_v)
        } else {
            (self.speed - self.accel * dt).max(target_v)
        };
        let step = (self.speed * dt).min(d);
        self.pos = [self.pos[0] + self.yaw.cos() * step, self.pos[1] + self.yaw.sin() * step];
        step
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base_respects_limits_and_arrives() {
        let mut b = Base { pos: [0.0, 0.0], yaw: 0.0, speed: 0.0, max_speed: 0.4, accel: 0.5, yaw_rate: 1.5 };
        let mut path = vec![[2.0, 0.0], [2.0, 1.0]];
        let mut prev = 0.0;
        for _ in 0..400 {
            b.step(&mut path, 0.1);
            assert!(b.speed <= 0.4 + 1e-9);
            assert!(
                (b.speed - prev).abs() <= 0.05 + 1e-9,
                "accel limit: {prev} -> {} at {:?} {path:?}",
                b.speed,
                b.pos
            );
            prev = b.speed;
        }
        assert!(path.is_empty(), "{path:?}");
        assert!((b.pos[0] - 2.0).abs() < 0.06 && (b.pos[1] - 1.0).abs() < 0.06, "{:?}", b.pos);
    }
}
