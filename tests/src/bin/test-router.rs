//! A Zenoh router for the fault tests: a router-mode session listening on the given
//! endpoints, until SIGTERM. Stands in for `zenohd` (the deploy scripts' router) and is
//! trivially replaced by it: the processes only see a router on an endpoint.
//!
//! Usage: `test-router --listen tcp/127.0.0.1:PORT [--listen ...]`

use anyhow::Context;

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    node::init_tracing();
    let mut listen = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--listen" => listen.push(args.next().context("--listen needs an endpoint")?),
            other => anyhow::bail!("unknown argument `{other}`; usage: test-router --listen ENDPOINT..."),
        }
    }
    anyhow::ensure!(!listen.is_empty(), "usage: test-router --listen ENDPOINT...");
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(|e| anyhow::anyhow!("{k}: {e}"));
    set(&mut c, "mode", "\"router\"")?;
    set(&mut c, "listen/endpoints", &serde_json::to_string(&listen)?)?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    let session = zenoh::open(c).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    tracing::info!(?listen, zid = %session.zid(), "Router up");
    node::shutdown_signal().await;
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}
