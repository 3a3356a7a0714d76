//! Body geometry from joints already placed in the map frame.

use proto::Posture;

/// Nose height over stature for an adult (anthropometric tables put it near 0.93).
pub const NOSE_OVER_STATURE: f64 = 0.93;
/// Height of the ankle joint above the floor.
pub const ANKLE_HEIGHT_M: f64 = 0.08;
/// Stature assumed when classifying posture from nose height alone.
pub const REFERENCE_STATURE_M: f64 = 1.70;
/// Nose-to-shoulder-line drop, and shoulder-line-to-hip drop over stature.
pub const NOSE_TO_SHOULDER_M: f64 = 0.22;
pub const HIP_OVER_STATURE: f64 = 0.53;
/// Hip height of a seated person.
pub const SEATED_HIP_M: f64 = 0.45;

/// Facing from the map-frame shoulders: the body's forward axis is the shoulder line
/// (left minus right) turned 90 degrees clockwise, so a person facing +x has the left
/// shoulder at larger y. Returns (facing_rad, confidence); confidence falls when the
/// shoulders appear much narrower than `expected_width_m` (seen edge-on).
pub fn facing_from_shoulders(left: [f64; 2], right: [f64; 2], expected_width_m: f64) -> (f64, f64) {
    let (dx, dy) = (left[0] - right[0], left[1] - right[1]);
    let width = (dx * dx + dy * dy).sqrt();
    if width < 1e-6 {
        return (0.0, 0.0);
    }
    let facing = dy.atan2(dx) - std::f64::consts::FRAC_PI_2;
    let facing = (facing + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    let conf = (width / expected_width_m.max(1e-3)).clamp(0.0, 1.0);
    (facing, conf)
}

/// The robot paper's eqs. 4 and 5 done in the map frame: the shoulder line gives the body
/// axis up to front/back; a person whose nose is seen faces the camera (eq. 4's +180
/// degrees), one whose nose is not faces away (eq. 5). `to_camera` points from the person
/// toward the camera on the floor. The labels of the shoulders are not trusted for
/// front/back (a detector swaps them on people seen from behind). Returns (facing_rad,
/// confidence): the shoulder width against `expected_width_m`, halved when the view is
/// along the shoulder line (front and back are then a guess).
pub fn facing_by_nose(
    left: [f64; 2],
    right: [f64; 2],
    nose_seen: bool,
    to_camera: [f64; 2],
    expected_width_m: f64,
) -> (f64, f64) {
    let (axis, width_conf) = facing_from_shoulders(left, right, expected_width_m);
    if width_conf == 0.0 {
        return (0.0, 0.0);
    }
    let norm = to_camera[0].hypot(to_camera[1]).max(1e-9);
    let toward = (axis.cos() * to_camera[0] + axis.sin() * to_camera[1]) / norm;
    let facing = if (toward >= 0.0) == nose_seen { axis } else { axis + std::f64::consts::PI };
    let facing = (facing + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    (facing, width_conf * (0.5 + 0.5 * toward.abs()))
}

/// Posture from how high the nose is against the stature, and how fast the person moves.
pub fn posture(nose_height_m: Option<f64>, stature_m: f64, speed_mps: f64) -> Posture {
    match nose_height_m {
        Some(h) if h < 0.45 * stature_m => Posture::Lying,
        Some(h) if h < 0.78 * stature_m * NOSE_OVER_STATURE => Posture::Sitting,
        Some(_) if speed_mps > 0.3 => Posture::Walking,
        Some(_) => Posture::Standing,
        None if speed_mps > 0.3 => Posture::Walking,
        None => Posture::Unknown,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn facing_follows_the_left_shoulder_rule() {
        // (left, right, expected facing)
        let cases = [
            ([0.0, 0.2], [0.0, -0.2], 0.0),
            ([-0.2, 0.0], [0.2, 0.0], std::f64::consts::FRAC_PI_2),
            ([0.0, -0.2], [0.0, 0.2], std::f64::consts::PI),
            ([0.2, 0.0], [-0.2, 0.0], -std::f64::consts::FRAC_PI_2),
        ];
        for (l, r, want) in cases {
            let (f, c) = facing_from_shoulders(l, r, 0.4);
            let d = (f - want + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
            assert!(d.abs() < 1e-9, "{l:?} {r:?}: {f} != {want}");
            assert!((c - 1.0).abs() < 1e-9);
        }
        assert_eq!(facing_from_shoulders([0.0, 0.0], [0.0, 0.0], 0.4).1, 0.0);
    }

    #[test]
    fn front_or_back_by_the_nose_and_the_view() {
        use std::f64::consts::{FRAC_PI_2, PI};
        let ang = |a: f64, b: f64| ((a - b + PI).rem_euclid(2.0 * PI) - PI).abs();
        // Camera due east of the person (+x). Shoulders along y.
        let east = [5.0, 0.0];
        for (l, r) in [([0.0, 0.2], [0.0, -0.2]), ([0.0, -0.2], [0.0, 0.2])] {
            // Nose seen: facing the camera (+x), whichever shoulder is labelled left.
            let (f, c) = facing_by_nose(l, r, true, east, 0.4);
            assert!(ang(f, 0.0) < 1e-9, "{f}");
            assert!((c - 1.0).abs() < 1e-9);
            // No nose: facing away (-x), eq. 5.
            let (f, _) = facing_by_nose(l, r, false, east, 0.4);
            assert!(ang(f, PI) < 1e-9, "{f}");
        }
        // Camera north; shoulders along x: facing north with a nose, south without.
        assert!(ang(facing_by_nose([0.2, 0.0], [-0.2, 0.0], true, [0.0, 3.0], 0.4).0, FRAC_PI_2) < 1e-9);
        assert!(ang(facing_by_nose([0.2, 0.0], [-0.2, 0.0], false, [0.0, 3.0], 0.4).0, -FRAC_PI_2) < 1e-9);
        // Seen along the shoulder line: half confidence.
        let (_, c) = facing_by_nose([0.2, 0.0], [-0.2, 0.0], true, [3.0, 0.0], 0.4);
        assert!((c - 0.5).abs() < 1e-9, "{c}");
    }

    #[test]
    fn posture_from_nose_height_and_speed() {
        let cases = [
            (Some(1.6), 1.72, 0.0, Posture::Standing),
            (Some(1.6), 1.72, 1.1, Posture::Walking),
            (Some(1.15), 1.72, 0.0, Posture::Sitting),
            (Some(0.3), 1.72, 0.0, Posture::Lying),
            (None, 1.72, 0.0, Posture::Unknown),
        ];
        for (h, s, v, want) in cases {
            assert_eq!(posture(h, s, v), want, "{h:?} {s} {v}");
        }
    }
}
