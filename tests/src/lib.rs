//! Helpers for the cross-process tests: built binaries started as child processes that
//! die with the test, free loopback ports, a client session, and queries with timeouts.

pub mod deploy;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub mod netns;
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

/// Path of a workspace binary built by `cargo build --bins --lib` (the test command does
/// that first; `--lib` for the storage volume, a library). Fails clearly when it is missing.
pub fn bin(name: &str) -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| root().join("target"));
    let p = target.join("debug").join(name);
    assert!(p.exists(), "{} is missing: run `cargo build --workspace --bins --lib` first", p.display());
    p
}

/// A child process killed (SIGTERM, then SIGKILL) when dropped.
pub struct Proc {
    pub name: String,
    child: Child,
    /// Where its stderr (its log) goes.
    pub log: PathBuf,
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
    /// When it did not, prints why (shown with the failing test): its exit status or the
    /// wait that ran out, the shutdown phase its log was in last, and the log's tail.
    pub fn stop(mut self) -> bool {
        match self.try_stop() {
            Ok(()) => true,
            Err(why) => {
                eprintln!("{why}");
                false
            }
        }
    }

    /// Sends SIGTERM and waits up to `STOP_WAIT` for the process to exit with success;
    /// the error says why it did not (see `stop`).
    pub fn try_stop(&mut self) -> Result<(), String> {
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-TERM", &pid]).status();
        let until = std::time::Instant::now() + STOP_WAIT;
        let outcome = loop {
            match self.child.try_wait() {
                Ok(Some(status)) if status.success() => return Ok(()),
                Ok(Some(status)) => break format!("exited with {status}"),
                Ok(None) if std::time::Instant::now() >= until => {
                    break format!("still running {STOP_WAIT:?} after SIGTERM")
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(100)),
                Err(error) => break format!("cannot be waited for: {error}"),
            }
        };
        let log = std::fs::read_to_string(&self.log).unwrap_or_default();
        Err(stop_report(&self.name, &outcome, &self.log, &log))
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
    /// Kills the process. When the test is failing (the drop runs while unwinding), the
    /// tail of its log is printed first, so a failure seen only on CI names what each
    /// process last said.
    fn drop(&mut self) {
        if std::thread::panicking() {
            const TAIL: usize = 25;
            let status = match self.child.try_wait() {
                Ok(Some(s)) => format!("had exited with {s}"),
                _ => "was running".to_string(),
            };
            let plain = strip_ansi(&std::fs::read_to_string(&self.log).unwrap_or_default());
            let lines = without_backtraces(&plain);
            let tail = lines[lines.len().saturating_sub(TAIL)..].join("\n");
            eprintln!(
                "--- {} {status}; the last {TAIL} lines of {} (backtrace frames left out):\n{tail}",
                self.name,
                self.log.display()
            );
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// How long `Proc::stop` waits after SIGTERM: longer than any process's own shutdown
/// deadline (`node::NODE_SHUTDOWN`, the hub's `--shutdown-s`, 90 s by default), so a
/// stuck process says itself which phase held it.
pub const STOP_WAIT: Duration = Duration::from_secs(120);

/// What `Proc::stop` says about a process that did not exit cleanly: `outcome`, where
/// its shutdown got to by its log (`log`, read from `path`: the last phase it began,
/// the phases that overran, whether it finished) and the log's tail.
pub fn stop_report(name: &str, outcome: &str, path: &Path, log: &str) -> String {
    const TAIL: usize = 40;
    let plain = strip_ansi(log);
    let lines = without_backtraces(&plain);
    let phase_of = |l: &str| {
        let (_, rest) = l.split_once("phase=")?;
        Some(rest.split_whitespace().next().unwrap_or_default().trim_matches('"').to_string())
    };
    let began = lines.iter().any(|l| l.contains("Shutting down"));
    let last = lines.iter().rev().find(|l| l.contains("Shutdown phase")).and_then(|l| phase_of(l));
    let last = match (began, last) {
        (false, _) => "none (it had not begun to shut down)".to_string(),
        (true, None) => "begin".to_string(),
        (true, Some(p)) => p,
    };
    let overran: Vec<String> = lines.iter().filter(|l| l.contains("overran")).filter_map(|l| phase_of(l)).collect();
    let finished = if lines.iter().any(|l| l.contains("Shutdown done")) { "yes" } else { "no" };
    let tail = lines[lines.len().saturating_sub(TAIL)..].join("\n");
    format!(
        "{name} did not exit cleanly: {outcome}; last shutdown phase: {last}; phases that overran: {overran:?}; \
         shutdown finished: {finished}\n--- last {TAIL} lines of {} ---\n{tail}\n---",
        path.display()
    )
}

/// The lines of `log` less the frames of any backtrace in it (`  12: fn` and `at file:line`),
/// so a log's tail shows the error or panic message that came before them.
pub fn without_backtraces(log: &str) -> Vec<&str> {
    let frame = |l: &str| {
        let t = l.trim_start();
        let numbered = t.split_once(": ").is_some_and(|(n, _)| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
        l.starts_with(' ') && (numbered || t.starts_with("at "))
    };
    log.lines().filter(|l| !frame(l)).collect()
}

/// `text` without terminal colour codes (`ESC [ ... m`).
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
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

/// A copy of the food court in a temporary directory of its own (`tag`), with the one
/// place its site.toml says `from` saying `to` instead (a variant for one test).
pub fn site_copy(tag: &str, from: &str, to: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("proxemap-site-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("site dir");
    for e in std::fs::read_dir(foodcourt()).expect("site") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), dir.join(e.file_name())).expect("copy");
    }
    let toml = std::fs::read_to_string(dir.join("site.toml")).expect("site.toml");
    let changed = toml.replacen(from, to, 1);
    assert_ne!(changed, toml, "the site file no longer says {from}");
    std::fs::write(dir.join("site.toml"), changed).expect("site.toml");
    dir
}

/// One HTTP/1.1 GET on loopback (`node::http_get`).
pub use node::http_get as http_get_raw;

#[cfg(test)]
mod log_tests {
    use super::without_backtraces;

    #[test]
    fn a_backtrace_is_left_out_and_the_error_kept() {
        let log = "INFO starting\nError: opening the router: Address in use\n\nStack backtrace:\n   0: std::backtrace::Backtrace::create\n             at /rustc/x/library/std/src/backtrace.rs:331:13\n  12: main\nINFO  at 3 m: 1 person";
        assert_eq!(
            without_backtraces(log),
            [
                "INFO starting",
                "Error: opening the router: Address in use",
                "",
                "Stack backtrace:",
                "INFO  at 3 m: 1 person"
            ]
        );
    }
}
