//! Tests of `state.rs`: clocks at the hub, bounded sources, the re-plot rule and settling.

use super::*;
use proto::{MaskState, Person, SourceKind};
use rand::{Rng, SeedableRng};

/// The demo site, taking sources it does not name (the tests' camera "c").
fn site() -> Site {
    let mut s =
        Site::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("site");
    s.config.hub.accept_unknown_sources = true;
    s
}

fn frame(seq: u64, t_s: f64, track: u64, x: f32, y: f32) -> DetectionFrame {
    DetectionFrame {
        version: 1,
        source: Source { kind: SourceKind::Camera, id: "c".into() },
        seq,
        stamp_ns: 1_800_000_000_000_000_000 + (t_s * 1e9) as u64,
        robot_pose: None,
        people: vec![Person::standing(track, [x, y], MaskState::Masked, 0.9)],
    }
}

fn at(m: &[f32], g: &GridGeometry, x: f64, y: f64) -> f32 {
    let (i, j) = g.cell_of(x, y).expect("on grid");
    m[g.index(i, j)]
}

#[test]
fn skewed_clocks_are_aligned_and_future_or_late_frames_refused() {
    let site = site();
    let mut h = HubState::new(&site, ClockMode::Wall);
    let src = Source { kind: SourceKind::Camera, id: "c".into() };
    const S: u64 = 1_000_000_000;
    let hub0 = 1_900_000_000 * S;
    // The source's clock is 3600 s behind the hub's; frames arrive 20 ms after capture.
    // (seq, source t, arrival t, expected outcome)
    let script: [(u64, f64, f64, Result<(), &str>); 6] = [
        (1, 0.0, 0.02, Ok(())),
        (2, 0.1, 0.12, Ok(())),
        (3, 0.2, 3.5, Ok(())),              // 3.3 s late: accepted, counted late
        (4, 9.2, 3.6, Err("future_stamp")), // 5.6 s ahead of its usual offset
        (5, 0.3, 12.0, Err("late_stamp")),  // 11.7 s late
        (6, 4.0, 4.02, Ok(())),
    ];
    for (seq, t, arrive, want) in script {
        let mut f = frame(seq, t, 1, 5.05, 5.05);
        f.stamp_ns = hub0 - 3600 * S + (t * 1e9) as u64;
        let arrival = hub0 + (arrive * 1e9) as u64;
        h.tick(arrival);
        let got = h.ingest(&f, &src, arrival).map_err(|e| e.reason());
        assert_eq!(got, want, "seq {seq}");
    }
    assert_eq!(h.late_frames, 1);
    assert!((h.max_skew_s() - 3600.02).abs() < 1e-3, "{}", h.max_skew_s());
    // The fused track lives on the hub's clock, not the source's.
    assert!(h.fusion.tracks()[0].last_ns >= hub0 + 4 * S);
}

/// The hub's own clock stepping (an NTP correction on a hub that read the wall clock
/// for arrivals) moves every source's delay at once: each is learned again within
/// seconds, none is refused for good, and a snapshot carries no lockout.
#[test]
fn a_hub_clock_step_of_60_s_either_way_shuts_no_source_out() {
    let site = site();
    const S: u64 = 1_000_000_000;
    let hub0 = 1_900_000_000 * S;
    for step in [60 * S as i128, -(60 * S as i128)] {
        let mut h = HubState::new(&site, ClockMode::Wall);
        let srcs: Vec<Source> =
            ["a", "b"].iter().map(|id| Source { kind: SourceKind::Camera, id: (*id).into() }).collect();
        let mut heard_again = [None; 2];
        for k in 0..100u64 {
            let t = hub0 + k * S / 10;
            // From 5 s on the hub reads its arrivals 60 s off.
            let arrival = if k >= 50 { (i128::from(t) + step) as u64 } else { t } + 20_000_000;
            h.tick(arrival);
            for (n, src) in srcs.iter().enumerate() {
                let mut f = frame(k + 1, 0.0, n as u64 + 1, 5.05 + n as f32, 5.05);
                f.source = src.clone();
                f.stamp_ns = t;
                let ok = h.ingest(&f, src, arrival).is_ok();
                if k >= 50 && ok && heard_again[n].is_none() {
                    heard_again[n] = Some(k - 50);
                }
            }
        }
        for (n, k) in heard_again.iter().enumerate() {
            // Within 2 s of frames (the goal is 6 s).
            assert!(k.is_some_and(|k| k <= 20), "step {step}: source {n} heard again after {k:?} frames");
        }
        assert_eq!(h.resyncs(), 2, "step {step}");
    }
}

/// Ten thousand invented source ids: the hub keeps clocks for at most
/// `MAX_OTHER_SOURCES` of them, and the site's own source is heard throughout.
#[test]
fn invented_source_ids_do_not_grow_the_hub() {
    let site = site();
    let mut h = HubState::new(&site, ClockMode::Wall);
    let honest = Source { kind: SourceKind::Camera, id: site.config.cameras[0].id.clone() };
    let hub0 = 1_900_000_000_000_000_000u64;
    let (mut refused, mut honest_ok) = (0, 0);
    for k in 0..10_000u64 {
        let now = hub0 + k * 1_000_000;
        h.tick(now);
        let src = Source { kind: SourceKind::Camera, id: format!("x{k}") };
        let mut f = frame(1, 0.0, 1, 5.05, 5.05);
        f.source = src.clone();
        f.stamp_ns = now;
        if h.ingest(&f, &src, now).map_err(|e| e.reason()) == Err("source_limit") {
            refused += 1;
        }
        if k % 10 == 0 {
            let mut g = frame(k + 1, 0.0, 9, 12.05, 5.05);
            g.source = honest.clone();
            g.stamp_ns = now;
            honest_ok += usize::from(h.ingest(&g, &honest, now).is_ok());
        }
    }
    assert_eq!(honest_ok, 1000, "every honest frame kept");
    assert!(h.sources.len() <= MAX_OTHER_SOURCES + 1, "{} sources kept", h.sources.len());
    assert!(refused >= 9_000, "{refused}");
    // Idle ones make room again.
    h.tick(hub0 + 60_000_000_000);
    let src = Source { kind: SourceKind::Camera, id: "late".into() };
    let mut f = frame(1, 0.0, 1, 5.05, 5.05);
    f.source = src.clone();
    f.stamp_ns = hub0 + 60_000_000_000;
    assert_eq!(h.ingest(&f, &src, hub0 + 60_000_000_000), Ok(()));
    assert_eq!(h.sources_forgotten, 1);
}

#[test]
fn replot_rule_and_window_expiry_on_the_source_clock() {
    let site = site();
    let mut h = HubState::new(&site, ClockMode::Source);
    // The paper's rule on the raw track (settling has its own test below).
    h.fusion.cfg.settle_s = 0.0;
    let src = Source { kind: SourceKind::Camera, id: "c".into() };
    let g = h.geom;
    // (seq, t, track, x, expected 10s at 5.05, expected all at 5.05)
    let script = [
        (1, 0.0, 1, 5.05, 1.0, 1.0),
        (2, 0.5, 1, 5.05, 1.0, 1.0), // same id, same cell: not plotted again
        (3, 0.6, 1, 5.15, 1.0, 1.0), // jitter into the next cell: not a move
        // Walked on: the filtered track reaches 5.05 + 0.6 * 0.6 = 5.41, cell 54, 0.36 m
        // from the last plot: plotted at that cell's centre (5.45), 0.4 m away.
        (4, 0.7, 1, 5.65, 1.0 + 0.95599, 1.0 + 0.95599),
        (5, 12.0, 2, 12.05, 0.0, 1.0 + 0.95599),
    ];
    for (seq, t, track, x, e10, eall) in script {
        h.ingest(&frame(seq, t, track, x, 5.05), &src, 0).expect("accepted");
        let ten = h.grid(Family::Heat, "10s").expect("10s");
        let all = h.grid(Family::Heat, "all").expect("all");
        assert!((at(&ten, &g, 5.05, 5.05) - e10).abs() < 1e-3, "10s after seq {seq}: {}", at(&ten, &g, 5.05, 5.05));
        assert!((at(&all, &g, 5.05, 5.05) - eall).abs() < 1e-3, "all after seq {seq}: {}", at(&all, &g, 5.05, 5.05));
    }
}

/// A still person whose estimate jitters by +-0.3 m is plotted once with the settled
/// position, and again and again without it; a walker is re-plotted either way.
#[test]
fn settling_keeps_estimation_noise_from_replotting() {
    let site = site();
    let src = Source { kind: SourceKind::Camera, id: "c".into() };
    let plots = |settle_s: f64, speed_mps: f64| {
        let mut h = HubState::new(&site, ClockMode::Source);
        h.fusion.cfg.settle_s = settle_s;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (mut plots, mut last) = (0, None);
        for n in 0..100u64 {
            let t = n as f64 * 0.1;
            let x = 4.0 + speed_mps * t + rng.gen_range(-0.3..0.3);
            let y = 5.0 + rng.gen_range(-0.3..0.3);
            h.ingest(&frame(n + 1, t, 1, x as f32, y as f32), &src, 0).expect("accepted");
            let tr = &h.fusion.tracks()[0];
            let now = tr.plotted_cell.map(|c| (c, tr.plotted_at_m));
            if now != last {
                plots += 1;
                last = now;
            }
        }
        plots
    };
    let (still_settled, still_raw) = (plots(1.0, 0.0), plots(0.0, 0.0));
    assert!(still_settled <= 2, "a still person plotted {still_settled} times");
    assert!(still_raw > 10, "without settling the noise replots: {still_raw}");
    let walker = plots(1.0, 0.5);
    assert!(walker >= 10, "a walker 5 m in 10 s is re-plotted as they go: {walker}");
}
