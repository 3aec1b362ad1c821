//! From detection datagrams to the measurement y = [ρ, α, ᶠθ_l] of eqs. (4.2) and
//! (5.3), in the robot's body frame. Pure: no socket, no clock of its own (the node
//! passes "now" in), so every rule below is tested on its own.
//!
//! Per datagram, in this order:
//! 1. decode and check it (`datagram::decode`): malformed, oversized, non-finite
//!    and out-of-range input is refused whole;
//! 2. order it by its sequence number and frame time: duplicates and older frames
//!    are refused (UDP may duplicate and reorder), a sequence that restarts with
//!    a newer frame time is a restarted sender, a newer sequence with older frame
//!    and send times is a camera clock that was stepped back (both reset the
//!    clock mapping, docs/protocols.md §5 item 5);
//! 3. map its frame time to the stack clock and refuse it if it is older than
//!    `max_frame_age` (docs/protocols.md §3.6, 200 ms);
//! 4. pick the leader among the frame's objects (gated by range and field of
//!    view in the camera frame, confidence, label, freshness) and re-associate
//!    it by position when the SDK's id changes (docs/protocols.md §4.3 #3);
//! 5. transform it through the camera mount into the body frame.
//!
//! The leader's position is the detected centroid (the SDK's object centroid, or
//! the marker shifted to the leader's centre by the sender), projected on the
//! ground plane; the simulator measures to the leader's base frame, which the
//! P3-AT's URDF puts at the centre of its body box.
//!
//! Every accepted datagram gives exactly one [`LeaderDetection`], empty when the
//! leader is not in the frame; every refused one is counted by [`Reason`].
//! [`StaleWatch`] turns a silent camera into empty detections.

use interfaces::geometry::{Pose2, wrap_angle};
use interfaces::msg::{Header, LeaderDetection};

use crate::datagram::{self, DatagramError, Frame, Object, TrackingState};

/// What the adapter knows of the camera and of what counts as the leader,
/// resolved from the parameters and the URDF (`params.rs`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdapterConfig {
    /// Pose of the camera frame (x along the optical axis) in the body frame.
    pub mount: Pose2,
    /// Range gate, on the planar range in the camera frame (m), as the
    /// simulator's camera model gates.
    pub range_min_m: f64,
    pub range_max_m: f64,
    /// Full horizontal field of view (rad): |bearing in the camera frame| ≤ hfov/2.
    pub hfov_rad: f64,
    /// The lowest confidence (0–100) that counts as a detection.
    pub min_confidence: u8,
    /// Only objects of this label are the leader (None: any label).
    pub label: Option<u8>,
    /// The SDK id the leader starts with (None: the nearest candidate).
    pub leader_id: Option<i32>,
    /// Refuse a frame older than this on arrival (ns).
    pub max_frame_age_ns: u64,
    /// An object not actually detected for longer than this (its `age_ms`) is an
    /// SDK prediction, not a measurement (docs/protocols.md §3.2).
    pub max_detection_age_ms: u32,
    /// Re-association radius at zero elapsed time (m).
    pub reassociation_radius_m: f64,
    /// The radius grows by this speed times the time since the leader was last
    /// seen: the largest speed of the leader relative to the follower (m/s).
    pub max_relative_speed_mps: f64,
    /// After this long unseen the leader's identity is forgotten and the next
    /// candidate starts a new one (ns).
    pub leader_timeout_ns: u64,
}

/// Why a datagram was refused: the counters' index.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// Longer than the longest valid datagram, or more objects than fit.
    Oversized,
    /// Not a detection datagram, truncated, wrong length, reserved bits, undefined
    /// enumeration values, inconsistent times.
    Malformed,
    /// CRC-32 mismatch.
    BadChecksum,
    /// A format version this adapter does not read.
    UnsupportedVersion,
    /// A NaN or infinite value where a number is required.
    NonFinite,
    /// A value outside its physical range (a position beyond 100 m, a yaw beyond 2π).
    OutOfRange,
    /// Older than `max_frame_age` on arrival.
    Stale,
    /// A frame older than one already accepted.
    Reordered,
    /// The same frame again.
    Duplicate,
}

impl Reason {
    pub const COUNT: usize = 9;
    pub const ALL: [Reason; Reason::COUNT] = [
        Reason::Oversized,
        Reason::Malformed,
        Reason::BadChecksum,
        Reason::UnsupportedVersion,
        Reason::NonFinite,
        Reason::OutOfRange,
        Reason::Stale,
        Reason::Reordered,
        Reason::Duplicate,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Reason::Oversized => "oversized",
            Reason::Malformed => "malformed",
            Reason::BadChecksum => "bad_checksum",
            Reason::UnsupportedVersion => "unsupported_version",
            Reason::NonFinite => "non_finite",
            Reason::OutOfRange => "out_of_range",
            Reason::Stale => "stale",
            Reason::Reordered => "reordered",
            Reason::Duplicate => "duplicate",
        }
    }
}

impl From<&DatagramError> for Reason {
    fn from(e: &DatagramError) -> Reason {
        use DatagramError as E;
        match e {
            E::Oversized { .. } | E::TooManyObjects { .. } => Reason::Oversized,
            E::BadChecksum { .. } => Reason::BadChecksum,
            E::UnsupportedVersion { .. } => Reason::UnsupportedVersion,
            E::NonFinite { .. } => Reason::NonFinite,
            E::OutOfRange { .. } | E::ConfidenceOutOfRange { .. } => Reason::OutOfRange,
            E::Truncated { .. }
            | E::NotADetectionDatagram { .. }
            | E::LengthMismatch { .. }
            | E::ReservedBits { .. }
            | E::InvalidState { .. }
            | E::SentBeforeFrame { .. }
            | E::ObjectsWithGrabError { .. } => Reason::Malformed,
        }
    }
}

/// A refused datagram, with what was wrong.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Rejection {
    #[error(transparent)]
    Datagram(#[from] DatagramError),
    #[error("frame {seq} is {age_ms:.1} ms old on arrival (limit {limit_ms} ms)")]
    Stale {
        seq: u32,
        age_ms: f64,
        limit_ms: u64,
    },
    #[error("frame {seq} arrived after frame {newest}")]
    Reordered { seq: u32, newest: u32 },
    #[error("frame {seq} arrived twice")]
    Duplicate { seq: u32 },
}

impl Rejection {
    pub fn reason(&self) -> Reason {
        match self {
            Rejection::Datagram(e) => Reason::from(e),
            Rejection::Stale { .. } => Reason::Stale,
            Rejection::Reordered { .. } => Reason::Reordered,
            Rejection::Duplicate { .. } => Reason::Duplicate,
        }
    }
}

/// Something the node should log once, besides a rejection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The sequence restarted with a newer frame time.
    SenderRestarted { seq: u32, previous: u32 },
    /// The frame time went backwards with a newer sequence number.
    CameraClockStepped { back_ns: u64 },
    /// `lost` frames between the previous accepted one and this one never came.
    FramesMissed { lost: u32 },
    /// The leader's SDK id changed; re-associated by position.
    Reassociated { from: i32, to: i32, distance_m: f64 },
    /// The leader was unseen for the leader timeout; its identity is forgotten.
    LeaderForgotten { id: i32 },
}

/// An accepted datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accepted {
    /// The measurement of this frame (empty when the leader was not seen).
    pub detection: LeaderDetection,
    /// False for a grab-error heartbeat: the link is alive, the camera is not.
    pub camera_ok: bool,
    /// What changed, for the log (at most one per datagram; none usually).
    pub event: Option<Event>,
}

/// Counts of what the adapter did, for the node's periodic report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    pub accepted: u64,
    pub rejected: [u64; Reason::COUNT],
    pub leader_seen: u64,
    pub reassociations: u64,
    pub frames_missed: u64,
    pub sender_restarts: u64,
    pub clock_steps: u64,
    pub grab_errors: u64,
}

impl Counters {
    pub fn rejected(&self, reason: Reason) -> u64 {
        self.rejected[reason as usize]
    }

    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// The camera clock mapped onto the stack clock: offset = receive time − send
/// time, smoothed as the smallest offset seen, allowed to rise only at the largest
/// drift rate between two crystal clocks. The smallest offset is the one with the
/// least transit and queueing delay; letting it rise slowly follows clock drift
/// without absorbing a delay that builds up in a queue (docs/protocols.md §5 item 5).
#[derive(Debug, Clone, Copy, PartialEq)]
struct ClockMap {
    offset_ns: i128,
    at_ns: u64,
}

/// 1000 ppm: ten times what NTP may slew a clock.
const MAX_DRIFT_PER_NS: f64 = 1e-3;

impl ClockMap {
    fn update(map: Option<ClockMap>, now_ns: u64, send_ns: u64) -> ClockMap {
        let offset = i128::from(now_ns) - i128::from(send_ns);
        match map {
            None => ClockMap {
                offset_ns: offset,
                at_ns: now_ns,
            },
            Some(m) => {
                let drift = (now_ns.saturating_sub(m.at_ns) as f64 * MAX_DRIFT_PER_NS) as i128;
                ClockMap {
                    offset_ns: offset.min(m.offset_ns + drift),
                    at_ns: now_ns,
                }
            }
        }
    }

    /// `t` of the camera clock on the stack clock, never after `now_ns`.
    fn stack_time(&self, t_ns: u64, now_ns: u64) -> u64 {
        let t = i128::from(t_ns) + self.offset_ns;
        t.clamp(0, i128::from(now_ns)) as u64
    }
}

/// The leader as last seen.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LeaderTrack {
    /// The SDK id, if the SDK was tracking it.
    id: Option<i32>,
    /// Position in the body frame (m).
    position: [f64; 2],
    /// Stack time of the frame it was last seen in.
    seen_ns: u64,
}

/// One object's position in the body frame, if it can be the leader.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    index: usize,
    position: [f64; 2],
}

/// The adapter's state between datagrams.
#[derive(Debug, Clone)]
pub struct Adapter {
    config: AdapterConfig,
    /// (seq, frame time) of the newest accepted frame.
    newest: Option<(u32, u64)>,
    /// Its send time (a camera clock that steps back shows here too).
    newest_send_ns: u64,
    clock: Option<ClockMap>,
    leader: Option<LeaderTrack>,
    counters: Counters,
}

impl Adapter {
    pub fn new(config: AdapterConfig) -> Adapter {
        Adapter {
            config,
            newest: None,
            newest_send_ns: 0,
            clock: None,
            leader: None,
            counters: Counters::default(),
        }
    }

    pub fn config(&self) -> &AdapterConfig {
        &self.config
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The leader's current SDK id, if one is being followed.
    pub fn leader_id(&self) -> Option<i32> {
        self.leader.and_then(|l| l.id)
    }

    /// Handles one received datagram at stack time `now_ns`.
    pub fn on_datagram(&mut self, bytes: &[u8], now_ns: u64) -> Result<Accepted, Rejection> {
        let result = self.accept(bytes, now_ns);
        match &result {
            Ok(a) => {
                self.counters.accepted += 1;
                if a.detection.has_position() {
                    self.counters.leader_seen += 1;
                }
            }
            Err(r) => self.counters.rejected[r.reason() as usize] += 1,
        }
        result
    }

    fn accept(&mut self, bytes: &[u8], now_ns: u64) -> Result<Accepted, Rejection> {
        let frame = datagram::decode(bytes)?;
        let mut event = self.order(&frame)?;
        // The clock mapping learns from every well-formed, in-order datagram,
        // stale or not: a late one never lowers the offset, so it cannot hide
        // lateness (see ClockMap).
        let clock = ClockMap::update(self.clock, now_ns, frame.send_time_ns);
        self.clock = Some(clock);
        let stamp_ns = clock.stack_time(frame.frame_time_ns, now_ns);
        let age_ns = now_ns - stamp_ns;
        if age_ns > self.config.max_frame_age_ns {
            // Newest stays as it was: a stale frame is refused, and a fresher
            // one with a lower number is not "reordered" against it.
            return Err(Rejection::Stale {
                seq: frame.seq,
                age_ms: age_ns as f64 / 1e6,
                limit_ms: self.config.max_frame_age_ns / 1_000_000,
            });
        }
        if let Some((previous, _)) = self.newest {
            let lost = frame.seq.wrapping_sub(previous).wrapping_sub(1);
            if event.is_none() && lost > 0 && lost < u32::MAX / 2 {
                self.counters.frames_missed += u64::from(lost);
                event = Some(Event::FramesMissed { lost });
            }
        }
        self.newest = Some((frame.seq, frame.frame_time_ns));
        self.newest_send_ns = frame.send_time_ns;
        let header = Header::new(stamp_ns);
        if frame.grab_error {
            self.counters.grab_errors += 1;
            return Ok(Accepted {
                detection: empty(header),
                camera_ok: false,
                event,
            });
        }
        let (detection, leader_event) = self.detect(&frame, header);
        Ok(Accepted {
            detection,
            camera_ok: true,
            event: leader_event.or(event),
        })
    }

    /// Step 2 of the module docs: refuses what is not newer than the newest
    /// frame; resets the clock on a restarted sender or a stepped camera clock.
    fn order(&mut self, frame: &Frame) -> Result<Option<Event>, Rejection> {
        let Some((newest_seq, newest_time)) = self.newest else {
            return Ok(None);
        };
        // Sequence numbers compare modulo 2³² (a 60 Hz sender wraps in 2.2 years).
        let ahead = frame.seq.wrapping_sub(newest_seq);
        let newer_seq = ahead != 0 && ahead < u32::MAX / 2;
        let newer_time = frame.frame_time_ns > newest_time;
        if !newer_seq && !newer_time {
            return Err(if ahead == 0 && frame.frame_time_ns == newest_time {
                Rejection::Duplicate { seq: frame.seq }
            } else {
                Rejection::Reordered {
                    seq: frame.seq,
                    newest: newest_seq,
                }
            });
        }
        if newer_seq && frame.frame_time_ns >= newest_time {
            return Ok(None);
        }
        if newer_seq && frame.send_time_ns >= self.newest_send_ns {
            // A newer frame of an older image, sent on a clock that did not
            // go back: just late; the age check decides.
            return Ok(None);
        }
        self.clock = None;
        if newer_seq {
            self.counters.clock_steps += 1;
            Ok(Some(Event::CameraClockStepped {
                back_ns: newest_time - frame.frame_time_ns,
            }))
        } else {
            self.counters.sender_restarts += 1;
            Ok(Some(Event::SenderRestarted {
                seq: frame.seq,
                previous: newest_seq,
            }))
        }
    }

    /// Steps 4 and 5: the leader among the frame's objects, in the body frame.
    fn detect(&mut self, frame: &Frame, header: Header) -> (LeaderDetection, Option<Event>) {
        let now = header.stamp_ns;
        let mut event = None;
        if let Some(track) = self.leader
            && now.saturating_sub(track.seen_ns) > self.config.leader_timeout_ns
        {
            self.leader = None;
            event = Some(Event::LeaderForgotten {
                id: track.id.unwrap_or(-1),
            });
        }
        let objects = frame.objects();
        let ids_usable = frame.tracking_enabled;
        let config = self.config;
        let candidates = objects.iter().enumerate().filter_map(|(index, o)| {
            candidate(&config, o).map(|position| Candidate { index, position })
        });
        let chosen = match self.leader {
            Some(track) => {
                let by_id = track.id.filter(|_| ids_usable).and_then(|id| {
                    candidates.clone().find(|c| {
                        objects[c.index].id == id && objects[c.index].state == TrackingState::Ok
                    })
                });
                by_id.or_else(|| {
                    let dt_s = now.saturating_sub(track.seen_ns) as f64 / 1e9;
                    let radius = self.config.reassociation_radius_m
                        + self.config.max_relative_speed_mps * dt_s;
                    nearest(candidates.clone(), track.position)
                        .filter(|(_, d)| *d <= radius)
                        .map(|(c, d)| {
                            let to = objects[c.index].id;
                            if let Some(from) = track.id
                                && ids_usable
                                && from != to
                            {
                                self.counters.reassociations += 1;
                                event = Some(Event::Reassociated {
                                    from,
                                    to,
                                    distance_m: d,
                                });
                            }
                            c
                        })
                })
            }
            None => match self.config.leader_id {
                Some(id) => candidates.clone().find(|c| objects[c.index].id == id),
                None => nearest(candidates.clone(), [0.0, 0.0]).map(|(c, _)| c),
            },
        };
        let Some(c) = chosen else {
            return (empty(header), event);
        };
        let object = &objects[c.index];
        self.leader = Some(LeaderTrack {
            id: (ids_usable && object.id >= 0 && object.state == TrackingState::Ok)
                .then_some(object.id),
            position: c.position,
            seen_ns: now,
        });
        let [x, y] = c.position;
        // eq. (4.2): ρ = ‖ᶠp_l‖, α = atan2(ᶠy_l, ᶠx_l); (5.3): ᶠθ_l = θ_l − θ_f, the
        // object's yaw in the camera frame plus the camera's yaw on the body.
        let heading = object
            .yaw_rad
            .map(|yaw| wrap_angle(self.config.mount.theta + f64::from(yaw)));
        let detection = LeaderDetection::new(
            header,
            Some(x.hypot(y)),
            Some(y.atan2(x)),
            heading,
            f32::from(object.confidence) / 100.0,
        );
        (detection, event)
    }
}

/// The object's position in the body frame, if it passes the gates: a
/// measurement of this frame (not an SDK prediction), confident enough, of the
/// leader's label, within range and inside the field of view.
fn candidate(c: &AdapterConfig, o: &Object) -> Option<[f64; 2]> {
    let measured = matches!(o.state, TrackingState::Ok | TrackingState::Off)
        && o.age_ms.is_none_or(|age| age <= c.max_detection_age_ms);
    if !measured || o.confidence < c.min_confidence || c.label.is_some_and(|l| l != o.label) {
        return None;
    }
    // The camera frame is level on the robot (the URDF reader refuses a
    // tilted mount), so the planar part of the centroid is its ground
    // position; z (height) does not enter ρ or α.
    let x = f64::from(o.position_m[0]);
    let y = f64::from(o.position_m[1]);
    let range = x.hypot(y);
    let bearing = y.atan2(x);
    let gated =
        range >= c.range_min_m && range <= c.range_max_m && bearing.abs() <= c.hfov_rad / 2.0;
    gated.then(|| c.mount.transform_point([x, y]))
}

/// The candidate nearest to `to`, ties to the lower object index (frames list
/// objects in the sender's order, so the choice is deterministic).
fn nearest(candidates: impl Iterator<Item = Candidate>, to: [f64; 2]) -> Option<(Candidate, f64)> {
    candidates
        .map(|c| (c, (c.position[0] - to[0]).hypot(c.position[1] - to[1])))
        .fold(None, |best: Option<(Candidate, f64)>, (c, d)| match best {
            Some((_, bd)) if bd <= d => best,
            _ => Some((c, d)),
        })
}

fn empty(header: Header) -> LeaderDetection {
    LeaderDetection::new(header, None, None, None, 0.0)
}

/// Turns a silent camera into "leader not seen": once no frame has been accepted
/// for `timeout_ns`, [`StaleWatch::poll`] gives an empty detection, and again
/// every `timeout_ns` while the silence lasts (docs/protocols.md §3.6: silence
/// means "pipeline dead", not "nobody there"; §5 item 3: staleness is a published state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StaleWatch {
    timeout_ns: u64,
    last_frame_ns: u64,
    next_report_ns: u64,
    stale: bool,
}

/// What [`StaleWatch::poll`] says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Staleness {
    /// The camera delivers.
    Fresh,
    /// The camera just went stale: publish this empty detection, log once.
    WentStale(LeaderDetection),
    /// Still stale: publish this empty detection.
    StillStale(LeaderDetection),
    /// Stale, and not yet time for the next empty detection.
    Quiet,
}

impl StaleWatch {
    /// Starts counting at `now_ns` (a camera that never sends goes stale after
    /// one timeout).
    pub fn new(timeout_ns: u64, now_ns: u64) -> StaleWatch {
        StaleWatch {
            timeout_ns,
            last_frame_ns: now_ns,
            next_report_ns: now_ns.saturating_add(timeout_ns),
            stale: false,
        }
    }

    /// A frame from a working camera was accepted at `now_ns`. True if the
    /// camera was stale until now (log its return).
    pub fn frame(&mut self, now_ns: u64) -> bool {
        self.last_frame_ns = now_ns;
        self.next_report_ns = now_ns.saturating_add(self.timeout_ns);
        core::mem::replace(&mut self.stale, false)
    }

    pub fn is_stale(&self) -> bool {
        self.stale
    }

    /// The next time `poll` has something to say (the node sleeps until then).
    pub fn due_ns(&self) -> u64 {
        self.next_report_ns
    }

    pub fn poll(&mut self, now_ns: u64) -> Staleness {
        if now_ns < self.next_report_ns {
            return if self.stale {
                Staleness::Quiet
            } else {
                Staleness::Fresh
            };
        }
        self.next_report_ns = now_ns.saturating_add(self.timeout_ns);
        let detection = empty(Header::new(now_ns));
        if core::mem::replace(&mut self.stale, true) {
            Staleness::StillStale(detection)
        } else {
            Staleness::WentStale(detection)
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::datagram::{MAX_LEN, encode};

    const MS: u64 = 1_000_000;
    /// The camera host's clock is far from the stack's (realtime vs monotonic).
    const CAMERA_EPOCH: u64 = 1_700_000_000_000_000_000;

    fn config() -> AdapterConfig {
        AdapterConfig {
            // Off-centre and rotated: 0.3 m ahead, 0.15 m right, turned 25° left.
            mount: Pose2::new(0.3, -0.15, 25f64.to_radians()),
            range_min_m: 0.5,
            range_max_m: 6.0,
            hfov_rad: 90f64.to_radians(),
            min_confidence: 50,
            label: None,
            leader_id: None,
            max_frame_age_ns: 200 * MS,
            max_detection_age_ms: 100,
            reassociation_radius_m: 0.5,
            max_relative_speed_mps: 1.5,
            leader_timeout_ns: 1000 * MS,
        }
    }

    /// A camera whose frames reach the adapter `latency` after the image, stack
    /// time `now` ms.
    struct Camera {
        seq: u32,
    }

    impl Camera {
        fn frame(&mut self, now_ms: u64, objects: &[Object]) -> Frame {
            self.seq += 1;
            let t = CAMERA_EPOCH + now_ms * MS;
            let mut f = Frame::new(self.seq, t - 30 * MS, t);
            for o in objects {
                f.push(*o).unwrap();
            }
            f
        }
    }

    fn bytes(f: &Frame) -> Vec<u8> {
        let mut buf = [0u8; MAX_LEN];
        let n = encode(f, &mut buf);
        buf[..n].to_vec()
    }

    fn feed(a: &mut Adapter, f: &Frame, now_ms: u64) -> Result<Accepted, Rejection> {
        a.on_datagram(&bytes(f), now_ms * MS + 5_000 * MS)
    }

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b}");
    }

    #[test]
    fn range_bearing_and_heading_match_an_independent_world_frame_computation() {
        // The follower somewhere in the world; the camera on it; the leader
        // somewhere in front. What the camera sees is the leader in the camera
        // frame, computed here with plain trigonometry in world coordinates; the
        // expected measurement of eq. (5.3) comes from the same world poses,
        // without the mount: ρ = ‖p_l − p_f‖, α = bearing of p_l from the
        // follower minus θ_f, ᶠθ_l = θ_l − θ_f.
        let cfg = config();
        let (fx, fy, ft) = (1.0_f64, -2.0_f64, 40f64.to_radians());
        let (mx, my, mt) = (cfg.mount.x, cfg.mount.y, cfg.mount.theta);
        let cx = fx + mx * ft.cos() - my * ft.sin();
        let cy = fy + mx * ft.sin() + my * ft.cos();
        let ct = ft + mt;
        let wrap = |a: f64| {
            (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
        };
        let mut a = Adapter::new(cfg);
        let mut cam = Camera { seq: 0 };
        let leaders = [
            (fx + 2.0, fy + 2.5, 10f64.to_radians()),
            (fx + 0.5, fy + 3.9, -170f64.to_radians()),
            (fx + 3.0, fy + 2.0, 100f64.to_radians()),
        ];
        for (k, &(lx, ly, lt)) in leaders.iter().enumerate() {
            let (dx, dy) = (lx - cx, ly - cy);
            let seen = [
                (dx * ct.cos() + dy * ct.sin()) as f32,
                (-dx * ct.sin() + dy * ct.cos()) as f32,
                0.4,
            ];
            let mut o = Object::at(1, seen);
            o.yaw_rad = Some(wrap(lt - ct) as f32);
            // Each frame a new leader identity: no association across them.
            let now = k as u64 * 2000;
            let d = feed(&mut a, &cam.frame(now, &[o]), now).unwrap().detection;
            let (ex, ey) = (lx - fx, ly - fy);
            close(d.range_m().unwrap(), ex.hypot(ey), 1e-5);
            close(d.bearing_rad().unwrap(), wrap(ey.atan2(ex) - ft), 1e-5);
            close(d.relative_heading_rad().unwrap(), wrap(lt - ft), 1e-5);
            close(f64::from(d.confidence()), 1.0, 0.0);
        }
    }

    #[test]
    fn a_hand_computed_case_through_a_sideways_camera() {
        // Camera 0.3 m ahead, 0.15 m right, looking left (90°): an object 2 m
        // straight ahead of the camera is at (0.3, 1.85) on the body.
        let mut cfg = config();
        cfg.mount = Pose2::new(0.3, -0.15, std::f64::consts::FRAC_PI_2);
        let mut a = Adapter::new(cfg);
        let mut o = Object::at(4, [2.0, 0.0, 0.3]);
        o.yaw_rad = None;
        o.confidence = 75;
        let d = feed(&mut a, &Camera { seq: 0 }.frame(0, &[o]), 0)
            .unwrap()
            .detection;
        close(d.range_m().unwrap(), 0.3f64.hypot(1.85), 1e-6);
        close(d.bearing_rad().unwrap(), 1.85f64.atan2(0.3), 1e-6);
        assert_eq!(d.relative_heading_rad(), None, "no yaw, no heading");
        close(f64::from(d.confidence()), 0.75, 1e-6);
    }

    #[test]
    fn the_stamp_is_the_frame_time_on_the_stack_clock() {
        let mut a = Adapter::new(config());
        let now = 5_000 * MS;
        // Image at t, sent 30 ms later (Camera::frame), received at `now`.
        let d = feed(&mut a, &Camera { seq: 0 }.frame(0, &[]), 0).unwrap();
        assert_eq!(d.detection.header.stamp_ns, now - 30 * MS);
        assert!(!d.detection.has_position());
    }

    #[test]
    fn gates_range_field_of_view_confidence_label_and_predictions() {
        let mut cfg = config();
        cfg.label = Some(7);
        let mut a = Adapter::new(cfg);
        let mut cam = Camera { seq: 0 };
        let ok = |p: [f32; 3]| {
            let mut o = Object::at(1, p);
            o.label = 7;
            o
        };
        let half = (45f64 - 0.5).to_radians();
        let out = 46f64.to_radians();
        let inside = ok([(3.0 * half.cos()) as f32, (3.0 * half.sin()) as f32, 0.0]);
        let mut rejected = vec![
            ok([0.45, 0.0, 0.0]),                                           // too near
            ok([6.1, 0.0, 0.0]),                                            // too far
            ok([(3.0 * out.cos()) as f32, -(3.0 * out.sin()) as f32, 0.0]), // outside the fov
        ];
        let mut low = ok([2.0, 0.0, 0.0]);
        low.confidence = 49;
        let mut other = ok([2.0, 0.0, 0.0]);
        other.label = 1;
        let mut searching = ok([2.0, 0.0, 0.0]);
        searching.state = TrackingState::Searching;
        let mut terminate = ok([2.0, 0.0, 0.0]);
        terminate.state = TrackingState::Terminate;
        let mut predicted = ok([2.0, 0.0, 0.0]);
        predicted.age_ms = Some(101);
        rejected.extend([low, other, searching, terminate, predicted]);
        for (k, o) in rejected.iter().enumerate() {
            // Far apart in time, so no frame re-associates with an earlier one.
            let now = k as u64 * 2000;
            let d = feed(&mut a, &cam.frame(now, &[*o]), now).unwrap().detection;
            assert!(!d.has_position(), "object {k} {o:?} passed the gates");
        }
        let now = 100_000;
        let d = feed(&mut a, &cam.frame(now, &[inside]), now)
            .unwrap()
            .detection;
        assert!(d.has_position());
        // Accepted frames, all of them; only the last saw the leader.
        assert_eq!(a.counters().accepted, rejected.len() as u64 + 1);
        assert_eq!(a.counters().leader_seen, 1);
        assert_eq!(a.counters().rejected_total(), 0);
        // Untracked (state OFF, id unusable) and age-unknown objects are detections.
        let mut off = ok([2.0, 0.0, 0.0]);
        off.state = TrackingState::Off;
        off.age_ms = None;
        let later = now + 2000;
        let d = feed(&mut a, &cam.frame(later, &[off]), later).unwrap();
        assert!(d.detection.has_position());
    }

    #[test]
    fn every_kind_of_bad_datagram_is_refused_and_counted_by_reason() {
        let mut a = Adapter::new(config());
        let mut cam = Camera { seq: 0 };
        let leader = Object::at(1, [2.0, 0.1, 0.0]);
        let good = cam.frame(0, &[leader]);
        assert!(feed(&mut a, &good, 0).is_ok());
        let base = bytes(&cam.frame(33, &[leader]));
        let reseal = |mut b: Vec<u8>| {
            let body = b.len() - 4;
            let crc = crate::datagram::crc32(&b[..body]);
            b[body..].copy_from_slice(&crc.to_le_bytes());
            b
        };
        let now = 5_000 * MS + 33 * MS;
        let mut nan = base.clone();
        nan[28 + 8..28 + 12].copy_from_slice(&f32::NAN.to_le_bytes());
        let mut far = base.clone();
        far[28 + 8..28 + 12].copy_from_slice(&500f32.to_le_bytes());
        let mut version = base.clone();
        version[3] = 9;
        let mut flipped = base.clone();
        flipped[40] ^= 1;
        let cases: Vec<(Vec<u8>, Reason)> = vec![
            (vec![0u8; MAX_LEN + 1], Reason::Oversized),
            (vec![0u8; 65_507], Reason::Oversized),
            (base[..10].to_vec(), Reason::Malformed),
            (b"{\"v\":1,\"seq\":3}".to_vec(), Reason::Malformed),
            (Vec::new(), Reason::Malformed),
            (flipped, Reason::BadChecksum),
            (reseal(version), Reason::UnsupportedVersion),
            (reseal(nan), Reason::NonFinite),
            (reseal(far), Reason::OutOfRange),
            (bytes(&good), Reason::Duplicate),
        ];
        for (k, (b, reason)) in cases.iter().enumerate() {
            let r = a.on_datagram(b, now).unwrap_err();
            assert_eq!(r.reason(), *reason, "case {k}: {r}");
        }
        // Frame 3 arrives, then the delayed frame 2: reordered.
        let f2 = cam.frame(33, &[leader]);
        let f3 = cam.frame(66, &[leader]);
        assert!(feed(&mut a, &f3, 66).is_ok());
        assert_eq!(
            feed(&mut a, &f2, 66).unwrap_err().reason(),
            Reason::Reordered
        );
        // An image that took 250 ms to be sent.
        let mut slow = cam.frame(100, &[leader]);
        slow.frame_time_ns = slow.send_time_ns - 250 * MS;
        assert_eq!(
            feed(&mut a, &slow, 100).unwrap_err().reason(),
            Reason::Stale
        );
        // Sent promptly, but arriving 300 ms late (stuck in a queue).
        let late = cam.frame(133, &[leader]);
        assert_eq!(
            feed(&mut a, &late, 433).unwrap_err().reason(),
            Reason::Stale
        );
        let c = *a.counters();
        for reason in Reason::ALL {
            let expected = cases.iter().filter(|(_, r)| *r == reason).count() as u64
                + u64::from(matches!(reason, Reason::Reordered))
                + 2 * u64::from(matches!(reason, Reason::Stale));
            assert_eq!(c.rejected(reason), expected, "{}", reason.name());
        }
        // A late image is not a stepped camera clock: its send time did not go back.
        assert_eq!(c.clock_steps, 0);
        // None of it disturbed the adapter: the next frame is a detection.
        let next = cam.frame(166, &[leader]);
        assert!(feed(&mut a, &next, 166).unwrap().detection.has_position());
        assert_eq!(c.accepted, 2);
    }

    #[test]
    fn a_restarted_sender_and_a_stepped_camera_clock_are_followed_not_refused() {
        let mut a = Adapter::new(config());
        let leader = Object::at(1, [2.0, 0.0, 0.0]);
        let mut cam = Camera { seq: 100 };
        assert!(feed(&mut a, &cam.frame(0, &[leader]), 0).is_ok());
        // The sender restarts: its sequence begins again, its clock runs on.
        let mut restarted = Camera { seq: 0 };
        let r = feed(&mut a, &restarted.frame(500, &[leader]), 500).unwrap();
        assert!(matches!(
            r.event,
            Some(Event::SenderRestarted {
                seq: 1,
                previous: 101
            })
        ));
        // The camera host's clock is stepped back 10 s (NTP): the sequence
        // orders the frames, the clock mapping starts again.
        let mut f = restarted.frame(533, &[leader]);
        f.frame_time_ns -= 10_000 * MS;
        f.send_time_ns -= 10_000 * MS;
        let r = feed(&mut a, &f, 533).unwrap();
        assert!(matches!(r.event, Some(Event::CameraClockStepped { .. })));
        assert!(r.detection.has_position());
        assert_eq!(r.detection.header.stamp_ns, 5_533 * MS - 30 * MS);
        // A lost frame is counted, not refused.
        restarted.seq += 2;
        let mut g = restarted.frame(633, &[leader]);
        g.frame_time_ns -= 10_000 * MS;
        g.send_time_ns -= 10_000 * MS;
        let r = feed(&mut a, &g, 633).unwrap();
        assert_eq!(r.event, Some(Event::FramesMissed { lost: 2 }));
        let c = a.counters();
        assert_eq!(
            (c.sender_restarts, c.clock_steps, c.frames_missed),
            (1, 1, 2)
        );
        assert_eq!(c.rejected_total(), 0);
    }

    #[test]
    fn the_leader_is_reassociated_by_position_when_its_sdk_id_changes() {
        let mut a = Adapter::new(config());
        let mut cam = Camera { seq: 0 };
        let distractor = Object::at(8, [3.0, -1.2, 0.0]);
        // The nearest candidate becomes the leader: id 3 at 2 m.
        let mut d = None;
        for k in 0..5u64 {
            let leader = Object::at(3, [2.0 + 0.02 * k as f32, 0.3, 0.0]);
            d = Some(feed(&mut a, &cam.frame(33 * k, &[distractor, leader]), 33 * k).unwrap());
        }
        assert_eq!(a.leader_id(), Some(3));
        let before = d.unwrap().detection;
        // The SDK renumbers the leader (docs/protocols.md §4.3 #3) and lists it
        // first: the adapter stays on the same body, not on the nearer-by-id or
        // first-listed object.
        let renamed = Object::at(11, [2.1, 0.31, 0.0]);
        let r = feed(&mut a, &cam.frame(165, &[renamed, distractor]), 165).unwrap();
        assert!(matches!(
            r.event,
            Some(Event::Reassociated {
                from: 3,
                to: 11,
                ..
            })
        ));
        assert_eq!(a.leader_id(), Some(11));
        assert_eq!(a.counters().reassociations, 1);
        let moved = r.detection.range_m().unwrap() - before.range_m().unwrap();
        assert!(moved.abs() < 0.05, "jumped {moved} m");
        // The distractor keeps id 8; it is never taken for the leader while the
        // leader is in view, in any order.
        let r = feed(
            &mut a,
            &cam.frame(198, &[distractor, Object::at(11, [2.12, 0.31, 0.0])]),
            198,
        )
        .unwrap();
        close(
            r.detection.range_m().unwrap(),
            {
                let p = config().mount.transform_point([2.12, 0.31]);
                p[0].hypot(p[1])
            },
            1e-5,
        );
        // The leader vanishes; only the distractor, 1.7 m away, remains: not seen,
        // and no re-association to it.
        let r = feed(&mut a, &cam.frame(231, &[distractor]), 231).unwrap();
        assert!(!r.detection.has_position());
        assert_eq!(a.counters().reassociations, 1);
        // After the leader timeout the identity is forgotten and the nearest
        // candidate is the leader again.
        let r = feed(&mut a, &cam.frame(1500, &[distractor]), 1500).unwrap();
        assert!(matches!(r.event, Some(Event::LeaderForgotten { id: 11 })));
        assert!(r.detection.has_position());
        assert_eq!(a.leader_id(), Some(8));
    }

    #[test]
    fn a_configured_leader_id_is_followed_even_when_another_object_is_nearer() {
        let mut cfg = config();
        cfg.leader_id = Some(5);
        let mut a = Adapter::new(cfg);
        let near = Object::at(2, [1.0, 0.0, 0.0]);
        let far = Object::at(5, [4.0, 0.0, 0.0]);
        let d = feed(&mut a, &Camera { seq: 0 }.frame(0, &[near, far]), 0)
            .unwrap()
            .detection;
        let p = config().mount.transform_point([4.0, 0.0]);
        close(d.range_m().unwrap(), p[0].hypot(p[1]), 1e-5);
    }

    #[test]
    fn a_grab_error_heartbeat_is_an_empty_detection_from_a_camera_that_is_not_ok() {
        let mut a = Adapter::new(config());
        let mut f = Camera { seq: 0 }.frame(0, &[]);
        f.grab_error = true;
        let r = feed(&mut a, &f, 0).unwrap();
        assert!(!r.camera_ok && !r.detection.has_position());
        assert_eq!(a.counters().grab_errors, 1);
    }

    #[test]
    fn a_silent_camera_goes_stale_reports_every_timeout_and_recovers() {
        let mut w = StaleWatch::new(250 * MS, 0);
        assert_eq!(w.poll(249 * MS), Staleness::Fresh);
        let Staleness::WentStale(d) = w.poll(250 * MS) else {
            panic!("not stale after the timeout")
        };
        assert!(!d.has_position() && d.header.stamp_ns == 250 * MS);
        assert_eq!(w.poll(400 * MS), Staleness::Quiet);
        assert!(matches!(w.poll(500 * MS), Staleness::StillStale(_)));
        assert!(w.is_stale());
        assert!(w.frame(510 * MS), "the return is reported");
        assert_eq!(w.poll(759 * MS), Staleness::Fresh);
        assert!(!w.frame(700 * MS));
    }
}
