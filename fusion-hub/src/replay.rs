//! `fusion-hub replay FILE.mcap --out DIR`: feeds a recording's hub inputs (detections,
//! progress and clock ticks, in the order the live hub consumed them, with the times it
//! used, and the plans it handed out, whose leases progress is checked against) through
//! the same code the live hub runs (`input.rs`, `HubState`), as fast as the machine
//! goes, then writes every window's heat and risk maps and statistics.
//!
//! Nothing here reads the wall clock or iterates a hash map into an output, so two
//! replays of one file write byte-identical files, and the `all` heatmap equals the one
//! the live hub wrote with `--out` when it stopped.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;
use proto::{Alert, Format, Limits};
use serde::Serialize;
use site::Site;

use crate::plan::Planner;
use crate::record::{Keyed, CLOCK_TOPIC, KEYED_TOPIC, PUBLISHER_TOPIC, ROLE_INPUT, SESSION_TOPIC};
use crate::state::{Family, HubState};
use crate::{input, ClockMode};

/// What a replay did; also written to `DIR/replay.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ReplayReport {
    pub site: String,
    pub clock: String,
    /// Messages read from the file (all channels).
    pub messages: u64,
    pub detections: u64,
    pub accepted: u64,
    /// Refused detection and progress inputs by reason, as the live hub counted them.
    pub rejected: BTreeMap<String, u64>,
    pub progress: u64,
    pub ticks: u64,
    pub alerts: u64,
    /// Hub time at the end of the recording, nanoseconds.
    pub end_ns: u64,
    /// Set when the file ends without its summary (the recorder was killed): the reason
    /// reading stopped. Everything before that point was replayed.
    pub truncated: Option<String>,
}

/// Replays `file` against the site in `site_dir` and writes the outputs to `out`.
///
/// Long by design: one linear pass over the file, one arm per channel kind; the order of its steps
/// is what makes two replays byte-identical, so it reads in one piece.
pub fn replay(site_dir: &Path, file: &Path, out: &Path) -> anyhow::Result<ReplayReport> {
    let site = Site::load(site_dir)?;
    let buf = std::fs::read(file).with_context(|| format!("reading {}", file.display()))?;
    // A finished file says how many messages it holds; a killed recorder's does not.
    let total = mcap::Summary::read(&buf).ok().flatten().and_then(|s| s.stats).map(|s| s.message_count);
    let bar = progress_bar::bar(total, "replay");
    anyhow::ensure!(buf.starts_with(mcap::MAGIC), "{} is not an MCAP file", file.display());
    // No record is longer than the file: a corrupt length is an error, not an overflow.
    let options =
        mcap::sans_io::LinearReaderOptions::default().with_skip_end_magic(true).with_record_length_limit(buf.len());
    let mut stream = mcap::io::MessageReader::new_with_options(std::io::Cursor::new(&buf[..]), options);

    let mut report = ReplayReport { site: site.id().to_string(), ..Default::default() };
    let clock = match stream.next() {
        Some(Ok(m)) if m.channel.topic == SESSION_TOPIC => {
            report.messages += 1;
            let v: serde_json::Value = serde_json::from_slice(&m.data).context("bad session header")?;
            let rec_site = v["site"].as_str().unwrap_or_default();
            anyhow::ensure!(
                rec_site == site.id(),
                "{} was recorded on site {rec_site:?}, not {:?} (pass its --site)",
                file.display(),
                site.id()
            );
            match v["clock"].as_str() {
                Some("wall") => ClockMode::Wall,
                Some("source") => ClockMode::Source,
                other => anyhow::bail!("unknown clock {other:?} in the session header"),
            }
        }
        Some(Err(e)) => return Err(e).with_context(|| format!("reading {}", file.display())),
        _ => anyhow::bail!("{} is not a fusion-hub recording (no {SESSION_TOPIC} first)", file.display()),
    };
    report.clock = crate::record::clock_name(clock).to_string();

    let mut state = HubState::new(&site, clock);
    let mut planner = Planner::new(&site);
    let limits = Limits::default();
    let mut alerts: Vec<Alert> = Vec::new();
    // The publisher each key's inputs come from, as recorded.
    let mut publishers: BTreeMap<String, String> = BTreeMap::new();
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!(file = %file.display(), error = %e, "Recording ends early (recorder killed?); replayed up to here");
                report.truncated = Some(e.to_string());
                break;
            }
        };
        report.messages += 1;
        bar.inc(1);
        let ch = &m.channel;
        let format = if ch.message_encoding == "json" { Format::Json } else { Format::Postcard };
        // The plans the live hub handed out are its output, but the leases later progress
        // is checked against: they are held here as they were there.
        if ch.metadata.get("proxemap.type").map(String::as_str) == Some("CleaningPlan") {
            if let Err(refused) = input::plan(&state, &mut planner, &m.data, format, &limits) {
                *report.rejected.entry(refused.reason().to_string()).or_default() += 1;
            }
            continue;
        }
        if ch.metadata.get("proxemap.role").map(String::as_str) != Some(ROLE_INPUT) {
            continue;
        }
        let outcome = if ch.topic == CLOCK_TOPIC {
            report.ticks += 1;
            // A tick that does not parse is counted; the ticks after it keep the clock.
            match serde_json::from_slice::<serde_json::Value>(&m.data).ok().and_then(|v| v["now_ns"].as_u64()) {
                Some(now) => state.tick(now),
                None => *report.rejected.entry("bad_clock_tick".to_string()).or_default() += 1,
            }
            Ok(())
        } else if ch.topic == PUBLISHER_TOPIC {
            let v: Option<(String, String)> = serde_json::from_slice::<serde_json::Value>(&m.data)
                .ok()
                .and_then(|v| Some((v["key"].as_str()?.to_string(), v["publisher"].as_str()?.to_string())));
            match v {
                Some((key, p)) => {
                    publishers.insert(key, p);
                    Ok(())
                }
                None => Err(input::Refused::Record {
                    why: "a publisher record that does not parse".into(),
                    reason: "bad_publisher_record",
                }),
            }
        } else if ch.topic == KEYED_TOPIC {
            match postcard::from_bytes::<Keyed>(&m.data) {
                Ok(k) => {
                    let format = if k.json { Format::Json } else { Format::Postcard };
                    let input = Input {
                        key: &k.key,
                        ty: Some(k.ty.as_str()),
                        format,
                        data: &k.payload,
                        log_ns: m.log_time,
                        publisher: publishers.get(&k.key).map(String::as_str),
                    };
                    feed(&mut state, &mut planner, &mut report, clock, &limits, input)
                }
                Err(e) => Err(input::Refused::Record { why: e.to_string(), reason: "bad_keyed_input" }),
            }
        } else {
            let format = if ch.message_encoding == "json" { Format::Json } else { Format::Postcard };
            let ty = ch.metadata.get("proxemap.type").map(String::as_str);
            let publisher = publishers.get(&ch.topic).map(String::as_str);
            let input = Input { key: &ch.topic, ty, format, data: &m.data, log_ns: m.log_time, publisher };
            feed(&mut state, &mut planner, &mut report, clock, &limits, input)
        };
        if let Err(refused) = outcome {
            *report.rejected.entry(refused.reason().to_string()).or_default() += 1;
        }
        alerts.append(&mut state.outbox);
    }
    bar.finish_and_clear();
    report.alerts = alerts.len() as u64;
    report.end_ns = state.now_ns;
    write(out, &site, &state, &planner, &alerts, &report).with_context(|| format!("writing to {}", out.display()))?;
    Ok(report)
}

/// One recorded hub input.
struct Input<'a> {
    key: &'a str,
    ty: Option<&'a str>,
    format: Format,
    data: &'a [u8],
    log_ns: u64,
    publisher: Option<&'a str>,
}

/// Feeds one recorded input to the state, as the live hub did.
fn feed(
    state: &mut HubState,
    planner: &mut Planner,
    report: &mut ReplayReport,
    clock: crate::ClockMode,
    limits: &Limits,
    i: Input<'_>,
) -> Result<(), input::Refused> {
    match i.ty {
        Some("DetectionFrame") => {
            report.detections += 1;
            let a = input::Arrived {
                key: i.key,
                payload: i.data,
                format: i.format,
                arrival_ns: i.log_ns,
                publisher: i.publisher,
            };
            let r = input::detection(state, a, clock, limits);
            report.accepted += u64::from(r.is_ok());
            r.map(|_| ())
        }
        Some("Progress") => {
            report.progress += 1;
            input::progress(state, planner, i.key, i.data, i.format, limits)
        }
        _ => Ok(()),
    }
}

/// Every window of both families as JSON and PNG, every window's statistics, the alerts
/// raised, the cleaning totals, and the replay's own counts.
fn write(
    out: &Path,
    site: &Site,
    state: &HubState,
    planner: &Planner,
    alerts: &[Alert],
    report: &ReplayReport,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(out)?;
    for w in state.window_names() {
        for family in [Family::Heat, Family::Risk] {
            let Some(map) = state.map(family, &w) else { continue };
            let png = crate::render::render_png(&site.map, &site.grid, &map.cells, Default::default());
            std::fs::write(out.join(format!("{}_{w}.png", family.name())), png)?;
            std::fs::write(out.join(format!("{}_{w}.json", family.name())), proto::encode(&map, Format::Json))?;
        }
        if let Some(stats) = state.stats(&w) {
            std::fs::write(out.join(format!("stats_{w}.json")), proto::encode(&stats, Format::Json))?;
        }
    }
    std::fs::write(out.join("alerts.json"), serde_json::to_vec_pretty(alerts)?)?;
    std::fs::write(out.join("cleaning.json"), serde_json::to_vec_pretty(&planner.totals())?)?;
    std::fs::write(out.join("replay.json"), serde_json::to_vec_pretty(report)?)?;
    Ok(())
}
