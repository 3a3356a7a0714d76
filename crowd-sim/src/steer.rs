//! Local motion: slowing for and side-stepping around people ahead, never into furniture.

use crate::nav::{dist, NavGrid};

/// Someone nearer than this ahead makes a walker slow down.
const SLOW_RANGE_M: f64 = 0.6;
/// At this distance ahead a walker is down to `MIN_SLOW`.
const CONTACT_M: f64 = 0.25;
/// Walkers never stop dead for others, so two facing each other cannot lock up.
const MIN_SLOW: f64 = 0.2;
/// Side-step strength relative to the walking direction.
const SIDESTEP: f64 = 0.6;

/// How a walker moves around others.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Manners {
    /// Slow down and side-step (free walking).
    Dodge,
    /// Only slow down, keeping to the line (moving up in a queue).
    Follow,
}

/// One step of at most `max_step_m` from `pos` towards `target`, given the positions of
/// everyone else who is on their feet. Returns the new position; it is always a place
/// `nav` lets a body stand, or `pos` itself.
pub(crate) fn step_towards(
    nav: &NavGrid,
    pos: [f64; 2],
    target: [f64; 2],
    max_step_m: f64,
    others: &[[f64; 2]],
    manners: Manners,
) -> [f64; 2] {
    let d = dist(pos, target);
    if d < 1e-9 {
        return pos;
    }
    let dir = [(target[0] - pos[0]) / d, (target[1] - pos[1]) / d];
    let right = [dir[1], -dir[0]];
    let mut slow: f64 = 1.0;
    let mut side = 0.0;
    for &q in others {
        let r = [q[0] - pos[0], q[1] - pos[1]];
        let rd = r[0].hypot(r[1]);
        if rd < 1e-9 || rd >= SLOW_RANGE_M {
            continue;
        }
        let ahead = (r[0] * dir[0] + r[1] * dir[1]) / rd;
        if ahead <= 0.3 {
            continue;
        }
        // Someone beyond the target does not block it.
        if rd * ahead > d + CONTACT_M {
            continue;
        }
        let f = ((rd - CONTACT_M) / (SLOW_RANGE_M - CONTACT_M)).clamp(MIN_SLOW, 1.0);
        slow = slow.min(f);
        // Pass on the side away from them; dead ahead, keep right.
        let their_side = r[0] * right[0] + r[1] * right[1];
        let away = if their_side > 0.0 { -1.0 } else { 1.0 };
        side += away * SIDESTEP * (1.0 - rd / SLOW_RANGE_M);
    }
    let step = (max_step_m * slow).min(d);
    let straight = [pos[0] + dir[0] * step, pos[1] + dir[1] * step];
    if manners == Manners::Dodge && side != 0.0 {
        let m = [dir[0] + right[0] * side, dir[1] + right[1] * side];
        let n = m[0].hypot(m[1]);
        let dodged = [pos[0] + m[0] / n * step, pos[1] + m[1] / n * step];
        if nav.can_stand(dodged) {
            return dodged;
        }
    }
    if nav.can_stand(straight) {
        straight
    } else {
        pos
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walkers_slow_and_sidestep_for_someone_ahead_but_not_behind() {
        let site = crate::tests::foodcourt();
        let nav = NavGrid::new(&site.map);
        let pos = [7.5, 1.0];
        let target = [7.5, 5.0];
        let free = step_towards(&nav, pos, target, 0.12, &[], Manners::Dodge);
        assert!((free[1] - 1.12).abs() < 1e-9 && free[0] == 7.5, "{free:?}");
        let behind = step_towards(&nav, pos, target, 0.12, &[[7.5, 0.7]], Manners::Dodge);
        assert_eq!(behind, free);
        let blocked = step_towards(&nav, pos, target, 0.12, &[[7.5, 1.3]], Manners::Dodge);
        assert!(blocked[1] - 1.0 < 0.05, "{blocked:?}");
        assert!(blocked[0] > 7.5, "keeps right when dead ahead: {blocked:?}");
        let queued = step_towards(&nav, pos, target, 0.12, &[[7.5, 1.3]], Manners::Follow);
        assert!(queued[0] == 7.5 && queued[1] > 1.0 && queued[1] < 1.05, "{queued:?}");
        // Never into the chair south of the table at (6.4, 2.6): the walker stays put.
        let table = step_towards(&nav, [6.4, 1.3], [6.4, 2.6], 0.3, &[], Manners::Dodge);
        assert_eq!(table, [6.4, 1.3]);
    }
}
