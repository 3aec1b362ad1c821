//! `echelon report RUN.mcap`: the numbers of docs/algorithms.md §6 from a recording —
//! formation error against the leader's *true* past path (chapter 5), or of the
//! leader's true position in the follower's frame against ρ_d, α_d (chapter 4
//! `leader_follower`), distances to
//! obstacles and robots, input bounds, leader losses, estimator error — as a
//! table or JSON, and the thesis's figures as SVG.
//!
//! It reads the recorder's raw channels (each message's bytes, named by its
//! type) and the manifest stored in the recording's metadata, through the
//! checking reader of `recorder::readback`, and never claims more than the
//! file holds:
//!
//! - a run is all its segments (`run.mcap`, `run.1.mcap`, … written by a
//!   restarted recorder), read as one; the stretches no segment holds are
//!   `gaps` (`from_s`, `to_s`: the last ground truth recorded before and the
//!   first after, on the report's time axis; nothing stamped strictly between
//!   is in the recording);
//! - `lost`: ground truths published and not recorded inside a segment (their
//!   sequence numbers jump: the recorder could not keep up), each stretch
//!   with how many;
//! - `truncated`: the run's end is missing (its last segment was cut short,
//!   as by a SIGKILL, or is damaged); what is there is reported;
//! - `damage`: a segment could not be read to its end (a bad CRC, chunks out
//!   of order or not as the summary's index lists them, log times going
//!   backwards, …), with the file and the byte; the metrics cover what was
//!   read before it, and the report is given even when that is nothing;
//! - `trailing_bytes`: bytes after a segment's end magic, not part of the
//!   recording and ignored (the recording itself is whole).
//!
//! Only a file that cannot be read, is not MCAP, or holds no message and no
//! damage is an error.

pub mod svg;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use interfaces::geometry::{Pose2, angle_diff};
use interfaces::msg::{
    BaseCommand, ControlStatus, FormationReference, GroundTruth, LeaderDetection, Message, Region,
    RelativePoseEstimate, StopReason,
};
use serde::Serialize;

use crate::manifest::Manifest;

/// What a recording holds that the report uses.
#[derive(Default)]
pub struct Recording {
    pub manifest: Option<Manifest>,
    pub manifest_problem: Option<String>,
    /// The run's end is missing: its last segment stops early.
    pub truncated: bool,
    /// Why a segment could not be read to its end (a damaged chunk, chunks
    /// out of order, …): the file and byte; everything before it is reported.
    pub damage: Option<String>,
    /// Bytes after the end of the segments' recordings, ignored.
    pub trailing_bytes: u64,
    /// How each segment of the run was read.
    pub segments: Vec<SegmentRead>,
    /// Stretches of the run no segment holds (ns): the ground truth's newest
    /// stamp before each and oldest after it (log times where the truth is
    /// not recorded on both sides).
    pub gaps_ns: Vec<(u64, u64)>,
    /// The first file read is this segment of its run (its earlier ones
    /// were not read), when above 0.
    pub first_segment: u32,
    pub truths: Vec<GroundTruth>,
    pub commands: BTreeMap<String, Vec<BaseCommand>>,
    /// Each controller's `{r}/control_status`, by robot.
    pub statuses: BTreeMap<String, Vec<ControlStatus>>,
    pub detections: BTreeMap<String, Vec<LeaderDetection>>,
    pub estimates: BTreeMap<String, Vec<RelativePoseEstimate>>,
    /// `fleet/reference` (chapter 3's virtual leader).
    pub formation_references: Vec<FormationReference>,
    pub messages: usize,
}

use recorder::read_raw as decode;

/// One file of a recorded run, as it was read.
#[derive(Debug, Clone)]
pub struct SegmentRead {
    pub path: PathBuf,
    pub messages: u64,
    /// Log times of its first and last message (ns).
    pub log_times: Option<(u64, u64)>,
    pub ended: SegmentEnded,
}

/// How a segment ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SegmentEnded {
    /// Its recorder finished it.
    Finished,
    /// Its recorder was stopped mid-file (a crash, SIGKILL).
    CutShort,
    Damaged,
}

impl Recording {
    /// The part of the recording from `from_s` to `to_s` of its time (seconds
    /// after its first ground truth): to judge a stretch of a run, such as the
    /// recovery after a fault. The manifest comes along.
    pub fn window(&self, from_s: f64, to_s: f64) -> Recording {
        let t0 = self.truths.first().map_or(0, |t| t.header.stamp_ns);
        let inside = |stamp: u64| {
            let t = stamp.saturating_sub(t0) as f64 * 1e-9;
            t >= from_s && t <= to_s
        };
        fn keep<T: Copy>(
            map: &BTreeMap<String, Vec<T>>,
            inside: &dyn Fn(&T) -> bool,
        ) -> BTreeMap<String, Vec<T>> {
            map.iter()
                .map(|(k, v)| (k.clone(), v.iter().copied().filter(|m| inside(m)).collect()))
                .collect()
        }
        Recording {
            manifest: self.manifest.clone(),
            manifest_problem: self.manifest_problem.clone(),
            truncated: self.truncated,
            damage: self.damage.clone(),
            trailing_bytes: self.trailing_bytes,
            segments: self.segments.clone(),
            gaps_ns: self.gaps_ns.clone(),
            first_segment: self.first_segment,
            truths: self
                .truths
                .iter()
                .filter(|t| inside(t.header.stamp_ns))
                .copied()
                .collect(),
            commands: keep(&self.commands, &|m| inside(m.header.stamp_ns)),
            statuses: keep(&self.statuses, &|m| inside(m.header.stamp_ns)),
            detections: keep(&self.detections, &|m| inside(m.header.stamp_ns)),
            estimates: keep(&self.estimates, &|m| inside(m.header.stamp_ns)),
            formation_references: self
                .formation_references
                .iter()
                .filter(|m| inside(m.header.stamp_ns))
                .copied()
                .collect(),
            messages: self.messages,
        }
    }
}

/// Reads the run recorded at `path`: `path` and the later segments beside it
/// (see the module docs). Errors only if a file cannot be read, the first is
/// not MCAP at all, or the run holds neither a message nor damage.
pub fn read(path: &Path) -> Result<Recording> {
    let mut rec = Recording::default();
    // The topic the ground truth is recorded on: the report's time axis.
    let mut truth_topic: Option<String> = None;
    let run = recorder::read_run(path, |channels, record| {
        if truth_topic.is_none()
            && let mcap::records::Record::Message { header, .. } = &record
            && let Some(channel) = channels.get(header.channel_id)
            && channel.schema == GroundTruth::TYPE_NAME
        {
            truth_topic = Some(channel.topic.clone());
        }
        take(&mut rec, channels, record);
        Ok::<_, std::convert::Infallible>(())
    })?;
    rec.segments = run
        .segments
        .iter()
        .map(|segment| SegmentRead {
            path: PathBuf::from(&segment.name),
            messages: segment.end.messages,
            log_times: segment.end.log_times,
            ended: match &segment.end.stop {
                None => SegmentEnded::Finished,
                Some(stop) if stop.cut_short => SegmentEnded::CutShort,
                Some(_) => SegmentEnded::Damaged,
            },
        })
        .collect();
    rec.truncated = run.truncated();
    rec.damage = run
        .damage()
        .map(|(segment, stop)| format!("{}: {stop}", segment.name));
    rec.trailing_bytes = run.trailing_bytes();
    // On the report's time axis, the ground truth's stamps (log times lag
    // them, by however long the recorder took: see `recorder::Gap`).
    rec.gaps_ns = run
        .gaps
        .iter()
        .map(|g| {
            truth_topic
                .as_deref()
                .and_then(|truth| g.stamps_of(truth))
                .unwrap_or((g.from_ns, g.to_ns))
        })
        .collect();
    rec.first_segment = run.first_segment.unwrap_or(0);
    if rec.messages == 0 && rec.damage.is_none() {
        bail!(
            "{} holds no messages{}",
            path.display(),
            if rec.truncated {
                " (it was cut short)"
            } else {
                ""
            }
        );
    }
    Ok(rec)
}

/// Keeps what the report uses of one record.
fn take(rec: &mut Recording, channels: &recorder::Channels, record: mcap::records::Record<'_>) {
    match record {
        mcap::records::Record::Metadata(meta) => {
            // Every segment carries the same manifest: the first one read is kept.
            if rec.manifest.is_some() || rec.manifest_problem.is_some() {
                return;
            }
            if let Some(text) = meta.metadata.get("manifest") {
                match crate::manifest::load_str(
                    Path::new("recorded manifest"),
                    text.clone(),
                    &[],
                    &crate::registry::kind_specs(),
                ) {
                    Ok(m) => rec.manifest = Some(m),
                    Err(e) => rec.manifest_problem = Some(e.to_string()),
                }
            }
        }
        mcap::records::Record::Message { header, data } => {
            let Some(recorder::RecordedChannel { topic, schema, .. }) =
                channels.get(header.channel_id)
            else {
                return;
            };
            rec.messages += 1;
            let robot = topic
                .rsplit_once('/')
                .map(|(r, _)| r.trim_start_matches('/').to_owned());
            match schema.as_str() {
                GroundTruth::TYPE_NAME => rec.truths.extend(decode::<GroundTruth>(&data)),
                FormationReference::TYPE_NAME => {
                    rec.formation_references
                        .extend(decode::<FormationReference>(&data))
                }
                BaseCommand::TYPE_NAME => {
                    if let (Some(robot), Some(m)) = (robot, decode::<BaseCommand>(&data)) {
                        rec.commands.entry(robot).or_default().push(m);
                    }
                }
                ControlStatus::TYPE_NAME => {
                    if let (Some(robot), Some(m)) = (robot, decode::<ControlStatus>(&data)) {
                        rec.statuses.entry(robot).or_default().push(m);
                    }
                }
                LeaderDetection::TYPE_NAME => {
                    if let (Some(robot), Some(m)) = (robot, decode::<LeaderDetection>(&data)) {
                        rec.detections.entry(robot).or_default().push(m);
                    }
                }
                RelativePoseEstimate::TYPE_NAME => {
                    if let (Some(robot), Some(m)) = (robot, decode::<RelativePoseEstimate>(&data)) {
                        rec.estimates.entry(robot).or_default().push(m);
                    }
                }
                _ => {}
            }
        }
        _ => {}
    }
}

/// p50 / p95 / max of a sample.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Spread {
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

impl Spread {
    fn of(values: &[f64]) -> Option<Spread> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[(((v.len() - 1) as f64) * q).round() as usize];
        Some(Spread {
            p50: at(0.5),
            p95: at(0.95),
            max: at(1.0),
        })
    }
}

/// The report of one robot.
#[derive(Debug, Clone, Serialize, Default)]
pub struct RobotReport {
    pub collisions: usize,
    pub min_obstacle_distance_m: Option<f64>,
    pub min_robot_distance_m: Option<f64>,
    pub max_abs_v: Option<f64>,
    pub max_abs_omega: Option<f64>,
    pub formation_error_m: Option<Spread>,
    pub formation_error_free_m: Option<Spread>,
    /// Share of free-space samples after convergence within 0.2 m.
    pub formation_within_0_2m_free: Option<f64>,
    pub convergence_time_s: Option<f64>,
    pub leader_loss_events: Option<usize>,
    pub max_reacquire_s: Option<f64>,
    pub estimator_rmse_m: Option<f64>,
    /// Σ_k ‖u_k − u_{k−1}‖ with u = (v, l ω) of the commands (l of the
    /// virtual-structure controller, else 1 m): the chattering measure of the
    /// Fig. 3.7 ablation (docs/algorithms.md §3), m/s.
    pub input_total_variation: Option<f64>,
    /// How long its controller commanded a stop, s (from its control
    /// status; `None` without one), and for which reasons
    /// (`input_deadline_missed`, `infeasible`, `laser_blind`, …).
    pub time_stopped_s: Option<f64>,
    pub stopped_by: BTreeMap<String, f64>,
    /// Stretches of at least [`STALL_MIN_S`] with the formation error above
    /// [`STALL_ERROR_M`] and no progress toward the slot (the error not
    /// [`STALL_PROGRESS_M`] below where the stretch began); `None` for a
    /// robot without a formation error.
    pub stalls: Option<Vec<StallReport>>,
}

/// One stall of a robot: when, and where it began (world frame, m).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct StallReport {
    pub from_s: f64,
    pub to_s: f64,
    pub at: [f64; 2],
}

/// A stall lasts at least this long, s.
pub const STALL_MIN_S: f64 = 3.0;
/// ... with the formation error above this, m.
pub const STALL_ERROR_M: f64 = 0.5;
/// ... and never this much below the error it began with, m.
pub const STALL_PROGRESS_M: f64 = 0.1;

/// The stalls of robot `i` from its formation-error samples (see
/// [`RobotReport::stalls`]).
fn stalls(
    rec: &Recording,
    i: usize,
    samples: &[(f64, f64, bool)],
    time: &dyn Fn(u64) -> f64,
) -> Vec<StallReport> {
    // Where the robot was at each sample's time (the samples are a subset of
    // the truths, in order, at the same times).
    let mut positions = rec.truths.iter().filter_map(|t| {
        t.robot(i)
            .map(|m| (time(t.header.stamp_ns), [m.pose.x, m.pose.y]))
    });
    let mut out = Vec::new();
    // The open stretch: (start time, error then, where).
    let mut open: Option<(f64, f64, [f64; 2])> = None;
    let mut last_t = 0.0;
    let mut close = |open: &mut Option<(f64, f64, [f64; 2])>, to_s: f64| {
        if let Some((from_s, _, at)) = open.take()
            && to_s - from_s >= STALL_MIN_S
        {
            out.push(StallReport { from_s, to_s, at });
        }
    };
    for &(t, e, _) in samples {
        let at = positions
            .by_ref()
            .find(|(pt, _)| *pt >= t)
            .map_or([f64::NAN; 2], |(_, p)| p);
        match open {
            _ if e <= STALL_ERROR_M => close(&mut open, last_t),
            Some((_, e0, _)) if e < e0 - STALL_PROGRESS_M => {
                close(&mut open, last_t);
                open = Some((t, e, at));
            }
            None => open = Some((t, e, at)),
            Some(_) => {}
        }
        last_t = t;
    }
    close(&mut open, last_t);
    out
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub scenario: String,
    pub duration_s: f64,
    /// The run's end is missing from the recording (its last segment stops
    /// early, cut short or damaged): the metrics cover what is there.
    pub truncated: bool,
    /// Why a segment could not be read to its end (file, byte, what): the
    /// metrics cover the part before the damage.
    pub damage: Option<String>,
    /// Bytes after the end of the recording, not part of it (ignored).
    pub trailing_bytes: u64,
    /// Stretches of the run that no segment holds (a restarted recorder).
    pub gaps: Vec<GapReport>,
    /// Stretches inside a segment where the recorder lost ground truths.
    pub lost: Vec<LossReport>,
    /// The files of the run, in order.
    pub segments: Vec<SegmentReport>,
    /// The smallest λ₂ of the communication graph {(i, j): d_ij ≤ R} over the run
    /// (chapter 3, with R of its virtual-structure controllers).
    pub lambda2_min: Option<f64>,
    pub robots: BTreeMap<String, RobotReport>,
    /// What could not be computed, and why.
    pub missing: Vec<String>,
}

/// A stretch of the run the recording lacks, on the report's time axis:
/// `from_s` is the last time recorded before it, `to_s` the first after it;
/// nothing strictly between the two was recorded.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct GapReport {
    pub from_s: f64,
    pub to_s: f64,
}

/// Ground truths published and not recorded inside a segment (their sequence
/// numbers jump): the recorder could not keep up and its queue overflowed (in
/// real time it runs at idle priority, so a saturated CPU starves it first).
/// `from_s` and `to_s` are the truths recorded either side, `messages` how
/// many are missing between them.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct LossReport {
    pub from_s: f64,
    pub to_s: f64,
    pub messages: u64,
}

/// One file of the run.
#[derive(Debug, Clone, Serialize)]
pub struct SegmentReport {
    pub path: String,
    pub messages: u64,
    /// Its first and last log time on the report's time axis.
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    pub ended: SegmentEnded,
}

/// A formation slot: arc length behind the leader along its path, and offset to its left.
#[derive(Debug, Clone, Copy)]
pub struct Slot {
    pub along_m: f64,
    pub left_m: f64,
}

/// The follower slots of the manifest: from each follower's `reference`
/// process (`slot_along_m`, `slot_left_m`).
fn slots(manifest: &Manifest) -> BTreeMap<String, Slot> {
    let mut out = BTreeMap::new();
    for p in &manifest.processes {
        if p.kind != "reference" {
            continue;
        }
        let get = |k: &str| {
            p.params
                .get(k)
                .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        };
        if let (Some(robot), Some(along_m), Some(left_m)) =
            (&p.robot, get("slot_along_m"), get("slot_left_m"))
        {
            out.insert(robot.clone(), Slot { along_m, left_m });
        }
    }
    out
}

/// The point `slot` of the leader's true path `path` (oldest first) as it is
/// at its last sample: `along_m` of arc back from the newest pose, `left_m` to
/// the left of the path's heading there. `None` while the path is shorter.
/// Also returns the heading change of the path between that point and the
/// leader (how much the formation is bent there).
pub fn slot_on_path(path: &[Pose2], slot: Slot) -> Option<([f64; 2], f64)> {
    let newest = *path.last()?;
    let mut walked = 0.0;
    for w in path.windows(2).rev() {
        let (a, b) = (w[0], w[1]);
        let step = (b.x - a.x).hypot(b.y - a.y);
        if walked + step >= slot.along_m && step > 0.0 {
            let f = (slot.along_m - walked) / step;
            let (x, y) = (b.x + (a.x - b.x) * f, b.y + (a.y - b.y) * f);
            let heading = (b.y - a.y).atan2(b.x - a.x);
            let point = [
                x - slot.left_m * heading.sin(),
                y + slot.left_m * heading.cos(),
            ];
            let bend = angle_diff(newest.theta, heading).abs();
            return Some((point, bend));
        }
        walked += step;
    }
    None
}

/// The report of a recording.
pub fn analyse(rec: &Recording) -> Report {
    let mut missing = Vec::new();
    let names: Vec<String> = match &rec.manifest {
        Some(m) => m.robots.keys().cloned().collect(),
        None => {
            missing.push(format!(
                "no manifest in the recording's metadata{}: robots are numbered, no formation error",
                rec.manifest_problem.as_ref().map(|p| format!(" ({p})")).unwrap_or_default()
            ));
            (0..rec.truths.first().map_or(0, |t| t.len()))
                .map(|i| format!("robot{i}"))
                .collect()
        }
    };
    let scenario = rec
        .manifest
        .as_ref()
        .map_or_else(|| "unknown".to_owned(), |m| m.name.clone());
    let (t0, t1) = match (rec.truths.first(), rec.truths.last()) {
        (Some(a), Some(b)) => (a.header.stamp_ns, b.header.stamp_ns),
        _ => {
            missing.push("no sim/truth: no distances, collisions or formation error".to_owned());
            (0, 0)
        }
    };
    let time = |stamp: u64| stamp.saturating_sub(t0) as f64 * 1e-9;
    let scene = rec
        .manifest
        .as_ref()
        .and_then(|m| m.world.as_ref())
        .and_then(|w| match sim::world::load_world(w) {
            Ok(world) => Some(sim::scene::Scene::new(&world)),
            Err(e) => {
                missing.push(format!("world {}: {e}: no obstacle distances", w.display()));
                None
            }
        });
    let slots = rec.manifest.as_ref().map(slots).unwrap_or_default();
    let polar = rec.manifest.as_ref().map(polar_targets).unwrap_or_default();
    let leaders = leaders_of(rec.manifest.as_ref());
    let structure = rec.manifest.as_ref().and_then(virtual_structure);
    let l_m = structure.as_ref().map_or(1.0, |s| s.l_m);
    let lambda2_min = structure.as_ref().and_then(|s| {
        lambda2_series(rec, s.comm_range_m)
            .into_iter()
            .map(|x| x.1)
            .reduce(f64::min)
    });
    if structure.is_some() && rec.formation_references.is_empty() {
        missing.push("no fleet/reference recorded: no tracking error".to_owned());
    }

    let mut robots = BTreeMap::new();
    for (i, name) in names.iter().enumerate() {
        let mut r = RobotReport::default();
        let poses: Vec<(f64, Pose2, bool)> = rec
            .truths
            .iter()
            .filter_map(|t| {
                t.robot(i)
                    .map(|rt| (time(t.header.stamp_ns), rt.pose, rt.collided))
            })
            .collect();
        r.collisions = poses.windows(2).filter(|w| w[1].2 && !w[0].2).count()
            + usize::from(poses.first().is_some_and(|p| p.2));
        if let Some(scene) = &scene {
            r.min_obstacle_distance_m = poses
                .iter()
                .filter_map(|(_, p, _)| scene.clearance([p.x, p.y]).map(|(d, _)| d))
                .reduce(f64::min);
        }
        r.min_robot_distance_m = rec
            .truths
            .iter()
            .flat_map(|t| {
                let me = t.robot(i).map(|x| x.pose);
                (0..t.len()).filter(move |j| *j != i).filter_map(move |j| {
                    let (a, b) = (me?, t.robot(j)?.pose);
                    Some((a.x - b.x).hypot(a.y - b.y))
                })
            })
            .reduce(f64::min);
        if let Some(cmds) = rec.commands.get(name) {
            r.max_abs_v = cmds.iter().map(|c| c.v_mps.abs()).reduce(f64::max);
            r.max_abs_omega = cmds.iter().map(|c| c.omega_radps.abs()).reduce(f64::max);
            r.input_total_variation = Some(total_variation(cmds, l_m));
        }
        if let Some(slot) = structure.as_ref().and_then(|s| s.slots.get(name)) {
            let samples = tracking_samples(rec, scene.as_ref(), i, *slot, &time);
            formation(&mut r, &samples);
            r.stalls = Some(stalls(rec, i, &samples, &time));
        }
        if let Some(dets) = rec.detections.get(name) {
            let (events, longest) = losses(
                dets.iter()
                    .map(|d| (time(d.header.stamp_ns), d.has_position())),
            );
            r.leader_loss_events = Some(events);
            r.max_reacquire_s = Some(longest);
        }
        let leader_index = leaders
            .get(name)
            .and_then(|l| names.iter().position(|n| n == l));
        if let (Some(est), Some(li)) = (rec.estimates.get(name), leader_index) {
            let truth_at: BTreeMap<u64, &GroundTruth> =
                rec.truths.iter().map(|t| (t.header.stamp_ns, t)).collect();
            let errors: Vec<f64> = est
                .iter()
                .filter(|e| e.is_valid())
                .filter_map(|e| {
                    let t = truth_at.get(&e.header.stamp_ns)?;
                    let rel = t.robot(i)?.pose.between(&t.robot(li)?.pose);
                    Some((e.pose.x - rel.x).powi(2) + (e.pose.y - rel.y).powi(2))
                })
                .collect();
            if !errors.is_empty() {
                r.estimator_rmse_m =
                    Some((errors.iter().sum::<f64>() / errors.len() as f64).sqrt());
            }
        }
        let targets = (&slots, &polar);
        if let Some(samples) = leader_index
            .and_then(|li| error_samples(rec, scene.as_ref(), i, li, name, targets, &time))
        {
            formation(&mut r, &samples);
            r.stalls = Some(stalls(rec, i, &samples, &time));
        } else if leaders.contains_key(name) {
            missing.push(format!(
                "{name}: no `reference` process with slot_along_m/slot_left_m: no formation error"
            ));
        }
        if let Some(statuses) = rec.statuses.get(name) {
            let stopped = stopped_time(statuses);
            r.time_stopped_s = Some(stopped.values().fold(0.0, |a, b| a + b));
            r.stopped_by = stopped;
        }
        robots.insert(name.clone(), r);
    }
    let gaps: Vec<GapReport> = rec
        .gaps_ns
        .iter()
        .map(|&(from, to)| GapReport {
            from_s: time(from),
            to_s: time(to),
        })
        .collect();
    let lost: Vec<LossReport> = rec
        .truths
        .windows(2)
        .filter_map(|w| {
            let (a, b) = (&w[0].header, &w[1].header);
            // A restart of the simulator starts its numbers again: nothing
            // can be counted then.
            let jump = b.seq.checked_sub(a.seq).filter(|&j| j > 1)?;
            let between_segments = rec.gaps_ns.contains(&(a.stamp_ns, b.stamp_ns));
            (!between_segments).then(|| LossReport {
                from_s: time(a.stamp_ns),
                to_s: time(b.stamp_ns),
                messages: jump - 1,
            })
        })
        .collect();
    if !lost.is_empty() {
        missing.push(format!(
            "the recorder lost {} ground truth(s) in {} stretch(es) (it could not keep up): the metrics cover the recorded ones only",
            lost.iter().map(|l| l.messages).sum::<u64>(),
            lost.len()
        ));
    }
    if rec.first_segment > 0 {
        missing.push(format!(
            "the recording read is segment {} of its run (a restarted recorder's): the run's start is in its earlier segments",
            rec.first_segment
        ));
    }
    if !gaps.is_empty() {
        missing.push(format!(
            "the recording has {} gap(s) (a restarted recorder): the metrics cover the recorded stretches only",
            gaps.len()
        ));
    }
    let segments = rec
        .segments
        .iter()
        .map(|s| SegmentReport {
            path: s.path.display().to_string(),
            messages: s.messages,
            from_s: s.log_times.map(|(a, _)| time(a)),
            to_s: s.log_times.map(|(_, b)| time(b)),
            ended: s.ended,
        })
        .collect();
    Report {
        scenario,
        duration_s: time(t1),
        truncated: rec.truncated,
        damage: rec.damage.clone(),
        trailing_bytes: rec.trailing_bytes,
        gaps,
        lost,
        segments,
        lambda2_min,
        robots,
        missing,
    }
}

/// A status holds until the next one, for at most this long (a longer
/// silence is missing data, not a stop).
const STATUS_HOLD_MAX_NS: u64 = 500_000_000;

/// Seconds of stop per reason (its snake-case name), each status held until
/// the next (at most [`STATUS_HOLD_MAX_NS`]; the last one not at all).
fn stopped_time(statuses: &[ControlStatus]) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    for w in statuses.windows(2) {
        // The names the messages' JSON uses (`input_deadline_missed`, …).
        let reason = match w[0].stop_reason() {
            Some(StopReason::NotStopped) => continue,
            Some(reason) => serde_json::to_value(reason)
                .ok()
                .and_then(|v| v.as_str().map(str::to_owned))
                .unwrap_or_else(|| format!("{reason:?}")),
            None => "unknown".to_owned(),
        };
        let held = w[1]
            .header
            .stamp_ns
            .saturating_sub(w[0].header.stamp_ns)
            .min(STATUS_HOLD_MAX_NS);
        *out.entry(reason).or_insert(0.0) += held as f64 * 1e-9;
    }
    out
}

/// Robot `i`'s controller regions by stamp (Definition 3.3 / 5.2: where its
/// constraints stand), when its control status is recorded and its strategy
/// has regions; free space is then `Safe` (W = 1: outside every constraint's
/// dangerous and transition bands), whatever the geometry around it.
fn regions_of(rec: &Recording, i: usize) -> Option<BTreeMap<u64, Region>> {
    let name = rec.manifest.as_ref()?.robots.keys().nth(i)?;
    let regions: BTreeMap<u64, Region> = rec
        .statuses
        .get(name)?
        .iter()
        .filter_map(|s| Some((s.header.stamp_ns, s.region()?)))
        .filter(|(_, r)| *r != Region::NotApplicable)
        .collect();
    (!regions.is_empty()).then_some(regions)
}

/// In free space at `stamp`: by the controller's region when it has one for
/// that stamp, else by `geometric` (clearance from obstacles).
fn free_at(
    regions: Option<&BTreeMap<u64, Region>>,
    stamp: u64,
    geometric: impl FnOnce() -> bool,
) -> bool {
    match regions.and_then(|r| r.get(&stamp)) {
        Some(region) => *region == Region::Safe,
        None => geometric(),
    }
}

/// Robots farther than this from every obstacle, on a path bent less than
/// [`FREE_BEND_RAD`] between slot and leader, are in "free space" (docs/algorithms.md §6:
/// fluctuations are expected only near obstacles and turns).
pub const FREE_CLEARANCE_M: f64 = 1.2;
pub const FREE_BEND_RAD: f64 = 0.15;
/// A formation error below this for [`SETTLE_S`] counts as converged.
pub const CONVERGED_M: f64 = 0.2;
pub const SETTLE_S: f64 = 3.0;

/// Follower `i`'s formation error against the slot on leader `leader`'s true
/// past path, per truth sample: (time, error, in free space).
pub fn formation_samples(
    rec: &Recording,
    scene: Option<&sim::scene::Scene>,
    i: usize,
    leader: usize,
    slot: Slot,
    time: &dyn Fn(u64) -> f64,
) -> Vec<(f64, f64, bool)> {
    let mut path: Vec<Pose2> = Vec::with_capacity(rec.truths.len());
    let mut samples = Vec::new();
    let regions = regions_of(rec, i);
    for t in &rec.truths {
        let (Some(me), Some(lead)) = (t.robot(i), t.robot(leader)) else {
            continue;
        };
        if path
            .last()
            .is_none_or(|p: &Pose2| (p.x - lead.pose.x).hypot(p.y - lead.pose.y) > 1e-4)
        {
            path.push(lead.pose);
        }
        let Some((point, bend)) = slot_on_path(&path, slot) else {
            continue;
        };
        let e = (me.pose.x - point[0]).hypot(me.pose.y - point[1]);
        let clear = |p: Pose2| {
            scene.is_none_or(|s| {
                s.clearance([p.x, p.y])
                    .is_none_or(|(d, _)| d > FREE_CLEARANCE_M)
            })
        };
        // The follower by its controller's region; the leader (whose path
        // controller has none) by its clearance: its own avoidance bends the
        // path the slot lies on.
        let is_free = bend < FREE_BEND_RAD
            && clear(lead.pose)
            && free_at(regions.as_ref(), t.header.stamp_ns, || clear(me.pose));
        samples.push((time(t.header.stamp_ns), e, is_free));
    }
    samples
}

/// Every follower's formation-error samples over the whole recording, by
/// robot: (time s, error m, in free space), what [`analyse`] summarises. The
/// leader's path behind each sample starts with the recording, so a stretch
/// of the run (the recovery after a fault) is judged by its samples, not by
/// a [`Recording::window`] whose path would start with the stretch.
pub fn formation_series(rec: &Recording) -> BTreeMap<String, Vec<(f64, f64, bool)>> {
    let Some(manifest) = rec.manifest.as_ref() else {
        return BTreeMap::new();
    };
    let t0 = rec.truths.first().map_or(0, |t| t.header.stamp_ns);
    let time = |stamp: u64| stamp.saturating_sub(t0) as f64 * 1e-9;
    let scene = manifest
        .world
        .as_ref()
        .and_then(|w| sim::world::load_world(w).ok())
        .map(|world| sim::scene::Scene::new(&world));
    let names: Vec<&String> = manifest.robots.keys().collect();
    let targets = (&slots(manifest), &polar_targets(manifest));
    leaders_of(Some(manifest))
        .into_iter()
        .filter_map(|(follower, leader)| {
            let i = names.iter().position(|n| **n == follower)?;
            let li = names.iter().position(|n| **n == leader)?;
            let samples = error_samples(rec, scene.as_ref(), i, li, &follower, targets, &time)?;
            Some((follower, samples))
        })
        .collect()
}

/// The follower → leader pairs of a manifest, by robot name.
fn leaders_of(manifest: Option<&Manifest>) -> BTreeMap<String, String> {
    manifest
        .map(|m| {
            m.robots
                .iter()
                .filter_map(|(n, r)| r.leader.clone().map(|l| (n.clone(), l)))
                .collect()
        })
        .unwrap_or_default()
}

/// (ρ_d, α_d) per follower robot.
type PolarTargets = BTreeMap<String, (f64, f64)>;

/// (ρ_d, α_d) of every follower run by a chapter 4 `leader_follower` controller.
fn polar_targets(manifest: &Manifest) -> PolarTargets {
    crate::chapter4::controllers(manifest)
        .into_iter()
        .filter_map(|(p, lp)| Some((p.robot.clone()?, (lp.rho_d_m, lp.alpha_d_deg.to_radians()))))
        .collect()
}

/// Chapter 4's formation error of follower `i`, per truth sample: the distance
/// of its leader's true position in its frame from where (4.7, 4.8) want it,
/// ρ_d (cos α_d, sin α_d); free space by clearance, as in [`formation_samples`].
pub fn polar_samples(
    rec: &Recording,
    scene: Option<&sim::scene::Scene>,
    i: usize,
    leader: usize,
    (rho_d, alpha_d): (f64, f64),
    time: &dyn Fn(u64) -> f64,
) -> Vec<(f64, f64, bool)> {
    let clear = |p: Pose2| {
        scene.is_none_or(|s| {
            s.clearance([p.x, p.y])
                .is_none_or(|(d, _)| d > FREE_CLEARANCE_M)
        })
    };
    rec.truths
        .iter()
        .filter_map(|t| {
            let (me, lead) = (t.robot(i)?.pose, t.robot(leader)?.pose);
            let rel = me.between(&lead);
            let e = (rel.x - rho_d * alpha_d.cos()).hypot(rel.y - rho_d * alpha_d.sin());
            Some((time(t.header.stamp_ns), e, clear(me) && clear(lead)))
        })
        .collect()
}

/// Follower `i`'s formation error samples (time, error, free): against its slot
/// (chapter 5) or its (ρ_d, α_d) (chapter 4); `None` if it has neither.
fn error_samples(
    rec: &Recording,
    scene: Option<&sim::scene::Scene>,
    i: usize,
    leader: usize,
    name: &str,
    (slots, polar): (&BTreeMap<String, Slot>, &PolarTargets),
    time: &dyn Fn(u64) -> f64,
) -> Option<Vec<(f64, f64, bool)>> {
    match (slots.get(name), polar.get(name)) {
        (Some(slot), _) => Some(formation_samples(rec, scene, i, leader, *slot, time)),
        (None, Some(target)) => Some(polar_samples(rec, scene, i, leader, *target, time)),
        (None, None) => None,
    }
}

/// The formation-error figures of one follower from its (time, error, free) samples.
fn formation(r: &mut RobotReport, samples: &[(f64, f64, bool)]) {
    let all: Vec<(f64, f64)> = samples.iter().map(|&(t, e, _)| (t, e)).collect();
    let free: Vec<(f64, f64)> = samples
        .iter()
        .filter(|s| s.2)
        .map(|&(t, e, _)| (t, e))
        .collect();
    r.formation_error_m = Spread::of(&all.iter().map(|x| x.1).collect::<Vec<_>>());
    r.formation_error_free_m = Spread::of(&free.iter().map(|x| x.1).collect::<Vec<_>>());
    // Converged: the first time the error stays under CONVERGED_M for SETTLE_S.
    let mut since = None;
    for &(ts, e) in &all {
        if e <= CONVERGED_M {
            let start = *since.get_or_insert(ts);
            if ts - start >= SETTLE_S {
                r.convergence_time_s = Some(start);
                break;
            }
        } else {
            since = None;
        }
    }
    if let Some(tc) = r.convergence_time_s {
        let after: Vec<f64> = free
            .iter()
            .filter(|(ts, _)| *ts >= tc)
            .map(|x| x.1)
            .collect();
        if !after.is_empty() {
            r.formation_within_0_2m_free = Some(
                after.iter().filter(|e| **e <= CONVERGED_M).count() as f64 / after.len() as f64,
            );
        }
    }
}

/// What the report needs of chapter 3's formation, from the manifest's
/// virtual-structure controllers (they all hold the same table).
pub struct Structure {
    pub slots: BTreeMap<String, [f64; 2]>,
    pub comm_range_m: f64,
    pub l_m: f64,
}

/// The virtual structure of a manifest, if it runs one.
pub fn virtual_structure(manifest: &Manifest) -> Option<Structure> {
    let p = manifest
        .processes
        .iter()
        .find_map(crate::scenario::virtual_structure_params)?;
    Some(Structure {
        slots: p.slots,
        comm_range_m: p.comm_range_m,
        l_m: p.l_m,
    })
}

/// Robot `i`'s tracking error ‖p_d,i − p_i‖ (3.12) against its slot of the
/// recorded `fleet/reference`, per truth sample with a reference of the same
/// stamp: (time, error, in free space: farther than [`FREE_CLEARANCE_M`] from
/// every obstacle).
pub fn tracking_samples(
    rec: &Recording,
    scene: Option<&sim::scene::Scene>,
    i: usize,
    slot: [f64; 2],
    time: &dyn Fn(u64) -> f64,
) -> Vec<(f64, f64, bool)> {
    let reference: BTreeMap<u64, &FormationReference> = rec
        .formation_references
        .iter()
        .map(|r| (r.header.stamp_ns, r))
        .collect();
    let regions = regions_of(rec, i);
    rec.truths
        .iter()
        .filter_map(|t| {
            let me = t.robot(i)?.pose;
            let xd = reference.get(&t.header.stamp_ns)?.pose;
            let p_d = xd.transform_point(slot);
            let e = (me.x - p_d[0]).hypot(me.y - p_d[1]);
            let free = free_at(regions.as_ref(), t.header.stamp_ns, || {
                scene.is_none_or(|s| {
                    s.clearance([me.x, me.y])
                        .is_none_or(|(d, _)| d > FREE_CLEARANCE_M)
                })
            });
            Some((time(t.header.stamp_ns), e, free))
        })
        .collect()
}

/// λ₂ of the Laplacian of {(i, j): d_ij ≤ `range_m`} over robot positions: > 0
/// iff the graph is connected (Fiedler). `None` for fewer than two robots.
pub fn algebraic_connectivity(positions: &[[f64; 2]], range_m: f64) -> Option<f64> {
    let n = positions.len();
    if n < 2 {
        return None;
    }
    let mut laplacian = nalgebra::DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        for j in i + 1..n {
            let (a, b) = (positions[i], positions[j]);
            if (a[0] - b[0]).hypot(a[1] - b[1]) <= range_m {
                laplacian[(i, j)] = -1.0;
                laplacian[(j, i)] = -1.0;
                laplacian[(i, i)] += 1.0;
                laplacian[(j, j)] += 1.0;
            }
        }
    }
    let mut eigen: Vec<f64> = laplacian.symmetric_eigenvalues().iter().copied().collect();
    eigen.sort_by(f64::total_cmp);
    // Round-off around an exact 0 (a disconnected graph) is not connectivity.
    Some(if eigen[1].abs() < 1e-9 { 0.0 } else { eigen[1] })
}

/// (time, λ₂) per truth sample, the robots' true positions, range `range_m`.
pub fn lambda2_series(rec: &Recording, range_m: f64) -> Vec<(f64, f64)> {
    let t0 = rec.truths.first().map_or(0, |t| t.header.stamp_ns);
    rec.truths
        .iter()
        .filter_map(|t| {
            let positions: Vec<[f64; 2]> = (0..t.len())
                .filter_map(|j| t.robot(j).map(|r| [r.pose.x, r.pose.y]))
                .collect();
            let l2 = algebraic_connectivity(&positions, range_m)?;
            Some((t.header.stamp_ns.saturating_sub(t0) as f64 * 1e-9, l2))
        })
        .collect()
}

/// Σ_k ‖u_k − u_{k−1}‖ over the commands, u = (v, l ω).
pub fn total_variation(commands: &[BaseCommand], l_m: f64) -> f64 {
    commands
        .windows(2)
        .map(|w| (w[1].v_mps - w[0].v_mps).hypot(l_m * (w[1].omega_radps - w[0].omega_radps)))
        .sum()
}

/// Leader-loss events (runs without a detection lasting ≥ 0.5 s) and the
/// longest time to re-acquire, from (time, detected) per camera frame.
fn losses(frames: impl Iterator<Item = (f64, bool)>) -> (usize, f64) {
    let mut events = 0;
    let mut longest: f64 = 0.0;
    let mut last_seen: Option<f64> = None;
    let mut lost_since: Option<f64> = None;
    let mut last_t: Option<f64> = None;
    for (t, seen) in frames {
        last_t = Some(t);
        if seen {
            if let Some(since) = lost_since.take() {
                let gap = t - last_seen.unwrap_or(since);
                if gap >= 0.5 {
                    events += 1;
                    longest = longest.max(gap);
                }
            }
            last_seen = Some(t);
        } else if lost_since.is_none() {
            lost_since = Some(t);
        }
    }
    // A loss still going at the end of the run counts too.
    if let (Some(since), Some(end)) = (lost_since, last_t) {
        let gap = end - last_seen.unwrap_or(since);
        if gap >= 0.5 {
            events += 1;
            longest = longest.max(gap);
        }
    }
    (events, longest)
}

fn fmt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |x| format!("{x:.digits$}"))
}

/// The summary table.
pub fn table(report: &Report) -> String {
    let mut out = format!(
        "scenario {}: {:.1} s{}\n",
        report.scenario,
        report.duration_s,
        match (&report.damage, report.truncated) {
            (Some(why), _) => format!(" (recording damaged, reported up to the damage: {why})"),
            (None, true) => " (recording cut short)".to_owned(),
            (None, false) => String::new(),
        }
    );
    for gap in &report.gaps {
        out.push_str(&format!(
            "gap: nothing recorded between {:.3} s and {:.3} s (the recorder restarted)\n",
            gap.from_s, gap.to_s
        ));
    }
    for loss in &report.lost {
        out.push_str(&format!(
            "lost: {} ground truth(s) between {:.3} s and {:.3} s (the recorder could not keep up)\n",
            loss.messages, loss.from_s, loss.to_s
        ));
    }
    if report.trailing_bytes > 0 {
        out.push_str(&format!(
            "note: {} byte(s) after the end of the recording, not part of it, ignored\n",
            report.trailing_bytes
        ));
    }
    out.push_str(&format!(
        "{:<10} {:>5} {:>9} {:>9} {:>7} {:>7} {:>9} {:>9} {:>9} {:>7} {:>6} {:>8} {:>8} {:>8} {:>7} {:>9}\n",
        "robot",
        "coll",
        "min obs",
        "min rob",
        "|v|max",
        "|w|max",
        "err p50",
        "free p95",
        "free max",
        "conv s",
        "losses",
        "reacq s",
        "est rmse",
        "TV u",
        "stop s",
        "stalls"
    ));
    for (name, r) in &report.robots {
        out.push_str(&format!(
            "{:<10} {:>5} {:>9} {:>9} {:>7} {:>7} {:>9} {:>9} {:>9} {:>7} {:>6} {:>8} {:>8} {:>8} {:>7} {:>9}\n",
            name,
            r.collisions,
            fmt(r.min_obstacle_distance_m, 2),
            fmt(r.min_robot_distance_m, 2),
            fmt(r.max_abs_v, 2),
            fmt(r.max_abs_omega, 2),
            fmt(r.formation_error_m.map(|s| s.p50), 3),
            fmt(r.formation_error_free_m.map(|s| s.p95), 3),
            fmt(r.formation_error_free_m.map(|s| s.max), 3),
            fmt(r.convergence_time_s, 1),
            r.leader_loss_events
                .map_or_else(|| "-".to_owned(), |n| n.to_string()),
            fmt(r.max_reacquire_s, 1),
            fmt(r.estimator_rmse_m, 3),
            fmt(r.input_total_variation, 1),
            fmt(r.time_stopped_s, 1),
            r.stalls.as_ref().map_or_else(
                || "-".to_owned(),
                |s| match s.iter().map(|s| s.to_s - s.from_s).reduce(f64::max) {
                    Some(longest) => format!("{}/{longest:.1}", s.len()),
                    None => "0".to_owned(),
                }
            ),
        ));
    }
    for (name, r) in &report.robots {
        if r.stopped_by.is_empty() {
            continue;
        }
        let reasons: Vec<String> = r
            .stopped_by
            .iter()
            .map(|(reason, s)| format!("{reason} {s:.1} s"))
            .collect();
        out.push_str(&format!("stopped: {name}: {}\n", reasons.join(", ")));
    }
    for (name, r) in &report.robots {
        for stall in r.stalls.iter().flatten() {
            out.push_str(&format!(
                "stall: {name}: {:.1}–{:.1} s at ({:.1}, {:.1}): the error stayed above {STALL_ERROR_M} m and did not shrink\n",
                stall.from_s, stall.to_s, stall.at[0], stall.at[1]
            ));
        }
    }
    if let Some(l2) = report.lambda2_min {
        out.push_str(&format!("λ₂ of the communication graph: min {l2:.3}\n"));
    }
    for m in &report.missing {
        out.push_str(&format!("note: {m}\n"));
    }
    out
}

/// Writes paths.svg, formation_error.svg, distances.svg and inputs.svg into `dir`
/// (and lambda2.svg for a virtual structure).
pub fn plots(rec: &Recording, report: &Report, dir: &Path) -> Result<Vec<PathBuf>> {
    use svg::{Series, Shape};
    std::fs::create_dir_all(dir).with_context(|| format!("create {}", dir.display()))?;
    let names: Vec<&String> = report.robots.keys().collect();
    let t0 = rec.truths.first().map_or(0, |t| t.header.stamp_ns);
    let time = |stamp: u64| stamp.saturating_sub(t0) as f64 * 1e-9;
    let mut written = Vec::new();
    let mut write = |name: &str, text: String| -> Result<()> {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("write {}", path.display()))?;
        written.push(path);
        Ok(())
    };
    // Paths over the map.
    let world = rec
        .manifest
        .as_ref()
        .and_then(|m| m.world.as_ref())
        .and_then(|w| sim::world::load_world(w).ok());
    let shapes: Vec<Shape> = world
        .iter()
        .flat_map(|w| w.obstacles.iter())
        .map(|o| match o.shape {
            sim::world::ObstacleShape::Disk { center, radius } => Shape::Circle { center, radius },
            sim::world::ObstacleShape::Box { center, size, yaw } => {
                Shape::Polygon(rect(center, [size[0] / 2.0, size[1] / 2.0], yaw))
            }
            sim::world::ObstacleShape::Wall {
                from,
                to,
                thickness,
            } => {
                let center = [(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0];
                let len = (to[0] - from[0]).hypot(to[1] - from[1]);
                Shape::Polygon(rect(
                    center,
                    [len / 2.0, thickness / 2.0],
                    (to[1] - from[1]).atan2(to[0] - from[0]),
                ))
            }
        })
        .collect();
    let paths: Vec<Series> = names
        .iter()
        .enumerate()
        .map(|(i, n)| Series {
            name: (*n).clone(),
            points: rec
                .truths
                .iter()
                .filter_map(|t| t.robot(i))
                .map(|r| (r.pose.x, r.pose.y))
                .collect(),
        })
        .collect();
    write(
        "paths.svg",
        svg::map_plot(&format!("{}: paths", report.scenario), &shapes, &paths),
    )?;
    // Formation error.
    let slots = rec.manifest.as_ref().map(slots).unwrap_or_default();
    let polar = rec.manifest.as_ref().map(polar_targets).unwrap_or_default();
    let leaders = leaders_of(rec.manifest.as_ref());
    let scene = world.as_ref().map(sim::scene::Scene::new);
    let mut errors = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let Some(samples) = leaders
            .get(*name)
            .and_then(|l| names.iter().position(|n| *n == l))
            .and_then(|li| {
                error_samples(rec, scene.as_ref(), i, li, name, (&slots, &polar), &time)
            })
        else {
            continue;
        };
        errors.push(error_series(name, &samples));
    }
    // Chapter 3: the tracking error to each slot of the virtual structure.
    let structure = rec.manifest.as_ref().and_then(virtual_structure);
    if let Some(structure) = &structure {
        for (i, name) in names.iter().enumerate() {
            if let Some(slot) = structure.slots.get(*name) {
                let samples = tracking_samples(rec, scene.as_ref(), i, *slot, &time);
                errors.push(error_series(name, &samples));
            }
        }
        write(
            "lambda2.svg",
            svg::line_plot(
                "connectivity: λ₂ of the communication graph (Fig. 3.5(e))",
                "t (s)",
                "λ₂",
                &[Series {
                    name: "λ₂".to_owned(),
                    points: lambda2_series(rec, structure.comm_range_m),
                }],
                &[(0.0, "0")],
            ),
        )?;
    }
    write(
        "formation_error.svg",
        svg::line_plot(
            "formation error (to the slot on the leader's true path, to rho_d, alpha_d, or to the virtual structure's slot)",
            "t (s)",
            "error (m)",
            &errors,
            &[(CONVERGED_M, "0.2 m")],
        ),
    )?;
    // Distances.
    let mut dists = Vec::new();
    for (i, name) in names.iter().enumerate() {
        if let Some(scene) = &scene {
            dists.push(Series {
                name: format!("{name} to obstacles"),
                points: rec
                    .truths
                    .iter()
                    .filter_map(|t| {
                        let p = t.robot(i)?.pose;
                        Some((time(t.header.stamp_ns), scene.clearance([p.x, p.y])?.0))
                    })
                    .collect(),
            });
        }
        dists.push(Series {
            name: format!("{name} to robots"),
            points: rec
                .truths
                .iter()
                .filter_map(|t| {
                    let p = t.robot(i)?.pose;
                    let d = (0..t.len())
                        .filter(|j| *j != i)
                        .filter_map(|j| t.robot(j))
                        .map(|o| (o.pose.x - p.x).hypot(o.pose.y - p.y))
                        .reduce(f64::min)?;
                    Some((time(t.header.stamp_ns), d))
                })
                .collect(),
        });
    }
    write(
        "distances.svg",
        svg::line_plot(
            "distances",
            "t (s)",
            "distance (m)",
            &dists,
            &[(0.5, "0.5 m")],
        ),
    )?;
    // Inputs.
    let mut inputs = Vec::new();
    for (name, cmds) in &rec.commands {
        inputs.push(Series {
            name: format!("{name} v (m/s)"),
            points: cmds
                .iter()
                .map(|c| (time(c.header.stamp_ns), c.v_mps))
                .collect(),
        });
        inputs.push(Series {
            name: format!("{name} ω (rad/s)"),
            points: cmds
                .iter()
                .map(|c| (time(c.header.stamp_ns), c.omega_radps))
                .collect(),
        });
    }
    write(
        "inputs.svg",
        svg::line_plot(
            "commanded inputs",
            "t (s)",
            "v (m/s), ω (rad/s)",
            &inputs,
            &[],
        ),
    )?;
    Ok(written)
}

/// A robot's (time, error) curve from (time, error, free) samples.
fn error_series(name: &str, samples: &[(f64, f64, bool)]) -> svg::Series {
    svg::Series {
        name: name.to_owned(),
        points: samples.iter().map(|&(t, e, _)| (t, e)).collect(),
    }
}

fn rect(center: [f64; 2], half: [f64; 2], yaw: f64) -> Vec<[f64; 2]> {
    let (s, c) = yaw.sin_cos();
    [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]
        .iter()
        .map(|k| {
            let (x, y) = (k[0] * half[0], k[1] * half[1]);
            [center[0] + c * x - s * y, center[1] + s * x + c * y]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slot_lies_on_the_true_path_behind_and_to_the_left() {
        // A straight leader path along +x, 0.1 m steps, newest at x = 5.
        let path: Vec<Pose2> = (0..=50)
            .map(|k| Pose2::new(k as f64 * 0.1, 0.0, 0.0))
            .collect();
        let (p, bend) = slot_on_path(
            &path,
            Slot {
                along_m: 1.5,
                left_m: 0.5,
            },
        )
        .unwrap();
        assert!(
            (p[0] - 3.5).abs() < 1e-9 && (p[1] - 0.5).abs() < 1e-9,
            "{p:?}"
        );
        assert!(bend < 1e-9);
        assert!(
            slot_on_path(
                &path[..10],
                Slot {
                    along_m: 1.5,
                    left_m: 0.5
                }
            )
            .is_none()
        );
        // A quarter circle of radius 2: the slot 1 rad of arc back, offset left
        // (towards the centre) by 0.5 = on the circle of radius 1.5.
        let arc: Vec<Pose2> = (0..=1000)
            .map(|k| {
                let a = k as f64 * std::f64::consts::FRAC_PI_2 / 1000.0;
                Pose2::new(2.0 * a.sin(), 2.0 - 2.0 * a.cos(), a)
            })
            .collect();
        let (p, bend) = slot_on_path(
            &arc,
            Slot {
                along_m: 2.0,
                left_m: 0.5,
            },
        )
        .unwrap();
        let a = std::f64::consts::FRAC_PI_2 - 1.0;
        assert!(
            (p[0] - 1.5 * a.sin()).abs() < 1e-3 && (p[1] - (2.0 - 1.5 * a.cos())).abs() < 1e-3,
            "{p:?}"
        );
        assert!((bend - 1.0).abs() < 1e-2);
    }

    #[test]
    fn losses_count_gaps_of_half_a_second_or_more() {
        let frames = (0..300).map(|k| {
            let t = k as f64 / 30.0;
            (t, !(2.0..3.0).contains(&t) && !(5.0..5.2).contains(&t))
        });
        let (events, longest) = losses(frames);
        assert_eq!(events, 1);
        // A loss that lasts to the end of the run is one more.
        let (events, _) = losses((0..300).map(|k| (k as f64 / 30.0, k < 200)));
        assert_eq!(events, 1);
        assert!((longest - 1.0).abs() < 0.05, "{longest}");
    }

    #[test]
    fn not_mcap_and_empty_files_are_refused_with_a_reason() {
        let dir = std::env::temp_dir().join(format!("echelon-report-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let empty = dir.join("empty.mcap");
        std::fs::write(&empty, b"").unwrap();
        assert!(read(&empty).err().unwrap().to_string().contains("is empty"));
        let text = dir.join("text.mcap");
        std::fs::write(&text, b"hello, not a recording").unwrap();
        assert!(
            read(&text)
                .err()
                .unwrap()
                .to_string()
                .contains("not an MCAP file")
        );
    }

    #[test]
    fn lambda2_is_the_fiedler_value_and_zero_when_disconnected() {
        // A path of three robots 1 m apart: λ₂ = 1; a triangle (K₃): λ₂ = 3.
        let path = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        assert!((algebraic_connectivity(&path, 1.5).unwrap() - 1.0).abs() < 1e-9);
        assert!((algebraic_connectivity(&path, 2.5).unwrap() - 3.0).abs() < 1e-9);
        // Out of range: disconnected.
        assert_eq!(algebraic_connectivity(&path, 0.5), Some(0.0));
        assert_eq!(algebraic_connectivity(&path[..1], 3.0), None);
        // Table 3.1's slots with R = 3: connected.
        let slots = [[2.0, 0.0], [1.0, 1.0], [1.0, -1.0], [0.0, 2.0], [0.0, -2.0]];
        assert!(algebraic_connectivity(&slots, 3.0).unwrap() > 0.5);
    }

    /// Truths missing inside a segment are named as lost, apart from the
    /// gap between two segments; a restarted numbering is not a loss.
    #[test]
    fn truths_lost_inside_a_segment_are_named_apart_from_gaps() {
        use interfaces::msg::Header;
        let truth = |seq: u64| {
            let mut t = GroundTruth::empty();
            t.header = Header::new(seq * 10);
            t.header.seq = seq;
            t
        };
        let rec = Recording {
            // 3 and 4 lost; 6 to 8 between the segments; then a restart at 0.
            truths: [0, 1, 2, 5, 6, 9, 10, 0, 1].map(truth).to_vec(),
            gaps_ns: vec![(60, 90)],
            ..Recording::default()
        };
        let report = analyse(&rec);
        let ns = |s: f64| (s * 1e9).round() as u64;
        let lost: Vec<_> = report
            .lost
            .iter()
            .map(|l| (ns(l.from_s), ns(l.to_s), l.messages))
            .collect();
        assert_eq!(lost, [(20, 50, 2)]);
        assert_eq!(report.gaps.len(), 1);
        assert!(
            report
                .missing
                .iter()
                .any(|m| m.contains("lost 2 ground truth(s) in 1")),
            "{:?}",
            report.missing
        );
        assert!(table(&report).contains("lost: 2 ground truth(s)"));
    }

    /// A stall is a stretch of error above 0.5 m that does not shrink, for
    /// 3 s or more; an error that shrinks steadily, or is small, is none.
    #[test]
    fn stalls_are_large_errors_that_do_not_shrink() {
        use interfaces::msg::Header;
        use interfaces::robot_model::BodyVelocity;
        let rec = Recording {
            truths: (0..100)
                .map(|k| {
                    let mut t = GroundTruth::empty();
                    t.header = Header::new(k * 100_000_000);
                    t.push(
                        Pose2::new(k as f64 * 0.01, 0.0, 0.0),
                        BodyVelocity::default(),
                        false,
                    )
                    .unwrap();
                    t
                })
                .collect(),
            ..Recording::default()
        };
        let time = |ns: u64| ns as f64 * 1e-9;
        let samples = |error: &dyn Fn(f64) -> f64| -> Vec<(f64, f64, bool)> {
            (0..100)
                .map(|k| (k as f64 * 0.1, error(k as f64 * 0.1), true))
                .collect()
        };
        // Held at 1 m from 2 s to 7 s, then converging.
        let held = samples(&|t| if (2.0..7.0).contains(&t) { 1.0 } else { 0.1 });
        let found = stalls(&rec, 0, &held, &time);
        assert_eq!(found.len(), 1, "{found:?}");
        assert!((found[0].from_s - 2.0).abs() < 1e-9 && (found[0].to_s - 6.9).abs() < 1e-9);
        assert!((found[0].at[0] - 0.2).abs() < 1e-9, "{found:?}");
        // Large but shrinking by 0.5 m/s: progress, no stall.
        let shrinking = samples(&|t| 5.0 - 0.5 * t);
        assert!(stalls(&rec, 0, &shrinking, &time).is_empty());
        // Held for only 2 s: none.
        let brief = samples(&|t| if (2.0..4.0).contains(&t) { 1.0 } else { 0.1 });
        assert!(stalls(&rec, 0, &brief, &time).is_empty());
    }

    #[test]
    fn total_variation_sums_the_steps_of_u() {
        use interfaces::msg::Header;
        use interfaces::robot_model::BodyVelocity;
        let c = |v: f64, w: f64| {
            BaseCommand::new(
                Header::new(0),
                BodyVelocity {
                    v_mps: v,
                    omega_radps: w,
                },
            )
        };
        let cmds = [c(0.0, 0.0), c(0.3, 0.4), c(0.3, 0.4), c(0.0, 0.0)];
        assert!((total_variation(&cmds, 1.0) - 1.0).abs() < 1e-12);
        assert!((total_variation(&cmds, 0.5) - 2.0 * 0.3f64.hypot(0.2)).abs() < 1e-12);
        assert_eq!(total_variation(&cmds[..1], 1.0), 0.0);
    }
}
