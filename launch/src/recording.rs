//! Where a launch records to. `--record PATH` records there (adding a recorder
//! process if the manifest has none); without it, a manifest that has a
//! recorder process but gives it no `path` records to
//! `runs/<name>-<UTC time>.mcap`. The recorder is started first, so that it
//! hears the first step.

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

    #[test]
    fn utc_stamps_look_like_dates() {
        let s = utc_stamp();
        assert_eq!(s.len(), 15, "{s}");
        assert!(s.starts_with("20") && s.as_bytes()[8] == b'-', "{s}");
    }
}
