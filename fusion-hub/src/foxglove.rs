//! Foxglove's well-known schemas (`foxglove.SceneUpdate`, `FrameTransform`, `PoseInFrame`,
//! `Grid`, `Log`) in their JSON encoding, and the conversions from the hub's messages.
//! Field names are Foxglove's; the JSON schemas are written out here (with the fields we
//! fill) so that Foxglove shows every channel without a plug-in.

use proto::{Alert, AlertState, CleaningPlan, Heatmap, Tracks};
use serde_json::{json, Value};

/// The Foxglove schema names this module writes.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
pub const FRAME_TRANSFORM: &str = "foxglove.FrameTransform";
pub const POSE_IN_FRAME: &str = "foxglove.PoseInFrame";
pub const GRID: &str = "foxglove.Grid";
pub const LOG: &str = "foxglove.Log";

/// The frame every position is in: the site's ROS map frame.
pub const MAP_FRAME: &str = "map";

/// The JSON Schema (draft 2020-12 subset Foxglove reads) of one of the names above.
pub fn schema(name: &str) -> Option<Value> {
    let body = match name {
        SCENE_UPDATE => json!({
            "type": "object",
            "properties": {
                "deletions": {"type": "array", "items": obj("foxglove.SceneEntityDeletion", json!({
                    "timestamp": time(), "type": int(), "id": string(),
                }))},
                "entities": {"type": "array", "items": obj("foxglove.SceneEntity", json!({
                    "timestamp": time(),
                    "frame_id": string(),
                    "id": string(),
                    "lifetime": duration(),
                    "frame_locked": {"type": "boolean"},
                    "metadata": {"type": "array", "items": obj("foxglove.KeyValuePair", json!({
                        "key": string(), "value": string(),
                    }))},
                    "arrows": {"type": "array", "items": obj("foxglove.ArrowPrimitive", json!({
                        "pose": pose(), "shaft_length": num(), "shaft_diameter": num(),
                        "head_length": num(), "head_diameter": num(), "color": color(),
                    }))},
                    "cubes": {"type": "array", "items": obj("foxglove.CubePrimitive", json!({
                        "pose": pose(), "size": vector3(), "color": color(),
                    }))},
                    "spheres": {"type": "array", "items": obj("foxglove.SpherePrimitive", json!({
                        "pose": pose(), "size": vector3(), "color": color(),
                    }))},
                    "cylinders": {"type": "array", "items": obj("foxglove.CylinderPrimitive", json!({
                        "pose": pose(), "size": vector3(), "bottom_scale": num(), "top_scale": num(),
                        "color": color(),
                    }))},
                    "lines": {"type": "array", "items": obj("foxglove.LinePrimitive", json!({
                        "type": int(), "pose": pose(), "thickness": num(), "scale_invariant": {"type": "boolean"},
                        "points": {"type": "array", "items": point3()}, "color": color(),
                        "colors": {"type": "array", "items": color()},
                        "indices": {"type": "array", "items": int()},
                    }))},
                    "triangles": {"type": "array", "items": obj("foxglove.TriangleListPrimitive", json!({
                        "pose": pose(), "points": {"type": "array", "items": point3()}, "color": color(),
                        "colors": {"type": "array", "items": color()},
                        "indices": {"type": "array", "items": int()},
                    }))},
                    "texts": {"type": "array", "items": obj("foxglove.TextPrimitive", json!({
                        "pose": pose(), "billboard": {"type": "boolean"}, "font_size": num(),
                        "scale_invariant": {"type": "boolean"}, "color": color(), "text": string(),
                    }))},
                    "models": {"type": "array", "items": obj("foxglove.ModelPrimitive", json!({
                        "pose": pose(), "scale": vector3(), "color": color(),
                        "override_color": {"type": "boolean"}, "url": string(), "media_type": string(),
                        "data": {"type": "string", "contentEncoding": "base64"},
                    }))},
                }))},
            },
        }),
        FRAME_TRANSFORM => json!({
            "type": "object",
            "properties": {
                "timestamp": time(), "parent_frame_id": string(), "child_frame_id": string(),
                "translation": vector3(), "rotation": quaternion(),
            },
        }),
        POSE_IN_FRAME => json!({
            "type": "object",
            "properties": {"timestamp": time(), "frame_id": string(), "pose": pose()},
        }),
        GRID => json!({
            "type": "object",
            "properties": {
                "timestamp": time(), "frame_id": string(), "pose": pose(),
                "column_count": int(),
                "cell_size": obj("foxglove.Vector2", json!({"x": num(), "y": num()})),
                "row_stride": int(), "cell_stride": int(),
                "fields": {"type": "array", "items": obj("foxglove.PackedElementField", json!({
                    "name": string(), "offset": int(), "type": int(),
                }))},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
        }),
        LOG => json!({
            "type": "object",
            "properties": {
                "timestamp": time(), "level": int(), "message": string(), "name": string(),
                "file": string(), "line": int(),
            },
        }),
        _ => return None,
    };
    let mut body = body;
    body["title"] = json!(name);
    Some(body)
}

fn obj(title: &str, properties: Value) -> Value {
    json!({"title": title, "type": "object", "properties": properties})
}
fn num() -> Value {
    json!({"type": "number"})
}
fn int() -> Value {
    json!({"type": "integer"})
}
fn string() -> Value {
    json!({"type": "string"})
}
fn time() -> Value {
    json!({"type": "object", "title": "time", "properties": {"sec": int(), "nsec": int()}})
}
fn duration() -> Value {
    json!({"type": "object", "title": "duration", "properties": {"sec": int(), "nsec": int()}})
}
fn vector3() -> Value {
    obj("foxglove.Vector3", json!({"x": num(), "y": num(), "z": num()}))
}
fn point3() -> Value {
    obj("foxglove.Point3", json!({"x": num(), "y": num(), "z": num()}))
}
fn quaternion() -> Value {
    obj("foxglove.Quaternion", json!({"x": num(), "y": num(), "z": num(), "w": num()}))
}
fn pose() -> Value {
    obj("foxglove.Pose", json!({"position": vector3(), "orientation": quaternion()}))
}
fn color() -> Value {
    obj("foxglove.Color", json!({"r": num(), "g": num(), "b": num(), "a": num()}))
}

/// A Foxglove `time` from nanoseconds.
pub fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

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

/// Standard base64 with padding (RFC 4648), as JSON `bytes` fields carry them.
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n =
            (u32::from(c[0]) << 16) | (u32::from(*c.get(1).unwrap_or(&0)) << 8) | u32::from(*c.get(2).unwrap_or(&0));
        for k in 0..4 {
            if k <= c.len() {
                out.push(A[((n >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (input, want) in
            [("", ""), ("f", "Zg=="), ("fo", "Zm8="), ("foo", "Zm9v"), ("foob", "Zm9vYg=="), ("foobar", "Zm9vYmFy")]
        {
            assert_eq!(base64(input.as_bytes()), want, "{input:?}");
        }
    }

    #[test]
    fn every_schema_is_titled_with_its_name() {
        for name in [SCENE_UPDATE, FRAME_TRANSFORM, POSE_IN_FRAME, GRID, LOG] {
            assert_eq!(schema(name).expect("known")["title"], name);
        }
        assert!(schema("foxglove.Nope").is_none());
    }
}
