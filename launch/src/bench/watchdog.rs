//! Every bench prints its progress and has an overall timeout.
//!
//! A bench that waits on processes can hang: a pipeline stage that stops
//! answering, a peer that never connects. [`start`] arms a watchdog thread for
//! the whole bench; [`progress`] prints a progress line and remembers it. When
//! the timeout passes (or SIGTERM arrives), the watchdog says how long the
//! bench ran and what it was last doing, then stops it:
//!
//! 1. it raises SIGTERM in its own process, so that a stack the bench runs
//!    under the supervisor stops cleanly (children stopped, shared memory
//!    removed) and the bench fails with the supervisor's outcome;
//! 2. if the process is still alive after [`STOP_GRACE`] (the bench was in a
//!    loop of its own), it kills the helper processes it started through
//!    [`spawn`], removes the shared memory of the domains it registered with
//!    [`register_domain`], and exits with [`EXIT_TIMED_OUT`].
//!
//! Helper processes started through [`spawn`] also die with the bench
//! (`PR_SET_PDEATHSIG`), however it ends.

use std::os::unix::process::CommandExt;
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use interfaces::runtime::{Domain, Mode, RealtimeSettings, Runtime, RuntimeConfig};

/// The exit code of a bench the watchdog stopped (as `timeout(1)`'s).
pub const EXIT_TIMED_OUT: i32 = 124;

/// How long the watchdog waits for a bench to stop by itself after SIGTERM:
/// the supervisor's grace period for a stopping child (3 s) and some.
pub const STOP_GRACE: Duration = Duration::from_secs(6);

/// What the watchdog knows of the running bench.
struct State {
    bench: String,
    /// The last progress line and when it was printed.
    last: Option<(String, Instant)>,
    /// Helper processes of the bench (pids), killed if it has to stop.
    children: Vec<u32>,
    domains: Vec<Domain>,
}

static STATE: Mutex<Option<State>> = Mutex::new(None);

fn state() -> MutexGuard<'static, Option<State>> {
    // A panic while holding the lock leaves the state as it was: still usable.
    STATE
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Arms the watchdog of `bench` (its name, for messages): after `timeout`,
/// the bench is stopped as the module doc says. Call once, before the bench.
pub fn start(bench: &str, timeout: Duration) -> Result<()> {
    *state() = Some(State {
        bench: bench.to_owned(),
        last: None,
        children: Vec::new(),
        domains: Vec::new(),
    });
    // SIGTERM (the watchdog's own, or a user's) sets a flag instead of killing
    // the process outright, so that the watchdog can clean up after a bench
    // that runs no stack. A stack's supervisor sees the signal too.
    let terminated = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(libc::SIGTERM, terminated.clone())
        .context("install the bench's SIGTERM handler")?;
    std::thread::Builder::new()
        .name("bench-watchdog".into())
        .spawn(move || watch(timeout, &terminated))
        .context("start the bench watchdog")?;
    Ok(())
}

fn watch(timeout: Duration, terminated: &AtomicBool) {
    let started = Instant::now();
    let mut stopping: Option<Instant> = None;
    loop {
        std::thread::sleep(Duration::from_millis(100));
        if stopping.is_none() {
            if terminated.load(Ordering::Relaxed) {
                eprintln!("{}: stopping on SIGTERM", describe(started));
                stopping = Some(Instant::now());
            } else if started.elapsed() >= timeout {
                eprintln!(
                    "{}: no result within its timeout of {} s (--timeout-s): stopping it",
                    describe(started),
                    timeout.as_secs_f64()
                );
                stopping = Some(Instant::now());
                // SAFETY: raise only sends a signal to this process.
                unsafe {
                    libc::raise(libc::SIGTERM);
                }
            }
        } else if stopping.is_some_and(|at| at.elapsed() >= STOP_GRACE) {
            force_stop();
        }
    }
}

/// "echelon bench NAME: ran N s; last: WHAT (M s ago)".
fn describe(started: Instant) -> String {
    let guard = state();
    let Some(s) = guard.as_ref() else {
        return "echelon bench".to_owned();
    };
    let last = match &s.last {
        Some((what, at)) => format!(
            "last progress \"{what}\", {:.1} s ago",
            at.elapsed().as_secs_f64()
        ),
        None => "no progress reported yet".to_owned(),
    };
    format!(
        "echelon bench {}: ran {:.1} s, {last}",
        s.bench,
        started.elapsed().as_secs_f64()
    )
}

/// The bench did not stop by itself: kill its helpers, remove its shared
/// memory, exit.
fn force_stop() -> ! {
    let (children, domains) = clean_up();
    eprintln!(
        "echelon bench: stopped by its watchdog ({children} helper process(es) killed, {domains} domain(s) cleaned)"
    );
    std::process::exit(EXIT_TIMED_OUT)
}

/// The bench has returned, with its result or with an error: helpers still
/// running are killed and reaped, and its domains' shared memory removed. A
/// bench that fails half-way (its watchdog's SIGTERM ended a wait in its own
/// loop, a peer died) returns early past its own clean-up; without this its
/// helpers died only with it (`PR_SET_PDEATHSIG`, SIGKILL) and left their
/// shared memory behind.
pub fn finish() {
    clean_up();
}

/// Kills the helpers that are still running, reaps them, then removes the
/// registered domains' shared memory; returns how many of each.
fn clean_up() -> (usize, usize) {
    let (children, domains) = match state().as_mut() {
        Some(s) => (
            std::mem::take(&mut s.children),
            std::mem::take(&mut s.domains),
        ),
        None => (Vec::new(), Vec::new()),
    };
    let mut killed = 0;
    for &pid in &children {
        let pid = pid as libc::pid_t;
        let mut status = 0;
        // SAFETY: waitpid and kill on a child of this process. A child not
        // yet reaped keeps its pid (no other process can have it), so only
        // our own running helpers are killed; one its owner has reaped
        // answers ECHILD and is left alone.
        unsafe {
            if libc::waitpid(pid, &mut status, libc::WNOHANG) == 0 {
                libc::kill(pid, libc::SIGKILL);
                libc::waitpid(pid, &mut status, 0);
                killed += 1;
            }
        }
    }
    for domain in &domains {
        let _ = domain.remove_resources();
    }
    (killed, domains.len())
}

/// Prints a progress line of `bench` and remembers it for the watchdog.
pub fn progress(bench: &str, what: &str) {
    eprintln!("echelon bench {bench}: {what}");
    if let Some(s) = state().as_mut() {
        s.last = Some((format!("{bench}: {what}"), Instant::now()));
    }
}

/// Starts a helper process of the bench: it dies with the bench
/// (`PR_SET_PDEATHSIG`), and the watchdog kills it if the bench has to stop.
pub fn spawn(command: &mut Command) -> std::io::Result<Child> {
    // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
    unsafe {
        command.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    let child = command.spawn()?;
    if let Some(s) = state().as_mut() {
        s.children.push(child.id());
    }
    Ok(child)
}

/// A domain whose shared memory the watchdog removes if it has to stop the
/// bench (the bench's own runtimes' domains; a supervised stack cleans up its
/// own).
pub fn register_domain(domain: &Domain) {
    if let Some(s) = state().as_mut()
        && !s.domains.contains(domain)
    {
        s.domains.push(domain.clone());
    }
}

/// A bench process's membership of `domain`, in real time.
pub(crate) fn runtime(domain: &Domain, name: &str) -> Result<Runtime> {
    register_domain(domain);
    Ok(Runtime::start(RuntimeConfig {
        name: name.to_owned(),
        domain: domain.clone(),
        mode: Mode::Realtime,
        realtime: RealtimeSettings::default(),
    })?)
}
