//! The wire format: golden bytes pin the postcard layout, property tests round-trip both
//! encodings, every kind of bad input gets its typed error, and a fuzz target feeds garbage.

use proto::*;

fn sample_frame() -> DetectionFrame {
    DetectionFrame {
        version: 1,
        source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
        seq: 42,
        stamp_ns: 1_765_600_000_000_000_000,
        robot_pose: None,
        people: vec![Person {
            track: 7,
            pos_map_m: [3.2, 4.1],
            facing_rad: 1.57,
            facing_conf: 0.9,
            height_m: Some(1.5),
            shoulder_m: Some(0.4),
            hip_m: Some(0.3),
            posture: Posture::Standing,
            mask: MaskState::Unknown,
            conf: 0.8,
        }],
    }
}

const README_JSON: &str = r#"{"version":1,"source":{"kind":"camera","id":"cam-1"},"seq":42,"stamp_ns":1765600000000000000,
 "people":[{"track":7,"pos_map_m":[3.2,4.1],"facing_rad":1.57,"facing_conf":0.9,
            "height_m":1.5,"shoulder_m":0.4,"hip_m":0.3,"posture":"standing","mask":"unknown","conf":0.8}]}"#;

#[test]
fn the_readme_json_frame_decodes_to_the_sample() {
    let f: DetectionFrame = decode(README_JSON.as_bytes(), Format::Json).expect("README frame");
    assert_eq!(f, sample_frame());
}

#[test]
fn a_plan_without_an_epoch_still_decodes_with_epoch_0() {
    let with = r#"{"version":1,"plan_id":3,"hub_epoch":8214391230914871,"cleaner":"cleaner-1","stamp_ns":1,
 "lease_until_ns":2,"resolution_m":0.1,"steps":[{"cell":[45,12],"pos_map_m":[4.55,1.25],"dwell_s":0.12,"speed_mps":0.5}]}"#;
    let without = with.replace(r#""hub_epoch":8214391230914871,"#, "");
    let (a, b): (CleaningPlan, CleaningPlan) = (
        decode(with.as_bytes(), Format::Json).expect("plan"),
        decode(without.as_bytes(), Format::Json).expect("old plan"),
    );
    assert_eq!((a.hub_epoch, b.hub_epoch), (8214391230914871, 0));
    assert_eq!(CleaningPlan { hub_epoch: 0, ..a }, b);
}

#[test]
fn golden_postcard_bytes() {
    let bytes = encode(&sample_frame(), Format::Postcard);
    let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    // version 1, camera (0), "cam-1", seq 42, stamp varint, no robot pose, one person ...
    assert_eq!(
        hex,
        "01000563616d2d312a8080b8fb86fbaac018000107cdcc4c4033338340c3f5c83f6666663f01\
         0000c03f01cdcccc3e019a99993e0002cdcc4c3f"
    );
    let back: DetectionFrame = decode(&bytes, Format::Postcard).expect("golden decodes");
    assert_eq!(back, sample_frame());
}

#[test]
fn bad_inputs_get_typed_errors() {
    let good = encode(&sample_frame(), Format::Postcard);
    let mut trailing = good.clone();
    trailing.push(0);
    let with = |f: &dyn Fn(&mut DetectionFrame)| {
        let mut x = sample_frame();
        f(&mut x);
        encode(&x, Format::Postcard)
    };
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (trailing, "trailing_bytes"),
        (good[..good.len() - 3].to_vec(), "malformed_postcard"),
        (with(&|f| f.version = 2), "bad_version"),
        (with(&|f| f.people[0].pos_map_m[0] = f32::NAN), "non_finite"),
        (with(&|f| f.people[0].facing_rad = f32::INFINITY), "non_finite"),
        (with(&|f| f.people[0].height_m = Some(-1.0)), "out_of_range"),
        (with(&|f| f.people[0].conf = 1.5), "out_of_range"),
        (with(&|f| f.people[0].facing_conf = -0.1), "out_of_range"),
        (with(&|f| f.people[0].pos_map_m = [1e6, 0.0]), "out_of_range"),
        (with(&|f| f.source.id = "cam/1".into()), "bad_id"),
        (with(&|f| f.source.id = String::new()), "bad_id"),
        (with(&|f| f.people = vec![f.people[0].clone(); 600]), "too_many"),
        (Vec::new(), "malformed_postcard"),
    ];
    for (bytes, reason) in cases {
        let err = decode::<DetectionFrame>(&bytes, Format::Postcard).expect_err(reason);
        assert_eq!(err.reason(), reason, "{err}");
    }
    let json_cases = [
        (r#"{"version":1}"#, "malformed_json"),
        (r#"not json"#, "malformed_json"),
        (&README_JSON.replace("\"conf\":0.8", "\"conf\":8"), "out_of_range"),
        (&README_JSON.replace("\"version\":1", "\"version\":9"), "bad_version"),
        (&format!("{README_JSON} x"), "malformed_json"),
        (&README_JSON.replace("standing", "flying"), "malformed_json"),
    ];
    for (text, reason) in json_cases {
        let err = decode::<DetectionFrame>(text.as_bytes(), Format::Json).expect_err(reason);
        assert_eq!(err.reason(), reason, "{text}: {err}");
    }
    // A configured bound on people.
    let limits = Limits { max_people: 0, ..Limits::default() };
    assert_eq!(
        decode_with::<DetectionFrame>(&encode(&sample_frame(), Format::Postcard), Format::Postcard, &limits)
            .expect_err("bound")
            .reason(),
        "too_many"
    );
}

mod props {
    use super::*;
    use proptest::prelude::*;

    fn person() -> impl Strategy<Value = Person> {
        (
            any::<u64>(),
            -500.0f32..500.0,
            -500.0f32..500.0,
            -std::f32::consts::PI..std::f32::consts::PI,
            0.0f32..=1.0,
            proptest::option::of(0.5f32..2.5),
            0.0f32..=1.0,
            0u8..6,
            0u8..3,
        )
            .prop_map(|(track, x, y, f, fc, h, c, po, m)| Person {
                track,
                pos_map_m: [x, y],
                facing_rad: f,
                facing_conf: fc,
                height_m: h,
                shoulder_m: h.map(|h| h / 4.0),
                hip_m: None,
                posture: [
                    Posture::Standing,
                    Posture::Sitting,
                    Posture::Walking,
                    Posture::Lying,
                    Posture::Other,
                    Posture::Unknown,
                ][po as usize],
                mask: [MaskState::Masked, MaskState::Unmasked, MaskState::Unknown][m as usize],
                conf: c,
            })
    }

    fn frame() -> impl Strategy<Value = DetectionFrame> {
        (
            "[a-z0-9-]{1,12}",
            any::<bool>(),
            any::<u64>(),
            any::<u64>(),
            proptest::collection::vec(person(), 0..20),
            proptest::option::of((-50.0f32..50.0, -50.0f32..50.0, -3.0f32..3.0)),
        )
            .prop_map(|(id, robot, seq, stamp_ns, people, pose)| DetectionFrame {
                version: 1,
                source: Source { kind: if robot { SourceKind::Robot } else { SourceKind::Camera }, id },
                seq,
                stamp_ns,
                robot_pose: pose.map(|(x, y, yaw)| Pose2 { pos_map_m: [x, y], yaw_rad: yaw }),
                people,
            })
    }

    proptest! {
        #[test]
        fn frames_round_trip_in_both_encodings(f in frame()) {
            for fmt in [Format::Postcard, Format::Json] {
                let back: DetectionFrame = decode(&encode(&f, fmt), fmt).expect("round trip");
                prop_assert_eq!(&back, &f);
            }
        }

        #[test]
        fn plans_round_trip(steps in proptest::collection::vec((0u32..200, 0u32..200, 0.0f32..10.0, 0.0f32..2.0), 0..50)) {
            let plan = CleaningPlan {
                version: 1, plan_id: 3, hub_epoch: 77, cleaner: "cleaner-1".into(), stamp_ns: 5, lease_until_ns: 9, resolution_m: 0.1,
                steps: steps.into_iter().map(|(i, j, d, v)| PlanStep { cell: [i, j], pos_map_m: [i as f32 * 0.1, j as f32 * 0.1], dwell_s: d, speed_mps: v }).collect(),
                tool: None, targets: vec![],
            };
            for fmt in [Format::Postcard, Format::Json] {
                let back: CleaningPlan = decode(&encode(&plan, fmt), fmt).expect("round trip");
                prop_assert_eq!(&back, &plan);
            }
        }
    }
}

/// The fuzz target: any bytes, in either encoding, as any message type: an error or a
/// valid value, never a panic. `cargo test` runs it for a short while; the long run is
/// `cargo test -p proto --release fuzz -- --ignored` with BOLERO_RANDOM_ITERATIONS set.
#[test]
fn fuzz_decoders_never_panic() {
    bolero::check!().for_each(|bytes: &[u8]| {
        for fmt in [Format::Postcard, Format::Json] {
            if let Ok(f) = decode::<DetectionFrame>(bytes, fmt) {
                // Whatever decodes re-encodes to something that decodes to the same value.
                let again: DetectionFrame = decode(&encode(&f, fmt), fmt).expect("re-decode");
                assert_eq!(again, f);
            }
            let _ = decode::<PlanRequest>(bytes, fmt);
            let _ = decode::<Progress>(bytes, fmt);
            let _ = decode::<Heatmap>(bytes, fmt);
            let _ = decode::<CleaningPlan>(bytes, fmt);
            let _ = decode::<Health>(bytes, fmt);
        }
    });
}
