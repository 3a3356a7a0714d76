//! Foxglove's well-known schemas (`foxglove.SceneUpdate`, `FrameTransform`, `PoseInFrame`,
//! `Grid`, `Log`, `RawImage`, `CameraCalibration`) in their JSON encoding, shared by every
//! process that writes or reads Foxglove MCAP (the hub's recorder, robot-agent's RGB-D
//! recordings). Field names are Foxglove's; the JSON schemas are written out here (with
//! the fields we fill) so that Foxglove shows every channel without a plug-in. Not part
//! of the wire (`proto`): nothing on Zenoh is in these schemas.

use serde_json::{json, Value};

/// The Foxglove schema names this module writes.
pub const SCENE_UPDATE: &str = "foxglove.SceneUpdate";
pub const FRAME_TRANSFORM: &str = "foxglove.FrameTransform";
pub const POSE_IN_FRAME: &str = "foxglove.PoseInFrame";
pub const GRID: &str = "foxglove.Grid";
pub const LOG: &str = "foxglove.Log";
pub const RAW_IMAGE: &str = "foxglove.RawImage";
pub const CAMERA_CALIBRATION: &str = "foxglove.CameraCalibration";

/// The frame every position is in: the site's ROS map frame.
pub const MAP_FRAME: &str = "map";

/// The JSON Schema (draft 2020-12 subset Foxglove reads) of one of the names above.
///
/// Long by design: a table of seven JSON Schemas: data, not logic.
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
        RAW_IMAGE => json!({
            "type": "object",
            "properties": {
                "timestamp": time(), "frame_id": string(), "width": int(), "height": int(),
                "encoding": string(), "step": int(),
                "data": {"type": "string", "contentEncoding": "base64"},
            },
        }),
        CAMERA_CALIBRATION => json!({
            "type": "object",
            "properties": {
                "timestamp": time(), "frame_id": string(), "width": int(), "height": int(),
                "distortion_model": string(),
                "D": {"type": "array", "items": num()},
                "K": {"type": "array", "items": num()},
                "R": {"type": "array", "items": num()},
                "P": {"type": "array", "items": num()},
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

/// Standard base64 with padding (RFC 4648), as JSON `bytes` fields carry them.
pub fn base64(bytes: &[u8]) -> String {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// The inverse of `base64` (standard alphabet, padding optional); None when it is not
/// base64.
pub fn base64_decode(text: &str) -> Option<Vec<u8>> {
    use base64::engine::{DecodePaddingMode, GeneralPurpose, GeneralPurposeConfig};
    use base64::Engine;
    const ENGINE: GeneralPurpose = GeneralPurpose::new(
        &base64::alphabet::STANDARD,
        GeneralPurposeConfig::new().with_decode_padding_mode(DecodePaddingMode::Indifferent),
    );
    ENGINE.decode(text).ok()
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
            assert_eq!(base64_decode(want).as_deref(), Some(input.as_bytes()), "{want:?}");
        }
    }

    #[test]
    fn every_schema_is_titled_with_its_name() {
        for name in [SCENE_UPDATE, FRAME_TRANSFORM, POSE_IN_FRAME, GRID, LOG, RAW_IMAGE, CAMERA_CALIBRATION] {
            assert_eq!(schema(name).expect("known")["title"], name);
        }
        assert!(schema("foxglove.Nope").is_none());
        assert!(base64_decode("Zm9v!").is_none());
    }
}
