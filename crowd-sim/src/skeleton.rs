//! The 17 COCO keypoints of a simulated person in the map frame, from body proportions.

use nalgebra::Point3;
use proto::Posture;

use crate::person::SimPerson;

/// Keypoint names in COCO order; `skeleton` returns the joints in this order.
pub const COCO_NAMES: [&str; 17] = [
    "nose",
    "left_eye",
    "right_eye",
    "left_ear",
    "right_ear",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
];

/// Height of the ankle joints above the floor.
pub const ANKLE_Z_M: f64 = 0.08;
/// Height of the hip joints of a seated person (a chair seat plus a little).
pub const SEATED_HIP_Z_M: f64 = 0.45;

/// Joint heights as fractions of stature (Drillis-Contini segment proportions).
const NOSE_Z: f64 = 0.930;
const EYE_Z: f64 = 0.942;
const EAR_Z: f64 = 0.935;
const SHOULDER_Z: f64 = 0.818;
const ELBOW_Z: f64 = 0.630;
const WRIST_Z: f64 = 0.485;
const HIP_Z: f64 = 0.530;
const KNEE_Z: f64 = 0.285;
/// Head features in front of the head centre (on the body axis), metres.
const NOSE_FWD_M: f64 = 0.08;
const EYE_FWD_M: f64 = 0.065;
const EYE_HALF_M: f64 = 0.032;
const EAR_HALF_M: f64 = 0.075;
/// One gait cycle (two steps) per this much distance walked.
const STRIDE_M: f64 = 1.4;

/// The COCO keypoints of `p`, map frame, metres. The person's left is +90 degrees from
/// their facing. Walking people swing legs and arms with a phase given by how far along
/// their facing they stand, so a walker's gait advances as they move.
pub fn skeleton(p: &SimPerson) -> [Point3<f64>; 17] {
    let h = p.height_m;
    let (s, c) = p.facing_rad.sin_cos();
    let fwd = [c, s];
    let left = [-s, c];
    let at = |f: f64, l: f64, z: f64| {
        Point3::new(p.pos_m[0] + fwd[0] * f + left[0] * l, p.pos_m[1] + fwd[1] * f + left[1] * l, z)
    };
    let hs = p.shoulder_m / 2.0;
    let hh = p.hip_m / 2.0;
    let sitting = p.posture == Posture::Sitting;
    // Seated, the upper body drops with the hips.
    let drop = if sitting { HIP_Z * h - SEATED_HIP_Z_M } else { 0.0 };
    let head = [
        at(NOSE_FWD_M, 0.0, NOSE_Z * h - drop),
        at(EYE_FWD_M, EYE_HALF_M, EYE_Z * h - drop),
        at(EYE_FWD_M, -EYE_HALF_M, EYE_Z * h - drop),
        at(0.0, EAR_HALF_M, EAR_Z * h - drop),
        at(0.0, -EAR_HALF_M, EAR_Z * h - drop),
        at(0.0, hs, SHOULDER_Z * h - drop),
        at(0.0, -hs, SHOULDER_Z * h - drop),
    ];
    let rest: [Point3<f64>; 10] = if sitting {
        let thigh = (HIP_Z - KNEE_Z) * h;
        let elbow_z = (ELBOW_Z * h - drop).max(SEATED_HIP_Z_M + 0.1);
        let knee_z = SEATED_HIP_Z_M + 0.03;
        [
            at(0.05, hs, elbow_z),
            at(0.05, -hs, elbow_z),
            // Forearms forward, resting on the table.
            at(0.30, hs - 0.05, elbow_z + 0.03),
            at(0.30, -hs + 0.05, elbow_z + 0.03),
            at(0.0, hh, SEATED_HIP_Z_M),
            at(0.0, -hh, SEATED_HIP_Z_M),
            at(thigh, hh, knee_z),
            at(thigh, -hh, knee_z),
            at(thigh + 0.05, hh - 0.02, ANKLE_Z_M),
            at(thigh + 0.05, -hh + 0.02, ANKLE_Z_M),
        ]
    } else {
        let swing = if p.posture == Posture::Walking {
            let along = p.pos_m[0] * fwd[0] + p.pos_m[1] * fwd[1];
            (std::f64::consts::TAU * along / STRIDE_M).sin()
        } else {
            0.0
        };
        // The left leg forward goes with the right arm forward.
        let (foot, knee, hand, elbow) = (0.18 * swing, 0.09 * swing, 0.12 * swing, 0.05 * swing);
        [
            at(-elbow, hs + 0.01, ELBOW_Z * h),
            at(elbow, -hs - 0.01, ELBOW_Z * h),
            at(-hand, hs, WRIST_Z * h),
            at(hand, -hs, WRIST_Z * h),
            at(0.0, hh, HIP_Z * h),
            at(0.0, -hh, HIP_Z * h),
            at(knee, hh - 0.01, KNEE_Z * h),
            at(-knee, -hh + 0.01, KNEE_Z * h),
            at(foot, hh - 0.02, ANKLE_Z_M),
            at(-foot, -hh + 0.02, ANKLE_Z_M),
        ]
    };
    let mut out = [Point3::origin(); 17];
    out[..7].copy_from_slice(&head);
    out[7..].copy_from_slice(&rest);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::MaskState;

    fn person(facing_rad: f64, posture: Posture) -> SimPerson {
        SimPerson {
            id: 1,
            pos_m: [3.0, 4.0],
            facing_rad,
            speed_mps: 0.0,
            height_m: 1.80,
            shoulder_m: 0.44,
            hip_m: 0.34,
            posture,
            mask: MaskState::Unmasked,
        }
    }

    fn idx(name: &str) -> usize {
        COCO_NAMES.iter().position(|n| *n == name).expect("a COCO name")
    }

    #[test]
    fn standing_geometry_matches_the_body() {
        // Facing +x, the left side is +y; facing +y, the left side is -x.
        for (facing, left_axis, sign) in [(0.0, 1, 1.0), (std::f64::consts::FRAC_PI_2, 0, -1.0)] {
            let p = person(facing, Posture::Standing);
            let k = skeleton(&p);
            let (ls, rs) = (k[idx("left_shoulder")], k[idx("right_shoulder")]);
            assert!(sign * (ls[left_axis] - rs[left_axis]) > 0.4, "{ls} {rs}");
            assert!(((ls - rs).norm() - 0.44).abs() < 1e-9);
            assert!(((k[idx("left_hip")] - k[idx("right_hip")]).norm() - 0.34).abs() < 1e-9);
            let nose = k[idx("nose")];
            assert!((nose.z / 1.80 - 0.93).abs() < 0.01, "{nose}");
            // The nose is in front of the head centre, which is over the feet.
            let ahead = (nose.x - 3.0) * facing.cos() + (nose.y - 4.0) * facing.sin();
            assert!((0.03..0.12).contains(&ahead), "{ahead}");
            for a in ["left_ankle", "right_ankle"] {
                assert!((k[idx(a)].z - 0.08).abs() < 0.02);
            }
            // Head above shoulders above hips above knees above ankles.
            let z = |n: &str| k[idx(n)].z;
            assert!(z("left_eye") > z("left_shoulder") && z("left_shoulder") > z("left_hip"));
            assert!(z("left_hip") > z("left_knee") && z("left_knee") > z("left_ankle"));
        }
    }

    #[test]
    fn seated_people_have_hips_on_the_chair_and_knees_forward() {
        let p = person(std::f64::consts::PI, Posture::Sitting);
        let k = skeleton(&p);
        let hip = k[idx("left_hip")];
        assert!((hip.z - 0.45).abs() < 0.03, "{hip}");
        // Facing -x: knees and ankles are at smaller x than the hips, ankles on the floor.
        let knee = k[idx("left_knee")];
        assert!(hip.x - knee.x > 0.3, "{hip} {knee}");
        assert!(k[idx("left_ankle")].x < knee.x && (k[idx("left_ankle")].z - 0.08).abs() < 0.02);
        let standing = skeleton(&person(std::f64::consts::PI, Posture::Standing));
        assert!(standing[0].z - k[0].z > 0.4, "a seated head is lower");
    }

    #[test]
    fn walkers_swing_their_legs_and_arms_in_opposition() {
        let mut p = person(0.0, Posture::Walking);
        // 2.25 strides along +x: the swing is at its peak.
        p.pos_m = [1.4 * 2.25, 4.0];
        let k = skeleton(&p);
        let la = k[idx("left_ankle")].x - p.pos_m[0];
        let rw = k[idx("right_wrist")].x - p.pos_m[0];
        assert!(la > 0.15 && rw > 0.1, "{la} {rw}");
        assert!(k[idx("right_ankle")].x - p.pos_m[0] < -0.15);
    }
}
