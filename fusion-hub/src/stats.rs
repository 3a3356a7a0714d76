//! Per-second samples of who is present, and their aggregation over windows: people
//! counts, mask and posture shares, groups, violations, and per-zone counts.

use std::collections::{BTreeMap, VecDeque};

use proto::{MaskState, Posture};

use crate::analytics;
use crate::fusion::FusedTrack;
use crate::state::HubState;

pub const POSTURES: [Posture; 6] =
    [Posture::Standing, Posture::Sitting, Posture::Walking, Posture::Lying, Posture::Other, Posture::Unknown];

pub fn posture_name(p: Posture) -> &'static str {
    match p {
        Posture::Standing => "standing",
        Posture::Sitting => "sitting",
        Posture::Walking => "walking",
        Posture::Lying => "lying",
        Posture::Other => "other",
        Posture::Unknown => "unknown",
    }
}

pub fn parse_posture(s: &str) -> Option<Posture> {
    POSTURES.iter().copied().find(|p| posture_name(*p) == s)
}

/// What one second looked like.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sample {
    pub sec: u64,
    pub people: u32,
    /// masked, unmasked, unknown
    pub masks: [u32; 3],
    pub postures: [u32; 6],
    pub groups: u32,
    pub max_group: u32,
    pub violations: u32,
    pub zone_people: Vec<u32>,
    /// Per line: entries and exits this second (`flows.rs`).
    pub line_in: Vec<u32>,
    pub line_out: Vec<u32>,
    /// Per zone: the dwell of the visits that ended this second, seconds.
    pub zone_dwell: Vec<Vec<u32>>,
}

impl Sample {
    pub fn count(&mut self, mask: MaskState, posture: Posture) {
        self.people += 1;
        self.masks[match mask {
            MaskState::Masked => 0,
            MaskState::Unmasked => 1,
            MaskState::Unknown => 2,
        }] += 1;
        let k = POSTURES.iter().position(|p| *p == posture).unwrap_or(5);
        self.postures[k] += 1;
    }
}

/// Sums of samples: enough to give means, peaks and shares. The wire's `MinuteSums`
/// itself, so history publishes what the windows and the store keep, with no copy of
/// its fields; its methods are `Sums`.
pub type Aggregate = proto::MinuteSums;

/// Dwell values an aggregate keeps per zone: a food court's busiest day is a few thousand
/// visits, and `all` must not grow without bound over months.
pub const MAX_DWELL: usize = 100_000;

fn add_into(sum: &mut Vec<u64>, v: impl IntoIterator<Item = u64>) {
    for (k, x) in v.into_iter().enumerate() {
        if sum.len() <= k {
            sum.resize(k + 1, 0);
        }
        sum[k] += x;
    }
}

fn extend_dwell(into: &mut Vec<Vec<u32>>, from: &[Vec<u32>]) {
    if into.len() < from.len() {
        into.resize(from.len(), Vec::new());
    }
    for (d, f) in into.iter_mut().zip(from) {
        let room = MAX_DWELL.saturating_sub(d.len());
        d.extend(f.iter().take(room));
    }
}

/// What an `Aggregate` does with its sums (a trait: the type is the wire's).
pub trait Sums {
    /// Adds one second's sample.
    fn add(&mut self, s: &Sample);
    /// Each line's crossings as the wire has them, named by `lines`.
    fn line_stats(&self, lines: &[String]) -> Vec<proto::LineStats>;
    /// Zone `k`'s ended visits.
    fn dwell(&self, k: usize) -> &[u32];
    /// Adds another aggregate's seconds (zones by position).
    fn merge(&mut self, o: &Aggregate);
    /// `sum` over the seconds sampled.
    fn mean(&self, sum: u64) -> f32;
    /// The masked, unmasked and unknown shares.
    fn mask_share(&self) -> proto::MaskShare;
    /// Each posture's share, by name, those seen only.
    fn posture_share(&self) -> BTreeMap<String, f32>;
}

impl Sums for Aggregate {
    fn add(&mut self, s: &Sample) {
        self.seconds += 1;
        self.people_sum += u64::from(s.people);
        self.people_peak = self.people_peak.max(s.people);
        for k in 0..3 {
            self.masks[k] += u64::from(s.masks[k]);
        }
        for k in 0..6 {
            self.postures[k] += u64::from(s.postures[k]);
        }
        self.groups_sum += u64::from(s.groups);
        self.max_group = self.max_group.max(s.max_group);
        self.violations_sum += u64::from(s.violations);
        if self.zone_sum.len() < s.zone_people.len() {
            self.zone_sum.resize(s.zone_people.len(), 0);
            self.zone_peak.resize(s.zone_people.len(), 0);
        }
        for (k, z) in s.zone_people.iter().enumerate() {
            self.zone_sum[k] += u64::from(*z);
            self.zone_peak[k] = self.zone_peak[k].max(*z);
        }
        add_into(&mut self.line_in, s.line_in.iter().map(|&v| u64::from(v)));
        add_into(&mut self.line_out, s.line_out.iter().map(|&v| u64::from(v)));
        extend_dwell(&mut self.zone_dwell, &s.zone_dwell);
    }

    /// Each line's crossings as the wire has them, named by `lines`.
    fn line_stats(&self, lines: &[String]) -> Vec<proto::LineStats> {
        lines
            .iter()
            .enumerate()
            .map(|(k, l)| proto::LineStats {
                line: l.clone(),
                entries: self.line_in.get(k).copied().unwrap_or(0) as u32,
                exits: self.line_out.get(k).copied().unwrap_or(0) as u32,
            })
            .collect()
    }

    /// Zone `k`'s ended visits.
    fn dwell(&self, k: usize) -> &[u32] {
        self.zone_dwell.get(k).map_or(&[], Vec::as_slice)
    }

    /// Adds another aggregate's seconds (zones by position).
    fn merge(&mut self, o: &Aggregate) {
        self.seconds += o.seconds;
        self.people_sum += o.people_sum;
        self.people_peak = self.people_peak.max(o.people_peak);
        for k in 0..3 {
            self.masks[k] += o.masks[k];
        }
        for k in 0..6 {
            self.postures[k] += o.postures[k];
        }
        self.groups_sum += o.groups_sum;
        self.max_group = self.max_group.max(o.max_group);
        self.violations_sum += o.violations_sum;
        if self.zone_sum.len() < o.zone_sum.len() {
            self.zone_sum.resize(o.zone_sum.len(), 0);
        }
        if self.zone_peak.len() < o.zone_peak.len() {
            self.zone_peak.resize(o.zone_peak.len(), 0);
        }
        o.zone_sum.iter().enumerate().for_each(|(k, v)| self.zone_sum[k] += v);
        o.zone_peak.iter().enumerate().for_each(|(k, v)| self.zone_peak[k] = self.zone_peak[k].max(*v));
        add_into(&mut self.line_in, o.line_in.iter().copied());
        add_into(&mut self.line_out, o.line_out.iter().copied());
        extend_dwell(&mut self.zone_dwell, &o.zone_dwell);
    }

    fn mean(&self, sum: u64) -> f32 {
        if self.seconds == 0 {
            0.0
        } else {
            sum as f32 / self.seconds as f32
        }
    }

    fn mask_share(&self) -> proto::MaskShare {
        let t = self.masks.iter().sum::<u64>();
        let f = |v: u64| if t == 0 { 0.0 } else { v as f32 / t as f32 };
        proto::MaskShare { masked: f(self.masks[0]), unmasked: f(self.masks[1]), unknown: f(self.masks[2]) }
    }

    fn posture_share(&self) -> BTreeMap<String, f32> {
        let t = self.postures.iter().sum::<u64>();
        POSTURES
            .iter()
            .zip(self.postures)
            .filter(|(_, v)| *v > 0)
            .map(|(p, v)| (posture_name(*p).to_string(), v as f32 / t.max(1) as f32))
            .collect()
    }
}

/// Samples of the last `max_len_s` seconds, and the running aggregate of all of them.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct Samples {
    recent: VecDeque<Sample>,
    all: Aggregate,
    max_len_s: u32,
}

impl Samples {
    pub fn new(max_len_s: u32) -> Samples {
        Samples { recent: VecDeque::new(), all: Aggregate::default(), max_len_s: max_len_s.max(1) }
    }

    pub fn push(&mut self, s: Sample) {
        self.all.add(&s);
        let keep_from = s.sec.saturating_sub(u64::from(self.max_len_s));
        self.recent.push_back(s);
        while self.recent.front().is_some_and(|x| x.sec <= keep_from) {
            self.recent.pop_front();
        }
    }

    /// The aggregate of the seconds in (now - len, now], or of everything for `None`.
    pub fn window(&self, now_sec: u64, len_s: Option<u32>) -> Aggregate {
        match len_s {
            None => self.all.clone(),
            Some(len) => {
                let from = now_sec.saturating_sub(u64::from(len));
                let mut a = Aggregate::default();
                self.recent.iter().filter(|s| s.sec > from && s.sec <= now_sec).for_each(|s| a.add(s));
                a
            }
        }
    }
}

impl HubState {
    /// A window's statistics: counts, masks, postures, groups (DBSCAN), violations and
    /// zones, now and aggregated over the window.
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
                visits: agg.dwell(k).len() as u32,
                dwell_median_s: crate::flows::quantile(agg.dwell(k), 0.5),
                dwell_p90_s: crate::flows::quantile(agg.dwell(k), 0.9),
                dwell_hist: crate::flows::histogram(agg.dwell(k)),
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
            lines: agg.line_stats(&self.flows.line_ids()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_aggregates_means_peaks_and_shares() {
        let mut s = Samples::new(5);
        for sec in 1..=8u64 {
            let mut x = Sample { sec, zone_people: vec![0], ..Default::default() };
            for k in 0..sec {
                x.count(if k % 2 == 0 { MaskState::Masked } else { MaskState::Unknown }, Posture::Sitting);
            }
            x.zone_people[0] = sec as u32;
            s.push(x);
        }
        // Seconds 4..=8 hold 4+5+6+7+8 = 30 people-seconds.
        let w = s.window(8, Some(5));
        assert_eq!((w.seconds, w.people_sum, w.people_peak), (5, 30, 8));
        assert!((w.mean(w.people_sum) - 6.0).abs() < 1e-6);
        assert_eq!(w.zone_peak, vec![8]);
        let m = w.mask_share();
        assert!((m.masked - 16.0 / 30.0).abs() < 1e-6 && (m.unknown - 14.0 / 30.0).abs() < 1e-6 && m.unmasked == 0.0);
        assert_eq!(w.posture_share().get("sitting"), Some(&1.0));
        let all = s.window(8, None);
        assert_eq!((all.seconds, all.people_sum), (8, 36));
    }
}
