//! The one progress bar every offline command shows (`fusion-hub replay` and `bench`,
//! `accuracy`, `plan-bench`, `crowd-sim`). A library loop asks for a bar freely; it is
//! drawn (on stderr) only when the binary called `enable()`, stderr is a terminal and
//! `CI` is unset, so tests, logs, pipes and CI stay quiet. A crate of its own because
//! `planner` and `crowd-sim` are pure libraries that must not pull in Zenoh with `node`.

use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};

pub use indicatif::ProgressBar;
use indicatif::{ProgressDrawTarget, ProgressStyle};

static ENABLED: AtomicBool = AtomicBool::new(false);

/// Called by a command's `main`: bars may be drawn in this process.
pub fn enable() {
    ENABLED.store(true, Ordering::Relaxed);
}

/// Whether bars are drawn in this process.
pub fn visible() -> bool {
    ENABLED.load(Ordering::Relaxed) && std::io::stderr().is_terminal() && std::env::var_os("CI").is_none()
}

/// A bar of `len` steps (a spinner with a count when the length is unknown) labelled
/// `what`; hidden unless `visible()`. Tick it with `inc`, end it with `finish_and_clear`.
pub fn bar(len: Option<u64>, what: &str) -> ProgressBar {
    if !visible() {
        return ProgressBar::hidden();
    }
    let (pb, template) = match len {
        Some(n) => (ProgressBar::new(n), "{prefix:>12} [{bar:40}] {pos}/{len} ({eta} left)"),
        None => (ProgressBar::new_spinner(), "{prefix:>12} {spinner} {pos} ({per_sec})"),
    };
    pb.set_draw_target(ProgressDrawTarget::stderr());
    if let Ok(style) = ProgressStyle::with_template(template) {
        pb.set_style(style.progress_chars("=> "));
    }
    pb.set_prefix(what.to_string());
    pb
}

#[cfg(test)]
mod tests {
    #[test]
    fn hidden_until_enabled_and_counts_either_way() {
        // Not enabled: hidden even on a terminal.
        let pb = super::bar(Some(10), "test");
        assert!(pb.is_hidden());
        pb.inc(3);
        assert_eq!(pb.position(), 3);
        super::enable();
        let pb = super::bar(None, "test");
        assert_eq!(pb.is_hidden(), !super::visible());
        if std::env::var_os("CI").is_some() {
            assert!(pb.is_hidden(), "CI must stay quiet");
        }
    }
}
