//! proxemap-router: a Zenoh router in a binary of the project. It reads the same JSON5
//! configuration file as `zenohd` (listeners, TLS, `access_control`, `downsampling`, links
//! to other routers), forces router mode, and routes until shutdown.
//!
//! It carries Zenoh's storage manager (`plugins.storage_manager` in the file), linked in:
//! the head-office router keeps every site's history in a storage of the
//! `zenoh-backend-proxemap` volume, a library the storage manager loads by its `__path__`.

use std::future::Future;

use node::{Role, ZenohArgs};
use zenoh::internal::plugins::PluginsManager;
use zenoh::internal::runtime::RuntimeBuilder;

/// The one plugin this router carries.
pub const STORAGE_MANAGER: &str = "storage_manager";

/// Starts the router `zenoh` describes and keeps it until `shutdown` resolves.
pub async fn run(zenoh: ZenohArgs, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let config = router_config(&zenoh)?;
    let plugins = plugins(&config)?;
    let mut runtime = RuntimeBuilder::new(config)
        .plugins_manager(plugins)
        .build()
        .await
        .map_err(|e| anyhow::anyhow!("starting the router: {e}"))?;
    runtime.start().await.map_err(|e| anyhow::anyhow!("opening the router: {e}"))?;
    let locators: Vec<String> = runtime.get_locators().iter().map(|l| l.to_string()).collect();
    tracing::info!(zid = %runtime.zid(), ?locators, "Router up");
    shutdown.await;
    tracing::info!("Router stopping");
    let down = node::Shutdown::begin(node::NODE_SHUTDOWN);
    if let Some(Err(e)) = down.phase("router", node::SESSION_CLOSE, runtime.close()).await {
        return Err(anyhow::anyhow!("closing the router: {e}"));
    }
    down.finish()
}

/// The plugins `config` asks for: the storage manager, linked in, or none. Any other is
/// refused: this router loads no plugin library of its own.
pub fn plugins(config: &zenoh::Config) -> anyhow::Result<PluginsManager> {
    let mut manager = PluginsManager::static_plugins_only();
    let asked: serde_json::Value =
        config.get_json("plugins").ok().and_then(|j| serde_json::from_str(&j).ok()).unwrap_or(serde_json::Value::Null);
    let names: Vec<String> = asked.as_object().map(|o| o.keys().cloned().collect()).unwrap_or_default();
    for name in names {
        anyhow::ensure!(
            name == STORAGE_MANAGER,
            "plugin `{name}`: proxemap-router carries only `{STORAGE_MANAGER}` (linked in)"
        );
        manager.declare_static_plugin::<zenoh_plugin_storage_manager::StoragesPlugin, &str>(STORAGE_MANAGER, true);
        let declared =
            manager.plugin_mut(STORAGE_MANAGER).ok_or_else(|| anyhow::anyhow!("{STORAGE_MANAGER} not declared"))?;
        declared.load().map_err(|e| anyhow::anyhow!("loading {STORAGE_MANAGER}: {e}"))?;
    }
    Ok(manager)
}

/// The configuration `zenoh` describes, in router mode whatever the file says.
///
/// Without a file it is the embedded default's hub side (listening on
/// `tcp/127.0.0.1:7447`), as a router.
pub fn router_config(zenoh: &ZenohArgs) -> anyhow::Result<zenoh::Config> {
    if let Some(mode) = &zenoh.mode {
        anyhow::ensure!(mode == "router", "proxemap-router only runs in router mode, not `{mode}`");
    }
    let mut config = zenoh.to_config(Role::Hub)?;
    config.insert_json5("mode", "\"router\"").map_err(|e| anyhow::anyhow!("setting router mode: {e}"))?;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_deploy_router_config_loads_in_router_mode() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).expect("deploy/zenoh") {
            let path = entry.expect("entry").path();
            let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
            if !name.ends_with(".json5") {
                continue;
            }
            let args = ZenohArgs { config: Some(path.clone()), ..Default::default() };
            let c = router_config(&args).unwrap_or_else(|e| panic!("{name}: {e:#}"));
            assert!(format!("{c:?}").contains("Router"), "{name}");
            n += 1;
        }
        assert!(n >= 4, "only {n} configs in {}", dir.display());
        // The committed router configs are what the generator writes from the sites.
        for (args, file) in [
            (vec!["site", "deploy/sites/foodcourt"], "site-router.json5"),
            (vec!["head-office", "foodcourt", "mall"], "head-office-router.json5"),
        ] {
            let root = dir.join("../..");
            let out = std::process::Command::new("python3")
                .arg(dir.join("make-router-config"))
                .args(&args)
                .current_dir(&root)
                .output()
                .expect("running make-router-config");
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let committed = std::fs::read_to_string(dir.join(file)).expect("committed config");
            assert!(
                String::from_utf8_lossy(&out.stdout) == committed,
                "deploy/zenoh/{file} differs from `make-router-config {}`: regenerate it",
                args.join(" ")
            );
        }
        let peer = ZenohArgs { mode: Some("peer".into()), ..Default::default() };
        assert!(router_config(&peer).is_err());
    }
}
