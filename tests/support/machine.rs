//! Who has the machine. Every test that runs a stack shares it (its
//! [`TestDomain`](super::TestDomain) holds a [`Shared`] turn); a real-time test
//! whose assertions are about timing (how soon robots move again after a
//! fault) takes it [`alone`], so that nothing else of this suite competes for
//! the CPU while it runs. On a 2-core machine a lockstep stack beside a
//! real-time one takes a core's worth of time, and the real-time stack then
//! misses deadlines for reasons that are not the fault under test.
//!
//! A waiting [`alone`] holds back new [`Shared`] turns (else a steady stream
//! of short tests would starve it); a thread that already has a turn may take
//! another (a test with two domains), and a thread that has the machine alone
//! needs no turn at all.

use std::cell::Cell;
use std::sync::{Condvar, Mutex, MutexGuard};
use std::thread::ThreadId;

#[derive(Default)]
struct State {
    shared: usize,
    alone: bool,
    alone_waiting: usize,
}

static STATE: Mutex<State> = Mutex::new(State {
    shared: 0,
    alone: false,
    alone_waiting: 0,
});
static CHANGED: Condvar = Condvar::new();

thread_local! {
    static HELD_SHARED: Cell<usize> = const { Cell::new(0) };
    static HELD_ALONE: Cell<bool> = const { Cell::new(false) };
}

fn state() -> MutexGuard<'static, State> {
    STATE.lock().unwrap_or_else(|e| e.into_inner())
}

/// A turn on the machine beside other tests; released on drop.
pub struct Shared {
    thread: ThreadId,
}

/// The machine with no other test of this suite running; released on drop.
pub struct Alone(());

/// A shared turn, or `None` when this thread has the machine alone.
pub fn share() -> Option<Shared> {
    if HELD_ALONE.get() {
        return None;
    }
    let reentrant = HELD_SHARED.get() > 0;
    let mut s = state();
    while s.alone || (s.alone_waiting > 0 && !reentrant) {
        s = CHANGED.wait(s).unwrap_or_else(|e| e.into_inner());
    }
    s.shared += 1;
    HELD_SHARED.set(HELD_SHARED.get() + 1);
    Some(Shared {
        thread: std::thread::current().id(),
    })
}

/// The machine alone: waits for every shared turn to end.
pub fn alone() -> Alone {
    assert!(
        HELD_SHARED.get() == 0,
        "a test that shares the machine cannot also have it alone"
    );
    let mut s = state();
    s.alone_waiting += 1;
    while s.alone || s.shared > 0 {
        s = CHANGED.wait(s).unwrap_or_else(|e| e.into_inner());
    }
    s.alone_waiting -= 1;
    s.alone = true;
    HELD_ALONE.set(true);
    Alone(())
}

impl Drop for Shared {
    fn drop(&mut self) {
        let mut s = state();
        s.shared -= 1;
        if std::thread::current().id() == self.thread {
            HELD_SHARED.set(HELD_SHARED.get().saturating_sub(1));
        }
        CHANGED.notify_all();
    }
}

impl Drop for Alone {
    fn drop(&mut self) {
        let mut s = state();
        s.alone = false;
        HELD_ALONE.set(false);
        CHANGED.notify_all();
    }
}
