//! A pinhole camera placed in the map: OpenCV camera axes (x right, y down, z forward).

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::CameraConfig;

/// Pinhole intrinsics (pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The camera with these intrinsics placed at `map_from_camera`.
    pub fn model(&self, map_from_camera: Isometry3<f64>) -> CameraModel {
        CameraModel {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            map_from_camera,
        }
    }
}

/// Intrinsics plus the camera's pose in the map frame.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Transforms camera-frame points into the map frame.
    pub map_from_camera: Isometry3<f64>,
}

impl CameraModel {
    pub fn from_config(c: &CameraConfig) -> CameraModel {
        CameraModel {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            map_from_camera: camera_pose(Vector3::from(c.pos_map_m), c.yaw_rad, c.pitch_rad),
        }
    }

    /// Projects a map point to pixels; `None` behind the camera. Returns (u, v, depth_m).
    pub fn project(&self, p_map: &Point3<f64>) -> Option<(f64, f64, f64)> {
        let p = self.map_from_camera.inverse_transform_point(p_map);
        if p.z <= 1e-6 {
            return None;
        }
        Some((self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy, p.z))
    }

    pub fn in_image(&self, u: f64, v: f64) -> bool {
        u >= 0.0 && v >= 0.0 && u < f64::from(self.width) && v < f64::from(self.height)
    }

    /// The camera-frame point at pixel (u, v) and depth `depth_m` along the optical axis.
    pub fn backproject(&self, u: f64, v: f64, depth_m: f64) -> Point3<f64> {
        Point3::new((u - self.cx) / self.fx * depth_m, (v - self.cy) / self.fy * depth_m, depth_m)
    }

    /// Where the ray through pixel (u, v) meets the horizontal plane at height `z_m`.
    pub fn pixel_to_plane(&self, u: f64, v: f64, z_m: f64) -> Option<Point3<f64>> {
        let origin = self.map_from_camera.translation.vector;
        let dir = self.map_from_camera.rotation * self.backproject(u, v, 1.0).coords;
        if dir.z.abs() < 1e-9 {
            return None;
        }
        let t = (z_m - origin.z) / dir.z;
        (t > 0.0).then(|| Point3::from(origin + dir * t))
    }

    /// Height above the floor of the point seen at pixel (u, v) that stands vertically
    /// above floor point `foot` (used to measure a person's height from head and feet).
    pub fn height_above(&self, u: f64, v: f64, foot: &Point3<f64>) -> Option<f64> {
        let o = self.map_from_camera.translation.vector;
        let d = self.map_from_camera.rotation * self.backproject(u, v, 1.0).coords;
        let horiz = Vector3::new(d.x, d.y, 0.0);
        let to_foot = Vector3::new(foot.x - o.x, foot.y - o.y, 0.0);
        let hn = horiz.norm_squared();
        if hn < 1e-12 {
            return None;
        }
        let t = horiz.dot(&to_foot) / hn;
        (t > 0.0).then(|| o.z + d.z * t)
    }
}

/// The map-from-camera isometry of a camera at `pos` whose optical axis points along
/// `yaw` (CCW from map +x) tilted down by `pitch`.
pub fn camera_pose(pos: Vector3<f64>, yaw: f64, pitch: f64) -> Isometry3<f64> {
    let forward = Vector3::new(pitch.cos() * yaw.cos(), pitch.cos() * yaw.sin(), -pitch.sin());
    let right = Vector3::new(yaw.sin(), -yaw.cos(), 0.0);
    let down = forward.cross(&right);
    let m = Matrix3::from_columns(&[right, down, forward]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Isometry3::from_parts(Translation3::from(pos), rot)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> CameraModel {
        CameraModel {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            map_from_camera: camera_pose(Vector3::new(0.0, 0.0, 3.0), 0.3, 0.5),
        }
    }

    #[test]
    fn floor_points_round_trip_through_pixels() {
        let c = cam();
        for p in [[4.0, 1.0], [6.0, 2.5], [3.0, -0.5]] {
            let (u, v, _) = c.project(&Point3::new(p[0], p[1], 0.0)).expect("in front");
            let back = c.pixel_to_plane(u, v, 0.0).expect("hits floor");
            assert!((back.x - p[0]).abs() < 1e-9 && (back.y - p[1]).abs() < 1e-9);
            let (uh, vh, _) = c.project(&Point3::new(p[0], p[1], 1.6)).expect("in front");
            let h = c.height_above(uh, vh, &back).expect("height");
            assert!((h - 1.6).abs() < 1e-9, "{h}");
        }
    }

    #[test]
    fn optical_axis_points_where_configured() {
        let c = cam();
        let (y, p) = (0.3f64, 0.5f64);
        let ahead = Point3::new(3.0 * p.cos() * y.cos(), 3.0 * p.cos() * y.sin(), 3.0 - 3.0 * p.sin());
        let (u, v, _) = c.project(&ahead).expect("front");
        assert!((u - 320.0).abs() < 1e-6 && (v - 240.0).abs() < 1e-6, "{u} {v}");
    }
}
