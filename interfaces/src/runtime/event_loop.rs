//! The wait loop every node runs (docs/architecture.md §4): sleep until an input's
//! notification, the interval, an input's deadline, or a termination signal;
//! hand the wake to the node; repeat.
//!
//! Why not iceoryx2's `WaitSet`: in 0.10 every wake of `wait_and_process`
//! allocates (it collects the triggered descriptors into fresh `Vec`s), and a
//! node's steady-state loop must not touch the heap. The loop here waits with
//! `ppoll(2)` on the listeners' file descriptors and on a signal self-pipe, in
//! buffers sized once at start-up, and keeps its own timers on the monotonic
//! clock. It is what the WaitSet does, minus the allocation.
//!
//! Deadlines are wall-clock and apply in real-time mode only. In lockstep the
//! stack may run at any speed, so a wall-clock deadline would fire depending on
//! how busy the machine is and break "same seed, same recording"; there each
//! stage judges staleness against the stack clock instead (see `clock`).

use std::io::Read;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

use super::RuntimeError;
use super::alloc::CycleCounter;
use super::clock::monotonic_ns;

/// Why the loop woke the node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Input `i` (its index in [`LoopSpec::input`] order) was notified.
    Input(usize),
    /// The loop's interval elapsed.
    Interval,
    /// Input `i` stayed silent longer than its deadline (reported again after
    /// every further deadline of silence).
    DeadlineMissed(usize),
}

/// What the node wants after handling a wake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoopExit {
    /// SIGINT or SIGTERM.
    Signal,
    /// The node returned [`Flow::Stop`].
    Stopped,
    /// [`super::Runtime::request_shutdown`] was called (tests, in-process use).
    Shutdown,
}

/// The wake sources of one loop: inputs (each optionally with a deadline) and an
/// optional interval.
#[derive(Default)]
pub struct LoopSpec<'a> {
    inputs: Vec<(Source<'a>, Option<Duration>)>,
    interval: Option<Duration>,
}

impl<'a> LoopSpec<'a> {
    pub fn new() -> Self {
        LoopSpec::default()
    }

    /// Wake when `listener` is notified. Inputs are numbered in the order added.
    pub fn input(mut self, listener: &'a Listener<ipc::Service>) -> Self {
        self.inputs.push((Source::Listener(listener), None));
        self
    }

    /// Wake when another thread calls [`WakeHandle::wake`] on `waker`'s handle.
    /// Numbered with the inputs, in the order added.
    pub fn waker(mut self, waker: &'a Waker) -> Self {
        self.inputs.push((Source::Waker(waker), None));
        self
    }

    /// Wake when `listener` is notified, or when it stays silent for `deadline`.
    pub fn input_with_deadline(
        mut self,
        listener: &'a Listener<ipc::Service>,
        deadline: Duration,
    ) -> Self {
        self.inputs
            .push((Source::Listener(listener), Some(deadline)));
        self
    }

    /// Wake every `period`.
    pub fn interval(mut self, period: Duration) -> Self {
        self.interval = Some(period);
        self
    }
}

/// What an input waits on.
enum Source<'a> {
    Listener(&'a Listener<ipc::Service>),
    Waker(&'a Waker),
}

impl Source<'_> {
    fn fd(&self) -> i32 {
        match self {
            // SAFETY: the descriptor stays valid while the listener lives, and it
            // outlives the loop (it is borrowed by the spec).
            Source::Listener(l) => unsafe { l.file_descriptor().native_handle() },
            Source::Waker(w) => w.read.as_raw_fd(),
        }
    }

    /// Takes the pending wake-up, so a node that reads nothing does not make
    /// the loop spin (docs/architecture.md §12.1).
    fn consume(&self) {
        match self {
            Source::Listener(l) => {
                let _ = l.try_wait(|_| {});
            }
            Source::Waker(w) => w.drain(),
        }
    }
}

/// A wake-up for the loop from another thread: a library that delivers data
/// on its own threads (Zenoh's callbacks in the bridge) queues it and wakes
/// the node's loop, which then does the IPC on its own thread.
pub struct Waker {
    read: UnixStream,
    write: UnixStream,
}

/// The sending end of a [`Waker`]; `Send`, cheap, never blocks.
#[derive(Debug)]
pub struct WakeHandle(UnixStream);

impl Waker {
    pub fn new() -> Result<Waker, RuntimeError> {
        let fail = |e: std::io::Error| RuntimeError::Loop(format!("create a waker: {e}"));
        let (read, write) = UnixStream::pair().map_err(fail)?;
        read.set_nonblocking(true).map_err(fail)?;
        write.set_nonblocking(true).map_err(fail)?;
        Ok(Waker { read, write })
    }

    /// A handle for another thread.
    pub fn handle(&self) -> Result<WakeHandle, RuntimeError> {
        self.write
            .try_clone()
            .map(WakeHandle)
            .map_err(|e| RuntimeError::Loop(format!("clone a waker: {e}")))
    }

    fn drain(&self) {
        let mut buf = [0u8; 64];
        while matches!((&self.read).read(&mut buf), Ok(n) if n == buf.len()) {}
    }
}

impl WakeHandle {
    /// Wakes the loop. A full socket buffer means a wake is pending anyway.
    pub fn wake(&self) {
        use std::io::Write;
        let _ = (&self.0).write(&[1]);
    }
}

/// The longest the loop sleeps without looking at the in-process shutdown flag.
const HOUSEKEEPING_NS: u64 = 100_000_000;

/// A periodic or one-shot due time on the monotonic clock, ns.
#[derive(Debug, Clone, Copy)]
struct Timer {
    period_ns: u64,
    due_ns: u64,
}

impl Timer {
    fn new(period: Duration, now_ns: u64) -> Timer {
        let period_ns = (period.as_nanos().min(u64::MAX as u128) as u64).max(1);
        Timer {
            period_ns,
            due_ns: now_ns.saturating_add(period_ns),
        }
    }

    /// Next due time after firing at `now_ns`: one period on, without a burst
    /// of catch-up wakes if the loop fell behind.
    fn rearm(&mut self, now_ns: u64) {
        self.due_ns = self.due_ns.saturating_add(self.period_ns);
        if self.due_ns <= now_ns {
            self.due_ns = now_ns.saturating_add(self.period_ns);
        }
    }
}

pub(super) fn run<E>(
    spec: LoopSpec<'_>,
    deadlines_enabled: bool,
    shutdown: &AtomicBool,
    signals: &SignalPipe,
    counter: &mut CycleCounter,
    mut on_wake: impl FnMut(Wake) -> Result<Flow, E>,
) -> Result<(LoopExit, Option<E>), RuntimeError> {
    // Everything the loop needs is allocated here, once.
    let mut fds: Vec<libc::pollfd> = spec
        .inputs
        .iter()
        .map(|(source, _)| libc::pollfd {
            fd: source.fd(),
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    fds.push(libc::pollfd {
        fd: signals.read_fd(),
        events: libc::POLLIN,
        revents: 0,
    });
    let start = monotonic_ns();
    let mut interval = spec.interval.map(|p| Timer::new(p, start));
    let mut deadlines: Vec<Option<Timer>> = spec
        .inputs
        .iter()
        .map(|(_, d)| {
            d.filter(|_| deadlines_enabled)
                .map(|d| Timer::new(d, start))
        })
        .collect();
    let inputs = spec.inputs.len();
    // Whether the signal pipe may hold bytes: at first, and whenever `ppoll`
    // said it was readable (or was interrupted). Otherwise the loop checks the
    // handler's flag only, and saves a `read` that would fail on every cycle.
    let mut signal_pipe_readable = true;

    loop {
        counter.cycle();
        if signals.take(signal_pipe_readable) {
            return Ok((LoopExit::Signal, None));
        }
        if shutdown.load(Ordering::Relaxed) {
            return Ok((LoopExit::Shutdown, None));
        }
        let now = monotonic_ns();
        let next_due = deadlines
            .iter()
            .flatten()
            .chain(interval.iter())
            .map(|t| t.due_ns)
            .fold(now.saturating_add(HOUSEKEEPING_NS), u64::min);
        let sleep_ns = next_due.saturating_sub(now);
        let timeout = libc::timespec {
            tv_sec: (sleep_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (sleep_ns % 1_000_000_000) as libc::c_long,
        };
        for fd in fds.iter_mut() {
            fd.revents = 0;
        }
        // SAFETY: `fds` is a valid array of `fds.len()` pollfds; a null sigmask
        // keeps the current mask.
        let rc = unsafe {
            libc::ppoll(
                fds.as_mut_ptr(),
                fds.len() as libc::nfds_t,
                &timeout,
                std::ptr::null(),
            )
        };
        if rc < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                signal_pipe_readable = true;
                continue; // a signal: checked at the top
            }
            return Err(RuntimeError::Loop(format!("ppoll: {e}")));
        }
        signal_pipe_readable = fds[inputs].revents != 0;
        let now = monotonic_ns();
        for i in 0..inputs {
            if fds[i].revents & (libc::POLLERR | libc::POLLNVAL) != 0 {
                return Err(RuntimeError::Loop(format!(
                    "input {i}: its event descriptor failed (revents {:#x})",
                    fds[i].revents
                )));
            }
            if fds[i].revents & libc::POLLIN == 0 {
                continue;
            }
            // Consume the wake-up first, so a node that reads nothing does not
            // make the loop spin.
            spec.inputs[i].0.consume();
            if let Some(deadline) = deadlines[i].as_mut() {
                deadline.due_ns = now.saturating_add(deadline.period_ns);
            }
            match on_wake(Wake::Input(i)) {
                Ok(Flow::Continue) => {}
                Ok(Flow::Stop) => return Ok((LoopExit::Stopped, None)),
                Err(e) => return Ok((LoopExit::Stopped, Some(e))),
            }
        }
        if let Some(timer) = interval.as_mut()
            && timer.due_ns <= now
        {
            timer.rearm(now);
            match on_wake(Wake::Interval) {
                Ok(Flow::Continue) => {}
                Ok(Flow::Stop) => return Ok((LoopExit::Stopped, None)),
                Err(e) => return Ok((LoopExit::Stopped, Some(e))),
            }
        }
        for (i, deadline) in deadlines.iter_mut().enumerate() {
            let Some(deadline) = deadline.as_mut() else {
                continue;
            };
            if deadline.due_ns > now {
                continue;
            }
            deadline.rearm(now);
            match on_wake(Wake::DeadlineMissed(i)) {
                Ok(Flow::Continue) => {}
                Ok(Flow::Stop) => return Ok((LoopExit::Stopped, None)),
                Err(e) => return Ok((LoopExit::Stopped, Some(e))),
            }
        }
    }
}

/// SIGINT and SIGTERM as a readable descriptor (the self-pipe trick), so the
/// loop can sleep in `ppoll` and still end promptly on a signal, with no race
/// between checking a flag and going to sleep.
pub(super) struct SignalPipe {
    read: UnixStream,
    registrations: Vec<signal_hook::SigId>,
    received: std::sync::Arc<AtomicBool>,
}

impl SignalPipe {
    pub(super) fn install() -> Result<SignalPipe, RuntimeError> {
        let fail = |e: std::io::Error| RuntimeError::Loop(format!("install signal handlers: {e}"));
        let (read, write) = UnixStream::pair().map_err(fail)?;
        read.set_nonblocking(true).map_err(fail)?;
        write.set_nonblocking(true).map_err(fail)?;
        let received = std::sync::Arc::new(AtomicBool::new(false));
        let mut registrations = Vec::new();
        for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            registrations
                .push(signal_hook::flag::register(signal, received.clone()).map_err(fail)?);
            // signal-hook owns (and closes on unregister) the descriptor it is
            // given: one duplicate per registration.
            let writer = write.try_clone().map_err(fail)?;
            registrations
                .push(signal_hook::low_level::pipe::register(signal, writer).map_err(fail)?);
        }
        Ok(SignalPipe {
            read,
            registrations,
            received,
        })
    }

    fn read_fd(&self) -> i32 {
        self.read.as_raw_fd()
    }

    /// True if SIGINT or SIGTERM arrived and [`Self::take`] has not taken it.
    pub(super) fn pending(&self) -> bool {
        self.received.load(Ordering::SeqCst)
    }

    /// The flag behind [`Self::pending`], for waits outside the loop.
    pub(super) fn flag(&self) -> std::sync::Arc<AtomicBool> {
        self.received.clone()
    }

    /// True (once per signal) if SIGINT or SIGTERM arrived; drains the pipe
    /// first if `pipe_readable`. The handler sets the flag before it writes
    /// the pipe, so a signal is never missed: either the flag is seen here, or
    /// the byte in the pipe wakes the next `ppoll`, which then says so.
    fn take(&self, pipe_readable: bool) -> bool {
        if pipe_readable {
            let mut buf = [0u8; 64];
            while matches!((&self.read).read(&mut buf), Ok(n) if n > 0) {}
        }
        self.received.swap(false, Ordering::SeqCst)
    }
}

impl Drop for SignalPipe {
    fn drop(&mut self) {
        for id in self.registrations.drain(..) {
            signal_hook::low_level::unregister(id);
        }
    }
}
