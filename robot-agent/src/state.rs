//! `--state PATH`: the patrol's place (the waypoint it is heading for, the base's pose, and
//! the last detection sequence number)
//! written atomically (temporary file + rename) whenever the goal changes and every few
//! seconds, and read back at start so a restarted robot resumes where it stopped. A file
//! that does not parse, or belongs to another patrol (other waypoint count), is counted
//! (`state_corrupt`) and the patrol starts clean.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::Patrol;
use node::Health;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PatrolState {
    pub version: u32,
    /// The waypoint the base was heading for.
    pub goal: usize,
    pub waypoints: usize,
    /// Base x, y (map, m) and yaw (rad).
    pub pose: [f64; 3],
    /// The last detection-frame sequence number sent: a restarted robot continues above
    /// it (the hub refuses sequence numbers that do not grow).
    #[serde(default)]
    pub seq: u64,
}

/// Saves a pose at most this often while the goal is unchanged (in saves, one per tick).
const SAVE_EVERY: u64 = 40;
/// A resumed robot's first sequence number is this far above the saved one: more than
/// the frames sent between two saves.
pub const SEQ_MARGIN: u64 = 100;

pub struct Keeper {
    path: PathBuf,
    /// The sequence number to continue from (0 on a clean start).
    pub resume_seq: u64,
    last_goal: Option<usize>,
    ticks: u64,
}

/// What reading the state file found.
#[derive(Debug, PartialEq)]
pub enum Loaded {
    Missing,
    Resumed(PatrolState),
    Corrupt(String),
}

pub fn load(path: &std::path::Path, waypoints: usize) -> Loaded {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Loaded::Missing,
        Err(e) => return Loaded::Corrupt(e.to_string()),
    };
    match serde_json::from_slice::<PatrolState>(&text) {
        Ok(s) if s.version != 1 => Loaded::Corrupt(format!("version {}", s.version)),
        Ok(s) if s.waypoints != waypoints || s.goal >= waypoints => Loaded::Corrupt(format!(
            "for a patrol of {} waypoints (goal {}), this one has {waypoints}",
            s.waypoints, s.goal
        )),
        Ok(s) if !s.pose.iter().all(|v| v.is_finite()) => Loaded::Corrupt("pose not finite".into()),
        Ok(s) => Loaded::Resumed(s),
        Err(e) => Loaded::Corrupt(e.to_string()),
    }
}

pub fn save(path: &std::path::Path, s: &PatrolState) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    let bytes = serde_json::to_vec_pretty(s).map_err(std::io::Error::other)?;
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)
}

impl Keeper {
    /// Reads `path` and, if it holds this patrol's state, puts the base back there.
    pub fn open(path: PathBuf, patrol: &mut Patrol, health: &Health) -> Keeper {
        let mut resume_seq = 0;
        match load(&path, patrol.waypoints.len()) {
            Loaded::Missing => tracing::info!(path = %path.display(), "No patrol state yet; starting the patrol"),
            Loaded::Resumed(s) => {
                patrol.next_wp = s.goal;
                patrol.base.pos = [s.pose[0], s.pose[1]];
                patrol.base.yaw = s.pose[2];
                resume_seq = s.seq + SEQ_MARGIN;
                health.add("state_resumed", 1);
                tracing::info!(goal = s.goal, x = s.pose[0], y = s.pose[1], "Patrol resumed from its state file");
            }
            Loaded::Corrupt(why) => {
                health.add("state_corrupt", 1);
                tracing::warn!(path = %path.display(), %why, "Patrol state unusable; starting clean");
            }
        }
        Keeper { path, resume_seq, last_goal: None, ticks: 0 }
    }

    pub fn save(&mut self, patrol: &Patrol, seq: u64, health: &Health) {
        self.ticks += 1;
        let goal = patrol.next_wp.saturating_sub(1) % patrol.waypoints.len().max(1);
        if self.last_goal == Some(goal) && !self.ticks.is_multiple_of(SAVE_EVERY) {
            return;
        }
        let s = PatrolState {
            version: 1,
            goal,
            waypoints: patrol.waypoints.len(),
            pose: [patrol.base.pos[0], patrol.base.pos[1], patrol.base.yaw],
            seq,
        };
        match save(&self.path, &s) {
            Ok(()) => self.last_goal = Some(goal),
            Err(error) => {
                health.add("state_write_errors", 1);
                tracing::warn!(%error, path = %self.path.display(), "Patrol state not written");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn patrol() -> Patrol {
        let site = site::Site::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt")).expect("site");
        Patrol::new(&site, &site.config.robots[0]).expect("patrol")
    }

    #[test]
    fn a_restart_resumes_at_the_saved_goal_and_pose_and_junk_starts_clean() {
        let dir = std::env::temp_dir().join(format!("robot-state-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("hsr-1.json");
        let _ = std::fs::remove_file(&path);
        let health = Health::new("robot-agent-test");
        let mut p = patrol();
        let mut k = Keeper::open(path.clone(), &mut p, &health);
        // Drive until the third waypoint is the goal.
        while p.next_wp < 3 {
            p.step(0.05, || {});
            k.save(&p, 7, &health);
        }
        for _ in 0..20 {
            p.step(0.05, || {});
        }
        k.save(&p, 7, &health);
        let mut q = patrol();
        let kq = Keeper::open(path.clone(), &mut q, &health);
        assert_eq!(q.next_wp, 2, "heading for the same waypoint again");
        assert_eq!(kq.resume_seq, 7 + SEQ_MARGIN);
        let Loaded::Resumed(saved) = load(&path, q.waypoints.len()) else { panic!("state readable") };
        assert_eq!(q.base.pos, [saved.pose[0], saved.pose[1]]);
        // Saved at most SAVE_EVERY ticks ago: within what the base drives in that time.
        let lag = (q.base.pos[0] - p.base.pos[0]).hypot(q.base.pos[1] - p.base.pos[1]);
        assert!(lag <= SAVE_EVERY as f64 * 0.05 * p.base.max_speed + 1e-9, "{lag}");
        assert_ne!(q.base.pos, patrol().base.pos, "not the start");
        assert!(!path.with_extension("tmp").exists());
        // A torn or foreign file: counted, clean start.
        std::fs::write(&path, b"{\"version\": 1, \"goal\": 2").expect("write");
        let mut r = patrol();
        let kr = Keeper::open(path.clone(), &mut r, &health);
        assert_eq!((r.next_wp, r.base.pos, kr.resume_seq), (0, patrol().base.pos, 0));
        let s = PatrolState { version: 1, goal: 1, waypoints: 999, pose: [1.0, 1.0, 0.0], seq: 5 };
        save(&path, &s).expect("save");
        assert!(matches!(load(&path, r.waypoints.len()), Loaded::Corrupt(_)));
        assert_eq!(health.snapshot().counters.get("state_corrupt"), Some(&1));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
