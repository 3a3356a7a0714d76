//! The hub's state: validated detections in; fused tracks, heat and risk windows, soiling,
//! statistics and alerts out. Everything runs on the hub's clock (`tick`). The sources'
//! clocks are `clock.rs`, a window's statistics `stats.rs`, alert evaluation `alerts.rs`,
//! what a snapshot keeps `snapshot.rs`.

use std::collections::BTreeMap;

use proto::{Alert, DetectionFrame, Source};
use site::{GridGeometry, HeatMode, HubConfig, Site, ZoneConfig};

use crate::alerts::AlertBook;
use crate::analytics::{self, RiskConfig};
use crate::clock::{Bounds, Framing, SourceClocks};
use crate::fusion::{FusedTrack, Fusion, FusionConfig};
use crate::grid::gaussian_splat;
use crate::kernel::{size_factor, Sigmas, StencilCache};
use crate::stats::{parse_posture, Sample, Samples};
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
    pub(crate) heat: Windows,
    pub(crate) risk: Windows,
    /// Person-seconds (dwell) since each cell was last cleaned: what cleaning follows.
    pub soil: crate::soil::Soil,
    pub(crate) stencils: StencilCache,
    pub fusion: Fusion,
    pub(crate) cfg: HubConfig,
    pub(crate) risk_cfg: RiskConfig,
    pub(crate) clock: ClockMode,
    pub(crate) known: std::collections::BTreeSet<Source>,
    pub(crate) zones: Vec<ZoneConfig>,
    pub(crate) zone_cells: Vec<Vec<usize>>,
    pub(crate) sources: SourceClocks,
    pub(crate) samples: Samples,
    /// Line crossings and zone visits of the fused tracks (`flows.rs`).
    pub(crate) flows: crate::flows::Flows,
    /// The open minute and grid steps of history, and what closed (`history.rs`).
    pub history: crate::history::Recorder,
    pub(crate) ticks: u64,
    pub(crate) rules: Vec<site::AlertRule>,
    pub(crate) book: AlertBook,
    /// Alert events waiting to be published.
    pub outbox: Vec<Alert>,
    pub frames: u64,
    /// Frames accepted although later than the source's usual delay by over 1 s.
    pub late_frames: u64,
    /// Sources not in the site file forgotten to make room (`MAX_OTHER_SOURCES`).
    pub sources_forgotten: u64,
    /// Hub clock, nanoseconds.
    pub now_ns: u64,
    /// The last second's tick (windows, dwell, risk, statistics, alerts), microseconds
    /// of this machine's time, and the longest so far (health).
    pub second_us: u64,
    pub second_us_max: u64,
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
        let mut known: std::collections::BTreeSet<Source> =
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
            soil: crate::soil::Soil::zeros(geom.len()),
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
            flows: crate::flows::Flows::new(site.config.zones.clone(), site.config.lines.clone()),
            history: crate::history::Recorder::new(
                site.config.history.grid_step_s,
                site.config.zones.iter().map(|z| z.id.clone()).collect(),
                site.config.lines.iter().map(|l| l.id.clone()).collect(),
            ),
            ticks: 0,
            rules: site.config.alerts.clone(),
            book: AlertBook::default(),
            outbox: Vec::new(),
            frames: 0,
            late_frames: 0,
            sources_forgotten: 0,
            now_ns: 0,
            second_us: 0,
            second_us_max: 0,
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
        let history = &mut self.history;
        let started = std::time::Instant::now();
        self.heat.advance_with(sec, |s, slab, rs| history.grid_second(Family::Heat, s, slab, rs));
        self.risk.advance_with(sec, |s, slab, rs| history.grid_second(Family::Risk, s, slab, rs));
        if sec > old_sec {
            self.per_second(sec);
            // Timed for health only: nothing the hub computes reads it.
            let us = started.elapsed().as_micros() as u64;
            self.second_us = us;
            self.second_us_max = self.second_us_max.max(us);
        }
    }

    fn stencil_of(&mut self, p: &proto::Person) -> std::sync::Arc<crate::kernel::Stencil> {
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
        // Every present person's kernel into soiling (and dwell heat), in parallel over
        // bands of rows (`kernel::add_stencils`: the same sums on any threads).
        let mut stencils = Vec::with_capacity(present.len());
        for t in &present {
            let Some((i, j)) = g.cell_of(t.pos_m[0], t.pos_m[1]) else { continue };
            stencils.push((i, j, self.stencil_of(&t.person)));
        }
        self.soil.add_stencils(&g, &stencils, 1.0);
        if self.cfg.heatmap_mode == HeatMode::Dwell {
            self.heat.add_with(|cur| crate::kernel::add_stencils(&g, &stencils, 1.0, cur));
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
        // The risky people's kernels made in parallel, added in their order.
        let risky: Vec<([f64; 2], f32)> = present
            .iter()
            .enumerate()
            .map(|(k, t)| (t.pos_m, analytics::risk_weight(in_vio[k], t.person.mask, t.person.posture, &self.risk_cfg)))
            .filter(|(_, a)| *a > 0.0)
            .map(|(p, a)| (p, a as f32))
            .collect();
        let splats: Vec<Vec<(usize, f32)>> = {
            use rayon::prelude::*;
            risky
                .par_iter()
                .map(|(p, _)| {
                    let mut splat = Vec::new();
                    gaussian_splat(&g, *p, h, &mut splat);
                    splat
                })
                .collect()
        };
        for (splat, (_, a)) in splats.iter().zip(&risky) {
            self.risk.add(splat, *a);
        }
        let here: Vec<(u64, [f64; 2])> = present.iter().map(|t| (t.id, t.pos_m)).collect();
        let flows = self.flows.second(sec, &here);
        let mut sample = Sample {
            sec,
            zone_people: vec![0; self.zones.len()],
            line_in: flows.entries,
            line_out: flows.exits,
            zone_dwell: flows.dwell_s,
            ..Default::default()
        };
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
        self.history.sample(&sample);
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
        for &ti in &idx {
            let t = &self.fusion.tracks()[ti];
            self.flows.observe(self.now_ns, t.id, t.pos_m);
        }
        if self.cfg.heatmap_mode == HeatMode::Replot {
            let g = self.geom;
            for ti in idx {
                let t = &self.fusion.tracks()[ti];
                let (at, plotted_cell, plotted_at, person) =
                    (t.settled_m, t.plotted_cell, t.plotted_at_m, t.person.clone());
                let Some(cell) = g.cell_of(at[0], at[1]) else { continue };
                // The paper's rule: same id in the same cell is not plotted again.
                // With noisy estimates a standing person's cell flickers: a move counts
                // once the track is also `replot_min_move_m` from where it was plotted.
                let moved = (at[0] - plotted_at[0]).hypot(at[1] - plotted_at[1]);
                if plotted_cell.is_some() && (plotted_cell == Some(cell) || moved < self.cfg.replot_min_move_m) {
                    continue;
                }
                let st = self.stencil_of(&person);
                self.heat.add_with(|cur| st.add_to(&g, cell.0, cell.1, 1.0, cur));
                self.fusion.mark_plotted(ti, cell, at);
            }
        }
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
                self.soil.clear(k);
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
}

#[cfg(test)]
#[path = "state_tests.rs"]
mod tests;
