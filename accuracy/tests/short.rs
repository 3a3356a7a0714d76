//! The accuracy figures on a short crowd scenario with both cameras and the robot, at the
//! hub issue's goals. (Longer, busier runs do not meet all of them yet: see the note on
//! seated people in ARCHITECTURE.md.)

use std::path::Path;

#[test]
fn fused_people_and_heat_match_the_ground_truth() {
    let site = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
    let f = accuracy::evaluate(&site, 2.0, 7, crowd_sim::Scenario::Crowd, true).expect("runs");
    assert_eq!(f.sources, 3);
    assert!(f.true_people_mean > 5.0, "{f:?}");
    assert!(f.count_err_pct_median < 5.0, "{f:?}");
    assert!(f.pos_err_median_m < 0.15, "{f:?}");
    assert!(f.heat_corr >= 0.95, "{f:?}");
    assert!(f.double_count_pct < 2.0, "{f:?}");
    assert!(f.missed_pct < 2.0, "{f:?}");
}
