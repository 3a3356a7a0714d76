//! `proxemap-tools hub-fuzz`: hostile input against a live hub. Sends malformed payloads on the
//! detection keys (random bytes, truncated and mutated valid frames, huge counts, bad
//! JSON, frames naming another source) and then checks, through the hub's own health and
//! heatmap queryables, that the hub still answers, counted every payload as a reject, and
//! that no window of its heatmap moved.
//!
//! Every payload is checked here first: only what the strict decoder refuses (or a frame
//! whose named source differs from its key, which the hub always refuses) is sent, so
//! "every payload refused" is the exact expectation.

use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{keys, DetectionFrame, Format, Health, Heatmap, Limits, MaskState, Person, Posture, Source, SourceKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;

/// What a fuzz run did and saw.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FuzzReport {
    pub sent: u64,
    /// Payloads per kind.
    pub kinds: std::collections::BTreeMap<&'static str, u64>,
    /// Growth of the hub's `rejected` counters, total and per reason.
    pub rejected: u64,
    pub rejected_by_reason: std::collections::BTreeMap<String, u64>,
    pub frames_accepted_before: u64,
    pub frames_accepted_after: u64,
    pub heatmaps_unchanged: bool,
    pub seconds: f64,
}

impl FuzzReport {
    /// The verdict: every payload refused and counted, no heat moved.
    pub fn ok(&self) -> bool {
        self.rejected == self.sent
            && self.heatmaps_unchanged
            && self.frames_accepted_after == self.frames_accepted_before
    }
}

/// A valid frame of a camera, the seed of the mutations.
fn person(rng: &mut ChaCha8Rng, track: u64) -> Person {
    Person {
        track,
        pos_map_m: [rng.gen_range(1.0..15.0), rng.gen_range(1.0..11.0)],
        facing_rad: rng.gen_range(-3.0..3.0),
        facing_conf: rng.gen_range(0.0..1.0),
        height_m: Some(rng.gen_range(1.4..1.9)),
        shoulder_m: None,
        hip_m: None,
        posture: Posture::Standing,
        mask: MaskState::Unknown,
        conf: 0.9,
    }
}

fn valid_frame(rng: &mut ChaCha8Rng, id: &str) -> DetectionFrame {
    let people = (0..rng.gen_range(0..6)).map(|k| person(rng, k)).collect();
    DetectionFrame {
        version: proto::VERSION,
        source: Source { kind: SourceKind::Camera, id: id.to_string() },
        seq: rng.gen_range(1..u64::MAX / 2),
        stamp_ns: node::now_ns(),
        robot_pose: None,
        people,
    }
}

/// One hostile payload: (kind, bytes, json?). Loops until the payload is one the hub
/// must refuse.
fn payload(rng: &mut ChaCha8Rng, key_id: &str, other_id: &str) -> (&'static str, Vec<u8>, bool) {
    let limits = Limits::default();
    loop {
        let (kind, bytes, json): (&'static str, Vec<u8>, bool) = match rng.gen_range(0..8) {
            0 => {
                let n = rng.gen_range(0..300);
                ("random_bytes", (0..n).map(|_| rng.gen()).collect(), false)
            }
            1 => {
                let b = proto::encode(&valid_frame(rng, key_id), Format::Postcard);
                let cut = rng.gen_range(0..b.len().max(1));
                ("truncated", b[..cut].to_vec(), false)
            }
            2 => {
                let mut b = proto::encode(&valid_frame(rng, key_id), Format::Postcard);
                for _ in 0..rng.gen_range(1..4) {
                    let k = rng.gen_range(0..b.len());
                    b[k] = rng.gen();
                }
                ("mutated", b, false)
            }
            3 => {
                // A frame header followed by a people count of up to 2^63: the decoder
                // must neither allocate it nor hang.
                let f = DetectionFrame { people: Vec::new(), ..valid_frame(rng, key_id) };
                let mut b = proto::encode(&f, Format::Postcard);
                b.pop(); // the empty people vec's length byte
                let mut n: u64 = rng.gen_range(513..u64::MAX / 2);
                while n >= 0x80 {
                    b.push((n as u8) | 0x80);
                    n >>= 7;
                }
                b.push(n as u8);
                ("huge_count", b, false)
            }
            4 => {
                let mut b = proto::encode(&valid_frame(rng, key_id), Format::Json);
                let cut = rng.gen_range(0..b.len().max(1));
                b.truncate(cut);
                ("bad_json", b, true)
            }
            5 => {
                let s = match rng.gen_range(0..5) {
                    0 => format!("{{\"version\":1,\"source\":{{\"kind\":\"camera\",\"id\":\"{key_id}\"}},\"seq\":\"x\"}}"),
                    1 => "[1,2,3".to_string(),
                    2 => format!(
                        "{{\"version\":1,\"source\":{{\"kind\":\"camera\",\"id\":\"{key_id}\"}},\"seq\":1,\"stamp_ns\":1,\"people\":[{{\"track\":1,\"pos_map_m\":[1e39,2],\"conf\":1}}]}}"
                    ),
                    3 => "null".to_string(),
                    _ => "{\"version\":1e999}".to_string(),
                };
                ("bad_json", s.into_bytes(), true)
            }
            6 => {
                // Too many people: a valid encoding the bounds refuse.
                let mut f = valid_frame(rng, key_id);
                let p = person(rng, 1);
                f.people = vec![p; limits.max_people + 1 + rng.gen_range(0..100)];
                ("too_many_people", proto::encode(&f, Format::Postcard), false)
            }
            _ => {
                // Well-formed, but naming another source than its key: always refused.
                let f = valid_frame(rng, other_id);
                return ("impersonation", proto::encode(&f, Format::Postcard), false);
            }
        };
        let fmt = if json { Format::Json } else { Format::Postcard };
        if proto::decode_with::<DetectionFrame>(&bytes, fmt, &limits).is_err() {
            return (kind, bytes, json);
        }
    }
}

pub async fn hub_health(s: &zenoh::Session, site: &str) -> anyhow::Result<Health> {
    let key = keys::health(site, keys::HUB_PROCESS);
    let replies = s.get(&key).timeout(Duration::from_secs(5)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            return node::decode_bytes(sample.payload(), sample.encoding(), &Limits::default()).context("hub health");
        }
    }
    anyhow::bail!("the hub does not answer {key}")
}

async fn heatmaps(s: &zenoh::Session, site: &str) -> anyhow::Result<Vec<Heatmap>> {
    let replies =
        s.get(keys::heatmap(site, "all")).timeout(Duration::from_secs(5)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut out = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            out.push(node::decode_bytes(sample.payload(), sample.encoding(), &Limits::default())?);
        }
    }
    anyhow::ensure!(!out.is_empty(), "the hub does not answer its heatmap");
    Ok(out)
}

/// Sends `count` hostile payloads (seeded by `seed`) on the detection keys of `site`'s
/// cameras through `session`, then waits for the hub to have handled them all.
pub async fn fuzz(session: &zenoh::Session, site: &site::Site, count: u64, seed: u64) -> anyhow::Result<FuzzReport> {
    let site_id = site.id();
    let cams: Vec<String> = site.config.cameras.iter().map(|c| c.id.clone()).collect();
    anyhow::ensure!(!cams.is_empty(), "the site has no camera");
    let before = hub_health(session, site_id).await?;
    let maps_before = heatmaps(session, site_id).await?;
    let accepted = |h: &Health| h.counters.get("frames_accepted").copied().unwrap_or(0);
    let mut pubs = Vec::new();
    for id in &cams {
        let key = keys::detections(site_id, SourceKind::Camera, id);
        pubs.push(
            session
                .declare_publisher(key)
                .congestion_control(CongestionControl::Block)
                .await
                .map_err(|e| anyhow::anyhow!("{e}"))?,
        );
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut kinds = std::collections::BTreeMap::new();
    let start = Instant::now();
    for n in 0..count {
        let k = (n as usize) % cams.len();
        let other = &cams[(k + 1) % cams.len()];
        let other = if other == &cams[k] { "stranger" } else { other.as_str() };
        let (kind, bytes, json) = payload(&mut rng, &cams[k], other);
        *kinds.entry(kind).or_insert(0) += 1;
        let fmt = if json { Format::Json } else { Format::Postcard };
        pubs[k].put(bytes).encoding(Encoding::from(fmt.mime())).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        if n % 100_000 == 99_999 {
            tracing::info!(sent = n + 1, "Fuzzing");
        }
    }
    // Wait until the hub has handled everything (or stops making progress).
    let mut last = (before.frames_in, Instant::now());
    let after = loop {
        let h = hub_health(session, site_id).await?;
        if h.frames_in >= before.frames_in + count {
            break h;
        }
        if h.frames_in != last.0 {
            last = (h.frames_in, Instant::now());
        } else if last.1.elapsed() > Duration::from_secs(20) {
            break h;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let maps_after = heatmaps(session, site_id).await?;
    let mut rejected_by_reason = std::collections::BTreeMap::new();
    for (reason, n) in &after.rejected {
        let d = n - before.rejected.get(reason).copied().unwrap_or(0);
        if d > 0 {
            rejected_by_reason.insert(reason.clone(), d);
        }
    }
    let cells = |m: &[Heatmap]| m.iter().map(|h| (h.window.clone(), h.cells.clone())).collect::<Vec<_>>();
    Ok(FuzzReport {
        sent: count,
        kinds,
        rejected: rejected_by_reason.values().sum(),
        rejected_by_reason,
        frames_accepted_before: accepted(&before),
        frames_accepted_after: accepted(&after),
        heatmaps_unchanged: cells(&maps_before) == cells(&maps_after),
        seconds: start.elapsed().as_secs_f64(),
    })
}
