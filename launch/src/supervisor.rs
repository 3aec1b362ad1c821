//! The supervisor behind `echelon launch` (docs/architecture.md §5).
//!
//! Every process of the manifest runs as a child of its own (`echelon node
//! KIND …`, in its own process group so a terminal's Ctrl-C reaches only us),
//! started in dependency order and waited on until it reports ready. Their logs
//! are merged, each line prefixed with the process name. A child that fails is
//! restarted by its policy with back-off. The stack ends on Ctrl-C / SIGTERM, at
//! the end of its duration, or when an `ends_stack` process finishes; then the
//! children are stopped in reverse order (SIGINT, a grace period, SIGKILL),
//! every one is reaped, and the domain's shared memory is removed.
//!
//! A required process that fails for good ends the stack with a failure
//! (exit 1), the others stopped as above, so the recorder still finishes its
//! file. In lockstep that is what a dead simulator does: it cannot be
//! restarted (it would start its world again at t = 0, which the rest of the
//! stack discards as old, and every step would wait out its deadline), so
//! `check` refuses a restart policy or `required = false` on it.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use interfaces::runtime::Domain;
use interfaces::runtime::readiness::READY_FD_ENV;

use crate::manifest::{Manifest, Process, RestartPolicy, chain_text};

/// The file descriptor number on which a child finds its readiness pipe.
const READY_FD: i32 = 3;

/// How the stack ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Ctrl-C or SIGTERM.
    Interrupted,
    /// The manifest's duration elapsed.
    DurationElapsed,
    /// A process with `ends_stack = true` exited successfully.
    Finished(String),
    /// A required process failed for good (or never became ready).
    Failed(String),
}

impl Outcome {
    pub fn is_success(&self) -> bool {
        !matches!(self, Outcome::Failed(_))
    }
}

pub struct LaunchOptions {
    /// The `echelon` binary that runs each node.
    pub exe: PathBuf,
    /// The resolved manifest every child is given (`--manifest`).
    pub manifest_file: PathBuf,
    pub domain: Domain,
    /// How long a stopped child may take before SIGKILL.
    pub grace: Duration,
    /// Extra environment of every child (`echelon bench` asks for reports).
    pub env: Vec<(String, String)>,
}

/// What happens to the supervisor, in arrival order.
enum Event {
    Signal(i32),
    /// A child's stdout or stderr closed (it is exiting; reap it soon).
    OutputClosed,
}

struct Running {
    spec: Process,
    child: Child,
    /// Restarts so far.
    restarts: u32,
    /// Its place in the manifest's start order, which a restart keeps: the
    /// stack stops in reverse of it (a restarted recorder must still stop
    /// after the simulator, or the run's end goes unrecorded).
    order: usize,
}

struct Pending {
    spec: Process,
    restarts: u32,
    order: usize,
    at: Instant,
}

/// Runs `manifest` in `domain` as `echelon launch` does: the resolved manifest
/// goes to a run directory the children read it from (removed afterwards),
/// every child is this binary. Returns how the stack ended.
pub fn run_stack(manifest: &Manifest, domain: Domain, grace: Duration) -> Result<Outcome> {
    run_stack_with_env(manifest, domain, grace, Vec::new())
}

/// [`run_stack`], with `env` added to every child's environment.
pub fn run_stack_with_env(
    manifest: &Manifest,
    domain: Domain,
    grace: Duration,
    env: Vec<(String, String)>,
) -> Result<Outcome> {
    let run_dir = std::env::temp_dir().join(format!("echelon-{domain}"));
    std::fs::create_dir_all(&run_dir).with_context(|| format!("create {}", run_dir.display()))?;
    let manifest_file = run_dir.join("manifest.toml");
    std::fs::write(&manifest_file, manifest.to_toml_string())
        .with_context(|| format!("write {}", manifest_file.display()))?;
    let options = LaunchOptions {
        exe: std::env::current_exe().context("locate the echelon binary")?,
        manifest_file,
        domain,
        grace,
        env,
    };
    let outcome = launch(manifest, &options);
    let _ = std::fs::remove_dir_all(&run_dir);
    outcome
}

pub fn launch(manifest: &Manifest, options: &LaunchOptions) -> Result<Outcome> {
    // The stack's domain and the sub-domains of its processes (docs/architecture.md §9), each
    // checked before anything starts.
    let mut domains = vec![options.domain.clone()];
    for process in &manifest.processes {
        let domain = process_domain(&options.domain, process)?;
        if !domains.contains(&domain) {
            domains.push(domain);
        }
    }
    let (events_tx, events) = mpsc::channel();
    let signals = forward_signals(events_tx.clone())?;
    let mut stack = Stack {
        options,
        running: Vec::new(),
        pending: Vec::new(),
        events_tx,
    };
    let outcome = stack.run(manifest, &events);
    stack.stop_all();
    signals.close();
    for domain in &domains {
        match domain.remove_resources() {
            Ok(n) => tracing::debug!("removed {n} shared-memory resource(s) of domain {domain}"),
            Err(e) => tracing::warn!("could not remove the resources of domain {domain}: {e}"),
        }
    }
    outcome
}

/// The domain `process` joins: the stack's, or its sub-domain.
fn process_domain(stack: &Domain, process: &Process) -> Result<Domain> {
    match &process.domain {
        None => Ok(stack.clone()),
        Some(label) => stack.sub(label).with_context(|| {
            format!(
                "process {}: its domain {stack}-{label} is not a valid domain name (use a shorter --domain)",
                process.name
            )
        }),
    }
}

struct Stack<'a> {
    options: &'a LaunchOptions,
    running: Vec<Running>,
    pending: Vec<Pending>,
    events_tx: Sender<Event>,
}

impl Stack<'_> {
    fn run(&mut self, manifest: &Manifest, events: &Receiver<Event>) -> Result<Outcome> {
        for (order, spec) in manifest.processes.iter().enumerate() {
            if let Some(signal) = pending_signal(events) {
                tracing::info!("signal {signal} during start-up: stopping");
                return Ok(Outcome::Interrupted);
            }
            match self.start(spec.clone(), 0, order) {
                Ok(()) => {}
                Err(e) if spec.required => {
                    return Ok(Outcome::Failed(format!(
                        "{}: {}",
                        spec.name,
                        chain_text(&e)
                    )));
                }
                Err(e) => tracing::warn!(
                    "optional process {} did not start: {}",
                    spec.name,
                    chain_text(&e)
                ),
            }
        }
        tracing::info!(
            "stack {:?} up: {} process(es) in domain {}",
            manifest.name,
            self.running.len(),
            self.options.domain
        );
        // `duration_s` is stack time: the wall clock in real time; in lockstep
        // the simulator counts it and ends the stack (`ends_stack`).
        let end = match manifest.mode {
            crate::manifest::Mode::Realtime => manifest.duration.map(|d| Instant::now() + d),
            crate::manifest::Mode::Lockstep => None,
        };
        loop {
            if let Some(outcome) = self.reap()? {
                return Ok(outcome);
            }
            if let Some(outcome) = self.restart_due()? {
                return Ok(outcome);
            }
            if end.is_some_and(|end| Instant::now() >= end) {
                return Ok(Outcome::DurationElapsed);
            }
            // Sleep until the next thing that can happen: a signal, a child's
            // output closing, a restart, the end of the duration. SIGCHLD is
            // not forwarded, so a child that exits without closing its output
            // (it never does: the OS closes it) is still reaped within 200 ms.
            let next = [end, self.pending.iter().map(|p| p.at).min()]
                .into_iter()
                .flatten()
                .min()
                .map(|t| t.saturating_duration_since(Instant::now()))
                .unwrap_or(Duration::MAX)
                .min(Duration::from_millis(200));
            match events.recv_timeout(next) {
                Ok(Event::Signal(signal)) => {
                    tracing::info!("received signal {signal}: stopping the stack");
                    return Ok(Outcome::Interrupted);
                }
                Ok(Event::OutputClosed) | Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => return Ok(Outcome::Interrupted),
            }
        }
    }

    /// Spawns `spec` (`order`: its place in the start order) and waits until
    /// it reports ready.
    fn start(&mut self, spec: Process, restarts: u32, order: usize) -> Result<()> {
        let (ready_read, ready_write) = cloexec_pipe().context("create the readiness pipe")?;
        let mut command = self.command(&spec);
        let ready_fd = ready_write.as_raw_fd();
        // SAFETY: between fork and exec we only call async-signal-safe functions
        // (dup2, fcntl, prctl, getppid) on descriptors we own.
        unsafe {
            command.pre_exec(move || {
                if ready_fd == READY_FD {
                    let flags = libc::fcntl(READY_FD, libc::F_GETFD);
                    libc::fcntl(READY_FD, libc::F_SETFD, flags & !libc::FD_CLOEXEC);
                } else if libc::dup2(ready_fd, READY_FD) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // If the supervisor dies, its children must not drive on.
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                if libc::getppid() == 1 {
                    return Err(std::io::Error::other("launcher exited during spawn"));
                }
                Ok(())
            });
        }
        let mut child = command
            .spawn()
            .with_context(|| format!("spawn {}", self.options.exe.display()))?;
        drop(ready_write);
        self.forward_output(&spec.name, &mut child);
        let pid = child.id();
        tracing::debug!("started {} (pid {pid})", spec.name);
        match wait_ready(ready_read, spec.ready_timeout, &mut child) {
            Ok(()) => {
                tracing::info!("{} ready (pid {pid})", spec.name);
                let at = self
                    .running
                    .iter()
                    .position(|r| r.order > order)
                    .unwrap_or(self.running.len());
                self.running.insert(
                    at,
                    Running {
                        spec,
                        child,
                        restarts,
                        order,
                    },
                );
                Ok(())
            }
            Err(e) => {
                stop_child(&spec.name, &mut child, self.options.grace);
                Err(e)
            }
        }
    }

    fn command(&self, spec: &Process) -> Command {
        // Checked in `launch` before any process starts.
        let domain = process_domain(&self.options.domain, spec)
            .unwrap_or_else(|_| self.options.domain.clone());
        let mut command = Command::new(&self.options.exe);
        command
            .arg("node")
            .arg(&spec.kind)
            .arg("--name")
            .arg(&spec.name)
            .arg("--domain")
            .arg(domain.name())
            .arg("--manifest")
            .arg(&self.options.manifest_file)
            .arg("--params")
            .arg(toml::to_string(&spec.params).unwrap_or_default());
        if let Some(robot) = &spec.robot {
            command.arg("--robot").arg(robot);
        }
        if let Some(rt) = &spec.realtime {
            if let Some(priority) = rt.priority {
                command.arg("--rt-priority").arg(priority.to_string());
            }
            for cpu in &rt.cpus {
                command.arg("--cpu").arg(cpu.to_string());
            }
            if rt.lock_memory {
                command.arg("--lock-memory");
            }
        }
        command
            .envs(self.options.env.iter().map(|(k, v)| (k, v)))
            .env(READY_FD_ENV, READY_FD.to_string())
            .env(interfaces::runtime::DOMAIN_ENV, domain.name())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0);
        command
    }

    /// Copies the child's stdout and stderr to ours, line by line, with its name
    /// in front.
    fn forward_output(&self, name: &str, child: &mut Child) {
        let streams: [Option<Box<dyn Read + Send>>; 2] = [
            child
                .stdout
                .take()
                .map(|s| Box::new(s) as Box<dyn Read + Send>),
            child
                .stderr
                .take()
                .map(|s| Box::new(s) as Box<dyn Read + Send>),
        ];
        for stream in streams.into_iter().flatten() {
            let prefix = format!("[{name}] ");
            let closed = self.events_tx.clone();
            std::thread::spawn(move || {
                let reader = BufReader::new(stream);
                for line in reader.split(b'\n').map_while(Result::ok) {
                    let mut err = std::io::stderr().lock();
                    let _ = err.write_all(prefix.as_bytes());
                    let _ = err.write_all(&line);
                    let _ = err.write_all(b"\n");
                }
                let _ = closed.send(Event::OutputClosed);
            });
        }
    }

    /// Reaps children that exited and decides what follows.
    fn reap(&mut self) -> Result<Option<Outcome>> {
        let mut index = 0;
        while index < self.running.len() {
            let status = self.running[index].child.try_wait()?;
            let Some(status) = status else {
                index += 1;
                continue;
            };
            let Running {
                spec,
                restarts,
                order,
                ..
            } = self.running.remove(index);
            if status.success() {
                tracing::info!("{} finished", spec.name);
                if spec.ends_stack {
                    return Ok(Some(Outcome::Finished(spec.name)));
                }
                continue;
            }
            let what = describe(status);
            match spec.restart {
                RestartPolicy::OnFailure {
                    max_restarts,
                    backoff,
                    max_backoff,
                } if restarts < max_restarts => {
                    let delay = backoff
                        .saturating_mul(1u32 << restarts.min(16))
                        .min(max_backoff);
                    tracing::warn!(
                        "{} {what}; restart {} of {max_restarts} in {} ms",
                        spec.name,
                        restarts + 1,
                        delay.as_millis()
                    );
                    self.pending.push(Pending {
                        spec,
                        restarts: restarts + 1,
                        order,
                        at: Instant::now() + delay,
                    });
                }
                _ if spec.required => {
                    tracing::error!("required process {} {what}", spec.name);
                    return Ok(Some(Outcome::Failed(format!("{} {what}", spec.name))));
                }
                _ => tracing::warn!("optional process {} {what}", spec.name),
            }
        }
        Ok(None)
    }

    fn restart_due(&mut self) -> Result<Option<Outcome>> {
        let now = Instant::now();
        while let Some(i) = self.pending.iter().position(|p| p.at <= now) {
            let Pending {
                spec,
                restarts,
                order,
                ..
            } = self.pending.remove(i);
            let name = spec.name.clone();
            let required = spec.required;
            let policy_left = match spec.restart {
                RestartPolicy::OnFailure { max_restarts, .. } => restarts < max_restarts,
                RestartPolicy::Never => false,
            };
            if let Err(e) = self.start(spec.clone(), restarts, order) {
                if policy_left {
                    tracing::warn!("restart of {name} failed: {}; trying again", chain_text(&e));
                    self.pending.push(Pending {
                        spec,
                        restarts: restarts + 1,
                        order,
                        at: Instant::now() + Duration::from_millis(200),
                    });
                } else if required {
                    return Ok(Some(Outcome::Failed(format!("{name}: {}", chain_text(&e)))));
                } else {
                    tracing::warn!(
                        "optional process {name} could not be restarted: {}",
                        chain_text(&e)
                    );
                }
            }
        }
        Ok(None)
    }

    /// Stops every child, in reverse start order (the manifest's, restarts
    /// included).
    fn stop_all(&mut self) {
        self.pending.clear();
        while let Some(mut running) = self.running.pop() {
            stop_child(&running.spec.name, &mut running.child, self.options.grace);
        }
    }
}

/// SIGINT, up to `grace` for it to exit, then SIGKILL; always reaps.
fn stop_child(name: &str, child: &mut Child, grace: Duration) {
    if let Ok(Some(_)) = child.try_wait() {
        return;
    }
    // An idle-priority child (the recorder) gets no CPU on a saturated
    // machine: back to normal, or it could not finish within `grace`.
    match interfaces::runtime::realtime::lift_idle_priority(child.id()) {
        Ok(0) => {}
        Ok(n) => tracing::debug!("{name}: {n} thread(s) back from idle priority to stop"),
        Err(e) => tracing::debug!("{name} stops at idle priority ({e})"),
    }
    let pid = child.id() as libc::pid_t;
    // SAFETY: plain kill(2) on our own, not yet reaped, child.
    unsafe { libc::kill(pid, libc::SIGINT) };
    if let Some(status) = wait_exit(child, Instant::now() + grace) {
        tracing::debug!("{name} stopped: {}", describe(status));
        return;
    }
    tracing::warn!(
        "{name} ignored SIGINT for {} ms: killing it",
        grace.as_millis()
    );
    let _ = child.kill();
    let _ = child.wait();
}

/// Reaps `child` once it exits, or gives up at `deadline`. Waits on a pidfd,
/// which becomes readable when the child exits, so a child that exits at once
/// is reaped at once (the stack stops one process after another: a fixed poll
/// period would cost each of them that period). Without pidfds (Linux < 5.3),
/// polls every millisecond.
fn wait_exit(child: &mut Child, deadline: Instant) -> Option<ExitStatus> {
    // SAFETY: pidfd_open(2) on our own child, which is not reaped before the
    // descriptor is closed (only this function reaps it); no pointers.
    let raw = unsafe { libc::syscall(libc::SYS_pidfd_open, child.id() as libc::pid_t, 0) };
    // SAFETY: a non-negative result is a new descriptor that we own.
    let pidfd = (raw >= 0).then(|| unsafe { OwnedFd::from_raw_fd(raw as i32) });
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) => {}
            Err(_) => return None,
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return None;
        }
        match &pidfd {
            Some(fd) => {
                let mut pollfd = libc::pollfd {
                    fd: fd.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                };
                let timeout_ms = i32::try_from(left.as_millis().max(1)).unwrap_or(i32::MAX);
                // SAFETY: one valid pollfd; an EINTR only loops again.
                unsafe { libc::poll(&mut pollfd, 1, timeout_ms) };
            }
            None => std::thread::sleep(left.min(Duration::from_millis(1))),
        }
    }
}

/// Waits for the child's "ready" line, its exit, or the timeout.
fn wait_ready(pipe: OwnedFd, timeout: Duration, child: &mut Child) -> Result<()> {
    let deadline = Instant::now() + timeout;
    let mut file = std::fs::File::from(pipe);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            anyhow::bail!("not ready after {:.1} s", timeout.as_secs_f64());
        }
        let mut poll = libc::pollfd {
            fd: file.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = left.as_millis().min(i32::MAX as u128) as i32;
        // SAFETY: one valid pollfd for the duration of the call.
        let rc = unsafe { libc::poll(&mut poll, 1, ms) };
        if rc < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e).context("wait for readiness");
        }
        if rc == 0 {
            continue;
        }
        let mut buf = [0u8; 16];
        let n = file.read(&mut buf).context("read the readiness pipe")?;
        if n > 0 {
            return Ok(());
        }
        // EOF without a line: the child closed the pipe, i.e. it exited.
        let status = child.wait().context("reap a child that was not ready")?;
        anyhow::bail!("{} before it was ready", describe(status));
    }
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(signal)) => format!("was killed by signal {signal}"),
        _ => "ended".to_owned(),
    }
}

fn cloexec_pipe() -> std::io::Result<(OwnedFd, OwnedFd)> {
    let mut fds = [0 as libc::c_int; 2];
    // SAFETY: `fds` has room for the two descriptors pipe2 writes.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: pipe2 succeeded, so both are fresh descriptors we own.
    Ok(unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) })
}

fn pending_signal(events: &Receiver<Event>) -> Option<i32> {
    while let Ok(event) = events.try_recv() {
        if let Event::Signal(s) = event {
            return Some(s);
        }
    }
    None
}

/// A thread that turns SIGINT/SIGTERM into events.
struct SignalForwarder(signal_hook::iterator::Handle);

impl SignalForwarder {
    fn close(self) {
        self.0.close();
    }
}

fn forward_signals(tx: Sender<Event>) -> Result<SignalForwarder> {
    let mut signals = signal_hook::iterator::Signals::new([libc::SIGINT, libc::SIGTERM])
        .context("install the signal handlers")?;
    let handle = signals.handle();
    std::thread::spawn(move || {
        for signal in signals.forever() {
            if tx.send(Event::Signal(signal)).is_err() {
                break;
            }
        }
    });
    Ok(SignalForwarder(handle))
}
