//! A small live scene for the operator-tool tests, published on Zenoh as the real
//! processes would: a seated, unmasked, tightly packed group in the seating zone (heat,
//! violations, a group and a risk alert), a walker in front of the stalls, a patrolling
//! robot's pose and a cleaner's progress through its plan.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use proto::{
    keys, CleanerState, DetectionFrame, Format, MaskState, Person, Pose2, Posture, Progress, RobotPose, Source,
    SourceKind,
};

/// Where the seated group sits (its members are 0.4 m apart around this point).
pub const GROUP_AT: [f32; 2] = [8.4, 5.2];
/// Members of the seated group.
pub const GROUP_SIZE: u64 = 6;

fn person(track: u64, pos: [f32; 2], facing_rad: f32, posture: Posture, mask: MaskState) -> Person {
    Person {
        track,
        pos_map_m: pos,
        facing_rad,
        facing_conf: 0.9,
        height_m: None,
        shoulder_m: None,
        hip_m: None,
        posture,
        mask,
        conf: 0.9,
    }
}

/// The people cam-1 sees `t_s` seconds into the scene.
pub fn people_at(t_s: f32, with_group: bool) -> Vec<Person> {
    let mut v = Vec::new();
    if with_group {
        for k in 0..GROUP_SIZE {
            let (dx, dy) = ((k % 3) as f32 - 1.0, (k / 3) as f32 - 0.5);
            let pos = [GROUP_AT[0] + 0.4 * dx, GROUP_AT[1] + 0.4 * dy];
            // Facing the group's centre, as people at one table do.
            let facing = (GROUP_AT[1] - pos[1]).atan2(GROUP_AT[0] - pos[0]);
            v.push(person(k + 1, pos, facing, Posture::Sitting, MaskState::Unmasked));
        }
    }
    // The walker goes back and forth along y = 10 at 1 m/s.
    let x = 3.0 + (t_s % 20.0 - 10.0).abs();
    let facing = if t_s % 20.0 < 10.0 { std::f32::consts::PI } else { 0.0 };
    v.push(person(100, [x, 10.0], facing, Posture::Walking, MaskState::Masked));
    v
}

/// Publishes the scene at 10 Hz until `stop` is set; the group is in it while
/// `group` is set. Frames are stamped with the wall clock, as a live camera does.
pub async fn play(session: zenoh::Session, site: &str, group: Arc<AtomicBool>, stop: Arc<AtomicBool>) {
    let frames_key = keys::detections(site, SourceKind::Camera, "cam-1");
    let pose_key = keys::robot_pose(site, "hsr-1");
    let progress_key = keys::progress(site, "cleaner-1");
    let start = std::time::Instant::now();
    let mut seq = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let t = start.elapsed().as_secs_f32();
        let frame = DetectionFrame {
            version: proto::VERSION,
            source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
            seq,
            stamp_ns: node::now_ns(),
            robot_pose: None,
            people: people_at(t, group.load(Ordering::Relaxed)),
        };
        let _ = node::publish(&session, &frames_key, &frame, Format::Postcard).await;
        let pose = RobotPose {
            version: proto::VERSION,
            robot: "hsr-1".into(),
            stamp_ns: node::now_ns(),
            pose: Pose2 { pos_map_m: [2.5 + (t * 0.4).min(10.0), 3.0], yaw_rad: 0.0 },
            speed_mps: 0.4,
        };
        let _ = node::publish(&session, &pose_key, &pose, Format::Postcard).await;
        if seq.is_multiple_of(5) {
            let done = ((t * 2.0) as u32).min(40);
            let progress = Progress {
                version: proto::VERSION,
                cleaner: "cleaner-1".into(),
                plan_id: 1,
                seq: seq / 5,
                stamp_ns: node::now_ns(),
                state: CleanerState::Cleaning,
                pos_map_m: [12.0, 2.0 + done as f32 * 0.1],
                cells_done: done,
                cells_total: 40,
                litres_used: done as f32 * 0.01,
                elapsed_s: t,
                cells_done_new: Vec::new(),
            };
            let _ = node::publish(&session, &progress_key, &progress, Format::Postcard).await;
        }
        seq += 1;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Four people standing for five seconds in the open middle of the hall, as cam-1 reports
/// them in six frames a second apart (stamps from 2027-01-15, a hub on the source clock
/// takes them as its time): soiling that needs cleaning, for the cleaning tests.
pub async fn four_standing_people(s: &zenoh::Session) {
    const T0: u64 = 1_800_000_000_000_000_000;
    let people: Vec<Person> = (0..4)
        .map(|k| Person::standing(k, [6.0 + 1.0 * k as f32, 5.0 + 0.3 * (k % 2) as f32], MaskState::Masked, 0.9))
        .collect();
    let key = keys::detections("foodcourt", SourceKind::Camera, "cam-1");
    for seq in 1..=6u64 {
        let f = DetectionFrame {
            version: proto::VERSION,
            source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
            seq,
            stamp_ns: T0 + (seq - 1) * 1_000_000_000,
            robot_pose: None,
            people: people.clone(),
        };
        s.put(&key, proto::encode(&f, Format::Postcard))
            .encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME))
            .await
            .expect("put");
    }
}
