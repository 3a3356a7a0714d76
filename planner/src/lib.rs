//! planner: cleaning plans over the heat grid. A dose model turns heat into spray
//! seconds; three planners (`uniform`, `paper`, `proxemap`) lay out steps over the same
//! heat; one simulator costs every plan the same way; `split` shares the work among
//! cleaners. Pure and deterministic: no I/O, no clocks, no randomness but seeded.
//!
//! The dose semantics, which every planner and the simulator share:
//! - a cell's dose is the time its valve is open over it; `Step::dwell_s` is the dose a
//!   sprayed step delivers, and liquid is the spray rate times the sum of the doses;
//! - the robot stays over a sprayed cell at least its dwell: its `speed_mps` is at most
//!   cell / dwell (the robot paper's adaptive velocity), and where a stop leaves the
//!   crossing short it stands and sprays the rest;
//! - the valve is closed in transit and over cells passed without spraying.
//!
//! Every move of a plan is a straight line between consecutive steps (the first from
//! the start) and lies on free floor cells: lanes step between adjacent cells and
//! anything else is a transit routed around obstacles (see [`Floor::route`]).

mod bench;
mod compare;
mod dose;
mod floor;
mod graph;
mod heat;
mod improve;
mod lanes;
mod order;
mod plans;
mod route;
mod sim;
mod split;
mod swath;
mod swath_compare;
mod swath_live;

#[cfg(test)]
mod swath_tests;
#[cfg(test)]
mod tests;

pub use bench::{bench, extra_starts, BenchReport, BenchRow, Saving, SplitReport};
pub use compare::{compare, dose_by_cell, Comparison, Costed};
pub use dose::DoseModel;
pub use floor::{Floor, RouteKind, RouteStats, SNAP_RADIUS_M};
pub use heat::{demand, heat_fraction, heat_from_json, synthetic_heat};
pub use plans::{
    paper, paper_valved, proxemap, proxemap_for, proxemap_variant, uniform, Lanes, Order, Plan, Variant, VARIANTS,
};
pub use sim::{simulate, PlanCost, Simulation, Step};
pub use split::{split, Cleaner, Split};
pub use swath::{
    lower_bound_s, min_dose_ratio, swath_need, swath_plan, swath_split, swath_split_within, uncovered, LaneAxis, Pass,
    Station, SwathCost, SwathPlan, SwathPlanner, GAP_SPLIT_M,
};
pub use swath_compare::{swath_compare, SwathComparison, SwathCosted, SwathShare};
pub use swath_live::{swath_wire, WirePlan};

/// Why no plan could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("heat has {got} cells, the grid has {want}")]
    HeatSize { got: usize, want: usize },
    #[error("heat cell {index} is {value}, not a finite non-negative number")]
    BadHeat { index: usize, value: f64 },
    #[error("heatmap JSON: {0}")]
    HeatJson(String),
    #[error("dose model: {name} = {value} is out of range")]
    BadModel { name: &'static str, value: f64 },
    #[error("{0}")]
    BadTool(String),
    #[error("start ({x:.2}, {y:.2}) is more than {SNAP_RADIUS_M} m from the floor")]
    StartOffFloor { x: f64, y: f64 },
    #[error("no route to cell {cell:?}")]
    Unreachable { cell: [u32; 2] },
    #[error("no proxemap variant is configured")]
    NoVariant,
}
