//! The hub's maps and people out to ROS 2, when the site has a `[ros2]` section: RViz2,
//! Foxglove and Nav2 on the robots' Zenoh network see them as ROS 2 topics.
//!
//! - `/proxemap/heatmap` and `/proxemap/risk`: `nav_msgs/OccupancyGrid` of the configured
//!   window, frame `map`, the site grid's origin and resolution, each cell 0-100 against
//!   a fixed ceiling (so 50 means the same from hour to hour), transient-local (a late
//!   subscriber gets the last grid), `grid_hz`.
//! - `/proxemap/people`: `visualization_msgs/MarkerArray`, one cylinder per fused person
//!   (an arrow for facing where known) after a DELETEALL, `people_hz`.
//!
//! On rmw_zenoh keys the hub is the ROS 2 node `/proxemap_hub` with graph tokens for its
//! publishers, so `ros2 topic list` shows them.

use std::time::Duration;

use node::Health;
use ros2::msg::{
    ColorRgba, Header, MapMetaData, Marker, MarkerArray, OccupancyGrid, Point, Pose, Quaternion, Time, Vector3,
};
use ros2::{types, Mapping, Qos};
use site::Ros2Config;

use crate::hub::{lock, Shared};
use crate::state::Family;

pub const HEATMAP_TOPIC: &str = "/proxemap/heatmap";
pub const RISK_TOPIC: &str = "/proxemap/risk";
pub const PEOPLE_TOPIC: &str = "/proxemap/people";
/// The ROS 2 node name of the hub.
pub const NODE_NAME: &str = "proxemap_hub";

/// A heat value as an occupancy: 0-100 in proportion to `ceiling`, 100 at or above it.
pub fn occupancy(value: f32, ceiling: f64) -> i8 {
    let v = (f64::from(value) / ceiling * 100.0).round();
    if v.is_nan() {
        0
    } else {
        v.clamp(0.0, 100.0) as i8
    }
}

/// One hub map as an occupancy grid.
pub fn grid(map: &proto::Heatmap, ceiling: f64, frame_id: &str) -> OccupancyGrid {
    let stamp = Time::from_ns(map.stamp_ns);
    OccupancyGrid {
        header: Header { stamp, frame_id: frame_id.to_string() },
        info: MapMetaData {
            map_load_time: stamp,
            resolution: map.resolution_m as f32,
            width: map.width,
            height: map.height,
            origin: Pose {
                position: Point { x: map.origin_m[0], y: map.origin_m[1], z: 0.0 },
                orientation: Quaternion::default(),
            },
        },
        data: map.cells.iter().map(|&c| occupancy(c, ceiling)).collect(),
    }
}

/// The fused people as markers: a DELETEALL (people who left go with it), then per person
/// a cylinder of a person's size and, where facing is known, an arrow along it.
pub fn people(tracks: &proto::Tracks, frame_id: &str) -> MarkerArray {
    let header = Header { stamp: Time::from_ns(tracks.stamp_ns), frame_id: frame_id.to_string() };
    let mut markers =
        vec![Marker { header: header.clone(), ns: "people".into(), action: Marker::DELETEALL, ..Default::default() }];
    for t in &tracks.tracks {
        let at = Point { x: f64::from(t.pos_map_m[0]), y: f64::from(t.pos_map_m[1]), z: 0.85 };
        let id = (t.id % i32::MAX as u64) as i32;
        markers.push(Marker {
            header: header.clone(),
            ns: "people".into(),
            id,
            kind: Marker::CYLINDER,
            action: Marker::ADD,
            pose: Pose { position: at, orientation: Quaternion::default() },
            scale: Vector3 { x: 0.5, y: 0.5, z: 1.7 },
            color: ColorRgba { r: 0.9, g: 0.3, b: 0.1, a: 0.8 },
            ..Default::default()
        });
        if t.facing_conf > 0.0 {
            markers.push(Marker {
                header: header.clone(),
                ns: "facing".into(),
                id,
                kind: Marker::ARROW,
                action: Marker::ADD,
                pose: Pose {
                    position: Point { z: 1.2, ..at },
                    orientation: Quaternion::from_yaw(f64::from(t.facing_rad)),
                },
                scale: Vector3 { x: 0.6, y: 0.1, z: 0.1 },
                color: ColorRgba { r: 1.0, g: 1.0, b: 1.0, a: 0.9 },
                ..Default::default()
            });
        }
    }
    MarkerArray { markers }
}

/// Starts publishing if the site has `[ros2]`; the task runs until aborted.
pub(crate) async fn spawn(
    session: &zenoh::Session,
    config: Option<&Ros2Config>,
    hub: Shared,
    health: std::sync::Arc<Health>,
) -> anyhow::Result<Option<tokio::task::JoinHandle<()>>> {
    let Some(c) = config.cloned() else { return Ok(None) };
    let mapping = Mapping::parse(&c.keys, c.domain_id, Some(&c.namespace))?;
    let node = match mapping.domain_id() {
        Some(domain) => Some(ros2::Node::declare(session, domain, "", NODE_NAME).await?),
        None => None,
    };
    let n = node.as_ref();
    let heat =
        ros2::Publisher::declare(session, &mapping, n, HEATMAP_TOPIC, types::OCCUPANCY_GRID, Qos::LATCHED).await?;
    let risk = ros2::Publisher::declare(session, &mapping, n, RISK_TOPIC, types::OCCUPANCY_GRID, Qos::LATCHED).await?;
    let marks = ros2::Publisher::declare(session, &mapping, n, PEOPLE_TOPIC, types::MARKER_ARRAY, Qos::STREAM).await?;
    tracing::info!(keys = %c.keys, domain = c.domain_id, risk = %risk.key(), window = %c.window, "Publishing maps to ROS 2");
    Ok(Some(tokio::spawn(async move {
        let _node = node;
        let mut grids = tokio::time::interval(Duration::from_secs_f64(1.0 / c.grid_hz));
        let mut marks_tick = tokio::time::interval(Duration::from_secs_f64(1.0 / c.people_hz));
        loop {
            tokio::select! {
                _ = grids.tick() => {
                    let (h, r) = {
                        let h = lock(&hub);
                        (h.state.map(Family::Heat, &c.window), h.state.map(Family::Risk, &c.window))
                    };
                    for (publisher, map, ceiling) in [(&heat, h, c.heat_ceiling), (&risk, r, c.risk_ceiling)] {
                        let Some(map) = map else { continue };
                        match publisher.put(&grid(&map, ceiling, &c.frame_id), map.stamp_ns).await {
                            Ok(()) => health.add("ros2_grids_out", 1),
                            Err(error) => tracing::warn!(%error, "ROS 2 grid not published"),
                        }
                    }
                }
                _ = marks_tick.tick() => {
                    let tracks = lock(&hub).state.tracks();
                    match marks.put(&people(&tracks, &c.frame_id), tracks.stamp_ns).await {
                        Ok(()) => health.add("ros2_markers_out", 1),
                        Err(error) => tracing::warn!(%error, "ROS 2 markers not published"),
                    }
                }
            }
        }
    })))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_scales_to_0_100_against_the_ceiling() {
        assert_eq!(occupancy(0.0, 4.0), 0);
        assert_eq!(occupancy(1.0, 4.0), 25);
        assert_eq!(occupancy(4.0, 4.0), 100);
        assert_eq!(occupancy(400.0, 4.0), 100);
        assert_eq!(occupancy(-1.0, 4.0), 0);
        assert_eq!(occupancy(f32::NAN, 4.0), 0);
    }

    #[test]
    fn a_grid_keeps_the_maps_layout_and_round_trips_through_cdr() {
        let map = proto::Heatmap {
            version: proto::VERSION,
            window: "10s".into(),
            stamp_ns: 1_700_000_000_500_000_000,
            origin_m: [-1.0, 2.0],
            resolution_m: 0.1,
            width: 3,
            height: 2,
            cells: vec![0.0, 1.0, 2.0, 3.0, 4.0, 8.0],
        };
        let g = grid(&map, 4.0, "map");
        assert_eq!(g.data, [0, 25, 50, 75, 100, 100]);
        assert_eq!((g.info.width, g.info.height, g.info.origin.position.x), (3, 2, -1.0));
        assert_eq!(g.header.stamp, Time { sec: 1_700_000_000, nanosec: 500_000_000 });
        assert_eq!(ros2::decode::<OccupancyGrid>(&ros2::encode(&g)), Ok(g));
    }
}
