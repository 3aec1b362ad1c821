//! The IPC and network glue of the bridge: the typed ports of the bridged
//! topics, the Zenoh session, and the loop between them.
//!
//! One thread does all the iceoryx2 work (its ports are not `Send`): Zenoh's
//! callbacks only queue what arrives and wake the loop ([`Waker`]). Per wake:
//! - exports: every exported topic is drained in *reverse* manifest order and
//!   sent in manifest order, so a sample published after another (a tick
//!   after its step's data) is never sent before it; Zenoh keeps the order of
//!   one link;
//! - imports: queued frames are checked (magic, type, length) and published
//!   locally in arrival order; offers open and close the local publishers;
//! - every housekeeping interval: offers follow the local publishers, the
//!   drill's outage closes and reopens the session, and `bridge/{name}/status`
//!   goes out.
//!
//! Unlike the other nodes the bridge allocates in its steady state: Zenoh
//! buffers every sample it sends or delivers.

use std::fmt::Debug;
use std::sync::mpsc;
use std::time::Duration;

use interfaces::msg::{BridgeStatus, Header, RawMessage, SourceName, Tick, type_fingerprint};
use interfaces::runtime::{
    Flow, LoopError, LoopExit, LoopSpec, Mode, Publication, Runtime, RuntimeError, Subscription,
    Wake, WakeHandle, Waker, monotonic_ns,
};
use interfaces::topic::{self, TopicKind, TopicName, names};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use crate::{
    BridgeParams, Direction, FRAME_HEADER_LEN, FrameHeader, ParamsError, Route, TopicCounters,
    in_outage,
};

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("zenoh configuration: {0}")]
    Config(String),
    #[error("zenoh: could not {action}: {reason}")]
    Zenoh {
        action: &'static str,
        reason: String,
    },
}

fn zenoh_err(action: &'static str) -> impl Fn(zenoh::Error) -> BridgeError {
    move |e| BridgeError::Zenoh {
        action,
        reason: e.to_string(),
    }
}

/// How long after a failed reopening the bridge tries again.
const REOPEN_BACKOFF_NS: u64 = 1_000_000_000;

/// How often offers, the outage and the status are looked at.
const HOUSEKEEPING: Duration = Duration::from_millis(20);

/// Runs the bridge until a signal.
pub fn run(rt: &Runtime, params: &BridgeParams) -> Result<LoopExit, BridgeError> {
    params.validate()?;
    let routes = params.routes();
    let mut exports: Vec<Box<dyn ExportPort>> = Vec::new();
    let mut imports: Vec<Box<dyn ImportPort>> = Vec::new();
    for route in &routes {
        match open_port(rt, route)? {
            Port::Export(p) => exports.push(p),
            Port::Import(p) => imports.push(p),
        }
    }
    // The stack's time, for the drill (lockstep: the simulator's ticks).
    let clock = rt.subscribe_polled(&names::CLOCK.name(), 16)?;
    let mut status_port = rt.publish(&names::BRIDGE_STATUS.of(&params.name))?;
    let waker = Waker::new()?;
    let (inbox_tx, inbox) = mpsc::channel::<Inbound>();
    let congestion = match rt.mode() {
        // Lockstep: nothing may be lost; the stack waits anyway.
        Mode::Lockstep => CongestionControl::Block,
        // Real time: a congested radio drops old samples rather than stall.
        Mode::Realtime => CongestionControl::Drop,
    };
    let mut bridge = Bridge {
        params,
        routes: &routes,
        counters: routes.iter().map(TopicCounters::new).collect(),
        congestion,
        inbox_tx,
        wake: std::sync::Arc::new(waker.handle()?),
        generation: 0,
        link: None,
        peers: 0,
        exports: params.export.len(),
        lockstep: rt.mode() == Mode::Lockstep,
        next_reopen_ns: 0,
    };
    bridge.open_link()?;
    rt.ready();
    tracing::info!(
        "bridge {}: {} export(s), {} import(s); listening on {:?}, connecting to {:?}",
        params.name,
        params.export.len(),
        routes.len() - params.export.len(),
        params.listen,
        params.connect
    );

    let mut spec = LoopSpec::new().waker(&waker).interval(HOUSEKEEPING);
    for p in &exports {
        spec = spec.input(p.listener());
    }
    let start_ns = monotonic_ns();
    let status_every_ns = params.status_interval_ms * 1_000_000;
    let mut next_status_ns = start_ns;
    let mut frames: Vec<Vec<Vec<u8>>> = vec![Vec::new(); exports.len()];
    let mut scratch = Box::new([0u64; 1024]);

    let exit = rt
        .run_loop(spec, |wake| {
            clock.for_each(|t: &Tick| rt.clock().observe(t.header.stamp_ns))?;
            match wake {
                Wake::Input(0) => bridge.deliver(&inbox, &mut imports, rt)?,
                Wake::Input(_) => bridge.export(&exports, &mut frames)?,
                Wake::Interval => {
                    bridge.deliver(&inbox, &mut imports, rt)?;
                    bridge.export(&exports, &mut frames)?;
                    let now_mono = monotonic_ns();
                    let stack_ns = if rt.clock().is_stack() {
                        rt.now_ns()
                    } else {
                        now_mono - start_ns
                    };
                    bridge.follow_outage(in_outage(params.outage, stack_ns), &mut imports);
                    bridge.follow_offers(&exports);
                    if now_mono >= next_status_ns {
                        next_status_ns = now_mono + status_every_ns;
                        bridge.follow_peers();
                        bridge.publish_status(&mut status_port, rt.now_ns(), &mut scratch)?;
                    }
                }
                Wake::DeadlineMissed(_) => {}
            }
            Ok::<_, BridgeError>(Flow::Continue)
        })
        .map_err(|e| match e {
            LoopError::Runtime(e) => BridgeError::Runtime(e),
            LoopError::Node(e) => e,
        })?;
    bridge.close_link();
    Ok(exit)
}

/// What Zenoh's threads hand the loop.
enum Inbound {
    /// A frame of route `route`.
    Data {
        generation: u32,
        route: usize,
        payload: ZBytes,
    },
    /// The exporter's offer of route `route` appeared or went away.
    Offer {
        generation: u32,
        route: usize,
        alive: bool,
    },
}

/// The Zenoh side; rebuilt when the drill reopens the link.
struct Link {
    session: zenoh::Session,
    /// Per route: the data publisher (exports).
    publishers: Vec<Option<Publisher<'static>>>,
    /// Per route: the offer, declared while a local publisher is present.
    offers: Vec<Option<LivelinessToken>>,
    /// Data and offer subscribers of the imports; dropping them undeclares.
    _subscribers: Vec<Subscriber<()>>,
}

struct Bridge<'a> {
    params: &'a BridgeParams,
    routes: &'a [Route],
    counters: Vec<TopicCounters>,
    congestion: CongestionControl,
    inbox_tx: mpsc::Sender<Inbound>,
    wake: std::sync::Arc<WakeHandle>,
    /// Counts link openings: what a closed session's callbacks still queue is
    /// recognised and dropped.
    generation: u32,
    link: Option<Link>,
    /// Peers connected at the last look.
    peers: usize,
    /// How many routes are exports (they come first; imports follow).
    exports: usize,
    /// Stamps are the simulator's time: never translated between hosts.
    lockstep: bool,
    /// After a failed reopening, when to try again (monotonic ns).
    next_reopen_ns: u64,
}

impl Bridge<'_> {
    fn zenoh_config(&self) -> Result<zenoh::Config, BridgeError> {
        let p = self.params;
        let mut config = match &p.zenoh_config {
            Some(path) => {
                // A regular file under the cap first: Zenoh itself would open a FIFO
                // (and block) or read a device without end.
                interfaces::user_file::check(path, interfaces::user_file::MAX_USER_FILE_BYTES)
                    .map_err(|e| BridgeError::Config(e.to_string()))?;
                zenoh::Config::from_file(path)
                    .map_err(|e| BridgeError::Config(format!("read {}: {e}", path.display())))?
            }
            None => zenoh::Config::default(),
        };
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| BridgeError::Config(format!("{key} = {value}: {e}")))
        };
        set(&mut config, "mode", json(&"peer"))?;
        set(&mut config, "listen/endpoints", json(&p.listen))?;
        set(&mut config, "connect/endpoints", json(&p.connect))?;
        set(
            &mut config,
            "scouting/multicast/enabled",
            json(&p.multicast_scouting),
        )?;
        // Gossip stays on (Zenoh warns without it) but never connects to a peer
        // it hears of: only the listed endpoints are used.
        set(
            &mut config,
            "scouting/gossip/autoconnect",
            json(&Vec::<String>::new()),
        )?;
        set(&mut config, "transport/link/tx/lease", json(&p.lease_ms))?;
        // A lost link is retried quickly, capped at the lease.
        set(
            &mut config,
            "connect/retry",
            format!(
                "{{\"period_init_ms\": 100, \"period_max_ms\": {}, \"period_increase_factor\": 2}}",
                p.lease_ms
            ),
        )?;
        Ok(config)
    }

    fn open_link(&mut self) -> Result<(), BridgeError> {
        self.generation = self.generation.wrapping_add(1);
        let generation = self.generation;
        let session = zenoh::open(self.zenoh_config()?)
            .wait()
            .map_err(zenoh_err("open a session"))?;
        let mut publishers = Vec::with_capacity(self.routes.len());
        let mut subscribers = Vec::new();
        for (i, route) in self.routes.iter().enumerate() {
            match route.direction {
                Direction::Export => {
                    let publisher = session
                        .declare_publisher(route.data_key.clone())
                        .congestion_control(self.congestion)
                        .express(true)
                        .wait()
                        .map_err(zenoh_err("declare a publisher"))?;
                    publishers.push(Some(publisher));
                }
                Direction::Import => {
                    publishers.push(None);
                    let (tx, wake) = (self.inbox_tx.clone(), self.wake.clone());
                    let data = session
                        .declare_subscriber(route.data_key.clone())
                        .callback(move |sample| {
                            let _ = tx.send(Inbound::Data {
                                generation,
                                route: i,
                                payload: sample.payload().clone(),
                            });
                            wake.wake();
                        })
                        .wait()
                        .map_err(zenoh_err("declare a subscriber"))?;
                    subscribers.push(data);
                    let (tx, wake) = (self.inbox_tx.clone(), self.wake.clone());
                    let offers = session
                        .liveliness()
                        .declare_subscriber(route.offer_key.clone())
                        .history(true)
                        .callback(move |sample| {
                            let _ = tx.send(Inbound::Offer {
                                generation,
                                route: i,
                                alive: sample.kind() == SampleKind::Put,
                            });
                            wake.wake();
                        })
                        .wait()
                        .map_err(zenoh_err("watch offers"))?;
                    subscribers.push(offers);
                }
            }
        }
        for c in &mut self.counters {
            c.forget_sequence();
        }
        self.link = Some(Link {
            session,
            publishers,
            offers: self.routes.iter().map(|_| None).collect(),
            _subscribers: subscribers,
        });
        Ok(())
    }

    fn close_link(&mut self) {
        if let Some(link) = self.link.take() {
            let Link {
                session,
                publishers,
                offers,
                _subscribers,
            } = link;
            drop((publishers, offers, _subscribers));
            if let Err(e) = session.close().wait() {
                tracing::warn!("closing the zenoh session: {e}");
            }
        }
    }

    /// Opens or closes the link as the drill says.
    fn follow_outage(&mut self, down: bool, imports: &mut [Box<dyn ImportPort>]) {
        match (down, self.link.is_some()) {
            (true, true) => {
                tracing::warn!(
                    "bridge {}: outage drill: closing the link for {:.1} s",
                    self.params.name,
                    self.params.outage.map_or(0.0, |o| o.for_s)
                );
                self.close_link();
                imports.iter_mut().for_each(|p| p.close());
                self.counters.iter_mut().for_each(|c| c.set_alive(false));
            }
            (false, false) if monotonic_ns() >= self.next_reopen_ns => {
                tracing::info!(
                    "bridge {}: outage drill over: reopening the link",
                    self.params.name
                );
                if let Err(e) = self.open_link() {
                    self.next_reopen_ns = monotonic_ns() + REOPEN_BACKOFF_NS;
                    tracing::error!("reopening the link: {e} (trying again in 1 s)");
                }
            }
            _ => {}
        }
    }

    /// Offers each export while it has a local publisher.
    fn follow_offers(&mut self, exports: &[Box<dyn ExportPort>]) {
        let Some(link) = self.link.as_mut() else {
            return;
        };
        for (i, p) in exports.iter().enumerate() {
            let present = p.publishers() > 0;
            self.counters[i].set_alive(present);
            match (present, link.offers[i].is_some()) {
                (true, false) => {
                    match link
                        .session
                        .liveliness()
                        .declare_token(self.routes[i].offer_key.clone())
                        .wait()
                    {
                        Ok(token) => link.offers[i] = Some(token),
                        Err(e) => tracing::warn!("offering {}: {e}", self.routes[i].topic),
                    }
                }
                (false, true) => link.offers[i] = None,
                _ => {}
            }
        }
    }

    /// Logs links that came up or went down (at status time: asking Zenoh
    /// for its peers is not for every housekeeping wake).
    fn follow_peers(&mut self) {
        let Some(link) = self.link.as_ref() else {
            return;
        };
        let peers = link.session.info().peers_zid().wait().count();
        if peers != self.peers {
            if peers > self.peers {
                tracing::info!("bridge {}: {peers} peer(s) connected", self.params.name);
            } else {
                tracing::warn!(
                    "bridge {}: a peer left, {peers} connected",
                    self.params.name
                );
            }
            self.peers = peers;
        }
    }

    /// Drains every export (in reverse order) and sends what came (in order).
    fn export(
        &mut self,
        exports: &[Box<dyn ExportPort>],
        frames: &mut [Vec<Vec<u8>>],
    ) -> Result<(), BridgeError> {
        for (i, p) in exports.iter().enumerate().rev() {
            let counters = &mut self.counters[i];
            p.drain(&mut |header: &Header, bytes: &[u8]| {
                counters.received(header.source, header.seq);
                let mut frame = Vec::with_capacity(FRAME_HEADER_LEN + bytes.len());
                frame.extend_from_slice(&[0u8; FRAME_HEADER_LEN]);
                frame.extend_from_slice(bytes);
                frames[i].push(frame);
            })?;
        }
        let Some(link) = self.link.as_ref() else {
            // Link down (the drill): what came is lost, and counted.
            for (i, queued) in frames.iter_mut().enumerate() {
                for _ in queued.drain(..) {
                    self.counters[i].dropped();
                }
            }
            return Ok(());
        };
        for (i, queued) in frames.iter_mut().enumerate() {
            let Some(publisher) = link.publishers[i].as_ref() else {
                continue;
            };
            let p = &exports[i];
            for mut frame in queued.drain(..) {
                let header = FrameHeader {
                    fingerprint: p.fingerprint(),
                    seq: self.counters[i].stats().sent,
                    sent_ns: wall_ns(),
                    clock_offset_ns: clock_offset_ns(),
                };
                let mut head = [0u8; FRAME_HEADER_LEN];
                header.encode(&mut head);
                frame[..FRAME_HEADER_LEN].copy_from_slice(&head);
                match publisher.put(frame).wait() {
                    Ok(()) => self.counters[i].sent(),
                    Err(e) => {
                        self.counters[i].dropped();
                        tracing::debug!("sending {}: {e}", self.routes[i].topic);
                    }
                }
            }
        }
        Ok(())
    }

    /// Publishes what Zenoh delivered, in arrival order.
    fn deliver(
        &mut self,
        inbox: &mpsc::Receiver<Inbound>,
        imports: &mut [Box<dyn ImportPort>],
        rt: &Runtime,
    ) -> Result<(), BridgeError> {
        while let Ok(inbound) = inbox.try_recv() {
            match inbound {
                Inbound::Offer {
                    generation,
                    route,
                    alive,
                } if generation == self.generation && self.link.is_some() => {
                    let Some(p) = import_of(imports, self.exports, route) else {
                        continue;
                    };
                    self.counters[route].set_alive(alive);
                    if alive {
                        p.open(rt)?;
                        tracing::info!(
                            "importing {} from {}",
                            self.routes[route].topic,
                            bridge_of(&self.routes[route])
                        );
                    } else {
                        p.close();
                        tracing::info!(
                            "{} is no longer offered by {} (its publisher stopped, or the link dropped)",
                            self.routes[route].topic,
                            bridge_of(&self.routes[route])
                        );
                    }
                }
                Inbound::Data {
                    generation,
                    route,
                    payload,
                } if generation == self.generation && self.link.is_some() => {
                    let Some(p) = import_of(imports, self.exports, route) else {
                        continue;
                    };
                    let bytes = payload.to_bytes();
                    let counters = &mut self.counters[route];
                    match FrameHeader::decode(&bytes, p.fingerprint(), p.message_len()) {
                        Ok((header, body)) => {
                            counters.received(SourceName::EMPTY, header.seq);
                            counters.latency(wall_ns().saturating_sub(header.sent_ns));
                            if !p.is_open() {
                                // Data before the offer: the exporter is there.
                                p.open(rt)?;
                                counters.set_alive(true);
                            }
                            let restamp = (!self.lockstep)
                                .then(|| (header.clock_offset_ns, clock_offset_ns()));
                            match p.forward(body, restamp)? {
                                Some(_) => counters.sent(),
                                None => counters.rejected(),
                            }
                        }
                        Err(e) => {
                            if counters.stats().rejected == 0 {
                                tracing::warn!(
                                    "{} from {}: {e}; dropping such frames",
                                    self.routes[route].topic,
                                    bridge_of(&self.routes[route])
                                );
                            }
                            counters.rejected();
                        }
                    }
                }
                // From a session closed since.
                _ => {}
            }
        }
        Ok(())
    }

    fn publish_status(
        &mut self,
        port: &mut Publication<BridgeStatus>,
        now_ns: u64,
        scratch: &mut [u64; 1024],
    ) -> Result<(), BridgeError> {
        let mut status = BridgeStatus::empty();
        status.header = Header::new(now_ns);
        status.peers = self.peers as u32;
        let n = self.counters.len().min(BridgeStatus::CAPACITY);
        status.topic_count = n as u32;
        for (slot, counters) in status.topics.iter_mut().zip(&mut self.counters) {
            *slot = counters.take_stats(scratch);
        }
        tracing::debug!(
            "bridge {}: {} peer(s); {}",
            self.params.name,
            status.peers,
            status
                .topics()
                .iter()
                .map(|t| format!(
                    "{} sent {} received {} dropped {} rejected {} p50 {:.0} us",
                    t.topic.as_str(),
                    t.sent,
                    t.received,
                    t.dropped,
                    t.rejected,
                    t.latency_p50_ns as f64 / 1e3
                ))
                .collect::<Vec<_>>()
                .join("; ")
        );
        port.publish(&status)?;
        Ok(())
    }
}

/// The import port of route `route` (imports follow the `exports` exports).
fn import_of(
    imports: &mut [Box<dyn ImportPort>],
    exports: usize,
    route: usize,
) -> Option<&mut Box<dyn ImportPort>> {
    route.checked_sub(exports).and_then(|j| imports.get_mut(j))
}

/// The exporting bridge's name of an import route.
fn bridge_of(route: &Route) -> &str {
    route
        .data_key
        .strip_prefix("echelon/data/")
        .and_then(|rest| rest.split('/').next())
        .unwrap_or("?")
}

/// This host's wall clock minus its monotonic clock, ns.
fn clock_offset_ns() -> i64 {
    (i128::from(wall_ns()) - i128::from(monotonic_ns())) as i64
}

/// The wall clock, ns since the epoch: frames carry it so the receiver can
/// tell their one-way latency (it never reaches a recording).
fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

// ---------------------------------------------------------------------------------------
// Typed ports behind one interface
// ---------------------------------------------------------------------------------------

enum Port {
    Export(Box<dyn ExportPort>),
    Import(Box<dyn ImportPort>),
}

trait ExportPort {
    fn listener(&self) -> &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>;
    /// Calls `f` with each arrived sample's header and raw bytes.
    fn drain(&self, f: &mut dyn FnMut(&Header, &[u8])) -> Result<usize, RuntimeError>;
    /// Publishers on the local topic now.
    fn publishers(&self) -> usize;
    fn fingerprint(&self) -> u64;
}

trait ImportPort {
    fn open(&mut self, rt: &Runtime) -> Result<(), RuntimeError>;
    fn close(&mut self);
    fn is_open(&self) -> bool;
    /// Publishes one message from its raw bytes; `None` if the length is wrong.
    /// With `restamp` = (sender's, our) wall − monotonic offsets, the stamp is
    /// moved onto this host's clock.
    fn forward(
        &mut self,
        bytes: &[u8],
        restamp: Option<(i64, i64)>,
    ) -> Result<Option<usize>, RuntimeError>;
    fn fingerprint(&self) -> u64;
    fn message_len(&self) -> usize;
}

struct Exported<T: RawMessage + Debug> {
    subscription: Subscription<T>,
}

impl<T: RawMessage + Debug> ExportPort for Exported<T> {
    fn listener(&self) -> &iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service> {
        self.subscription.listener()
    }
    fn drain(&self, f: &mut dyn FnMut(&Header, &[u8])) -> Result<usize, RuntimeError> {
        self.subscription
            .for_each(|m| f(m.header(), interfaces::msg::raw_bytes(m)))
    }
    fn publishers(&self) -> usize {
        self.subscription.port_counts().0
    }
    fn fingerprint(&self) -> u64 {
        type_fingerprint::<T>()
    }
}

struct Imported<T: RawMessage + Debug> {
    topic: TopicName<T>,
    publication: Option<Publication<T>>,
}

impl<T: RawMessage + Debug> ImportPort for Imported<T> {
    fn open(&mut self, rt: &Runtime) -> Result<(), RuntimeError> {
        if self.publication.is_none() {
            self.publication = Some(rt.publish(&self.topic)?);
        }
        Ok(())
    }
    fn close(&mut self) {
        self.publication = None;
    }
    fn is_open(&self) -> bool {
        self.publication.is_some()
    }
    fn forward(
        &mut self,
        bytes: &[u8],
        restamp: Option<(i64, i64)>,
    ) -> Result<Option<usize>, RuntimeError> {
        match self.publication.as_mut() {
            Some(p) => p.forward_raw(bytes, |m| {
                if let Some((sender, receiver)) = restamp {
                    let header = m.header_mut();
                    header.stamp_ns = crate::restamp(header.stamp_ns, sender, receiver);
                }
            }),
            None => Ok(None),
        }
    }
    fn fingerprint(&self) -> u64 {
        type_fingerprint::<T>()
    }
    fn message_len(&self) -> usize {
        size_of::<T>()
    }
}

/// Builds a typed value for a topic whose type is known only by its name.
trait TopicVisitor {
    type Out;
    fn visit<T: RawMessage + Debug>(self, topic: TopicName<T>) -> Self::Out;
}

/// Calls `v` with the typed name of `name`; `None` if it is no topic of the stack.
fn with_topic<V: TopicVisitor>(name: &str, v: V) -> Option<V::Out> {
    use TopicKind as K;
    let (kind, robot) = topic::parse(name)?;
    Some(match kind {
        K::Scan => v.visit(names::SCAN.of(robot)),
        K::LeaderDetection => v.visit(names::LEADER_DETECTION.of(robot)),
        K::Base => v.visit(names::BASE.of(robot)),
        K::Cmd => v.visit(names::CMD.of(robot)),
        K::Pose => v.visit(names::POSE.of(robot)),
        K::LeaderEstimate => v.visit(names::LEADER_ESTIMATE.of(robot)),
        K::LeaderTrack => v.visit(names::LEADER_TRACK.of(robot)),
        K::Reference => v.visit(names::REFERENCE.of(robot)),
        K::ControlStatus => v.visit(names::CONTROL_STATUS.of(robot)),
        K::Clock => v.visit(names::CLOCK.name()),
        // The simulator's ground truth never leaves it (see `ParamsError::Truth`).
        K::Truth => return None,
        K::FleetPose => v.visit(names::FLEET_POSE.of(robot)),
        K::FleetReference => v.visit(names::FLEET_REFERENCE.name()),
    })
}

struct OpenPort<'a> {
    rt: &'a Runtime,
    direction: Direction,
}

impl TopicVisitor for OpenPort<'_> {
    type Out = Result<Port, RuntimeError>;
    fn visit<T: RawMessage + Debug>(self, topic: TopicName<T>) -> Self::Out {
        Ok(match self.direction {
            // The longest queue the topic allows: a busy bridge loses nothing.
            Direction::Export => Port::Export(Box::new(Exported {
                subscription: self.rt.subscribe_buffered(&topic, topic.qos().max_buffer)?,
            })),
            Direction::Import => Port::Import(Box::new(Imported {
                topic,
                publication: None,
            })),
        })
    }
}

fn open_port(rt: &Runtime, route: &Route) -> Result<Port, BridgeError> {
    let port = with_topic(
        &route.topic,
        OpenPort {
            rt,
            direction: route.direction,
        },
    )
    .ok_or_else(|| ParamsError::UnknownTopic {
        list: "bridge".into(),
        topic: route.topic.clone(),
    })??;
    Ok(port)
}

/// A value as JSON, for Zenoh's `insert_json5`.
fn json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    serde_json::to_string(value).unwrap_or_default()
}
