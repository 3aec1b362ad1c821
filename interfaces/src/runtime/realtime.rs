//! Real-time settings of a process: SCHED_FIFO priority, CPU affinity, locked
//! memory (docs/architecture.md §4). Asked for in a manifest, applied at start-up, and never
//! fatal: on a developer's laptop without `CAP_SYS_NICE` the stack still runs,
//! with a warning that says what was not applied.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeSettings {
    /// SCHED_FIFO priority 1..=99; `None` keeps the default scheduler.
    pub priority: Option<u8>,
    /// CPUs the process may run on; empty = all.
    #[serde(default)]
    pub cpus: Vec<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page faults in the loop.
    #[serde(default)]
    pub lock_memory: bool,
}

/// What [`apply`] managed to do; each `Err` is the OS error, already logged.
#[derive(Debug, Default)]
pub struct RealtimeReport {
    pub priority: Option<Result<(), std::io::Error>>,
    pub affinity: Option<Result<(), std::io::Error>>,
    pub lock_memory: Option<Result<(), std::io::Error>>,
}

/// Applies `settings` to the calling process, warning (not failing) for each
/// setting the OS refuses.
pub fn apply(settings: &RealtimeSettings) -> RealtimeReport {
    let mut report = RealtimeReport::default();
    if let Some(priority) = settings.priority {
        let result = set_fifo_priority(priority);
        if let Err(e) = &result {
            tracing::warn!("real-time priority {priority} (SCHED_FIFO) not applied: {e}");
        }
        report.priority = Some(result);
    }
    if !settings.cpus.is_empty() {
        let result = set_affinity(&settings.cpus);
        if let Err(e) = &result {
            tracing::warn!("CPU affinity {:?} not applied: {e}", settings.cpus);
        }
        report.affinity = Some(result);
    }
    if settings.lock_memory {
        // SAFETY: mlockall has no memory-safety preconditions.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        let result = if rc == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        };
        if let Err(e) = &result {
            tracing::warn!("memory locking (mlockall) not applied: {e}");
        }
        report.lock_memory = Some(result);
    }
    report
}

fn set_fifo_priority(priority: u8) -> Result<(), std::io::Error> {
    if !(1..=99).contains(&priority) {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "SCHED_FIFO priority must be 1..=99",
        ));
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling process.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn set_affinity(cpus: &[usize]) -> Result<(), std::io::Error> {
    // SAFETY: an all-zero cpu_set_t is a valid empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &cpu in cpus {
        if cpu >= libc::CPU_SETSIZE as usize {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("CPU {cpu} is out of range"),
            ));
        }
        // SAFETY: cpu < CPU_SETSIZE, checked above.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: `set` is a valid cpu_set_t of the size we pass; pid 0 = self.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Moves the calling process to `SCHED_IDLE`: the lowest CPU weight the
/// scheduler has, for consumers that must not delay the control path (the
/// recorder: on 2 cores a lockstep stack keeps about one and a half busy, and a
/// recorder at normal priority takes its share from the critical path, where
/// at idle priority it mostly fills the gaps and catches up through its
/// queues). It still runs when the machine is busy, slowly (CFS gives it a
/// small weight, not none). Lowering one's own priority needs no privilege.
pub fn run_at_idle_priority() -> Result<(), std::io::Error> {
    set_own_policy(libc::SCHED_IDLE)
}

/// Back from [`run_at_idle_priority`] to the normal policy, for work that
/// must not wait on a busy machine: the recorder finishing its file within
/// the launcher's grace period (at SCHED_IDLE, under load, it took longer
/// and was killed with the file unfinished). Needs CAP_SYS_NICE (or an
/// RLIMIT_NICE that allows nice 0); without it the error says so and the
/// caller carries on at idle priority.
pub fn leave_idle_priority() -> Result<(), std::io::Error> {
    set_own_policy(libc::SCHED_OTHER)
}

/// Moves every thread of process `pid` that runs at `SCHED_IDLE` back to the
/// normal policy; returns how many it moved. The launcher does this before it
/// asks a process to stop: on a saturated CPU an idle-priority process gets
/// no time at all, so it could not even see the signal, let alone finish its
/// file, within the grace period. Needs the right to reschedule `pid` (the
/// same user, and an RLIMIT_NICE that allows nice 0, or CAP_SYS_NICE); the
/// first refusal is the error.
pub fn lift_idle_priority(pid: u32) -> Result<usize, std::io::Error> {
    let mut moved = 0;
    for task in std::fs::read_dir(format!("/proc/{pid}/task"))? {
        let Some(tid) = task?
            .file_name()
            .to_str()
            .and_then(|t| t.parse::<libc::pid_t>().ok())
        else {
            continue;
        };
        // SAFETY: sched_getscheduler on a thread id; no pointers.
        if unsafe { libc::sched_getscheduler(tid) } != libc::SCHED_IDLE {
            continue;
        }
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: sched_setscheduler on a thread id with a valid param.
        if unsafe { libc::sched_setscheduler(tid, libc::SCHED_OTHER, &param) } != 0 {
            let e = std::io::Error::last_os_error();
            // A thread that ended meanwhile is not a refusal.
            if e.raw_os_error() != Some(libc::ESRCH) {
                return Err(e);
            }
            continue;
        }
        moved += 1;
    }
    Ok(moved)
}

/// The calling thread's scheduling policy (one without priorities: idle,
/// normal). Per thread on Linux.
fn set_own_policy(policy: libc::c_int) -> Result<(), std::io::Error> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sched_setscheduler on this thread (pid 0) with a valid param.
    let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idle_priority_is_left_where_the_process_may() {
        // On a thread of its own: the policy is per thread.
        std::thread::spawn(|| {
            run_at_idle_priority().unwrap();
            // SAFETY: sched_getscheduler of this thread.
            assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_IDLE);
            match leave_idle_priority() {
                Ok(()) => {
                    assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER)
                }
                Err(e) => assert_eq!(e.raw_os_error(), Some(libc::EPERM), "{e}"),
            }
        })
        .join()
        .unwrap();
    }

    /// Another thread's idle priority lifted from outside, by thread id, as
    /// the launcher does for a child it is about to stop.
    #[test]
    fn idle_threads_of_a_process_are_lifted_from_outside() {
        let (idle_tx, idle_rx) = std::sync::mpsc::channel();
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let idle = std::thread::spawn(move || {
            run_at_idle_priority().unwrap();
            // SAFETY: gettid has no arguments.
            idle_tx.send(unsafe { libc::gettid() }).unwrap();
            done_rx.recv().unwrap();
            // SAFETY: sched_getscheduler of this thread.
            unsafe { libc::sched_getscheduler(0) }
        });
        let tid = idle_rx.recv().unwrap();
        // SAFETY: sched_getscheduler on a live thread of this process.
        assert_eq!(unsafe { libc::sched_getscheduler(tid) }, libc::SCHED_IDLE);
        match lift_idle_priority(std::process::id()) {
            Ok(moved) => {
                assert!(moved >= 1, "no thread moved");
                done_tx.send(()).unwrap();
                assert_eq!(idle.join().unwrap(), libc::SCHED_OTHER);
            }
            Err(e) => {
                assert_eq!(e.raw_os_error(), Some(libc::EPERM), "{e}");
                done_tx.send(()).unwrap();
                idle.join().unwrap();
            }
        }
    }

    #[test]
    fn nothing_asked_nothing_done() {
        let report = apply(&RealtimeSettings::default());
        assert!(report.priority.is_none() && report.affinity.is_none());
        assert!(report.lock_memory.is_none());
    }

    #[test]
    fn out_of_range_requests_are_refused_not_fatal() {
        let report = apply(&RealtimeSettings {
            priority: Some(0),
            cpus: vec![usize::MAX],
            lock_memory: false,
        });
        assert!(matches!(report.priority, Some(Err(_))));
        assert!(matches!(report.affinity, Some(Err(_))));
    }

    #[test]
    fn affinity_to_cpu_zero_is_allowed_for_anyone() {
        // Every machine has CPU 0 and no privilege is needed to narrow affinity.
        // Run in a thread so the test process itself keeps all CPUs.
        let handle = std::thread::spawn(|| {
            apply(&RealtimeSettings {
                priority: None,
                cpus: vec![0],
                lock_memory: false,
            })
        });
        let report = handle.join().unwrap();
        assert!(matches!(report.affinity, Some(Ok(()))));
    }
}
