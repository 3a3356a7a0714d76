//! zenoh-backend-proxemap: a volume of Zenoh's storage manager that keeps sites' history
//! where no process of ours has to stay up to serve it (issue 20's head-office storage).
//!
//! Each hub publishes what its history closes (`proto::HistoryRecord` on
//! `keys::history_records`: minutes of statistics and grid steps, aggregates only). A
//! storage of this volume, run by the head-office router over `proxemap/*/history/**`,
//! writes them into one redb file per site with the hub's own store (`fusion_hub::history`),
//! and answers the hub's own history keys (`history/{stats,zones,heatmap,risk}` with
//! Zenoh's `_time` range and `format=json`) with the hub's own query code, so an answer
//! from head office is the answer the hub would give for the closed minutes it received.
//!
//! Why a volume of our own: the storage manager keeps samples and hands the selector's
//! parameters to its volume, and the published backends (filesystem, RocksDB) keep only
//! the latest sample per key and ignore `_time`. A range answer (a day of minutes, an
//! hour's heat summed) needs every record by time, which is what the hub's store is.
//!
//! Configuration (a storage's `volume` object; see `deploy/zenoh/make-router-config`):
//! `dir` (where the `<site>.redb` files go; required, absolute) and `retention_days`
//! (default 30). Bad records are refused with the reason, logged by the storage manager,
//! and counted in the storage's admin status (`@/<zid>/router/status/plugins/...`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use async_trait::async_trait;
use fusion_hub::history::{query, store::Store, Closed};
use fusion_hub::state::Family;
use proto::{Format, Limits};

use zenoh::bytes::{Encoding, ZBytes};
use zenoh::internal::bail;
use zenoh::key_expr::OwnedKeyExpr;
use zenoh::query::Parameters;
use zenoh::time::{Timestamp, TimestampId, NTP64};
use zenoh::Result as ZResult;
use zenoh_backend_traits::config::{StorageConfig, VolumeConfig};
use zenoh_backend_traits::{
    Capability, History, Persistence, Storage, StorageInsertionResult, StoredData, Volume, VolumeInstance,
};
use zenoh_plugin_trait::{plugin_long_version, plugin_version, Plugin};
use zenoh_util::ffi::JsonValue;

/// The volume's plugin.
pub struct HistoryBackend;

zenoh_plugin_trait::declare_plugin!(HistoryBackend);

impl Plugin for HistoryBackend {
    type StartArgs = VolumeConfig;
    type Instance = VolumeInstance;

    const DEFAULT_NAME: &'static str = "proxemap";
    const PLUGIN_VERSION: &'static str = plugin_version!();
    const PLUGIN_LONG_VERSION: &'static str = plugin_long_version!();

    fn start(_name: &str, _config: &VolumeConfig) -> ZResult<VolumeInstance> {
        // A dynamic library has its own logger: without this it logs nothing.
        zenoh::try_init_log_from_env();
        Ok(Box::new(HistoryVolume))
    }
}

/// The volume: makes history storages.
pub struct HistoryVolume;

#[async_trait]
impl Volume for HistoryVolume {
    fn get_admin_status(&self) -> JsonValue {
        (&serde_json::json!({"version": HistoryBackend::PLUGIN_VERSION})).into()
    }

    fn get_capability(&self) -> Capability {
        Capability { persistence: Persistence::Durable, history: History::All }
    }

    async fn create_storage(&self, config: StorageConfig) -> ZResult<Box<dyn Storage>> {
        let cfg = config.volume_cfg.into_serde_value();
        let Some(dir) = cfg.get("dir").and_then(|d| d.as_str()).map(PathBuf::from) else {
            bail!("storage `{}`: the proxemap volume needs `dir`, the directory of the history files", config.name)
        };
        if !dir.is_absolute() {
            bail!("storage `{}`: `dir` must be an absolute path, not {}", config.name, dir.display())
        }
        let days = match cfg.get("retention_days") {
            None => 30,
            Some(v) => match v.as_u64().filter(|d| (1..=3650).contains(d)) {
                Some(d) => d,
                None => bail!("storage `{}`: `retention_days` must be a whole number of days, 1..=3650", config.name),
            },
        };
        if let Err(e) = std::fs::create_dir_all(&dir) {
            bail!("storage `{}`: making {}: {e}", config.name, dir.display())
        }
        tracing::info!(storage = %config.name, dir = %dir.display(), days, "Proxemap history storage");
        Ok(Box::new(HistoryStorage::new(dir, days * 86_400)))
    }
}

/// What a site's records said of its grid: how to answer a grid range.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct GridMeta {
    step_s: u64,
    origin_m: [f64; 2],
    resolution_m: f64,
    width: u32,
    height: u32,
}

impl GridMeta {
    fn geom(&self) -> site::GridGeometry {
        let GridMeta { origin_m, resolution_m, width, height, .. } = *self;
        site::GridGeometry { origin_m, resolution_m, width, height }
    }
}

/// One site's history: its store and its grid.
struct SiteHistory {
    store: Arc<Store>,
    grid: Option<GridMeta>,
}

/// A storage of sites' history, one redb file per site under `dir`.
pub struct HistoryStorage {
    dir: PathBuf,
    retention_s: u64,
    sites: BTreeMap<String, SiteHistory>,
    /// Counters for the admin status: records and parts taken, refusals by reason.
    counts: Arc<Mutex<BTreeMap<String, u64>>>,
    /// Stamps the answers (the storage manager wants every reply timestamped).
    id: TimestampId,
}

/// Most sites one storage keeps open.
const MAX_SITES: usize = 1024;

/// Splits a stripped key `<site>/history/<what>`.
fn split(key: &Option<OwnedKeyExpr>) -> Option<(&str, &str)> {
    let key = key.as_ref()?.as_str();
    let (site, rest) = key.split_once('/')?;
    let what = rest.strip_prefix("history/")?;
    (proto::valid_id(site) && !what.contains('/')).then_some((site, what))
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

impl HistoryStorage {
    /// A storage over `dir`, with the sites whose files are there already open (so a
    /// restarted router answers for them before their hubs publish again).
    pub fn new(dir: PathBuf, retention_s: u64) -> HistoryStorage {
        let mut s = HistoryStorage {
            dir,
            retention_s,
            sites: BTreeMap::new(),
            counts: Arc::default(),
            id: TimestampId::rand(),
        };
        for site in known_sites(&s.dir) {
            if let Err(e) = s.site(&site) {
                tracing::warn!(%site, error = %format!("{e:#}"), "History file not opened");
                s.count("unopened_site", 1);
            }
        }
        s
    }

    fn stamp(&self) -> Timestamp {
        Timestamp::new(NTP64::from(SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default()), self.id)
    }

    fn count(&self, what: &str, n: u64) {
        if let Ok(mut c) = self.counts.lock() {
            *c.entry(what.to_string()).or_default() += n;
        }
    }

    /// The counters, as the admin status shows them.
    pub fn counts(&self) -> BTreeMap<String, u64> {
        self.counts.lock().map(|c| c.clone()).unwrap_or_default()
    }

    fn meta_path(&self, site: &str) -> PathBuf {
        self.dir.join(format!("{site}.grid.json"))
    }

    /// The site's history, opened (or made) on first use.
    fn site(&mut self, site: &str) -> anyhow::Result<&mut SiteHistory> {
        if !self.sites.contains_key(site) {
            anyhow::ensure!(self.sites.len() < MAX_SITES, "more than {MAX_SITES} sites");
            let store = Store::open(&self.dir.join(format!("{site}.redb")))?;
            let grid = std::fs::read(self.meta_path(site)).ok().and_then(|b| serde_json::from_slice(&b).ok());
            self.sites.insert(site.to_string(), SiteHistory { store: Arc::new(store), grid });
        }
        self.sites.get_mut(site).ok_or_else(|| anyhow::anyhow!("site {site} not open"))
    }

    /// Takes one published record of `site`.
    fn take(&mut self, site: &str, payload: &ZBytes, encoding: &Encoding) -> anyhow::Result<usize> {
        let record: proto::HistoryRecord = node::decode_bytes(payload, encoding, &Limits::default())?;
        anyhow::ensure!(record.site == site, "a record of site {:?} published under {site}", record.site);
        let meta = GridMeta {
            step_s: u64::from(record.step_s),
            origin_m: record.origin_m,
            resolution_m: record.resolution_m,
            width: record.width,
            height: record.height,
        };
        let replace = record.replace;
        let parts: Vec<Closed> = record.parts.into_iter().filter_map(Closed::from_part).collect();
        let (retention_s, meta_path) = (self.retention_s, self.meta_path(site));
        let h = self.site(site)?;
        if h.grid.as_ref() != Some(&meta) {
            std::fs::write(&meta_path, serde_json::to_vec(&meta)?)?;
            h.grid = Some(meta.clone());
        }
        let keep_from = (now_ns() / 1_000_000_000).saturating_sub(retention_s);
        if replace {
            h.store.replace(&parts, meta.width as usize, keep_from)?;
        } else {
            h.store.write(&parts, meta.width as usize, keep_from)?;
        }
        Ok(parts.len())
    }

    /// The answer to `<site>/history/<what>` with `parameters`, as the hub's queryable
    /// gives it; `None` when nothing is stored for it.
    fn answer(&mut self, site: &str, what: &str, parameters: &str) -> anyhow::Result<Option<(Vec<u8>, Encoding)>> {
        let params = Parameters::from(parameters);
        anyhow::ensure!(params.get("format") != Some("png"), "PNG is drawn on the site's floor plan: ask the hub");
        let format = Format::from_param(params.get("format"));
        let span = query::span(params.get("_time"), now_ns()).map_err(anyhow::Error::msg)?;
        // Only a record opens a site: a query for a site never heard of makes no file.
        let Some(h) = self.sites.get(site) else { return Ok(None) };
        let bytes = match what {
            "stats" => proto::encode(&query::stats(&h.store, site, span, &[])?.0, format),
            "zones" => proto::encode(&query::zones(&h.store, site, span, &[])?.0, format),
            _ => {
                let Some(family) = Family::parse(what) else { return Ok(None) };
                let Some(meta) = &h.grid else { return Ok(None) };
                match query::grid(&h.store, family, span, &meta.geom(), meta.step_s, &[])?.0 {
                    Some(map) => proto::encode(&map, format),
                    None => return Ok(None),
                }
            }
        };
        Ok(Some((bytes, Encoding::from(format.mime()))))
    }
}

#[async_trait]
impl Storage for HistoryStorage {
    fn get_admin_status(&self) -> JsonValue {
        let sites: Vec<&String> = self.sites.keys().collect();
        (&serde_json::json!({"dir": self.dir, "retention_s": self.retention_s, "sites": sites, "counts": self.counts()}))
            .into()
    }

    async fn put(
        &mut self,
        key: Option<OwnedKeyExpr>,
        payload: ZBytes,
        encoding: Encoding,
        _timestamp: Timestamp,
    ) -> ZResult<StorageInsertionResult> {
        let Some((site, "records")) = split(&key) else {
            self.count("refused_key", 1);
            bail!("not a history record key: {key:?} (want <site>/history/records)")
        };
        let site = site.to_string();
        match self.take(&site, &payload, &encoding) {
            Ok(parts) => {
                self.count("records", 1);
                self.count("parts", parts as u64);
                Ok(StorageInsertionResult::Inserted)
            }
            Err(e) => {
                self.count("refused_record", 1);
                bail!("history record of {site} refused: {e:#}")
            }
        }
    }

    async fn delete(&mut self, key: Option<OwnedKeyExpr>, _timestamp: Timestamp) -> ZResult<StorageInsertionResult> {
        // History leaves by its retention only: a delete (any peer's) removes nothing.
        self.count("refused_delete", 1);
        bail!("history is not deleted by key ({key:?}): it leaves by its retention")
    }

    async fn get(&mut self, key: Option<OwnedKeyExpr>, parameters: &str) -> ZResult<Vec<StoredData>> {
        let Some((site, what)) = split(&key).map(|(s, w)| (s.to_string(), w.to_string())) else {
            return Ok(vec![]);
        };
        if !proto::keys::HISTORY.contains(&what.as_str()) {
            return Ok(vec![]);
        }
        match self.answer(&site, &what, parameters) {
            Ok(Some((bytes, encoding))) => {
                self.count("answers", 1);
                Ok(vec![StoredData { payload: ZBytes::from(bytes), encoding, timestamp: self.stamp() }])
            }
            Ok(None) => Ok(vec![]),
            Err(e) => {
                self.count("refused_query", 1);
                bail!("{site}/history/{what}?{parameters}: {e:#}")
            }
        }
    }

    async fn get_all_entries(&self) -> ZResult<Vec<(Option<OwnedKeyExpr>, Timestamp)>> {
        // The keys this storage answers: each site's history families.
        let ts = self.stamp();
        let mut out = Vec::new();
        for site in self.sites.keys() {
            for what in proto::keys::HISTORY {
                if let Ok(k) = OwnedKeyExpr::try_from(format!("{site}/history/{what}")) {
                    out.push((Some(k), ts));
                }
            }
        }
        Ok(out)
    }
}

/// The site files already in `dir`, so that a storage restarted answers for them at once.
pub fn known_sites(dir: &Path) -> Vec<String> {
    let mut out: Vec<String> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.strip_suffix(".redb").map(str::to_string))
        .filter(|s| proto::valid_id(s))
        .collect();
    out.sort();
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use fusion_hub::stats::Aggregate;

    const MIN: u64 = 60;

    fn key(k: &str) -> Option<OwnedKeyExpr> {
        Some(OwnedKeyExpr::try_from(k.to_string()).expect("a key"))
    }

    fn record(site: &str, now_s: u64) -> proto::HistoryRecord {
        let start = now_s - now_s % MIN - 2 * MIN;
        let agg = |people: u64| Aggregate {
            seconds: 60,
            people_sum: people * 60,
            people_peak: people as u32,
            zone_sum: vec![people * 60],
            zone_peak: vec![people as u32],
            zone_dwell: vec![vec![30, 90]],
            ..Default::default()
        };
        let geom = site::GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.5, width: 2, height: 2 };
        let step = start - start % 300;
        let parts = vec![
            Closed::Minute { start_s: start, zones: vec!["seating".into()], lines: vec![], agg: Box::new(agg(2)) },
            Closed::Minute {
                start_s: start + MIN,
                zones: vec!["seating".into()],
                lines: vec![],
                agg: Box::new(agg(4)),
            },
            Closed::Grid { family: Family::Heat, start_s: step, seconds: 120, cells: vec![1.0, 0.0, 2.0, 0.5] },
        ];
        fusion_hub::history::record(site, 300, &geom, false, &parts)
    }

    /// The store packs grids to 12 bits of their peak (`fusion_hub::history::codec`).
    fn near(got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len());
        assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() <= 1e-3 * 2.0), "{got:?} != {want:?}");
    }

    fn stamp() -> Timestamp {
        Timestamp::new(
            NTP64::from(SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default()),
            TimestampId::rand(),
        )
    }

    fn put_bytes(r: &proto::HistoryRecord) -> (ZBytes, Encoding) {
        (ZBytes::from(proto::encode(r, Format::Postcard)), Encoding::from(Format::POSTCARD_MIME))
    }

    async fn ask<T: serde::de::DeserializeOwned + proto::Validate>(s: &mut HistoryStorage, k: &str) -> T {
        let got = s.get(key(k), "_time=[now(-1h)..now()]").await.expect("answers");
        assert_eq!(got.len(), 1, "{k}: one answer");
        node::decode_bytes(&got[0].payload, &got[0].encoding, &Limits::default()).expect("a valid answer")
    }

    #[tokio::test]
    async fn records_come_back_as_the_hubs_answers_and_outlive_the_storage() {
        let dir = std::env::temp_dir().join(format!("proxemap-volume-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let now_s = now_ns() / 1_000_000_000;
        {
            let mut s = HistoryStorage::new(dir.clone(), 30 * 86_400);
            let (p, e) = put_bytes(&record("foodcourt", now_s));
            s.put(key("foodcourt/history/records"), p, e, stamp()).await.expect("stored");
            let stats: proto::StatsHistory = ask(&mut s, "foodcourt/history/stats").await;
            assert_eq!(stats.minutes.len(), 2);
            assert_eq!((stats.minutes[0].people_mean, stats.minutes[1].people_peak), (2.0, 4));
            let zones: proto::ZonesHistory = ask(&mut s, "foodcourt/history/zones").await;
            assert_eq!((zones.seconds, zones.zones[0].visits, zones.zones[0].people_mean), (120, 4, 3.0));
            let heat: proto::Heatmap = ask(&mut s, "foodcourt/history/heatmap").await;
            assert_eq!((heat.width, heat.height), (2, 2));
            near(&heat.cells, &[1.0, 0.0, 2.0, 0.5]);
            // Nothing stored: no answer, as from a hub with no risk history.
            assert!(s.get(key("foodcourt/history/risk"), "").await.expect("answers").is_empty());
            let json = s.get(key("foodcourt/history/stats"), "format=json").await.expect("answers");
            assert!(String::from_utf8_lossy(&json[0].payload.to_bytes()).contains("\"minutes\""));
            assert_eq!(s.get_all_entries().await.expect("entries").len(), proto::keys::HISTORY.len());
        }
        // A new storage over the same directory: the same answers, before any new record.
        let mut s = HistoryStorage::new(dir.clone(), 30 * 86_400);
        let stats: proto::StatsHistory = ask(&mut s, "foodcourt/history/stats").await;
        assert_eq!(stats.minutes.len(), 2);
        let heat: proto::Heatmap = ask(&mut s, "foodcourt/history/heatmap").await;
        near(&heat.cells, &[1.0, 0.0, 2.0, 0.5]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[tokio::test]
    async fn bad_records_and_keys_are_refused_with_the_reason_and_counted_and_lose_nothing() {
        let dir = std::env::temp_dir().join(format!("proxemap-volume-bad-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut s = HistoryStorage::new(dir.clone(), 30 * 86_400);
        let now_s = now_ns() / 1_000_000_000;
        let good = record("foodcourt", now_s);
        let (p, e) = put_bytes(&good);
        s.put(key("foodcourt/history/records"), p, e, stamp()).await.expect("stored");

        // Another site's record under this site's key (a site router may only let its own
        // hub publish there, but the storage checks too).
        let (p, e) = put_bytes(&record("mall", now_s));
        let err = s.put(key("foodcourt/history/records"), p, e, stamp()).await.expect_err("refused");
        assert!(err.to_string().contains("mall"), "{err}");
        // Garbage, a grid of the wrong size, and a record on another key.
        let junk = s.put(key("foodcourt/history/records"), ZBytes::from(vec![0xff; 7]), Encoding::default(), stamp());
        assert!(junk.await.is_err());
        let mut wrong = good.clone();
        if let Some(proto::HistoryPart::Grid { cells, .. }) = wrong.parts.last_mut() {
            cells.push(1.0);
        }
        let (p, e) = put_bytes(&wrong);
        let err = s.put(key("foodcourt/history/records"), p, e, stamp()).await.expect_err("refused");
        assert!(err.to_string().contains("cells"), "{err}");
        let (p, e) = put_bytes(&good);
        assert!(s.put(key("foodcourt/history/stats"), p, e, stamp()).await.is_err());
        assert!(s.delete(key("foodcourt/history/records"), stamp()).await.is_err());
        // A malformed range is refused with its reason; PNG is the hub's.
        let err = s.get(key("foodcourt/history/stats"), "_time=yesterday").await.expect_err("refused");
        assert!(err.to_string().contains("_time=yesterday"), "{err}");
        assert!(s.get(key("foodcourt/history/heatmap"), "format=png").await.is_err());

        let c = s.counts();
        assert_eq!(c.get("records"), Some(&1));
        assert_eq!(c.get("refused_record"), Some(&3));
        assert_eq!(c.get("refused_key"), Some(&1));
        assert_eq!(c.get("refused_delete"), Some(&1));
        assert_eq!(c.get("refused_query"), Some(&2));
        // The good record is all there.
        let stats: proto::StatsHistory = ask(&mut s, "foodcourt/history/stats").await;
        assert_eq!(stats.minutes.len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
