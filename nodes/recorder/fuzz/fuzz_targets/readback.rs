//! The recording reader `echelon report` and `replay` use, on arbitrary bytes:
//! `recorder::for_each_record` on the whole input, then `RunReader` on the
//! input split into two segments (at a place its first two bytes choose), and
//! every message of a raw channel decoded as the type its schema names, as
//! the report does. Whatever the bytes, nothing panics, aborts or allocates
//! what a length field claims, and what the reader says holds together.
#![no_main]

use interfaces::msg::{
    BaseCommand, BaseState, ControlStatus, FormationReference, GroundTruth, LaserScan,
    LeaderDetection, LeaderTrack, LocalisationPose, Message, Reference, RelativePoseEstimate, Tick,
};
use std::convert::Infallible;

use libfuzzer_sys::fuzz_target;
use mcap::records::Record;

/// Decodes a raw payload as the report and replay would.
fn decode(schema: &str, data: &[u8]) {
    macro_rules! as_type {
        ($($t:ty),*) => {
            $( if schema == <$t>::TYPE_NAME {
                if let Some(m) = recorder::read_raw::<$t>(data) {
                    std::hint::black_box(m.header().stamp_ns);
                }
                return;
            } )*
        };
    }
    if schema == GroundTruth::TYPE_NAME {
        if let Some(t) = recorder::read_raw::<GroundTruth>(data) {
            assert!(t.len() <= GroundTruth::MAX_ROBOTS);
            for robot in t.robots() {
                std::hint::black_box(robot.pose.x);
            }
        }
        return;
    }
    as_type!(
        LaserScan,
        LeaderDetection,
        BaseState,
        BaseCommand,
        LocalisationPose,
        RelativePoseEstimate,
        LeaderTrack,
        Reference,
        FormationReference,
        Tick,
        ControlStatus
    );
}

/// Reads `bytes` as the report does, checking what the reader says of it.
fn read(bytes: &[u8]) -> recorder::ReadEnd {
    let mut channels = recorder::Channels::default();
    let mut messages = 0u64;
    let mut last_log_time = None;
    let end = recorder::for_each_record(bytes, |record| {
        channels.learn(&record);
        if let Record::Message { header, data } = &record {
            messages += 1;
            // Log times never go backwards in what is passed on.
            assert!(last_log_time.is_none_or(|t| header.log_time >= t));
            last_log_time = Some(header.log_time);
            if let Some(channel) = channels.get(header.channel_id).filter(|c| c.raw) {
                decode(&channel.schema, data);
            }
        }
        Ok::<_, Infallible>(())
    });
    let Ok(end) = end;
    assert_eq!(end.messages, messages);
    if let Some((first, last)) = end.log_times {
        assert!(first <= last && messages > 0);
    }
    if let Some(stop) = &end.stop {
        assert!(stop.at <= bytes.len() as u64);
        // A message of the problem is always there to show.
        assert!(!stop.to_string().is_empty());
    }
    if end.finished {
        assert!(end.trailing_bytes as usize + 8 <= bytes.len());
    } else {
        assert_eq!(end.trailing_bytes, 0);
    }
    end
}

fuzz_target!(|data: &[u8]| {
    let whole = read(data);
    if whole.stop.is_none() {
        assert!(whole.finished, "read to its end without a footer");
    }
    // Two segments of one run.
    if let [x, y, rest @ ..] = data {
        let cut = usize::from(u16::from_le_bytes([*x, *y])) % (rest.len() + 1);
        let (a, b) = rest.split_at(cut);
        let mut run = recorder::RunReader::new();
        for (name, bytes) in [("a", a), ("b", b)] {
            let read = run.read(name, bytes, |_, _| Ok::<_, Infallible>(()));
            let Ok(_) = read;
        }
        let run = run.finish();
        for gap in &run.gaps {
            assert!(gap.from_ns <= gap.to_ns);
            assert_eq!(gap.after_segment, 0);
        }
        assert!(run.gaps.len() <= 1);
        let _ = (run.truncated(), run.damage(), run.trailing_bytes());
    }
});
