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
#[path = "clock_tests.rs"]
mod tests;
