//! One set of Zenoh flags for every binary, turned into a `zenoh::Config` the same way.

use std::path::PathBuf;

use anyhow::Context;

/// Which side of the embedded default a process is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The hub: by default a peer listening on `tcp/127.0.0.1:7447`.
    Hub,
    /// Everyone else: by default a peer connecting to the hub.
    Node,
}

/// The embedded default's hub endpoint.
pub const DEFAULT_HUB_ENDPOINT: &str = "tcp/127.0.0.1:7447";

#[derive(Debug, Clone, Default, clap::Args)]
pub struct ZenohArgs {
    /// Endpoints to connect to (repeatable), e.g. `tcp/127.0.0.1:7447`.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoints to listen on (repeatable).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh mode: `peer`, `client` or `router`.
    #[arg(long = "mode", value_name = "MODE")]
    pub mode: Option<String>,
    /// A Zenoh JSON5 configuration file; the flags above override it.
    #[arg(long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Sets one Zenoh configuration key, as zenohd's `--cfg`: `KEY:VALUE` with VALUE in
    /// JSON5, e.g. `transport/link/tls/connect_certificate:"/etc/proxemap/certs/device.pem"`
    /// (repeatable; applied last, over the file and the flags above).
    #[arg(long = "cfg", value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
}

impl ZenohArgs {
    /// The Zenoh configuration for `role`.
    ///
    /// Without a file: peer mode, multicast scouting off; the hub listens on
    /// `tcp/127.0.0.1:7447`, the others connect there. Connecting never gives up and never
    /// exits the process: a node started before the hub keeps retrying with backoff.
    pub fn to_config(&self, role: Role) -> anyhow::Result<zenoh::Config> {
        let mut c = match &self.config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("reading Zenoh config {}", path.display()))?,
            None => {
                let mut c = zenoh::Config::default();
                set(&mut c, "mode", "\"peer\"")?;
                set(&mut c, "scouting/multicast/enabled", "false")?;
                // Samples carry their publisher's clock time (the hub's `frames_recovered`).
                set(&mut c, "timestamping/enabled", "true")?;
                match role {
                    Role::Hub => set(&mut c, "listen/endpoints", &json_list(&[DEFAULT_HUB_ENDPOINT]))?,
                    Role::Node => {
                        set(&mut c, "connect/endpoints", &json_list(&[DEFAULT_HUB_ENDPOINT]))?;
                        set(&mut c, "listen/endpoints", &json_list(&["tcp/127.0.0.1:0"]))?;
                    }
                }
                c
            }
        };
        if let Some(mode) = &self.mode {
            anyhow::ensure!(
                matches!(mode.as_str(), "peer" | "client" | "router"),
                "--mode must be peer, client or router, not `{mode}`"
            );
            set(&mut c, "mode", &format!("\"{mode}\""))?;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", &json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", &json_list(&self.listen))?;
        }
        if self.config.is_none() {
            // Retry for ever, in the background, with exponential backoff up to 4 s.
            set(&mut c, "connect/timeout_ms", "-1")?;
            set(&mut c, "connect/exit_on_failure", "false")?;
            set(&mut c, "connect/retry", "{ period_init_ms: 250, period_max_ms: 4000, period_increase_factor: 2 }")?;
            set(&mut c, "listen/exit_on_failure", "true")?;
        }
        for item in &self.cfg {
            let (key, value) = item
                .split_once(':')
                .ok_or_else(|| anyhow::anyhow!("--cfg wants KEY:VALUE (VALUE in JSON5), not `{item}`"))?;
            set(&mut c, key, value)?;
        }
        Ok(c)
    }

    /// Opens the session for `role`.
    pub async fn open(&self, role: Role) -> anyhow::Result<zenoh::Session> {
        let config = self.to_config(role)?;
        zenoh::open(config).await.map_err(|e| anyhow::anyhow!("{e}")).context("opening the Zenoh session")
    }
}

fn set(c: &mut zenoh::Config, key: &str, value: &str) -> anyhow::Result<()> {
    c.insert_json5(key, value)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("setting Zenoh config `{key}` to {value}"))
}

fn json_list<S: AsRef<str>>(items: &[S]) -> String {
    let v: Vec<&str> = items.iter().map(|s| s.as_ref()).collect();
    serde_json::to_string(&v).unwrap_or_else(|_| "[]".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_overrides() {
        let hub = ZenohArgs::default().to_config(Role::Hub).expect("hub config");
        let s = format!("{hub:?}");
        assert!(s.contains("7447"), "{s}");
        let a =
            ZenohArgs { mode: Some("client".into()), connect: vec!["tcp/127.0.0.1:9000".into()], ..Default::default() };
        let c = a.to_config(Role::Node).expect("node config");
        let s = format!("{c:?}");
        assert!(s.contains("9000") && s.contains("Client"), "{s}");
        let bad = ZenohArgs { mode: Some("boss".into()), ..Default::default() };
        assert!(bad.to_config(Role::Node).is_err());
        let cfg = ZenohArgs {
            cfg: vec!["transport/link/tls/root_ca_certificate:\"/tmp/ca.pem\"".into()],
            ..Default::default()
        };
        let s = format!("{:?}", cfg.to_config(Role::Node).expect("--cfg config"));
        assert!(s.contains("/tmp/ca.pem"), "{s}");
        for bad in ["no-colon", "mode:\"boss\"", "no/such/key:1"] {
            let a = ZenohArgs { cfg: vec![bad.into()], ..Default::default() };
            assert!(a.to_config(Role::Node).is_err(), "{bad} accepted");
        }
    }
}

/// Flags of a process fed by the crowd simulator.
#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    /// Unix ns at which simulated time 0 was; processes given the same value see the
    /// same crowd at the same moment. Default: now.
    #[arg(long)]
    pub sim_epoch_ns: Option<u64>,
    /// Simulated seconds per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// `crowd`, or `walk:x0,y0;x1,y1;...[@speed]` for one scripted walker.
    #[arg(long, default_value = "crowd")]
    pub scenario: String,
    /// Overrides the site's simulator seed.
    #[arg(long)]
    pub seed: Option<u64>,
}

impl SimArgs {
    pub fn clock(&self) -> crate::SimClock {
        crate::SimClock {
            epoch_ns: self.sim_epoch_ns.unwrap_or_else(crate::now_ns),
            time_scale: self.time_scale.max(1e-3),
        }
    }
}
