//! Range checks that run after every decode, so that no process sees a NaN, a negative
//! size or a confidence outside 0..1.

use crate::codec::{DecodeError, Limits};
use crate::msg::*;
use crate::VERSION;

/// A decoded message checks its own values against `Limits`.
pub trait Validate {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError>;
}

fn version(v: u16) -> Result<(), DecodeError> {
    if v == VERSION {
        Ok(())
    } else {
        Err(DecodeError::Version(v))
    }
}

fn finite(field: &'static str, v: f64) -> Result<f64, DecodeError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(DecodeError::NonFinite(field))
    }
}

fn range(field: &'static str, v: f64, lo: f64, hi: f64) -> Result<(), DecodeError> {
    let v = finite(field, v)?;
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(DecodeError::OutOfRange { field, value: v })
    }
}

fn position(field: &'static str, p: [f32; 2], limits: &Limits) -> Result<(), DecodeError> {
    let m = f64::from(limits.max_abs_pos_m);
    range(field, f64::from(p[0]), -m, m)?;
    range(field, f64::from(p[1]), -m, m)
}

fn count(field: &'static str, len: usize, max: usize) -> Result<(), DecodeError> {
    if len <= max {
        Ok(())
    } else {
        Err(DecodeError::TooMany { field, len, max })
    }
}

/// An id is one key-expression chunk: 1..=64 of `[A-Za-z0-9_.-]`, so that it can never
/// widen or escape the key it is put into.
pub fn valid_id(id: &str) -> bool {
    !id.is_empty() && id.len() <= 64 && id.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

fn id(field: &'static str, s: &str) -> Result<(), DecodeError> {
    if valid_id(s) {
        Ok(())
    } else {
        Err(DecodeError::BadId(field))
    }
}

fn text(field: &'static str, s: &str, max: usize) -> Result<(), DecodeError> {
    count(field, s.len(), max)
}

fn pose(p: &Pose2, limits: &Limits) -> Result<(), DecodeError> {
    position("pose.pos_map_m", p.pos_map_m, limits)?;
    range("pose.yaw_rad", f64::from(p.yaw_rad), -10.0, 10.0)
}

fn size(field: &'static str, v: Option<f32>, hi: f64) -> Result<(), DecodeError> {
    match v {
        Some(v) => range(field, f64::from(v), 0.0, hi),
        None => Ok(()),
    }
}

impl Validate for Person {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        position("people.pos_map_m", self.pos_map_m, limits)?;
        range("people.facing_rad", f64::from(self.facing_rad), -10.0, 10.0)?;
        range("people.facing_conf", f64::from(self.facing_conf), 0.0, 1.0)?;
        size("people.height_m", self.height_m, 3.0)?;
        size("people.shoulder_m", self.shoulder_m, 1.5)?;
        size("people.hip_m", self.hip_m, 1.5)?;
        range("people.conf", f64::from(self.conf), 0.0, 1.0)
    }
}

impl Validate for DetectionFrame {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("source.id", &self.source.id)?;
        if let Some(p) = &self.robot_pose {
            pose(p, limits)?;
        }
        count("people", self.people.len(), limits.max_people)?;
        self.people.iter().try_for_each(|p| p.validate(limits))
    }
}

impl Validate for Alert {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        text("raised_by", &self.raised_by, 128)?;
        if let Some(z) = &self.zone {
            text("zone", z, 128)?;
        }
        position("pos_map_m", self.pos_map_m, limits)?;
        finite("level", f64::from(self.level))?;
        finite("threshold", f64::from(self.threshold))?;
        text("window", &self.window, 32)?;
        text("message", &self.message, 4096)?;
        text("family", &self.family, 32)?;
        count("people", self.people.len(), limits.max_people)
    }
}

impl Validate for Heatmap {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        finite("origin_m", self.origin_m[0])?;
        finite("origin_m", self.origin_m[1])?;
        range("resolution_m", self.resolution_m, 1e-3, 100.0)?;
        let n = self.width as usize * self.height as usize;
        count("cells", n, limits.max_cells)?;
        if self.cells.len() != n {
            return Err(DecodeError::Inconsistent(
                "cells",
                format!("{} cells for a {}x{} grid", self.cells.len(), self.width, self.height),
            ));
        }
        self.cells.iter().try_for_each(|c| finite("cells", f64::from(*c)).map(|_| ()))
    }
}

impl Validate for Stats {
    fn validate(&self, _limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        finite("people_mean", f64::from(self.people_mean))?;
        finite("groups_mean", f64::from(self.groups_mean))?;
        finite("violations_mean", f64::from(self.violations_mean))?;
        for v in [self.mask_share.masked, self.mask_share.unmasked, self.mask_share.unknown] {
            range("mask_share", f64::from(v), 0.0, 1.0)?;
        }
        for v in self.posture_share.values() {
            range("posture_share", f64::from(*v), 0.0, 1.0)?;
        }
        for g in &self.groups_now {
            finite("groups_now.centroid_m", f64::from(g.centroid_m[0]))?;
            finite("groups_now.centroid_m", f64::from(g.centroid_m[1]))?;
        }
        self.zones.iter().try_for_each(|z| {
            finite("zones.heat", f64::from(z.heat))?;
            finite("zones.dwell_median_s", f64::from(z.dwell_median_s))?;
            finite("zones.dwell_p90_s", f64::from(z.dwell_p90_s))?;
            finite("zones.people_mean", f64::from(z.people_mean)).map(|_| ())
        })
    }
}

impl Validate for Tracks {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        count("tracks", self.tracks.len(), limits.max_cells)?;
        self.tracks.iter().try_for_each(|t| {
            position("tracks.pos_map_m", t.pos_map_m, limits)?;
            range("tracks.facing_conf", f64::from(t.facing_conf), 0.0, 1.0)?;
            t.sources.iter().try_for_each(|s| id("tracks.sources", &s.id))
        })
    }
}

impl Validate for PlanRequest {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("cleaner", &self.cleaner)?;
        match self.pos_map_m {
            Some(p) => position("pos_map_m", p, limits),
            None => Ok(()),
        }
    }
}

impl Validate for CleaningPlan {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("cleaner", &self.cleaner)?;
        range("resolution_m", self.resolution_m, 1e-3, 100.0)?;
        count("steps", self.steps.len(), limits.max_cells)?;
        self.steps.iter().try_for_each(|s| {
            position("steps.pos_map_m", s.pos_map_m, limits)?;
            range("steps.dwell_s", f64::from(s.dwell_s), 0.0, 3600.0)?;
            range("steps.speed_mps", f64::from(s.speed_mps), 0.0, 10.0)
        })?;
        count("targets", self.targets.len(), limits.max_cells)?;
        self.targets.iter().try_for_each(|t| range("targets.need_l", f64::from(t.need_l), 0.0, 1e3))?;
        match self.tool {
            Some(t) => {
                range("tool.swath_m", f64::from(t.swath_m), 1e-3, 100.0)?;
                range("tool.sections", f64::from(t.sections), 1.0, 32.0)?;
                range("tool.flow_lpm[1]", f64::from(t.flow_lpm[1]), 1e-6, 1e3)?;
                range("tool.flow_lpm[0]", f64::from(t.flow_lpm[0]), 0.0, f64::from(t.flow_lpm[1]))
            }
            None if !self.targets.is_empty() => {
                Err(DecodeError::Inconsistent("targets", "targets without a tool".to_string()))
            }
            None => Ok(()),
        }
    }
}

impl Validate for Progress {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("cleaner", &self.cleaner)?;
        position("pos_map_m", self.pos_map_m, limits)?;
        range("litres_used", f64::from(self.litres_used), 0.0, 1e6)?;
        range("elapsed_s", f64::from(self.elapsed_s), 0.0, 1e9)?;
        count("cells_done_new", self.cells_done_new.len(), limits.max_cells)?;
        if self.cells_done > self.cells_total {
            return Err(DecodeError::Inconsistent(
                "cells_done",
                format!("{} done of {}", self.cells_done, self.cells_total),
            ));
        }
        Ok(())
    }
}

impl Validate for RobotPose {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("robot", &self.robot)?;
        pose(&self.pose, limits)?;
        range("speed_mps", f64::from(self.speed_mps), -10.0, 10.0)
    }
}

impl Validate for Health {
    fn validate(&self, _limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        text("process", &self.process, 128)?;
        finite("uptime_s", self.uptime_s)?;
        Ok(())
    }
}

fn minute(m: &MinuteStats) -> Result<(), DecodeError> {
    finite("minutes.people_mean", f64::from(m.people_mean))?;
    finite("minutes.groups_mean", f64::from(m.groups_mean))?;
    finite("minutes.violations_mean", f64::from(m.violations_mean))?;
    for v in [m.mask_share.masked, m.mask_share.unmasked, m.mask_share.unknown] {
        range("minutes.mask_share", f64::from(v), 0.0, 1.0)?;
    }
    for v in m.posture_share.values() {
        range("minutes.posture_share", f64::from(*v), 0.0, 1.0)?;
    }
    m.zones.iter().try_for_each(|z| finite("minutes.zones.people_mean", f64::from(z.people_mean)).map(|_| ()))
}

/// Most parts one history record may carry, zones or lines one minute may name, and
/// visits one zone may list in a minute.
const MAX_HISTORY_PARTS: usize = 4096;
const MAX_HISTORY_COLUMNS: usize = 256;
const MAX_HISTORY_DWELL: usize = 100_000;

fn columns<T>(field: &'static str, v: &[T], names: usize) -> Result<(), DecodeError> {
    if v.len() <= names {
        Ok(())
    } else {
        Err(DecodeError::Inconsistent(field, format!("{} columns for {names} names", v.len())))
    }
}

fn history_part(p: &HistoryPart, r: &HistoryRecord) -> Result<(), DecodeError> {
    match p {
        HistoryPart::Minute { start_s, zones, lines, sums } => {
            if start_s % 60 != 0 {
                return Err(DecodeError::Inconsistent("parts.start_s", format!("{start_s} is not a minute's start")));
            }
            range("parts.seconds", f64::from(sums.seconds), 0.0, 60.0)?;
            count("parts.zones", zones.len(), MAX_HISTORY_COLUMNS)?;
            count("parts.lines", lines.len(), MAX_HISTORY_COLUMNS)?;
            zones.iter().chain(lines).try_for_each(|n| text("parts.zones", n, 128))?;
            columns("parts.sums.zone_sum", &sums.zone_sum, zones.len())?;
            columns("parts.sums.zone_peak", &sums.zone_peak, zones.len())?;
            columns("parts.sums.zone_dwell", &sums.zone_dwell, zones.len())?;
            columns("parts.sums.line_in", &sums.line_in, lines.len())?;
            columns("parts.sums.line_out", &sums.line_out, lines.len())?;
            sums.zone_dwell.iter().try_for_each(|d| count("parts.sums.zone_dwell", d.len(), MAX_HISTORY_DWELL))
        }
        HistoryPart::Grid { family, start_s, seconds, cells } => {
            if !matches!(family.as_str(), "heatmap" | "risk") {
                return Err(DecodeError::Inconsistent("parts.family", format!("{family:?} is not heatmap or risk")));
            }
            if start_s % u64::from(r.step_s) != 0 {
                return Err(DecodeError::Inconsistent(
                    "parts.start_s",
                    format!("{start_s} is not the start of a {} s step", r.step_s),
                ));
            }
            range("parts.seconds", f64::from(*seconds), 0.0, f64::from(r.step_s))?;
            let n = r.width as usize * r.height as usize;
            if cells.len() != n {
                return Err(DecodeError::Inconsistent(
                    "parts.cells",
                    format!("{} cells for a {}x{} grid", cells.len(), r.width, r.height),
                ));
            }
            cells.iter().try_for_each(|c| range("parts.cells", f64::from(*c), 0.0, f64::from(f32::MAX)))
        }
    }
}

impl Validate for HistoryRecord {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("site", &self.site)?;
        range("step_s", f64::from(self.step_s), 1.0, 86_400.0)?;
        finite("origin_m", self.origin_m[0])?;
        finite("origin_m", self.origin_m[1])?;
        range("resolution_m", self.resolution_m, 1e-3, 100.0)?;
        count("cells", self.width as usize * self.height as usize, limits.max_cells)?;
        count("parts", self.parts.len(), MAX_HISTORY_PARTS)?;
        self.parts.iter().try_for_each(|p| history_part(p, self))
    }
}

impl Validate for StatsHistory {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("site", &self.site)?;
        count("minutes", self.minutes.len(), limits.max_cells)?;
        self.minutes.iter().try_for_each(minute)
    }
}

impl Validate for ZonesHistory {
    fn validate(&self, limits: &Limits) -> Result<(), DecodeError> {
        version(self.version)?;
        id("site", &self.site)?;
        count("zones", self.zones.len(), limits.max_cells)?;
        self.zones.iter().try_for_each(|z| {
            finite("zones.people_mean", f64::from(z.people_mean))?;
            count("zones.minutes", z.minutes.len(), limits.max_cells)?;
            z.minutes.iter().try_for_each(|p| finite("zones.minutes.people_mean", f64::from(p.people_mean)).map(|_| ()))
        })
    }
}
