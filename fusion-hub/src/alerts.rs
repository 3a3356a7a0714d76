//! Alerts with hysteresis: a zone or hot spot whose level reaches `raise` raises one
//! alert, which clears only after the level has stayed below `clear` for `hold_s`. No
//! flapping, one event per episode.

use std::collections::BTreeMap;

use proto::{Alert, AlertState};

use crate::fusion::FusedTrack;
use crate::state::{Family, HubState};

/// What happened to an alert key at one evaluation.
#[derive(Debug, Clone, PartialEq)]
pub enum Transition {
    Raised { id: u64 },
    Cleared { id: u64 },
}

#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
struct KeyState {
    raised: Option<u64>,
    below_since_ns: Option<u64>,
}

/// Hysteresis state for any number of keys (zones, hot-spot tiles).
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct AlertBook {
    keys: BTreeMap<String, KeyState>,
    next_id: u64,
}

impl AlertBook {
    /// Feeds `level` for `key` at `now_ns`; returns the transition, if any.
    pub fn step(
        &mut self,
        key: &str,
        level: f64,
        raise: f64,
        clear: f64,
        hold_s: f64,
        now_ns: u64,
    ) -> Option<Transition> {
        let st = self.keys.entry(key.to_string()).or_default();
        match st.raised {
            None if level >= raise => {
                self.next_id += 1;
                st.raised = Some(self.next_id);
                st.below_since_ns = None;
                Some(Transition::Raised { id: self.next_id })
            }
            None => None,
            Some(id) => {
                if level >= clear {
                    st.below_since_ns = None;
                    return None;
                }
                let since = *st.below_since_ns.get_or_insert(now_ns);
                if now_ns.saturating_sub(since) as f64 / 1e9 >= hold_s {
                    st.raised = None;
                    st.below_since_ns = None;
                    Some(Transition::Cleared { id })
                } else {
                    None
                }
            }
        }
    }

    /// Keys currently raised.
    pub fn raised(&self) -> impl Iterator<Item = (&str, u64)> {
        self.keys.iter().filter_map(|(k, s)| s.raised.map(|id| (k.as_str(), id)))
    }
}

impl HubState {
    /// Feeds every rule's levels through the hysteresis book; events go to `outbox`.
    ///
    /// Long by design: every rule kind's level, then the hysteresis book, in one pass over the
    /// rules.
    pub(crate) fn evaluate_alerts(&mut self, present: &[FusedTrack]) {
        const TILE: u32 = 10;
        let g = self.geom;
        for rule in self.rules.clone() {
            let Some(family) = Family::parse(&rule.family) else { continue };
            let Some(cells) = self.grid(family, &rule.window) else { continue };
            // (key, level, hottest cell's centre, zone, radius for "who is there")
            let mut areas: Vec<(String, f64, [f64; 2], Option<String>)> = Vec::new();
            match &rule.zone {
                Some(z) => {
                    let Some(k) = self.zones.iter().position(|zz| &zz.id == z) else { continue };
                    let best = self.zone_cells[k].iter().copied().max_by(|a, b| cells[*a].total_cmp(&cells[*b]));
                    if let Some(c) = best {
                        let w = g.width as usize;
                        let pos = g.centre((c % w) as u32, (c / w) as u32);
                        areas.push((
                            format!("{}/{}/zone:{z}", rule.family, rule.window),
                            f64::from(cells[c]),
                            pos,
                            Some(z.clone()),
                        ));
                    }
                }
                None => {
                    for tj in 0..g.height.div_ceil(TILE) {
                        for ti in 0..g.width.div_ceil(TILE) {
                            let mut best = (0.0f32, (ti * TILE, tj * TILE));
                            for j in tj * TILE..((tj + 1) * TILE).min(g.height) {
                                for i in ti * TILE..((ti + 1) * TILE).min(g.width) {
                                    let v = cells[g.index(i, j)];
                                    if v > best.0 {
                                        best = (v, (i, j));
                                    }
                                }
                            }
                            let pos = g.centre(best.1 .0, best.1 .1);
                            let zone = self.zones.iter().find(|z| z.contains(pos[0], pos[1])).map(|z| z.id.clone());
                            areas.push((
                                format!("{}/{}/tile:{ti},{tj}", rule.family, rule.window),
                                f64::from(best.0),
                                pos,
                                zone,
                            ));
                        }
                    }
                }
            }
            for (key, level, pos, zone) in areas {
                let Some(tr) = self.book.step(&key, level, rule.raise, rule.clear, rule.hold_s, self.now_ns) else {
                    continue;
                };
                let (state, id, threshold) = match tr {
                    Transition::Raised { id } => (AlertState::Raised, id, rule.raise),
                    Transition::Cleared { id } => (AlertState::Cleared, id, rule.clear),
                };
                let people: Vec<u64> = present
                    .iter()
                    .filter(|t| match &rule.zone {
                        Some(z) => self.zones.iter().any(|zz| &zz.id == z && zz.contains(t.pos_m[0], t.pos_m[1])),
                        None => (t.pos_m[0] - pos[0]).hypot(t.pos_m[1] - pos[1]) <= 2.0,
                    })
                    .map(|t| t.id)
                    .collect();
                let verb = if state == AlertState::Raised { "over" } else { "back under" };
                self.outbox.push(Alert {
                    version: proto::VERSION,
                    id,
                    stamp_ns: self.now_ns,
                    raised_by: proto::keys::HUB_PROCESS.to_string(),
                    state,
                    zone,
                    pos_map_m: [pos[0] as f32, pos[1] as f32],
                    level: level as f32,
                    threshold: threshold as f32,
                    window: rule.window.clone(),
                    message: format!(
                        "{} {} {verb} {threshold} at ({:.1}, {:.1}): {level:.2}",
                        rule.family, rule.window, pos[0], pos[1]
                    ),
                    family: rule.family.clone(),
                    people,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raises_once_and_clears_after_the_hold_without_flapping() {
        let mut b = AlertBook::default();
        const S: u64 = 1_000_000_000;
        // (second, level, expected transition) with raise 2.0, clear 1.0, hold 3 s.
        let script: [(u64, f64, Option<Transition>); 11] = [
            (0, 0.5, None),
            (1, 2.5, Some(Transition::Raised { id: 1 })),
            (2, 3.0, None),
            (3, 1.5, None), // below raise but above clear: still raised
            (4, 0.5, None), // below clear: hold starts
            (5, 2.5, None), // back up: hold resets, no second raise
            (6, 0.2, None),
            (7, 0.2, None),
            (8, 0.2, None),
            (9, 0.2, Some(Transition::Cleared { id: 1 })),
            (10, 2.0, Some(Transition::Raised { id: 2 })),
        ];
        for (sec, level, want) in script {
            assert_eq!(b.step("zone:stalls", level, 2.0, 1.0, 3.0, sec * S), want, "at {sec} s");
        }
        assert_eq!(b.raised().collect::<Vec<_>>(), vec![("zone:stalls", 2)]);
    }
}
