//! robot-agent's own recordings open as a user's tools open them: `record-sim` writes an
//! MCAP that the official Python `mcap` reader reads, whose images PyPI `rosbags` decodes
//! from the file's own `sensor_msgs/msg/Image` schema (binary CDR, as Foxglove reads it),
//! and the rest is Foxglove's JSON.

use std::process::Command;

use tests::{bin, root};

#[test]
fn a_sim_recording_opens_in_the_official_reader_with_binary_images() {
    let dir = std::env::temp_dir().join(format!("robot-recording-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let file = dir.join("hsr.mcap");
    let out = Command::new(bin("robot-agent"))
        .args(["record-sim", "--seconds", "1", "--out"])
        .arg(&file)
        .current_dir(root())
        .output()
        .expect("robot-agent runs");
    assert!(out.status.success(), "record-sim failed: {}", String::from_utf8_lossy(&out.stderr));
    let py = Command::new("python3")
        .arg(root().join("tests/py/check_robot_mcap.py"))
        .arg(&file)
        .output()
        .expect("python3 runs (deploy/setup-python installs mcap and rosbags)");
    assert!(py.status.success(), "check_robot_mcap.py failed: {}", String::from_utf8_lossy(&py.stderr));
    let topics: serde_json::Value = serde_json::from_slice(&py.stdout).expect("JSON");
    for (topic, encoding, bytes_per_pixel) in [("/camera/color/image", "rgb8", 3), ("/camera/depth/image", "16UC1", 2)]
    {
        let t = &topics[topic];
        assert_eq!(t["schema"], "sensor_msgs/msg/Image", "{topic}: {t}");
        assert_eq!((t["schema_encoding"].as_str(), t["message_encoding"].as_str()), (Some("ros2msg"), Some("cdr")));
        let images = t["images"].as_array().expect("images");
        assert!(images.len() >= 3, "{topic}: {} images in 1 s", images.len());
        for im in images {
            let (w, h, step, len) = (im[1].as_u64(), im[2].as_u64(), im[3].as_u64(), im[4].as_u64());
            assert_eq!(im[0], encoding, "{topic}: {im}");
            let (w, h, step, len) = (w.expect("w"), h.expect("h"), step.expect("step"), len.expect("len"));
            assert!(w > 0 && h > 0 && step == w * bytes_per_pixel && len == step * h, "{topic}: {im}");
        }
    }
    for topic in ["/tf", "/tf_static", "/camera/calibration"] {
        assert_eq!(topics[topic]["message_encoding"], "json", "{topic}: {}", topics[topic]);
    }
    assert_eq!(topics["/camera/calibration"]["count"], topics["/camera/color/image"]["count"]);
    let _ = std::fs::remove_dir_all(&dir);
}
