//! `echelon topics` and `echelon echo`: look into a running stack, as `rostopic
//! list/hz/echo` or `iox2 service` do, but with echelon's types, so messages
//! print as fields rather than bytes.
//!
//! Both join the stack's domain as an extra node with one subscriber per topic
//! they read (the topics' limits budget for it, see `interfaces::topic::Qos`).

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use iceoryx2::prelude::*;
use interfaces::msg::Message;
use interfaces::runtime::{Domain, Mode, RealtimeSettings, Runtime, RuntimeConfig};
use interfaces::topic::TopicName;

/// Calls `$body` with `$t` bound to the message type whose type name is
/// `$name`, or evaluates `$unknown`. Every message type of the stack is listed
/// here once.
macro_rules! with_message_type {
    ($name:expr, $t:ident => $body:expr, _ => $unknown:expr) => {{
        use interfaces::msg::*;
        match $name {
            n if n == LaserScan::TYPE_NAME => {
                type $t = LaserScan;
                $body
            }
            n if n == LeaderDetection::TYPE_NAME => {
                type $t = LeaderDetection;
                $body
            }
            n if n == BaseState::TYPE_NAME => {
                type $t = BaseState;
                $body
            }
            n if n == BaseCommand::TYPE_NAME => {
                type $t = BaseCommand;
                $body
            }
            n if n == RelativePoseEstimate::TYPE_NAME => {
                type $t = RelativePoseEstimate;
                $body
            }
            n if n == LeaderTrack::TYPE_NAME => {
                type $t = LeaderTrack;
                $body
            }
            n if n == Reference::TYPE_NAME => {
                type $t = Reference;
                $body
            }
            n if n == LocalisationPose::TYPE_NAME => {
                type $t = LocalisationPose;
                $body
            }
            n if n == FormationReference::TYPE_NAME => {
                type $t = FormationReference;
                $body
            }
            n if n == Tick::TYPE_NAME => {
                type $t = Tick;
                $body
            }
            n if n == ControlStatus::TYPE_NAME => {
                type $t = ControlStatus;
                $body
            }
            n if n == GroundTruth::TYPE_NAME => {
                type $t = GroundTruth;
                $body
            }
            n if n == BridgeStatus::TYPE_NAME => {
                type $t = BridgeStatus;
                $body
            }
            n if n == demo::Stamp::TYPE_NAME => {
                type $t = demo::Stamp;
                $body
            }
            _ => $unknown,
        }
    }};
}

#[derive(Debug, clap::Args)]
pub struct TopicsArgs {
    /// The stack's domain [default: $ECHELON_DOMAIN] (the launcher prints it).
    #[arg(long)]
    pub domain: Option<String>,
    /// How long to listen to each topic to measure its rate, ms.
    #[arg(long, default_value_t = 1000)]
    pub window_ms: u64,
}

#[derive(Debug, clap::Args)]
pub struct EchoArgs {
    /// The topic, e.g. `f1/scan`.
    pub topic: String,
    /// The stack's domain [default: $ECHELON_DOMAIN] (the launcher prints it).
    #[arg(long)]
    pub domain: Option<String>,
    /// One JSON object per line instead of the readable form.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many messages.
    #[arg(long, short = 'n')]
    pub count: Option<u64>,
    /// Give up if the topic does not exist after this long, ms.
    #[arg(long, default_value_t = 5000)]
    pub wait_ms: u64,
}

/// A live publish-subscribe topic of the domain.
#[derive(Debug, Clone)]
struct LiveTopic {
    name: String,
    type_name: String,
}

fn join(domain: Option<&str>, tool: &str) -> Result<Runtime> {
    let domain = match domain {
        Some(d) => Domain::new(d)?,
        None => {
            if std::env::var(interfaces::runtime::DOMAIN_ENV).is_err() {
                bail!(
                    "which stack? give --domain (the launcher prints it: \"stack … in domain …\") or set {}",
                    interfaces::runtime::DOMAIN_ENV
                );
            }
            Domain::from_env()?
        }
    };
    let name = format!("{tool}-{}", std::process::id());
    Ok(Runtime::start(RuntimeConfig {
        name,
        domain,
        mode: Mode::Realtime,
        realtime: RealtimeSettings::default(),
    })?)
}

fn live_topics(rt: &Runtime) -> Result<Vec<LiveTopic>> {
    let mut topics = Vec::new();
    ipc::Service::list(rt.node().config(), |details| {
        if let iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(config) =
            details.static_details.messaging_pattern()
        {
            topics.push(LiveTopic {
                name: details.static_details.name().as_str().to_owned(),
                type_name: config.message_type_details().payload.type_name().to_string(),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("list the services of domain {}: {e:?}", rt.domain()))?;
    topics.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(topics)
}

pub fn topics(args: TopicsArgs) -> Result<()> {
    let rt = join(args.domain.as_deref(), "topics")?;
    let topics = live_topics(&rt)?;
    if topics.is_empty() {
        println!("no topics in domain {}", rt.domain());
        return Ok(());
    }
    let window = Duration::from_millis(args.window_ms.max(10));
    println!(
        "{:<32} {:<36} {:>4} {:>4} {:>10}",
        "TOPIC", "TYPE", "PUB", "SUB", "RATE Hz"
    );
    for topic in topics {
        let stats = with_message_type!(topic.type_name.as_str(), T => measure::<T>(&rt, &topic.name, window)?, _ => None);
        match stats {
            Some((publishers, subscribers, rate)) => println!(
                "{:<32} {:<36} {:>4} {:>4} {:>10.1}",
                topic.name, topic.type_name, publishers, subscribers, rate
            ),
            None => println!(
                "{:<32} {:<36} {:>4} {:>4} {:>10}",
                topic.name, topic.type_name, "?", "?", "?"
            ),
        }
    }
    Ok(())
}

/// Publishers and subscribers (not counting ours) and the rate over `window`.
fn measure<T: Message + std::fmt::Debug>(
    rt: &Runtime,
    name: &str,
    window: Duration,
) -> Result<Option<(usize, usize, f64)>> {
    let sub = rt.subscribe(&TopicName::<T>::new(name))?;
    let (publishers, subscribers) = sub.port_counts();
    let start = Instant::now();
    let mut received = 0u64;
    while start.elapsed() < window {
        let _ = sub.wait_for_wakeup(window.saturating_sub(start.elapsed()))?;
        received += sub.for_each(|_| {})? as u64;
    }
    Ok(Some((
        publishers,
        subscribers.saturating_sub(1),
        received as f64 / start.elapsed().as_secs_f64(),
    )))
}

pub fn echo(args: EchoArgs) -> Result<()> {
    let rt = join(args.domain.as_deref(), "echo")?;
    let deadline = Instant::now() + Duration::from_millis(args.wait_ms);
    let topic = loop {
        if let Some(t) = live_topics(&rt)?.into_iter().find(|t| t.name == args.topic) {
            break t;
        }
        if Instant::now() >= deadline {
            let names: Vec<_> = live_topics(&rt)?.into_iter().map(|t| t.name).collect();
            bail!(
                "no topic {:?} in domain {} (live: {})",
                args.topic,
                rt.domain(),
                if names.is_empty() {
                    "none".to_owned()
                } else {
                    names.join(", ")
                }
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    with_message_type!(topic.type_name.as_str(), T => print_messages::<T>(&rt, &topic.name, &args),
        _ => bail!("topic {:?} carries {:?}, a type this build does not know", topic.name, topic.type_name))
}

fn print_messages<T: Message + std::fmt::Debug>(
    rt: &Runtime,
    name: &str,
    args: &EchoArgs,
) -> Result<()> {
    let sub = rt.subscribe(&TopicName::<T>::new(name))?;
    let mut printed = 0u64;
    let mut out = std::io::stdout().lock();
    loop {
        // Returns at least every 100 ms, so a signal ends us promptly.
        if !sub.wait_for_wakeup(Duration::from_millis(100))? {
            continue;
        }
        let mut failure = None;
        sub.for_each(|message| {
            if args.count.is_some_and(|n| printed >= n) || failure.is_some() {
                return;
            }
            let text = if args.json {
                serde_json::to_string(message)
            } else {
                serde_json::to_string_pretty(message).map(|t| format!("{t}\n---"))
            };
            match text {
                Ok(text) => {
                    use std::io::Write;
                    if let Err(e) = writeln!(out, "{text}") {
                        failure = Some(anyhow::Error::from(e));
                    }
                    printed += 1;
                }
                Err(e) => failure = Some(e.into()),
            }
        })?;
        if let Some(e) = failure {
            return Err(e).context("print a message");
        }
        if args.count.is_some_and(|n| printed >= n) {
            return Ok(());
        }
    }
}
