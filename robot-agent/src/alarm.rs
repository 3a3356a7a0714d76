//! Alarms on the spot: the robot raises a local alarm when it is in or near an area the
//! hub has raised an alert for, or when it sees a crowd over its own threshold, once per
//! episode (not once per frame), and clears it when the episode ends.

use std::collections::BTreeMap;

use proto::{Alert, AlertState};
use site::SiteConfig;

/// When a robot speaks up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlarmConfig {
    /// Near an alert: within this distance of its position, or inside its zone.
    pub near_m: f64,
    /// People seen at once that make a crowd, and the count it must fall under to end.
    pub crowd_raise: usize,
    pub crowd_clear: usize,
    /// A crowd ends only after `hold_s` under `crowd_clear`.
    pub hold_s: f64,
}

impl Default for AlarmConfig {
    fn default() -> Self {
        AlarmConfig { near_m: 2.0, crowd_raise: 6, crowd_clear: 3, hold_s: 5.0 }
    }
}

/// A hub alert still open, and whether this robot has sounded for it.
#[derive(Debug, Clone)]
struct Open {
    alert: Alert,
    sounded: Option<u64>,
}

#[derive(Debug, Clone, Copy)]
struct Crowd {
    id: u64,
    below_since_s: Option<f64>,
}

/// The robot's alarm book.
#[derive(Debug)]
pub struct Alarms {
    cfg: AlarmConfig,
    raiser: String,
    zones: Vec<site::ZoneConfig>,
    /// Hub alerts by id, while raised.
    open: BTreeMap<u64, Open>,
    crowd: Option<Crowd>,
    next_id: u64,
}

impl Alarms {
    /// `raiser` is this robot's process name; `first_id` seeds the robot's alarm ids (a
    /// restarted robot should not reuse the ids of its previous life).
    pub fn new(site: &SiteConfig, raiser: String, cfg: AlarmConfig, first_id: u64) -> Alarms {
        Alarms { cfg, raiser, zones: site.zones.clone(), open: BTreeMap::new(), crowd: None, next_id: first_id.max(1) }
    }

    /// An alert heard on the alerts key. Only the hub's count: the robot's own, and other
    /// robots', are not a reason to sound again.
    pub fn heard(&mut self, alert: Alert) -> Vec<Alert> {
        if alert.raised_by != proto::keys::HUB_PROCESS {
            return Vec::new();
        }
        match alert.state {
            AlertState::Raised => {
                self.open.entry(alert.id).or_insert(Open { alert, sounded: None });
                Vec::new()
            }
            AlertState::Cleared => match self.open.remove(&alert.id) {
                Some(Open { alert: a, sounded: Some(id) }) => {
                    vec![self.event(
                        id,
                        AlertState::Cleared,
                        a.zone.clone(),
                        a.pos_map_m,
                        a.level,
                        a.threshold,
                        &a.window,
                        &a.family,
                        a.people.clone(),
                        format!("{} all clear: hub alert {} over", self.raiser, a.id),
                    )]
                }
                _ => Vec::new(),
            },
        }
    }

    /// One step at time `t_s` with the robot at `pos` seeing `seen` people: the alarm events
    /// to publish (raised once per episode, cleared once).
    ///
    /// Long by design: both alarm kinds (near a hub alert, a crowd seen) and their once-per-episode
    /// hysteresis, which share the episode book.
    pub fn step(&mut self, t_s: f64, pos: [f64; 2], seen: &[u64]) -> Vec<Alert> {
        let mut out = Vec::new();
        let near_m = self.cfg.near_m;
        let zones = &self.zones;
        let mut to_sound = Vec::new();
        for (hub_id, o) in self.open.iter_mut() {
            if o.sounded.is_some() {
                continue;
            }
            let a = &o.alert;
            let d = (f64::from(a.pos_map_m[0]) - pos[0]).hypot(f64::from(a.pos_map_m[1]) - pos[1]);
            let in_zone = a
                .zone
                .as_ref()
                .and_then(|z| zones.iter().find(|zc| &zc.id == z))
                .is_some_and(|zc| zc.contains(pos[0], pos[1]));
            if d <= near_m || in_zone {
                to_sound.push(*hub_id);
            }
        }
        for hub_id in to_sound {
            let id = self.take_id();
            let Some(o) = self.open.get_mut(&hub_id) else { continue };
            o.sounded = Some(id);
            let a = o.alert.clone();
            let place = a
                .zone
                .clone()
                .map(|z| format!("zone {z}"))
                .unwrap_or_else(|| format!("({:.1}, {:.1})", a.pos_map_m[0], a.pos_map_m[1]));
            let message = format!(
                "{} at ({:.1}, {:.1}): crowd alert in {place}, {} {:.2} over {:.2} ({} window)",
                self.raiser, pos[0], pos[1], a.family, a.level, a.threshold, a.window
            );
            out.push(self.event(
                id,
                AlertState::Raised,
                a.zone.clone(),
                [pos[0] as f32, pos[1] as f32],
                a.level,
                a.threshold,
                &a.window,
                &a.family,
                a.people.clone(),
                message,
            ));
        }
        // The robot's own eyes: a crowd in view.
        let n = seen.len();
        match self.crowd {
            None if n >= self.cfg.crowd_raise => {
                let id = self.take_id();
                self.crowd = Some(Crowd { id, below_since_s: None });
                let message = format!("{} at ({:.1}, {:.1}) sees a crowd of {n}", self.raiser, pos[0], pos[1]);
                let zone = self.zone_at(pos);
                out.push(self.event(
                    id,
                    AlertState::Raised,
                    zone,
                    [pos[0] as f32, pos[1] as f32],
                    n as f32,
                    self.cfg.crowd_raise as f32,
                    "now",
                    "crowd",
                    seen.to_vec(),
                    message,
                ));
            }
            Some(mut c) => {
                if n < self.cfg.crowd_clear {
                    let since = *c.below_since_s.get_or_insert(t_s);
                    if t_s - since >= self.cfg.hold_s {
                        self.crowd = None;
                        let message =
                            format!("{} at ({:.1}, {:.1}): the crowd has thinned", self.raiser, pos[0], pos[1]);
                        let zone = self.zone_at(pos);
                        out.push(self.event(
                            c.id,
                            AlertState::Cleared,
                            zone,
                            [pos[0] as f32, pos[1] as f32],
                            n as f32,
                            self.cfg.crowd_clear as f32,
                            "now",
                            "crowd",
                            Vec::new(),
                            message,
                        ));
                        return out;
                    }
                } else {
                    c.below_since_s = None;
                }
                self.crowd = Some(c);
            }
            None => {}
        }
        out
    }

    fn zone_at(&self, pos: [f64; 2]) -> Option<String> {
        self.zones.iter().find(|z| z.contains(pos[0], pos[1])).map(|z| z.id.clone())
    }

    fn take_id(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }

    #[allow(clippy::too_many_arguments)]
    fn event(
        &self,
        id: u64,
        state: AlertState,
        zone: Option<String>,
        pos_map_m: [f32; 2],
        level: f32,
        threshold: f32,
        window: &str,
        family: &str,
        people: Vec<u64>,
        message: String,
    ) -> Alert {
        Alert {
            version: proto::VERSION,
            id,
            stamp_ns: 0,
            raised_by: self.raiser.clone(),
            state,
            zone,
            pos_map_m,
            level,
            threshold,
            window: window.to_string(),
            message,
            family: family.to_string(),
            people,
        }
    }
}

/// Says `text` through espeak-ng where it is installed; a robot without a speaker (or
/// without espeak-ng) only logs. Never blocks the caller.
pub fn speak(text: &str) -> bool {
    match std::process::Command::new("espeak-ng")
        .arg(text)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
    {
        Ok(mut child) => {
            // Reap it in the background so no zombie is left.
            std::thread::spawn(move || child.wait());
            true
        }
        Err(_) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site() -> site::Site {
        site::Site::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt")).expect("site")
    }

    fn hub_alert(id: u64, state: AlertState, zone: Option<&str>, pos: [f32; 2]) -> Alert {
        Alert {
            version: proto::VERSION,
            id,
            stamp_ns: 1,
            raised_by: "fusion-hub".into(),
            state,
            zone: zone.map(String::from),
            pos_map_m: pos,
            level: 3.0,
            threshold: 2.0,
            window: "10s".into(),
            message: String::new(),
            family: "heatmap".into(),
            people: vec![4, 5],
        }
    }

    #[test]
    fn sounds_once_per_hub_alert_when_near_and_clears_with_it() {
        let site = site();
        let mut a = Alarms::new(&site.config, "robot-agent-hsr-1".into(), AlarmConfig::default(), 1);
        assert!(a.heard(hub_alert(9, AlertState::Raised, None, [10.0, 5.0])).is_empty());
        // Far away: nothing.
        assert!(a.step(0.0, [3.0, 5.0], &[]).is_empty());
        // Near: one alarm, naming the robot and where it is.
        let raised = a.step(1.0, [8.5, 5.0], &[]);
        assert_eq!(raised.len(), 1);
        assert_eq!((raised[0].state, raised[0].raised_by.as_str()), (AlertState::Raised, "robot-agent-hsr-1"));
        assert_eq!(raised[0].pos_map_m, [8.5, 5.0]);
        assert!(raised[0].message.contains("robot-agent-hsr-1 at (8.5, 5.0)"), "{}", raised[0].message);
        // Still near, frame after frame: not again.
        for n in 2..20 {
            assert!(a.step(f64::from(n), [8.6, 5.0], &[]).is_empty());
        }
        // The hub clears: so does the robot, with the same id.
        let cleared = a.heard(hub_alert(9, AlertState::Cleared, None, [10.0, 5.0]));
        assert_eq!(cleared.len(), 1);
        assert_eq!((cleared[0].state, cleared[0].id), (AlertState::Cleared, raised[0].id));
        // A new episode sounds again.
        a.heard(hub_alert(10, AlertState::Raised, None, [10.0, 5.0]));
        assert_eq!(a.step(30.0, [8.6, 5.0], &[]).len(), 1);
    }

    #[test]
    fn inside_the_alerted_zone_counts_as_near() {
        let site = site();
        let mut a = Alarms::new(&site.config, "robot-agent-hsr-1".into(), AlarmConfig::default(), 1);
        a.heard(hub_alert(1, AlertState::Raised, Some("stalls"), [2.0, 10.0]));
        assert_eq!(a.step(0.0, [14.0, 10.0], &[]).len(), 1, "12 m away but in the zone");
        // A cleared alert the robot never sounded for says nothing; others' alerts are ignored.
        let mut b = Alarms::new(&site.config, "robot-agent-hsr-1".into(), AlarmConfig::default(), 1);
        assert!(b.heard(hub_alert(2, AlertState::Cleared, None, [0.0, 0.0])).is_empty());
        let mut other = hub_alert(3, AlertState::Raised, None, [8.5, 5.0]);
        other.raised_by = "robot-agent-hsr-2".into();
        b.heard(other);
        assert!(b.step(0.0, [8.5, 5.0], &[]).is_empty());
    }

    #[test]
    fn own_crowd_alarm_has_hysteresis_and_a_hold_time() {
        let site = site();
        let mut a = Alarms::new(&site.config, "robot-agent-hsr-1".into(), AlarmConfig::default(), 1);
        let six: Vec<u64> = (1..=6).collect();
        let raised = a.step(0.0, [8.0, 5.0], &six);
        assert_eq!(raised.len(), 1);
        assert_eq!(raised[0].family, "crowd");
        // Dropping to 4 (above the clear level) and back: the same episode.
        assert!(a.step(1.0, [8.0, 5.0], &six[..4]).is_empty());
        assert!(a.step(2.0, [8.0, 5.0], &six).is_empty());
        // Under the clear level, but not for the hold time yet.
        assert!(a.step(3.0, [8.0, 5.0], &six[..2]).is_empty());
        assert!(a.step(7.0, [8.0, 5.0], &six[..2]).is_empty());
        let cleared = a.step(8.0, [8.0, 5.0], &six[..2]);
        assert_eq!(cleared.len(), 1);
        assert_eq!((cleared[0].state, cleared[0].id), (AlertState::Cleared, raised[0].id));
    }
}
