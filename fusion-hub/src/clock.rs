//! Time at the hub: its own clock (wall time read once, then carried by the monotonic
//! clock, so an NTP step on the hub's machine moves nothing), and each source's clock
//! aligned to it: sequence and stamp order, an offset learned from the least-delayed
//! frames, the bounds on how far ahead or behind a frame may be, and how a source whose
//! clock or numbering stepped is learned again.
//!
//! A source is never refused for good. Frames refused for their clock (`stamp_regress`,
//! `future_stamp`, `late_stamp`) are watched: once a run of them agrees on a new clock
//! (sequence and stamps rising, and on the wall clock the same offset to the hub within
//! `AGREE_NS`) for `RESYNC_FRAMES` frames over `RESYNC_SPAN_NS`, the source's clock is
//! taken from that run (`clock_resyncs`). A replay buffer's burst of old frames never
//! agrees on one offset (it arrives faster than it was stamped), so recovery is not
//! mistaken for a step. A frame from another Zenoh publisher than the source's last (a
//! restarted camera: a new session) starts its numbering and stamp order again
//! (`seq_resets`); a frame seen already (`stale_seq`, as a replay buffer resends them
//! under their own publisher's id) never re-learns anything.

use std::collections::BTreeMap;
use std::time::Instant;

use proto::Source;

use crate::state::Reject;
use crate::ClockMode;

const NS: f64 = 1e9;
/// Refused frames that must agree before a source's clock is learned again.
pub const RESYNC_FRAMES: u32 = 5;
/// Over at least this long (hub arrival time on the wall clock, the source's own stamps
/// on the source clock).
pub const RESYNC_SPAN_NS: u64 = 1_000_000_000;
/// On the wall clock, how closely the run's offsets to the hub must agree.
pub const AGREE_NS: i128 = 500_000_000;

/// The hub's clock: the wall time read once at start, carried on by the monotonic clock.
#[derive(Debug, Clone, Copy)]
pub struct HubClock {
    anchor_wall_ns: u64,
    anchor: Instant,
}

impl HubClock {
    /// Anchors the clock at the wall time now.
    pub fn start() -> HubClock {
        HubClock { anchor_wall_ns: node::now_ns(), anchor: Instant::now() }
    }

    /// Hub time now, nanoseconds since the Unix epoch as of the anchor.
    pub fn now_ns(&self) -> u64 {
        self.at(Instant::now())
    }

    /// Hub time at a monotonic instant.
    pub fn at(&self, t: Instant) -> u64 {
        let since = t.saturating_duration_since(self.anchor).as_nanos();
        self.anchor_wall_ns.saturating_add(u64::try_from(since).unwrap_or(u64::MAX))
    }
}

/// What the hub keeps of one source's clock.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SourceClock {
    pub last_seq: u64,
    pub last_stamp_ns: u64,
    /// Aligned time minus source stamp: on the wall clock hub time minus stamp at the
    /// least-delayed frame seen; on the source clock 0 unless the source was learned again.
    pub offset_ns: i128,
    /// Hub time of the last accepted frame (what expiry of idle sources looks at).
    pub seen_ns: u64,
    /// Arrival time of the last accepted frame (on the source clock: whether the source
    /// is still sending while another's stamps leap ahead).
    pub arrived_ns: u64,
    /// The Zenoh publisher (session and entity) of its last accepted frame, where the
    /// sample said: a new one is a restarted source, whose numbering starts again.
    pub publisher: Option<String>,
    /// Frames refused in a row that agree on a new clock.
    #[serde(skip)]
    run: Option<Run>,
}

#[derive(Debug, Clone, Copy)]
struct Run {
    frames: u32,
    first_ref_ns: u64,
    first_stamp_ns: u64,
    last_seq: u64,
    last_stamp_ns: u64,
    /// Least offset (reference minus stamp) seen in the run.
    offset_ns: i128,
}

/// A frame's clock accepted: where it goes in hub time and how late it was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Admitted {
    pub aligned_ns: u64,
    pub late_s: f64,
    /// The source's clock was learned again with this frame.
    pub resync: bool,
}

/// One frame as its clock is judged: its numbering and stamp, when it arrived and what
/// the hub's clock read, and the Zenoh publisher that sent it (where the sample says).
#[derive(Debug, Clone, Copy)]
pub struct Framing<'a> {
    pub seq: u64,
    pub stamp_ns: u64,
    pub arrival_ns: u64,
    pub now_ns: u64,
    pub publisher: Option<&'a str>,
}

/// The bounds frames are judged by.
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    pub mode: ClockMode,
    pub max_future_s: f64,
    pub max_late_s: f64,
}

/// Every source's clock.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct SourceClocks {
    sources: BTreeMap<Source, SourceClock>,
    /// Sources whose clock was learned again after a step.
    pub resyncs: u64,
    /// Sources heard from a new publisher with their numbering started again (restarts).
    pub seq_resets: u64,
}

impl SourceClocks {
    pub fn len(&self) -> usize {
        self.sources.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sources.is_empty()
    }

    pub fn get(&self, s: &Source) -> Option<&SourceClock> {
        self.sources.get(s)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&Source, &SourceClock)> {
        self.sources.iter()
    }

    pub fn remove(&mut self, s: &Source) {
        self.sources.remove(s);
    }

    /// Judges one frame's sequence and stamp from `source`, which arrived at `arrival_ns`
    /// when the hub's clock read `now_ns`. Accepted, the source's clock moves on; refused,
    /// only the watch for a new clock does.
    pub fn admit(&mut self, b: &Bounds, source: &Source, f: Framing<'_>) -> Result<Admitted, Reject> {
        let Framing { seq, stamp_ns, arrival_ns, now_ns, publisher } = f;
        let reference = match b.mode {
            ClockMode::Wall => arrival_ns,
            ClockMode::Source => now_ns,
        };
        // On the source clock a frame may lead the clock only while no other source is
        // sending: then a leap is time passing (a pause, a restarted simulation), else it
        // would make every other source late.
        let lead_bound = b.mode == ClockMode::Wall || self.others_sending(source, arrival_ns, b.max_late_s);
        let Some(s) = self.sources.get_mut(source) else {
            let (mut c, admitted) = first(b, seq, stamp_ns, reference, lead_bound)?;
            c.arrived_ns = arrival_ns;
            c.publisher = publisher.map(str::to_string);
            self.sources.insert(source.clone(), c);
            return Ok(admitted);
        };
        // Another publisher on the source's key: the source restarted (a replay buffer
        // resends a session's frames under that session's own id). Its numbering and
        // stamps start again; its clock offset stays until its frames say otherwise.
        if let (Some(new), Some(old)) = (publisher, s.publisher.as_deref()) {
            if new != old {
                self.seq_resets += u64::from(seq <= s.last_seq);
                s.publisher = Some(new.to_string());
                s.last_seq = 0;
                s.last_stamp_ns = 0;
                s.run = None;
            }
        }
        match judge(b, s, seq, stamp_ns, reference, lead_bound) {
            Ok((offset_ns, admitted)) => {
                let publisher = publisher.map(str::to_string).or(s.publisher.take());
                *s = SourceClock {
                    last_seq: seq,
                    last_stamp_ns: stamp_ns,
                    offset_ns,
                    seen_ns: reference,
                    arrived_ns: arrival_ns,
                    publisher,
                    run: None,
                };
                Ok(admitted)
            }
            // A frame seen already is never a new clock.
            Err(reject @ Reject::StaleSeq { .. }) => Err(reject),
            Err(reject) => match watch(b, s, seq, stamp_ns, reference) {
                Some(mut c) => {
                    let aligned_ns = align(b, c.offset_ns, stamp_ns, reference);
                    c.arrived_ns = arrival_ns;
                    *s = c;
                    self.resyncs += 1;
                    Ok(Admitted { aligned_ns, late_s: 0.0, resync: true })
                }
                None => Err(reject),
            },
        }
    }

    /// Whether a source other than `source` had a frame accepted within `window_s` of
    /// `arrival_ns`.
    fn others_sending(&self, source: &Source, arrival_ns: u64, window_s: f64) -> bool {
        let window = (window_s.max(0.0) * NS) as u64;
        self.sources.iter().any(|(s, c)| s != source && c.arrived_ns.saturating_add(window) >= arrival_ns)
    }

    /// Forgets sources unseen since `before_ns` among those `forgettable` says may go.
    pub fn forget_idle(&mut self, before_ns: u64, forgettable: impl Fn(&Source) -> bool) -> usize {
        let n = self.sources.len();
        self.sources.retain(|s, c| c.seen_ns >= before_ns || !forgettable(s));
        n - self.sources.len()
    }

    /// The idle source that may be forgotten first (least recently seen).
    pub fn stalest(&self, forgettable: impl Fn(&Source) -> bool) -> Option<Source> {
        self.sources.iter().filter(|(s, _)| forgettable(s)).min_by_key(|(_, c)| c.seen_ns).map(|(s, _)| s.clone())
    }
}

fn align(b: &Bounds, offset_ns: i128, stamp_ns: u64, reference: u64) -> u64 {
    let aligned = i128::from(stamp_ns) + offset_ns;
    match b.mode {
        // Never after the frame arrived.
        ClockMode::Wall => aligned.clamp(0, i128::from(reference)) as u64,
        ClockMode::Source => aligned.clamp(0, i128::from(u64::MAX)) as u64,
    }
}

/// A source's first frame: on the wall clock its offset is learned from it; on the source
/// clock it must not lead the hub's clock by more than `max_future_s` (the very first
/// frame of all sets the clock).
fn first(
    b: &Bounds,
    seq: u64,
    stamp_ns: u64,
    reference: u64,
    lead_bound: bool,
) -> Result<(SourceClock, Admitted), Reject> {
    let stamp = i128::from(stamp_ns);
    let (offset_ns, aligned_ns, late_s) = match b.mode {
        ClockMode::Wall => (i128::from(reference) - stamp, reference, 0.0),
        ClockMode::Source => {
            let behind = (i128::from(reference) - stamp) as f64 / NS;
            if reference > 0 {
                if lead_bound && -behind > b.max_future_s {
                    return Err(Reject::FutureStamp(-behind));
                }
                if behind > b.max_late_s {
                    return Err(Reject::LateStamp(behind));
                }
            }
            (0, stamp_ns, behind.max(0.0))
        }
    };
    let c = SourceClock {
        last_seq: seq,
        last_stamp_ns: stamp_ns,
        offset_ns,
        seen_ns: reference,
        arrived_ns: 0,
        publisher: None,
        run: None,
    };
    Ok((c, Admitted { aligned_ns, late_s, resync: false }))
}

/// Judges a frame of a known source: order, then lead and lag. Gives the new offset.
fn judge(
    b: &Bounds,
    s: &SourceClock,
    seq: u64,
    stamp_ns: u64,
    reference: u64,
    lead_bound: bool,
) -> Result<(i128, Admitted), Reject> {
    if seq <= s.last_seq {
        return Err(Reject::StaleSeq { seq, last: s.last_seq });
    }
    if stamp_ns < s.last_stamp_ns {
        return Err(Reject::StampRegress((s.last_stamp_ns - stamp_ns) as f64 / NS));
    }
    let stamp = i128::from(stamp_ns);
    match b.mode {
        ClockMode::Wall => {
            let delay = i128::from(reference) - stamp;
            let late = (delay - s.offset_ns) as f64 / NS;
            if late < -b.max_future_s {
                return Err(Reject::FutureStamp(-late));
            }
            if late > b.max_late_s {
                return Err(Reject::LateStamp(late));
            }
            // The offset follows the least-delayed frames, creeping up 1 ms a frame so a
            // source whose clock slows is followed too.
            let offset = delay.min(s.offset_ns + 1_000_000);
            Ok((
                offset,
                Admitted { aligned_ns: align(b, offset, stamp_ns, reference), late_s: late.max(0.0), resync: false },
            ))
        }
        ClockMode::Source => {
            let aligned = stamp + s.offset_ns;
            let behind = (i128::from(reference) - aligned) as f64 / NS;
            if lead_bound && -behind > b.max_future_s {
                return Err(Reject::FutureStamp(-behind));
            }
            if behind > b.max_late_s {
                return Err(Reject::LateStamp(behind));
            }
            Ok((
                s.offset_ns,
                Admitted {
                    aligned_ns: align(b, s.offset_ns, stamp_ns, reference),
                    late_s: behind.max(0.0),
                    resync: false,
                },
            ))
        }
    }
}

/// Watches a refused frame for a new clock; gives the source's new clock once a run of
/// refused frames agrees on one.
fn watch(b: &Bounds, s: &mut SourceClock, seq: u64, stamp_ns: u64, reference: u64) -> Option<SourceClock> {
    // On the source clock a frame behind the hub's clock is old, not a new clock: only a
    // step ahead or a restart of stamps or numbering is learned again.
    if b.mode == ClockMode::Source && seq > s.last_seq && stamp_ns >= s.last_stamp_ns {
        let behind = i128::from(reference) - (i128::from(stamp_ns) + s.offset_ns);
        if behind > 0 {
            s.run = None;
            return None;
        }
    }
    let offset = i128::from(reference) - i128::from(stamp_ns);
    let agrees = |r: &Run| {
        seq > r.last_seq
            && stamp_ns > r.last_stamp_ns
            && (b.mode == ClockMode::Source || (offset - r.offset_ns).abs() <= AGREE_NS)
    };
    let run = match s.run {
        Some(r) if agrees(&r) => Run {
            frames: r.frames + 1,
            last_seq: seq,
            last_stamp_ns: stamp_ns,
            offset_ns: r.offset_ns.min(offset),
            ..r
        },
        _ => Run {
            frames: 1,
            first_ref_ns: reference,
            first_stamp_ns: stamp_ns,
            last_seq: seq,
            last_stamp_ns: stamp_ns,
            offset_ns: offset,
        },
    };
    let span = match b.mode {
        ClockMode::Wall => reference.saturating_sub(run.first_ref_ns),
        ClockMode::Source => stamp_ns.saturating_sub(run.first_stamp_ns),
    };
    if run.frames < RESYNC_FRAMES || span < RESYNC_SPAN_NS {
        s.run = Some(run);
        return None;
    }
    let offset_ns = match b.mode {
        ClockMode::Wall => run.offset_ns,
        // The run goes on from the hub's clock as it reads now.
        ClockMode::Source => offset,
    };
    let c = SourceClock {
        last_seq: seq,
        last_stamp_ns: stamp_ns,
        offset_ns,
        seen_ns: reference,
        arrived_ns: 0,
        publisher: s.publisher.clone(),
        run: None,
    };
    Some(c)
}

#[cfg(test)]
mod tests {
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

    /// Sends a camera at 10 Hz whose clock reads `skew` ahead of the hub's and arrives
    /// 20 ms after capture; gives the reasons of the frames `from..to` (tenths of a second).
    fn outcomes(
        c: &mut SourceClocks,
        b: &Bounds,
        id: &str,
        seq0: u64,
        steps: std::ops::Range<u64>,
        skew_ns: i128,
    ) -> Vec<&'static str> {
        steps
            .map(|k| {
                let arrival = HUB0 + k * 100 * MS + 20 * MS;
                let stamp = (i128::from(HUB0 + k * 100 * MS) + skew_ns) as u64;
                let now = match b.mode {
                    ClockMode::Wall => arrival,
                    ClockMode::Source => HUB0 + k * 100 * MS,
                };
                match c.admit(b, &cam(id), fr(seq0 + k, stamp, arrival, now)) {
                    Ok(a) if a.resync => "resync",
                    Ok(_) => "ok",
                    Err(e) => e.reason(),
                }
            })
            .collect()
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

    /// A camera at 10 Hz from publisher `publisher`, frames `steps` numbered from `seq0`
    /// at `back_s` behind the hub's clock; gives each frame's outcome.
    fn session(
        c: &mut SourceClocks,
        b: &Bounds,
        publisher: &str,
        seq0: u64,
        steps: std::ops::Range<u64>,
        back_s: u64,
    ) -> Vec<&'static str> {
        steps
            .map(|k| {
                let t = HUB0 + k * 100 * MS;
                let arrival = t + 20 * MS;
                let now = if b.mode == ClockMode::Wall { arrival } else { t };
                let f = Framing {
                    seq: seq0 + k,
                    stamp_ns: t - back_s * S,
                    arrival_ns: arrival,
                    now_ns: now,
                    publisher: Some(publisher),
                };
                match c.admit(b, &cam("a"), f) {
                    Ok(a) if a.resync => "resync",
                    Ok(_) => "ok",
                    Err(e) => e.reason(),
                }
            })
            .collect()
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
}
