//! The hub in-process on loopback Zenoh: frames in through the real wire, windows, stats
//! and rejects out through the real queryables. The hub runs on the source clock, so the
//! frames' stamps drive time and the test is deterministic.

use std::path::Path;
use std::time::Duration;

use proto::{keys, DetectionFrame, Format, Health, Heatmap, MaskState, Person, Source, SourceKind, Stats};
use zenoh::bytes::Encoding;

const T0: u64 = 1_800_000_000_000_000_000;

fn person(track: u64, x: f32, y: f32) -> Person {
    Person::standing(track, [x, y], MaskState::Masked, 0.9)
}

fn frame(id: &str, seq: u64, t_s: f64, people: Vec<Person>) -> DetectionFrame {
    DetectionFrame {
        version: 1,
        source: Source { kind: SourceKind::Camera, id: id.into() },
        seq,
        stamp_ns: T0 + (t_s * 1e9) as u64,
        robot_pose: None,
        people,
    }
}

async fn get<T: serde::de::DeserializeOwned + proto::Validate>(s: &zenoh::Session, sel: &str) -> T {
    let replies = tokio::time::timeout(Duration::from_secs(5), s.get(sel)).await.expect("get in time").expect("get");
    let reply = tokio::time::timeout(Duration::from_secs(5), replies.recv_async())
        .await
        .expect("reply in time")
        .expect("a reply");
    let sample = reply.result().expect("ok reply");
    proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding())).expect("valid reply")
}

fn at(m: &Heatmap, x: f64, y: f64) -> f32 {
    let i = ((x - m.origin_m[0]) / m.resolution_m) as usize;
    let j = ((y - m.origin_m[1]) / m.resolution_m) as usize;
    m.cells[j * m.width as usize + i]
}

async fn put(s: &zenoh::Session, key: &str, f: &DetectionFrame) {
    s.put(key, proto::encode(f, Format::Postcard)).encoding(Encoding::from(Format::POSTCARD_MIME)).await.expect("put");
}

/// Polls the hub's health until `frames_in` reaches `n`.
async fn wait_frames(s: &zenoh::Session, n: u64) -> Health {
    for _ in 0..400 {
        let h: Health = get(s, &keys::health("foodcourt", keys::HUB_PROCESS)).await;
        if h.frames_in >= n {
            return h;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("hub never saw {n} frames");
}

/// The hub in-process (source clock), connected to a peer session of the test's, writing
/// its outputs to a directory of its own.
async fn start_hub(tag: &str) -> (fusion_hub::in_process::InProcess, std::path::PathBuf) {
    let out = std::env::temp_dir().join(format!("proxemap-inproc-{tag}-{}", std::process::id()));
    let site = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
    let hub =
        fusion_hub::in_process::start(&site, fusion_hub::ClockMode::Source, Some(out.clone()), Duration::from_secs(20))
            .await
            .expect("hub up");
    (hub, out)
}

// Long by design: one hub fed one scripted sequence of frames; every query family is
// checked on the state that sequence built.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn windows_stats_and_rejects_through_the_wire() {
    let (hub, out) = start_hub("windows").await;
    let (s, h0) = (hub.session.clone(), hub.first_health.clone());
    assert_eq!(h0.frames_in, 0);

    let key = keys::detections("foodcourt", SourceKind::Camera, "cam-1");
    put(&s, &key, &frame("cam-1", 1, 0.0, vec![person(1, 5.05, 5.05)])).await;
    put(&s, &key, &frame("cam-1", 2, 0.5, vec![person(1, 5.05, 5.05)])).await;
    wait_frames(&s, 2).await;
    let ten: Heatmap = get(&s, &keys::heatmap("foodcourt", "10s")).await;
    // The re-plot rule: the same id in the same cell is plotted once, peak 1.
    assert!((at(&ten, 5.05, 5.05) - 1.0).abs() < 1e-4, "{}", at(&ten, 5.05, 5.05));
    // Unknown facing: the symmetric kernel, exp(-d^2 / (2 sigma_s^2)) one metre away.
    let want = (-1.0f64 / (2.0 * 1.3333f64 * 1.3333)).exp() as f32;
    assert!((at(&ten, 6.05, 5.05) - want).abs() < 1e-4 && (at(&ten, 5.05, 6.05) - want).abs() < 1e-4);

    // Twelve seconds later someone else, elsewhere: the 10 s window forgets the first.
    put(&s, &key, &frame("cam-1", 3, 12.0, vec![person(2, 12.05, 5.05)])).await;
    wait_frames(&s, 3).await;
    let (ten, one, all): (Heatmap, Heatmap, Heatmap) = (
        get(&s, &keys::heatmap("foodcourt", "10s")).await,
        get(&s, &keys::heatmap("foodcourt", "1s")).await,
        get(&s, &keys::heatmap("foodcourt", "all")).await,
    );
    // (map, x, expected peak heat)
    let cases = [
        (&ten, 5.05, 0.0),
        (&ten, 12.05, 1.0),
        (&one, 12.05, 1.0),
        (&one, 5.05, 0.0),
        (&all, 5.05, 1.0),
        (&all, 12.05, 1.0),
    ];
    for (m, x, want) in cases {
        assert!((at(m, x, 5.05) - want).abs() < 1e-4, "{} at x={x}: {} != {want}", m.window, at(m, x, 5.05));
    }
    let stats: Stats = get(&s, &keys::stats("foodcourt", "all")).await;
    assert_eq!((stats.people_now, stats.masked, stats.frames), (1, 1, 3));

    // Bad frames: each rejected for its reason, nothing else changes.
    put(&s, &key, &frame("cam-1", 3, 12.5, vec![person(2, 11.0, 5.0)])).await; // stale seq
    put(&s, &key, &frame("cam-2", 9, 12.5, vec![person(2, 11.0, 5.0)])).await; // names another source
    put(&s, &key, &frame("cam-1", 4, 12.5, vec![person(2, 40.0, 5.0)])).await; // off the map
    let cam2 = keys::detections("foodcourt", SourceKind::Camera, "cam-2");
    put(&s, &cam2, &frame("cam-2", 1, 1.0, vec![person(2, 11.0, 5.0)])).await; // 11 s behind the clock
    let cam3 = keys::detections("foodcourt", SourceKind::Camera, "cam-3");
    put(&s, &cam3, &frame("cam-3", 1, 12.5, vec![person(2, 11.0, 5.0)])).await; // a source site.toml does not name
    put(&s, &key, &frame("cam-1", 4, 11.0, vec![person(2, 11.0, 5.0)])).await; // stamp runs backwards
    s.put(&key, vec![1u8, 2, 3]).encoding(Encoding::from(Format::POSTCARD_MIME)).await.expect("put");
    let h = wait_frames(&s, 10).await;
    let want: Vec<(&str, u64)> = vec![
        ("late_stamp", 1),
        ("malformed_postcard", 1),
        ("outside_map", 1),
        ("source_mismatch", 1),
        ("stale_seq", 1),
        ("stamp_regress", 1),
        ("unknown_source", 1),
    ];
    let got: Vec<(&str, u64)> = h.rejected.iter().map(|(k, v)| (k.as_str(), *v)).collect();
    assert_eq!(got, want);
    let all2: Heatmap = get(&s, &keys::heatmap("foodcourt", "all")).await;
    assert_eq!(all2.cells, all.cells, "a rejected frame changed the map");
    // The same person walks on 1 m and stays: once their settled position (1 s low-pass)
    // is 0.3 m and a cell from the last plot, they are plotted again, near the new place.
    // (The exact arithmetic of the rule is in state.rs's unit tests.)
    for (n, t) in [13.0, 13.5, 14.0, 14.5, 15.0].into_iter().enumerate() {
        put(&s, &key, &frame("cam-1", 4 + n as u64, t, vec![person(2, 13.05, 5.05)])).await;
    }
    wait_frames(&s, 15).await;
    let all3: Heatmap = get(&s, &keys::heatmap("foodcourt", "all")).await;
    let second = at(&all3, 12.05, 5.05) - at(&all2, 12.05, 5.05);
    // Settling in over a metre takes two such steps, not one per frame (five would be ~4.5).
    assert!(second > 1.6 && second < 2.0, "two more plots within a metre of 12.05: +{second}");
    // JSON on request.
    let replies = s.get(format!("{}?format=json", keys::tracks("foodcourt"))).await.expect("get");
    let r = tokio::time::timeout(Duration::from_secs(5), replies.recv_async()).await.expect("in time").expect("reply");
    let sample = r.result().expect("ok");
    assert_eq!(node::format_of(sample.encoding()), Format::Json);
    let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).expect("json");
    assert_eq!(v["tracks"].as_array().map(|a| a.len()), Some(1));

    tokio::time::timeout(Duration::from_secs(10), hub.stop()).await.expect("hub stops").expect("run ok");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).expect("report")).expect("json");
    assert_eq!(report["frames_accepted"], 8);
    assert_eq!(report["people_seen"]["fused_tracks"], 2);
    assert!(std::fs::metadata(out.join("heatmap_all.png")).expect("png").len() > 1000);
    std::fs::remove_dir_all(&out).ok();
}

// Long by design: two cleaners split the hall, a third joins and re-splits it, and the
// report compares the planners: one sequence, the lease invariant checked at each step.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_cleaners_split_the_work_and_no_cell_goes_to_two() {
    let (hub, out) = start_hub("split").await;
    let s = hub.session.clone();
    // Two cleaners are alive: their liveliness tokens, as cleaner-agent declares them.
    let _a =
        s.liveliness().declare_token(keys::health("foodcourt", &keys::cleaner_process("ca"))).await.expect("token");
    let _b =
        s.liveliness().declare_token(keys::health("foodcourt", &keys::cleaner_process("cb"))).await.expect("token");
    // People along the south and the north of the hall.
    let key = keys::detections("foodcourt", SourceKind::Camera, "cam-1");
    let people: Vec<Person> =
        (0..10).flat_map(|k| [person(k, 2.0 + k as f32, 1.2), person(100 + k, 2.0 + k as f32, 8.6)]).collect();
    // Soiling is dwell: every second present adds a kernel, so let three seconds pass.
    for (seq, t) in [(1, 0.0), (2, 1.0), (3, 2.0), (4, 3.0)] {
        put(&s, &key, &frame("cam-1", seq, t, people.clone())).await;
    }
    wait_frames(&s, 4).await;
    let ask = |who: &'static str, pos: [f32; 2]| {
        let s = s.clone();
        async move {
            let req = proto::PlanRequest { version: 1, cleaner: who.into(), pos_map_m: Some(pos) };
            let replies = s
                .get(keys::plan("foodcourt", who))
                .payload(proto::encode(&req, Format::Postcard))
                .encoding(Encoding::from(Format::POSTCARD_MIME))
                .timeout(Duration::from_secs(30))
                .await
                .expect("get");
            // Planning is the split of the whole hall: generous for a loaded machine.
            let r = tokio::time::timeout(Duration::from_secs(30), replies.recv_async())
                .await
                .expect("in time")
                .expect("reply");
            let sample = r.result().expect("ok");
            proto::decode::<proto::CleaningPlan>(&sample.payload().to_bytes(), node::format_of(sample.encoding()))
                .expect("plan")
        }
    };
    // Revised plans arrive on the cleaners' plan keys.
    let sub_a = s.declare_subscriber(keys::plan("foodcourt", "ca")).await.expect("sub");
    let sub_b = s.declare_subscriber(keys::plan("foodcourt", "cb")).await.expect("sub");
    let sprayed =
        |p: &proto::CleaningPlan| -> std::collections::BTreeSet<[u32; 2]> { p.cleaned_cells().into_iter().collect() };
    let pa = ask("ca", [2.0, 1.0]).await;
    let pb = ask("cb", [2.0, 9.0]).await;
    assert_eq!((pa.cleaner.as_str(), pb.cleaner.as_str()), ("ca", "cb"));
    let (sa, sb) = (sprayed(&pa), sprayed(&pb));
    assert!(sa.is_disjoint(&sb), "a cell leased twice");
    let (na, nb) = (sa.len() as f64, sb.len() as f64);
    assert!(na > 0.0 && nb > 0.0 && (na - nb).abs() / (na + nb) < 0.25, "unbalanced split {na} / {nb}");
    // Each got one band, south or north, not cells of both: the split is into contiguous
    // shares. (Which band is whose is the planner's choice by time: when ca asks, cb has
    // not said where it is, so the hub has it at the floor's centre.)
    let mean_y = |p: &proto::CleaningPlan| {
        let c: Vec<f64> = p.steps.iter().filter(|s| s.dwell_s > 0.0).map(|s| f64::from(s.pos_map_m[1])).collect();
        c.iter().sum::<f64>() / c.len() as f64
    };
    assert!((mean_y(&pa) - mean_y(&pb)).abs() > 3.0, "{} {}", mean_y(&pa), mean_y(&pb));
    // Plans hold at most `max_plan_s` of work.
    let work = |p: &proto::CleaningPlan| p.steps.iter().map(|s| f64::from(s.dwell_s)).sum::<f64>();
    assert!(work(&pa) <= 300.0 && work(&pb) <= 300.0);
    // A third cleaner asking re-splits the work; whatever the first two were told since,
    // no cell is in two of the three plans.
    // It is alive too: a cleaner without a token would lose its lease at the next tick.
    let _c =
        s.liveliness().declare_token(keys::health("foodcourt", &keys::cleaner_process("cc"))).await.expect("token");
    tokio::time::sleep(Duration::from_millis(300)).await;
    let pc = ask("cc", [8.0, 5.0]).await;
    let latest = |sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
                  mut plan: proto::CleaningPlan| {
        while let Ok(Some(sample)) = sub.try_recv() {
            plan = proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding())).expect("plan");
        }
        plan
    };
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (pa, pb) = (latest(&sub_a, pa), latest(&sub_b, pb));
    let (sa, sb, sc) = (sprayed(&pa), sprayed(&pb), sprayed(&pc));
    assert!(
        sa.is_disjoint(&sb) && sa.is_disjoint(&sc) && sb.is_disjoint(&sc),
        "a cell leased twice: plans {} {} {}, shared {} {} {}",
        pa.plan_id,
        pb.plan_id,
        pc.plan_id,
        sa.intersection(&sb).count(),
        sa.intersection(&sc).count(),
        sb.intersection(&sc).count()
    );
    // At shutdown the report compares the planners on the whole run's heat: seconds.
    tokio::time::timeout(Duration::from_secs(60), hub.stop()).await.expect("hub stops").expect("run ok");
    std::fs::remove_dir_all(&out).ok();
}

/// Frames are delivered to the hub per source, never held against another source's: two
/// cameras sharing one session (one Zenoh timestamp id) whose frames arrive out of their
/// timestamps' order, and a peer on a key of its own carrying cam-1's timestamp id ahead
/// of theirs, lose none of the cameras' frames. (One subscriber over every key had dropped
/// both unseen: Zenoh's `AdvancedSubscriber` keeps the newest timestamp per timestamp id
/// and drops what is not newer.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_source_frames_are_not_dropped_for_another_source_timestamps() {
    use zenoh::time::{Timestamp, NTP64};
    let (hub, out) = start_hub("timestamps").await;
    let s = hub.session.clone();
    let id = *s.new_timestamp().get_id();
    // Milliseconds from now: in the past, or under Zenoh's 500 ms bound on stamps ahead of
    // the receiver's clock (one further ahead is stamped anew by the hub's session).
    let at = |from_now_ms: i64| {
        let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).expect("clock");
        let t = now.as_millis() as i64 + from_now_ms;
        Timestamp::new(NTP64::from(Duration::from_millis(t as u64)), id)
    };
    let stamped = |key: String, f: DetectionFrame, ts: Timestamp| {
        let s = s.clone();
        async move {
            s.put(key, proto::encode(&f, Format::Postcard))
                .encoding(Encoding::from(Format::POSTCARD_MIME))
                .timestamp(ts)
                .await
                .expect("put");
        }
    };
    let (cam1, cam2, cam3) = (
        keys::detections("foodcourt", SourceKind::Camera, "cam-1"),
        keys::detections("foodcourt", SourceKind::Camera, "cam-2"),
        keys::detections("foodcourt", SourceKind::Camera, "cam-3"),
    );
    stamped(cam1.clone(), frame("cam-1", 1, 0.0, vec![person(1, 5.05, 5.05)]), at(-10_000)).await;
    stamped(cam2.clone(), frame("cam-2", 1, 0.0, vec![person(1, 9.05, 5.05)]), at(-20_000)).await;
    stamped(cam3, frame("cam-3", 1, 0.0, vec![person(1, 9.05, 5.05)]), at(300)).await;
    stamped(cam1, frame("cam-1", 2, 0.5, vec![person(1, 5.05, 5.05)]), at(-5_000)).await;
    stamped(cam2, frame("cam-2", 2, 0.5, vec![person(1, 9.05, 5.05)]), at(-4_000)).await;
    let h = wait_frames(&s, 5).await;
    let accepted = |src: &str| h.counters.get(&format!("{}camera/{src}", node::FRAMES_ACCEPTED_PREFIX)).copied();
    assert_eq!((accepted("cam-1"), accepted("cam-2")), (Some(2), Some(2)), "{h:?}");
    assert_eq!(h.rejected.get("unknown_source").copied(), Some(1), "{h:?}");
    tokio::time::timeout(Duration::from_secs(60), hub.stop()).await.expect("hub stops").expect("run ok");
    std::fs::remove_dir_all(&out).ok();
}
