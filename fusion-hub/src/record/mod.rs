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

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::mpsc::{self, SyncSender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::Context;
use proto::{Alert, CleaningPlan, Format, Heatmap, Limits, Tracks};

use crate::state::{Family, HubState};
use crate::ClockMode;

mod writer;

use writer::{writer_loop, McapOut};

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
