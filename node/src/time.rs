//! Time and shutdown, both injected: logic takes a `Clock`, `run` takes a shutdown future.

use std::time::{SystemTime, UNIX_EPOCH};

/// Unix time in nanoseconds.
pub fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// The sequence number before a source's first frame: the wall clock in milliseconds.
///
/// The hub takes a source's frames in sequence order and refuses one it has seen, so a
/// source that restarts must carry on above its old numbers; starting from the clock does
/// that without a state file, since no source sends 1000 frames a second.
pub fn seq_base() -> u64 {
    now_ns() / 1_000_000
}

/// A source of Unix time, so logic can be driven by a test or a recording.
pub trait Clock: Send + Sync {
    fn now_ns(&self) -> u64;
}

/// The system's wall clock.
#[derive(Debug, Clone, Copy, Default)]
pub struct WallClock;

impl Clock for WallClock {
    fn now_ns(&self) -> u64 {
        now_ns()
    }
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(s) => s,
            Err(error) => {
                tracing::warn!(%error, "Cannot listen for SIGTERM; Ctrl-C only");
                let _ = ctrl_c.await;
                return;
            }
        };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

/// The shared clock of simulated processes: simulated time `t_s` runs `time_scale` times
/// faster than the wall clock from `epoch_ns`, and a frame taken at `t_s` is stamped
/// `epoch_ns + t_s`. Processes given the same epoch and scale agree on the simulation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimClock {
    pub epoch_ns: u64,
    pub time_scale: f64,
}

impl SimClock {
    /// Simulated seconds since the epoch, now.
    pub fn sim_now_s(&self) -> f64 {
        now_ns().saturating_sub(self.epoch_ns) as f64 / 1e9 * self.time_scale
    }

    /// The Unix stamp of simulated time `t_s`.
    pub fn stamp_ns(&self, t_s: f64) -> u64 {
        self.epoch_ns + (t_s.max(0.0) * 1e9) as u64
    }

    /// A process more than a simulated second behind skips whole steps of `step_s` rather
    /// than drifting; returns the new time and how many steps were skipped (to count).
    pub fn catch_up(&self, t_s: f64, step_s: f64) -> (f64, u64) {
        let behind = self.sim_now_s() - t_s;
        if behind > 1.0 && step_s > 0.0 {
            let skip = (behind / step_s).floor();
            (t_s + skip * step_s, skip as u64)
        } else {
            (t_s, 0)
        }
    }

    /// Sleeps until simulated time `t_s` (returns at once if it has passed).
    pub async fn sleep_until(&self, t_s: f64) {
        let ahead_s = (t_s - self.sim_now_s()) / self.time_scale.max(1e-9);
        if ahead_s > 0.0 {
            tokio::time::sleep(std::time::Duration::from_secs_f64(ahead_s)).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_maps_and_catches_up() {
        // Simulated time 0 was 10 wall seconds ago, at 2x: it is now simulated 20 s.
        let c = SimClock { epoch_ns: now_ns() - 10_000_000_000, time_scale: 2.0 };
        let now = c.sim_now_s();
        assert!((20.0..20.5).contains(&now), "{now}");
        assert_eq!(c.stamp_ns(1.5), c.epoch_ns + 1_500_000_000);
        // Within a second of now: no skipping.
        assert_eq!(c.catch_up(19.5, 0.1), (19.5, 0));
        // Ten seconds behind with 0.5 s steps: about 20 steps skipped, landing within a
        // step of now and on the step grid.
        let (t, skipped) = c.catch_up(10.0, 0.5);
        assert!((19..=21).contains(&skipped), "{skipped}");
        assert!((t - (10.0 + 0.5 * skipped as f64)).abs() < 1e-9 && (now - t).abs() <= 0.6, "{t}");
    }
}
