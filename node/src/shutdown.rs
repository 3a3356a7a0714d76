//! Bounded shutdown: each phase of a process's shutdown runs under its own deadline, and
//! the whole of it under one more, after which the process exits non-zero naming the
//! phase that held it. Every phase is logged as it starts (`Shutdown phase`, `phase=`),
//! so the last such line of a log says where a stuck process was.

use std::future::{Future, IntoFuture};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

/// The exit code of a process whose shutdown overran its overall deadline.
pub const EXIT_SHUTDOWN_OVERRAN: i32 = 3;
/// The longest `run_main` waits, once its future is done, for blocking work still
/// running on the runtime (a cleaning plan nobody will take any more): it is left, not
/// waited for.
pub const TEARDOWN: Duration = Duration::from_secs(2);

/// The overall shutdown deadline of a process that only has to stop its own work and
/// close its session (cameras, robots, cleaners, the router).
pub const NODE_SHUTDOWN: Duration = Duration::from_secs(15);
/// How long closing a Zenoh session may take (Zenoh's own default is 10 s).
pub const SESSION_CLOSE: Duration = Duration::from_secs(5);

/// A shutdown in progress. Its overall deadline holds until the last clone is dropped.
#[derive(Debug, Clone)]
pub struct Shutdown {
    inner: Arc<Inner>,
}

#[derive(Debug)]
struct Inner {
    started: Instant,
    phase: Arc<Mutex<&'static str>>,
    /// The phases that overran: the process ends non-zero even if the rest went well.
    overran: Mutex<Vec<&'static str>>,
    /// Dropped with the shutdown, which disarms the deadline.
    _armed: mpsc::Sender<()>,
}

impl Inner {
    fn overran(&self) -> std::sync::MutexGuard<'_, Vec<&'static str>> {
        crate::sync::lock(&self.overran)
    }
}

impl Shutdown {
    /// Starts a shutdown and arms its overall deadline: if the shutdown is still under
    /// way after `overall`, a watchdog thread logs the phase it is in and exits the
    /// process with `EXIT_SHUTDOWN_OVERRAN`. A thread, so no stuck task or runtime can
    /// hold it.
    pub fn begin(overall: Duration) -> Shutdown {
        let (armed, disarmed) = mpsc::channel::<()>();
        let phase = Arc::new(Mutex::new("begin"));
        let inner = Inner { started: Instant::now(), phase: phase.clone(), overran: Mutex::default(), _armed: armed };
        tracing::info!(deadline_ms = overall.as_millis() as u64, "Shutting down");
        let spawned = std::thread::Builder::new().name("shutdown-deadline".into()).spawn(move || {
            if disarmed.recv_timeout(overall) != Err(mpsc::RecvTimeoutError::Timeout) {
                return;
            }
            let phase = *crate::sync::lock(&phase);
            let message = format!("Shutdown overran its deadline of {overall:?} in phase `{phase}`; exiting");
            tracing::error!(phase, deadline_ms = overall.as_millis() as u64, "{message}");
            eprintln!("{message}");
            std::process::exit(EXIT_SHUTDOWN_OVERRAN);
        });
        if let Err(error) = spawned {
            tracing::warn!(%error, "No overall shutdown deadline: its thread did not start");
        }
        Shutdown { inner: Arc::new(inner) }
    }

    /// Runs `work` as phase `name` for at most `limit`. An overrun is logged naming the
    /// phase, the phase is abandoned (`None`) and the shutdown goes on to the next one.
    pub async fn phase<T>(&self, name: &'static str, limit: Duration, work: impl IntoFuture<Output = T>) -> Option<T> {
        self.enter(name, limit);
        let started = Instant::now();
        match tokio::time::timeout(limit, work).await {
            Ok(v) => {
                tracing::debug!(phase = name, took_ms = started.elapsed().as_millis() as u64, "Shutdown phase done");
                Some(v)
            }
            Err(_) => {
                self.overran(name, limit);
                None
            }
        }
    }

    /// Runs the blocking `work` as phase `name` on a thread of its own for at most
    /// `limit`; on an overrun the thread is left behind (it ends with the process) and
    /// the shutdown goes on.
    pub async fn blocking<T: Send + 'static>(
        &self,
        name: &'static str,
        limit: Duration,
        work: impl FnOnce() -> T + Send + 'static,
    ) -> Option<T> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        let thread = std::thread::Builder::new().name(format!("shutdown-{name}")).spawn(move || {
            let _ = tx.send(work());
        });
        if let Err(error) = thread {
            tracing::warn!(phase = name, %error, "Shutdown phase skipped: no thread for it");
            self.inner.overran().push(name);
            return None;
        }
        self.phase(name, limit, rx).await.and_then(Result::ok)
    }

    /// Closes `session` as phase `session` within `limit` (which is Zenoh's own close
    /// deadline too). Errs when Zenoh reports the close failed; an overrun is counted.
    pub async fn close_session(&self, session: &zenoh::Session, limit: Duration) -> anyhow::Result<()> {
        match self.phase("session", limit, session.close().timeout(limit)).await {
            Some(Err(e)) => Err(anyhow::anyhow!("closing the Zenoh session: {e}")),
            _ => Ok(()),
        }
    }

    /// Marks `name` (short work run inline) as the phase under way.
    pub fn enter(&self, name: &'static str, limit: Duration) {
        *crate::sync::lock(&self.inner.phase) = name;
        tracing::info!(phase = name, limit_ms = limit.as_millis() as u64, "Shutdown phase");
    }

    /// The phases that overran so far.
    pub fn overran_phases(&self) -> Vec<&'static str> {
        self.inner.overran().clone()
    }

    /// Logs the end of the shutdown and how long it took; errs naming the phases that
    /// overran, if any, so the process exits non-zero.
    pub fn finish(self) -> anyhow::Result<()> {
        let took_ms = self.inner.started.elapsed().as_millis() as u64;
        let overran = self.overran_phases();
        tracing::info!(took_ms, ?overran, "Shutdown done");
        anyhow::ensure!(overran.is_empty(), "shutdown phases overran their deadlines: {}", overran.join(", "));
        Ok(())
    }

    fn overran(&self, name: &'static str, limit: Duration) {
        self.inner.overran().push(name);
        tracing::warn!(
            phase = name,
            limit_ms = limit.as_millis() as u64,
            "Shutdown phase overran its deadline; abandoned"
        );
    }
}

/// Runs a binary's `main` future on a multi-threaded runtime, then stops the runtime
/// without waiting more than `TEARDOWN` for blocking work still running (dropping a
/// runtime waits for every blocking task, however long it takes).
pub fn run_main<T>(main: impl Future<Output = anyhow::Result<T>>) -> anyhow::Result<T> {
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let out = rt.block_on(main);
    let started = Instant::now();
    rt.shutdown_timeout(TEARDOWN);
    if started.elapsed() >= TEARDOWN {
        tracing::warn!(limit_ms = TEARDOWN.as_millis() as u64, "Blocking work still running at exit was left");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_phase_that_overruns_is_abandoned_and_the_shutdown_goes_on() {
        let s = Shutdown::begin(Duration::from_secs(600));
        assert_eq!(s.phase("quick", Duration::from_secs(5), async { 7 }).await, Some(7));
        assert!(s.overran_phases().is_empty());
        assert_eq!(s.phase("stuck", Duration::from_millis(50), std::future::pending::<()>()).await, None);
        let blocked = s.blocking("blocked", Duration::from_millis(50), || std::thread::sleep(Duration::from_secs(2)));
        assert_eq!(blocked.await, None);
        assert_eq!(s.blocking("join", Duration::from_secs(5), || 3).await, Some(3));
        assert_eq!(s.overran_phases(), ["stuck", "blocked"]);
        let err = s.finish().expect_err("phases overran").to_string();
        assert_eq!(err, "shutdown phases overran their deadlines: stuck, blocked");
    }

    /// Past the overall deadline the process exits with `EXIT_SHUTDOWN_OVERRAN`, naming
    /// the phase it was stuck in; a shutdown that ended in time disarms it (this test
    /// runs itself again as those processes).
    #[test]
    fn a_stuck_shutdown_exits_non_zero_naming_its_phase() {
        const NAME: &str = "shutdown::tests::a_stuck_shutdown_exits_non_zero_naming_its_phase";
        match std::env::var("PROXEMAP_SHUTDOWN_CHILD").as_deref() {
            Ok("stuck") => {
                let s = Shutdown::begin(Duration::from_millis(300));
                s.enter("stuck", Duration::from_secs(60));
                std::thread::sleep(Duration::from_secs(60));
                return;
            }
            Ok("done") => {
                let s = Shutdown::begin(Duration::from_millis(300));
                s.enter("quick", Duration::from_secs(60));
                s.finish().expect("no phase overran");
                std::thread::sleep(Duration::from_secs(1));
                return;
            }
            _ => {}
        }
        let child = |mode: &str| {
            let exe = std::env::current_exe().expect("test binary");
            let args = ["--exact", NAME, "--nocapture", "--test-threads", "1"];
            std::process::Command::new(exe).args(args).env("PROXEMAP_SHUTDOWN_CHILD", mode).output().expect("runs")
        };
        let stuck = child("stuck");
        let stderr = String::from_utf8_lossy(&stuck.stderr);
        assert_eq!(stuck.status.code(), Some(EXIT_SHUTDOWN_OVERRAN), "{stderr}");
        assert!(stderr.contains("in phase `stuck`; exiting"), "{stderr}");
        let done = child("done");
        assert!(done.status.success(), "{}", String::from_utf8_lossy(&done.stderr));
    }
}
