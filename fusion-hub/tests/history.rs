//! History through the wire: an in-process hub on the source clock fed twelve minutes of
//! frames, then asked `history/{stats,zones,heatmap,risk}` with Zenoh's `_time` selector;
//! stopped and started again on the same store, it answers the same minutes.

use std::path::Path;
use std::time::Duration;

use proto::{keys, DetectionFrame, Format, Health, Heatmap, MaskState, Person, Source, SourceKind};
use zenoh::bytes::Encoding;

/// 2027-01-15T08:00:00Z, on a 5-minute step.
const T0_S: u64 = 1_800_000_000;
const MINUTES: u64 = 12;

fn frame(seq: u64, t_s: u64, people: Vec<Person>) -> DetectionFrame {
    DetectionFrame {
        version: 1,
        source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
        seq,
        stamp_ns: (T0_S + t_s) * 1_000_000_000,
        robot_pose: None,
        people,
    }
}

/// Two people close together in the seating zone without masks (risk), walking slowly
/// along x so the re-plot rule keeps adding heat; a third at the stalls for the first six
/// minutes only.
fn people(t_s: u64) -> Vec<Person> {
    let x = 3.0 + (t_s % 60) as f32 * 0.1;
    let mut p = vec![
        Person::standing(1, [x, 5.0], MaskState::Unmasked, 0.9),
        Person::standing(2, [x, 5.6], MaskState::Unmasked, 0.9),
    ];
    if t_s < 360 {
        p.push(Person::standing(3, [8.0, 10.0], MaskState::Masked, 0.9));
    }
    // Someone comes in through the south door at 2 min, crossing its line (y = 1 m), and
    // goes out again at 4 min.
    if (120..=240).contains(&t_s) {
        let y = if t_s < 180 { 0.4 + (t_s - 120) as f32 * 0.05 } else { 3.4 - (t_s - 180) as f32 * 0.05 };
        p.push(Person::standing(4, [7.5, y], MaskState::Masked, 0.9));
    }
    p
}

/// Every reply to `sel`: the decoded values, and the error replies' texts.
async fn get_all<T: serde::de::DeserializeOwned + proto::Validate>(
    s: &zenoh::Session,
    sel: &str,
) -> (Vec<T>, Vec<String>) {
    let replies = s.get(sel).timeout(Duration::from_secs(10)).await.expect("get");
    let (mut ok, mut err) = (Vec::new(), Vec::new());
    while let Ok(r) = replies.recv_async().await {
        match r.result() {
            Ok(sample) => ok.push(
                proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding())).expect("valid reply"),
            ),
            Err(e) => err.push(e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default()),
        }
    }
    (ok, err)
}

async fn get<T: serde::de::DeserializeOwned + proto::Validate>(s: &zenoh::Session, sel: &str) -> T {
    let (mut ok, err) = get_all::<T>(s, sel).await;
    assert!(err.is_empty(), "{sel}: error replies {err:?}");
    assert_eq!(ok.len(), 1, "{sel}: one reply");
    ok.remove(0)
}

async fn hub_health(s: &zenoh::Session) -> Health {
    get(s, &keys::health("foodcourt", keys::HUB_PROCESS)).await
}

fn rfc(t_s: u64) -> String {
    fusion_hub::history::query::rfc3339((T0_S + t_s) * 1_000_000_000)
}

fn sel(what: &str, from_s: u64, to_s: u64) -> String {
    format!("{}?_time=[{}..{}[", keys::history("foodcourt", what), rfc(from_s), rfc(to_s))
}

fn at(m: &Heatmap, x: f64, y: f64) -> f32 {
    let i = ((x - m.origin_m[0]) / m.resolution_m) as usize;
    let j = ((y - m.origin_m[1]) / m.resolution_m) as usize;
    m.cells[j * m.width as usize + i]
}

async fn start(store: &Path) -> fusion_hub::in_process::InProcess {
    let site = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt");
    let resilience = fusion_hub::ResilienceArgs { history: Some(store.to_path_buf()), ..Default::default() };
    fusion_hub::in_process::start_with(&site, fusion_hub::ClockMode::Source, None, resilience, Duration::from_secs(20))
        .await
        .expect("hub up")
}

// Long by design: one store built by one run, read while live, then read again by a second
// hub on the same file.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn history_answers_time_ranges_and_outlives_the_hub() {
    let dir = std::env::temp_dir().join(format!("proxemap-history-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = dir.join("history.redb");
    let hub = start(&store).await;
    let s = hub.session.clone();
    let key = keys::detections("foodcourt", SourceKind::Camera, "cam-1");
    let n = MINUTES * 60 + 1;
    for t in 0..n {
        let f = frame(t + 1, t, people(t));
        s.put(&key, proto::encode(&f, Format::Postcard))
            .encoding(Encoding::from(Format::POSTCARD_MIME))
            .await
            .expect("put");
        if t % 100 == 0 {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    let until = std::time::Instant::now() + Duration::from_secs(30);
    while hub_health(&s).await.frames_in < n {
        assert!(std::time::Instant::now() < until, "the hub never took every frame");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // Minutes: every one of the twelve, whole, with the people counted per zone.
    let h: proto::StatsHistory = get(&s, &sel("stats", 0, MINUTES * 60)).await;
    let starts: Vec<u64> = h.minutes.iter().map(|m| m.start_ns / 1_000_000_000 - T0_S).collect();
    assert_eq!(starts, (0..MINUTES).map(|m| m * 60).collect::<Vec<_>>());
    let full = &h.minutes[..MINUTES as usize - 1];
    assert!(full.iter().all(|m| m.seconds >= 59), "{:?}", h.minutes.iter().map(|m| m.seconds).collect::<Vec<_>>());
    let first = &h.minutes[1];
    assert!((first.people_mean - 3.0).abs() < 0.1, "minute 1: {} people on average", first.people_mean);
    assert_eq!(h.minutes[2].lines.iter().find(|l| l.line == "south-door").map(|l| l.entries), Some(1));
    let zone = |m: &proto::MinuteStats, z: &str| m.zones.iter().find(|x| x.zone == z).expect("zone").clone();
    assert!((zone(first, "seating").people_mean - 2.0).abs() < 0.1 && zone(first, "stalls").people_peak == 1);
    assert!(zone(&h.minutes[8], "stalls").people_peak == 0, "the third person left at 6 min");
    assert!(first.violations_mean > 0.9 && first.mask_share.unmasked > 0.6, "{first:?}");
    // Nothing of a person is in history: no track ids, no positions.
    let json = serde_json::to_string(&h).expect("json");
    assert!(!json.contains("pos_map_m") && !json.contains("\"id\""), "{json:.300}");

    // A range cuts the minutes it overlaps; the zones' series agree with the minutes.
    let h: proto::StatsHistory = get(&s, &sel("stats", 120, 300)).await;
    assert_eq!(h.minutes.len(), 3);
    let z: proto::ZonesHistory = get(&s, &sel("zones", 0, 360)).await;
    let stalls = z.zones.iter().find(|x| x.zone == "stalls").expect("stalls");
    assert_eq!(stalls.minutes.len(), 6);
    assert!((stalls.people_mean - 1.0).abs() < 0.05, "stalls mean {}", stalls.people_mean);
    assert_eq!(z.seconds, 360);
    let door = z.lines.iter().find(|l| l.line == "south-door").expect("the south door's line");
    assert_eq!((door.entries, door.exits), (1, 1), "{door:?}");
    assert_eq!(door.minutes.iter().map(|m| (m.entries, m.exits)).filter(|c| *c != (0, 0)).count(), 2);
    // The stalls visit ended at 6 min (after the grace): it is not in 0..6 min, it is in 0..7.
    assert_eq!(stalls.visits, 0);
    let z: proto::ZonesHistory = get(&s, &sel("zones", 0, 420)).await;
    let stalls = z.zones.iter().find(|x| x.zone == "stalls").expect("stalls");
    assert_eq!(stalls.visits, 1);
    assert!((stalls.dwell_median_s - 360.0).abs() <= 2.0, "stalls dwell {}", stalls.dwell_median_s);
    assert_eq!(stalls.dwell_hist.iter().sum::<u32>(), 1);

    // Grids: heat over the first step where the two walked, none at the empty counter;
    // risk averaged per second.
    let heat: Heatmap = get(&s, &sel("heatmap", 0, 300)).await;
    assert_eq!(heat.window, format!("{}..{}", rfc(0), rfc(300)));
    assert!(
        at(&heat, 5.0, 5.0) > 1.0 && at(&heat, 13.5, 3.0) == 0.0,
        "{} {}",
        at(&heat, 5.0, 5.0),
        at(&heat, 13.5, 3.0)
    );
    let risk: Heatmap = get(&s, &sel("risk", 0, 600)).await;
    assert!(risk.window.ends_with(&rfc(600)) && at(&risk, 5.0, 5.3) > 0.0);
    let png = s.get(format!("{};format=png", sel("heatmap", 0, 600))).await.expect("get");
    let png = png.recv_async().await.expect("reply").into_result().expect("png");
    assert!(png.payload().to_bytes().starts_with(b"\x89PNG"));

    // Bad ranges are refused with a reason, and counted.
    let (ok, err) =
        get_all::<proto::StatsHistory>(&s, &format!("{}?_time=yesterday", keys::history("foodcourt", "stats"))).await;
    assert!(ok.is_empty() && err.len() == 1 && err[0].contains("_time=yesterday"), "{err:?}");
    let (_, err) = get_all::<Heatmap>(&s, &sel("heatmap", 100_000, 100_600)).await;
    assert!(err.len() == 1 && err[0].contains("no heatmap history"), "{err:?}");
    assert_eq!(hub_health(&s).await.rejected.get("history_bad_time"), Some(&1));

    // Stopped (the open minute is written) and started again: the same minutes come back.
    hub.stop().await.expect("hub stops cleanly");
    let hub = start(&store).await;
    let s = hub.session.clone();
    let again: proto::StatsHistory = get(&s, &sel("stats", 0, MINUTES * 60 + 60)).await;
    assert_eq!(again.minutes.len(), MINUTES as usize + 1, "twelve minutes and the last frame's");
    assert_eq!(again.minutes[1], first.clone());
    let heat2: Heatmap = get(&s, &sel("heatmap", 0, 300)).await;
    // The store keeps 12 bits of each step's maximum.
    let max = heat.cells.iter().copied().fold(0.0f32, f32::max);
    let worst = heat.cells.iter().zip(&heat2.cells).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(heat2.cells.len() == heat.cells.len() && worst <= max / 4000.0, "worst {worst} of {max}");
    hub.stop().await.expect("hub stops cleanly");
    let _ = std::fs::remove_dir_all(&dir);
}
