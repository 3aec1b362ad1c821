//! The transport halves of `echelon bench latency`: a chain of relay processes,
//! the same over iceoryx2 and over Unix-domain sockets, and a one-hop payload
//! sweep. No algorithm runs here; only the transports are compared, in one run.
//!
//! - iceoryx2: every message is built in place in shared memory
//!   ([`Publication::publish_in_place`]) and read in place by the receiver
//!   (zero-copy both ways); the cost of a hop is one notification and one
//!   wake-up, whatever the size.
//! - Unix sockets, the way a ROS-1-style transport moves a message: the
//!   sender serialises it into a freshly allocated, length-prefixed buffer and
//!   writes it; the receiver reads the length, allocates, reads the bytes and
//!   deserialises them into its message. Serialisation here is a plain copy of
//!   the fixed layout, the cheapest there is, so the baseline is, if anything,
//!   flattered.
//!
//! Every message carries its stamps (`CLOCK_MONOTONIC`, one clock for the whole
//! machine): when the source sent it and when each stage sent it on, so every
//! hop is measured exactly, not inferred.

use std::io::{Read, Write};
use std::mem::MaybeUninit;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use interfaces::ZeroCopySend;
use interfaces::msg::Message;
use interfaces::runtime::{
    Domain, Flow, LoopError, LoopExit, LoopSpec, Publication, Runtime, Subscription, Wake,
    monotonic_ns,
};
use interfaces::topic::{Qos, TopicName};
use serde::Serialize;

/// Stamps a message carries: `[0]` when the source sent it, `[i]` when stage
/// `i` sent it on (in the sweep, `[1]` is when the echo stage received it).
const STAMPS: usize = 5;
/// A bench message of `$size` bytes: a header, an id, `$stamps` stamps
/// (`CLOCK_MONOTONIC`, ns), then payload bytes. Plain data throughout, so
/// all-zero bytes are a valid value. `bench ipc`'s pings and this file's blobs
/// are all of this one shape (`ZeroCopySend` must be in scope where it is used).
macro_rules! stamped_message {
    ($name:ident, $size:expr, $stamps:expr, $type_name:literal) => {
        #[derive(Debug, Clone, Copy, ZeroCopySend)]
        #[repr(C)]
        #[type_name($type_name)]
        pub struct $name {
            pub header: ::interfaces::msg::Header,
            pub id: u64,
            pub stamps: [u64; $stamps],
            pub payload: [u8; $size - 56 - 8 * $stamps],
        }
        const _: () = assert!(std::mem::size_of::<$name>() == $size);
        impl ::serde::Serialize for $name {
            fn serialize<S: ::serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                ::serde::Serialize::serialize(&(self.id, self.stamps, self.header.stamp_ns), s)
            }
        }
        impl ::interfaces::msg::Message for $name {
            const TYPE_NAME: &'static str = $type_name;
            fn header(&self) -> &::interfaces::msg::Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut ::interfaces::msg::Header {
                &mut self.header
            }
        }
        impl $crate::bench::transport::StampedMessage<$stamps> for $name {
            const SIZE: usize = $size;
            fn zeroed() -> Self {
                $name {
                    header: ::interfaces::msg::Header::EMPTY,
                    id: 0,
                    stamps: [0; $stamps],
                    payload: [0; $size - 56 - 8 * $stamps],
                }
            }
            fn id(&self) -> u64 {
                self.id
            }
            fn set_id(&mut self, id: u64) {
                self.id = id;
            }
            fn stamps(&self) -> &[u64; $stamps] {
                &self.stamps
            }
            fn stamps_mut(&mut self) -> &mut [u64; $stamps] {
                &mut self.stamps
            }
        }
    };
}
pub(crate) use stamped_message;

/// What the benches need of a [`stamped_message!`] with `N` stamps.
pub trait StampedMessage<const N: usize>: Message + std::fmt::Debug {
    const SIZE: usize;
    /// All zero: id 0, no stamps, an empty header.
    fn zeroed() -> Self;
    fn id(&self) -> u64;
    fn set_id(&mut self, id: u64);
    fn stamps(&self) -> &[u64; N];
    fn stamps_mut(&mut self) -> &mut [u64; N];
}

/// A chain's message: `[0]` stamped by the source, `[i]` by stage `i`.
pub trait Blob: StampedMessage<STAMPS> {}
impl<T: StampedMessage<STAMPS>> Blob for T {}

// The chapter 5 pipeline's hops, by the size of what crosses them (at least
// 56 + 8 · STAMPS): detection 80 B, estimate 160 B, leader track 32 824 B,
// reference 104 B, command 64 B.
stamped_message!(Hop96, 96, STAMPS, "echelon/bench/Hop96/v1");
stamped_message!(Hop160, 160, STAMPS, "echelon/bench/Hop160/v1");
stamped_message!(Hop32824, 32824, STAMPS, "echelon/bench/Hop32824/v1");
stamped_message!(Hop104, 104, STAMPS, "echelon/bench/Hop104/v1");
// The sweep: a small message, a laser scan, a point cloud's worth, an image.
stamped_message!(Sweep96, 96, STAMPS, "echelon/bench/Sweep96/v1");
stamped_message!(Sweep6k, 6144, STAMPS, "echelon/bench/Sweep6k/v1");
stamped_message!(Sweep64k, 65536, STAMPS, "echelon/bench/Sweep64k/v1");
stamped_message!(Sweep1M, 1_048_576, STAMPS, "echelon/bench/Sweep1M/v1");

/// The chain's message sizes: what the source sends, then what each of the
/// four stages sends on (the last is what reaches the base).
pub const PIPELINE_SIZES: [usize; 5] = [96, 160, 32824, 104, 96];
/// The sweep's payload sizes (the 64 B point is 96 B: room for the stamps).
pub const SWEEP_SIZES: [usize; 4] = [96, 6144, 65536, 1_048_576];

/// Small limits: a 1 MiB topic with the stack's default limits would reserve
/// a gigabyte of shared memory.
const BENCH_QOS: Qos = Qos {
    history: 0,
    buffer: 4,
    max_buffer: 4,
    max_publishers: 2,
    max_subscribers: 2,
    max_nodes: 8,
};

fn topic<T: Message>(i: usize) -> TopicName<T> {
    TopicName::with_qos(format!("bench/chain/{i}"), BENCH_QOS)
}

/// Which transport a chain runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Transport {
    Iceoryx2,
    Uds,
}

/// The timings of one chain run, ns: per hop (source → stage 1, stage i →
/// stage i+1, last stage → sink) and end to end.
#[derive(Debug, Default)]
pub struct ChainTimes {
    pub hops: Vec<Vec<u64>>,
    pub end_to_end: Vec<u64>,
    /// Messages the sink never saw (queues overflowed, or the run ended).
    pub lost: u64,
    /// Measured and warm-up messages the sink saw.
    seen: u64,
}

/// Runs `sizes.len() - 1` relay stages as processes, feeds them `samples`
/// messages (after `warmup` unmeasured ones) at `rate_hz`, and times every hop.
/// With one stage and `echo`, the stage answers each message with a small
/// one stamped on receipt: the one-way latency of one hop of `sizes[0]`.
pub fn chain(
    transport: Transport,
    sizes: &[usize],
    samples: usize,
    warmup: usize,
    rate_hz: f64,
    echo: bool,
) -> Result<ChainTimes> {
    if sizes.len() < 2 || sizes.len() > STAMPS {
        bail!("a chain has 1 to {} stages", STAMPS - 1);
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    match transport {
        Transport::Iceoryx2 => iox_chain(sizes, samples, warmup, period, echo),
        Transport::Uds => uds_chain(sizes, samples, warmup, period, echo),
    }
}

/// Kills and reaps the stage processes however the run ends.
struct Stages(Vec<Child>);

impl Drop for Stages {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn spawn_stage(args: &[String]) -> Result<Child> {
    super::watchdog::spawn(
        Command::new(std::env::current_exe()?)
            .args(["bench", "stage"])
            .args(args)
            .stdin(Stdio::null()),
    )
    .context("start a bench stage")
}

fn stage_args(transport: &str, sizes: &[usize], index: usize, echo: bool) -> Vec<String> {
    let mut args = vec![
        transport.to_owned(),
        "--index".to_owned(),
        index.to_string(),
        "--in-size".to_owned(),
        sizes[index - 1].to_string(),
        "--out-size".to_owned(),
        sizes[index].to_string(),
    ];
    if echo {
        args.push("--echo".to_owned());
    }
    args
}

/// Evaluates `body` with the type alias `$t` naming the blob of `size` bytes
/// (`sweep` picks the sweep's 96-byte type over the chain's).
macro_rules! with_blob {
    ($size:expr, $sweep:expr, $t:ident => $body:expr) => {
        match ($size, $sweep) {
            (96, false) => {
                type $t = Hop96;
                $body
            }
            (160, _) => {
                type $t = Hop160;
                $body
            }
            (32824, _) => {
                type $t = Hop32824;
                $body
            }
            (104, _) => {
                type $t = Hop104;
                $body
            }
            (96, true) => {
                type $t = Sweep96;
                $body
            }
            (6144, _) => {
                type $t = Sweep6k;
                $body
            }
            (65536, _) => {
                type $t = Sweep64k;
                $body
            }
            (1_048_576, _) => {
                type $t = Sweep1M;
                $body
            }
            (other, _) => bail!("no bench message of {other} bytes"),
        }
    };
}

/// Writes a whole blob in place: zeroed payload (the producer's work, before
/// the send is stamped), then id and stamps.
///
/// Every field is plain bytes or integers, so all-zero is a valid value.
fn fill<T: Blob>(slot: &mut MaybeUninit<T>, id: u64, stamps: &[u64; STAMPS], stamp_at: usize) {
    let ptr = slot.as_mut_ptr();
    // SAFETY: `ptr` points at one writable `T`; all-zero bytes are a valid `T`
    // (a header of integers and bytes, integers, a byte array).
    unsafe { std::ptr::write_bytes(ptr, 0, 1) };
    // SAFETY: just initialised.
    let blob = unsafe { &mut *ptr };
    let mut stamps = *stamps;
    stamps[stamp_at] = monotonic_ns();
    let bytes = blob_bytes_mut(blob);
    bytes[48..56].copy_from_slice(&id.to_le_bytes());
    for (i, s) in stamps.iter().enumerate() {
        bytes[56 + 8 * i..64 + 8 * i].copy_from_slice(&s.to_le_bytes());
    }
    blob.header_mut().stamp_ns = stamps[0];
}

fn blob_bytes_mut<T: Blob>(blob: &mut T) -> &mut [u8] {
    // SAFETY: a blob is `repr(C)` plain data of `T::SIZE` bytes without
    // padding (asserted at compile time), so it may be viewed as bytes.
    unsafe { std::slice::from_raw_parts_mut((blob as *mut T).cast::<u8>(), T::SIZE) }
}

fn publish_blob<T: Blob>(
    out: &mut Publication<T>,
    id: u64,
    stamps: &[u64; STAMPS],
    stamp_at: usize,
) -> Result<()> {
    // SAFETY: `fill` initialises the whole blob.
    unsafe { out.publish_in_place(|slot| fill(slot, id, stamps, stamp_at)) }?;
    Ok(())
}

/// The source and sink of an iceoryx2 chain: this process.
fn iox_chain(
    sizes: &[usize],
    samples: usize,
    warmup: usize,
    period: Duration,
    echo: bool,
) -> Result<ChainTimes> {
    let domain = Domain::generate("bench-chain");
    let result = (|| {
        let rt = super::watchdog::runtime(&domain, "bench-source")?;
        let mut stages = Stages(Vec::new());
        for i in 1..sizes.len() {
            let mut args = stage_args("iceoryx2", sizes, i, echo);
            args.extend(["--domain".to_owned(), domain.name().to_owned()]);
            stages.0.push(spawn_stage(&args)?);
        }
        let last = sizes.len() - 1;
        with_blob!(sizes[0], echo, S => {
            let mut out = rt.publish(&topic::<S>(0))?;
            with_blob!(sizes[last], echo, R => iox_drive::<S, R>(
                &rt, &mut out, last, samples, warmup, period, &mut stages
            ))
        })
    })();
    let _ = domain.remove_resources();
    result
}

/// Sends at the fixed rate and records what comes out of the chain's end.
fn iox_drive<S: Blob, R: Blob>(
    rt: &Runtime,
    out: &mut Publication<S>,
    last: usize,
    samples: usize,
    warmup: usize,
    period: Duration,
    stages: &mut Stages,
) -> Result<ChainTimes> {
    let sink: Subscription<R> = rt.subscribe(&topic::<R>(last))?;
    // Ping with id 0 until the chain answers: every stage is up.
    let started = Instant::now();
    loop {
        publish_blob(out, 0, &[0; STAMPS], 0)?;
        if sink.wait_for_wakeup(Duration::from_millis(50))? && sink.for_each(|_| {})? > 0 {
            break;
        }
        check_stages(stages, started)?;
    }
    let mut times = ChainTimes::new(last, samples);
    let mut pacer = Pacer::new(period, samples, warmup);
    // The runtime's loop keeps the period (ppoll, high-resolution timers): a
    // listener's own timed wait rounds short timeouts up to a scheduler tick.
    let spec = LoopSpec::new().input(sink.listener()).interval(period);
    let result = rt.run_loop(spec, |wake| {
        let now = Instant::now();
        pacer.check(&times, now)?;
        match wake {
            Wake::Interval => {
                if pacer.may_send(&times) {
                    publish_blob(out, pacer.send(), &[0; STAMPS], 0)?;
                }
            }
            _ => {
                sink.for_each(|m| times.record(m.id(), m.stamps(), monotonic_ns(), warmup, last))?;
            }
        }
        Ok::<_, anyhow::Error>(if times.complete(samples) {
            Flow::Stop
        } else {
            Flow::Continue
        })
    });
    match result {
        Ok(LoopExit::Stopped) => {}
        Ok(exit) => bail!("the chain's source ended early: {exit:?}"),
        Err(LoopError::Node(e)) => return Err(e),
        Err(LoopError::Runtime(e)) => return Err(e.into()),
    }
    times.lost = pacer.abandoned;
    Ok(times)
}

/// Messages a chain may have in flight: fewer than any queue holds, so a stage
/// that falls behind (a loaded machine) holds the source back instead of
/// losing messages.
const WINDOW: u64 = 2;
/// A message not out of the chain after this long is counted lost, and the
/// source goes on.
const STALL: Duration = Duration::from_secs(1);

/// The source's schedule: one message per period (the loop's interval), at
/// most [`WINDOW`] in flight.
struct Pacer {
    sent: u64,
    /// Messages given up as lost.
    abandoned: u64,
    last_progress: (Instant, u64),
    deadline: Instant,
}

impl Pacer {
    fn new(period: Duration, samples: usize, warmup: usize) -> Pacer {
        let now = Instant::now();
        // Generous: ten times the nominal run, plus a minute.
        let nominal = period.saturating_mul((samples + warmup) as u32);
        Pacer {
            sent: 0,
            abandoned: 0,
            last_progress: (now, 0),
            deadline: now + nominal.saturating_mul(10) + Duration::from_secs(60),
        }
    }

    fn in_flight(&self, times: &ChainTimes) -> u64 {
        self.sent.saturating_sub(times.seen + self.abandoned)
    }

    fn may_send(&self, times: &ChainTimes) -> bool {
        self.in_flight(times) < WINDOW
    }

    /// The id of the next message.
    fn send(&mut self) -> u64 {
        self.sent += 1;
        self.sent
    }

    /// Gives up on a stalled window, and on the whole run past its deadline.
    fn check(&mut self, times: &ChainTimes, now: Instant) -> Result<()> {
        if times.seen != self.last_progress.1 {
            self.last_progress = (now, times.seen);
        } else if self.in_flight(times) > 0 && now - self.last_progress.0 > STALL {
            eprintln!(
                "echelon bench: the chain stalled for {STALL:?} after {} messages out of {} sent: {} counted lost",
                times.seen,
                self.sent,
                self.in_flight(times)
            );
            self.abandoned += self.in_flight(times);
            self.last_progress = (now, times.seen);
        }
        if now > self.deadline {
            bail!(
                "the chain delivered {} of its messages before the deadline ({} lost)",
                times.seen,
                self.abandoned
            );
        }
        Ok(())
    }
}

fn check_stages(stages: &mut Stages, started: Instant) -> Result<()> {
    for child in &mut stages.0 {
        if let Some(status) = child.try_wait()? {
            bail!("a bench stage exited early ({status})");
        }
    }
    if started.elapsed() > Duration::from_secs(20) {
        bail!("the bench chain did not answer within 20 s");
    }
    Ok(())
}

impl ChainTimes {
    fn new(last: usize, samples: usize) -> ChainTimes {
        ChainTimes {
            hops: (0..=last).map(|_| Vec::with_capacity(samples)).collect(),
            end_to_end: Vec::with_capacity(samples),
            lost: 0,
            seen: 0,
        }
    }

    /// A message out of the chain's end at `now`: its hops, if it is measured.
    fn record(&mut self, id: u64, stamps: &[u64; STAMPS], now: u64, warmup: usize, last: usize) {
        if id == 0 {
            return;
        }
        self.seen += 1;
        if id <= warmup as u64 || self.end_to_end.len() == self.end_to_end.capacity() {
            return;
        }
        for i in 1..=last {
            self.hops[i - 1].push(stamps[i].saturating_sub(stamps[i - 1]));
        }
        self.hops[last].push(now.saturating_sub(stamps[last]));
        self.end_to_end.push(now.saturating_sub(stamps[0]));
    }

    fn complete(&self, samples: usize) -> bool {
        self.end_to_end.len() >= samples
    }
}

/// `echelon bench stage …`: one relay (or echo) stage of a chain.
#[derive(Debug, clap::Args)]
pub struct StageArgs {
    transport: Transport,
    #[arg(long)]
    index: usize,
    #[arg(long)]
    in_size: usize,
    #[arg(long)]
    out_size: usize,
    #[arg(long)]
    echo: bool,
    #[arg(long)]
    domain: Option<String>,
    /// Unix sockets: where this stage listens for its upstream.
    #[arg(long)]
    listen: Option<PathBuf>,
    /// Unix sockets: where its downstream listens.
    #[arg(long)]
    connect: Option<PathBuf>,
}

pub fn stage(args: StageArgs) -> Result<()> {
    match args.transport {
        Transport::Iceoryx2 => {
            let domain = Domain::new(args.domain.as_deref().unwrap_or_default())?;
            let rt = super::watchdog::runtime(&domain, &format!("bench-stage-{}", args.index))?;
            with_blob!(args.in_size, args.echo, I => {
                let input: Subscription<I> = rt.subscribe(&topic::<I>(args.index - 1))?;
                with_blob!(args.out_size, args.echo, O => {
                    iox_stage::<I, O>(&rt, &input, args.index, args.echo)
                })
            })
        }
        Transport::Uds => {
            let listen = args.listen.context("--listen is required for uds")?;
            let connect = args.connect.context("--connect is required for uds")?;
            uds_stage(
                &listen,
                &connect,
                args.in_size,
                args.out_size,
                args.index,
                args.echo,
            )
        }
    }
}

fn iox_stage<I: Blob, O: Blob>(
    rt: &Runtime,
    input: &Subscription<I>,
    index: usize,
    echo: bool,
) -> Result<()> {
    let mut out: Publication<O> = rt.publish(&topic::<O>(index))?;
    let mut last_input = Instant::now();
    loop {
        // The bench kills its stages when it is done. A wait may also end
        // with no event reported (its bit was taken by the previous drain),
        // so silence is judged by the clock, not by the wait's answer.
        input.wait_for_wakeup(Duration::from_secs(1))?;
        if last_input.elapsed() > Duration::from_secs(30) {
            bail!("stage {index}: no input for 30 s");
        }
        let received = monotonic_ns();
        let mut failure = None;
        let count = input.for_each(|m| {
            let mut stamps = *m.stamps();
            // Relay: stamped when sent on. Echo: stamped on receipt, and
            // the answer when sent back.
            let sent = if echo {
                stamps[index] = received;
                publish_blob(&mut out, m.id(), &stamps, index + 1)
            } else {
                publish_blob(&mut out, m.id(), &stamps, index)
            };
            if let Err(e) = sent {
                failure = Some(e);
            }
        })?;
        if count > 0 {
            last_input = Instant::now();
        }
        if let Some(e) = failure {
            return Err(e);
        }
    }
}

// ---------------------------------------------------------------------------
// Unix sockets
// ---------------------------------------------------------------------------

/// Serialises `bytes` ROS-1 style: a new buffer, a 4-byte length, the bytes.
fn send_frame(stream: &mut UnixStream, bytes: &[u8]) -> std::io::Result<()> {
    let mut frame = Vec::with_capacity(4 + bytes.len());
    frame.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    frame.extend_from_slice(bytes);
    stream.write_all(&frame)
}

/// Reads one frame into a new buffer and deserialises it into `message`.
/// `Ok(false)` at the end of the stream.
fn recv_frame(stream: &mut UnixStream, message: &mut [u8]) -> std::io::Result<bool> {
    let mut len = [0u8; 4];
    match stream.read_exact(&mut len) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(false),
        Err(e) => return Err(e),
    }
    let len = u32::from_le_bytes(len) as usize;
    let mut buffer = vec![0u8; len];
    stream.read_exact(&mut buffer)?;
    if len != message.len() {
        return Err(std::io::Error::other(format!(
            "a frame of {len} bytes where {} were expected",
            message.len()
        )));
    }
    message.copy_from_slice(&buffer);
    Ok(true)
}

fn read_id_stamps(message: &[u8]) -> (u64, [u64; STAMPS]) {
    let word = |at: usize| {
        let mut w = [0u8; 8];
        w.copy_from_slice(&message[at..at + 8]);
        u64::from_le_bytes(w)
    };
    let mut stamps = [0u64; STAMPS];
    for (i, s) in stamps.iter_mut().enumerate() {
        *s = word(56 + 8 * i);
    }
    (word(48), stamps)
}

/// Writes id and stamps into a serialised message.
fn write_id_stamps(message: &mut [u8], id: u64, stamps: &[u64; STAMPS]) {
    message[48..56].copy_from_slice(&id.to_le_bytes());
    for (i, s) in stamps.iter().enumerate() {
        message[56 + 8 * i..64 + 8 * i].copy_from_slice(&s.to_le_bytes());
    }
}

fn uds_stage(
    listen: &Path,
    connect: &Path,
    in_size: usize,
    out_size: usize,
    index: usize,
    echo: bool,
) -> Result<()> {
    let listener =
        UnixListener::bind(listen).with_context(|| format!("bind {}", listen.display()))?;
    let mut downstream = connect_retrying(connect)?;
    let (mut upstream, _) = listener.accept().context("accept the upstream")?;
    let mut input = vec![0u8; in_size];
    let mut output = vec![0u8; out_size];
    while recv_frame(&mut upstream, &mut input)? {
        let received = monotonic_ns();
        let (id, mut stamps) = read_id_stamps(&input);
        // Build the output (the stage's work), then stamp it as sent, as the
        // iceoryx2 stage does.
        output.fill(0);
        if echo {
            stamps[index] = received;
            stamps[index + 1] = monotonic_ns();
        } else {
            stamps[index] = monotonic_ns();
        }
        write_id_stamps(&mut output, id, &stamps);
        send_frame(&mut downstream, &output)?;
    }
    Ok(())
}

fn connect_retrying(path: &Path) -> Result<UnixStream> {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match UnixStream::connect(path) {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() > deadline => {
                return Err(e).with_context(|| format!("connect to {}", path.display()));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

fn uds_chain(
    sizes: &[usize],
    samples: usize,
    warmup: usize,
    period: Duration,
    echo: bool,
) -> Result<ChainTimes> {
    let dir = std::env::temp_dir().join(format!("echelon-bench-uds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    let result = uds_chain_in(&dir, sizes, samples, warmup, period, echo);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn uds_chain_in(
    dir: &Path,
    sizes: &[usize],
    samples: usize,
    warmup: usize,
    period: Duration,
    echo: bool,
) -> Result<ChainTimes> {
    let last = sizes.len() - 1;
    let socket = |i: usize| dir.join(format!("stage-{i}.sock"));
    // Stage i listens on socket i and sends to socket i + 1; the sink is the
    // last socket, this process.
    let sink_listener = UnixListener::bind(socket(last + 1)).context("bind the sink socket")?;
    let mut stages = Stages(Vec::new());
    for i in (1..=last).rev() {
        let mut args = stage_args("uds", sizes, i, echo);
        args.extend([
            "--listen".to_owned(),
            socket(i).display().to_string(),
            "--connect".to_owned(),
            socket(i + 1).display().to_string(),
        ]);
        stages.0.push(spawn_stage(&args)?);
    }
    let mut source = connect_retrying(&socket(1))?;
    let (mut sink, _) = sink_listener.accept().context("accept the chain's end")?;
    // The sender runs on its own thread, paced like the iceoryx2 source; the
    // sink reads here and tells it what came out.
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let source_size = sizes[0];
    let sender = {
        let (seen, done) = (seen.clone(), done.clone());
        std::thread::spawn(move || -> std::io::Result<()> {
            use std::sync::atomic::Ordering::Relaxed;
            let mut message = vec![0u8; source_size];
            let mut next = Instant::now();
            let mut id = 0u64;
            while !done.load(Relaxed) {
                let now = Instant::now();
                if now < next || id.saturating_sub(seen.load(Relaxed)) >= WINDOW {
                    std::thread::sleep(
                        (next.saturating_duration_since(now)).max(Duration::from_micros(20)),
                    );
                    continue;
                }
                id += 1;
                next += period;
                if next < now {
                    next = now + period;
                }
                let mut stamps = [0u64; STAMPS];
                stamps[0] = monotonic_ns();
                write_id_stamps(&mut message, id, &stamps);
                send_frame(&mut source, &message)?;
            }
            Ok(())
        })
    };
    let mut times = ChainTimes::new(last, samples);
    let mut message = vec![0u8; sizes[last]];
    // A stream loses nothing: a silent chain is a broken one.
    sink.set_read_timeout(Some(Duration::from_secs(30)))?;
    let received = (|| -> Result<()> {
        while !times.complete(samples) {
            if !recv_frame(&mut sink, &mut message).context("read the chain's end")? {
                bail!("the chain closed its end early");
            }
            let now = monotonic_ns();
            let (id, stamps) = read_id_stamps(&message);
            times.record(id, &stamps, now, warmup, last);
            seen.store(times.seen, std::sync::atomic::Ordering::Relaxed);
        }
        Ok(())
    })();
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    drop(stages);
    match sender.join() {
        Ok(sent) => {
            // Killed stages break the pipe: only an error before the end counts.
            if received.is_err() {
                sent.context("send into the chain")?;
            }
        }
        Err(_) => bail!("the chain's sender thread panicked"),
    }
    received?;
    Ok(times)
}
