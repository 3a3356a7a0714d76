//! The robot's perception against the simulator's truth, live and through an MCAP
//! recording of the same run (rendered depth images, interpolated transforms).

use std::path::PathBuf;

use robot_agent::{bag, depth::Window, eval_sim};

fn site_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/sites/foodcourt"))
}

const WARMUP_S: f64 = 600.0;
/// Long enough to judge a rate under 1 per 100: about 650 person-frames, where one
/// switch is 0.15 per 100 (30 s have 84, where one is 1.2).
const SECONDS: f64 = 120.0;
const RECORD_S: f64 = 8.0;
const SEED: u64 = 7;

#[test]
fn short_scenario_meets_the_goals_live_and_from_its_recording() {
    let scenario = crowd_sim::Scenario::parse("crowd").expect("scenario");
    let live =
        eval_sim(&site_dir(), None, WARMUP_S, SECONDS, Some(SEED), scenario.clone(), Window::Median).expect("eval");
    println!("live:\n{live}");
    assert!(live.person_frames >= 400, "too few people in view to judge: {live:?}");
    // The goal: median under 0.15 m.
    assert!(live.median_error_m < 0.15, "{live:?}");
    assert!(live.median_neck_3d_error_m < 0.15, "{live:?}");
    // The goal: under 1 per 100 (queues and tables, people 0.35-0.6 m apart).
    assert!(live.id_switches_per_100 < 1.0, "{live:?}");
    assert!(live.recall > 0.75 && live.precision > 0.9, "{live:?}");
    assert_eq!(live.stale_transforms, 1, "only the last frame waits for a transform that never comes");

    // A shorter run (JSON RawImages take about 10 MB a second) recorded with 32FC1 depth,
    // to cover the float encoding, and played back from the file gives the same figures.
    let short =
        eval_sim(&site_dir(), None, WARMUP_S, RECORD_S, Some(SEED), scenario.clone(), Window::Median).expect("eval");
    assert!(short.person_frames >= 10, "{short:?}");
    let dir = std::env::temp_dir().join(format!("robot-accuracy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("sim.mcap");
    let rec =
        bag::record_sim(&site_dir(), None, WARMUP_S, RECORD_S, Some(SEED), scenario, bag::DepthFormat::M32, &path)
            .expect("record");
    assert_eq!(rec.frames, short.frames + short.stale_transforms, "every captured frame recorded");
    let played = bag::eval_mcap(&path, bag::Keypoints::Sim, Window::Median, short.range_m).expect("eval mcap");
    println!("mcap:\n{played}");
    assert_eq!(played.frames, short.frames);
    assert_eq!(played.person_frames, short.person_frames);
    assert_eq!(played.id_switches, short.id_switches);
    assert!((played.median_error_m - short.median_error_m).abs() < 1e-3, "{played:?}");
    assert_eq!((played.recall, played.precision), (short.recall, short.precision));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_file_that_is_no_mcap_is_an_error_not_a_panic() {
    let dir = std::env::temp_dir().join(format!("robot-badmcap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let path = dir.join("junk.mcap");
    std::fs::write(&path, b"\x89MCAP0\r\nthis is not a recording").expect("write");
    assert!(bag::eval_mcap(&path, bag::Keypoints::Sim, Window::Median, 4.0).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}
