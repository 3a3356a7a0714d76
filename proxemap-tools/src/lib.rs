//! proxemap-tools: what measures and attacks a Proxemap deployment, kept out of the
//! deployed binaries (`fusion-hub`, `edge-camera`, `robot-agent`, `cleaner-agent`,
//! `proxemap-router` link none of it). The `proxemap-tools` command runs each.

pub mod floor_bench;
pub mod fuzz;
pub mod head_office_bench;
pub mod history_bench;
pub mod hostile;
pub mod hub_bench;
pub mod load_bench;
pub mod ros2_bench;
pub mod soak;
pub mod table1;
