//! Alerts with hysteresis: a zone or hot spot whose level reaches `raise` raises one
//! alert, which clears only after the level has stayed below `clear` for `hold_s`. No
//! flapping, one event per episode.

use std::collections::BTreeMap;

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
