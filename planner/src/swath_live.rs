//! A nozzle-bar plan as the wire carries it (`proto::CleaningPlan` with a `tool`): the
//! path of the base's centre (each pass's approach waypoints, then its stations) and the
//! cells it cleans, each with the litres that must land on it.

use site::ToolConfig;

use crate::floor::Floor;
use crate::swath::SwathPlan;

/// A share of a dose that still counts as the whole (rounding in the planner's sums).
const FULL: f64 = 1.0 - 1e-6;

/// [`SwathPlan`] on the wire's terms.
#[derive(Debug, Clone, PartialEq)]
pub struct WirePlan {
    pub steps: Vec<proto::PlanStep>,
    pub tool: proto::PlanTool,
    /// The cells the plan gives their whole need (grid index), and the litres each needs.
    pub targets: Vec<(usize, f64)>,
    /// The plan's own costing, seconds.
    pub time_s: f64,
}

impl WirePlan {
    /// The targets as the wire carries them.
    pub fn proto_targets(&self, floor: &Floor) -> Vec<proto::PlanTarget> {
        let w = floor.grid().width as usize;
        self.targets
            .iter()
            .map(|&(k, l)| proto::PlanTarget { cell: [(k % w) as u32, (k / w) as u32], need_l: l as f32 })
            .collect()
    }
}

/// The wire form of `plan`, made for `tool` against `need` (litres per square metre, from
/// `swath_need`). A step sprays (`dwell_s` > 0, its crossing time) where any section is
/// open; approach waypoints are driven at the driving speed with the bar shut; each pass
/// runs edge to edge of its cells. The
/// targets are the needy cells the plan's own dose reaches in full, in grid order.
pub fn swath_wire(floor: &Floor, tool: &ToolConfig, need: &[f64], plan: &SwathPlan) -> WirePlan {
    let g = floor.grid();
    let cell_of = |p: [f64; 2]| {
        let (i, j) = g.cell_of(p[0], p[1]).unwrap_or((0, 0));
        [i, j]
    };
    let step = |p: [f64; 2], dwell_s: f64, speed: f64| proto::PlanStep {
        cell: cell_of(p),
        pos_map_m: [p[0] as f32, p[1] as f32],
        dwell_s: dwell_s as f32,
        speed_mps: speed as f32,
    };
    let drive = tool.drive_speed_mps.max(tool.spray_speed_mps);
    let mut steps = Vec::new();
    let half = g.resolution_m / 2.0;
    for pass in &plan.passes {
        let (Some(first), Some(last)) = (pass.stations.first(), pass.stations.last()) else { continue };
        steps.extend(pass.approach.iter().map(|&p| step(p, 0.0, drive)));
        // A station is the crossing of its cell: the path runs from the first cell's
        // near edge to the last one's far edge, so the bar sweeps every cell whole.
        let h = pass.heading;
        steps.push(step([first.pos_m[0] - h[0] * half, first.pos_m[1] - h[1] * half], 0.0, first.speed_mps));
        let sprays = |st: &crate::swath::Station| if st.flow_lpm.iter().any(|q| *q > 0.0) { st.time_s } else { 0.0 };
        for st in &pass.stations {
            steps.push(step(st.pos_m, sprays(st), st.speed_mps));
        }
        steps.push(step([last.pos_m[0] + h[0] * half, last.pos_m[1] + h[1] * half], sprays(last), last.speed_mps));
    }
    let area = g.resolution_m * g.resolution_m;
    let targets = (0..need.len())
        .filter(|&k| need[k] > 0.0 && plan.dose[k] >= need[k] * FULL)
        .map(|k| (k, need[k] * area))
        .collect();
    WirePlan {
        steps,
        tool: proto::PlanTool {
            swath_m: tool.swath_m as f32,
            sections: tool.sections,
            flow_lpm: [tool.flow_lpm[0] as f32, tool.flow_lpm[1] as f32],
        },
        targets,
        time_s: plan.cost.time_s,
    }
}
