//! Helpers for the tests of the deployment: certificates made by `deploy/make-certs` into
//! a temporary directory, the deploy Zenoh configurations with their certificate paths and
//! endpoints pointed at the test's, and the real router started from them.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use crate::{root, Proc};

/// A directory of certificates made for one test, removed when dropped.
pub struct Certs {
    pub dir: PathBuf,
}

impl Certs {
    /// Runs `deploy/make-certs` for `names` (common names) into a fresh temporary
    /// directory; routers' certificates are valid for `127.0.0.1` and `localhost`.
    pub fn make(tag: &str, names: &[&str]) -> Certs {
        Certs::make_for_hosts(tag, &[], names)
    }

    /// Like `make`, with the routers' certificates valid for `hosts` (names or
    /// addresses) instead.
    pub fn make_for_hosts(tag: &str, hosts: &[&str], names: &[&str]) -> Certs {
        let dir = std::env::temp_dir().join(format!("proxemap-certs-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Certs::make_with(dir, hosts, names)
    }

    /// Like `make`, in `dir` (an existing CA there is reused).
    pub fn make_in(dir: PathBuf, names: &[&str]) -> Certs {
        Certs::make_with(dir, &[], names)
    }

    fn make_with(dir: PathBuf, hosts: &[&str], names: &[&str]) -> Certs {
        let out = Command::new(root().join("deploy/make-certs"))
            .arg("--out")
            .arg(&dir)
            .args(hosts.iter().flat_map(|h| ["--host", h]))
            .args(names)
            .output()
            .expect("running deploy/make-certs");
        assert!(out.status.success(), "make-certs failed: {}", String::from_utf8_lossy(&out.stderr));
        Certs { dir }
    }

    pub fn path(&self, file: &str) -> String {
        self.dir.join(file).to_string_lossy().into_owned()
    }

    /// `--cfg` overrides pointing a deploy configuration at this directory's CA and at
    /// `cn`'s certificate, as listener and as connector.
    pub fn cfg_args(&self, cn: &str) -> Vec<String> {
        let tls = "transport/link/tls";
        vec![
            format!("{tls}/root_ca_certificate:{:?}", self.path("ca.pem")),
            format!("{tls}/connect_certificate:{:?}", self.path(&format!("{cn}.pem"))),
            format!("{tls}/connect_private_key:{:?}", self.path(&format!("{cn}-key.pem"))),
            format!("{tls}/listen_certificate:{:?}", self.path(&format!("{cn}.pem"))),
            format!("{tls}/listen_private_key:{:?}", self.path(&format!("{cn}-key.pem"))),
        ]
    }

    /// Command-line flags of a real process using `deploy/zenoh/device.json5` as `cn`,
    /// connecting to `endpoint`.
    pub fn device_flags(&self, cn: &str, endpoint: &str) -> Vec<String> {
        let mut v = vec![
            "--config".to_string(),
            deploy_config("device.json5").to_string_lossy().into_owned(),
            "--connect".into(),
            endpoint.into(),
        ];
        for c in self.cfg_args(cn) {
            if !c.contains("/listen_") {
                v.push("--cfg".into());
                v.push(c);
            }
        }
        v
    }

    /// `deploy/zenoh/device.json5` as `cn` (or with no certificate at all), connecting to
    /// `endpoint`, for an in-process session.
    pub fn device_config(&self, cn: Option<&str>, endpoint: &str) -> zenoh::Config {
        let mut c = zenoh::Config::from_file(deploy_config("device.json5")).expect("device.json5");
        set(&mut c, "connect/endpoints", &format!("[{endpoint:?}]"));
        set(&mut c, "transport/link/tls/root_ca_certificate", &format!("{:?}", self.path("ca.pem")));
        match cn {
            Some(cn) => {
                set(
                    &mut c,
                    "transport/link/tls/connect_certificate",
                    &format!("{:?}", self.path(&format!("{cn}.pem"))),
                );
                set(
                    &mut c,
                    "transport/link/tls/connect_private_key",
                    &format!("{:?}", self.path(&format!("{cn}-key.pem"))),
                );
            }
            None => {
                set(&mut c, "transport/link/tls/enable_mtls", "false");
                set(&mut c, "transport/link/tls/connect_certificate", "null");
                set(&mut c, "transport/link/tls/connect_private_key", "null");
            }
        }
        c
    }
}

impl Drop for Certs {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A file of `deploy/zenoh/`.
pub fn deploy_config(name: &str) -> PathBuf {
    root().join("deploy/zenoh").join(name)
}

/// Starts the real `proxemap-router` from `deploy/zenoh/<config>` as `cn`, listening on
/// `listen` (and connecting to `connect`, when given).
pub fn start_router(config: &str, certs: &Certs, cn: &str, listen: &str, connect: Option<&str>) -> Proc {
    start_router_with(config, certs, cn, listen, connect, &[])
}

/// `start_router` with more `--cfg KEY:VALUE` settings, applied last.
pub fn start_router_with(
    config: &str,
    certs: &Certs,
    cn: &str,
    listen: &str,
    connect: Option<&str>,
    cfg: &[String],
) -> Proc {
    start_router_env(config, certs, cn, listen, connect, cfg, &[])
}

/// `RUST_LOG` for a process whose every link opened and closed should be in its log
/// (`zenoh_transport` at debug: a few lines a link), so that a failure shows what the
/// links did.
pub const LINKS_LOGGED: &[(&str, &str)] = &[("RUST_LOG", "info,zenoh=warn,zenoh_transport=debug")];

/// `start_router_with`, the router logging its links ([`LINKS_LOGGED`]).
pub fn start_router_logging_links(
    config: &str,
    certs: &Certs,
    cn: &str,
    listen: &str,
    connect: Option<&str>,
    cfg: &[String],
) -> Proc {
    start_router_env(config, certs, cn, listen, connect, cfg, LINKS_LOGGED)
}

/// `start_router_with`, the router's environment extended with `env`.
fn start_router_env(
    config: &str,
    certs: &Certs,
    cn: &str,
    listen: &str,
    connect: Option<&str>,
    cfg: &[String],
    env: &[(&str, &str)],
) -> Proc {
    let args = router_args(config, certs, cn, listen, connect, cfg);
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    Proc::start_with_env("proxemap-router", &refs, env)
}

/// The arguments `start_router_with` gives `proxemap-router`.
pub fn router_args(
    config: &str,
    certs: &Certs,
    cn: &str,
    listen: &str,
    connect: Option<&str>,
    cfg: &[String],
) -> Vec<String> {
    let mut args: Vec<String> =
        vec!["--config".into(), deploy_config(config).to_string_lossy().into_owned(), "--listen".into(), listen.into()];
    if let Some(c) = connect {
        args.push("--connect".into());
        args.push(c.into());
    }
    for c in certs.cfg_args(cn).into_iter().chain(cfg.iter().cloned()) {
        args.push("--cfg".into());
        args.push(c);
    }
    args
}

/// `--cfg` settings that point the head-office router's history storage at the volume
/// library this workspace built and at `dir` for its files.
pub fn history_storage_cfg(dir: &std::path::Path) -> Vec<String> {
    let lib = crate::bin("libzenoh_backend_proxemap.so");
    vec![
        format!("plugins/storage_manager/volumes/proxemap/__path__:[{:?}]", lib.display().to_string()),
        format!("plugins/storage_manager/storages/history/volume/dir:{:?}", dir.display().to_string()),
    ]
}

/// Opens `config` within `within`; `None` when Zenoh refuses or it takes longer.
pub async fn open_within(config: zenoh::Config, within: Duration) -> Option<zenoh::Session> {
    match tokio::time::timeout(within, zenoh::open(config)).await {
        Ok(Ok(s)) => Some(s),
        _ => None,
    }
}

/// Makes `config` give up after `ms` and fail instead of retrying for ever.
pub fn fail_fast(config: &mut zenoh::Config, ms: u64) {
    set(config, "connect/timeout_ms", &ms.to_string());
    set(config, "connect/exit_on_failure", "true");
}

fn set(c: &mut zenoh::Config, key: &str, value: &str) {
    c.insert_json5(key, value).unwrap_or_else(|e| panic!("setting {key} to {value}: {e}"));
}

/// Starts the real `proxemap-router` from `deploy/zenoh/site-router-plain.json5` (plain
/// TCP, no access control) listening on every endpoint of `listen`, e.g.
/// `tcp/127.0.0.1:<free_port()>`; its clients use `deploy/zenoh/device-plain.json5` with
/// `--connect` one of them.
pub fn start_plain_router(listen: &[&str]) -> Proc {
    let config = deploy_config("site-router-plain.json5").to_string_lossy().into_owned();
    let mut args = vec!["--config", config.as_str()];
    for l in listen {
        args.extend(["--listen", l]);
    }
    Proc::start("proxemap-router", &args)
}
