//! The tests of the local search over lane order (`improve.rs`).

use super::*;
use crate::floor::tests::floor_from_art;
use crate::lanes::{lanes, Axis, Bounds};

/// 1 m/s, 1 m/s^2, 0.5 s per 90 degrees: the site's base.
fn model() -> DoseModel {
    DoseModel { max_speed_mps: 1.0, accel_mps2: 1.0, turn_s_per_90: 0.5, ..DoseModel::default() }
}

#[test]
fn joins_cost_what_the_simulator_charges() {
    let m = model();
    let (e, n, w) = ([1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]);
    let tri = 2.0 * (0.1f64).sqrt(); // 0.1 m from rest to rest at 1 m/s^2
                                     // (polyline, heading in, heading out, seconds)
    type Case<'a> = (&'a [[f64; 2]], Option<[f64; 2]>, [f64; 2], f64);
    let cases: [Case; 5] = [
        // A U-turn onto the next line: brake, turn, 0.1 m, turn, set off.
        (&[[0.0, 0.0], [0.0, 0.1]], Some(e), w, 0.5 + 0.5 + tri + 0.5 + 0.5),
        // An L onto a lane of the other axis: brake, turn, set off along it.
        (&[[0.0, 0.0], [0.0, 0.1]], Some(e), n, 0.5 + 0.5 + 0.1 + 0.5),
        // Straight on across a 0.5 m gap: cruise.
        (&[[0.0, 0.0], [0.5, 0.0]], Some(e), e, 0.5),
        // Turning back on the spot: brake, 180 degrees, set off.
        (&[[0.0, 0.0]], Some(e), w, 0.5 + 1.0 + 0.5),
        // From rest, 2 m straight into a lane: 2 s of cruise and half a stop's ramps.
        (&[[0.0, 0.0], [2.0, 0.0]], None, e, 2.5),
    ];
    for (pts, h0, hb, want) in cases {
        let got = polyline_s(&m, pts, h0, hb);
        assert!((got - want).abs() < 1e-9, "{pts:?} {h0:?} -> {hb:?}: {got} != {want}");
        // Driven backwards it costs the same.
        let back: Vec<[f64; 2]> = pts.iter().rev().copied().collect();
        if let Some(h) = h0 {
            let r = polyline_s(&m, &back, Some([-hb[0], -hb[1]]), [-h[0], -h[1]]);
            assert!((r - got).abs() < 1e-9, "{pts:?} backwards: {r} != {got}");
        }
    }
}

#[test]
fn joins_run_on_to_turn_once_rather_than_cut_across() {
    // From the end of an east lane at (0, 0) to a north lane starting at (3, 2): the
    // diagonal turns twice, running east to column 3 and turning north once is
    // cheaper. With a block at (3, 0) that L is off the floor, and so is the other
    // one (north first, then east, then a second turn north) more expensive than the
    // diagonal.
    let m = model();
    // (floor art, path's corners)
    let cases: [(&str, Vec<[f64; 2]>); 2] = [
        ("....\n....\n....", vec![[0.05, 0.05], [0.35, 0.05], [0.35, 0.25]]),
        ("....\n....\n...#", vec![[0.05, 0.05], [0.35, 0.25]]),
    ];
    for (art, want) in cases {
        let floor = floor_from_art(art);
        let mut s = Scratch::new(floor.grid().len());
        let g = *floor.grid();
        let pts = routed(&floor, &mut s, g.index(0, 0), g.index(3, 2)).expect("connected");
        let (path, t) = best_path(&floor, &m, pts.clone(), Some([1.0, 0.0]), [0.0, 1.0]);
        let close = path.len() == want.len() && path.iter().zip(&want).all(|(a, b)| dist(*a, *b) < 1e-9);
        assert!(close, "{art:?}: {path:?}");
        assert!(t <= polyline_s(&m, &pts, Some([1.0, 0.0]), [0.0, 1.0]) + 1e-12, "{art:?}: dearer than the route");
    }
}

#[test]
fn local_search_never_costs_more_and_keeps_every_lane() {
    // Rows of a room with a block in it, chained in a deliberately bad order: every
    // other row, then the rest, all one way.
    let floor = floor_from_art(
        "
        ..........
        ..........
        ...##.....
        ...##.....
        ..........
        ..........
        ",
    );
    let g = *floor.grid();
    let m = model();
    let ls = lanes(Bounds::all(&g), Axis::X, |i, j| floor.is_floor(i, j), |_, _| false, 0);
    let mut bad: Vec<Visit> = (0..ls.len()).step_by(2).map(|lane| Visit { lane, forward: true }).collect();
    bad.extend((1..ls.len()).step_by(2).map(|lane| Visit { lane, forward: true }));
    let mut joins = Joins::new(&floor, &m, &ls, [0.05, 0.05]);
    let before = joins.tour_s(&bad);
    let better = improve(&mut joins, &bad);
    let after = joins.tour_s(&better);
    assert!(after < before - 1.0, "{after} not below {before}");
    let mut seen: Vec<usize> = better.iter().map(|v| v.lane).collect();
    seen.sort_unstable();
    assert_eq!(seen, (0..ls.len()).collect::<Vec<_>>(), "every lane once");
    // A good tour stays as good.
    let again = improve(&mut joins, &better);
    assert!(joins.tour_s(&again) <= after + 1e-9);
}
