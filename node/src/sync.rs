//! The one way a Proxemap process takes a lock, and its one policy on poisoning.
//!
//! A panic while a lock is held is a bug, and it may have left the data half-updated
//! (a hub state between two steps of one frame, a lane table between two queues). No code
//! goes on with such data: the next lock taken after the panic ends the process, with an
//! error in its log and exit code [`EXIT_POISONED`]. Its supervisor restarts it (every
//! unit in `deploy/systemd` has `Restart=always`), and it resumes from what it persists:
//! the hub from its snapshot, a robot or cleaner from its state file, a camera from its
//! replay buffer's peers. Continuing instead would serve maps and plans from a state no
//! input sequence could have produced.

use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

/// The exit code of a process that found a lock poisoned (`EX_SOFTWARE`).
pub const EXIT_POISONED: i32 = 70;

/// Locks `m`; a poisoned lock ends the process (see the module's policy).
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    match m.lock() {
        Ok(g) => g,
        Err(_) => poisoned(),
    }
}

/// Waits on `cv` for at most `d`, as [`lock`] does: poisoning ends the process.
pub fn wait_timeout<'a, T>(cv: &Condvar, g: MutexGuard<'a, T>, d: Duration) -> MutexGuard<'a, T> {
    match cv.wait_timeout(g, d) {
        Ok((g, _)) => g,
        Err(_) => poisoned(),
    }
}

fn poisoned() -> ! {
    tracing::error!(
        exit_code = EXIT_POISONED,
        "A lock was poisoned by a panic while it was held: its data may be half-updated, so the \
         process exits for its supervisor to restart it from its snapshot or state file"
    );
    std::process::exit(EXIT_POISONED)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_lock_nobody_panicked_under_is_taken() {
        let m = Mutex::new(1);
        *lock(&m) += 1;
        assert_eq!(*lock(&m), 2);
        let cv = Condvar::new();
        let g = wait_timeout(&cv, lock(&m), Duration::from_millis(1));
        assert_eq!(*g, 2);
    }

    /// Set in the child process [`a_poisoned_lock_ends_the_process_with_code_70`] starts.
    const CHILD: &str = "PROXEMAP_SYNC_POISON_CHILD";

    /// In the child: a thread panics holding the lock, then the lock is taken again. Run on
    /// its own this test only returns, so it passes.
    #[test]
    fn poison_a_lock_then_take_it() {
        if std::env::var_os(CHILD).is_none() {
            return;
        }
        let m = std::sync::Arc::new(Mutex::new(0u32));
        let m2 = m.clone();
        let _ = std::thread::spawn(move || {
            let mut g = lock(&m2);
            *g += 1;
            panic!("half-way through an update");
        })
        .join();
        assert!(m.is_poisoned());
        let _g = lock(&m);
        unreachable!("lock() returned a poisoned lock's guard");
    }

    #[test]
    fn a_poisoned_lock_ends_the_process_with_code_70() {
        // The test binary again, running only the child test above: the exit is the
        // whole process's, so it cannot happen in this one.
        let out = std::process::Command::new(std::env::current_exe().expect("test binary"))
            .args(["--exact", "sync::tests::poison_a_lock_then_take_it", "--test-threads", "1"])
            .env(CHILD, "1")
            .output()
            .expect("the test binary runs");
        assert_eq!(out.status.code(), Some(EXIT_POISONED), "{}", String::from_utf8_lossy(&out.stderr));
    }
}
