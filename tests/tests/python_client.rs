//! The acceptance check, by a third party: a Python program using the
//! `eclipse-zenoh` package talks to a `fusion-hub` started with the embedded default
//! (`tcp/127.0.0.1:7447`, no flags), puts a JSON frame, and sees heat and counters change;
//! a malformed frame raises a rejected-input counter and changes nothing else.

use std::process::Command;

use tests::{root, Proc};

#[test]
fn python_producer_and_operator_on_the_embedded_default() {
    let site = tests::foodcourt();
    let hub = Proc::start("fusion-hub", &["--site", site.to_str().expect("utf-8")]);
    let out = Command::new("python3")
        .arg(root().join("tests/py/spine_client.py"))
        .arg("tcp/127.0.0.1:7447")
        .output()
        .expect("python3 runs (deploy/setup-python installs eclipse-zenoh)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "python client failed:\n{stdout}\n{stderr}");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    assert_eq!(v["ok"], true);
    assert!(v["heat_after"].as_f64().unwrap_or(0.0) > v["heat_before"].as_f64().unwrap_or(0.0));
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
}
