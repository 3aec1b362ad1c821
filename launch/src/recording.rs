//! Where a launch records to. `--record PATH` records there (adding a recorder
//! process if the manifest has none); without it, a manifest that has a
//! recorder process but gives it no `path` records to
//! `runs/<name>-<UTC time>.mcap`. The recorder is started first, so that it
//! hears the first step.
//!
//! A recorder never overwrites: restarted within a launch, it writes the
//! run's next segment beside the path (`run.1.mcap`, …). A new launch is a
//! new run: [`replace_earlier`] removes an earlier run's files at the path
//! first (as a launch always replaced the file it records to), so that no
//! stale segment is read as part of the new run.

use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::manifest::{Manifest, Process, RestartPolicy};

pub const RECORDER_KIND: &str = "recorder";

/// Decides the recording's path, writes it into the recorder's params, and
/// returns it (`None`: this launch does not record).
pub fn plan(manifest: &mut Manifest, record: Option<&Path>) -> Option<PathBuf> {
    let index = match manifest
        .processes
        .iter()
        .position(|p| p.kind == RECORDER_KIND)
    {
        Some(i) => i,
        None if record.is_some() => {
            manifest.processes.insert(
                0,
                Process {
                    name: "recorder".to_owned(),
                    kind: RECORDER_KIND.to_owned(),
                    robot: None,
                    domain: None,
                    after: Vec::new(),
                    required: true,
                    ends_stack: false,
                    ready_timeout: Duration::from_secs(10),
                    restart: RestartPolicy::Never,
                    realtime: None,
                    params: toml::Table::new(),
                },
            );
            0
        }
        None => return None,
    };
    let given = manifest.processes[index]
        .params
        .get("path")
        .and_then(|v| v.as_str())
        .map(PathBuf::from);
    let path = match (record, given) {
        (Some(path), _) => path.to_path_buf(),
        (None, Some(path)) => path,
        (None, None) => {
            PathBuf::from("runs").join(format!("{}-{}.mcap", manifest.name, utc_stamp()))
        }
    };
    let path = std::path::absolute(&path).unwrap_or(path);
    manifest.processes[index].params.insert(
        "path".to_owned(),
        toml::Value::String(path.display().to_string()),
    );
    // First to start: it must hear the first step.
    let recorder = manifest.processes.remove(index);
    manifest.processes.insert(0, recorder);
    Some(path)
}

/// Removes the files of an earlier run recorded at `path` (the path and its
/// later segments), saying so; returns how many there were.
pub fn replace_earlier(path: &Path) -> anyhow::Result<usize> {
    use anyhow::Context;
    let earlier = recorder::existing_segments(path);
    for file in &earlier {
        std::fs::remove_file(file)
            .with_context(|| format!("remove the earlier recording {}", file.display()))?;
    }
    if !earlier.is_empty() {
        tracing::info!(
            "{} held an earlier run's recording ({} file(s)): replaced",
            path.display(),
            earlier.len()
        );
    }
    Ok(earlier.len())
}

/// `YYYYMMDD-HHMMSS` in UTC (only ever in a file name, never in a recording).
fn utc_stamp() -> String {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil from days (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An earlier run's file and segments go; nothing else beside them.
    #[test]
    fn a_new_launch_replaces_the_earlier_runs_segments_only() {
        let dir = std::env::temp_dir().join(format!("echelon-replace-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        for name in [
            "run.mcap",
            "run.1.mcap",
            "run.2.mcap",
            "run.4.mcap",
            "other.mcap",
        ] {
            std::fs::write(dir.join(name), b"x").unwrap();
        }
        assert_eq!(replace_earlier(&path).unwrap(), 3);
        let mut left: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        left.sort();
        assert_eq!(left, ["other.mcap", "run.4.mcap"]);
        assert_eq!(replace_earlier(&path).unwrap(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn utc_stamps_look_like_dates() {
        let s = utc_stamp();
        assert_eq!(s.len(), 15, "{s}");
        assert!(s.starts_with("20") && s.as_bytes()[8] == b'-', "{s}");
    }
}
