//! `--record FILE.mcap`: the hub writes what it consumed and what it made to an MCAP file.
//!
//! The recorder lives in the hub rather than in a separate process subscribing to
//! `proxemap/**` because a replay must see the inputs exactly as the hub consumed them:
//! in the hub's order, with the arrival times the hub used and the clock ticks it applied.
//! A second subscriber would see its own order and its own times. Every hub input is
//! staged with the recorder while the hub's lock is held, so the file order is the order
//! the state saw, and handed to the writer's bounded channel once the lock is released:
//! when the disk falls behind, the task that recorded waits, not the hub's lock (an input
//! is never dropped from a recording). At most `MAX_CHANNELS` channels are opened; inputs
//! on keys past it go on `KEYED_TOPIC` with their key inside.
//!
//! Channels: every raw wire message on a channel named by its Zenoh key, in its own
//! encoding (`postcard`, or `json` when a peer sent JSON), metadata `proxemap.type` and
//! `proxemap.role` (`hub_input` for what replay feeds back); `/hub/clock` (the hub's
//! ticks) and `/hub/session`; and Foxglove's views: `/people`, `/plans`
//! (`foxglove.SceneUpdate`), `/tf` (`foxglove.FrameTransform`), `/robots/<id>/pose` and
//! `/cleaners/<id>/pose` (`foxglove.PoseInFrame`), `/heatmap/<window>` and
//! `/risk/<window>` (`foxglove.Grid`), `/alerts` (`foxglove.Log`).
//!
//! Crash safety: chunks are small (`CHUNK_BYTES`), built in memory and written whole, and
//! the open chunk is closed and flushed to the OS at least every `FLUSH_EVERY`, so a recorder killed with SIGKILL
//! leaves every message written up to the last flush readable by a linear reader; a
//! clean stop adds the summary and chunk indexes.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context;
use proto::{Alert, CleaningPlan, DetectionFrame, Format, Heatmap, Limits, Progress, RobotPose, Tracks};
use serde_json::{json, Value};

use crate::foxglove as fx;
use crate::state::{Family, HubState};
use crate::ClockMode;

/// Target size of one chunk, uncompressed.
pub const CHUNK_BYTES: u64 = 256 * 1024;
/// The longest a written message waits in memory before it is on disk.
pub const FLUSH_EVERY: Duration = Duration::from_millis(500);
/// Heat and risk grids are recorded once every this many hub seconds (a grid of the demo
/// site is 80 KB; every window every second would be most of the file).
pub const GRID_EVERY_S: u64 = 5;
/// Events waiting for the writer thread before the hub waits for it.
const QUEUE: usize = 8192;
/// Channels one recording opens at most (MCAP ids are u16): a peer inventing keys must
/// not end the recording. Past it, an input goes on `KEYED_TOPIC` with its key inside,
/// so replay still sees it, and a view of an invented robot or cleaner is not recorded.
pub const MAX_CHANNELS: usize = 4096;
/// The one channel of inputs on keys past `MAX_CHANNELS`: each message is a `Keyed`
/// (postcard), encoding `proxemap.keyed`.
pub const KEYED_TOPIC: &str = "/hub/keyed_input";
pub const KEYED_ENCODING: &str = "proxemap.keyed";

/// An input recorded on `KEYED_TOPIC`: its key, wire type and encoding ride along.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Keyed {
    pub key: String,
    /// `DetectionFrame` or `Progress`.
    pub ty: String,
    pub json: bool,
    pub payload: Vec<u8>,
}

/// `proxemap.role` of the channels replay reads back.
pub const ROLE_INPUT: &str = "hub_input";
/// The topic of the hub's clock ticks (JSON `{"now_ns": u64}`).
pub const CLOCK_TOPIC: &str = "/hub/clock";
/// The topic of the publishers inputs come from (JSON `{"key", "publisher"}`), written
/// when a key's publisher changes.
pub const PUBLISHER_TOPIC: &str = "/hub/publisher";
/// The topic of the session header (JSON `{"site", "clock"}`), the first message.
pub const SESSION_TOPIC: &str = "/hub/session";

/// Something to record.
#[derive(Debug)]
pub enum Event {
    /// A detection payload the hub consumed (accepted or not), as it came, and the Zenoh
    /// publisher that sent it.
    Detection {
        key: String,
        format: Format,
        payload: Vec<u8>,
        arrival_ns: u64,
        publisher: Option<String>,
    },
    /// A progress payload the hub consumed.
    Progress {
        key: String,
        format: Format,
        payload: Vec<u8>,
        arrival_ns: u64,
    },
    /// The hub clock moved to `now_ns` (wall clock only; on the source clock frames move it).
    Tick {
        now_ns: u64,
    },
    /// A robot pose seen on the bus (not a hub input).
    RobotPose {
        key: String,
        format: Format,
        payload: Vec<u8>,
        arrival_ns: u64,
    },
    Alert {
        key: String,
        alert: Alert,
    },
    Plan {
        key: String,
        plan: CleaningPlan,
    },
    Tracks(Tracks),
    Map {
        family: Family,
        map: Heatmap,
    },
}

/// A handle on the recording; `off()` records nothing.
#[derive(Debug, Default)]
pub struct Recorder {
    tx: Mutex<Option<SyncSender<Event>>>,
    /// Events handed over under the hub's lock, in the state's order, waiting to go to
    /// the writer once the lock is released (`deliver`): a slow disk makes the task that
    /// recorded wait, never the hub's lock.
    staged: Mutex<Vec<Event>>,
    /// Held while staged events go to the writer, so two deliveries keep their order.
    delivering: Mutex<()>,
    thread: Mutex<Option<JoinHandle<anyhow::Result<u64>>>>,
    /// The hub seconds of the last people and the last grids recorded.
    last_view_sec: Mutex<(u64, u64)>,
}

impl Recorder {
    pub fn off() -> Arc<Recorder> {
        Arc::new(Recorder::default())
    }

    /// Creates `path` and starts the writer thread.
    pub fn create(path: &Path, site_id: &str, clock: ClockMode) -> anyhow::Result<Arc<Recorder>> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = McapOut::new(BufWriter::new(file), path.to_path_buf())?;
        w.session(site_id, clock)?;
        w.flush()?;
        let (tx, rx) = mpsc::sync_channel(QUEUE);
        let thread = std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || writer_loop(w, rx))
            .context("starting the recorder thread")?;
        Ok(Arc::new(Recorder {
            tx: Mutex::new(Some(tx)),
            staged: Mutex::new(Vec::new()),
            delivering: Mutex::new(()),
            thread: Mutex::new(Some(thread)),
            last_view_sec: Mutex::new((0, 0)),
        }))
    }

    pub fn is_on(&self) -> bool {
        node::sync::lock(&self.tx).is_some()
    }

    /// Takes `ev` in the state's order; it goes to the writer at the next `deliver`.
    /// Never waits, so it may be called under the hub's lock.
    pub fn send(&self, ev: Event) {
        if self.is_on() {
            node::sync::lock(&self.staged).push(ev);
        }
    }

    /// Hands every staged event to the writer, in order, waiting while its queue is full.
    /// Called with the hub's lock released (`hub::HubGuard` does it on unlock). After the
    /// writer failed (its error is logged when it ends) or the recording was closed, the
    /// events are dropped.
    pub fn deliver(&self) {
        let _order = node::sync::lock(&self.delivering);
        let events = std::mem::take(&mut *node::sync::lock(&self.staged));
        if events.is_empty() {
            return;
        }
        let mut tx = node::sync::lock(&self.tx);
        let Some(t) = tx.clone() else { return };
        // The sender is cloned so the queue's wait happens without `tx` held.
        drop(tx);
        for ev in events {
            if t.send(ev).is_err() {
                tracing::error!("The recorder stopped; recording ends here");
                tx = node::sync::lock(&self.tx);
                *tx = None;
                return;
            }
        }
    }

    /// Records the hub's views once its clock has reached a new second: the fused people
    /// every second, the heat and risk grids every `GRID_EVERY_S`.
    pub fn views(&self, state: &HubState) {
        if !self.is_on() {
            return;
        }
        let sec = state.now_ns / 1_000_000_000;
        let grids = {
            let mut last = node::sync::lock(&self.last_view_sec);
            if sec <= last.0 {
                return;
            }
            last.0 = sec;
            let due = sec >= last.1 + GRID_EVERY_S;
            if due {
                last.1 = sec;
            }
            due
        };
        self.send(Event::Tracks(state.tracks()));
        if grids {
            self.maps(state);
        }
    }

    /// Records every window of both families as it is now.
    pub fn maps(&self, state: &HubState) {
        for family in [Family::Heat, Family::Risk] {
            for w in state.window_names() {
                if let Some(map) = state.map(family, &w) {
                    self.send(Event::Map { family, map });
                }
            }
        }
    }

    /// Stops taking events; what was sent is still written. Call `finish` to wait for it.
    pub fn close(&self) {
        self.deliver();
        node::sync::lock(&self.tx).take();
    }

    /// Closes the recording, writes its summary and returns how many messages it holds.
    pub fn finish(&self) -> anyhow::Result<u64> {
        self.close();
        let thread = node::sync::lock(&self.thread).take();
        match thread {
            None => Ok(0),
            Some(t) => t.join().map_err(|_| anyhow::anyhow!("the recorder thread panicked"))?,
        }
    }
}

fn writer_loop(mut w: McapOut, rx: Receiver<Event>) -> anyhow::Result<u64> {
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
struct McapOut {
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
    fn new(out: BufWriter<File>, path: PathBuf) -> anyhow::Result<McapOut> {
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

    fn flush(&mut self) -> anyhow::Result<()> {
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

    fn session(&mut self, site_id: &str, clock: ClockMode) -> anyhow::Result<()> {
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

/// The MCAP message encoding of a wire format.
pub fn encoding_name(f: Format) -> &'static str {
    match f {
        Format::Postcard => "postcard",
        Format::Json => "json",
    }
}

pub fn clock_name(c: ClockMode) -> &'static str {
    match c {
        ClockMode::Wall => "wall",
        ClockMode::Source => "source",
    }
}

/// Records the bus traffic the hub itself does not consume: every robot pose, and the
/// alerts other processes raise (robots' alarms; the hub's own come from its outbox).
/// Both shed what does not fit (`record_shed`) rather than hold up Zenoh's reading of the
/// link: a pose flood may thin the recording of poses, never the hub's inputs.
pub async fn record_bus(
    session: &zenoh::Session,
    site_id: &str,
    rec: Arc<Recorder>,
    health: Arc<node::Health>,
) -> anyhow::Result<()> {
    let (poses_sub, mut poses) =
        node::subscriber(session, &proto::keys::robot_pose_any(site_id), 4096, health.clone(), "record_shed").await?;
    let r = rec.clone();
    tokio::spawn(async move {
        let _sub = poses_sub;
        while let Some(sample) = poses.recv().await {
            r.send(Event::RobotPose {
                key: sample.key_expr().as_str().to_string(),
                format: node::format_of(sample.encoding()),
                payload: sample.payload().to_bytes().to_vec(),
                arrival_ns: node::now_ns(),
            });
            r.deliver();
        }
    });
    let (alerts_sub, mut alerts) =
        node::subscriber(session, &proto::keys::alerts(site_id), 4096, health, "record_shed").await?;
    tokio::spawn(async move {
        let _sub = alerts_sub;
        let limits = Limits::default();
        while let Some(sample) = alerts.recv().await {
            let format = node::format_of(sample.encoding());
            match proto::decode_with::<Alert>(&sample.payload().to_bytes(), format, &limits) {
                Ok(alert) if alert.raised_by != proto::keys::HUB_PROCESS => {
                    rec.send(Event::Alert { key: sample.key_expr().as_str().to_string(), alert });
                    rec.deliver();
                }
                Ok(_) => {}
                Err(error) => tracing::debug!(%error, "Unreadable alert not recorded"),
            }
        }
    });
    Ok(())
}
