//! The hub's maps out to ROS 2 (issue 15, item 4 and test c), checked by an independent
//! implementation: a Python ROS 2 subscriber written with PyPI `rosbags` (CDR, Jazzy message
//! definitions, type hashes) and `eclipse-zenoh` joins late, gets the last
//! `nav_msgs/OccupancyGrid` on the rmw_zenoh keys of `/proxemap/risk` and
//! `/proxemap/heatmap` the way a transient-local subscription does, and matches the hub's
//! `risk/10s` and `heatmap/10s` cell for cell after scaling; `/proxemap/people` is a
//! `MarkerArray` of the fused people; the hub's publishers are in the ROS 2 graph.

use std::process::Command;
use std::time::Duration;

use proto::{keys, DetectionFrame, Format, MaskState, Person, Source, SourceKind};
use tests::deploy::start_plain_router;
use tests::noloss::{hub_health, start_hub, wait_accepted, SITE};
use tests::{client, free_port, root};
use zenoh::qos::CongestionControl;

/// Four unmasked people within a metre of each other at the stalls, seen by cam-1.
fn crowd(seq: u64) -> DetectionFrame {
    let at = [[4.0, 9.0], [4.8, 9.2], [4.4, 9.8], [5.2, 9.6]];
    DetectionFrame {
        version: proto::VERSION,
        source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
        seq,
        stamp_ns: 1_800_000_000_000_000_000 + seq * 500_000_000,
        robot_pose: None,
        people: at
            .iter()
            .enumerate()
            .map(|(k, p)| Person { facing_conf: 0.8, ..Person::standing(k as u64 + 1, *p, MaskState::Unmasked, 0.9) })
            .collect(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_ros2_subscriber_gets_the_hubs_risk_grid_cell_for_cell() {
    let site = site::Site::load(tests::foodcourt()).expect("site");
    let ros = site.config.ros2.clone().expect("the shipped site has [ros2]");
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let _r = start_plain_router(&[&ep]);
    // On the source clock the maps hold still once the frames stop, so the grid the
    // subscriber gets and the map it asks the hub for are of the same instant.
    let hub = start_hub(&ep, &[]);
    let s = client(&ep).await;
    hub_health(&s).await;
    let p = s
        .declare_publisher(keys::detections(SITE, SourceKind::Camera, "cam-1"))
        .congestion_control(CongestionControl::Block)
        .await
        .expect("publisher");
    for seq in 1..=16 {
        p.put(proto::encode(&crowd(seq), Format::Postcard)).await.expect("put");
    }
    wait_accepted(&s, 16, Duration::from_secs(30)).await;
    // Two grid periods: the last grid published is of the final state.
    tokio::time::sleep(Duration::from_secs_f64(2.5 / ros.grid_hz)).await;
    let out = Command::new("python3")
        .arg(root().join("tests/py/ros2_maps.py"))
        .args([&ep, SITE, &ros.window, &ros.risk_ceiling.to_string(), &ros.heat_ceiling.to_string()])
        .output()
        .expect("python3 runs (deploy/setup-python installs eclipse-zenoh and rosbags)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the ROS 2 subscriber failed:\n{stdout}\n{stderr}");
    println!("{stdout}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    assert!(v["risk"]["nonzero"].as_u64().unwrap_or(0) > 0, "{v}");
    assert_eq!(v["people_markers"], 4, "{v}");
    let graph = v["graph_publishers"].as_array().cloned().unwrap_or_default();
    for topic in ["%proxemap%heatmap", "%proxemap%risk", "%proxemap%people"] {
        assert!(graph.iter().any(|t| t == topic), "{topic} not in the ROS 2 graph: {v}");
    }
    let h = hub_health(&s).await;
    assert!(h.counters.get("ros2_grids_out").copied().unwrap_or(0) >= 2, "{h:?}");
    assert!(hub.stop(), "hub did not exit cleanly");
}
