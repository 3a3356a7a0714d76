//! The README's operator commands, run as written with the `zenoh` command-line tool
//! (`zenoh-cli` from PyPI, installed by `deploy/setup-python`) against a live hub on a
//! free port (the README's endpoint is the only thing replaced), while a scene plays over
//! Zenoh. Every live key family must have a command there, and each command's output must
//! be the JSON (or PNG) its key documents, showing the scene.

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use proto::{keys, Alert, CleaningPlan};
use serde_json::Value;
use tests::scene::{self, GROUP_SIZE};
use tests::{client, free_port, root, Proc};

/// The README's endpoint, replaced by the test's.
const README_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// The `Z=` line and the `$Z ...` commands of the README's Zenoh command-line section.
fn readme_commands() -> (String, Vec<String>) {
    let readme = std::fs::read_to_string(root().join("README.md")).expect("README.md");
    let section = readme.split("## Querying a live hub").nth(1).expect("README has the Zenoh CLI section");
    let block = section.split("```sh").nth(1).and_then(|b| b.split("```").next()).expect("a sh block");
    let z = block.lines().find(|l| l.starts_with("Z=")).expect("a Z= line").to_string();
    // A command ends where its aligned comment (`  # ...`) starts.
    let cmds = block
        .lines()
        .filter(|l| l.starts_with("$Z "))
        .map(|l| l.split("  #").next().unwrap_or(l).trim_end().to_string())
        .collect();
    (z, cmds)
}

/// Every non-empty line of a command's output, as JSON.
fn json_lines(cmd: &str, out: &str) -> Vec<Value> {
    let v: Vec<Value> = out
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("`{cmd}` printed non-JSON ({e}): {l:.200}")))
        .collect();
    assert!(!v.is_empty(), "`{cmd}` printed nothing");
    v
}

fn check_map(cmd: &str, v: &Value, window: &str) {
    assert_eq!(v["window"], window, "`{cmd}`");
    let cells = v["cells"].as_array().expect("cells");
    let (w, h) = (v["width"].as_u64().expect("width"), v["height"].as_u64().expect("height"));
    assert_eq!(cells.len() as u64, w * h, "`{cmd}`: cells vs width x height");
    let max = cells.iter().filter_map(Value::as_f64).fold(0.0, f64::max);
    assert!(max > 0.0, "`{cmd}`: no heat although the scene is playing");
}

/// A history answer: the open minute (or grid step) of the playing scene is in it.
fn check_history(cmd: &str, v: &Value, what: &str) -> &'static str {
    assert_eq!(v["site"].as_str().unwrap_or("foodcourt"), "foodcourt", "`{cmd}`");
    match what {
        "stats" => {
            let minutes = v["minutes"].as_array().expect("minutes");
            let last = minutes.last().unwrap_or_else(|| panic!("`{cmd}`: no minute"));
            assert!(last["people_peak"].as_u64() > Some(GROUP_SIZE), "`{cmd}`: {last}");
            assert!(last["zones"].as_array().is_some_and(|z| !z.is_empty()), "`{cmd}`: no zones");
            assert!(v.get("tracks").is_none() && !v.to_string().contains("pos_map_m"), "`{cmd}`: a person in history");
            "history-stats"
        }
        "zones" => {
            let zones = v["zones"].as_array().expect("zones");
            let seating =
                zones.iter().find(|z| z["zone"] == "seating").unwrap_or_else(|| panic!("`{cmd}`: no seating"));
            assert!(seating["people_peak"].as_u64() >= Some(GROUP_SIZE), "`{cmd}`: {seating}");
            assert!(!seating["minutes"].as_array().expect("minutes").is_empty(), "`{cmd}`");
            "history-zones"
        }
        "risk" | "heatmap" => {
            let cells = v["cells"].as_array().expect("cells");
            assert!(cells.iter().filter_map(Value::as_f64).any(|c| c > 0.0), "`{cmd}`: nothing over the range");
            assert!(v["window"].as_str().is_some_and(|w| w.contains("..")), "`{cmd}`: window {}", v["window"]);
            "history-grid"
        }
        other => panic!("`{cmd}`: no check for history/{other}"),
    }
}

/// Checks one command's output by the key its selector names; returns the key family.
fn check(cmd: &str, stdout: &str, dir: &std::path::Path) -> &'static str {
    let sel = cmd.split('\'').nth(1).unwrap_or_else(|| panic!("`{cmd}` has no quoted selector"));
    if sel.contains("format=png") {
        let file = cmd.rsplit('>').next().expect("a redirect").trim();
        let png = std::fs::read(dir.join(file)).expect("the PNG file");
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "`{cmd}` did not write a PNG");
        return if sel.contains("/history/") { "history-png" } else { "heatmap-png" };
    }
    let lines = json_lines(cmd, stdout);
    let v = &lines[0];
    if let Some(what) = sel.split("/history/").nth(1).and_then(|r| r.split('?').next()) {
        assert!(sel.contains("_time="), "`{cmd}`: a history command names its range");
        return check_history(cmd, v, what);
    }
    let window = |family: &str| sel.split(&format!("/{family}/")).nth(1).and_then(|r| r.split('?').next());
    if let Some(w) = window("heatmap") {
        check_map(cmd, v, w);
        "heatmap"
    } else if let Some(w) = window("risk") {
        check_map(cmd, v, w);
        "risk"
    } else if let Some(w) = window("stats") {
        assert_eq!(v["window"], w, "`{cmd}`");
        assert!(v["people_now"].as_u64() >= Some(GROUP_SIZE), "`{cmd}`: people_now {}", v["people_now"]);
        assert!(v["violators_now"].as_u64() >= Some(GROUP_SIZE), "`{cmd}`: violators {}", v["violators_now"]);
        assert!(!v["groups_now"].as_array().expect("groups_now").is_empty(), "`{cmd}`: no group");
        assert!(v["zones"].as_array().is_some_and(|z| !z.is_empty()), "`{cmd}`: no zones");
        "stats"
    } else if sel.contains("/tracks") {
        let n = v["tracks"].as_array().expect("tracks").len() as u64;
        assert!(n > GROUP_SIZE, "`{cmd}`: {n} tracks, the scene has {}", GROUP_SIZE + 1);
        "tracks"
    } else if sel.contains("/alerts") {
        let a: Vec<Alert> = lines.iter().map(|l| serde_json::from_value(l.clone()).expect("an Alert")).collect();
        assert!(
            a.iter().any(|a| a.zone.as_deref() == Some("seating") && a.family == "risk"),
            "`{cmd}`: no seating risk alert in {a:?}"
        );
        "alerts"
    } else if sel.contains("/plan/") {
        let plans: Vec<CleaningPlan> =
            lines.iter().map(|l| serde_json::from_value(l.clone()).expect("a CleaningPlan")).collect();
        assert!(plans.iter().any(|p| p.cleaner == "cleaner-1"), "`{cmd}`: no plan of cleaner-1 in {plans:?}");
        "plan"
    } else if sel.contains("/health/") {
        let processes: Vec<&str> = lines.iter().filter_map(|l| l["process"].as_str()).collect();
        assert!(processes.contains(&"fusion-hub"), "`{cmd}`: {processes:?}");
        let hub = lines.iter().find(|l| l["process"] == "fusion-hub").expect("hub health");
        assert!(hub["frames_in"].as_u64() > Some(0), "`{cmd}`: no frames counted");
        assert!(hub["counters"]["frames_in.camera/cam-1"].as_u64() > Some(0), "`{cmd}`: no per-source count");
        assert!(hub["counters"]["latency_ms_count"].as_u64() > Some(0), "`{cmd}`: no hub latency");
        // Every process carries the same counters, so `/metrics` renders any of them.
        for l in &lines {
            let h: proto::Health = serde_json::from_value(l.clone()).expect("a Health");
            let text = node::prometheus_text(&h);
            let count = format!("proxemap_latency_seconds_count{{process=\"{}\"}}", h.process);
            assert!(text.contains(&count), "`{cmd}`: {} renders no latency histogram", h.process);
        }
        let cleaner = lines.iter().find(|l| l["process"] == "cleaner-agent-cleaner-2").expect("cleaner health");
        assert!(cleaner["counters"]["latency_ms_count"].as_u64() > Some(0), "`{cmd}`: no cleaner latency");
        "health"
    } else {
        panic!("`{cmd}`: no check for selector {sel}")
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_readme_zenoh_cli_commands_read_every_live_key() {
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let site = tests::foodcourt();
    let hub = Proc::start("fusion-hub", &["--site", site.to_str().expect("utf-8"), "--listen", &ep]);
    let s = client(&ep).await;
    let _: proto::Health =
        tests::get(&s, &keys::health("foodcourt", "fusion-hub"), None, Duration::from_secs(30)).await;
    let (group, stop) = (Arc::new(AtomicBool::new(true)), Arc::new(AtomicBool::new(false)));
    let player = tokio::spawn(scene::play(s.clone(), "foodcourt", group, stop.clone()));
    // A cleaner pulls a plan, as cleaner-agent does (live, with its token); the operator
    // then reads it back.
    let _ = tests::plan_as_live(&s, "foodcourt", "cleaner-1", [1.0, 1.0], Duration::from_secs(20)).await;
    // Another process on the health keys: a real cleaner agent, whose plan round trips
    // fill the same latency histogram the hub keeps for frames.
    let cleaner =
        Proc::start("cleaner-agent", &["--id", "cleaner-2", "--site", site.to_str().expect("utf-8"), "--connect", &ep]);
    let until = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let h: proto::Health =
            tests::get(&s, &keys::health("foodcourt", "cleaner-agent-cleaner-2"), None, Duration::from_secs(30)).await;
        if h.counters.get("latency_ms_count").is_some_and(|n| *n > 0) {
            break;
        }
        assert!(std::time::Instant::now() < until, "cleaner-agent counted no plan round trip: {h:?}");
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    // The group's risk alert is raised within seconds.
    let _: Alert = tests::get(&s, &keys::alerts_active("foodcourt", "**"), None, Duration::from_secs(30)).await;

    let (z, cmds) = readme_commands();
    assert!(z.contains(README_ENDPOINT), "the README's Z= line names {README_ENDPOINT}: {z}");
    let z = z.replace(README_ENDPOINT, &ep);
    let dir = std::env::temp_dir().join(format!("proxemap-zenoh-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("work dir");
    let mut seen = Vec::new();
    for cmd in &cmds {
        let out = Command::new("bash")
            .arg("-c")
            .arg(format!("set -euo pipefail\n{z}\n{cmd}"))
            .current_dir(&dir)
            .output()
            .expect("bash runs (deploy/setup-python installs zenoh-cli)");
        let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "`{cmd}` failed:\n{stdout}\n{stderr}");
        seen.push(check(cmd, &stdout, &dir));
    }
    let families = ["heatmap", "risk", "stats", "tracks", "alerts", "plan", "health", "heatmap-png"];
    let history = ["history-stats", "history-zones", "history-grid", "history-png"];
    for family in families.into_iter().chain(history) {
        assert!(seen.contains(&family), "the README has no zenoh command for {family} (has {seen:?})");
    }
    stop.store(true, Ordering::Relaxed);
    player.await.expect("scene player");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(cleaner.stop(), "cleaner-agent did not exit cleanly");
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
}
