//! The writer thread's side of the recorder: the MCAP file with its schema and channel
//! tables, chunked and flushed as the module's crash-safety note says.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::Instant;

use anyhow::Context;
use proto::{DetectionFrame, Format, Limits, Progress, RobotPose};
use serde_json::{json, Value};

use crate::foxglove as fx;
use crate::ClockMode;

use super::*;

pub(super) fn writer_loop(mut w: McapOut, rx: Receiver<Event>) -> anyhow::Result<u64> {
    let mut flushed = Instant::now();
    loop {
        match rx.recv_timeout(FLUSH_EVERY) {
            Ok(ev) => {
                if let Err(error) = w.event(ev) {
                    tracing::error!(file = %w.path.display(), %error, "Recording failed");
                    return Err(error);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if flushed.elapsed() >= FLUSH_EVERY {
            w.flush()?;
            flushed = Instant::now();
        }
    }
    let n = w.messages;
    w.finish()?;
    Ok(n)
}

/// The MCAP writer with its schema and channel tables.
pub(super) struct McapOut {
    w: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    schemas: HashMap<String, u16>,
    channels: HashMap<(String, String), u16>,
    /// The publisher last recorded per key.
    publishers: HashMap<String, String>,
    messages: u64,
    limits: Limits,
}

impl McapOut {
    pub(super) fn new(out: BufWriter<File>, path: PathBuf) -> anyhow::Result<McapOut> {
        let w = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
            // Chunks are built in memory and written whole: a seeking writer streams a chunk
            // to the file under a placeholder length it patches at the end, which a crash
            // would leave behind as a chunk "of 2^64 bytes" that no reader gets past.
            .disable_seeking(true)
            .profile("")
            .library(concat!("proxemap fusion-hub ", env!("CARGO_PKG_VERSION")))
            .create(out)?;
        Ok(McapOut {
            w,
            path,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            publishers: HashMap::new(),
            messages: 0,
            limits: Limits::default(),
        })
    }

    pub(super) fn flush(&mut self) -> anyhow::Result<()> {
        self.w.flush().with_context(|| format!("flushing {}", self.path.display()))
    }

    fn finish(&mut self) -> anyhow::Result<()> {
        self.w.finish().with_context(|| format!("finishing {}", self.path.display()))?;
        Ok(())
    }

    fn schema(&mut self, name: &str) -> anyhow::Result<u16> {
        if let Some(&id) = self.schemas.get(name) {
            return Ok(id);
        }
        let body = fx::schema(name).unwrap_or_else(|| proxemap_schema(name));
        let id = self.w.add_schema(name, "jsonschema", &serde_json::to_vec(&body)?)?;
        self.schemas.insert(name.to_string(), id);
        Ok(id)
    }

    /// The channel of `topic` in `encoding`: JSON channels carry the schema `schema`,
    /// raw wire channels none (postcard has no schema language), only metadata.
    fn channel(
        &mut self,
        topic: &str,
        encoding: &str,
        schema: Option<&str>,
        meta: &[(&str, &str)],
    ) -> anyhow::Result<Option<u16>> {
        if let Some(&id) = self.channels.get(&(topic.to_string(), encoding.to_string())) {
            return Ok(Some(id));
        }
        if self.channels.len() >= MAX_CHANNELS {
            return Ok(None);
        }
        self.own_channel(topic, encoding, schema, meta).map(Some)
    }

    /// The channel of one of the hub's own topics, opened before the table can fill.
    fn own_channel(
        &mut self,
        topic: &str,
        encoding: &str,
        schema: Option<&str>,
        meta: &[(&str, &str)],
    ) -> anyhow::Result<u16> {
        if let Some(&id) = self.channels.get(&(topic.to_string(), encoding.to_string())) {
            return Ok(id);
        }
        let schema_id = match schema {
            Some(s) => self.schema(s)?,
            None => 0,
        };
        let meta: BTreeMap<String, String> = meta.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        let id = self.w.add_channel(schema_id, topic, encoding, &meta)?;
        self.channels.insert((topic.to_string(), encoding.to_string()), id);
        Ok(id)
    }

    fn put(&mut self, channel_id: u16, log_ns: u64, publish_ns: u64, data: &[u8]) -> anyhow::Result<()> {
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.messages as u32,
            log_time: log_ns,
            publish_time: publish_ns,
        };
        self.w.write_to_known_channel(&header, data)?;
        self.messages += 1;
        Ok(())
    }

    /// A view on one of the JSON topics; once the channel table is full, views on new
    /// topics are left out (they are for looking at, replay does not read them).
    fn json(&mut self, topic: &str, schema: &str, log_ns: u64, v: &Value) -> anyhow::Result<()> {
        match self.channel(topic, "json", Some(schema), &[])? {
            Some(ch) => self.put(ch, log_ns, log_ns, &serde_json::to_vec(v)?),
            None => Ok(()),
        }
    }

    fn raw(
        &mut self,
        key: &str,
        format: Format,
        ty: &str,
        role: &str,
        log_ns: u64,
        payload: &[u8],
    ) -> anyhow::Result<()> {
        let enc = encoding_name(format);
        match self.channel(key, enc, None, &[("proxemap.type", ty), ("proxemap.role", role)])? {
            Some(ch) => self.put(ch, log_ns, log_ns, payload),
            None if role == ROLE_INPUT => {
                let ch = self.own_channel(KEYED_TOPIC, KEYED_ENCODING, None, &[("proxemap.role", ROLE_INPUT)])?;
                let keyed = Keyed {
                    key: key.to_string(),
                    ty: ty.to_string(),
                    json: format == Format::Json,
                    payload: payload.to_vec(),
                };
                let bytes = postcard::to_stdvec(&keyed)?;
                self.put(ch, log_ns, log_ns, &bytes)
            }
            None => Ok(()),
        }
    }

    /// Records which Zenoh publisher the next inputs on `key` come from, when it changed
    /// (replay gives the hub the same publishers, so restarts count the same).
    fn publisher(&mut self, key: &str, publisher: Option<String>, log_ns: u64) -> anyhow::Result<()> {
        let Some(p) = publisher else { return Ok(()) };
        if self.publishers.get(key) == Some(&p) {
            return Ok(());
        }
        let ch =
            self.own_channel(PUBLISHER_TOPIC, "json", Some("proxemap.Publisher"), &[("proxemap.role", ROLE_INPUT)])?;
        self.put(ch, log_ns, log_ns, &serde_json::to_vec(&json!({"key": key, "publisher": p}))?)?;
        // Bounded: past the cap, every change is written again (still exact for replay).
        if self.publishers.len() < MAX_CHANNELS || self.publishers.contains_key(key) {
            self.publishers.insert(key.to_string(), p);
        }
        Ok(())
    }

    pub(super) fn session(&mut self, site_id: &str, clock: ClockMode) -> anyhow::Result<()> {
        let clock = clock_name(clock);
        let v = json!({"site": site_id, "clock": clock, "version": proto::VERSION});
        let ch = self.own_channel(SESSION_TOPIC, "json", Some("proxemap.Session"), &[])?;
        self.put(ch, 0, 0, &serde_json::to_vec(&v)?)?;
        // Opened first, so they exist however many keys peers invent.
        self.own_channel(CLOCK_TOPIC, "json", Some("proxemap.Clock"), &[("proxemap.role", ROLE_INPUT)])?;
        self.own_channel(PUBLISHER_TOPIC, "json", Some("proxemap.Publisher"), &[("proxemap.role", ROLE_INPUT)])?;
        self.own_channel(KEYED_TOPIC, KEYED_ENCODING, None, &[("proxemap.role", ROLE_INPUT)])?;
        let metadata = [("site".to_string(), site_id.to_string()), ("clock".to_string(), clock.to_string())];
        self.w.write_metadata(&mcap::records::Metadata { name: "proxemap".into(), metadata: metadata.into() })?;
        Ok(())
    }

    fn event(&mut self, ev: Event) -> anyhow::Result<()> {
        match ev {
            Event::Detection { key, format, payload, arrival_ns, publisher } => {
                self.publisher(&key, publisher, arrival_ns)?;
                self.raw(&key, format, "DetectionFrame", ROLE_INPUT, arrival_ns, &payload)?;
                // A robot's frames carry its pose: the robot shows in the scene too.
                if let Ok(f) = proto::decode_with::<DetectionFrame>(&payload, format, &self.limits) {
                    if let Some(p) = f.robot_pose {
                        let id = format!("robot/{}", f.source.id);
                        self.place(&id, f.stamp_ns, p.pos_map_m[0].into(), p.pos_map_m[1].into(), p.yaw_rad.into())?;
                    }
                }
            }
            Event::Progress { key, format, payload, arrival_ns } => {
                self.raw(&key, format, "Progress", ROLE_INPUT, arrival_ns, &payload)?;
                if let Ok(p) = proto::decode_with::<Progress>(&payload, format, &self.limits) {
                    let id = format!("cleaner/{}", p.cleaner);
                    let [x, y] = p.pos_map_m;
                    self.place(&id, arrival_ns, f64::from(x), f64::from(y), 0.0)?;
                }
            }
            Event::Tick { now_ns } => {
                let ch =
                    self.own_channel(CLOCK_TOPIC, "json", Some("proxemap.Clock"), &[("proxemap.role", ROLE_INPUT)])?;
                self.put(ch, now_ns, now_ns, &serde_json::to_vec(&json!({"now_ns": now_ns}))?)?;
            }
            Event::RobotPose { key, format, payload, arrival_ns } => {
                self.raw(&key, format, "RobotPose", "traffic", arrival_ns, &payload)?;
                if let Ok(p) = proto::decode_with::<RobotPose>(&payload, format, &self.limits) {
                    let id = format!("robot/{}", p.robot);
                    let q = p.pose;
                    self.place(&id, p.stamp_ns, q.pos_map_m[0].into(), q.pos_map_m[1].into(), q.yaw_rad.into())?;
                }
            }
            Event::Alert { key, alert } => {
                let bytes = proto::encode(&alert, Format::Postcard);
                self.raw(&key, Format::Postcard, "Alert", "output", alert.stamp_ns, &bytes)?;
                self.json("/alerts", fx::LOG, alert.stamp_ns, &fx::log(&alert))?;
            }
            Event::Plan { key, plan } => {
                let bytes = proto::encode(&plan, Format::Postcard);
                self.raw(&key, Format::Postcard, "CleaningPlan", "output", plan.stamp_ns, &bytes)?;
                self.json("/plans", fx::SCENE_UPDATE, plan.stamp_ns, &fx::plan(&plan))?;
            }
            Event::Tracks(t) => self.json("/people", fx::SCENE_UPDATE, t.stamp_ns, &fx::people(&t))?,
            Event::Map { family, map } => {
                let topic = format!("/{}/{}", family.name(), map.window);
                self.json(&topic, fx::GRID, map.stamp_ns, &fx::grid(&map))?;
            }
        }
        Ok(())
    }

    /// A robot or cleaner (`id` = `robot/<id>` or `cleaner/<id>`) at a map pose: its
    /// transform on `/tf` and its pose on `/<kind>s/<id>/pose`.
    fn place(&mut self, id: &str, ns: u64, x: f64, y: f64, theta: f64) -> anyhow::Result<()> {
        self.json("/tf", fx::FRAME_TRANSFORM, ns, &fx::frame_transform(ns, id, x, y, theta))?;
        let (kind, name) = id.split_once('/').unwrap_or(("robot", id));
        let topic = format!("/{kind}s/{name}/pose");
        self.json(&topic, fx::POSE_IN_FRAME, ns, &fx::pose_in_frame(ns, x, y, theta))
    }
}

/// The JSON schemas of the hub's own JSON channels.
fn proxemap_schema(name: &str) -> Value {
    let int = json!({"type": "integer"});
    let s = json!({"type": "string"});
    let props = match name {
        "proxemap.Clock" => json!({"now_ns": int}),
        "proxemap.Publisher" => json!({"key": s, "publisher": s}),
        _ => json!({"site": s, "clock": s, "version": int}),
    };
    json!({"title": name, "type": "object", "properties": props})
}
