//! One person, counted once: observations from every source are associated in the map
//! frame into fused tracks with their own ids. A source's own track id, once linked to a
//! fused track, keeps that link; new observations are gated by distance to each fused
//! track's predicted position and assigned one-to-one, nearest first. The fused position
//! is the mean of the sources' latest fresh observations.

use std::collections::{BTreeMap, HashMap};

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

/// The tracks' predicted positions bucketed in square cells.
struct Index {
    cell_m: f64,
    cells: HashMap<(i64, i64), Vec<usize>>,
}

impl Index {
    fn cell_of(cell_m: f64, p: [f64; 2]) -> (i64, i64) {
        ((p[0] / cell_m).floor() as i64, (p[1] / cell_m).floor() as i64)
    }

    /// The tracks in the 3 x 3 cells around `p`: every track within `cell_m` of it.
    fn near(&self, p: [f64; 2]) -> impl Iterator<Item = usize> + '_ {
        let (ci, cj) = Self::cell_of(self.cell_m, p);
        (-1..=1).flat_map(move |dj| {
            (-1..=1).flat_map(move |di| self.cells.get(&(ci + di, cj + dj)).into_iter().flatten().copied())
        })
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
}

/// Slower than this, a track is still.
const STILL_MPS: f64 = 0.2;

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

impl Fusion {
    pub fn new(cfg: FusionConfig) -> Fusion {
        Fusion { cfg, tracks: Vec::new(), next_id: 1, capped: 0 }
    }

    pub fn tracks(&self) -> &[FusedTrack] {
        &self.tracks
    }

    pub fn tracks_mut(&mut self) -> &mut [FusedTrack] {
        &mut self.tracks
    }

    /// Tracks seen within `max_age_s` (at most 1 s) of `now_ns`: the people present now.
    pub fn present(&self, now_ns: u64) -> impl Iterator<Item = &FusedTrack> {
        let fresh = (self.cfg.max_age_s.min(1.0) * 1e9) as u64;
        self.tracks.iter().filter(move |t| now_ns.saturating_sub(t.last_ns) <= fresh)
    }

    /// Drops moving tracks unseen for `max_age_s`, still ones unseen for `still_age_s`.
    pub fn expire(&mut self, now_ns: u64) {
        let (moving, still) =
            ((self.cfg.max_age_s * 1e9) as u64, (self.cfg.still_age_s.max(self.cfg.max_age_s) * 1e9) as u64);
        self.tracks.retain(|t| {
            let age = if t.vel_mps[0].hypot(t.vel_mps[1]) < STILL_MPS { still } else { moving };
            now_ns.saturating_sub(t.last_ns) <= age
        });
    }

    fn predict(t: &FusedTrack, at_ns: u64) -> [f64; 2] {
        let dt = at_ns.saturating_sub(t.last_ns) as f64 / 1e9;
        [t.pos_m[0] + t.vel_mps[0] * dt, t.pos_m[1] + t.vel_mps[1] * dt]
    }

    /// Associates one frame's people from `source` at hub time `at_ns`. Returns, per
    /// person given a track, the index of the fused track it went to (people past the
    /// caps, `max_tracks_per_source` and `max_tracks`, get none and are counted).
    ///
    /// Cost: one pass over the tracks (expiry, this source's links, a spatial index of
    /// predicted positions in cells of `gate_m`), then per person only the tracks in the
    /// 3 x 3 cells around it, so a frame costs O(tracks + people x people nearby).
    ///
    /// Long by design: expiry, the spatial index, gating, assignment and new tracks are one pass
    /// over one frame and share the index; each phase is a few lines.
    pub fn update(&mut self, source: &Source, at_ns: u64, people: &[Person]) -> Vec<usize> {
        self.expire(at_ns);
        let fresh_ns = (self.cfg.fresh_s * 1e9) as u64;
        // This source's links: its track id -> the fused tracks holding it.
        let mut by_link: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            if let Some(l) = t.links.get(source) {
                by_link.entry(l.track).or_default().push(ti);
            }
        }
        let own = by_link.values().map(Vec::len).sum::<usize>();
        let mut assigned: Vec<Option<usize>> = vec![None; people.len()];
        let mut taken = vec![false; self.tracks.len()];
        // 1. Existing links: the source already told us who this is.
        for (pi, p) in people.iter().enumerate() {
            let Some(&ti) = by_link.get(&p.track).and_then(|v| v.first()) else { continue };
            let pos = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
            // A link is broken when it jumps far (the source reused an id) or when the
            // other sources' fresh views of this track are elsewhere: two people who
            // were fused while close, each seen by one source, have parted.
            let t = &self.tracks[ti];
            let others: Vec<[f64; 2]> = t
                .links
                .iter()
                .filter(|(s, l)| *s != source && at_ns.saturating_sub(l.at_ns) <= fresh_ns)
                .map(|(_, l)| l.pos_m)
                .collect();
            let n = others.len() as f64;
            let agrees = others.is_empty() || {
                let m = [others.iter().map(|q| q[0]).sum::<f64>() / n, others.iter().map(|q| q[1]).sum::<f64>() / n];
                dist(m, pos) <= self.cfg.gate_m
            };
            if agrees && dist(Self::predict(t, at_ns), pos) <= 2.0 * self.cfg.gate_m && !taken[ti] {
                assigned[pi] = Some(ti);
                taken[ti] = true;
            } else if !agrees {
                self.tracks[ti].links.remove(source);
            }
        }
        // 2. The rest: gated nearest-first one-to-one assignment. A track this source
        // already sees as another of its own tracks (freshly) is not a candidate: one
        // source sees one person once.
        let index = self.index(at_ns);
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (pi, p) in people.iter().enumerate() {
            if assigned[pi].is_some() {
                continue;
            }
            let pos = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
            for ti in index.near(pos) {
                let t = &self.tracks[ti];
                let other = t
                    .links
                    .get(source)
                    .is_some_and(|l| l.track != p.track && at_ns.saturating_sub(l.at_ns) <= fresh_ns);
                if taken[ti] || other {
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
            if assigned[pi].is_none() && !taken[ti] {
                assigned[pi] = Some(ti);
                taken[ti] = true;
            }
        }
        // 3. Apply: update the matched, open tracks for the unmatched (within the caps).
        let mut out = Vec::with_capacity(people.len());
        let mut opened_here = 0;
        for (pi, p) in people.iter().enumerate() {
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
            for &other in by_link.get(&p.track).into_iter().flatten() {
                let t = &mut self.tracks[other];
                if other != ti && t.links.get(source).is_some_and(|l| l.track == p.track) {
                    t.links.remove(source);
                }
            }
            out.push(ti);
        }
        // Links not refreshed for a while say nothing about who is who any more.
        let stale = (self.cfg.max_age_s.min(1.0) * 1e9) as u64;
        for t in &mut self.tracks {
            t.links.retain(|_, l| at_ns.saturating_sub(l.at_ns) <= stale);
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
        t.links.insert(source.clone(), Link { track: p.track, at_ns, pos_m: pos });
        let fresh: Vec<[f64; 2]> =
            t.links.values().filter(|l| at_ns.saturating_sub(l.at_ns) <= fresh_ns).map(|l| l.pos_m).collect();
        let n = fresh.len() as f64;
        let new = [fresh.iter().map(|q| q[0]).sum::<f64>() / n, fresh.iter().map(|q| q[1]).sum::<f64>() / n];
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
        self.tracks.len() - 1
    }

    /// The tracks' predicted positions at `at_ns` in cells of `gate_m`.
    fn index(&self, at_ns: u64) -> Index {
        let cell_m = self.cfg.gate_m.max(0.05);
        let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            cells.entry(Index::cell_of(cell_m, Self::predict(t, at_ns))).or_default().push(ti);
        }
        Index { cell_m, cells }
    }

    /// Two tracks of one person, each held by different sources (the sources' views split
    /// the person in two), are merged once they are near each other and no source sees
    /// both: the older id survives. Only pairs with a track this frame touched are looked
    /// at (the others were looked at when they were touched), through the spatial index.
    fn merge_split_tracks(&mut self, at_ns: u64, out: &mut [usize]) {
        let fresh_ns = (self.cfg.fresh_s * 1e9) as u64;
        let near = self.cfg.gate_m * 0.6;
        loop {
            let index = self.index(at_ns);
            let fresh =
                |t: &FusedTrack, s: &Source| t.links.get(s).is_some_and(|l| at_ns.saturating_sub(l.at_ns) <= fresh_ns);
            let mut touched: Vec<usize> = out.to_vec();
            touched.sort_unstable();
            touched.dedup();
            let pair = touched
                .iter()
                .flat_map(|&a| {
                    let pa = Self::predict(&self.tracks[a], at_ns);
                    index.near(pa).filter(move |&b| b != a).map(move |b| (a.min(b), a.max(b)))
                })
                .filter(|&(a, b)| {
                    let (ta, tb) = (&self.tracks[a], &self.tracks[b]);
                    let shared = ta.links.keys().any(|s| fresh(ta, s) && fresh(tb, s));
                    !shared && dist(Self::predict(ta, at_ns), Self::predict(tb, at_ns)) <= near
                })
                .min();
            let Some((a, b)) = pair else { return };
            let (keep, gone) = if self.tracks[a].first_ns <= self.tracks[b].first_ns { (a, b) } else { (b, a) };
            let g = self.tracks.remove(gone);
            let keep = if keep > gone { keep - 1 } else { keep };
            let k = &mut self.tracks[keep];
            for (s, l) in g.links {
                if k.links.get(&s).is_none_or(|m| m.at_ns < l.at_ns) {
                    k.links.insert(s, l);
                }
            }
            k.last_ns = k.last_ns.max(g.last_ns);
            k.plotted_cell = k.plotted_cell.or(g.plotted_cell);
            for o in out.iter_mut() {
                if *o == gone {
                    *o = keep;
                } else if *o > gone {
                    *o -= 1;
                }
            }
        }
    }

    /// Observations not fused because a cap was reached.
    pub fn capped(&self) -> u64 {
        self.capped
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
