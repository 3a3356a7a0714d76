//! The source clocks' tests (`clock.rs`).

use super::*;
use proto::SourceKind;

const S: u64 = 1_000_000_000;
const MS: u64 = 1_000_000;
const HUB0: u64 = 1_900_000_000 * S;

fn cam(id: &str) -> Source {
    Source { kind: SourceKind::Camera, id: id.into() }
}

fn fr(seq: u64, stamp_ns: u64, arrival_ns: u64, now_ns: u64) -> Framing<'static> {
    Framing { seq, stamp_ns, arrival_ns, now_ns, publisher: None }
}

fn bounds(mode: ClockMode) -> Bounds {
    Bounds { mode, max_future_s: 5.0, max_late_s: 10.0 }
}

/// A camera at 10 Hz arriving 20 ms after capture: frames `steps` (tenths of a second)
/// numbered from `seq0`, its clock `skew_ns` off the hub's, sent by `publisher` where
/// given; gives each frame's outcome.
fn frames(
    c: &mut SourceClocks,
    b: &Bounds,
    (id, publisher): (&str, Option<&str>),
    seq0: u64,
    steps: std::ops::Range<u64>,
    skew_ns: i128,
) -> Vec<&'static str> {
    steps
        .map(|k| {
            let t = HUB0 + k * 100 * MS;
            let arrival = t + 20 * MS;
            let now = if b.mode == ClockMode::Wall { arrival } else { t };
            let f = Framing {
                seq: seq0 + k,
                stamp_ns: (i128::from(t) + skew_ns) as u64,
                arrival_ns: arrival,
                now_ns: now,
                publisher,
            };
            match c.admit(b, &cam(id), f) {
                Ok(a) if a.resync => "resync",
                Ok(_) => "ok",
                Err(e) => e.reason(),
            }
        })
        .collect()
}

/// Camera `id`, no publisher, its clock `skew_ns` ahead of the hub's.
fn outcomes(
    c: &mut SourceClocks,
    b: &Bounds,
    id: &str,
    seq0: u64,
    steps: std::ops::Range<u64>,
    skew_ns: i128,
) -> Vec<&'static str> {
    frames(c, b, (id, None), seq0, steps, skew_ns)
}

/// Frames after the first refusal until heard again (0 when none was refused).
fn heard_again_after(out: &[&str]) -> Option<usize> {
    let Some(refused) = out.iter().position(|o| *o != "ok") else { return Some(0) };
    out[refused..].iter().position(|o| *o == "resync").map(|k| k + 1)
}

#[test]
fn a_source_clock_stepped_60_s_either_way_is_heard_again_within_seconds() {
    for mode in [ClockMode::Wall, ClockMode::Source] {
        for step_s in [60i128, -60] {
            let b = bounds(mode);
            let mut c = SourceClocks::default();
            assert!(outcomes(&mut c, &b, "a", 1, 0..50, 0).iter().all(|o| *o == "ok"));
            // The clock steps at 5 s; the camera goes on numbering its frames.
            let out = outcomes(&mut c, &b, "a", 1, 50..150, step_s * S as i128);
            let frames = heard_again_after(&out).unwrap_or(usize::MAX);
            // Heard again within 2 s of frames (the goals: 6 s wall, 3 s source).
            assert!(frames <= 20, "{mode:?} step {step_s} s: {out:?}");
            let after: Vec<_> = out.iter().skip(frames).collect();
            assert!(after.iter().all(|o| **o == "ok"), "{mode:?} step {step_s}: refused after the resync: {out:?}");
        }
    }
}

/// Camera `a` from publisher `publisher`, `back_s` behind the hub's clock.
fn session(
    c: &mut SourceClocks,
    b: &Bounds,
    publisher: &str,
    seq0: u64,
    steps: std::ops::Range<u64>,
    back_s: u64,
) -> Vec<&'static str> {
    frames(c, b, ("a", Some(publisher)), seq0, steps, -i128::from(back_s * S))
}

#[test]
fn a_camera_restarted_with_its_numbering_behind_is_heard_again_and_a_replay_is_not() {
    for mode in [ClockMode::Wall, ClockMode::Source] {
        let b = bounds(mode);
        let mut c = SourceClocks::default();
        assert!(session(&mut c, &b, "zid-1:7", 1_000_000, 0..50, 0).iter().all(|o| *o == "ok"));
        // Its replay buffer resends frames the hub has: refused, however many.
        let again = session(&mut c, &b, "zid-1:7", 1_000_000 - 50, 50..100, 0);
        assert!(again.iter().all(|o| *o == "stale_seq"), "{mode:?}: {again:?}");
        // Restarted: a new session numbering from 1, the same clock.
        let out = session(&mut c, &b, "zid-2:7", 0, 100..150, 0);
        assert!(out.iter().all(|o| *o == "ok"), "{mode:?}: {out:?}");
        assert_eq!((c.seq_resets, c.resyncs), (1, 0), "{mode:?}");
    }
    // On the wall clock it may also come back with its clock behind: heard again
    // once its frames agree on the new clock.
    let b = bounds(ClockMode::Wall);
    let mut c = SourceClocks::default();
    assert!(session(&mut c, &b, "zid-1:7", 1_000_000, 0..50, 0).iter().all(|o| *o == "ok"));
    let out = session(&mut c, &b, "zid-3:7", 0, 50..100, 30);
    let k = out.iter().position(|o| *o == "resync").unwrap_or_else(|| panic!("{out:?}"));
    assert!(k < 20 && out[..k].iter().all(|o| *o == "late_stamp"), "{out:?}");
    assert!(out[k + 1..].iter().all(|o| *o == "ok"), "{out:?}");
    assert_eq!((c.seq_resets, c.resyncs), (1, 1));
}

#[test]
fn a_burst_of_old_frames_from_a_replay_buffer_is_not_taken_for_a_new_clock() {
    let b = bounds(ClockMode::Wall);
    let mut c = SourceClocks::default();
    assert!(outcomes(&mut c, &b, "a", 1, 0..50, 0).iter().all(|o| *o == "ok"));
    // A cut of 60 s; the replay buffer then delivers the 600 frames of the cut at 1 ms
    // apart, 12..60 s late (some over max_late_s), then live frames resume.
    let cut0 = HUB0 + 5 * S;
    let back = cut0 + 60 * S;
    let mut results = Vec::new();
    for k in 0..600u64 {
        let stamp = cut0 + k * 100 * MS;
        let arrival = back + k * MS;
        results.push(c.admit(&b, &cam("a"), fr(51 + k, stamp, arrival, arrival)).map(|a| a.resync));
    }
    assert!(results.iter().all(|r| !matches!(r, Ok(true))), "recovery taken for a clock step");
    // Live frames resume on the old clock and are accepted.
    for k in 0..20u64 {
        let stamp = back + 600 * MS + k * 100 * MS;
        let r = c.admit(&b, &cam("a"), fr(700 + k, stamp, stamp + 20 * MS, stamp + 20 * MS));
        assert_eq!(r.map(|a| a.resync), Ok(false), "live frame {k}");
    }
}

#[test]
fn on_the_source_clock_one_frame_far_ahead_moves_nothing() {
    let b = bounds(ClockMode::Source);
    let mut c = SourceClocks::default();
    assert!(outcomes(&mut c, &b, "a", 1, 0..20, 0).iter().all(|o| *o == "ok"));
    // A new source's first frame a day ahead of the hub's clock, while "a" sends.
    let now = HUB0 + 2 * S;
    let r = c.admit(&b, &cam("wild"), fr(1, now + 86_400 * S, now, now));
    assert_eq!(r.map_err(|e| e.reason()), Err("future_stamp"));
    // And another source's: "wild" was never accepted, so only "a" is sending.
    c.admit(&b, &cam("b"), fr(1, now, now, now)).expect("b's first frame");
    let r = c.admit(&b, &cam("a"), fr(100, now + 86_400 * S, now, now));
    assert_eq!(r.map_err(|e| e.reason()), Err("future_stamp"));
    // The honest source goes on.
    assert!(outcomes(&mut c, &b, "a", 200, 20..40, 0).iter().all(|o| *o == "ok"));
}

/// A source alone on the source clock that pauses and resumes: its stamps leap, and
/// that is time passing.
#[test]
fn on_the_source_clock_a_lone_source_may_leap() {
    let b = bounds(ClockMode::Source);
    let mut c = SourceClocks::default();
    assert!(c.admit(&b, &cam("a"), fr(1, HUB0, HUB0, HUB0)).is_ok());
    let r = c.admit(&b, &cam("a"), fr(2, HUB0 + 60 * S, HUB0 + 60 * S, HUB0));
    assert_eq!(r.map(|a| a.aligned_ns), Ok(HUB0 + 60 * S));
}

#[test]
fn a_wild_stamp_is_got_over() {
    let b = bounds(ClockMode::Wall);
    let mut c = SourceClocks::default();
    // A first frame stamped near the end of time sets the source's clock there.
    assert!(c.admit(&b, &cam("a"), fr(1, u64::MAX - 5, HUB0, HUB0)).is_ok());
    let out = outcomes(&mut c, &b, "a", 2, 0..30, 0);
    let k = heard_again_after(&out).expect("heard again");
    assert!(k <= 12 && out.iter().skip(k).all(|o| *o == "ok"), "{out:?}");
}

#[test]
fn the_hub_clock_is_carried_by_the_monotonic_clock() {
    let c = HubClock { anchor_wall_ns: HUB0, anchor: Instant::now() };
    let later = c.anchor + std::time::Duration::from_millis(1500);
    assert_eq!(c.at(later), HUB0 + 1500 * MS);
    // Before the anchor is the anchor (never backwards).
    assert_eq!(c.at(c.anchor), HUB0);
}

#[test]
fn idle_sources_are_forgotten_stalest_first() {
    let b = bounds(ClockMode::Wall);
    let mut c = SourceClocks::default();
    for (k, id) in ["a", "b", "c"].iter().enumerate() {
        let t = HUB0 + k as u64 * S;
        c.admit(&b, &cam(id), fr(1, t, t, t)).expect("first frame");
    }
    assert_eq!(c.stalest(|s| s.id != "a"), Some(cam("b")));
    assert_eq!(c.forget_idle(HUB0 + 2 * S, |s| s.id != "a"), 1);
    assert_eq!(c.len(), 2);
    assert!(c.get(&cam("a")).is_some() && c.get(&cam("c")).is_some());
}
