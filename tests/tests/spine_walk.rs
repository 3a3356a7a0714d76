//! End to end across real processes: one simulated person walks a known line in front of
//! cam-1; the hub's heat must lie along that line and nowhere far from it, the plan must
//! give those cells the largest need, and a real cleaner must carry a plan out.

use std::time::Duration;

use proto::{keys, Heatmap, Progress};
use tests::{client, free_port, get, Proc};

/// The walker's line: y = 1.2 from x = 4.5 to x = 12.5, back and forth at 1.2 m/s.
const Y: f64 = 1.2;
const X0: f64 = 4.5;
const X1: f64 = 12.5;

/// Distance from a point to the walked segment.
fn off_path(p: [f64; 2]) -> f64 {
    let x = p[0].clamp(X0, X1);
    ((p[0] - x).powi(2) + (p[1] - Y).powi(2)).sqrt()
}

// Long by design: one walk through every process, from the camera's frames to the plan,
// checked at each hop in the order the data takes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_walker_becomes_heat_along_its_path_and_the_plan_follows_it() {
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let site = tests::foodcourt();
    let site_s = site.to_str().expect("utf-8 path");
    let epoch = node::now_ns().to_string();
    let walk = format!("walk:{X0},{Y};{X1},{Y}@1.2");
    // The camera starts first: it must keep retrying, not exit, until the hub is there.
    let mut cam = Proc::start(
        "edge-camera",
        &[
            "--id",
            "cam-1",
            "--site",
            site_s,
            "--connect",
            &ep,
            "--scenario",
            &walk,
            "--time-scale",
            "4",
            "--sim-epoch-ns",
            &epoch,
        ],
    );
    tokio::time::sleep(Duration::from_secs(3)).await;
    assert!(cam.is_running(), "edge-camera exited without a hub");
    let hub = Proc::start("fusion-hub", &["--site", site_s, "--listen", &ep]);
    let s = client(&ep).await;

    // About 80 simulated seconds: five passes along the line.
    tokio::time::sleep(Duration::from_secs(20)).await;
    let map: Heatmap = get(&s, &keys::heatmap("foodcourt", "all"), None, Duration::from_secs(20)).await;
    let centre = |k: usize| {
        let (i, j) = ((k % map.width as usize) as f64, (k / map.width as usize) as f64);
        [map.origin_m[0] + (i + 0.5) * map.resolution_m, map.origin_m[1] + (j + 0.5) * map.resolution_m]
    };
    let total: f64 = map.cells.iter().map(|c| f64::from(*c)).sum();
    assert!(total > 0.0, "no heat at all");
    // The ridge of the heat is the path: along it, each column's hottest cell is on the line.
    let (w, h) = (map.width as usize, map.height as usize);
    for x in [5.0, 7.0, 9.0, 11.0, 12.0] {
        let i = ((x - map.origin_m[0]) / map.resolution_m) as usize;
        let (jmax, vmax) = (0..h).map(|j| (j, map.cells[j * w + i])).max_by(|a, b| a.1.total_cmp(&b.1)).expect("rows");
        let y = centre(jmax * w + i)[1];
        assert!(vmax > 0.0 && (y - Y).abs() <= 0.25, "hottest cell of column x={x} at y={y:.2} ({vmax})");
    }
    // Heat falls away from the path, band by band.
    let band = |lo: f64, hi: f64| {
        let v: Vec<f64> =
            (0..w * h).filter(|k| (lo..hi).contains(&off_path(centre(*k)))).map(|k| f64::from(map.cells[k])).collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let bands = [band(0.0, 0.3), band(1.0, 1.5), band(2.5, 3.0), band(4.5, 5.5), band(8.0, 9.0)];
    assert!(bands.windows(2).all(|p| p[0] > p[1]), "heat does not fall away from the path: {bands:?}");
    assert!(bands[0] > 0.0);
    // Most of it lies within 2 m, and 8 m away it is a few percent of the ridge at most.
    let near: f64 = (0..w * h).filter(|k| off_path(centre(*k)) <= 2.0).map(|k| f64::from(map.cells[k])).sum();
    assert!(near / total >= 0.5, "only {:.3} of the heat within 2 m of the path", near / total);
    assert!(bands[4] < 0.05 * bands[0], "far heat {} against ridge {}", bands[4], bands[0]);

    // The plan, asked for as a (live) cleaner would.
    let plan = tests::plan_as_live(&s, "foodcourt", "probe", [1.0, 1.0], Duration::from_secs(20)).await;
    assert!(!plan.steps.is_empty(), "empty plan");
    // The site's tool is a nozzle bar: what a cell gets is its target's need (a step's
    // dwell is only how long the bar takes to cross it).
    assert!(plan.tool.is_some(), "the food court's live plans are for its nozzle bar");
    let g = site::Site::load(tests::foodcourt()).expect("site").grid;
    let at = |c: [u32; 2]| g.centre(c[0], c[1]);
    let on: Vec<f32> = plan.targets.iter().filter(|t| off_path(at(t.cell)) <= 0.15).map(|t| t.need_l).collect();
    let off_max = plan.targets.iter().filter(|t| off_path(at(t.cell)) >= 2.0).map(|t| t.need_l).fold(0.0f32, f32::max);
    assert!(!on.is_empty(), "the plan skips the path");
    let on_mean = on.iter().sum::<f32>() / on.len() as f32;
    assert!(on_mean > off_max, "need on the path {on_mean} is not above need beside it {off_max}");
    // The hottest target needs the uniform dose, 50 mL per square metre of its 0.1 m
    // cell, and lies on the path.
    let hottest = plan.targets.iter().max_by(|a, b| a.need_l.total_cmp(&b.need_l)).expect("targets");
    assert!(off_path(at(hottest.cell)) <= 0.3, "the neediest cell off the path at {:?}", at(hottest.cell));
    assert!(
        (hottest.need_l - 0.0005).abs() < 1e-7,
        "the hottest cell needs the uniform dose, not {} L",
        hottest.need_l
    );

    // A real cleaner pulls its own plan and reports progress with cells done.
    let progress = s.declare_subscriber(keys::progress("foodcourt", "cleaner-1")).await.expect("subscriber");
    // Its own state file: no plan of another run is resumed.
    let state = std::env::temp_dir().join(format!("proxemap-spine-{}.json", std::process::id()));
    std::fs::remove_file(&state).ok();
    let cleaner = Proc::start(
        "cleaner-agent",
        &[
            "--id",
            "cleaner-1",
            "--site",
            site_s,
            "--connect",
            &ep,
            "--time-scale",
            "50",
            "--poll-s",
            "0.5",
            "--state",
            state.to_str().expect("utf-8 path"),
        ],
    );
    let p = tokio::time::timeout(Duration::from_secs(60), async {
        loop {
            let sample = progress.recv_async().await.expect("progress stream");
            let p: Progress = proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding()))
                .expect("valid progress");
            if p.cells_done > 0 {
                return p;
            }
        }
    })
    .await
    .expect("progress from cleaner-1");
    assert!(p.litres_used > 0.0 && p.elapsed_s > 0.0, "{p:?}");
    assert!(cam.stop(), "edge-camera did not exit cleanly");
    assert!(cleaner.stop(), "cleaner-agent did not exit cleanly");
    assert!(hub.stop(), "fusion-hub did not exit cleanly");
    std::fs::remove_file(&state).ok();
}
