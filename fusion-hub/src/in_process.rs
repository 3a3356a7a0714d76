//! A hub run inside the calling process, beside a peer session of the caller's on
//! loopback: what the crate's in-process tests and `proxemap-tools hub-bench` start.

use std::path::{Path, PathBuf};
use std::time::Duration;

use proto::{keys, Health};

use crate::{ClockMode, Config};

/// The running hub and the peer session it is connected to.
pub struct InProcess {
    pub session: zenoh::Session,
    stop: tokio::sync::oneshot::Sender<()>,
    hub: tokio::task::JoinHandle<anyhow::Result<()>>,
    /// The hub's health when it first answered.
    pub first_health: Health,
}

/// Opens a peer session listening on 127.0.0.1:0 and starts the hub of `site_dir` on
/// `clock` connected to it (writing its outputs to `out` at the stop); returns once the
/// hub's health answers (within `within`).
pub async fn start(
    site_dir: &Path,
    clock: ClockMode,
    out: Option<PathBuf>,
    within: Duration,
) -> anyhow::Result<InProcess> {
    start_with(site_dir, clock, out, Default::default(), within).await
}

/// `start` with the given snapshot, history and intake settings.
pub async fn start_with(
    site_dir: &Path,
    clock: ClockMode,
    out: Option<PathBuf>,
    resilience: crate::ResilienceArgs,
    within: Duration,
) -> anyhow::Result<InProcess> {
    let err = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").map_err(err)?;
    c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]").map_err(err)?;
    c.insert_json5("scouting/multicast/enabled", "false").map_err(err)?;
    let session = tokio::time::timeout(Duration::from_secs(10), zenoh::open(c)).await?.map_err(err)?;
    let locator =
        session.info().locators().await.first().map(|l| l.to_string()).ok_or_else(|| anyhow::anyhow!("no locator"))?;
    let config = Config {
        site_dir: site_dir.to_path_buf(),
        zenoh: node::ZenohArgs { connect: vec![locator], listen: vec!["tcp/127.0.0.1:0".into()], ..Default::default() },
        out,
        clock,
        record: None,
        http: None,
        resilience,
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let hub = tokio::spawn(crate::run(config, async move {
        let _ = stopped.await;
    }));
    let site = site::Site::load(site_dir)?;
    let first_health = health(&session, site.id(), within).await?;
    Ok(InProcess { session, stop, hub, first_health })
}

/// The hub's health, once it answers within `within`.
pub async fn health(s: &zenoh::Session, site: &str, within: Duration) -> anyhow::Result<Health> {
    let key = keys::health(site, keys::HUB_PROCESS);
    tokio::time::timeout(within, async {
        loop {
            if let Ok(replies) = s.get(&key).await {
                if let Ok(r) = replies.recv_async().await {
                    if let Ok(sample) = r.result() {
                        return proto::decode(&sample.payload().to_bytes(), node::format_of(sample.encoding()))
                            .map_err(|e| anyhow::anyhow!("health: {e}"));
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    })
    .await
    .map_err(|_| anyhow::anyhow!("the hub did not answer health within {within:?}"))?
}

impl InProcess {
    /// Stops the hub and waits for its run to end; its result.
    pub async fn stop(self) -> anyhow::Result<()> {
        let _ = self.stop.send(());
        self.hub.await?
    }
}
