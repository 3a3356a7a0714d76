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
}
