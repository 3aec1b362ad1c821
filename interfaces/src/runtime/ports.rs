//! Typed ports: a publisher with its notifier, a subscriber with its listener.
//!
//! docs/architecture.md §2: a topic is a pub-sub service plus an event service of the same
//! name; a publisher sends, then notifies, and a consumer sleeps in a WaitSet on
//! its listener. These two types make that pairing impossible to get wrong.

use std::fmt::Debug;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::msg::{Message, RawMessage, SourceName};
use crate::topic::TopicName;

use super::RuntimeError;

/// How long a lockstep stage waits for an input of its trigger that has not
/// been delivered yet, counted on awake time ([`super::InputSync`]; see the
/// runtime's module doc, "Input synchronisation"). In a healthy stack it
/// always comes; the bound only keeps a broken one from hanging.
pub const LOCKSTEP_INPUT_WAIT: std::time::Duration = std::time::Duration::from_millis(500);

/// Publishes `T` on one topic and wakes its consumers.
pub struct Publication<T: Message + Debug> {
    topic: String,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    source: SourceName,
    next_seq: u64,
}

impl<T: Message + Debug> Publication<T> {
    pub(super) fn new(
        topic: &TopicName<T>,
        publisher: Publisher<ipc::Service, T, ()>,
        notifier: Notifier<ipc::Service>,
        source: SourceName,
    ) -> Self {
        Publication {
            topic: topic.as_str().to_owned(),
            publisher,
            notifier,
            source,
            next_seq: 0,
        }
    }

    /// Sends `message` and notifies the listeners. The header's sequence number
    /// and source are filled in here; its time of validity is the caller's.
    /// Returns how many subscribers received it.
    pub fn publish(&mut self, message: &T) -> Result<usize, RuntimeError> {
        let mut message = *message;
        let header = message.header_mut();
        header.seq = self.next_seq;
        header.source = self.source;
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::port(&self.topic, "loan a sample", e))?;
        let delivered = sample
            .write_payload(message)
            .send()
            .map_err(|e| RuntimeError::port(&self.topic, "send", e))?;
        super::alloc::note_sample_sent();
        self.next_seq += 1;
        self.notifier
            .notify()
            .map_err(|e| RuntimeError::port(&self.topic, "notify", e))?;
        Ok(delivered)
    }

    /// Sends a message written in place in shared memory, with no copy of the
    /// payload: `init` gets the loaned sample and must initialise all of it (a
    /// camera driver filling its image, a bench filling its payload); then
    /// the header's sequence number and source are filled in, as by
    /// [`Publication::publish`], and the sample is sent and notified.
    ///
    /// # Safety
    /// `init` must leave every byte of the `T` initialised to a valid value.
    pub unsafe fn publish_in_place(
        &mut self,
        init: impl FnOnce(&mut std::mem::MaybeUninit<T>),
    ) -> Result<usize, RuntimeError> {
        let (seq, source) = (self.next_seq, self.source);
        let stamp_header = |m: &mut T| {
            let header = m.header_mut();
            header.seq = seq;
            header.source = source;
        };
        // SAFETY: the caller's contract: `init` initialises the whole payload.
        let sent = unsafe {
            self.send_loaned(
                |sample| {
                    init(sample);
                    true
                },
                stamp_header,
            )
        }?;
        self.next_seq += 1;
        Ok(sent.unwrap_or(0))
    }

    /// Sends a message that was published elsewhere, as its bytes came
    /// (`T`'s raw bytes, see [`RawMessage`]), header included: the original
    /// source and sequence number travel with it (the bridge). `Ok(None)` if
    /// `bytes` is not one `T` long; nothing is sent then.
    /// `adjust` may change the message before it is sent (the bridge moves
    /// a stamp onto this host's clock).
    pub fn forward_raw(
        &mut self,
        bytes: &[u8],
        adjust: impl FnOnce(&mut T),
    ) -> Result<Option<usize>, RuntimeError>
    where
        T: RawMessage,
    {
        // SAFETY: raw_write returns true only once it has written a whole,
        // valid `T` (`T: RawMessage`: every bit pattern is one).
        unsafe { self.send_loaned(|sample| crate::msg::raw_write(bytes, sample), adjust) }
    }

    /// Loans a sample, lets `init` write it (false: nothing is sent), lets
    /// `finish` change the written message, then sends it and notifies.
    /// Returns how many subscribers received it, `None` if `init` refused.
    ///
    /// # Safety
    /// When `init` returns true, every byte of the `T` is initialised to a
    /// valid value.
    unsafe fn send_loaned(
        &mut self,
        init: impl FnOnce(&mut std::mem::MaybeUninit<T>) -> bool,
        finish: impl FnOnce(&mut T),
    ) -> Result<Option<usize>, RuntimeError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| RuntimeError::port(&self.topic, "loan a sample", e))?;
        if !init(sample.payload_mut()) {
            return Ok(None);
        }
        // SAFETY: the caller's contract: `init` returned true, so the whole
        // payload is initialised.
        let mut sample = unsafe { sample.assume_init() };
        finish(sample.payload_mut());
        let delivered = sample
            .send()
            .map_err(|e| RuntimeError::port(&self.topic, "send", e))?;
        super::alloc::note_sample_sent();
        self.notifier
            .notify()
            .map_err(|e| RuntimeError::port(&self.topic, "notify", e))?;
        Ok(Some(delivered))
    }

    /// The sequence number the next message will carry.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// Receives `T` from one topic, read when the node chooses: no wake-ups. What a
/// [`Subscription`] is without its listener, for a consumer that is woken by
/// another topic anyway (the lockstep recorder drains every topic at each tick),
/// so publishers do not notify it, nor the kernel wake it, once per message.
pub struct PolledSubscription<T: Message + Debug> {
    topic: String,
    service: PubSubService<T>,
    subscriber: Subscriber<ipc::Service, T, ()>,
}

pub(super) type PubSubService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;

impl<T: Message + Debug> PolledSubscription<T> {
    pub(super) fn new(
        topic: &TopicName<T>,
        service: PubSubService<T>,
        subscriber: Subscriber<ipc::Service, T, ()>,
    ) -> Self {
        PolledSubscription {
            topic: topic.as_str().to_owned(),
            service,
            subscriber,
        }
    }

    /// Calls `f` on every message that has arrived, oldest first, in shared
    /// memory (no copy). Returns how many there were.
    pub fn for_each(&self, mut f: impl FnMut(&T)) -> Result<usize, RuntimeError> {
        let mut count = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| RuntimeError::port(&self.topic, "receive", e))?
        {
            f(&sample);
            count += 1;
        }
        Ok(count)
    }

    /// Drains the queue and returns a copy of the newest message, if any.
    pub fn latest(&self) -> Result<Option<T>, RuntimeError> {
        let mut newest = None;
        self.for_each(|m| newest = Some(*m))?;
        Ok(newest)
    }

    /// Publishers and subscribers (this one included) now on the topic.
    pub fn port_counts(&self) -> (usize, usize) {
        let dynamic = self.service.dynamic_config();
        (
            dynamic.number_of_publishers(),
            dynamic.number_of_subscribers(),
        )
    }

    pub fn topic(&self) -> &str {
        &self.topic
    }
}

/// Receives `T` from one topic; its listener is what the event loop waits on.
/// Reading ([`PolledSubscription::for_each`], `latest`, …) is through `Deref`.
pub struct Subscription<T: Message + Debug> {
    polled: PolledSubscription<T>,
    listener: Listener<ipc::Service>,
    /// Set by SIGINT/SIGTERM (the runtime's signal flag): what tells an
    /// interrupted wait to end rather than go on.
    terminating: Arc<AtomicBool>,
}

impl<T: Message + Debug> std::ops::Deref for Subscription<T> {
    type Target = PolledSubscription<T>;
    fn deref(&self) -> &PolledSubscription<T> {
        &self.polled
    }
}

impl<T: Message + Debug> Subscription<T> {
    pub(super) fn new(
        polled: PolledSubscription<T>,
        listener: Listener<ipc::Service>,
        terminating: Arc<AtomicBool>,
    ) -> Self {
        Subscription {
            polled,
            listener,
            terminating,
        }
    }

    /// Takes the pending wake-ups off the listener without blocking. The event
    /// loop does this before it hands a wake to the node, so a WaitSet never spins
    /// on a notification nobody consumed (docs/architecture.md §12.1).
    pub fn clear_wakeups(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Blocks until a notification arrives or `timeout` passes; true if one came.
    /// For tools and tests; nodes wait in the event loop instead. A zero
    /// timeout only looks: iceoryx2's socket-based wait would take it as
    /// "forever" (`SO_RCVTIMEO` 0).
    ///
    /// After SIGINT or SIGTERM (the caller is being stopped) it fails, at once
    /// if the signal interrupted it, else when it returns. A wait interrupted
    /// by any other signal returns early with what it has, since the caller
    /// looks again anyway. That is what a process stopped and continued in the
    /// wait (SIGSTOP, SIGCONT) sees: Linux fails a socket wait with a timeout
    /// with EINTR on the continue, handler or not (signal(7)), and a stall is
    /// no reason to fail.
    pub fn wait_for_wakeup(&self, timeout: std::time::Duration) -> Result<bool, RuntimeError> {
        let mut woke = false;
        let waited = if timeout < std::time::Duration::from_micros(1) {
            self.listener.try_wait(|_| woke = true)
        } else {
            self.listener.timed_wait(|_| woke = true, timeout)
        };
        // SIGINT/SIGTERM may have gone to another thread and left this wait
        // alone: the flag, not the error, says whether it came.
        let terminating = self.terminating.load(Ordering::SeqCst);
        match waited {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) if terminating => Err(
                RuntimeError::port(&self.topic, "wait", ListenerWaitError::InterruptSignal),
            ),
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(woke),
            Err(e) => Err(RuntimeError::port(&self.topic, "wait", e)),
        }
    }

    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }
}
