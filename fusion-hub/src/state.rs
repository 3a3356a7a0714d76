//! The hub's state: validated detections in; fused tracks, heat and risk windows, soiling,
//! statistics and alerts out. Everything runs on the hub's clock (`tick`).

use std::collections::BTreeMap;

use proto::{Alert, AlertState, DetectionFrame, Source};
use site::{GridGeometry, HeatMode, HubConfig, Site, ZoneConfig};

use crate::alerts::{AlertBook, Transition};
use crate::analytics::{self, RiskConfig};
use crate::clock::{Bounds, Framing, SourceClocks};
use crate::fusion::{FusedTrack, Fusion, FusionConfig};
use crate::grid::gaussian_splat;
use crate::kernel::{size_factor, Sigmas, StencilCache};
use crate::stats::{parse_posture, posture_name, Sample, Samples};
use crate::windows::Windows;
use crate::ClockMode;

/// Why a frame was refused; `reason()` names its health counter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Reject {
    #[error("the frame names source {named:?} but arrived on the key of {key:?}")]
    SourceMismatch { named: Source, key: Source },
    #[error("source {0:?} is not in the site file")]
    UnknownSource(Source),
    #[error("sequence number {seq} is not after {last}")]
    StaleSeq { seq: u64, last: u64 },
    #[error("a person at ({0}, {1}) is outside the map")]
    OutsideMap(f32, f32),
    #[error("stamp is {0:.1} s ahead of the source's clock")]
    FutureStamp(f64),
    #[error("frame arrived {0:.1} s late")]
    LateStamp(f64),
    #[error("stamp runs backwards by {0:.3} s")]
    StampRegress(f64),
    #[error("already {0} sources not in the site file are being heard")]
    SourceLimit(usize),
}

impl Reject {
    pub fn reason(&self) -> &'static str {
        match self {
            Reject::SourceMismatch { .. } => "source_mismatch",
            Reject::UnknownSource(_) => "unknown_source",
            Reject::StaleSeq { .. } => "stale_seq",
            Reject::OutsideMap(..) => "outside_map",
            Reject::FutureStamp(_) => "future_stamp",
            Reject::LateStamp(_) => "late_stamp",
            Reject::StampRegress(_) => "stamp_regress",
            Reject::SourceLimit(_) => "source_limit",
        }
    }
}

/// The part of `HubState` that frames build up: what a snapshot holds.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Persisted {
    site_id: String,
    cells: usize,
    /// Whether the windows ran on the source clock.
    clock: bool,
    heat: Windows,
    risk: Windows,
    soil: Vec<f32>,
    fusion: Fusion,
    sources: SourceClocks,
    samples: Samples,
    ticks: u64,
    book: AlertBook,
    frames: u64,
    late_frames: u64,
    now_ns: u64,
}

/// Which heat family a map belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    Heat,
    Risk,
}

impl Family {
    pub fn parse(s: &str) -> Option<Family> {
        match s {
            "heatmap" => Some(Family::Heat),
            "risk" => Some(Family::Risk),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Family::Heat => "heatmap",
            Family::Risk => "risk",
        }
    }
}

/// Everything the hub knows.
#[derive(Debug)]
pub struct HubState {
    pub site_id: String,
    pub geom: GridGeometry,
    /// Free floor cells (cleanable, and where people may stand).
    pub free: Vec<bool>,
    heat: Windows,
    risk: Windows,
    /// Person-seconds (dwell) since each cell was last cleaned: what cleaning follows.
    pub soil: Vec<f32>,
    stencils: StencilCache,
    pub fusion: Fusion,
    cfg: HubConfig,
    risk_cfg: RiskConfig,
    clock: ClockMode,
    known: Vec<Source>,
    zones: Vec<ZoneConfig>,
    zone_cells: Vec<Vec<usize>>,
    sources: SourceClocks,
    samples: Samples,
    ticks: u64,
    rules: Vec<site::AlertRule>,
    book: AlertBook,
    /// Alert events waiting to be published.
    pub outbox: Vec<Alert>,
    pub frames: u64,
    /// Frames accepted although later than the source's usual delay by over 1 s.
    pub late_frames: u64,
    /// Sources not in the site file forgotten to make room (`MAX_OTHER_SOURCES`).
    pub sources_forgotten: u64,
    splat: Vec<(usize, f32)>,
    /// Hub clock, nanoseconds.
    pub now_ns: u64,
}

const NS: f64 = 1e9;
/// Sources not named in the site file whose clocks the hub keeps at most: a peer that
/// invents ids must not grow the hub. Past it the one unseen longest is forgotten if it
/// has been idle `OTHER_SOURCE_IDLE_NS`, else the new one is refused (`source_limit`).
pub const MAX_OTHER_SOURCES: usize = 64;
const OTHER_SOURCE_IDLE_NS: u64 = 10_000_000_000;

impl HubState {
    pub fn new(site: &Site, clock: ClockMode) -> HubState {
        let geom = site.grid;
        let hub = site.config.hub.clone();
        let mut known: Vec<Source> =
            site.config.cameras.iter().map(|c| Source { kind: proto::SourceKind::Camera, id: c.id.clone() }).collect();
        known.extend(site.config.robots.iter().map(|r| Source { kind: proto::SourceKind::Robot, id: r.id.clone() }));
        let zones = site.config.zones.clone();
        let zone_cells = zones
            .iter()
            .map(|z| {
                (0..geom.height)
                    .flat_map(|j| (0..geom.width).map(move |i| (i, j)))
                    .filter(|&(i, j)| {
                        let [x, y] = geom.centre(i, j);
                        z.contains(x, y)
                    })
                    .map(|(i, j)| geom.index(i, j))
                    .collect()
            })
            .collect();
        let sigmas = Sigmas { head_m: hub.sigma_head_m, side_m: hub.sigma_side_m, rear_m: hub.sigma_rear_m };
        let max_window = hub.windows_s.iter().copied().max().unwrap_or(1);
        HubState {
            site_id: site.id().to_string(),
            geom,
            free: geom.free_cells(&site.map),
            heat: Windows::new(geom.len(), &hub.windows_s),
            risk: Windows::new(geom.len(), &hub.windows_s),
            soil: vec![0.0; geom.len()],
            stencils: StencilCache::new(geom.resolution_m, sigmas, hub.size_factor_min, hub.size_factor_max),
            fusion: Fusion::new(FusionConfig {
                gate_m: hub.fusion_gate_m,
                max_age_s: hub.track_max_age_s,
                still_age_s: hub.track_still_age_s,
                fresh_s: 0.5,
                settle_s: hub.replot_settle_s,
                ..Default::default()
            }),
            risk_cfg: RiskConfig {
                tau_dist: hub.tau_dist,
                tau_mask: hub.tau_mask,
                tau_pose: hub.tau_pose,
                risky_postures: hub.risky_postures.iter().filter_map(|p| parse_posture(p)).collect(),
            },
            cfg: hub,
            clock,
            known,
            zones,
            zone_cells,
            sources: SourceClocks::default(),
            samples: Samples::new(max_window),
            ticks: 0,
            rules: site.config.alerts.clone(),
            book: AlertBook::default(),
            outbox: Vec::new(),
            frames: 0,
            late_frames: 0,
            sources_forgotten: 0,
            splat: Vec::new(),
            now_ns: 0,
        }
    }

    pub fn window_names(&self) -> Vec<String> {
        self.heat.specs().iter().map(|s| s.name.clone()).collect()
    }

    /// Moves the hub clock (never backwards), expiring windows; once per new second it
    /// adds dwell and risk, samples statistics and evaluates alerts.
    pub fn tick(&mut self, now_ns: u64) {
        if now_ns <= self.now_ns {
            return;
        }
        let old_sec = self.now_ns / 1_000_000_000;
        self.now_ns = now_ns;
        let sec = now_ns / 1_000_000_000;
        self.heat.advance(sec);
        self.risk.advance(sec);
        if sec > old_sec {
            self.per_second(sec);
        }
    }

    fn stencil_of(&mut self, t: &FusedTrack) -> std::sync::Arc<crate::kernel::Stencil> {
        let p = &t.person;
        let f = size_factor(
            p.height_m.map(f64::from),
            p.shoulder_m.map(f64::from),
            p.hip_m.map(f64::from),
            self.cfg.size_factor_min,
            self.cfg.size_factor_max,
        );
        self.stencils.get(f64::from(p.facing_rad), f, p.facing_conf <= 0.0)
    }

    fn per_second(&mut self, sec: u64) {
        let now = self.now_ns;
        self.fusion.expire(now);
        let present: Vec<FusedTrack> = self.fusion.present(now).cloned().collect();
        let g = self.geom;
        for t in &present {
            let Some((i, j)) = g.cell_of(t.pos_m[0], t.pos_m[1]) else { continue };
            let st = self.stencil_of(t);
            st.add_to(&g, i, j, 1.0, &mut self.soil);
            if self.cfg.heatmap_mode == HeatMode::Dwell {
                if let Some(cur) = self.heat.current_mut() {
                    st.add_to(&g, i, j, 1.0, cur);
                }
            }
        }
        let points: Vec<[f64; 2]> = present.iter().map(|t| t.pos_m).collect();
        let labels = analytics::dbscan(&points, self.cfg.dbscan_eps_m, self.cfg.dbscan_min_samples);
        let pairs = analytics::violations(&points, self.cfg.violation_m);
        let mut in_vio = vec![false; points.len()];
        for &(a, b) in &pairs {
            in_vio[a] = true;
            in_vio[b] = true;
        }
        let h = analytics::scott_bandwidth(
            &points,
            self.cfg.risk_bandwidth_scale,
            self.cfg.risk_bandwidth_min_m,
            self.cfg.risk_bandwidth_max_m,
        );
        for (k, t) in present.iter().enumerate() {
            let a = analytics::risk_weight(in_vio[k], t.person.mask, t.person.posture, &self.risk_cfg);
            if a > 0.0 {
                gaussian_splat(&g, t.pos_m, h, &mut self.splat);
                self.risk.add(&self.splat, a as f32);
            }
        }
        let mut sample = Sample { sec, zone_people: vec![0; self.zones.len()], ..Default::default() };
        for t in &present {
            sample.count(t.person.mask, t.person.posture);
            for (k, z) in self.zones.iter().enumerate() {
                if z.contains(t.pos_m[0], t.pos_m[1]) {
                    sample.zone_people[k] += 1;
                }
            }
        }
        let mut sizes: BTreeMap<usize, u32> = BTreeMap::new();
        labels.iter().flatten().for_each(|l| *sizes.entry(*l).or_default() += 1);
        sample.groups = sizes.len() as u32;
        sample.max_group = sizes.values().copied().max().unwrap_or(0);
        sample.violations = pairs.len() as u32;
        self.samples.push(sample);
        self.ticks += 1;
        self.evaluate_alerts(&present);
    }

    /// Validates a decoded frame against the key it came on, the site and the source's
    /// clock, then fuses its people. A refused frame changes nothing.
    pub fn ingest(&mut self, frame: &DetectionFrame, key_source: &Source, arrival_ns: u64) -> Result<(), Reject> {
        self.ingest_from(frame, key_source, arrival_ns, None)
    }

    /// `ingest` of a frame that the Zenoh publisher `publisher` sent (its session and
    /// entity, from the sample's source info): a new publisher on a source's key is the
    /// source restarted, whose numbering starts again.
    pub fn ingest_from(
        &mut self,
        frame: &DetectionFrame,
        key_source: &Source,
        arrival_ns: u64,
        publisher: Option<&str>,
    ) -> Result<(), Reject> {
        if &frame.source != key_source {
            return Err(Reject::SourceMismatch { named: frame.source.clone(), key: key_source.clone() });
        }
        let known = self.known.contains(&frame.source);
        if !self.cfg.accept_unknown_sources && !known {
            return Err(Reject::UnknownSource(frame.source.clone()));
        }
        for p in &frame.people {
            let [x, y] = p.pos_map_m;
            if self.geom.cell_of(f64::from(x), f64::from(y)).is_none() {
                return Err(Reject::OutsideMap(x, y));
            }
        }
        if !known && self.sources.get(&frame.source).is_none() {
            self.make_room_for_another_source()?;
        }
        let bounds = Bounds { mode: self.clock, max_future_s: self.cfg.max_future_s, max_late_s: self.cfg.max_late_s };
        let framing = Framing { seq: frame.seq, stamp_ns: frame.stamp_ns, arrival_ns, now_ns: self.now_ns, publisher };
        let admitted = self.sources.admit(&bounds, &frame.source, framing)?;
        if admitted.late_s > 1.0 {
            self.late_frames += 1;
        }
        let aligned_ns = admitted.aligned_ns;
        // On the source clock, an accepted frame moves time; a refused one never does.
        if self.clock == ClockMode::Source {
            self.tick(aligned_ns);
        }
        self.frames += 1;
        let idx = self.fusion.update(&frame.source, aligned_ns, &frame.people);
        if self.cfg.heatmap_mode == HeatMode::Replot {
            let g = self.geom;
            for ti in idx {
                let t = self.fusion.tracks()[ti].clone();
                let at = t.settled_m;
                let Some(cell) = g.cell_of(at[0], at[1]) else { continue };
                // The paper's rule: same id in the same cell is not plotted again.
                // With noisy estimates a standing person's cell flickers: a move counts
                // once the track is also `replot_min_move_m` from where it was plotted.
                let moved = (at[0] - t.plotted_at_m[0]).hypot(at[1] - t.plotted_at_m[1]);
                if t.plotted_cell.is_some() && (t.plotted_cell == Some(cell) || moved < self.cfg.replot_min_move_m) {
                    continue;
                }
                let st = self.stencil_of(&t);
                if let Some(cur) = self.heat.current_mut() {
                    st.add_to(&g, cell.0, cell.1, 1.0, cur);
                }
                let tm = &mut self.fusion.tracks_mut()[ti];
                tm.plotted_cell = Some(cell);
                tm.plotted_at_m = at;
            }
        }
        Ok(())
    }

    /// What frames have built up, for a snapshot (the rest comes from the site file).
    pub fn persisted(&self) -> Persisted {
        Persisted {
            site_id: self.site_id.clone(),
            cells: self.geom.len(),
            clock: self.clock == ClockMode::Source,
            heat: self.heat.clone(),
            risk: self.risk.clone(),
            soil: self.soil.clone(),
            fusion: self.fusion.clone(),
            sources: self.sources.clone(),
            samples: self.samples.clone(),
            ticks: self.ticks,
            book: self.book.clone(),
            frames: self.frames,
            late_frames: self.late_frames,
            now_ns: self.now_ns,
        }
    }

    /// Takes a snapshot's state back; refuses one made for another site, grid, clock or
    /// window layout.
    pub fn restore(&mut self, p: Persisted) -> Result<(), String> {
        if p.site_id != self.site_id || p.cells != self.geom.len() || p.soil.len() != self.geom.len() {
            return Err(format!("snapshot is of site {} with {} cells, not this site's grid", p.site_id, p.cells));
        }
        if p.clock != (self.clock == ClockMode::Source) {
            return Err("snapshot was taken on the other clock mode".into());
        }
        p.heat.check_layout(&self.heat)?;
        p.risk.check_layout(&self.risk)?;
        let cfg = self.fusion.cfg;
        self.heat = p.heat;
        self.risk = p.risk;
        self.soil = p.soil;
        self.fusion = p.fusion;
        self.fusion.cfg = cfg;
        self.sources = p.sources;
        self.samples = p.samples;
        self.ticks = p.ticks;
        self.book = p.book;
        self.frames = p.frames;
        self.late_frames = p.late_frames;
        self.now_ns = p.now_ns;
        Ok(())
    }

    /// Sources whose clock was learned again after a step (`clock.rs`).
    pub fn resyncs(&self) -> u64 {
        self.sources.resyncs
    }

    /// Sources heard from a new publisher with their numbering started again (restarts).
    pub fn seq_resets(&self) -> u64 {
        self.sources.seq_resets
    }

    /// Sources whose clocks the hub keeps.
    pub fn source_count(&self) -> usize {
        self.sources.len()
    }

    /// The last accepted sequence number of each source.
    pub fn last_seqs(&self) -> BTreeMap<Source, u64> {
        self.sources.iter().map(|(s, st)| (s.clone(), st.last_seq)).collect()
    }

    /// A source not in the site file is about to be heard for the first time: past
    /// `MAX_OTHER_SOURCES` the longest unseen of the others goes if it has been idle
    /// long enough, else the newcomer is refused.
    fn make_room_for_another_source(&mut self) -> Result<(), Reject> {
        let known = &self.known;
        let other = |s: &Source| !known.contains(s);
        if self.sources.iter().filter(|(s, _)| other(s)).count() < MAX_OTHER_SOURCES {
            return Ok(());
        }
        let idle_before = self.now_ns.saturating_sub(OTHER_SOURCE_IDLE_NS);
        match self.sources.stalest(other) {
            Some(s) if self.sources.get(&s).is_some_and(|c| c.seen_ns < idle_before) => {
                self.sources.remove(&s);
                self.sources_forgotten += 1;
                Ok(())
            }
            _ => Err(Reject::SourceLimit(MAX_OTHER_SOURCES)),
        }
    }

    /// Largest clock offset between any source and the hub, seconds (health).
    pub fn max_skew_s(&self) -> f64 {
        self.sources.iter().map(|(_, s)| (s.offset_ns as f64 / NS).abs()).fold(0.0, f64::max)
    }

    /// Cleaned cells lose their soiling.
    pub fn cleaned(&mut self, cells: &[[u32; 2]]) {
        for &[i, j] in cells {
            if i < self.geom.width && j < self.geom.height {
                let k = self.geom.index(i, j);
                self.soil[k] = 0.0;
            }
        }
    }

    pub fn people_now(&self) -> u32 {
        self.fusion.present(self.now_ns).count() as u32
    }

    /// A window of a family: heat as accumulated, risk averaged per second.
    pub fn grid(&self, family: Family, window: &str) -> Option<Vec<f32>> {
        match family {
            Family::Heat => self.heat.get(window),
            Family::Risk => {
                let spec = self.risk.specs().iter().find(|s| s.name == window)?;
                let secs = match spec.len_s {
                    Some(l) => u64::from(l).min(self.ticks),
                    None => self.ticks,
                }
                .max(1);
                let mut cells = self.risk.get(window)?;
                cells.iter_mut().for_each(|c| *c /= secs as f32);
                Some(cells)
            }
        }
    }

    pub fn map(&self, family: Family, window: &str) -> Option<proto::Heatmap> {
        let cells = self.grid(family, window)?;
        Some(proto::Heatmap {
            version: proto::VERSION,
            window: window.to_string(),
            stamp_ns: self.now_ns,
            origin_m: self.geom.origin_m,
            resolution_m: self.geom.resolution_m,
            width: self.geom.width,
            height: self.geom.height,
            cells,
        })
    }

    pub fn heatmap(&self, window: &str) -> Option<proto::Heatmap> {
        self.map(Family::Heat, window)
    }

    pub fn stats(&self, window: &str) -> Option<proto::Stats> {
        let spec = self.heat.specs().iter().find(|s| s.name == window)?.clone();
        let cells = self.heat.get(window)?;
        let agg = self.samples.window(self.now_ns / 1_000_000_000, spec.len_s);
        let present: Vec<&FusedTrack> = self.fusion.present(self.now_ns).collect();
        let points: Vec<[f64; 2]> = present.iter().map(|t| t.pos_m).collect();
        let labels = analytics::dbscan(&points, self.cfg.dbscan_eps_m, self.cfg.dbscan_min_samples);
        let mut groups: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (k, l) in labels.iter().enumerate() {
            if let Some(l) = l {
                groups.entry(*l).or_default().push(k);
            }
        }
        let groups_now = groups
            .values()
            .map(|m| {
                let n = m.len() as f64;
                proto::Group {
                    size: m.len() as u32,
                    centroid_m: [
                        (m.iter().map(|&k| points[k][0]).sum::<f64>() / n) as f32,
                        (m.iter().map(|&k| points[k][1]).sum::<f64>() / n) as f32,
                    ],
                    members: m.iter().map(|&k| present[k].id).collect(),
                }
            })
            .collect();
        let pairs = analytics::violations(&points, self.cfg.violation_m);
        let mut violators: Vec<usize> = pairs.iter().flat_map(|&(a, b)| [a, b]).collect();
        violators.sort_unstable();
        violators.dedup();
        let mut postures = BTreeMap::new();
        let mut masks = [0u32; 3];
        for t in &present {
            *postures.entry(posture_name(t.person.posture).to_string()).or_insert(0u32) += 1;
            masks[match t.person.mask {
                proto::MaskState::Masked => 0,
                proto::MaskState::Unmasked => 1,
                proto::MaskState::Unknown => 2,
            }] += 1;
        }
        let zones = self
            .zones
            .iter()
            .enumerate()
            .map(|(k, z)| proto::ZoneStats {
                zone: z.id.clone(),
                people_now: present.iter().filter(|t| z.contains(t.pos_m[0], t.pos_m[1])).count() as u32,
                people_mean: agg.mean(agg.zone_sum.get(k).copied().unwrap_or(0)),
                people_peak: agg.zone_peak.get(k).copied().unwrap_or(0),
                heat: self.zone_cells[k].iter().map(|&c| cells[c]).sum(),
            })
            .collect();
        Some(proto::Stats {
            version: proto::VERSION,
            window: window.to_string(),
            stamp_ns: self.now_ns,
            seconds: agg.seconds,
            people_now: present.len() as u32,
            people_mean: agg.mean(agg.people_sum),
            people_peak: agg.people_peak,
            frames: self.frames,
            sources: self.sources.len() as u32,
            masked: masks[0],
            unmasked: masks[1],
            mask_unknown: masks[2],
            mask_share: agg.mask_share(),
            postures,
            posture_share: agg.posture_share(),
            groups_now,
            groups_mean: agg.mean(agg.groups_sum),
            group_size_max: agg.max_group,
            violations_now: pairs.iter().map(|&(a, b)| [present[a].id, present[b].id]).collect(),
            violations_mean: agg.mean(agg.violations_sum),
            violators_now: violators.len() as u32,
            zones,
        })
    }

    pub fn tracks(&self) -> proto::Tracks {
        let fresh = (0.5 * NS) as u64;
        let tracks = self
            .fusion
            .present(self.now_ns)
            .map(|t| proto::Track {
                id: t.id,
                pos_map_m: [t.pos_m[0] as f32, t.pos_m[1] as f32],
                facing_rad: t.person.facing_rad,
                facing_conf: t.person.facing_conf,
                posture: t.person.posture,
                mask: t.person.mask,
                sources: t
                    .links
                    .iter()
                    .filter(|(_, l)| t.last_ns.saturating_sub(l.at_ns) <= fresh)
                    .map(|(s, _)| s.clone())
                    .collect(),
                last_seen_ns: t.last_ns,
            })
            .collect();
        proto::Tracks { version: proto::VERSION, stamp_ns: self.now_ns, tracks }
    }

    /// Feeds every rule's levels through the hysteresis book; events go to `outbox`.
    fn evaluate_alerts(&mut self, present: &[FusedTrack]) {
        const TILE: u32 = 10;
        let g = self.geom;
        for rule in self.rules.clone() {
            let Some(family) = Family::parse(&rule.family) else { continue };
            let Some(cells) = self.grid(family, &rule.window) else { continue };
            // (key, level, hottest cell's centre, zone, radius for "who is there")
            let mut areas: Vec<(String, f64, [f64; 2], Option<String>)> = Vec::new();
            match &rule.zone {
                Some(z) => {
                    let Some(k) = self.zones.iter().position(|zz| &zz.id == z) else { continue };
                    let best = self.zone_cells[k].iter().copied().max_by(|a, b| cells[*a].total_cmp(&cells[*b]));
                    if let Some(c) = best {
                        let w = g.width as usize;
                        let pos = g.centre((c % w) as u32, (c / w) as u32);
                        areas.push((
                            format!("{}/{}/zone:{z}", rule.family, rule.window),
                            f64::from(cells[c]),
                            pos,
                            Some(z.clone()),
                        ));
                    }
                }
                None => {
                    for tj in 0..g.height.div_ceil(TILE) {
                        for ti in 0..g.width.div_ceil(TILE) {
                            let mut best = (0.0f32, (ti * TILE, tj * TILE));
                            for j in tj * TILE..((tj + 1) * TILE).min(g.height) {
                                for i in ti * TILE..((ti + 1) * TILE).min(g.width) {
                                    let v = cells[g.index(i, j)];
                                    if v > best.0 {
                                        best = (v, (i, j));
                                    }
                                }
                            }
                            let pos = g.centre(best.1 .0, best.1 .1);
                            let zone = self.zones.iter().find(|z| z.contains(pos[0], pos[1])).map(|z| z.id.clone());
                            areas.push((
                                format!("{}/{}/tile:{ti},{tj}", rule.family, rule.window),
                                f64::from(best.0),
                                pos,
                                zone,
                            ));
                        }
                    }
                }
            }
            for (key, level, pos, zone) in areas {
                let Some(tr) = self.book.step(&key, level, rule.raise, rule.clear, rule.hold_s, self.now_ns) else {
                    continue;
                };
                let (state, id, threshold) = match tr {
                    Transition::Raised { id } => (AlertState::Raised, id, rule.raise),
                    Transition::Cleared { id } => (AlertState::Cleared, id, rule.clear),
                };
                let people: Vec<u64> = present
                    .iter()
                    .filter(|t| match &rule.zone {
                        Some(z) => self.zones.iter().any(|zz| &zz.id == z && zz.contains(t.pos_m[0], t.pos_m[1])),
                        None => (t.pos_m[0] - pos[0]).hypot(t.pos_m[1] - pos[1]) <= 2.0,
                    })
                    .map(|t| t.id)
                    .collect();
                let verb = if state == AlertState::Raised { "over" } else { "back under" };
                self.outbox.push(Alert {
                    version: proto::VERSION,
                    id,
                    stamp_ns: self.now_ns,
                    raised_by: proto::keys::HUB_PROCESS.to_string(),
                    state,
                    zone,
                    pos_map_m: [pos[0] as f32, pos[1] as f32],
                    level: level as f32,
                    threshold: threshold as f32,
                    window: rule.window.clone(),
                    message: format!(
                        "{} {} {verb} {threshold} at ({:.1}, {:.1}): {level:.2}",
                        rule.family, rule.window, pos[0], pos[1]
                    ),
                    family: rule.family.clone(),
                    people,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{MaskState, Person, SourceKind};
    use rand::{Rng, SeedableRng};

    /// The demo site, taking sources it does not name (the tests' camera "c").
    fn site() -> Site {
        let mut s = Site::load(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt"))
            .expect("site");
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
            assert!(
                (at(&all, &g, 5.05, 5.05) - eall).abs() < 1e-3,
                "all after seq {seq}: {}",
                at(&all, &g, 5.05, 5.05)
            );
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
}
