//! The hub's state: validated detections in, heat windows, soiling, tracks and statistics out.

use std::collections::{BTreeMap, HashMap};

use proto::{DetectionFrame, MaskState, Source};
use site::{GridGeometry, Site};

use crate::grid::{add_splat, gaussian_splat};
use crate::windows::Windows;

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
}

impl Reject {
    pub fn reason(&self) -> &'static str {
        match self {
            Reject::SourceMismatch { .. } => "source_mismatch",
            Reject::UnknownSource(_) => "unknown_source",
            Reject::StaleSeq { .. } => "stale_seq",
            Reject::OutsideMap(..) => "outside_map",
        }
    }
}

#[derive(Debug, Clone)]
struct SourceState {
    last_seq: u64,
    last_stamp_ns: u64,
    /// Hub time of the last frame, and its people, for `tracks` and `people_now`.
    last_seen_ns: u64,
    people: Vec<proto::Person>,
}

/// One second's people count, for window statistics.
#[derive(Debug, Clone, Copy)]
struct CountSample {
    sec: u64,
    people: u32,
}

/// Everything the hub knows.
#[derive(Debug)]
pub struct HubState {
    pub site_id: String,
    pub geom: GridGeometry,
    /// Free floor cells (cleanable, and where people may stand).
    pub free: Vec<bool>,
    pub windows: Windows,
    /// Person-seconds since each cell was last cleaned: what the cleaning plans follow.
    pub soil: Vec<f32>,
    sigma_m: f64,
    first_dt_s: f64,
    max_dt_s: f64,
    accept_unknown: bool,
    known: Vec<Source>,
    zones: Vec<site::ZoneConfig>,
    sources: BTreeMap<Source, SourceState>,
    counts: Vec<CountSample>,
    all_count_sum: f64,
    all_count_n: u64,
    all_peak: u32,
    pub frames: u64,
    /// Distinct (source, track) pairs seen.
    pub tracks_seen: u64,
    track_ids: HashMap<(Source, u64), u64>,
    splat: Vec<(usize, f32)>,
    /// Hub clock, nanoseconds.
    pub now_ns: u64,
}

/// Observations older than this no longer count as "now".
const FRESH_NS: u64 = 2_000_000_000;

impl HubState {
    pub fn new(site: &Site) -> HubState {
        let geom = site.grid;
        let hub = &site.config.hub;
        let mut known: Vec<Source> = site
            .config
            .cameras
            .iter()
            .map(|c| Source {
                kind: proto::SourceKind::Camera,
                id: c.id.clone(),
            })
            .collect();
        known.extend(site.config.robots.iter().map(|r| Source {
            kind: proto::SourceKind::Robot,
            id: r.id.clone(),
        }));
        HubState {
            site_id: site.id().to_string(),
            geom,
            free: geom.free_cells(&site.map),
            windows: Windows::new(geom.len(), &hub.windows_s),
            soil: vec![0.0; geom.len()],
            sigma_m: hub.kernel_sigma_m,
            first_dt_s: hub.first_frame_dt_s,
            max_dt_s: hub.max_frame_dt_s,
            accept_unknown: hub.accept_unknown_sources,
            known,
            zones: site.config.zones.clone(),
            sources: BTreeMap::new(),
            counts: Vec::new(),
            all_count_sum: 0.0,
            all_count_n: 0,
            all_peak: 0,
            frames: 0,
            tracks_seen: 0,
            track_ids: HashMap::new(),
            splat: Vec::new(),
            now_ns: 0,
        }
    }

    /// Moves the hub clock (never backwards) and expires windows.
    pub fn tick(&mut self, now_ns: u64) {
        if now_ns <= self.now_ns {
            return;
        }
        let old_sec = self.now_ns / 1_000_000_000;
        self.now_ns = now_ns;
        let sec = now_ns / 1_000_000_000;
        self.windows.advance(sec);
        if sec > old_sec {
            let people = self.people_now();
            self.counts.push(CountSample { sec, people });
            let keep_from = sec.saturating_sub(u64::from(self.max_window_s()));
            self.counts.retain(|c| c.sec > keep_from);
            self.all_count_sum += f64::from(people);
            self.all_count_n += 1;
            self.all_peak = self.all_peak.max(people);
        }
    }

    fn max_window_s(&self) -> u32 {
        self.windows
            .specs()
            .iter()
            .filter_map(|s| s.len_s)
            .max()
            .unwrap_or(1)
    }

    /// Validates a decoded frame against the key it came on and the site, then adds it.
    /// A refused frame changes nothing.
    pub fn ingest(&mut self, frame: &DetectionFrame, key_source: &Source) -> Result<(), Reject> {
        if &frame.source != key_source {
            return Err(Reject::SourceMismatch {
                named: frame.source.clone(),
                key: key_source.clone(),
            });
        }
        if !self.accept_unknown && !self.known.contains(&frame.source) {
            return Err(Reject::UnknownSource(frame.source.clone()));
        }
        if let Some(s) = self.sources.get(&frame.source) {
            if frame.seq <= s.last_seq {
                return Err(Reject::StaleSeq {
                    seq: frame.seq,
                    last: s.last_seq,
                });
            }
        }
        for p in &frame.people {
            let [x, y] = p.pos_map_m;
            if self.geom.cell_of(f64::from(x), f64::from(y)).is_none() {
                return Err(Reject::OutsideMap(x, y));
            }
        }
        let dt_s = match self.sources.get(&frame.source) {
            Some(s) => {
                (frame.stamp_ns.saturating_sub(s.last_stamp_ns) as f64 / 1e9).min(self.max_dt_s)
            }
            None => self.first_dt_s,
        };
        let weight = dt_s as f32;
        for p in &frame.people {
            let centre = [f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1])];
            gaussian_splat(&self.geom, centre, self.sigma_m, &mut self.splat);
            self.windows.add(&self.splat, weight);
            add_splat(&mut self.soil, &self.splat, weight);
            let key = (frame.source.clone(), p.track);
            if !self.track_ids.contains_key(&key) {
                self.tracks_seen += 1;
                self.track_ids.insert(key, self.tracks_seen);
            }
        }
        self.frames += 1;
        let now = self.now_ns;
        self.sources.insert(
            frame.source.clone(),
            SourceState {
                last_seq: frame.seq,
                last_stamp_ns: frame.stamp_ns,
                last_seen_ns: now,
                people: frame.people.clone(),
            },
        );
        Ok(())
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

    fn fresh_people(&self) -> impl Iterator<Item = (&Source, &proto::Person)> {
        let now = self.now_ns;
        self.sources
            .iter()
            .filter(move |(_, s)| now.saturating_sub(s.last_seen_ns) <= FRESH_NS)
            .flat_map(|(src, s)| s.people.iter().map(move |p| (src, p)))
    }

    /// People seen now, summed over sources (cross-source fusion is not done here).
    pub fn people_now(&self) -> u32 {
        self.fresh_people().count() as u32
    }

    pub fn heatmap(&self, window: &str) -> Option<proto::Heatmap> {
        let cells = self.windows.get(window)?;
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

    pub fn stats(&self, window: &str) -> Option<proto::Stats> {
        let spec = self.windows.specs().iter().find(|s| s.name == window)?;
        let now_sec = self.now_ns / 1_000_000_000;
        let (mean, peak) = match spec.len_s {
            Some(len) => {
                let from = now_sec.saturating_sub(u64::from(len));
                let v: Vec<u32> = self
                    .counts
                    .iter()
                    .filter(|c| c.sec > from)
                    .map(|c| c.people)
                    .collect();
                let mean = if v.is_empty() {
                    0.0
                } else {
                    v.iter().sum::<u32>() as f32 / v.len() as f32
                };
                (mean, v.iter().copied().max().unwrap_or(0))
            }
            None => {
                let mean = if self.all_count_n == 0 {
                    0.0
                } else {
                    (self.all_count_sum / self.all_count_n as f64) as f32
                };
                (mean, self.all_peak)
            }
        };
        let cells = self.windows.get(window)?;
        let mut postures = BTreeMap::new();
        let (mut masked, mut unmasked, mut unknown) = (0, 0, 0);
        for (_, p) in self.fresh_people() {
            *postures
                .entry(format!("{:?}", p.posture).to_lowercase())
                .or_insert(0u32) += 1;
            match p.mask {
                MaskState::Masked => masked += 1,
                MaskState::Unmasked => unmasked += 1,
                MaskState::Unknown => unknown += 1,
            }
        }
        let zones = self
            .zones
            .iter()
            .map(|z| {
                let people_now = self
                    .fresh_people()
                    .filter(|(_, p)| {
                        z.contains(f64::from(p.pos_map_m[0]), f64::from(p.pos_map_m[1]))
                    })
                    .count() as u32;
                let heat = (0..self.geom.height)
                    .flat_map(|j| (0..self.geom.width).map(move |i| (i, j)))
                    .filter(|&(i, j)| {
                        let [x, y] = self.geom.centre(i, j);
                        z.contains(x, y)
                    })
                    .map(|(i, j)| cells[self.geom.index(i, j)])
                    .sum();
                proto::ZoneStats {
                    zone: z.id.clone(),
                    people_now,
                    heat,
                }
            })
            .collect();
        Some(proto::Stats {
            version: proto::VERSION,
            window: window.to_string(),
            stamp_ns: self.now_ns,
            people_now: self.people_now(),
            people_mean: mean,
            people_peak: peak,
            frames: self.frames,
            sources: self.sources.len() as u32,
            masked,
            unmasked,
            mask_unknown: unknown,
            postures,
            zones,
        })
    }

    pub fn tracks(&self) -> proto::Tracks {
        let tracks = self
            .fresh_people()
            .map(|(src, p)| proto::Track {
                id: self
                    .track_ids
                    .get(&(src.clone(), p.track))
                    .copied()
                    .unwrap_or(0),
                pos_map_m: p.pos_map_m,
                facing_rad: p.facing_rad,
                facing_conf: p.facing_conf,
                posture: p.posture,
                mask: p.mask,
                sources: vec![src.clone()],
                last_seen_ns: self.sources.get(src).map(|s| s.last_seen_ns).unwrap_or(0),
            })
            .collect();
        proto::Tracks {
            version: proto::VERSION,
            stamp_ns: self.now_ns,
            tracks,
        }
    }
}
