//! Helpers for the cross-process tests: built binaries started as child processes that
//! die with the test, free loopback ports, a client session, and queries with timeouts.

pub mod deploy;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub mod noloss;
pub mod scene;
pub mod video;

use proto::{Format, Limits, Validate};
use serde::de::DeserializeOwned;

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The demo site's directory.
pub fn foodcourt() -> PathBuf {
    root().join("deploy/sites/foodcourt")
}

/// Path of a workspace binary built by `cargo build --bins` (the test command does that
/// first). Fails clearly when it is missing.
pub fn bin(name: &str) -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root().join("target"));
    let p = target.join("debug").join(name);
    assert!(p.exists(), "{} is missing: run `cargo build --workspace --bins` first", p.display());
    p
}

/// A child process killed (SIGTERM, then SIGKILL) when dropped.
pub struct Proc {
    pub name: String,
    child: Child,
    /// Where its stderr goes.
    log: PathBuf,
}

impl Proc {
    /// Starts `name` with `args`; its stderr goes to `$TMPDIR/proxemap-test-<name>-<pid>-<n>.log`
    /// (`n` counts the starts of this test binary).
    pub fn start(name: &str, args: &[&str]) -> Proc {
        Proc::spawn(name, &bin(name), args)
    }

    /// Starts `name` with `args` and extra environment variables (e.g. `LD_PRELOAD`).
    pub fn start_with_env(name: &str, args: &[&str], env: &[(&str, &str)]) -> Proc {
        Proc::spawn_env(name, &bin(name), args, env)
    }

    /// Starts a program found on PATH (a third-party tool), logging the same way.
    pub fn start_external(program: &str, args: &[&str]) -> Proc {
        Proc::spawn(program, Path::new(program), args)
    }

    fn spawn(name: &str, program: &Path, args: &[&str]) -> Proc {
        Proc::spawn_env(name, program, args, &[])
    }

    fn spawn_env(name: &str, program: &Path, args: &[&str], env: &[(&str, &str)]) -> Proc {
        // One log per start: a process restarted with the same arguments keeps its
        // predecessor's log beside its own.
        static STARTS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = STARTS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let log = std::env::temp_dir().join(format!("proxemap-test-{name}-{}-{n}.log", std::process::id()));
        let err = std::fs::File::create(&log).expect("log file");
        let child = Command::new(program)
            .args(args)
            .envs(env.iter().copied())
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Proc { name: name.to_string(), child, log }
    }

    /// Sends SIGTERM and waits for a clean exit; returns whether it exited with success.
    ///
    /// It waits up to 30 s: the hub writes its outputs at shutdown, and their planner
    /// comparison (`report.json`'s `cleaning`) plans the whole floor, which a loaded
    /// 2-core machine has been seen to take over 10 s for. On a failure it says why and
    /// prints the end of the process's log.
    pub fn stop(mut self) -> bool {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        for _ in 0..300 {
            match self.child.try_wait() {
                Ok(Some(status)) if status.success() => return true,
                Ok(Some(status)) => {
                    eprintln!("{} exited with {status} after SIGTERM; its log ends:\n{}", self.name, self.log_tail());
                    return false;
                }
                _ => std::thread::sleep(Duration::from_millis(100)),
            }
        }
        eprintln!("{} did not exit within 30 s of SIGTERM; its log ends:\n{}", self.name, self.log_tail());
        false
    }

    /// The last 20 lines of this process's log.
    fn log_tail(&self) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let lines: Vec<&str> = text.lines().collect();
        lines[lines.len().saturating_sub(20)..].join("\n")
    }

    /// Kills the process with SIGKILL (no chance to clean up) and reaps it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Kills the process with SIGKILL (no chance to flush anything) and reaps it.
    pub fn kill9(mut self) {
        self.kill();
    }

    /// The process id (for `/proc` and signals).
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Starts `program` (a path, not a workspace binary) with `args`, logged as `name`.
    pub fn start_cmd(name: &str, program: &str, args: &[&str]) -> Proc {
        Self::spawn(name, Path::new(program), args)
    }

    pub fn is_running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A loopback TCP port that was free a moment ago, below Linux's ephemeral range (32768 and
/// up): the kernel hands ephemeral ports to every `:0` listener and outgoing connection, so
/// one picked from there can be taken by another process before the test's router binds it
/// (the router then exits and everything waiting on it hangs). Each test process starts at
/// its own offset and never offers a port twice.
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    const LOW: u32 = 20_000;
    const SPAN: u32 = 12_000;
    static NEXT: AtomicU32 = AtomicU32::new(0);
    let start = std::process::id().wrapping_mul(7_919) % SPAN;
    for _ in 0..SPAN {
        let k = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = (LOW + (start + k) % SPAN) as u16;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("free port")
}

/// A client-mode session connected to `endpoint`.
pub async fn client(endpoint: &str) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"client\"").expect("mode");
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).expect("connect");
    // Zenoh's own deadline: open gives up and fails after it. (An outer timeout alone
    // would not do: open blocks its thread, and the test's runtime waits for that thread
    // when the test fails.)
    c.insert_json5("connect/timeout_ms", "30000").expect("timeout");
    c.insert_json5("scouting/multicast/enabled", "false").expect("scouting");
    let open = tokio::task::spawn_blocking(move || zenoh::Wait::wait(zenoh::open(c)));
    open.await.expect("open task").unwrap_or_else(|e| panic!("no router answered at {endpoint} within 30 s: {e}"))
}

/// Gets `selector` and decodes the first good reply; retries until `deadline` passes.
pub async fn get<T: DeserializeOwned + Validate>(
    s: &zenoh::Session,
    selector: &str,
    payload: Option<Vec<u8>>,
    deadline: Duration,
) -> T {
    let until = std::time::Instant::now() + deadline;
    loop {
        let mut g = s.get(selector).timeout(Duration::from_secs(3));
        if let Some(p) = &payload {
            g = g.payload(p.clone()).encoding(zenoh::bytes::Encoding::from(Format::POSTCARD_MIME));
        }
        if let Ok(replies) = g.await {
            while let Ok(r) = replies.recv_async().await {
                if let Ok(sample) = r.result() {
                    let fmt = node::format_of(sample.encoding());
                    match proto::decode_with::<T>(&sample.payload().to_bytes(), fmt, &Limits::default()) {
                        Ok(v) => return v,
                        Err(e) => panic!("bad reply to {selector}: {e}"),
                    }
                }
            }
        }
        assert!(std::time::Instant::now() < until, "no reply to {selector} in {deadline:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The plan `cleaner` would get at `pos`, asked as a live cleaner asks: holding its
/// liveliness token (the hub plans only for live cleaners). The token goes when this
/// returns, so the hub drops the lease at its next tick.
pub async fn plan_as_live(
    s: &zenoh::Session,
    site: &str,
    cleaner: &str,
    pos: [f32; 2],
    deadline: Duration,
) -> proto::CleaningPlan {
    let token = s
        .liveliness()
        .declare_token(proto::keys::health(site, &proto::keys::cleaner_process(cleaner)))
        .await
        .expect("liveliness token");
    let req = proto::PlanRequest { version: proto::VERSION, cleaner: cleaner.into(), pos_map_m: Some(pos) };
    let plan = get(s, &proto::keys::plan(site, cleaner), Some(proto::encode(&req, Format::Postcard)), deadline).await;
    token.undeclare().await.expect("token undeclared");
    plan
}
