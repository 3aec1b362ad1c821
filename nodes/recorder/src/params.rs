//! The recorder's parameters (`[process.<name>.params]`), defaults in one place:
//! [`RecorderParams::default`].

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::{RecordingOptions, TfSource};

/// How chunks are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CompressionKind {
    /// LZ4 (frame format), on the recorder's own thread: the default. Several
    /// times cheaper than zstd per byte, so the recorder keeps up with a
    /// CPU-bound lockstep stack (Foxglove reads both).
    Lz4,
    /// zstd at its default level: about a third smaller files, at several times
    /// the CPU (for archiving, or where the disk is the bottleneck).
    Zstd,
    None,
}

/// Parameters of the recorder node. Every key is optional (the launcher sets
/// `path` per run).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderParams {
    /// The MCAP file to write (the first segment of the run). Its directory
    /// is created; an existing file is never overwritten: it is an earlier
    /// recorder's of this run (a restart), and the next segment is written
    /// beside it (`run.1.mcap`, …).
    pub path: PathBuf,
    pub compression: CompressionKind,
    /// Target uncompressed chunk size, KiB (a flush also closes a chunk).
    pub chunk_size_kib: u64,
    /// Close the chunk and flush the file every this much stack time, ms: what a
    /// crash can lose at most (docs/architecture.md §8: one second).
    pub flush_interval_ms: u64,
    /// The leader-track view (up to 1024 poses) at most this often, ms of stack
    /// time (0: every message). The raw channel keeps every message.
    pub leader_track_view_interval_ms: u64,
    /// The laser-scan views (Foxglove's LaserScan, JSON) at most this often, ms of
    /// stack time (0: every scan). The raw channel keeps every scan.
    pub scan_view_interval_ms: u64,
    /// Lockstep: how often the recorder looks for new ticks, ms of wall time
    /// (nothing wakes it; see `node`). Well inside the time the simulator
    /// takes for `recorder_window_steps` steps, or the simulator waits for it.
    pub lockstep_poll_interval_ms: u64,
    /// Lockstep: tick k is written (and `recorder/progress` says k) once tick
    /// k + this has arrived; 2 covers every stage on a command path (see
    /// `sequencer`). The simulator's window must be larger than this.
    pub commit_lag_ticks: usize,
    /// Queue of each subscriber (at most the topics' `max_buffer`, 64).
    pub subscriber_buffer: usize,
    /// Messages per topic the recorder holds before its queue grows (lockstep:
    /// the default covers the simulator's default window of 56 and the commit
    /// lag, so a recorder that polls several ticks at a time never has to grow
    /// a queue).
    pub staging_capacity: usize,
    /// Run at `SCHED_IDLE` (CPU time that nothing else wants, first), so that
    /// recording takes as little as it can from the control path; in lockstep
    /// the simulator's `recorder_window_steps` bounds how far behind it may
    /// fall, and the simulator waits for it beyond that, so nothing is lost.
    /// Only once it is ready: its start-up, which the stack waits for, runs at
    /// normal priority.
    pub idle_priority: bool,
}

impl Default for RecorderParams {
    fn default() -> Self {
        RecorderParams {
            path: PathBuf::from("recording.mcap"),
            compression: CompressionKind::Lz4,
            chunk_size_kib: 1024,
            flush_interval_ms: 1000,
            leader_track_view_interval_ms: 500,
            scan_view_interval_ms: 100,
            lockstep_poll_interval_ms: 5,
            commit_lag_ticks: 2,
            subscriber_buffer: 64,
            staging_capacity: 64,
            idle_priority: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParamsError {
    #[error("path must not be empty")]
    EmptyPath,
    #[error("{what} must be in [{min}, {max}], got {value}")]
    Range {
        what: &'static str,
        value: u64,
        min: u64,
        max: u64,
    },
}

fn check(what: &'static str, value: u64, min: u64, max: u64) -> Result<(), ParamsError> {
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(ParamsError::Range {
            what,
            value,
            min,
            max,
        })
    }
}

impl RecorderParams {
    pub fn validate(&self) -> Result<(), ParamsError> {
        if self.path.as_os_str().is_empty() {
            return Err(ParamsError::EmptyPath);
        }
        check("chunk_size_kib", self.chunk_size_kib, 1, 1 << 20)?;
        check("flush_interval_ms", self.flush_interval_ms, 1, 60_000)?;
        check(
            "leader_track_view_interval_ms",
            self.leader_track_view_interval_ms,
            0,
            60_000,
        )?;
        check(
            "scan_view_interval_ms",
            self.scan_view_interval_ms,
            0,
            60_000,
        )?;
        check(
            "lockstep_poll_interval_ms",
            self.lockstep_poll_interval_ms,
            1,
            1_000,
        )?;
        check("commit_lag_ticks", self.commit_lag_ticks as u64, 1, 32)?;
        check("subscriber_buffer", self.subscriber_buffer as u64, 1, 64)?;
        check("staging_capacity", self.staging_capacity as u64, 1, 4096)?;
        Ok(())
    }

    /// The file options these parameters give, with the transforms taken from
    /// `tf_source`.
    pub fn recording_options(&self, tf_source: TfSource) -> RecordingOptions {
        RecordingOptions {
            compression: match self.compression {
                CompressionKind::Lz4 => Some(mcap::Compression::Lz4),
                CompressionKind::Zstd => Some(mcap::Compression::Zstd),
                CompressionKind::None => None,
            },
            chunk_size_bytes: self.chunk_size_kib * 1024,
            flush_interval_ns: self.flush_interval_ms * 1_000_000,
            track_view_interval_ns: self.leader_track_view_interval_ms * 1_000_000,
            scan_view_interval_ns: self.scan_view_interval_ms * 1_000_000,
            tf_source,
        }
    }
}
