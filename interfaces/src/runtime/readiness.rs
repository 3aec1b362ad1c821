//! Start-up readiness, as the launcher waits for it (docs/architecture.md §5).
//!
//! The launcher gives each child the write end of a pipe and its number in
//! `ECHELON_READY_FD`; the child writes one line once its ports are open and it
//! is about to enter its loop, then closes the pipe. This is the s6/systemd
//! "notify" idea without a daemon: the launcher starts dependants only after that
//! line, and a child that exits or times out before it never became ready.

use std::io::Write;
use std::os::fd::FromRawFd;

pub const READY_FD_ENV: &str = "ECHELON_READY_FD";

/// Tells the launcher (if any) that this process is ready. A process started by
/// hand has no pipe; then this does nothing. Idempotent: the variable is removed
/// so the pipe is written at most once.
pub fn notify_ready() {
    let Ok(value) = std::env::var(READY_FD_ENV) else {
        return;
    };
    // SAFETY: single-threaded start-up of a node process, before its loop; no
    // other thread reads the environment concurrently.
    unsafe { std::env::remove_var(READY_FD_ENV) };
    let Ok(fd) = value.parse::<i32>() else {
        tracing::warn!("ignoring malformed {READY_FD_ENV}={value:?}");
        return;
    };
    if fd < 3 {
        tracing::warn!("ignoring {READY_FD_ENV}={fd}: not a pipe of ours");
        return;
    }
    // SAFETY: the launcher passed us this descriptor for exactly this purpose and
    // nothing else in the process owns it; the File closes it when dropped.
    let mut pipe = unsafe { std::fs::File::from_raw_fd(fd) };
    if let Err(e) = pipe.write_all(b"ready\n") {
        tracing::warn!("could not report readiness to the launcher: {e}");
    }
}
