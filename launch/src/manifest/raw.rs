//! The manifest as written: serde structs that reject unknown keys and wrong types, deserialized
//! from the merged document. Defaults and cross-field rules are applied afterwards, once, when
//! they become the typed `Manifest` (see `validate.rs`). Field order here is the order in which
//! "expected one of …" messages list the keys.

use std::collections::BTreeMap;

use serde::Deserialize;
use serde::de::IgnoredAny;

use super::{Mode, Role};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawManifest {
    pub name: String,
    pub mode: Option<Mode>,
    pub seed: Option<u64>,
    pub duration_s: Option<f64>,
    /// Taken out of each file before the merge; declared so that messages list it.
    #[serde(rename = "include")]
    pub _include: Option<IgnoredAny>,
    pub world: Option<String>,
    #[serde(default)]
    pub external: Vec<String>,
    #[serde(default)]
    pub robots: BTreeMap<String, RawRobot>,
    #[serde(default)]
    pub process: BTreeMap<String, RawProcess>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRobot {
    pub urdf: Option<String>,
    pub start: Option<RawStart>,
    pub role: Option<Role>,
    pub leader: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStart {
    pub x_m: Option<f64>,
    pub y_m: Option<f64>,
    pub theta_deg: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawProcess {
    pub kind: String,
    pub robot: Option<String>,
    pub domain: Option<String>,
    #[serde(default)]
    pub after: Vec<String>,
    pub required: Option<bool>,
    pub ends_stack: Option<bool>,
    pub ready_timeout_s: Option<f64>,
    pub restart: Option<RawRestart>,
    pub realtime: Option<RawRealtime>,
    /// `enabled = false` processes are removed before this stage; `true` is accepted here.
    #[serde(rename = "enabled")]
    pub _enabled: Option<bool>,
    pub params: Option<toml::Table>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(super) enum RawPolicy {
    Never,
    OnFailure,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRestart {
    pub policy: Option<RawPolicy>,
    pub max_restarts: Option<u32>,
    pub backoff_ms: Option<u64>,
    pub max_backoff_ms: Option<u64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRealtime {
    pub priority: Option<u8>,
    #[serde(default)]
    pub cpus: Vec<usize>,
    pub lock_memory: Option<bool>,
}
