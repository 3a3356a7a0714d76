//! The hub's on-disk snapshot: what frames have built up (`state::Persisted`), written
//! periodically so a hub killed at any moment restarts where it was, and the sources'
//! replay buffers fill in the frames since.
//!
//! File layout: the magic `PXMSNAP\0`, the format version (u32 LE), the payload's length
//! (u64 LE) and CRC-32 (u32 LE), then the payload (postcard). It is written to a
//! temporary file in the same directory, synced, and renamed over the old one, so a crash
//! mid-write leaves the previous snapshot whole.

use std::io::Write;
use std::path::Path;

use crate::alerts::AlertBook;
use crate::clock::SourceClocks;
use crate::fusion::Fusion;
use crate::state::HubState;
use crate::stats::Samples;
use crate::windows::{SparseGrid, Windows, WindowsState, WindowsTaken};
use crate::ClockMode;

const MAGIC: &[u8; 8] = b"PXMSNAP\0";
/// Bumped whenever `Persisted` changes shape; an older file is refused, not misread.
pub const FORMAT_VERSION: u32 = 4;
const HEADER: usize = 8 + 4 + 8 + 4;

/// Why a snapshot could not be read; `reason()` names its health counter.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("reading {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{0} is not a Proxemap snapshot (bad magic or too short)")]
    NotASnapshot(String),
    #[error("{path} has format version {found}, this hub reads {FORMAT_VERSION}")]
    Version { path: String, found: u32 },
    #[error("{path} is corrupt: {why}")]
    Corrupt { path: String, why: String },
}

impl SnapshotError {
    pub fn reason(&self) -> &'static str {
        match self {
            SnapshotError::Io { .. } => "snapshot_io",
            SnapshotError::NotASnapshot(_) => "snapshot_not_a_snapshot",
            SnapshotError::Version { .. } => "snapshot_version",
            SnapshotError::Corrupt { .. } => "snapshot_corrupt",
        }
    }
}

/// Encodes `p` in the file layout above.
pub fn encode(p: &Persisted) -> anyhow::Result<Vec<u8>> {
    Ok(with_header(&postcard::to_stdvec(p)?))
}

/// A payload behind the header.
fn with_header(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Decodes a snapshot file's bytes; `path` only names it in errors.
pub fn decode(bytes: &[u8], path: &str) -> Result<Persisted, SnapshotError> {
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return Err(SnapshotError::NotASnapshot(path.into()));
    }
    let u32_at = |k: usize| u32::from_le_bytes([bytes[k], bytes[k + 1], bytes[k + 2], bytes[k + 3]]);
    let found = u32_at(8);
    if found != FORMAT_VERSION {
        return Err(SnapshotError::Version { path: path.into(), found });
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[12..20]);
    let len = u64::from_le_bytes(len);
    let payload = &bytes[HEADER..];
    let corrupt = |why: String| SnapshotError::Corrupt { path: path.into(), why };
    if payload.len() as u64 != len {
        return Err(corrupt(format!("payload is {} bytes, header says {len}", payload.len())));
    }
    let (want, got) = (u32_at(20), crc32fast::hash(payload));
    if want != got {
        return Err(corrupt(format!("checksum {got:08x}, header says {want:08x}")));
    }
    postcard::from_bytes(payload).map_err(|e| corrupt(format!("payload does not decode: {e}")))
}

/// Writes `p` to `path` atomically (temporary file, fsync, rename).
pub fn write(path: &Path, p: &Persisted) -> anyhow::Result<usize> {
    let bytes = encode(p)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension("tmp");
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(&bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    Ok(bytes.len())
}

/// Reads the snapshot at `path`: `Ok(None)` when there is none yet.
pub fn read(path: &Path) -> Result<Option<Persisted>, SnapshotError> {
    let name = path.display().to_string();
    match std::fs::read(path) {
        Ok(bytes) => decode(&bytes, &name).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(SnapshotError::Io { path: name, source }),
    }
}

/// The part of `HubState` that frames build up: what a snapshot holds. `G` is its grids:
/// `Grids` in the file, `TakenGrids` as taken under the hub's lock.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Persisted<G = Grids> {
    site_id: String,
    cells: usize,
    /// Whether the windows ran on the source clock.
    clock: bool,
    grids: G,
    fusion: Fusion,
    sources: SourceClocks,
    samples: Samples,
    ticks: u64,
    book: AlertBook,
    frames: u64,
    late_frames: u64,
    now_ns: u64,
}

/// The grids as a snapshot keeps them: the chunks in use.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Grids {
    heat: WindowsState,
    risk: WindowsState,
    soil: SparseGrid,
}

/// The grids as taken under the hub's lock: copies and shared slabs, made `Grids` off it.
#[derive(Debug, Clone)]
pub struct TakenGrids {
    heat: WindowsTaken,
    risk: WindowsTaken,
    soil: crate::windows::Chunked,
}

impl<G> Persisted<G> {
    fn map<H>(self, f: impl FnOnce(G) -> H) -> Persisted<H> {
        let Persisted {
            site_id,
            cells,
            clock,
            grids,
            fusion,
            sources,
            samples,
            ticks,
            book,
            frames,
            late_frames,
            now_ns,
        } = self;
        let grids = f(grids);
        Persisted { site_id, cells, clock, grids, fusion, sources, samples, ticks, book, frames, late_frames, now_ns }
    }
}

impl Persisted<TakenGrids> {
    /// The snapshot, off the hub's lock: the grids cut to their chunks in use.
    pub fn finish(self) -> Persisted {
        self.map(|g| Grids { heat: g.heat.finish(), risk: g.risk.finish(), soil: g.soil.nonzero() })
    }
}

impl HubState {
    /// What frames have built up, for a snapshot (the rest comes from the site file).
    pub fn persisted(&self) -> Persisted {
        self.taken(self.soil.copy()).finish()
    }

    /// What must be taken under the hub's lock for a snapshot, as little as can be (of
    /// the soil, the chunks written since the last); `finish` it off the lock.
    pub fn take_snapshot(&mut self) -> Persisted<TakenGrids> {
        let soil = self.soil.take();
        self.taken(soil)
    }

    fn taken(&self, soil: crate::windows::Chunked) -> Persisted<TakenGrids> {
        Persisted {
            site_id: self.site_id.clone(),
            cells: self.geom.len(),
            clock: self.clock == ClockMode::Source,
            grids: TakenGrids { heat: self.heat.take(), risk: self.risk.take(), soil },
            fusion: self.fusion.clone(),
            sources: self.sources.clone(),
            samples: self.samples.clone(),
            ticks: self.ticks,
            book: self.book.clone(),
            frames: self.frames,
            late_frames: self.late_frames,
            now_ns: self.now_ns,
        }
    }

    /// Takes a snapshot's state back; refuses one made for another site, grid, clock or
    /// window layout.
    pub fn restore(&mut self, p: Persisted) -> Result<(), String> {
        let n = self.geom.len();
        if p.site_id != self.site_id || p.cells != n {
            return Err(format!("snapshot is of site {} with {} cells, not this site's grid", p.site_id, p.cells));
        }
        if p.clock != (self.clock == ClockMode::Source) {
            return Err("snapshot was taken on the other clock mode".into());
        }
        let heat = Windows::from_state(p.grids.heat, n)?;
        let risk = Windows::from_state(p.grids.risk, n)?;
        heat.check_layout(&self.heat)?;
        risk.check_layout(&self.risk)?;
        let soil = p.grids.soil.dense(n)?;
        let cfg = self.fusion.cfg;
        self.heat = heat;
        self.risk = risk;
        self.soil.replace(soil);
        self.fusion = p.fusion;
        self.fusion.cfg = cfg;
        self.sources = p.sources;
        self.samples = p.samples;
        self.ticks = p.ticks;
        self.book = p.book;
        self.frames = p.frames;
        self.late_frames = p.late_frames;
        self.now_ns = p.now_ns;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::HubState;
    use crate::ClockMode;
    use proto::{DetectionFrame, MaskState, Person, Posture, Source, SourceKind};

    /// The demo site, taking sources it does not name (the tests' camera "c").
    fn site() -> site::Site {
        let mut s =
            site::Site::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/sites/foodcourt")).expect("site");
        s.config.hub.accept_unknown_sources = true;
        s
    }

    fn frame(seq: u64, x: f32) -> DetectionFrame {
        DetectionFrame {
            version: 1,
            source: Source { kind: SourceKind::Camera, id: "cam-1".into() },
            seq,
            stamp_ns: 1_800_000_000_000_000_000 + seq * 100_000_000,
            robot_pose: None,
            people: vec![Person {
                track: 1,
                pos_map_m: [x, 5.0],
                facing_rad: 0.3,
                facing_conf: 0.8,
                height_m: Some(1.7),
                shoulder_m: None,
                hip_m: None,
                posture: Posture::Standing,
                mask: MaskState::Unmasked,
                conf: 0.9,
            }],
        }
    }

    /// A hub that snapshots halfway and is restored from that file ends bit-for-bit where
    /// one that never stopped ends; every kind of damage to the file is a typed error.
    #[test]
    fn restore_continues_exactly_and_damage_is_refused() {
        let site = site();
        let src = Source { kind: SourceKind::Camera, id: "cam-1".into() };
        let frames: Vec<DetectionFrame> = (1..=120).map(|k| frame(k, 3.0 + 0.05 * k as f32)).collect();
        let mut straight = HubState::new(&site, ClockMode::Source);
        for f in &frames {
            straight.ingest(f, &src, 0).expect("accepted");
        }
        let mut first = HubState::new(&site, ClockMode::Source);
        for f in &frames[..57] {
            first.ingest(f, &src, 0).expect("accepted");
        }
        let path = std::env::temp_dir().join(format!("proxemap-snap-unit-{}.snap", std::process::id()));
        write(&path, &first.persisted()).expect("written");
        let mut second = HubState::new(&site, ClockMode::Source);
        second.restore(read(&path).expect("readable").expect("present")).expect("restored");
        // The replay buffer resends frames the snapshot already holds: refused, not doubled.
        for f in &frames[50..] {
            let r = second.ingest(f, &src, 0);
            assert_eq!(r.is_ok(), f.seq > 57, "seq {}", f.seq);
        }
        for w in straight.window_names() {
            assert_eq!(straight.heatmap(&w), second.heatmap(&w), "window {w}");
        }
        assert_eq!(straight.soil.to_vec(), second.soil.to_vec());
        assert_eq!(straight.frames, second.frames);

        let good = std::fs::read(&path).expect("bytes");
        let mut flipped = good.clone();
        let mid = HEADER + (good.len() - HEADER) / 2;
        flipped[mid] ^= 0x40;
        let mut bad_version = good.clone();
        bad_version[8] = 99;
        // (bytes, expected reason)
        let cases: [(&[u8], &str); 5] = [
            (&flipped, "snapshot_corrupt"),
            (&good[..good.len() - 3], "snapshot_corrupt"),
            (&bad_version, "snapshot_version"),
            (b"PXMSNAP", "snapshot_not_a_snapshot"),
            (b"{\"json\": true, \"padding\": \"xxxxxxxxxxxx\"}", "snapshot_not_a_snapshot"),
        ];
        for (bytes, want) in cases {
            assert_eq!(decode(bytes, "t").map(|_| ()).map_err(|e| e.reason()), Err(want));
        }
        let _ = std::fs::remove_file(&path);
        // A snapshot of another clock mode is refused by the state itself.
        let mut wall = HubState::new(&site, ClockMode::Wall);
        assert!(wall.restore(first.persisted()).is_err());
    }

    /// A snapshot whose windows are not the site's is refused whole: one of a site whose
    /// `windows_s` has changed since (it had been restored as it was: the site's `10s`
    /// answered nothing and its alert rules were skipped), and one whose heat slabs are
    /// half the grid (restored, it panicked on the next frame).
    #[test]
    fn a_snapshot_of_another_window_layout_is_refused() {
        let site = site();
        let src = Source { kind: SourceKind::Camera, id: "cam-1".into() };
        let mut other = site.clone();
        other.config.hub.windows_s = vec![1, 5, 60];
        let mut before = HubState::new(&other, ClockMode::Source);
        for f in (1..=30).map(|k| frame(k, 3.0 + 0.05 * k as f32)) {
            before.ingest(&f, &src, 0).expect("accepted");
        }
        let mut hub = HubState::new(&site, ClockMode::Source);
        let why = hub.restore(decode(&encode(&before.persisted()).expect("encoded"), "t").expect("decodes"));
        assert_eq!(why, Err("snapshot windows [1s, 5s, 60s, all], the site's [1s, 5s, 10s, all]".to_string()));
        assert_eq!(hub.window_names(), ["1s", "5s", "10s", "all"]);

        // The same site's snapshot with its heat windows replaced by ones of half the cells:
        // the payload is the site id, cell count and clock, then the heat windows.
        let mut ok = HubState::new(&site, ClockMode::Source);
        ok.ingest(&frame(1, 3.0), &src, 0).expect("accepted");
        let p = ok.persisted();
        let payload = postcard::to_stdvec(&p).expect("payload");
        let head = postcard::to_stdvec(&(&ok.site_id, ok.geom.len(), true)).expect("head");
        let (_, rest) = postcard::take_from_bytes::<WindowsState>(&payload[head.len()..]).expect("heat windows");
        let half = Windows::new(ok.geom.len() / 2, &site.config.hub.windows_s);
        let spliced = [head, postcard::to_stdvec(&half.state()).expect("half"), rest.to_vec()].concat();
        let damaged = decode(&with_header(&spliced), "t").expect("a well-formed file");
        let mut hub = HubState::new(&site, ClockMode::Source);
        let why = hub.restore(damaged).expect_err("refused");
        assert!(why.starts_with("snapshot windows of 10000 cells"), "{why}");
        // Refused, the state is the site's own and takes the next frame, in the grid's
        // upper half too.
        let mut far = frame(2, 14.0);
        far.people[0].pos_map_m = [14.0, 11.0];
        hub.ingest(&far, &src, 0).expect("accepted");
    }
}
