//! Writes the seed corpus of the recording reader's fuzz target
//! (`nodes/recorder/fuzz`): a few small recordings, a few KB each, with many
//! small chunks, in each compression, finished, cut short, with bytes after
//! the end and with two chunks swapped.
//!
//! `cargo run -p recorder --example fuzz_seeds -- DIR`

use std::io::Cursor;
use std::path::PathBuf;

use interfaces::geometry::Pose2;
use interfaces::msg::{BaseCommand, GroundTruth, Header, Tick};
use interfaces::robot_model::BodyVelocity;
use recorder::{Recording, RecordingOptions, RecordingSetup, RobotFrames};

const STEP_NS: u64 = 33_300_000;

fn recording(compression: Option<mcap::Compression>, ticks: u64) -> Result<Vec<u8>, String> {
    let setup = RecordingSetup {
        manifest_toml: "name = \"seed\"\nmode = \"lockstep\"\n".into(),
        seed: 1,
        software_version: "fuzz seed".into(),
        robots: vec![RobotFrames::new("leader")],
        world_obstacles: Vec::new(),
    };
    let options = RecordingOptions {
        compression,
        chunk_size_bytes: 1024,
        flush_interval_ns: 100_000_000,
        ..RecordingOptions::default()
    };
    let e = |e: recorder::RecordError| e.to_string();
    let mut rec = Recording::new(Cursor::new(Vec::new()), &setup, &options).map_err(e)?;
    for k in 0..ticks {
        let t = k * STEP_NS;
        let header = Header {
            stamp_ns: t,
            seq: k,
            ..Header::EMPTY
        };
        let velocity = BodyVelocity {
            v_mps: 0.3,
            omega_radps: -0.1,
        };
        if k % 4 == 0 {
            let mut truth = GroundTruth::empty();
            truth.header = header;
            truth
                .push(Pose2::new(0.1 * k as f64, 0.0, 0.0), velocity, false)
                .map_err(|e| format!("{e:?}"))?;
            rec.record("sim/truth", &truth, t).map_err(e)?;
        }
        let cmd = BaseCommand::new(header, velocity);
        rec.record("leader/cmd", &cmd, t).map_err(e)?;
        let tick = Tick {
            header,
            step: k,
            period_ns: STEP_NS,
        };
        rec.record("sim/clock", &tick, t).map_err(e)?;
    }
    let (out, _) = rec.finish().map_err(e)?;
    Ok(out.into_inner())
}

fn main() -> Result<(), String> {
    let dir = PathBuf::from(
        std::env::args()
            .nth(1)
            .ok_or("usage: fuzz_seeds DIR (the corpus directory to write)")?,
    );
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let lz4 = recording(Some(mcap::Compression::Lz4), 12)?;
    let summary = mcap::Summary::read(&lz4)
        .map_err(|e| e.to_string())?
        .ok_or("no summary")?;
    let chunks = &summary.chunk_indexes;
    let swapped = match (chunks.get(1), chunks.get(2)) {
        (Some(a), Some(b)) => recorder::testing::swap_chunks(&lz4, a, b),
        _ => None,
    }
    .ok_or("fewer than 3 chunks")?;
    let seeds = [
        ("lz4.mcap", lz4.clone()),
        ("zstd.mcap", recording(Some(mcap::Compression::Zstd), 8)?),
        ("none.mcap", recording(None, 6)?),
        ("cut.mcap", lz4[..lz4.len() * 2 / 3].to_vec()),
        ("trailing.mcap", [&lz4[..], b"after the end"].concat()),
        ("swapped.mcap", swapped),
    ];
    for (name, bytes) in seeds {
        let path = dir.join(name);
        std::fs::write(&path, &bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        println!("{}: {} bytes", path.display(), bytes.len());
    }
    Ok(())
}
