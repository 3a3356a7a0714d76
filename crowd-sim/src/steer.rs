//! Local motion: slowing for and stepping around people nearby, never into furniture.

use nav::{dist, NavGrid};

/// Someone nearer than this ahead makes a walker slow down.
const SLOW_RANGE_M: f64 = 0.6;
/// At this distance ahead a walker is down to `MIN_SLOW`.
const CONTACT_M: f64 = 0.25;
/// Walkers never stop dead for others, so two facing each other cannot lock up.
const MIN_SLOW: f64 = 0.2;
/// Side-step strength relative to the walking direction.
const SIDESTEP: f64 = 0.6;
/// A step may not bring two people on their feet closer than this (centre to centre).
pub(crate) const MIN_SEPARATION_M: f64 = 0.35;
/// Turns tried, in order, when the way ahead is taken (radians, towards the dodge side).
const TURNS: [f64; 4] = [0.6, 1.2, 1.8, 2.4];
/// Stepping around someone is at least this fraction of the full step.
const TURN_STEP: f64 = 0.5;

/// How a walker moves around others.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Manners {
    /// Slow down, side-step, and turn to walk around people (free walking).
    Dodge,
    /// Only slow down, keeping to the line (moving up in a queue).
    Follow,
}

/// One step of at most `max_step_m` from `pos` towards `target`, given where the others on
/// their feet are (`pos` itself may be among them and is ignored). The new position is
/// always a place `nav` lets a body stand, or `pos` itself. Unless `ghost`, a step never
/// brings anyone closer than `MIN_SEPARATION_M`; ghosting lets a walker who has been
/// stuck for a long time squeeze through, so no crowd can deadlock.
pub(crate) fn step_towards(
    nav: &NavGrid,
    pos: [f64; 2],
    target: [f64; 2],
    max_step_m: f64,
    others: &[[f64; 2]],
    manners: Manners,
    ghost: bool,
) -> [f64; 2] {
    let d = dist(pos, target);
    if d < 1e-9 {
        return pos;
    }
    let dir = [(target[0] - pos[0]) / d, (target[1] - pos[1]) / d];
    let right = [dir[1], -dir[0]];
    // Only people within reach of this step matter for slowing and spacing.
    let reach = SLOW_RANGE_M + max_step_m;
    let near: Vec<[f64; 2]> =
        others.iter().copied().filter(|q| (q[0] - pos[0]).abs() < reach && (q[1] - pos[1]).abs() < reach).collect();
    let mut slow: f64 = 1.0;
    let mut side = 0.0;
    for &q in &near {
        let r = [q[0] - pos[0], q[1] - pos[1]];
        let rd = r[0].hypot(r[1]);
        if !(1e-9..SLOW_RANGE_M).contains(&rd) {
            continue;
        }
        let ahead = (r[0] * dir[0] + r[1] * dir[1]) / rd;
        // Someone beside, behind or beyond the target does not block the way.
        if ahead <= 0.3 || rd * ahead > d + CONTACT_M {
            continue;
        }
        let f = ((rd - CONTACT_M) / (SLOW_RANGE_M - CONTACT_M)).clamp(MIN_SLOW, 1.0);
        slow = slow.min(f);
        // Pass on the side away from them; dead ahead, keep right.
        let their_side = r[0] * right[0] + r[1] * right[1];
        let away = if their_side > 0.0 { -1.0 } else { 1.0 };
        side += away * SIDESTEP * (1.0 - rd / SLOW_RANGE_M);
    }
    let ok = |c: [f64; 2]| nav.can_stand(c) && (ghost || keeps_apart(pos, c, &near));
    let step = (max_step_m * slow).min(d);
    if d <= step && ok(target) {
        return target;
    }
    let along = |v: [f64; 2], len: f64| {
        let n = v[0].hypot(v[1]);
        [pos[0] + v[0] / n * len, pos[1] + v[1] / n * len]
    };
    if manners == Manners::Dodge && side != 0.0 {
        let dodged = along([dir[0] + right[0] * side, dir[1] + right[1] * side], step);
        if ok(dodged) {
            return dodged;
        }
    }
    let straight = along(dir, step);
    if ok(straight) {
        return straight;
    }
    // Furniture in the way makes even a queueing person turn; other people do not.
    if manners == Manners::Dodge || !nav.can_stand(straight) {
        // Turn towards the dodge side first (clockwise is to the right).
        let sign = if side < 0.0 { 1.0 } else { -1.0 };
        let turn_step = (max_step_m * slow.max(TURN_STEP)).min(d);
        for a in TURNS {
            for s in [sign, -sign] {
                let (sn, cs) = (s * a).sin_cos();
                let v = [dir[0] * cs - dir[1] * sn, dir[0] * sn + dir[1] * cs];
                let c = along(v, turn_step);
                if ok(c) {
                    return c;
                }
            }
        }
    }
    pos
}

/// Whether moving from `from` to `to` keeps everyone at least `MIN_SEPARATION_M` away, or
/// at least brings nobody closer (people who already overlap may move apart).
fn keeps_apart(from: [f64; 2], to: [f64; 2], others: &[[f64; 2]]) -> bool {
    others.iter().all(|&q| {
        let before = dist(from, q);
        let after = dist(to, q);
        before < 1e-9 || after >= MIN_SEPARATION_M || after >= before
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn walkers_slow_and_sidestep_for_someone_ahead_but_not_behind() {
        let site = crate::tests::foodcourt();
        let nav = NavGrid::new(&site.map, nav::PERSON_PLAN_CLEARANCE_M, nav::PERSON_STEP_CLEARANCE_M);
        let go = |others: &[[f64; 2]], manners, ghost| {
            step_towards(&nav, [7.5, 1.0], [7.5, 5.0], 0.12, others, manners, ghost)
        };
        let free = go(&[], Manners::Dodge, false);
        assert!((free[1] - 1.12).abs() < 1e-9 && free[0] == 7.5, "{free:?}");
        assert_eq!(go(&[[7.5, 0.7]], Manners::Dodge, false), free, "behind");
        assert_eq!(go(&[[7.1, 1.0]], Manners::Dodge, false), free, "beside");
        // Someone 0.5 m dead ahead: slower, and to the right.
        let dodged = go(&[[7.5, 1.5]], Manners::Dodge, false);
        assert!(dodged[1] > 1.0 && dodged[1] < 1.1 && dodged[0] > 7.5, "{dodged:?}");
        // Someone at the separation limit ahead: no step brings the walker closer.
        let ahead = [7.5, 1.0 + MIN_SEPARATION_M];
        let around = go(&[ahead], Manners::Dodge, false);
        assert!(dist(around, ahead) >= MIN_SEPARATION_M - 1e-9, "{around:?}");
        assert!(dist(around, [7.5, 1.0]) > 0.05, "turns to walk around: {around:?}");
        // In a queue nobody turns away; they wait, unless ghosting.
        assert_eq!(go(&[ahead], Manners::Follow, false), [7.5, 1.0]);
        let ghost = go(&[ahead], Manners::Follow, true);
        assert!(ghost[0] == 7.5 && ghost[1] > 1.0, "{ghost:?}");
        // Never into the chair south of the table at (6.4, 2.6): walkers turn aside.
        for m in [Manners::Dodge, Manners::Follow] {
            let aside = step_towards(&nav, [6.4, 1.3], [6.4, 2.6], 0.3, &[], m, true);
            assert!(nav.can_stand(aside) && aside[0] != 6.4, "{aside:?}");
        }
    }
}
