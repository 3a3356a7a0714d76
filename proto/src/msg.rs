//! Message types. Field names carry their units and frames (`pos_map_m`, `dwell_s`).
//!
//! Postcard is not self-describing, so no field uses `skip_serializing_if`: optional
//! fields are `Option`s that JSON writes as `null` and, thanks to `#[serde(default)]`,
//! may also be left out by a JSON producer.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// What kind of process produced a detection frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    Camera,
    Robot,
}

impl SourceKind {
    pub fn as_str(self) -> &'static str {
        match self {
            SourceKind::Camera => "camera",
            SourceKind::Robot => "robot",
        }
    }
}

/// A detection source: `{"kind":"camera","id":"cam-1"}`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Source {
    pub kind: SourceKind,
    pub id: String,
}

/// A planar pose in the site map frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub pos_map_m: [f32; 2],
    /// Heading, radians counter-clockwise from the map's +x axis.
    pub yaw_rad: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Posture {
    Standing,
    Sitting,
    Walking,
    Lying,
    Other,
    #[default]
    Unknown,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskState {
    Masked,
    Unmasked,
    #[default]
    Unknown,
}

/// One person seen in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Person {
    /// Source-local, ephemeral track id (it rotates; never an identity).
    pub track: u64,
    pub pos_map_m: [f32; 2],
    /// Where the person faces, radians counter-clockwise from the map's +x axis.
    #[serde(default)]
    pub facing_rad: f32,
    /// 0 means the facing is unknown.
    #[serde(default)]
    pub facing_conf: f32,
    #[serde(default)]
    pub height_m: Option<f32>,
    #[serde(default)]
    pub shoulder_m: Option<f32>,
    #[serde(default)]
    pub hip_m: Option<f32>,
    #[serde(default)]
    pub posture: Posture,
    #[serde(default)]
    pub mask: MaskState,
    pub conf: f32,
}

impl Person {
    /// A standing person at `pos_map_m` whose facing and body size are unknown.
    pub fn standing(track: u64, pos_map_m: [f32; 2], mask: MaskState, conf: f32) -> Person {
        Person {
            track,
            pos_map_m,
            facing_rad: 0.0,
            facing_conf: 0.0,
            height_m: None,
            shoulder_m: None,
            hip_m: None,
            posture: Posture::Standing,
            mask,
            conf,
        }
    }
}

/// Everything one source saw at one instant. Published on `keys::detections`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionFrame {
    pub version: u16,
    pub source: Source,
    /// Per-source sequence number, +1 per frame.
    pub seq: u64,
    /// Unix time of the observation, nanoseconds.
    pub stamp_ns: u64,
    /// A robot's own pose in the map frame when the frame was taken.
    #[serde(default)]
    pub robot_pose: Option<Pose2>,
    pub people: Vec<Person>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlertState {
    Raised,
    Cleared,
}

/// An alert event on `keys::alerts`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Alert {
    pub version: u16,
    /// Unique per raiser; the `cleared` event repeats the id of its `raised` event.
    pub id: u64,
    pub stamp_ns: u64,
    /// Process that raised it (`fusion-hub`, `robot-agent-robot-1`, ...).
    pub raised_by: String,
    pub state: AlertState,
    pub zone: Option<String>,
    pub pos_map_m: [f32; 2],
    pub level: f32,
    pub threshold: f32,
    pub window: String,
    pub message: String,
    /// `heatmap` or `risk`, the map family the level was read from.
    pub family: String,
    /// Fused track ids of the people in the alerted area when it was raised.
    pub people: Vec<u64>,
}

/// A map-frame grid snapshot, answered on `keys::heatmap`.
///
/// Row-major with x fastest: cell (i, j) is `cells[j * width + i]`, centred at
/// `origin_m + ((i + 0.5) * resolution_m, (j + 0.5) * resolution_m)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heatmap {
    pub version: u16,
    pub window: String,
    pub stamp_ns: u64,
    pub origin_m: [f64; 2],
    pub resolution_m: f64,
    pub width: u32,
    pub height: u32,
    pub cells: Vec<f32>,
}

/// Per-zone figures inside `Stats`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoneStats {
    pub zone: String,
    pub people_now: u32,
    pub people_mean: f32,
    pub people_peak: u32,
    /// Sum of the window's heat over the zone's cells.
    pub heat: f32,
    /// Visits to the zone that ended in the window, and how long they lasted (seconds):
    /// median, 90th percentile, and counts per `dwell_bins_s` bin (up to the first edge,
    /// between edges, over the last).
    pub visits: u32,
    pub dwell_median_s: f32,
    pub dwell_p90_s: f32,
    pub dwell_hist: Vec<u32>,
}

/// The upper edges of the dwell histograms' bins, seconds (`ZoneStats::dwell_hist`,
/// `ZoneSeries::dwell_hist` have one bin more: over the last edge).
pub const DWELL_BINS_S: [u32; 9] = [30, 60, 120, 300, 600, 900, 1800, 2700, 3600];

/// Crossings of one counting line (`[[lines]]` in `site.toml`): `entries` along its
/// `inward`, `exits` against it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineStats {
    pub line: String,
    pub entries: u32,
    pub exits: u32,
}

/// A DBSCAN group of people present now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Group {
    pub size: u32,
    pub centroid_m: [f32; 2],
    /// Fused track ids.
    pub members: Vec<u64>,
}

/// Shares of person-seconds over a window, each 0..1.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MaskShare {
    pub masked: f32,
    pub unmasked: f32,
    pub unknown: f32,
}

/// Statistics over one window, answered on `keys::stats`. `*_now` fields describe the
/// present instant; `*_mean`, `*_peak`, `*_share` the window (per-second samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stats {
    pub version: u16,
    pub window: String,
    pub stamp_ns: u64,
    /// Seconds of samples the window holds.
    pub seconds: u32,
    pub people_now: u32,
    pub people_mean: f32,
    pub people_peak: u32,
    pub frames: u64,
    pub sources: u32,
    pub masked: u32,
    pub unmasked: u32,
    pub mask_unknown: u32,
    pub mask_share: MaskShare,
    /// People now by posture.
    pub postures: BTreeMap<String, u32>,
    /// Share of person-seconds by posture over the window.
    pub posture_share: BTreeMap<String, f32>,
    pub groups_now: Vec<Group>,
    pub groups_mean: f32,
    pub group_size_max: u32,
    /// Pairs of fused track ids closer than the violation distance, now.
    pub violations_now: Vec<[u64; 2]>,
    pub violations_mean: f32,
    /// People now within the violation distance of someone.
    pub violators_now: u32,
    pub zones: Vec<ZoneStats>,
    /// Line crossings over the window.
    pub lines: Vec<LineStats>,
}

/// One zone over one minute of history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoneMinute {
    pub zone: String,
    pub people_mean: f32,
    pub people_peak: u32,
    /// Visits that ended in the minute, and their dwell (seconds).
    pub visits: u32,
    pub dwell_median_s: f32,
    pub dwell_p90_s: f32,
}

/// One minute of a site's statistics as history keeps it: aggregates only (no track ids,
/// no positions). `start_ns` is the minute's first second; `seconds` how many of its
/// seconds the hub sampled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MinuteStats {
    pub start_ns: u64,
    pub seconds: u32,
    pub people_mean: f32,
    pub people_peak: u32,
    pub mask_share: MaskShare,
    pub posture_share: BTreeMap<String, f32>,
    pub groups_mean: f32,
    pub group_size_max: u32,
    pub violations_mean: f32,
    pub zones: Vec<ZoneMinute>,
    pub lines: Vec<LineStats>,
}

/// Answered on `keys::history(site, "stats")`: every stored minute in `[from_ns, to_ns)`,
/// oldest first (minutes the hub did not run are absent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatsHistory {
    pub version: u16,
    pub site: String,
    pub from_ns: u64,
    pub to_ns: u64,
    pub minutes: Vec<MinuteStats>,
}

/// The sums of one minute's per-second samples, as history keeps them: enough to give the
/// minute's means, peaks, shares and dwell, and to be added to another part of the same
/// minute. Aggregates only: counts and durations, never a position or a track id.
/// `masks` are masked, unmasked, unknown; `postures` standing, sitting, walking, lying,
/// other, unknown; the `zone_*` and `line_*` columns follow the record's `zones`, `lines`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MinuteSums {
    pub seconds: u32,
    pub people_sum: u64,
    pub people_peak: u32,
    pub masks: [u64; 3],
    pub postures: [u64; 6],
    pub groups_sum: u64,
    pub max_group: u32,
    pub violations_sum: u64,
    pub zone_sum: Vec<u64>,
    pub zone_peak: Vec<u32>,
    pub line_in: Vec<u64>,
    pub line_out: Vec<u64>,
    /// Per zone: the dwell of every visit that ended in the minute, seconds.
    pub zone_dwell: Vec<Vec<u32>>,
}

/// One closed part of a site's history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum HistoryPart {
    /// A minute's statistics (or the part of it a hub ran for).
    Minute { start_s: u64, zones: Vec<String>, lines: Vec<String>, sums: Box<MinuteSums> },
    /// `family` (`heatmap` or `risk`) summed over `seconds` per-second grids of the step
    /// starting at `start_s`.
    Grid { family: String, start_s: u64, seconds: u32, cells: Vec<f32> },
}

/// Published on `keys::history_records`: the history parts that closed since the hub's
/// last write (about every second), so that a Zenoh storage away from the site (the
/// head-office router's) keeps the same history and answers the same `history/*` keys
/// with no hub running. The grid's geometry and step say how to answer a grid range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistoryRecord {
    pub version: u16,
    pub site: String,
    /// The grid step, seconds (`[history] grid_step_s`).
    pub step_s: u32,
    pub origin_m: [f64; 2],
    pub resolution_m: f64,
    pub width: u32,
    pub height: u32,
    /// `false`: parts that just closed, added to what a storage holds for the same minute
    /// or step (a hub restarted inside one sends two parts). `true`: the hub's whole
    /// stored minutes and steps, sent again after no storage was in reach: they replace
    /// what a storage holds for them, so sending them twice changes nothing.
    pub replace: bool,
    pub parts: Vec<HistoryPart>,
}

/// One minute's point of a zone's occupancy series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZonePoint {
    pub start_ns: u64,
    pub people_mean: f32,
    pub people_peak: u32,
}

/// One zone over a history range: its per-minute occupancy, and the range's mean (over
/// the sampled seconds) and peak.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZoneSeries {
    pub zone: String,
    pub people_mean: f32,
    pub people_peak: u32,
    /// Visits that ended in the range and their dwell (seconds), as in `ZoneStats`.
    pub visits: u32,
    pub dwell_median_s: f32,
    pub dwell_p90_s: f32,
    pub dwell_hist: Vec<u32>,
    pub minutes: Vec<ZonePoint>,
}

/// One minute's crossings of a line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinePoint {
    pub start_ns: u64,
    pub entries: u32,
    pub exits: u32,
}

/// One counting line over a history range: its totals and per-minute counts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LineSeries {
    pub line: String,
    pub entries: u32,
    pub exits: u32,
    pub minutes: Vec<LinePoint>,
}

/// Answered on `keys::history(site, "zones")`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ZonesHistory {
    pub version: u16,
    pub site: String,
    pub from_ns: u64,
    pub to_ns: u64,
    /// Seconds sampled in the range.
    pub seconds: u64,
    pub zones: Vec<ZoneSeries>,
    pub lines: Vec<LineSeries>,
}

/// One fused or per-source track, listed on `keys::tracks`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Track {
    pub id: u64,
    pub pos_map_m: [f32; 2],
    pub facing_rad: f32,
    pub facing_conf: f32,
    pub posture: Posture,
    pub mask: MaskState,
    pub sources: Vec<Source>,
    pub last_seen_ns: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tracks {
    pub version: u16,
    pub stamp_ns: u64,
    pub tracks: Vec<Track>,
}

/// Sent by a cleaner as the payload of its `get` on `keys::plan`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanRequest {
    pub version: u16,
    pub cleaner: String,
    pub pos_map_m: Option<[f32; 2]>,
}

/// One cell of a cleaning plan, in execution order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanStep {
    /// Grid cell (i, j) in the heatmap geometry.
    pub cell: [u32; 2],
    pub pos_map_m: [f32; 2],
    /// Seconds to stay (spraying) at this cell.
    pub dwell_s: f32,
    /// Speed to pass through this cell at.
    pub speed_mps: f32,
}

/// The nozzle bar a plan is made for (`site::ToolConfig`): `sections` side by side
/// across a `swath_m` swath centred on the base, each metered within `flow_lpm`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanTool {
    pub swath_m: f32,
    pub sections: u32,
    /// Litres per minute of one open section: [least, most].
    pub flow_lpm: [f32; 2],
}

/// A cell a nozzle-bar plan cleans, and the litres that must land on it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanTarget {
    pub cell: [u32; 2],
    pub need_l: f32,
}

/// A cleaner's plan: a lease on its cells until `lease_until_ns`.
///
/// Two tools. Without `tool`, the robot paper's one-cell nozzle: the cells cleaned are
/// the steps with `dwell_s` > 0, each sprayed that long at the site's spray rate. With
/// `tool`, a nozzle bar: the steps are the path of the base's centre (`dwell_s` > 0 where
/// the bar sprays, for that step's crossing), the cells cleaned are `targets`, each
/// cleaned once `need_l` has landed on it, whichever section put it there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CleaningPlan {
    pub version: u16,
    /// Grows within one hub run (`hub_epoch`); a cleaner takes a revision from another
    /// epoch, or a higher id in its own.
    pub plan_id: u64,
    /// The hub run that numbered `plan_id`: chosen at random when the hub starts, never 0.
    /// 0 is no epoch (a plan saved before epochs, a JSON producer that leaves it out).
    #[serde(default)]
    pub hub_epoch: u64,
    pub cleaner: String,
    pub stamp_ns: u64,
    pub lease_until_ns: u64,
    pub resolution_m: f64,
    pub steps: Vec<PlanStep>,
    #[serde(default)]
    pub tool: Option<PlanTool>,
    #[serde(default)]
    pub targets: Vec<PlanTarget>,
}

impl CleaningPlan {
    /// The cells the plan cleans (its lease), in plan order, each once.
    pub fn cleaned_cells(&self) -> Vec<[u32; 2]> {
        let mut seen = std::collections::BTreeSet::new();
        match self.tool {
            Some(_) => self.targets.iter().map(|t| t.cell).filter(|c| seen.insert(*c)).collect(),
            None => self.steps.iter().filter(|s| s.dwell_s > 0.0).map(|s| s.cell).filter(|c| seen.insert(*c)).collect(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CleanerState {
    Idle,
    Cleaning,
    Done,
}

/// Cleaner progress on `keys::progress`. `cells_done_new` lists the cells finished
/// since the previous progress message: the hub resets their soiling from them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    pub version: u16,
    pub cleaner: String,
    pub plan_id: u64,
    pub seq: u64,
    pub stamp_ns: u64,
    pub state: CleanerState,
    pub pos_map_m: [f32; 2],
    pub cells_done: u32,
    pub cells_total: u32,
    pub litres_used: f32,
    pub elapsed_s: f32,
    pub cells_done_new: Vec<[u32; 2]>,
}

/// A robot's pose on `keys::robot_pose`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotPose {
    pub version: u16,
    pub robot: String,
    pub stamp_ns: u64,
    pub pose: Pose2,
    pub speed_mps: f32,
}

/// Process health, answered on `keys::health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Health {
    pub version: u16,
    pub process: String,
    pub stamp_ns: u64,
    pub uptime_s: f64,
    pub frames_in: u64,
    pub frames_out: u64,
    pub drops: u64,
    /// Rejected inputs, by reason.
    pub rejected: BTreeMap<String, u64>,
    /// Process-specific counters.
    pub counters: BTreeMap<String, u64>,
}
