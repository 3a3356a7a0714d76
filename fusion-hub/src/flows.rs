//! People flows from fused tracks, once a second: crossings of the site's counting lines
//! (`[[lines]]`) and visits to its zones (how long each stays).
//!
//! - A line is crossed when a track's firm side of it flips and the way from its last firm
//!   point to the new one crossed the segment (within `LINE_BAND_M` of its ends): a side is
//!   firm once the track is over `LINE_BAND_M` from the line, and near the segment (within
//!   `BIRTH_M` of its ends, so someone walking through a doorway on the slant, who is firm
//!   inside only past the segment's end, still counts). Jitter on the line changes nothing,
//!   so each crossing counts once; walking around a line's end counts nothing.
//! - A visit to a zone starts the first second a track is inside and ends once it has been
//!   over `ZONE_BAND_M` outside (or gone) for over `VISIT_GRACE_S`; its dwell is first to
//!   last second inside. A person stepping over the border and back is one visit. A track
//!   that breaks (gone while inside, and a new track starting within `HANDOVER_M` of where
//!   it was last seen, within the grace) hands its visit on: the person is still there,
//!   only the tracker lost them, so the visit goes on from its first second. A track lost
//!   standing still inside (moved under `WALK_M` in its last second: queueing, hidden
//!   behind others) keeps its visit `VISIT_KEEP_S` for a new track to take it over.
//! - A track that breaks while crossing (gone for over `LINE_GONE_NS`, and a new track
//!   first seen within `HANDOVER_M` of where it was last seen, within `LINE_HANDOVER_S`)
//!   hands its firm sides on, so the new track's first firm side completes the crossing.
//!   A new person there would have the same side anyway: sides are firm only away from
//!   the line, and the hand-over is nearer than a stride across it.
//! - People come and go through the doors, walking: a track first seen inside within
//!   `BIRTH_M` of a line (over its segment) that took no gone track's sides, and then
//!   walks `WALK_M` from where it was first seen, came in through it (a camera confirms a
//!   track some frames after it first sees someone); one last seen inside within
//!   `BIRTH_M` of a line, that moved `WALK_M` in its last second or two, and that no track
//!   took over within the hand-over window, went out through it (a camera loses people at
//!   the edge of its view). A seated person by a door whose track breaks neither came nor
//!   went.
//! - A visit whose track, with the tracks it was handed over from, was present under
//!   `MIN_TRACK_S` in all is not counted: a fused track that short-lived is the tracker
//!   splitting one person for a moment.
//! - Lines are judged on every fused-track update (`observe`), visits once a second.
//!
//! Only counts and durations leave this module: the per-track state stays in memory.

use std::collections::HashMap;

use proto::DWELL_BINS_S;

use crate::fusion::dist;
use site::{LineConfig, ZoneConfig};

/// How far from a line a side is firm, metres.
pub const LINE_BAND_M: f64 = 0.25;
/// How far outside its zone a visit goes on, metres: a person standing on the border,
/// whose estimate jitters across it, stays one visit.
pub const ZONE_BAND_M: f64 = 0.25;
/// How long away from a zone ends a visit, seconds.
pub const VISIT_GRACE_S: u64 = 3;
/// How long a visit whose track was lost standing still inside waits for a new track to
/// start on the person (within `HANDOVER_M`), seconds.
pub const VISIT_KEEP_S: u64 = 30;
/// How near a new track in a zone must start to where a gone track was last inside it,
/// to take over that track's visit, metres.
pub const HANDOVER_M: f64 = 1.0;
/// A track unseen this long is forgotten by the visit counter, seconds (the line counter
/// forgets it once no track can take it over, `gone_out`).
const FORGET_S: u64 = 30;
/// A track unseen this long (ns) is gone for the line counter's hand-over: a track still
/// updated every frame is never taken over.
pub const LINE_GONE_NS: u64 = 300_000_000;
/// How long a gone track's sides wait for a new track to take them, seconds.
pub const LINE_HANDOVER_S: u64 = 3;

/// A visit's track and zone (its index).
type VisitKey = (u64, usize);

#[derive(Debug, Clone, Copy)]
struct Visit {
    first_s: u64,
    last_in_s: u64,
    /// Where the track last was in (or near) the zone, and the second before.
    last_p: [f64; 2],
    trail_p: [f64; 2],
    /// The first second of the track that began it (carried over a hand-over).
    track_s: u64,
}

/// What one second's flows were.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Second {
    /// Per line: entries and exits.
    pub entries: Vec<u32>,
    pub exits: Vec<u32>,
    /// Per zone: the dwell of every visit that ended, seconds.
    pub dwell_s: Vec<Vec<u32>>,
}

/// The flow counter's per-track state.
#[derive(Debug, Clone)]
pub struct Flows {
    lines: Vec<LineConfig>,
    zones: Vec<ZoneConfig>,
    /// (track, line) → firm side (+1 inside, -1 outside).
    sides: HashMap<(u64, usize), (i8, [f64; 2])>,
    /// Track → where and when the line counter last saw it, and where it was a second or
    /// two before.
    seen: HashMap<u64, Seen>,
    /// Tracks that no gone track handed its sides to → where they were first seen.
    born: HashMap<u64, [f64; 2]>,
    /// (track, line) of tracks first seen inside at that door, not yet walked in from it.
    coming_in: std::collections::HashSet<(u64, usize)>,
    visits: HashMap<VisitKey, Visit>,
    /// Track → the first and last second it was present.
    lives: HashMap<u64, (u64, u64)>,
    /// Crossings observed in the second being filled.
    entries: Vec<u32>,
    exits: Vec<u32>,
}

impl Flows {
    pub fn new(zones: Vec<ZoneConfig>, lines: Vec<LineConfig>) -> Flows {
        let n = lines.len();
        Flows {
            lines,
            zones,
            sides: HashMap::new(),
            seen: HashMap::new(),
            born: HashMap::new(),
            coming_in: Default::default(),
            visits: HashMap::new(),
            lives: HashMap::new(),
            entries: vec![0; n],
            exits: vec![0; n],
        }
    }

    pub fn line_ids(&self) -> Vec<String> {
        self.lines.iter().map(|l| l.id.clone()).collect()
    }

    /// Takes one fused track's new position at `t_ns` (every update, so a quick pass
    /// through a doorway between two seconds still shows both firm sides).
    pub fn observe(&mut self, t_ns: u64, id: u64, p: [f64; 2]) {
        if self.lines.is_empty() {
            return;
        }
        match self.seen.get_mut(&id) {
            Some(s) => s.moved_to(p, t_ns),
            None => {
                self.seen.insert(id, Seen { p, at: t_ns, mark: (p, t_ns), before: p });
                if !self.take_over(t_ns, id, p) {
                    self.born.insert(id, p);
                }
            }
        }
        for k in 0..self.lines.len() {
            let line = &self.lines[k];
            let Some(d) = line.side(p) else { continue };
            if d.abs() <= LINE_BAND_M || !line.spans(p, BIRTH_M) {
                continue;
            }
            let side: i8 = if d > 0.0 { 1 } else { -1 };
            let was = self.sides.insert((id, k), (side, p));
            match (was, side) {
                // A flip counts if the way from the last firm point crossed the segment:
                // someone walking through a doorway on the slant is firm inside only past
                // the segment's end, and someone walking round the end crosses beyond it.
                (Some((-1, q)), 1) if line.crossed(q, p, LINE_BAND_M).is_some() => self.entries[k] += 1,
                (Some((1, q)), -1) if line.crossed(q, p, LINE_BAND_M).is_some() => self.exits[k] += 1,
                // First seen inside, at the door: it came in through it once it walks in.
                (None, 1) if self.born.get(&id).is_some_and(|&b| at_door(line, b)) => {
                    self.coming_in.insert((id, k));
                }
                _ => {}
            }
            if side == -1 {
                self.coming_in.remove(&(id, k));
            } else if self.coming_in.contains(&(id, k)) && self.born.get(&id).is_some_and(|&b| dist(b, p) >= WALK_M) {
                self.coming_in.remove(&(id, k));
                self.entries[k] += 1;
            }
        }
    }

    /// A new track `id` first seen at `p`: the firm sides of the nearest gone track within
    /// `HANDOVER_M`, gone under `LINE_HANDOVER_S`, become its own.
    fn take_over(&mut self, t_ns: u64, id: u64, p: [f64; 2]) -> bool {
        let window_ns = LINE_HANDOVER_S * 1_000_000_000;
        let gone = self
            .seen
            .iter()
            .filter(|&(&g, s)| g != id && t_ns >= s.at + LINE_GONE_NS && t_ns - s.at <= window_ns)
            .map(|(&g, s)| (g, dist(s.p, p)))
            .filter(|&(g, d)| d <= HANDOVER_M && (0..self.lines.len()).any(|k| self.sides.contains_key(&(g, k))))
            .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let Some((g, _)) = gone else { return false };
        self.seen.remove(&g);
        self.born.remove(&g);
        for k in 0..self.lines.len() {
            if let Some(side) = self.sides.remove(&(g, k)) {
                self.sides.insert((id, k), side);
            }
            self.coming_in.remove(&(g, k));
        }
        true
    }

    /// Tracks gone past the hand-over window at `sec`, last seen inside at a door: they
    /// went out through it. They are forgotten here (no track can take them over now).
    fn gone_out(&mut self, sec: u64) {
        let window = LINE_HANDOVER_S + 1;
        let dead: Vec<(u64, Seen)> =
            self.seen.iter().filter(|&(_, s)| sec > s.at / 1_000_000_000 + window).map(|(&id, s)| (id, *s)).collect();
        for (id, s) in dead {
            for k in 0..self.lines.len() {
                let line = &self.lines[k];
                if let Some((side, _)) = self.sides.remove(&(id, k)) {
                    // Lost inside at the door while walking to it: gone out through it.
                    if side == 1 && at_door(line, s.p) && dist(s.before, s.p) >= WALK_M {
                        self.exits[k] += 1;
                    }
                }
                self.coming_in.remove(&(id, k));
            }
            self.seen.remove(&id);
            self.born.remove(&id);
        }
    }

    /// Closes second `sec` with the tracks `present` (id, map position): the crossings
    /// observed since the last call, and the visits that ended.
    pub fn second(&mut self, sec: u64, present: &[(u64, [f64; 2])]) -> Second {
        self.gone_out(sec);
        let n = self.lines.len();
        let mut out = Second {
            entries: std::mem::replace(&mut self.entries, vec![0; n]),
            exits: std::mem::replace(&mut self.exits, vec![0; n]),
            dwell_s: vec![Vec::new(); self.zones.len()],
        };
        out.entries.resize(n, 0);
        out.exits.resize(n, 0);
        let here: std::collections::HashSet<u64> = present.iter().map(|&(id, _)| id).collect();
        for &(id, _) in present {
            self.lives.entry(id).or_insert((sec, sec)).1 = sec;
        }
        // Visits of tracks gone this second, per zone: what a new track may take over (a
        // short list, whatever the crowd: only broken tracks are on it).
        let mut orphans: Vec<Vec<(VisitKey, [f64; 2])>> = vec![Vec::new(); self.zones.len()];
        for (&(t, k), v) in &self.visits {
            if !here.contains(&t) {
                orphans[k].push(((t, k), v.last_p));
            }
        }
        for list in &mut orphans {
            list.sort_by_key(|(key, _)| *key);
        }
        for &(id, p) in present {
            for (k, zone) in self.zones.iter().enumerate() {
                let open = self.visits.get_mut(&(id, k));
                // A visit starts inside and goes on within `ZONE_BAND_M` of the zone.
                match open {
                    Some(v) if near(zone, p, ZONE_BAND_M) => {
                        v.last_in_s = sec;
                        v.trail_p = v.last_p;
                        v.last_p = p;
                    }
                    None if zone.contains(p[0], p[1]) => {
                        // A broken track's visit nearby, if there is one: the nearest.
                        let orphan = orphans[k]
                            .iter()
                            .enumerate()
                            .map(|(n, &(_, q))| (n, dist(q, p)))
                            .filter(|&(_, d)| d <= HANDOVER_M)
                            .min_by(|a, b| a.1.total_cmp(&b.1))
                            .map(|(n, _)| orphans[k].swap_remove(n).0);
                        let visit = match orphan.and_then(|key| self.visits.remove(&key)) {
                            Some(v) => {
                                Visit { first_s: v.first_s, last_in_s: sec, last_p: p, trail_p: p, track_s: v.track_s }
                            }
                            None => {
                                let track_s = self.lives.get(&id).map_or(sec, |l| l.0);
                                Visit { first_s: sec, last_in_s: sec, last_p: p, trail_p: p, track_s }
                            }
                        };
                        self.visits.insert((id, k), visit);
                    }
                    _ => {}
                }
            }
        }
        self.lives.retain(|_, l| sec.saturating_sub(l.1) <= FORGET_S);
        let dwell = &mut out.dwell_s;
        let lives = &self.lives;
        self.visits.retain(|&(t, k), v| {
            // A track lost standing still inside did not walk out: the person is there,
            // unseen, and a new track may yet start on them.
            let still = !here.contains(&t) && dist(v.trail_p, v.last_p) < WALK_M;
            let over = sec.saturating_sub(v.last_in_s) > if still { VISIT_KEEP_S } else { VISIT_GRACE_S };
            // A track seen for under MIN_TRACK_S in all is the tracker's, not a person's.
            let lived = lives.get(&t).map_or(v.last_in_s, |l| l.1).saturating_sub(v.track_s) + 1;
            if over && lived >= MIN_TRACK_S {
                dwell[k].push((v.last_in_s - v.first_s + 1) as u32);
            }
            !over
        });
        out
    }
}

/// A track first or last seen inside within this distance of a door line (and over its
/// segment), walking, came in or went out through it, metres: a camera confirms a track
/// some frames after it first sees a person (three frames at 10 Hz are 0.4 m of walking),
/// and loses them at the edge of its view.
pub const BIRTH_M: f64 = 1.0;

/// How far a track first seen at a door must walk from where it was first seen to have
/// come in, and how far a lost track must have moved in its last second or two to have
/// gone out (or, lost in a zone, to have walked off rather than be hidden standing still),
/// metres: people come and go walking, while a seated or queueing person whose track
/// breaks and starts again stays where they are.
pub const WALK_M: f64 = 0.4;

/// Where the line counter last saw a track, and where it was a second or two before.
#[derive(Debug, Clone, Copy)]
struct Seen {
    p: [f64; 2],
    at: u64,
    /// Where it was at the start of the current second of its own (ns).
    mark: ([f64; 2], u64),
    /// Where it was at the start of the one before.
    before: [f64; 2],
}

impl Seen {
    fn moved_to(&mut self, p: [f64; 2], t_ns: u64) {
        if t_ns >= self.mark.1 + 1_000_000_000 {
            self.before = self.mark.0;
            self.mark = (p, t_ns);
        }
        self.p = p;
        self.at = t_ns;
    }
}

/// Whether `p` is within `BIRTH_M` of `line`, over its segment.
fn at_door(line: &LineConfig, p: [f64; 2]) -> bool {
    line.side(p).is_some_and(|d| d.abs() <= BIRTH_M) && line.spans(p, LINE_BAND_M)
}

/// A visit whose track (with those it was handed over from) was present for under this
/// many seconds in all is not counted: a fused track that short-lived is the tracker
/// splitting one person in two for a moment, not someone who came and went.
pub const MIN_TRACK_S: u64 = 4;

/// Whether `p` is inside `zone` or within `band_m` of its border.
pub fn near(zone: &ZoneConfig, p: [f64; 2], band_m: f64) -> bool {
    if zone.contains(p[0], p[1]) {
        return true;
    }
    let poly = &zone.polygon;
    (0..poly.len()).any(|k| {
        let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 { (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy) <= band_m
    })
}

/// The histogram of `dwell` over `DWELL_BINS_S`.
pub fn histogram(dwell: &[u32]) -> Vec<u32> {
    let mut h = vec![0u32; DWELL_BINS_S.len() + 1];
    for &d in dwell {
        h[DWELL_BINS_S.iter().position(|&e| d <= e).unwrap_or(DWELL_BINS_S.len())] += 1;
    }
    h
}

/// The `q` quantile (0..=1) of `values`, linear between ranks; 0 for none.
pub fn quantile(values: &[u32], q: f64) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let mut v = values.to_vec();
    v.sort_unstable();
    let at = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (at.floor() as usize, at.ceil() as usize);
    let f = at - lo as f64;
    (f64::from(v[lo]) * (1.0 - f) + f64::from(v[hi]) * f) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    const NS: u64 = 1_000_000_000;

    fn door() -> LineConfig {
        LineConfig { id: "door".into(), a: [0.0, 1.0], b: [4.0, 1.0], inward: [0.0, 1.0] }
    }

    fn room() -> ZoneConfig {
        ZoneConfig { id: "room".into(), polygon: vec![[0.0, 2.0], [4.0, 2.0], [4.0, 6.0], [0.0, 6.0]] }
    }

    #[test]
    fn a_crossing_counts_once_however_the_track_jitters_on_the_line() {
        let mut f = Flows::new(vec![], vec![door()]);
        let path = [0.2, 0.5, 0.9, 1.1, 0.95, 1.05, 0.9, 1.2, 1.6, 2.0];
        let (mut entries, mut exits) = (0, 0);
        for (t, y) in path.iter().enumerate() {
            f.observe(t as u64 * NS, 7, [2.0, *y]);
            let s = f.second(t as u64, &[(7, [2.0, *y])]);
            entries += s.entries[0];
            exits += s.exits[0];
        }
        assert_eq!((entries, exits), (1, 0));
        // Back out: one exit.
        for (t, y) in [1.5, 1.0, 0.5].iter().enumerate() {
            f.observe((20 + t as u64) * NS, 7, [2.0, *y]);
            exits += f.second(20 + t as u64, &[(7, [2.0, *y])]).exits[0];
        }
        assert_eq!(exits, 1);
    }

    #[test]
    fn a_track_broken_while_crossing_hands_its_side_on_and_a_stranger_or_a_live_track_does_not_take_it() {
        let ms = |v: u64| v * 1_000_000;
        let mut f = Flows::new(vec![], vec![door()]);
        // Track 1 comes from outside and is lost on the line; track 2 picks the person up
        // inside 0.5 s later, 0.5 m on: one entry.
        for (t, y) in [(0, 0.3), (100, 0.6), (200, 0.9)] {
            f.observe(ms(t), 1, [2.0, y]);
        }
        f.observe(ms(700), 2, [2.0, 1.4]);
        f.observe(ms(800), 2, [2.0, 1.6]);
        // Track 3, inside, still updated when track 4 starts beside it outside: no
        // hand-over from a live track. Track 5 was lost outside 2 m from where track 6
        // starts: a stranger.
        f.observe(ms(0), 3, [3.0, 3.0]);
        f.observe(ms(600), 3, [3.0, 1.5]);
        f.observe(ms(700), 4, [3.0, 0.6]);
        f.observe(ms(800), 3, [3.0, 1.5]);
        f.observe(ms(100), 5, [0.5, 0.5]);
        f.observe(ms(900), 6, [0.5, 2.6]);
        let s = f.second(1, &[(2, [2.0, 1.6]), (3, [3.0, 1.5]), (4, [3.0, 0.6]), (6, [0.5, 2.6])]);
        assert_eq!((s.entries[0], s.exits[0]), (1, 0));
        // Long after, with tracks 2 and 3 still there, a track first seen where track 1
        // was lost takes no sides over: it is someone new at the door, who walks in, one
        // entry.
        f.observe(ms(9000), 2, [2.0, 1.6]);
        f.observe(ms(9000), 3, [3.0, 1.5]);
        f.observe(ms(9000), 7, [2.0, 1.4]);
        f.observe(ms(9400), 7, [2.0, 1.9]);
        let s = f.second(9, &[(2, [2.0, 1.6]), (3, [3.0, 1.5]), (7, [2.0, 1.9])]);
        assert_eq!((s.entries[0], s.exits[0]), (1, 0));
    }

    /// Someone walking in through a doorway on the slant is firm inside only once past
    /// the end of the segment: the way they walked crossed it, so it is an entry. Someone
    /// stepping over the line's extension beyond its end is not.
    #[test]
    fn a_slanting_walk_through_the_doorway_counts_where_it_crossed_the_line() {
        let mut f = Flows::new(vec![], vec![door()]);
        let (mut entries, mut exits) = (0, 0);
        // Crosses y = 1 at x = 3.9 (door x 0..4), firm inside (y > 1.25) only at x > 4.25.
        for (t, p) in [[3.5, 0.5], [3.7, 0.75], [3.9, 1.0], [4.1, 1.2], [4.3, 1.4], [4.5, 1.6]].iter().enumerate() {
            f.observe(t as u64 * NS, 1, *p);
            let s = f.second(t as u64, &[(1, *p)]);
            entries += s.entries[0];
            exits += s.exits[0];
        }
        assert_eq!((entries, exits), (1, 0));
        // Out again on the slant the other way, crossing at x = 3.8: one exit.
        for (t, p) in [[4.4, 1.6], [4.0, 1.2], [3.8, 1.0], [3.6, 0.7]].iter().enumerate() {
            let t = 10 + t as u64;
            f.observe(t * NS, 1, *p);
            exits += f.second(t, &[(1, *p)]).exits[0];
        }
        assert_eq!(exits, 1);
        // Over the extension 0.6 m past the end, firm on both sides over the segment's
        // margin: no crossing.
        for (t, p) in [[4.2, 0.5], [4.6, 1.0], [5.0, 1.5]].iter().enumerate() {
            let t = 20 + t as u64;
            f.observe(t * NS, 2, *p);
            let s = f.second(t, &[(2, *p)]);
            entries += s.entries[0];
            exits += s.exits[0];
        }
        assert_eq!((entries, exits), (1, 1));
    }

    #[test]
    fn walking_round_the_end_of_a_line_or_starting_on_it_counts_nothing() {
        let mut f = Flows::new(vec![], vec![door()]);
        let mut n = 0;
        for (t, p) in [[5.0, 0.0], [5.0, 1.0], [5.0, 2.0], [3.0, 2.0]].iter().enumerate() {
            f.observe(t as u64 * NS, 1, *p);
            let s = f.second(t as u64, &[(1, *p)]);
            n += s.entries[0] + s.exits[0];
        }
        // A track first seen outside in the band, then outside: no firm side before, no
        // crossing, and none when it is lost out there.
        for (t, y) in [0.9, 0.5].iter().enumerate() {
            let t = 4 + t as u64;
            f.observe(t * NS, 1, [3.0, 2.0]);
            f.observe(t * NS, 2, [2.0, *y]);
            let s = f.second(t, &[(1, [3.0, 2.0]), (2, [2.0, *y])]);
            n += s.entries[0] + s.exits[0];
        }
        for t in 6..20 {
            f.observe(t * NS, 1, [3.0, 2.0]);
            let s = f.second(t, &[(1, [3.0, 2.0])]);
            n += s.entries[0] + s.exits[0];
        }
        assert_eq!(n, 0);
    }

    /// A camera confirms a track a few frames after it first sees someone, and loses them
    /// at the edge of its view: a track first seen just inside a door that walks in came
    /// in through it, one lost just inside while walking to it (and taken over by no
    /// track) went out. Further in, or sitting still by the door, neither.
    #[test]
    fn a_track_first_seen_or_lost_just_inside_a_door_came_in_or_went_out_through_it() {
        let mut f = Flows::new(vec![], vec![door()]);
        // (entries, exits) so far
        let mut n = (0, 0);
        let tally = |n: &mut (u32, u32), s: Second| {
            n.0 += s.entries[0];
            n.1 += s.exits[0];
        };
        // Track 1 is first seen 0.6 m inside and walks in; track 2 first seen 3 m in.
        for t in 0..5u64 {
            let (p1, p2) = ([1.0, 1.6 + 0.4 * t as f64], [3.0, 4.0]);
            f.observe(t * NS, 1, p1);
            f.observe(t * NS, 2, p2);
            tally(&mut n, f.second(t, &[(1, p1), (2, p2)]));
        }
        assert_eq!(n, (1, 0), "one came in at the door");
        // Track 1 walks back and is lost 0.7 m inside; track 2 is lost where it stood.
        for t in 5..9u64 {
            let p1 = [1.0, 3.1 - 0.6 * (t - 5) as f64];
            f.observe(t * NS, 1, p1);
            tally(&mut n, f.second(t, &[(1, p1), (2, [3.0, 4.0])]));
        }
        for t in 9..(9 + LINE_HANDOVER_S + 3) {
            tally(&mut n, f.second(t, &[]));
        }
        assert_eq!(n, (1, 1), "one went out at the door");
        // Track 3, first seen 2 m in, is lost just inside and track 4 picks the person up
        // 0.4 m on, 0.5 s later, and walks out: one exit, across the line.
        f.observe(30 * NS, 3, [2.0, 3.0]);
        f.observe(30 * NS + 400_000_000, 3, [2.0, 1.8]);
        tally(&mut n, f.second(30, &[(3, [2.0, 1.8])]));
        f.observe(30 * NS + 900_000_000, 4, [2.0, 1.4]);
        f.observe(31 * NS, 4, [2.0, 0.5]);
        tally(&mut n, f.second(31, &[(4, [2.0, 0.5])]));
        for t in 32..40 {
            tally(&mut n, f.second(t, &[]));
        }
        assert_eq!(n, (1, 2), "the person of tracks 3 and 4 went out once");
        // Someone seated 0.8 m inside: their track is lost, and after the hand-over window
        // a new one starts on them. Neither walked: no exit and no entry.
        for t in 40..60u64 {
            f.observe(t * NS, 5, [3.0, 1.8]);
            tally(&mut n, f.second(t, &[(5, [3.0, 1.8])]));
        }
        for t in 60..(60 + LINE_HANDOVER_S + 3) {
            tally(&mut n, f.second(t, &[]));
        }
        for t in 70..80u64 {
            f.observe(t * NS, 6, [3.05, 1.82]);
            tally(&mut n, f.second(t, &[(6, [3.05, 1.82])]));
        }
        assert_eq!(n, (1, 2), "a seated person's broken track neither came in nor went out");
    }

    #[test]
    fn a_visit_lasts_from_first_to_last_second_inside_and_survives_a_short_step_out() {
        let mut f = Flows::new(vec![room()], vec![]);
        let mut dwell = Vec::new();
        for t in 0..(40 + VISIT_KEEP_S) {
            // Inside 0..=9, out 10..=11 (under the grace), in 12..=19, on the border (within
            // the band) 20..=24, then gone.
            let y = if t < 10 || (12..20).contains(&t) {
                4.0
            } else if t < 20 {
                1.0
            } else {
                1.9
            };
            let present: Vec<(u64, [f64; 2])> = if t < 25 { vec![(3, [2.0, y])] } else { vec![] };
            dwell.extend(f.second(t, &present).dwell_s[0].iter().copied());
        }
        assert_eq!(dwell, vec![25], "one visit, seconds 0..=24");
    }

    /// The tracker loses a seated person for two seconds and picks them up again under a
    /// new id half a metre off: one visit, from the first second; a new person starting
    /// 2 m from where a gone track was is a visit of their own.
    #[test]
    fn a_broken_track_hands_its_visit_on_and_a_stranger_does_not_take_it() {
        let mut f = Flows::new(vec![room()], vec![]);
        let mut dwell = Vec::new();
        for t in 0..(60 + VISIT_KEEP_S) {
            let present: Vec<(u64, [f64; 2])> = match t {
                0..=19 => vec![(1, [2.0, 4.0])],
                20..=21 => vec![],
                22..=39 => vec![(2, [2.4, 4.3])],
                _ => vec![],
            };
            dwell.extend(f.second(t, &present).dwell_s[0].iter().copied());
        }
        assert_eq!(dwell, vec![40], "one visit, seconds 0..=39");
        let mut f = Flows::new(vec![room()], vec![]);
        let mut dwell = Vec::new();
        for t in 0..(60 + VISIT_KEEP_S) {
            let present: Vec<(u64, [f64; 2])> = match t {
                0..=19 => vec![(1, [1.0, 3.0])],
                21..=39 => vec![(2, [3.0, 4.5])],
                _ => vec![],
            };
            dwell.extend(f.second(t, &present).dwell_s[0].iter().copied());
        }
        dwell.sort_unstable();
        assert_eq!(dwell, vec![19, 20], "two visits");
    }

    /// A person standing in a queue is lost for 20 s (hidden behind others) and picked up
    /// again under a new id where they stood: one visit. Someone who walks off and is lost
    /// on the way ends their visit within the grace, and a newcomer there 20 s later makes
    /// a visit of their own.
    #[test]
    fn a_track_lost_standing_still_keeps_its_visit_for_a_new_track_and_a_walking_one_does_not() {
        let mut f = Flows::new(vec![room()], vec![]);
        let mut dwell = Vec::new();
        for t in 0..(62 + VISIT_KEEP_S) {
            let present: Vec<(u64, [f64; 2])> = match t {
                0..=19 => vec![(1, [2.0, 4.0])],
                20..=39 => vec![],
                40..=59 => vec![(2, [2.2, 4.1])],
                _ => vec![],
            };
            dwell.extend(f.second(t, &present).dwell_s[0].iter().copied());
        }
        assert_eq!(dwell, vec![60], "one visit, seconds 0..=59");
        let mut f = Flows::new(vec![room()], vec![]);
        let mut dwell = Vec::new();
        for t in 0..(62 + VISIT_KEEP_S) {
            let present: Vec<(u64, [f64; 2])> = match t {
                0..=19 => vec![(1, [1.0 + 0.1 * t as f64, 4.0])],
                20..=23 => vec![(1, [3.0, 4.0 - 0.6 * (t - 19) as f64])],
                24..=39 => vec![],
                40..=59 => vec![(2, [3.0, 2.2])],
                _ => vec![],
            };
            dwell.extend(f.second(t, &present).dwell_s[0].iter().copied());
        }
        dwell.sort_unstable();
        assert_eq!(dwell, vec![20, 23], "two visits");
    }

    /// A fused track that lives 3 s (the tracker splitting someone in two for a moment)
    /// makes no visit; a 3 s track that took a long one's visit over ends that visit.
    #[test]
    fn a_short_lived_track_makes_no_visit_unless_it_carries_a_longer_ones() {
        let mut f = Flows::new(vec![room()], vec![]);
        let mut dwell = Vec::new();
        for t in 0..(40 + VISIT_KEEP_S) {
            let present: Vec<(u64, [f64; 2])> = match t {
                0..=2 => vec![(1, [2.0, 4.0]), (5, [1.0, 3.0])],
                3..=19 => vec![(5, [1.0, 3.0])],
                20..=22 => vec![(6, [1.3, 3.2])],
                _ => vec![],
            };
            dwell.extend(f.second(t, &present).dwell_s[0].iter().copied());
        }
        assert_eq!(dwell, vec![23], "track 5's visit, handed to track 6; none of track 1");
    }

    #[test]
    fn quantiles_and_histogram() {
        assert_eq!(quantile(&[10, 20, 30, 40], 0.5), 25.0);
        assert_eq!(quantile(&[], 0.5), 0.0);
        assert_eq!(quantile(&[5], 0.9), 5.0);
        assert_eq!(histogram(&[1, 30, 31, 4000]), vec![2, 1, 0, 0, 0, 0, 0, 0, 0, 1]);
    }
}
