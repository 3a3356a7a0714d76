//! One person, counted once: observations from every source are associated in the map
//! frame into fused tracks with their own ids. A source's own track id, once linked to a
//! fused track, keeps that link; new observations are gated by distance to each fused
//! track's predicted position and assigned one-to-one, nearest first. The fused position
//! is the mean of the sources' latest fresh observations.

use std::collections::BTreeMap;

// A fast hash with a per-process seed (track ids are the peers' to choose).
use foldhash::HashMap;

use proto::{Person, Source};

/// A person as the hub sees them, across sources.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct FusedTrack {
    pub id: u64,
    pub pos_m: [f64; 2],
    pub vel_mps: [f64; 2],
    /// Hub time of the last observation, ns.
    pub last_ns: u64,
    pub first_ns: u64,
    /// The freshest observation's attributes (facing, size, posture, mask).
    pub person: Person,
    /// Per source: its track id, the time and position of its latest observation.
    pub links: BTreeMap<Source, Link>,
    /// Where and in which cell the heatmap last plotted this track (the re-plot rule).
    pub plotted_cell: Option<(u32, u32)>,
    pub plotted_at_m: [f64; 2],
    /// The position low-passed over `settle_s`: what the re-plot rule looks at, so that a
    /// still person's estimation noise is not taken for moves (a walker's settled position
    /// trails them but crosses as many cells).
    pub settled_m: [f64; 2],
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Link {
    pub track: u64,
    pub at_ns: u64,
    pub pos_m: [f64; 2],
}

/// Association settings.
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct FusionConfig {
    /// Observations farther than this from a track's prediction are someone else.
    pub gate_m: f64,
    /// A moving track unseen this long is gone.
    pub max_age_s: f64,
    /// A still track (a seated or standing person) unseen this long is gone: people who
    /// sit are hidden behind passers-by for seconds at a time and are still there, and a
    /// track that comes back under its old id is not a new person to plot.
    pub still_age_s: f64,
    /// Sources' observations younger than this are averaged into the position.
    pub fresh_s: f64,
    /// Time constant of the settled position, seconds.
    pub settle_s: f64,
    /// Tracks one source may hold at once (a camera sees a few dozen people): a source
    /// inventing people cannot crowd out the others.
    #[serde(default = "default_per_source")]
    pub max_tracks_per_source: usize,
    /// Tracks in all.
    #[serde(default = "default_max_tracks")]
    pub max_tracks: usize,
}

fn default_per_source() -> usize {
    256
}

fn default_max_tracks() -> usize {
    4096
}

/// What the fusion derives from its tracks to keep a frame's cost to the people near it
/// (never serialized: rebuilt from the tracks whenever it is not `valid`).
///
/// - `links`: per source, its track id -> the fused tracks holding that link.
/// - `cells`: every track not faster than `FAST_MPS` bucketed by its position predicted
///   at `built_ns`, in cells of `gate_m + MARGIN_M`; the faster ones (a jump of the
///   estimate, rarely a runner) in `fast`, looked at by every query. A bucketed track's
///   prediction at another time `at` is within `vmax * |at - built_ns|` of where it is
///   bucketed (`vmax`, the fastest bucketed speed), so while that is under `MARGIN_M` the
///   3 x 3 cells around a point hold every track whose prediction is within the gate of
///   it. Past that, or when a track leaves the list (expiry, a merge) and indices move,
///   it is rebuilt. A track is moved whenever it changes (`place`).
/// - `mark`: per track, the frame (`frame`) that last took it.
#[derive(Debug, Clone, Default)]
struct Aux {
    valid: bool,
    links: HashMap<Source, HashMap<u64, Vec<usize>>>,
    cells: HashMap<(i64, i64), Vec<usize>>,
    fast: Vec<usize>,
    /// Per track: its cell, or None when it is in `fast`.
    slot_of: Vec<Option<(i64, i64)>>,
    cell_m: f64,
    built_ns: u64,
    vmax: f64,
    mark: Vec<u64>,
    frame: u64,
}

/// How far a prediction may drift from where the index holds it before a rebuild.
const MARGIN_M: f64 = 0.5;
/// Tracks faster than this are not bucketed (so a rebuild is needed at most every
/// `MARGIN_M / FAST_MPS` of hub time).
const FAST_MPS: f64 = 3.0;
/// How often, in hub time, expired tracks and stale links are swept out of the list
/// (between sweeps they are skipped where they are looked at).
const SWEEP_NS: u64 = 200_000_000;
/// At the cap, how often a sweep may run at most.
const CAP_SWEEP_NS: u64 = 10_000_000;

impl Aux {
    fn cell(&self, p: [f64; 2]) -> (i64, i64) {
        ((p[0] / self.cell_m).floor() as i64, (p[1] / self.cell_m).floor() as i64)
    }

    /// The tracks in the 3 x 3 cells around `p`, and the fast ones.
    fn near(&self, p: [f64; 2]) -> impl Iterator<Item = usize> + '_ {
        let (ci, cj) = self.cell(p);
        (-1..=1)
            .flat_map(move |dj| {
                (-1..=1).flat_map(move |di| self.cells.get(&(ci + di, cj + dj)).into_iter().flatten().copied())
            })
            .chain(self.fast.iter().copied())
    }

    /// Where track `t` belongs: its cell at `built_ns`, or None (fast).
    fn slot(&self, t: &FusedTrack) -> Option<(i64, i64)> {
        let speed = t.vel_mps[0].hypot(t.vel_mps[1]);
        (speed <= FAST_MPS).then(|| self.cell(Fusion::predict(t, self.built_ns)))
    }

    /// Puts track `ti` (new, or changed) where it belongs.
    fn place(&mut self, ti: usize, t: &FusedTrack) {
        let slot = self.slot(t);
        if slot.is_some() {
            self.vmax = self.vmax.max(t.vel_mps[0].hypot(t.vel_mps[1]));
        }
        if self.mark.len() <= ti {
            self.mark.resize(ti + 1, 0);
        }
        if ti < self.slot_of.len() {
            let old = self.slot_of[ti];
            if old == slot {
                return;
            }
            match old {
                Some(c) => {
                    if let Some(v) = self.cells.get_mut(&c) {
                        v.retain(|&k| k != ti);
                        if v.is_empty() {
                            self.cells.remove(&c);
                        }
                    }
                }
                None => self.fast.retain(|&k| k != ti),
            }
            self.slot_of[ti] = slot;
        } else {
            self.slot_of.push(slot);
        }
        match slot {
            Some(c) => self.cells.entry(c).or_default().push(ti),
            None => self.fast.push(ti),
        }
    }

    fn link(&mut self, source: &Source, track: u64, ti: usize) {
        let by = match self.links.get_mut(source) {
            Some(by) => by,
            None => self.links.entry(source.clone()).or_default(),
        };
        let v = by.entry(track).or_default();
        if !v.contains(&ti) {
            v.push(ti);
        }
    }

    fn unlink(&mut self, source: &Source, track: u64, ti: usize) {
        if let Some(by) = self.links.get_mut(source) {
            if let Some(v) = by.get_mut(&track) {
                v.retain(|&k| k != ti);
                if v.is_empty() {
                    by.remove(&track);
                }
            }
        }
    }
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            gate_m: 1.0,
            max_age_s: 2.0,
            still_age_s: 10.0,
            fresh_s: 0.5,
            settle_s: 1.0,
            max_tracks_per_source: default_per_source(),
            max_tracks: default_max_tracks(),
        }
    }
}

#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Fusion {
    pub cfg: FusionConfig,
    tracks: Vec<FusedTrack>,
    next_id: u64,
    #[serde(default)]
    capped: u64,
    /// Tracks merged into another (one person split between sources, made one again).
    #[serde(default)]
    merged: u64,
    /// Hub time of the next sweep of expired tracks and stale links.
    #[serde(skip)]
    sweep_ns: u64,
    #[serde(skip)]
    aux: Aux,
    /// Tests: rebuild `aux` before every frame (what the kept one must agree with).
    #[serde(skip)]
    rebuild_always: bool,
}

/// Slower than this, a track is still.
const STILL_MPS: f64 = 0.2;

pub(crate) fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    (dx * dx + dy * dy).sqrt()
}

impl Fusion {
    pub fn new(cfg: FusionConfig) -> Fusion {
        Fusion { cfg, next_id: 1, ..Default::default() }
    }

    pub fn tracks(&self) -> &[FusedTrack] {
        &self.tracks
    }

    /// Notes where the heatmap plotted track `ti` (the re-plot rule).
    pub fn mark_plotted(&mut self, ti: usize, cell: (u32, u32), at_m: [f64; 2]) {
        if let Some(t) = self.tracks.get_mut(ti) {
            t.plotted_cell = Some(cell);
            t.plotted_at_m = at_m;
        }
    }

    /// Tracks seen within `max_age_s` (at most 1 s) of `now_ns`: the people present now.
    pub fn present(&self, now_ns: u64) -> impl Iterator<Item = &FusedTrack> {
        let fresh = (self.cfg.max_age_s.min(1.0) * 1e9) as u64;
        self.tracks.iter().filter(move |t| now_ns.saturating_sub(t.last_ns) <= fresh)
    }

    /// Whether `t` is still there at `now_ns`: moving tracks for `max_age_s` after they
    /// were last seen, still ones for `still_age_s`.
    fn alive(&self, t: &FusedTrack, now_ns: u64) -> bool {
        let still = t.vel_mps[0].hypot(t.vel_mps[1]) < STILL_MPS;
        let age_s = if still { self.cfg.still_age_s.max(self.cfg.max_age_s) } else { self.cfg.max_age_s };
        now_ns.saturating_sub(t.last_ns) <= (age_s * 1e9) as u64
    }

    /// Links younger than this say who is who (older ones are dropped at the sweep).
    fn stale_ns(&self) -> u64 {
        (self.cfg.max_age_s.min(1.0) * 1e9) as u64
    }

    /// Drops the tracks that are not `alive` and every link gone stale.
    pub fn expire(&mut self, now_ns: u64) {
        let before = self.tracks.len();
        let tracks = std::mem::take(&mut self.tracks);
        self.tracks = tracks.into_iter().filter(|t| self.alive(t, now_ns)).collect();
        let stale = self.stale_ns();
        let mut links = 0;
        for t in &mut self.tracks {
            links += t.links.len();
            t.links.retain(|_, l| now_ns.saturating_sub(l.at_ns) <= stale);
            links -= t.links.len();
        }
        if self.tracks.len() != before || links > 0 {
            self.aux.valid = false;
        }
        self.sweep_ns = now_ns.saturating_add(SWEEP_NS);
    }

    fn predict(t: &FusedTrack, at_ns: u64) -> [f64; 2] {
        let dt = at_ns.saturating_sub(t.last_ns) as f64 / 1e9;
        [t.pos_m[0] + t.vel_mps[0] * dt, t.pos_m[1] + t.vel_mps[1] * dt]
    }

    /// Makes `aux` hold for a frame at `at_ns`: rebuilt from the tracks when it is not
    /// valid or predictions may have drifted past `MARGIN_M` from their cells.
    fn prepare(&mut self, at_ns: u64) {
        let drift = self.aux.vmax * at_ns.abs_diff(self.aux.built_ns) as f64 / 1e9;
        if self.aux.valid && drift <= MARGIN_M && !self.rebuild_always {
            return;
        }
        let mut aux = Aux {
            valid: true,
            cell_m: self.cfg.gate_m.max(0.05) + MARGIN_M,
            built_ns: at_ns,
            mark: vec![0; self.tracks.len()],
            slot_of: Vec::with_capacity(self.tracks.len()),
            frame: self.aux.frame,
            ..Default::default()
        };
        for (ti, t) in self.tracks.iter().enumerate() {
            aux.place(ti, t);
            for (s, l) in &t.links {
                aux.link(s, l.track, ti);
            }
        }
        self.aux = aux;
    }

    /// The live tracks holding `source`'s track `track`, by index.
    fn linked<'a>(&'a self, source: &'a Source, track: u64, at_ns: u64) -> impl Iterator<Item = usize> + 'a {
        let stale = self.stale_ns();
        self.aux.links.get(source).and_then(|by| by.get(&track)).into_iter().flatten().copied().filter(move |&ti| {
            let t = &self.tracks[ti];
            self.alive(t, at_ns)
                && t.links.get(source).is_some_and(|l| l.track == track && at_ns.saturating_sub(l.at_ns) <= stale)
        })
    }

    /// Takes track `ti` out of `aux` (its slot, its links, its mark), before it leaves
    /// the list or moves in it; `index_track` puts the one now at `ti` in.
    fn unindex(&mut self, ti: usize) {
        let t = &self.tracks[ti];
        for (s, l) in &t.links {
            self.aux.unlink(s, l.track, ti);
        }
        match self.aux.slot_of.get(ti).copied().flatten() {
            Some(c) => {
                if let Some(v) = self.aux.cells.get_mut(&c) {
                    v.retain(|&k| k != ti);
                    if v.is_empty() {
                        self.aux.cells.remove(&c);
                    }
                }
            }
            None => self.aux.fast.retain(|&k| k != ti),
        }
        if ti + 1 == self.aux.slot_of.len() {
            self.aux.slot_of.pop();
        } else if let Some(slot) = self.aux.slot_of.get_mut(ti) {
            // Placed again by `index_track` (only the last track is ever taken out for good).
            *slot = Some((i64::MIN, i64::MIN));
        }
    }

    fn index_track(&mut self, ti: usize) {
        let t = &self.tracks[ti];
        self.aux.place(ti, t);
        for (s, l) in &t.links {
            self.aux.link(s, l.track, ti);
        }
        self.aux.mark[ti] = 0;
    }

    fn remove_link(&mut self, ti: usize, source: &Source) {
        if let Some(l) = self.tracks[ti].links.remove(source) {
            self.aux.unlink(source, l.track, ti);
        }
    }

    fn taken(&self, ti: usize) -> bool {
        self.aux.mark[ti] == self.aux.frame
    }

    fn take(&mut self, ti: usize) {
        self.aux.mark[ti] = self.aux.frame;
    }

    /// Associates one frame's people from `source` at hub time `at_ns`. Returns, per
    /// person given a track, the index of the fused track it went to (people past the
    /// caps, `max_tracks_per_source` and `max_tracks`, get none and are counted).
    ///
    /// Cost: the source's own links and, per person, the tracks in the 3 x 3 cells of
    /// the kept spatial index around it: O(people x people nearby), whatever the number
    /// of tracks elsewhere. Expired tracks and stale links are skipped where met and
    /// swept out every `SWEEP_NS` of hub time.
    ///
    /// Long by design: gating, assignment and new tracks are one pass over one frame and
    /// share the index; each phase is a few lines.
    pub fn update(&mut self, source: &Source, at_ns: u64, people: &[Person]) -> Vec<usize> {
        // At the cap an expired track's place is wanted at once, but a sweep is O(tracks):
        // at most one every `CAP_SWEEP_NS`.
        let at_cap = self.tracks.len() >= self.cfg.max_tracks
            && at_ns.abs_diff(self.sweep_ns.saturating_sub(SWEEP_NS)) >= CAP_SWEEP_NS;
        if at_ns >= self.sweep_ns || at_cap {
            self.expire(at_ns);
        }
        self.prepare(at_ns);
        self.aux.frame += 1;
        let fresh_ns = (self.cfg.fresh_s * 1e9) as u64;
        // This source's tracks now (its cap).
        let own = self
            .aux
            .links
            .get(source)
            .map_or(0, |by| by.keys().map(|&k| self.linked(source, k, at_ns).count()).sum::<usize>());
        let mut assigned: Vec<Option<usize>> = vec![None; people.len()];
        // 1. Existing links: the source already told us who this is.
        for (pi, p) in people.iter().enumerate() {
            let Some(ti) = self.linked(source, p.track, at_ns).min() else { continue };
            let pos = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
            // A link is broken when it jumps far (the source reused an id) or when the
            // other sources' fresh views of this track are elsewhere: two people who
            // were fused while close, each seen by one source, have parted.
            let t = &self.tracks[ti];
            let (mut sum, mut n) = ([0.0; 2], 0.0);
            for (_, l) in t.links.iter().filter(|(s, l)| *s != source && at_ns.saturating_sub(l.at_ns) <= fresh_ns) {
                sum = [sum[0] + l.pos_m[0], sum[1] + l.pos_m[1]];
                n += 1.0;
            }
            let agrees = n == 0.0 || dist([sum[0] / n, sum[1] / n], pos) <= self.cfg.gate_m;
            if agrees && dist(Self::predict(t, at_ns), pos) <= 2.0 * self.cfg.gate_m && !self.taken(ti) {
                assigned[pi] = Some(ti);
                self.take(ti);
            } else if !agrees {
                self.remove_link(ti, source);
            }
        }
        // 2. The rest: gated nearest-first one-to-one assignment. A track this source
        // already sees as another of its own tracks (freshly) is not a candidate: one
        // source sees one person once.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (pi, p) in people.iter().enumerate() {
            if assigned[pi].is_some() {
                continue;
            }
            let pos = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
            for ti in self.aux.near(pos) {
                let t = &self.tracks[ti];
                let other = t
                    .links
                    .get(source)
                    .is_some_and(|l| l.track != p.track && at_ns.saturating_sub(l.at_ns) <= fresh_ns);
                if self.taken(ti) || other || !self.alive(t, at_ns) {
                    continue;
                }
                let d = dist(Self::predict(t, at_ns), pos);
                if d <= self.cfg.gate_m {
                    pairs.push((d, pi, ti));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        for (_, pi, ti) in pairs {
            if assigned[pi].is_none() && !self.taken(ti) {
                assigned[pi] = Some(ti);
                self.take(ti);
            }
        }
        // 3. Apply: update the matched, open tracks for the unmatched (within the caps).
        let mut out = Vec::with_capacity(people.len());
        let mut opened_here = 0;
        for (pi, p) in people.iter().enumerate() {
            // The fused tracks this source's track was linked to before this frame.
            let before: Vec<usize> = self.linked(source, p.track, at_ns).collect();
            let ti = match assigned[pi] {
                Some(ti) => {
                    self.observe(ti, source, p, at_ns);
                    ti
                }
                None if own + opened_here >= self.cfg.max_tracks_per_source
                    || self.tracks.len() >= self.cfg.max_tracks =>
                {
                    self.capped += 1;
                    continue;
                }
                None => {
                    opened_here += 1;
                    self.open(source, p, at_ns)
                }
            };
            // A source's track now linked here must not stay linked elsewhere.
            for other in before {
                if other != ti {
                    self.remove_link(other, source);
                }
            }
            out.push(ti);
        }
        self.merge_split_tracks(at_ns, &mut out);
        out
    }

    /// Takes one observation into a matched track.
    fn observe(&mut self, ti: usize, source: &Source, p: &Person, at_ns: u64) {
        let fresh_ns = (self.cfg.fresh_s * 1e9) as u64;
        let pos = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
        let settle_s = self.cfg.settle_s;
        let t = &mut self.tracks[ti];
        // The source's old link to another fused track, if any, is stale now.
        let old = t.links.insert(source.clone(), Link { track: p.track, at_ns, pos_m: pos });
        let (mut sum, mut n) = ([0.0; 2], 0.0);
        for l in t.links.values().filter(|l| at_ns.saturating_sub(l.at_ns) <= fresh_ns) {
            sum = [sum[0] + l.pos_m[0], sum[1] + l.pos_m[1]];
            n += 1.0;
        }
        let new = [sum[0] / n, sum[1] / n];
        let pred = Self::predict(t, at_ns);
        let dt = at_ns.saturating_sub(t.last_ns) as f64 / 1e9;
        if dt > 1e-3 {
            for ((v, n), p) in t.vel_mps.iter_mut().zip(new).zip(t.pos_m) {
                *v = 0.8 * *v + 0.2 * (n - p) / dt;
            }
        }
        // A light filter: estimates jitter by decimetres from frame to frame.
        t.pos_m = [pred[0] + 0.6 * (new[0] - pred[0]), pred[1] + 0.6 * (new[1] - pred[1])];
        let a = if settle_s > 0.0 { 1.0 - (-dt.max(0.0) / settle_s).exp() } else { 1.0 };
        t.settled_m =
            [t.settled_m[0] + a * (t.pos_m[0] - t.settled_m[0]), t.settled_m[1] + a * (t.pos_m[1] - t.settled_m[1])];
        t.last_ns = t.last_ns.max(at_ns);
        if p.conf >= t.person.conf * 0.8 || at_ns.saturating_sub(t.last_ns) > fresh_ns {
            t.person = p.clone();
        }
        match old {
            Some(l) if l.track == p.track => {}
            Some(l) => {
                self.aux.unlink(source, l.track, ti);
                self.aux.link(source, p.track, ti);
            }
            None => self.aux.link(source, p.track, ti),
        }
        let t = &self.tracks[ti];
        self.aux.place(ti, t);
    }

    /// Opens a track for an observation nobody held; gives its index.
    fn open(&mut self, source: &Source, p: &Person, at_ns: u64) -> usize {
        let pos = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
        let mut links = BTreeMap::new();
        links.insert(source.clone(), Link { track: p.track, at_ns, pos_m: pos });
        self.tracks.push(FusedTrack {
            id: self.next_id,
            pos_m: pos,
            vel_mps: [0.0; 2],
            last_ns: at_ns,
            first_ns: at_ns,
            person: p.clone(),
            links,
            plotted_cell: None,
            plotted_at_m: pos,
            settled_m: pos,
        });
        self.next_id += 1;
        let ti = self.tracks.len() - 1;
        self.aux.place(ti, &self.tracks[ti]);
        self.aux.link(source, p.track, ti);
        self.take(ti);
        ti
    }

    /// Two tracks of one person, each held by different sources (the sources' views split
    /// the person in two), are merged once they are near each other and no source sees
    /// both: the older id survives. Only pairs with a track this frame touched are looked
    /// at (the others were looked at when they were touched), through the spatial index.
    fn merge_split_tracks(&mut self, at_ns: u64, out: &mut [usize]) {
        let fresh_ns = (self.cfg.fresh_s * 1e9) as u64;
        let near = self.cfg.gate_m * 0.6;
        loop {
            self.prepare(at_ns);
            let fresh =
                |t: &FusedTrack, s: &Source| t.links.get(s).is_some_and(|l| at_ns.saturating_sub(l.at_ns) <= fresh_ns);
            let mut touched: Vec<usize> = out.to_vec();
            touched.sort_unstable();
            touched.dedup();
            let pair = touched
                .iter()
                .flat_map(|&a| {
                    let pa = Self::predict(&self.tracks[a], at_ns);
                    self.aux.near(pa).filter(move |&b| b != a).map(move |b| (a.min(b), a.max(b)))
                })
                .filter(|&(a, b)| {
                    // Cheapest first: in a dense crowd most neighbours fail the distance.
                    let (ta, tb) = (&self.tracks[a], &self.tracks[b]);
                    dist(Self::predict(ta, at_ns), Self::predict(tb, at_ns)) <= near
                        && self.alive(tb, at_ns)
                        && self.alive(ta, at_ns)
                        && !ta.links.keys().any(|s| fresh(ta, s) && fresh(tb, s))
                })
                .min();
            let Some((a, b)) = pair else { return };
            let (keep, gone) = if self.tracks[a].first_ns <= self.tracks[b].first_ns { (a, b) } else { (b, a) };
            // The last track takes the gone one's place: one index moves, not all after it.
            let last = self.tracks.len() - 1;
            self.unindex(gone);
            if last != gone {
                self.unindex(last);
            }
            let g = self.tracks.swap_remove(gone);
            self.merged += 1;
            if last != gone {
                self.index_track(gone);
            }
            let keep = if keep == last { gone } else { keep };
            let k = &mut self.tracks[keep];
            for (s, l) in g.links {
                if k.links.get(&s).is_none_or(|m| m.at_ns < l.at_ns) {
                    if let Some(old) = k.links.insert(s.clone(), l) {
                        self.aux.unlink(&s, old.track, keep);
                    }
                    self.aux.link(&s, l.track, keep);
                }
            }
            let k = &mut self.tracks[keep];
            k.last_ns = k.last_ns.max(g.last_ns);
            k.plotted_cell = k.plotted_cell.or(g.plotted_cell);
            self.aux.place(keep, &self.tracks[keep]);
            for o in out.iter_mut() {
                if *o == gone {
                    *o = keep;
                } else if *o == last {
                    *o = gone;
                }
            }
        }
    }

    /// Tests: whether `aux`, as kept, says what it would say rebuilt (every track in its
    /// slot once, every link of every track in the link map, `vmax` above every bucketed
    /// speed).
    #[cfg(test)]
    fn aux_holds(&self) -> Result<(), String> {
        let aux = &self.aux;
        if !aux.valid {
            return Ok(());
        }
        for (ti, t) in self.tracks.iter().enumerate() {
            let want = aux.slot(t);
            if aux.slot_of.get(ti) != Some(&want) {
                return Err(format!("track {ti} held at {:?}, belongs at {want:?}", aux.slot_of.get(ti)));
            }
            let held = match want {
                Some(c) => aux.cells.get(&c).map_or(0, |v| v.iter().filter(|&&k| k == ti).count()),
                None => aux.fast.iter().filter(|&&k| k == ti).count(),
            };
            if held != 1 {
                return Err(format!("track {ti} is {held} times in its slot"));
            }
            if want.is_some() && t.vel_mps[0].hypot(t.vel_mps[1]) > aux.vmax {
                return Err(format!("track {ti} is faster than vmax {}", aux.vmax));
            }
            for (s, l) in &t.links {
                if !aux.links.get(s).and_then(|by| by.get(&l.track)).is_some_and(|v| v.contains(&ti)) {
                    return Err(format!("track {ti}'s link {s:?}/{} is not in the map", l.track));
                }
            }
        }
        let bucketed = aux.cells.values().map(Vec::len).sum::<usize>() + aux.fast.len();
        if bucketed != self.tracks.len() {
            return Err(format!("{bucketed} bucketed for {} tracks", self.tracks.len()));
        }
        Ok(())
    }

    /// Observations not fused because a cap was reached.
    pub fn capped(&self) -> u64 {
        self.capped
    }

    /// Tracks merged into another so far.
    pub fn merged(&self) -> u64 {
        self.merged
    }

    /// Fused tracks opened so far.
    pub fn opened(&self) -> u64 {
        self.next_id.saturating_sub(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{MaskState, SourceKind};

    fn p(track: u64, x: f32, y: f32) -> Person {
        Person::standing(track, [x, y], MaskState::Unknown, 0.8)
    }

    fn cam(id: &str) -> Source {
        Source { kind: SourceKind::Camera, id: id.into() }
    }

    const S: u64 = 1_000_000_000;

    #[test]
    fn two_cameras_seeing_one_person_make_one_track() {
        let mut f = Fusion::new(FusionConfig::default());
        let a = f.update(&cam("a"), 10 * S, &[p(1, 5.0, 5.0), p(2, 9.0, 5.0)]);
        let b = f.update(&cam("b"), 10 * S + S / 20, &[p(77, 5.2, 5.1), p(78, 9.1, 4.8)]);
        assert_eq!(a, vec![0, 1]);
        assert_eq!(b, vec![0, 1]);
        assert_eq!(f.tracks().len(), 2);
        let t = &f.tracks()[0];
        assert_eq!(t.links.len(), 2);
        // The mean of both cameras (5.1, 5.05), reached with the filter's gain 0.6.
        assert!((t.pos_m[0] - 5.06).abs() < 1e-6 && (t.pos_m[1] - 5.03).abs() < 1e-6, "{:?}", t.pos_m);
    }

    #[test]
    fn one_source_never_merges_its_own_two_people() {
        let mut f = Fusion::new(FusionConfig::default());
        f.update(&cam("a"), 10 * S, &[p(1, 5.0, 5.0), p(2, 5.5, 5.0)]);
        f.update(&cam("a"), 10 * S + S / 10, &[p(1, 5.0, 5.0), p(2, 5.5, 5.0)]);
        assert_eq!(f.tracks().len(), 2);
        // A camera's new id next to an old one it still sees is a new person.
        f.update(&cam("a"), 10 * S + S / 5, &[p(1, 5.0, 5.0), p(2, 5.5, 5.0), p(3, 5.2, 5.3)]);
        assert_eq!(f.tracks().len(), 3);
    }

    #[test]
    fn a_person_split_between_two_cameras_is_merged() {
        let mut f = Fusion::new(FusionConfig::default());
        // Each camera opens its own track 1.2 m apart (beyond the gate) ...
        f.update(&cam("a"), 10 * S, &[p(1, 5.0, 5.0)]);
        f.update(&cam("b"), 10 * S, &[p(9, 6.2, 5.0)]);
        assert_eq!(f.tracks().len(), 2);
        // ... then their estimates converge: one person, the older id.
        f.update(&cam("a"), 10 * S + S / 10, &[p(1, 5.4, 5.0)]);
        let r = f.update(&cam("b"), 10 * S + S / 10, &[p(9, 5.6, 5.0)]);
        assert_eq!(f.tracks().len(), 1);
        assert_eq!((r, f.tracks()[0].id, f.tracks()[0].links.len()), (vec![0], 1, 2));
    }

    #[test]
    fn two_people_fused_while_close_are_split_when_they_part() {
        let mut f = Fusion::new(FusionConfig::default());
        // Camera a sees only P (its 1), camera b only Q (its 9), walking side by side.
        f.update(&cam("a"), 10 * S, &[p(1, 5.0, 5.0)]);
        f.update(&cam("b"), 10 * S, &[p(9, 5.3, 5.0)]);
        assert_eq!(f.tracks().len(), 1);
        // They walk apart, 0.4 m more per step, until they are 3 m apart.
        for k in 1..=7u64 {
            let d = 0.2 * k as f32;
            f.update(&cam("a"), 10 * S + k * S / 10, &[p(1, 5.0 - d, 5.0)]);
            f.update(&cam("b"), 10 * S + k * S / 10, &[p(9, 5.3 + d, 5.0)]);
        }
        assert_eq!(f.tracks().len(), 2, "{:?}", f.tracks().iter().map(|t| t.pos_m).collect::<Vec<_>>());
        for t in f.tracks() {
            assert_eq!(t.links.len(), 1);
        }
    }

    #[test]
    fn links_hold_and_tracks_expire() {
        let mut f = Fusion::new(FusionConfig::default());
        f.update(&cam("a"), 10 * S, &[p(1, 5.0, 5.0)]);
        // Walks 0.9 m in 0.5 s: still linked by id.
        let r = f.update(&cam("a"), 10 * S + S / 2, &[p(1, 5.9, 5.0)]);
        assert_eq!((r, f.tracks()[0].id), (vec![0], 1));
        // Gone for 3 s: expired, a new track.
        f.update(&cam("a"), 14 * S, &[p(1, 5.9, 5.0)]);
        assert_eq!(f.tracks()[0].id, 2);
        assert_eq!(f.opened(), 2);
    }

    /// The kept index and link map (updated frame by frame, rebuilt only when they may
    /// be wrong) give the fusion exactly what rebuilding them before every frame gives:
    /// four cameras over 60 walkers and 20 sitters for 40 s, people coming and going,
    /// the cameras' ids rotating, their views overlapping, frames out of order.
    #[test]
    fn the_kept_index_agrees_with_one_rebuilt_every_frame() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut kept = Fusion::new(FusionConfig::default());
        let mut rebuilt = Fusion::new(FusionConfig::default());
        rebuilt.rebuild_always = true;
        // (position, velocity, present, per-camera track id)
        type Walker = ([f64; 2], [f64; 2], bool, [u64; 4]);
        let mut people: Vec<Walker> = (0..80)
            .map(|k| {
                let v = if k < 60 { [rng.gen_range(-2.0..2.0), rng.gen_range(-2.0..2.0)] } else { [0.0, 0.0] };
                ([rng.gen_range(0.0..40.0), rng.gen_range(0.0..30.0)], v, true, [k, k + 1000, k + 2000, k + 3000])
            })
            .collect();
        let mut next_id = 10_000;
        for step in 0..400u64 {
            for p in &mut people {
                p.0 = [(p.0[0] + p.1[0] * 0.1).rem_euclid(40.0), (p.0[1] + p.1[1] * 0.1).rem_euclid(30.0)];
                if rng.gen_bool(0.005) {
                    p.2 = !p.2;
                }
                if rng.gen_bool(0.01) {
                    let c = rng.gen_range(0..4);
                    p.3[c] = next_id;
                    next_id += 1;
                }
            }
            for c in 0..4usize {
                // Camera c sees the half of the floor on its side, with noise.
                let seen: Vec<Person> = people
                    .iter()
                    .filter(|p| p.2 && (p.0[0] < 25.0) == (c % 2 == 0) || p.0[1] < 8.0 && c >= 2)
                    .map(|p| {
                        // Now and then an estimate off by most of a metre (an occlusion).
                        let e = if rng.gen_bool(0.05) { 0.9 } else { 0.15 };
                        let n = [rng.gen_range(-e..e), rng.gen_range(-e..e)];
                        self::p(p.3[c], (p.0[0] + n[0]) as f32, (p.0[1] + n[1]) as f32)
                    })
                    .collect();
                let jitter = rng.gen_range(0..30_000_000u64);
                let at = 10 * S + step * S / 10 + jitter;
                let a = kept.update(&cam(&c.to_string()), at, &seen);
                let b = rebuilt.update(&cam(&c.to_string()), at, &seen);
                let ids = |f: &Fusion, r: &[usize]| r.iter().map(|&ti| f.tracks()[ti].id).collect::<Vec<_>>();
                assert_eq!(ids(&kept, &a), ids(&rebuilt, &b), "step {step} camera {c}");
                if let Err(e) = kept.aux_holds() {
                    panic!("step {step} camera {c}: {e}");
                }
            }
        }
        let view = |f: &Fusion| f.tracks().iter().map(|t| (t.id, t.pos_m, t.links.clone())).collect::<Vec<_>>();
        assert_eq!(view(&kept), view(&rebuilt));
        assert!(kept.opened() > 100, "ids rotated and people came back: {}", kept.opened());
        assert!(kept.merged() > 10, "split people were merged: {}", kept.merged());
    }

    /// A source inventing hundreds of new people a frame holds at most its cap of tracks;
    /// another source's people still get theirs.
    #[test]
    fn a_source_inventing_people_is_capped_and_others_are_not() {
        let mut f = Fusion::new(FusionConfig::default());
        for k in 0..20u64 {
            let crowd: Vec<Person> =
                (0..500u64).map(|n| p(k * 1000 + n, (n % 25) as f32 * 1.5, (n / 25) as f32 * 1.5 + 40.0)).collect();
            f.update(&cam("wild"), 10 * S + k * S / 10, &crowd);
        }
        let held = |f: &Fusion, id: &str| f.tracks().iter().filter(|t| t.links.contains_key(&cam(id))).count();
        assert!(held(&f, "wild") <= f.cfg.max_tracks_per_source, "{}", held(&f, "wild"));
        assert!(f.capped() > 0);
        let r = f.update(&cam("honest"), 12 * S, &[p(1, 5.0, 5.0), p(2, 9.0, 5.0)]);
        assert_eq!(r.len(), 2);
        assert_eq!(held(&f, "honest"), 2);
    }
}
