//! The `site.toml` schema: the site's topology. Run-time behaviour stays on the command line.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::SiteError;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteConfig {
    /// The `<site>` chunk of every key.
    pub id: String,
    /// The ROS map_server YAML, relative to the site directory.
    pub map: PathBuf,
    #[serde(default)]
    pub grid: GridConfig,
    #[serde(default)]
    pub hub: HubConfig,
    #[serde(default)]
    pub cleaning: CleaningConfig,
    #[serde(default)]
    pub cameras: Vec<CameraConfig>,
    #[serde(default)]
    pub robots: Vec<RobotConfig>,
    #[serde(default)]
    pub cleaners: Vec<CleanerConfig>,
    #[serde(default)]
    pub zones: Vec<ZoneConfig>,
    #[serde(default)]
    pub lines: Vec<LineConfig>,
    #[serde(default)]
    pub alerts: Vec<AlertRule>,
    #[serde(default)]
    pub sim: SimConfig,
    #[serde(default)]
    pub history: HistoryConfig,
    /// The hub's maps and people out to ROS 2 (RViz2, Foxglove, Nav2), when present.
    pub ros2: Option<Ros2Config>,
}

/// `[ros2]`: the hub publishes `nav_msgs/OccupancyGrid` on `/proxemap/heatmap` and
/// `/proxemap/risk` (transient-local, `grid_hz`) and the fused people as
/// `visualization_msgs/MarkerArray` on `/proxemap/people` (`people_hz`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// rmw_zenoh's domain (the robots' `ROS_DOMAIN_ID`).
    pub domain_id: u32,
    /// How topics are keyed: `rmw_zenoh` (ROS 2 Jazzy's Zenoh middleware) or `bridge`
    /// (`zenoh-bridge-ros2dds`).
    pub keys: String,
    /// The bridge's namespace, if it was started with one (bridge keys only).
    pub namespace: String,
    /// The window whose maps are published.
    pub window: String,
    /// Heat at or above this is 100 in the grid, and below it in proportion, so a grid
    /// value means the same from hour to hour.
    pub heat_ceiling: f64,
    /// The same for risk.
    pub risk_ceiling: f64,
    pub grid_hz: f64,
    pub people_hz: f64,
    /// The frame the grids and markers are in.
    pub frame_id: String,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Ros2Config {
            domain_id: 0,
            keys: "rmw_zenoh".into(),
            namespace: String::new(),
            window: "10s".into(),
            heat_ceiling: 80.0,
            risk_ceiling: 3.0,
            grid_hz: 1.0,
            people_hz: 2.0,
            frame_id: "map".into(),
        }
    }
}

impl SiteConfig {
    /// Parses `text` (the contents of `file`); a syntax or schema error names the line.
    pub fn parse(text: &str, file: &Path) -> Result<SiteConfig, SiteError> {
        toml::from_str::<SiteConfig>(text).map_err(|e| match e.span() {
            Some(span) => SiteError::At {
                file: file.to_path_buf(),
                line: crate::line_at(text, span.start),
                message: e.message().to_string(),
            },
            None => SiteError::Whole { file: file.to_path_buf(), message: e.message().to_string() },
        })
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    pub resolution_m: f64,
}

impl Default for GridConfig {
    fn default() -> Self {
        GridConfig { resolution_m: 0.1 }
    }
}

/// `[history]`: what the hub keeps over time. Statistics per minute, always; the heat and
/// risk grids summed over `grid_step_s`; everything older than `retention_days` dropped.
/// Aggregates only: never a detection, a position of one person or a track id.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistoryConfig {
    /// A whole number of minutes that divides a day (60, 300, 600, 900, 1800, 3600 ...).
    pub grid_step_s: u32,
    pub retention_days: u32,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        HistoryConfig { grid_step_s: 300, retention_days: 30 }
    }
}

impl HistoryConfig {
    /// Why the values cannot be used, if they cannot.
    pub fn problem(&self) -> Option<String> {
        let s = self.grid_step_s;
        if s < 60 || !s.is_multiple_of(60) || !86_400u32.is_multiple_of(s) {
            return Some(format!("history grid_step_s = {s} (want whole minutes that divide a day: 60, 300, 900 ...)"));
        }
        if self.retention_days == 0 {
            return Some("history retention_days = 0 (want 1 or more)".into());
        }
        None
    }
}

/// How the hub accumulates heat and risk, fuses sources, and judges input.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HubConfig {
    /// Finite windows besides `all`, in seconds, named `<n>s`.
    pub windows_s: Vec<u32>,
    /// How the `heatmap` family accumulates: `replot` (the robot paper's rule) or `dwell`.
    /// The soiling map that cleaning follows is always `dwell`.
    pub heatmap_mode: HeatMode,
    /// The re-plot rule counts a move to another cell only once the person is also this
    /// far from where they were last plotted (estimates jitter; 0 is the paper's rule).
    pub replot_min_move_m: f64,
    /// The re-plot rule follows each track's position low-passed with this time constant,
    /// so estimation noise on a still person is not taken for moves.
    pub replot_settle_s: f64,
    /// Personal-space kernel widths for a reference-size person (the paper's Fig. 7).
    pub sigma_head_m: f64,
    pub sigma_side_m: f64,
    pub sigma_rear_m: f64,
    /// Clamp of the eq. 3 size factor.
    pub size_factor_min: f64,
    pub size_factor_max: f64,
    /// Cross-source association gate and track lifetime: a moving track unseen for
    /// `track_max_age_s` is gone, a still one (seated, queueing) after `track_still_age_s`.
    pub fusion_gate_m: f64,
    pub track_max_age_s: f64,
    pub track_still_age_s: f64,
    /// The CCTV paper's distance violation, DBSCAN and risk factors.
    pub violation_m: f64,
    pub dbscan_eps_m: f64,
    pub dbscan_min_samples: usize,
    pub tau_dist: f64,
    pub tau_mask: f64,
    pub tau_pose: f64,
    pub risky_postures: Vec<String>,
    /// Risk KDE bandwidth: Scott's rule times this, clamped to [min, max].
    pub risk_bandwidth_scale: f64,
    pub risk_bandwidth_min_m: f64,
    pub risk_bandwidth_max_m: f64,
    /// A frame stamped this far ahead of its source's usual clock offset is refused.
    pub max_future_s: f64,
    /// A frame arriving this much later than its source's usual delay is refused.
    pub max_late_s: f64,
    /// Accept frames from sources not named in this file (off unless a site says so: the
    /// hub keeps clocks for at most 64 such sources, `state::MAX_OTHER_SOURCES`).
    pub accept_unknown_sources: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeatMode {
    /// A person is plotted when first seen and whenever they move to another cell.
    Replot,
    /// A person adds their kernel for every second present.
    Dwell,
}

impl Default for HubConfig {
    fn default() -> Self {
        HubConfig {
            windows_s: vec![1, 5, 10],
            heatmap_mode: HeatMode::Replot,
            replot_min_move_m: 0.3,
            replot_settle_s: 1.0,
            sigma_head_m: 2.0,
            sigma_side_m: 4.0 / 3.0,
            sigma_rear_m: 1.0,
            size_factor_min: 0.5,
            size_factor_max: 2.0,
            fusion_gate_m: 1.0,
            track_max_age_s: 2.0,
            track_still_age_s: 10.0,
            violation_m: 1.6,
            dbscan_eps_m: 1.0,
            dbscan_min_samples: 2,
            tau_dist: 1.0,
            tau_mask: 0.5,
            tau_pose: 0.5,
            risky_postures: vec!["sitting".into(), "lying".into()],
            risk_bandwidth_scale: 0.4,
            risk_bandwidth_min_m: 0.3,
            risk_bandwidth_max_m: 2.0,
            max_future_s: 5.0,
            max_late_s: 10.0,
            accept_unknown_sources: false,
        }
    }
}

/// An alert rule: a level over `raise` raises, below `clear` for `hold_s` clears.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlertRule {
    /// `heatmap` or `risk`.
    pub family: String,
    pub window: String,
    /// A zone id; without one, any 1 m hot spot of the whole map.
    #[serde(default)]
    pub zone: Option<String>,
    pub raise: f64,
    pub clear: f64,
    #[serde(default = "default_hold")]
    pub hold_s: f64,
}

fn default_hold() -> f64 {
    5.0
}

/// The dose model of cleaning.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CleaningConfig {
    /// Uniform per-cell spray time: the hottest cell gets this (robot paper: ~0.12 s).
    pub uniform_cell_s: f64,
    /// Spray rate, litres per second of spraying.
    pub spray_l_per_s: f64,
    /// Cells whose heat is below this fraction of the hottest are passed without spraying.
    pub min_heat_fraction: f64,
    /// Cells with less soiling than this (person-seconds under the unit-peak kernel) are
    /// not worth a visit yet.
    pub min_soil: f64,
    /// A plan holds at most about this many seconds of work, so cleaners re-plan often.
    pub max_plan_s: f64,
    /// A plan is a lease for this long; each progress report renews it.
    pub lease_s: f64,
    /// Seconds a cleaner's base takes to turn in place by 90 degrees (the dose model's
    /// turn cost).
    pub turn_s_per_90: f64,
    /// Which planner makes the hub's live plans.
    pub planner: PlannerKind,
    /// A new hot spot revises the live plans once the needy cells no plan holds need
    /// this many spray seconds together.
    pub replan_new_work_s: f64,
    /// The cleaning tool (`[cleaning.tool]`): a nozzle bar by default.
    pub tool: ToolConfig,
}

/// The cleaning tools a plan can be made for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
pub enum ToolProfile {
    /// A nozzle bar (`ToolConfig`'s fields): a swath cut into sections, each switched and
    /// metered on its own.
    #[serde(rename = "sprayer")]
    Sprayer,
    /// The robot paper's one-cell nozzle (the dose model of `[cleaning]` and the
    /// cleaner's base), on which its Table 1 is reproduced.
    #[serde(rename = "paper-table1")]
    PaperTable1,
}

/// A nozzle bar on a base (`[cleaning.tool]`). A cell's dose is the liquid that lands on
/// it: a section's flow over the section's width at the speed it passes, litres per
/// square metre (the sprayer makers' application rate, flow / (speed x width)). The
/// defaults and where their figures come from are in ARCHITECTURE.md.
#[derive(Debug, Clone, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ToolConfig {
    pub profile: ToolProfile,
    /// Width sprayed across the direction of travel, metres.
    pub swath_m: f64,
    /// Sections across the swath, equal widths, each switched and metered on its own
    /// (1: a single nozzle).
    pub sections: u32,
    /// Flow of one open section, litres per minute: [least, most] the metering holds.
    pub flow_lpm: [f64; 2],
    /// Top speed while spraying, and while driving with every section shut.
    pub spray_speed_mps: f64,
    pub drive_speed_mps: f64,
    pub accel_mps2: f64,
    /// In-place turn rate, degrees per second.
    pub turn_deg_per_s: f64,
    /// The dose the hottest cell needs (the uniform zig-zag gives it to every cell),
    /// millilitres per square metre.
    pub dose_ml_per_m2: f64,
}

impl Default for ToolConfig {
    fn default() -> Self {
        ToolConfig {
            profile: ToolProfile::Sprayer,
            swath_m: 0.6,
            sections: 3,
            flow_lpm: [0.05, 0.3],
            spray_speed_mps: 0.6,
            drive_speed_mps: 1.0,
            accel_mps2: 0.5,
            turn_deg_per_s: 60.0,
            dose_ml_per_m2: 50.0,
        }
    }
}

impl ToolConfig {
    /// What is wrong with the tool, if anything.
    pub fn problem(&self) -> Option<String> {
        let positive = [
            ("swath_m", self.swath_m),
            ("spray_speed_mps", self.spray_speed_mps),
            ("drive_speed_mps", self.drive_speed_mps),
            ("accel_mps2", self.accel_mps2),
            ("turn_deg_per_s", self.turn_deg_per_s),
            ("dose_ml_per_m2", self.dose_ml_per_m2),
            ("flow_lpm[1]", self.flow_lpm[1]),
        ];
        if let Some((name, v)) = positive.iter().find(|(_, v)| !(v.is_finite() && *v > 0.0)) {
            return Some(format!("[cleaning.tool] {name} = {v} (want a number above 0)"));
        }
        if !(1..=32).contains(&self.sections) {
            return Some(format!("[cleaning.tool] sections = {} (want 1-32)", self.sections));
        }
        let [lo, hi] = self.flow_lpm;
        if !(lo.is_finite() && lo >= 0.0 && lo <= hi) {
            return Some(format!("[cleaning.tool] flow_lpm = [{lo}, {hi}] (want 0 <= least <= most)"));
        }
        None
    }

    /// The nozzle bar a sprayer plan is made for: this tool, or the default bar when the
    /// site plans for `paper-table1` (the one-cell nozzle has no bar).
    pub fn bar(&self) -> ToolConfig {
        match self.profile {
            ToolProfile::Sprayer => self.clone(),
            ToolProfile::PaperTable1 => ToolConfig::default(),
        }
    }

    /// One section's width, metres.
    pub fn section_m(&self) -> f64 {
        self.swath_m / f64::from(self.sections)
    }
}

/// The cleaning planners (see the `planner` crate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlannerKind {
    /// Zig-zag over every floor cell at the uniform per-cell time.
    Uniform,
    /// The robot paper's dwell rule on the same zig-zag.
    Paper,
    /// At least the paper's dose, only where needed, in lanes ordered to save time.
    Proxemap,
}

impl Default for CleaningConfig {
    fn default() -> Self {
        CleaningConfig {
            uniform_cell_s: 0.12,
            spray_l_per_s: 0.00066,
            min_heat_fraction: 0.01,
            min_soil: 5.0,
            max_plan_s: 300.0,
            lease_s: 600.0,
            turn_s_per_90: 0.5,
            planner: PlannerKind::Proxemap,
            replan_new_work_s: 5.0,
            tool: ToolConfig::default(),
        }
    }
}

/// A fixed CCTV camera: pinhole intrinsics and its pose in the map.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub id: String,
    /// Optical centre, map frame, metres (z above the floor).
    pub pos_map_m: [f64; 3],
    /// Direction the optical axis points, radians CCW from map +x.
    pub yaw_rad: f64,
    /// Downward tilt of the optical axis, radians.
    pub pitch_rad: f64,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// `sim`, a video file, an image folder or an `rtsp://` URL.
    #[serde(default = "default_source")]
    pub source: String,
    /// The part of the floor this camera is meant to cover (map polygon).
    #[serde(default)]
    pub sees: Vec<[f64; 2]>,
}

/// A patrol robot with an RGB-D head camera.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub id: String,
    /// Start pose: x, y, yaw.
    pub start: [f64; 3],
    #[serde(default = "default_robot_speed")]
    pub max_speed_mps: f64,
    #[serde(default = "default_accel")]
    pub accel_mps2: f64,
    /// Head camera height above the floor.
    #[serde(default = "default_head_height")]
    pub camera_height_m: f64,
    #[serde(default = "default_hfov")]
    pub hfov_rad: f64,
    /// Depth camera's useful range; sets the patrol's lane spacing.
    #[serde(default = "default_range")]
    pub range_m: f64,
    #[serde(default = "default_fps")]
    pub fps: f64,
}

/// A cleaning robot.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CleanerConfig {
    pub id: String,
    pub start: [f64; 2],
    #[serde(default = "default_cleaner_speed")]
    pub max_speed_mps: f64,
    #[serde(default = "default_accel")]
    pub accel_mps2: f64,
}

/// A floor area an operator cares about.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZoneConfig {
    pub id: String,
    pub polygon: Vec<[f64; 2]>,
}

/// `[[lines]]`: a counting line from `a` to `b`. A fused track crossing it along `inward`
/// (a vector pointing inside) is an entry, against it an exit; each crossing once.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineConfig {
    pub id: String,
    pub a: [f64; 2],
    pub b: [f64; 2],
    pub inward: [f64; 2],
}

impl LineConfig {
    fn unit_normal(&self) -> Option<[f64; 2]> {
        let (dx, dy) = (self.b[0] - self.a[0], self.b[1] - self.a[1]);
        let len = dx.hypot(dy);
        if len.is_nan() || len <= 1e-6 {
            return None;
        }
        // The normal on the `inward` side.
        let n = [-dy / len, dx / len];
        let dot = n[0] * self.inward[0] + n[1] * self.inward[1];
        if dot.is_nan() || dot.abs() <= 1e-9 {
            return None;
        }
        Some(if dot > 0.0 { n } else { [-n[0], -n[1]] })
    }

    /// Signed distance of `p` from the line, metres, positive inside; `None` for a line of
    /// no length or an `inward` along it (refused by the site file's checks).
    pub fn side(&self, p: [f64; 2]) -> Option<f64> {
        let n = self.unit_normal()?;
        Some((p[0] - self.a[0]) * n[0] + (p[1] - self.a[1]) * n[1])
    }

    /// Whether `p` projects onto the segment, `margin_m` past its ends allowed.
    pub fn spans(&self, p: [f64; 2], margin_m: f64) -> bool {
        let (dx, dy) = (self.b[0] - self.a[0], self.b[1] - self.a[1]);
        let len = dx.hypot(dy);
        if len.is_nan() || len <= 1e-6 {
            return false;
        }
        let t = ((p[0] - self.a[0]) * dx + (p[1] - self.a[1]) * dy) / len;
        (-margin_m..=len + margin_m).contains(&t)
    }

    /// Which way the straight step from `q` to `p` crosses the line, if it crosses it
    /// within `margin_m` of the segment: `1` inward (an entry), `-1` outward (an exit).
    /// A point on the line is inside.
    pub fn crossed(&self, q: [f64; 2], p: [f64; 2], margin_m: f64) -> Option<i8> {
        let (dq, dp) = (self.side(q)?, self.side(p)?);
        let dir: i8 = match (dq >= 0.0, dp >= 0.0) {
            (false, true) => 1,
            (true, false) => -1,
            _ => return None,
        };
        let f = dq / (dq - dp);
        self.spans([q[0] + f * (p[0] - q[0]), q[1] + f * (p[1] - q[1])], margin_m).then_some(dir)
    }

    /// Why the line cannot count, if it cannot.
    pub fn problem(&self) -> Option<String> {
        let finite = self.a.iter().chain(&self.b).chain(&self.inward).all(|v| v.is_finite());
        if !finite || self.unit_normal().is_none() {
            return Some(format!(
                "line `{}`: a and b must be two distinct points and inward must point across the line",
                self.id
            ));
        }
        None
    }
}

/// A seat: where a person sits and the way they face.
#[derive(Debug, Clone, Copy, Deserialize)]
pub struct Seat(pub f64, pub f64, pub f64);

/// What the crowd simulator needs to know about the site.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub seed: u64,
    /// People arriving per minute.
    pub arrivals_per_min: f64,
    /// Where people enter and leave.
    pub entrances: Vec<[f64; 2]>,
    /// Service points in front of stall counters; queues grow away from the counter.
    pub stalls: Vec<[f64; 2]>,
    /// Unit vector pointing from each stall's service point down its queue.
    pub queue_dir: [f64; 2],
    pub seats: Vec<Seat>,
    /// Mean minutes a seated person stays.
    pub sit_min: f64,
    /// Share of people wearing a mask.
    pub mask_share: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            arrivals_per_min: 12.0,
            entrances: Vec::new(),
            stalls: Vec::new(),
            queue_dir: [0.0, -1.0],
            seats: Vec::new(),
            sit_min: 4.0,
            mask_share: 0.5,
        }
    }
}

fn default_fps() -> f64 {
    10.0
}
fn default_source() -> String {
    "sim".to_string()
}
fn default_robot_speed() -> f64 {
    0.4
}
fn default_cleaner_speed() -> f64 {
    0.5
}
fn default_accel() -> f64 {
    0.5
}
fn default_head_height() -> f64 {
    1.0
}
fn default_hfov() -> f64 {
    1.01
}
fn default_range() -> f64 {
    4.0
}

impl ZoneConfig {
    /// Even-odd point-in-polygon test.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        point_in_polygon(&self.polygon, x, y)
    }
}

/// Even-odd point-in-polygon test over map-frame corners.
pub fn point_in_polygon(poly: &[[f64; 2]], x: f64, y: f64) -> bool {
    let mut inside = false;
    let n = poly.len();
    for k in 0..n {
        let [xi, yi] = poly[k];
        let [xj, yj] = poly[(k + n - 1) % n];
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
    }
    inside
}
