//! What the hub keeps over time (issue 20): per-minute statistics per site and zone, and
//! the heat and risk grids summed over `[history] grid_step_s`, in a store that outlives
//! the process. Aggregates only: never a detection, one person's position or a track id.
//!
//! - [`Recorder`] lives in `HubState` and is fed on the hub clock: each second's
//!   statistics sample and each completed second's heat and risk slab. When a minute or a
//!   grid step ends it is closed into `closed`, which the writer task takes off the lock.
//! - [`store::Store`] is the embedded database (redb) the closed records go to, and what
//!   the history queryables read (`query.rs`).
//! - [`codec`] packs a grid step small enough for 30 days to fit in the store's budget.

pub mod ask;
pub mod codec;
pub mod query;
pub mod store;
pub mod task;

/// Tests: a peer session on a loopback port of its own (multicast scouting off), connected
/// to `connect` when given.
#[cfg(test)]
pub(crate) async fn loopback_peer(connect: Option<&str>) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    let connect = format!("{:?}", connect.into_iter().collect::<Vec<_>>());
    for (k, v) in [
        ("mode", "\"peer\""),
        ("scouting/multicast/enabled", "false"),
        ("listen/endpoints", "[\"tcp/127.0.0.1:0\"]"),
        ("connect/endpoints", connect.as_str()),
    ] {
        c.insert_json5(k, v).expect("config");
    }
    zenoh::open(c).await.expect("session")
}

use crate::state::Family;
use crate::stats::{Aggregate, Sample, Sums};

const MINUTE_S: u64 = 60;

/// One closed record, ready for the store.
#[derive(Debug, Clone, PartialEq)]
pub enum Closed {
    /// A minute's statistics: zone and line names in the order of `agg.zone_*`, `agg.line_*`.
    Minute { start_s: u64, zones: Vec<String>, lines: Vec<String>, agg: Box<Aggregate> },
    /// A grid step: the sum of `seconds` per-second slabs starting at `start_s`.
    Grid { family: Family, start_s: u64, seconds: u32, cells: Vec<f32> },
}

impl Closed {
    pub fn start_s(&self) -> u64 {
        match self {
            Closed::Minute { start_s, .. } | Closed::Grid { start_s, .. } => *start_s,
        }
    }
}

impl Closed {
    /// The record as the wire has it (`proto::HistoryPart`).
    pub fn to_part(&self) -> proto::HistoryPart {
        match self {
            Closed::Minute { start_s, zones, lines, agg } => proto::HistoryPart::Minute {
                start_s: *start_s,
                zones: zones.clone(),
                lines: lines.clone(),
                sums: agg.clone(),
            },
            Closed::Grid { family, start_s, seconds, cells } => proto::HistoryPart::Grid {
                family: family.name().to_string(),
                start_s: *start_s,
                seconds: *seconds,
                cells: cells.clone(),
            },
        }
    }

    /// A validated wire part back (`None`: a family this hub does not keep).
    pub fn from_part(p: proto::HistoryPart) -> Option<Closed> {
        Some(match p {
            proto::HistoryPart::Minute { start_s, zones, lines, sums } => {
                Closed::Minute { start_s, zones, lines, agg: sums }
            }
            proto::HistoryPart::Grid { family, start_s, seconds, cells } => {
                Closed::Grid { family: Family::parse(&family)?, start_s, seconds, cells }
            }
        })
    }
}

/// `parts` of `site`'s history as one published record (`replace`: see the field).
pub fn record(
    site: &str,
    step_s: u64,
    geom: &site::GridGeometry,
    replace: bool,
    parts: &[Closed],
) -> proto::HistoryRecord {
    proto::HistoryRecord {
        version: proto::VERSION,
        site: site.to_string(),
        step_s: u32::try_from(step_s).unwrap_or(u32::MAX),
        origin_m: geom.origin_m,
        resolution_m: geom.resolution_m,
        width: geom.width,
        height: geom.height,
        replace,
        parts: parts.iter().map(Closed::to_part).collect(),
    }
}

/// A grid step being summed.
#[derive(Debug, Clone)]
struct Step {
    start_s: u64,
    seconds: u32,
    cells: Vec<f32>,
}

/// The open minute and grid steps, and what has closed since the writer last took it.
#[derive(Debug, Clone)]
pub struct Recorder {
    step_s: u64,
    zones: Vec<String>,
    lines: Vec<String>,
    minute: Option<(u64, Aggregate)>,
    heat: Option<Step>,
    risk: Option<Step>,
    /// Closed records the writer has not taken yet, oldest first.
    pub closed: Vec<Closed>,
    /// Records the writer took and has not yet written (a write in progress, or one that
    /// failed and is retried): still answered from here, so that no query made while a
    /// write is under way misses them (`Store::gate` orders the two).
    pub writing: Vec<Closed>,
    /// Records dropped because the writer fell `MAX_PENDING` behind.
    pub dropped: u64,
}

/// Closed records held at most while the writer is behind: about 10 minutes' worth at a
/// 60 s step. Past it the oldest are dropped and counted (`history_dropped`), so a store
/// that stopped writing cannot grow the hub.
pub const MAX_PENDING: usize = 64;

impl Recorder {
    pub fn new(step_s: u32, zones: Vec<String>, lines: Vec<String>) -> Recorder {
        Recorder {
            step_s: u64::from(step_s.max(1)),
            zones,
            lines,
            minute: None,
            heat: None,
            risk: None,
            closed: Vec::new(),
            writing: Vec::new(),
            dropped: 0,
        }
    }

    pub fn step_s(&self) -> u64 {
        self.step_s
    }

    /// Takes one second's statistics sample (seconds arrive in order).
    pub fn sample(&mut self, s: &Sample) {
        let start = s.sec - s.sec % MINUTE_S;
        if self.minute.as_ref().is_some_and(|(m, _)| *m != start) {
            self.close_minute();
        }
        let (_, agg) = self.minute.get_or_insert_with(|| (start, Aggregate::default()));
        agg.add(s);
    }

    /// Takes one completed second's slab of a grid family.
    /// Adds one second's slab to its grid step; only `touched` holds anything.
    pub fn grid_second(&mut self, family: Family, sec: u64, slab: &[f32], touched: &[std::ops::Range<usize>]) {
        let start = sec - sec % self.step_s;
        if self.step(family).as_ref().is_some_and(|st| st.start_s != start) {
            self.close_grid(family);
        }
        let st =
            self.step(family).get_or_insert_with(|| Step { start_s: start, seconds: 0, cells: vec![0.0; slab.len()] });
        if st.cells.len() == slab.len() {
            st.seconds += 1;
            for r in touched.iter().filter(|r| r.end <= slab.len()) {
                st.cells[r.clone()].iter_mut().zip(&slab[r.clone()]).for_each(|(c, v)| *c += v);
            }
        }
    }

    /// Closes whatever is open (at shutdown): a part minute and part steps are kept too,
    /// and a later part of the same minute or step is added to them by the store.
    pub fn flush(&mut self) {
        self.close_minute();
        self.close_grid(Family::Heat);
        self.close_grid(Family::Risk);
    }

    /// What is not in the store yet: the closed records the writer has not taken and the
    /// open minute and steps so far (grids only when `grids`), so that a history answer
    /// reaches up to now.
    pub fn unwritten(&self, grids: bool) -> Vec<Closed> {
        let mut out = (self.writing.iter().chain(&self.closed))
            .filter(|c| grids || matches!(c, Closed::Minute { .. }))
            .cloned()
            .collect::<Vec<_>>();
        if let Some((start_s, agg)) = &self.minute {
            let (zones, lines) = (self.zones.clone(), self.lines.clone());
            out.push(Closed::Minute { start_s: *start_s, zones, lines, agg: Box::new(agg.clone()) });
        }
        if grids {
            for (family, st) in [(Family::Heat, &self.heat), (Family::Risk, &self.risk)] {
                if let Some(st) = st.as_ref().filter(|st| st.seconds > 0) {
                    let (start_s, seconds, cells) = (st.start_s, st.seconds, st.cells.clone());
                    out.push(Closed::Grid { family, start_s, seconds, cells });
                }
            }
        }
        out
    }

    /// What closed since the last call, oldest first; it is `writing` until `written`.
    pub fn take(&mut self) -> Vec<Closed> {
        let fresh = std::mem::take(&mut self.closed);
        self.writing.extend(fresh.iter().cloned());
        fresh
    }

    /// The writer's write ended: `still` is what it has yet to write.
    pub fn written(&mut self, still: &[Closed]) {
        self.writing = still.to_vec();
    }

    fn push(&mut self, c: Closed) {
        self.closed.push(c);
        let over = self.closed.len().saturating_sub(MAX_PENDING);
        self.closed.drain(..over);
        self.dropped += over as u64;
    }

    fn step(&mut self, family: Family) -> &mut Option<Step> {
        match family {
            Family::Heat => &mut self.heat,
            Family::Risk => &mut self.risk,
        }
    }

    fn close_minute(&mut self) {
        if let Some((start_s, agg)) = self.minute.take() {
            if agg.seconds > 0 {
                let (zones, lines) = (self.zones.clone(), self.lines.clone());
                self.push(Closed::Minute { start_s, zones, lines, agg: Box::new(agg) });
            }
        }
    }

    fn close_grid(&mut self, family: Family) {
        if let Some(st) = self.step(family).take() {
            if st.seconds > 0 {
                self.push(Closed::Grid { family, start_s: st.start_s, seconds: st.seconds, cells: st.cells });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(sec: u64, people: u32) -> Sample {
        let mut s = Sample { sec, zone_people: vec![people], ..Default::default() };
        for _ in 0..people {
            s.count(proto::MaskState::Unknown, proto::Posture::Standing);
        }
        s
    }

    #[test]
    fn minutes_close_when_the_next_begins_and_flush_keeps_the_part_minute() {
        let mut r = Recorder::new(300, vec!["seating".into()], vec![]);
        for sec in 119..=181 {
            r.sample(&sample(sec, 2));
        }
        let closed = r.take();
        let starts: Vec<u64> = closed.iter().map(Closed::start_s).collect();
        assert_eq!(starts, vec![60, 120], "second 119 in minute 60, 120..=179 in minute 120");
        let Closed::Minute { agg, zones, .. } = &closed[1] else { panic!("a minute") };
        assert_eq!((agg.seconds, agg.people_sum, agg.zone_sum.clone()), (60, 120, vec![120]));
        assert_eq!(zones, &vec!["seating".to_string()]);
        r.flush();
        let rest = r.take();
        assert!(matches!(&rest[..], [Closed::Minute { start_s: 180, agg, .. }] if agg.seconds == 2));
    }

    #[test]
    fn grid_steps_sum_their_seconds_on_step_boundaries() {
        let mut r = Recorder::new(300, vec![], vec![]);
        for sec in 298..=301 {
            r.grid_second(Family::Heat, sec, &[1.0, 2.0], std::slice::from_ref(&(0..2)));
        }
        r.grid_second(Family::Risk, 299, &[0.5, 0.0], std::slice::from_ref(&(0..2)));
        r.flush();
        let closed = r.take();
        let want = vec![
            Closed::Grid { family: Family::Heat, start_s: 0, seconds: 2, cells: vec![2.0, 4.0] },
            Closed::Grid { family: Family::Heat, start_s: 300, seconds: 2, cells: vec![2.0, 4.0] },
            Closed::Grid { family: Family::Risk, start_s: 0, seconds: 1, cells: vec![0.5, 0.0] },
        ];
        assert_eq!(closed, want);
    }

    /// A query while the writer writes: what it took is still answered from the hub
    /// until the write ended; what a failed write keeps, until it is written.
    #[test]
    fn records_being_written_are_still_unwritten_until_the_write_ends() {
        let mut r = Recorder::new(300, vec![], vec![]);
        for sec in 0..=120 {
            r.sample(&sample(sec, 1));
        }
        let starts = |r: &Recorder| r.unwritten(false).iter().map(Closed::start_s).collect::<Vec<_>>();
        assert_eq!(starts(&r), vec![0, 60, 120], "two closed, one open");
        let batch = r.take();
        assert_eq!(starts(&r), vec![0, 60, 120], "taken, not yet written");
        r.written(&batch[1..]);
        assert_eq!(starts(&r), vec![60, 120], "minute 0 written, minute 60 kept for a retry");
        r.written(&[]);
        assert_eq!(starts(&r), vec![120]);
    }

    #[test]
    fn a_writer_that_falls_behind_loses_the_oldest_records_not_the_hub() {
        let mut r = Recorder::new(60, vec![], vec![]);
        for m in 0..(MAX_PENDING as u64 + 10) {
            r.sample(&sample(m * 60, 1));
        }
        assert_eq!(r.closed.len(), MAX_PENDING);
        assert_eq!(r.closed[0].start_s(), 9 * 60, "the oldest nine went first");
        assert_eq!(r.dropped, 9);
    }
}
