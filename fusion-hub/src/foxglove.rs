//! Foxglove's well-known schemas in their JSON encoding, and the conversions from the
//! hub's messages. The schemas themselves (and `stamp`, `base64`) live in
//! the `foxglove-json` crate, shared with robot-agent's RGB-D recordings.

use proto::{Alert, AlertState, CleaningPlan, Heatmap, Tracks};
use serde_json::{json, Value};

pub use foxglove_json::{base64, schema, stamp, FRAME_TRANSFORM, GRID, LOG, MAP_FRAME, POSE_IN_FRAME, SCENE_UPDATE};

/// A pose in the map plane at height `z`, turned `yaw_rad` about +z.
pub fn planar_pose(x: f64, y: f64, z: f64, yaw_rad: f64) -> Value {
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": yaw(yaw_rad)})
}

fn yaw(rad: f64) -> Value {
    json!({"x": 0.0, "y": 0.0, "z": (rad / 2.0).sin(), "w": (rad / 2.0).cos()})
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

/// An entity with every primitive list present (Foxglove's JSON reader wants them all).
fn entity(id: String, ns: u64, lifetime_ns: u64) -> Value {
    json!({
        "timestamp": stamp(ns), "frame_id": MAP_FRAME, "id": id,
        "lifetime": {"sec": lifetime_ns / 1_000_000_000, "nsec": lifetime_ns % 1_000_000_000},
        "frame_locked": false, "metadata": [], "arrows": [], "cubes": [], "spheres": [],
        "cylinders": [], "lines": [], "triangles": [], "texts": [], "models": [],
    })
}

/// The hub's fused people as a scene: a sphere each (orange when unmasked), an arrow
/// along the facing when it is known, and the track id as a label. The update first
/// deletes every earlier entity, so people who left disappear.
pub fn people(tracks: &Tracks) -> Value {
    let ns = tracks.stamp_ns;
    let entities: Vec<Value> = tracks
        .tracks
        .iter()
        .map(|t| {
            let [x, y] = [f64::from(t.pos_map_m[0]), f64::from(t.pos_map_m[1])];
            let mut e = entity(format!("person/{}", t.id), ns, 0);
            let c = match t.mask {
                proto::MaskState::Unmasked => rgba(1.0, 0.45, 0.1, 0.9),
                _ => rgba(0.2, 0.6, 1.0, 0.9),
            };
            e["spheres"] =
                json!([{"pose": planar_pose(x, y, 0.9, 0.0), "size": {"x": 0.4, "y": 0.4, "z": 1.8}, "color": c}]);
            if t.facing_conf > 0.0 {
                e["arrows"] = json!([{
                    "pose": planar_pose(x, y, 1.5, f64::from(t.facing_rad)),
                    "shaft_length": 0.4, "shaft_diameter": 0.05, "head_length": 0.15, "head_diameter": 0.12,
                    "color": rgba(1.0, 1.0, 1.0, 1.0),
                }]);
            }
            e["texts"] = json!([{
                "pose": planar_pose(x, y, 2.0, 0.0), "billboard": true, "font_size": 14.0,
                "scale_invariant": true, "color": rgba(1.0, 1.0, 1.0, 1.0), "text": format!("{} {:?}", t.id, t.posture),
            }]);
            e["metadata"] = json!([
                {"key": "posture", "value": format!("{:?}", t.posture)},
                {"key": "mask", "value": format!("{:?}", t.mask)},
            ]);
            e
        })
        .collect();
    json!({"deletions": [{"timestamp": stamp(ns), "type": 1, "id": ""}], "entities": entities})
}

/// A plan as a scene: the cleaner's path through its cells as a line strip.
pub fn plan(p: &CleaningPlan) -> Value {
    let mut e = entity(format!("plan/{}", p.cleaner), p.stamp_ns, 0);
    let points: Vec<Value> = p
        .steps
        .iter()
        .map(|s| json!({"x": f64::from(s.pos_map_m[0]), "y": f64::from(s.pos_map_m[1]), "z": 0.02}))
        .collect();
    e["lines"] = json!([{
        "type": 0, "pose": planar_pose(0.0, 0.0, 0.0, 0.0), "thickness": 0.04, "scale_invariant": false,
        "points": points, "color": rgba(0.1, 0.9, 0.4, 0.8), "colors": [], "indices": [],
    }]);
    e["metadata"] = json!([{"key": "plan_id", "value": p.plan_id.to_string()}]);
    json!({"deletions": [], "entities": [e]})
}

/// Where `child` (a robot or cleaner frame) is in the map frame.
pub fn frame_transform(ns: u64, child: &str, x: f64, y: f64, yaw_rad: f64) -> Value {
    json!({
        "timestamp": stamp(ns), "parent_frame_id": MAP_FRAME, "child_frame_id": child,
        "translation": {"x": x, "y": y, "z": 0.0}, "rotation": yaw(yaw_rad),
    })
}

/// A pose in the map frame.
pub fn pose_in_frame(ns: u64, x: f64, y: f64, yaw_rad: f64) -> Value {
    json!({"timestamp": stamp(ns), "frame_id": MAP_FRAME, "pose": planar_pose(x, y, 0.0, yaw_rad)})
}

/// A heat or risk window as a grid of little-endian f32 `value`s, row 0 at the map origin.
pub fn grid(map: &Heatmap) -> Value {
    let mut data = Vec::with_capacity(map.cells.len() * 4);
    map.cells.iter().for_each(|c| data.extend_from_slice(&c.to_le_bytes()));
    json!({
        "timestamp": stamp(map.stamp_ns), "frame_id": MAP_FRAME,
        "pose": planar_pose(map.origin_m[0], map.origin_m[1], 0.01, 0.0),
        "column_count": map.width,
        "cell_size": {"x": map.resolution_m, "y": map.resolution_m},
        "row_stride": map.width * 4, "cell_stride": 4,
        "fields": [{"name": "value", "offset": 0, "type": 7}],
        "data": base64(&data),
    })
}

/// An alert as a log line: WARNING when raised, INFO when cleared.
pub fn log(a: &Alert) -> Value {
    let level = match a.state {
        AlertState::Raised => 3,
        AlertState::Cleared => 2,
    };
    json!({
        "timestamp": stamp(a.stamp_ns), "level": level,
        "message": format!("alert {} {:?}: {}", a.id, a.state, a.message),
        "name": a.raised_by, "file": format!("{}/{}", a.family, a.window), "line": 0,
    })
}
