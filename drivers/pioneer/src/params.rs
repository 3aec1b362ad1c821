//! The `pioneer` node's parameters (`[process.<name>.params]`), typed, unknown
//! keys rejected, and checked by [`PioneerParams::validate`].

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::device::{DeviceConfig, MotionLimits};
use crate::transport::{DEFAULT_BAUD, DEFAULT_TCP_PORT, Endpoint};

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PioneerParams {
    /// Serial device of the robot (e.g. `/dev/ttyUSB0`). Exactly one of
    /// `device` and `tcp` is given.
    #[serde(default)]
    pub device: Option<String>,
    /// TCP address (`host:port`, or `host` for port 8101): MobileSim or a
    /// serial-to-TCP bridge.
    #[serde(default)]
    pub tcp: Option<String>,
    /// Connect baud rate (ARIA connects at 9600, docs/protocols.md §2.1).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// After the handshake, switch to this baud with HOSTBAUD (38400 for a
    /// P3-AT), falling back to `baud` if no packet arrives (docs/protocols.md
    /// §2.1). Serial only; `None`: stay at `baud`.
    #[serde(default)]
    pub switch_baud: Option<u32>,
    /// Host-side command timeout: with no `{robot}/cmd` for this long the robot
    /// is stopped (docs/protocols.md §4.2 item 1). Must be shorter than the
    /// firmware watchdog (checked when CONFIG reports it).
    #[serde(default = "default_cmd_timeout_s")]
    pub cmd_timeout_s: f64,
    /// No SIP for this long: the link is considered lost; stop, reconnect.
    #[serde(default = "default_silence_timeout_s")]
    pub silence_timeout_s: f64,
    /// How long each handshake step waits for its reply (ARIA: 1 s).
    #[serde(default = "default_reply_timeout_s")]
    pub reply_timeout_s: f64,
    /// Back-off between reconnect attempts: first, then doubled up to the max.
    #[serde(default = "default_reconnect_s")]
    pub reconnect_backoff_s: f64,
    #[serde(default = "default_reconnect_max_s")]
    pub reconnect_backoff_max_s: f64,
    /// Bad checksums within `checksum_window_s` that count as a broken link.
    #[serde(default = "default_max_bad")]
    pub max_bad_checksums: u32,
    #[serde(default = "default_checksum_window_s")]
    pub checksum_window_s: f64,
    /// Enable the motors after connecting (docs/protocols.md §4.2 item 5).
    #[serde(default = "default_true")]
    pub enable_motors: bool,
    /// Command limits (also capped by the robot's CONFIG and the manifest's URDF).
    #[serde(default = "default_v_max")]
    pub v_max_mps: f64,
    #[serde(default = "default_omega_max")]
    pub omega_max_radps: f64,
    /// Accelerations sent with SETA / SETRA (ARIA p3at: 300 mm/s², 100 °/s²).
    #[serde(default = "default_trans_accel")]
    pub trans_accel_mps2: f64,
    #[serde(default = "default_trans_accel")]
    pub trans_decel_mps2: f64,
    #[serde(default = "default_rot_accel")]
    pub rot_accel_radps2: f64,
    #[serde(default = "default_rot_accel")]
    pub rot_decel_radps2: f64,
}

fn default_baud() -> u32 {
    DEFAULT_BAUD
}
fn default_cmd_timeout_s() -> f64 {
    0.5
}
fn default_silence_timeout_s() -> f64 {
    1.0
}
fn default_reply_timeout_s() -> f64 {
    1.0
}
fn default_reconnect_s() -> f64 {
    0.25
}
fn default_reconnect_max_s() -> f64 {
    4.0
}
fn default_max_bad() -> u32 {
    20
}
fn default_checksum_window_s() -> f64 {
    2.0
}
fn default_true() -> bool {
    true
}
fn default_v_max() -> f64 {
    0.7
}
fn default_omega_max() -> f64 {
    140f64.to_radians()
}
fn default_trans_accel() -> f64 {
    0.3
}
fn default_rot_accel() -> f64 {
    100f64.to_radians()
}

impl Default for PioneerParams {
    fn default() -> Self {
        PioneerParams {
            device: None,
            tcp: None,
            baud: default_baud(),
            switch_baud: None,
            cmd_timeout_s: default_cmd_timeout_s(),
            silence_timeout_s: default_silence_timeout_s(),
            reply_timeout_s: default_reply_timeout_s(),
            reconnect_backoff_s: default_reconnect_s(),
            reconnect_backoff_max_s: default_reconnect_max_s(),
            max_bad_checksums: default_max_bad(),
            checksum_window_s: default_checksum_window_s(),
            enable_motors: true,
            v_max_mps: default_v_max(),
            omega_max_radps: default_omega_max(),
            trans_accel_mps2: default_trans_accel(),
            trans_decel_mps2: default_trans_accel(),
            rot_accel_radps2: default_rot_accel(),
            rot_decel_radps2: default_rot_accel(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("give exactly one of `device` (serial) and `tcp`")]
    Endpoint,
    #[error(
        "{what} = {value} is not a baud rate ARCOS supports (9600, 19200, 38400, 57600, 115200)"
    )]
    Baud { what: &'static str, value: u32 },
    #[error("{what} = {value} must be finite and > 0")]
    NotPositive { what: &'static str, value: f64 },
    #[error("{what} = {value} must be {bound}")]
    Range {
        what: &'static str,
        value: f64,
        bound: &'static str,
    },
    #[error("`switch_baud` needs a serial `device`")]
    SwitchOnTcp,
}

impl PioneerParams {
    pub fn validate(&self) -> Result<(), ParamsError> {
        if self.device.is_some() == self.tcp.is_some() {
            return Err(ParamsError::Endpoint);
        }
        if crate::codec::host_baud_index(self.baud).is_none() {
            return Err(ParamsError::Baud {
                what: "baud",
                value: self.baud,
            });
        }
        if let Some(b) = self.switch_baud {
            if crate::codec::host_baud_index(b).is_none() {
                return Err(ParamsError::Baud {
                    what: "switch_baud",
                    value: b,
                });
            }
            if self.tcp.is_some() {
                return Err(ParamsError::SwitchOnTcp);
            }
        }
        let positive = [
            ("cmd_timeout_s", self.cmd_timeout_s),
            ("silence_timeout_s", self.silence_timeout_s),
            ("reply_timeout_s", self.reply_timeout_s),
            ("reconnect_backoff_s", self.reconnect_backoff_s),
            ("reconnect_backoff_max_s", self.reconnect_backoff_max_s),
            ("checksum_window_s", self.checksum_window_s),
            ("v_max_mps", self.v_max_mps),
            ("omega_max_radps", self.omega_max_radps),
            ("trans_accel_mps2", self.trans_accel_mps2),
            ("trans_decel_mps2", self.trans_decel_mps2),
            ("rot_accel_radps2", self.rot_accel_radps2),
            ("rot_decel_radps2", self.rot_decel_radps2),
        ];
        for (what, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ParamsError::NotPositive { what, value });
            }
        }
        // A P3-AT tops out at 1.2 m/s and 300 °/s (docs/protocols.md §2.7).
        let bounded = [
            (
                "v_max_mps",
                self.v_max_mps,
                1.2,
                "<= 1.2 (the P3-AT's MaxVelocity)",
            ),
            (
                "omega_max_radps",
                self.omega_max_radps,
                300f64.to_radians(),
                "<= 5.236 (300 °/s, the P3-AT's MaxRVelocity)",
            ),
            ("cmd_timeout_s", self.cmd_timeout_s, 5.0, "<= 5 s"),
            (
                "reconnect_backoff_s",
                self.reconnect_backoff_s,
                self.reconnect_backoff_max_s,
                "<= reconnect_backoff_max_s",
            ),
        ];
        for (what, value, max, bound) in bounded {
            if value > max {
                return Err(ParamsError::Range { what, value, bound });
            }
        }
        if self.silence_timeout_s <= 0.2 {
            return Err(ParamsError::Range {
                what: "silence_timeout_s",
                value: self.silence_timeout_s,
                bound: "> 0.2 s (two SIP periods)",
            });
        }
        if self.max_bad_checksums == 0 {
            return Err(ParamsError::Range {
                what: "max_bad_checksums",
                value: 0.0,
                bound: ">= 1",
            });
        }
        Ok(())
    }

    pub fn endpoint(&self) -> Endpoint {
        match (&self.device, &self.tcp) {
            (Some(path), _) => Endpoint::Serial {
                path: path.clone(),
                baud: self.baud,
            },
            (None, Some(address)) => Endpoint::Tcp {
                address: if address.contains(':') {
                    address.clone()
                } else {
                    format!("{address}:{DEFAULT_TCP_PORT}")
                },
            },
            (None, None) => Endpoint::Tcp {
                address: format!("localhost:{DEFAULT_TCP_PORT}"),
            },
        }
    }

    /// The device configuration, with the command limits capped by `urdf`
    /// (the manifest robot's limits, if the driver runs in a stack).
    pub fn device_config(
        &self,
        urdf: Option<interfaces::robot_model::VelocityLimits>,
    ) -> DeviceConfig {
        let secs = Duration::from_secs_f64;
        let (mut v_max, mut omega_max) = (self.v_max_mps, self.omega_max_radps);
        if let Some(l) = urdf {
            v_max = v_max.min(l.v_max_mps.max(-l.v_min_mps));
            omega_max = omega_max.min(l.omega_max_radps);
        }
        DeviceConfig {
            endpoint: self.endpoint(),
            switch_baud: self.switch_baud,
            cmd_timeout: secs(self.cmd_timeout_s),
            silence_timeout: secs(self.silence_timeout_s),
            reply_timeout: secs(self.reply_timeout_s),
            reconnect_backoff: secs(self.reconnect_backoff_s),
            reconnect_backoff_max: secs(self.reconnect_backoff_max_s),
            max_bad_checksums: self.max_bad_checksums,
            checksum_window: secs(self.checksum_window_s),
            enable_motors: self.enable_motors,
            limits: MotionLimits {
                v_max_mps: v_max,
                omega_max_radps: omega_max,
                trans_accel_mps2: self.trans_accel_mps2,
                trans_decel_mps2: self.trans_decel_mps2,
                rot_accel_radps2: self.rot_accel_radps2,
                rot_decel_radps2: self.rot_decel_radps2,
            },
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<PioneerParams, String> {
        let p: PioneerParams = toml::from_str(text).map_err(|e| e.to_string())?;
        p.validate().map_err(|e| e.to_string())?;
        Ok(p)
    }

    #[test]
    fn defaults_are_the_safe_ones() {
        let p = parse("device = \"/dev/ttyUSB0\"").unwrap();
        assert_eq!(p.cmd_timeout_s, 0.5);
        assert_eq!(p.baud, 9600);
        assert_eq!(
            p.endpoint(),
            Endpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 9600
            }
        );
        let p = parse("tcp = \"localhost\"").unwrap();
        assert_eq!(
            p.endpoint(),
            Endpoint::Tcp {
                address: "localhost:8101".into()
            }
        );
    }

    #[test]
    fn bad_parameters_are_refused() {
        assert!(parse("").is_err(), "no endpoint");
        assert!(
            parse("device = \"a\"\ntcp = \"b\"").is_err(),
            "two endpoints"
        );
        assert!(parse("device = \"a\"\nbaud = 1234").is_err());
        assert!(parse("tcp = \"b\"\nswitch_baud = 38400").is_err());
        assert!(parse("device = \"a\"\ncmd_timeout_s = 0.0").is_err());
        assert!(parse("device = \"a\"\nv_max_mps = 3.0").is_err());
        assert!(parse("device = \"a\"\nv_max_mps = nan").is_err());
        assert!(parse("device = \"a\"\nspeed = 1").is_err(), "unknown key");
    }

    #[test]
    fn urdf_limits_cap_the_commands() {
        let p = parse("device = \"a\"").unwrap();
        let urdf = interfaces::robot_model::VelocityLimits::new(-0.2, 0.4, 1.0).unwrap();
        let c = p.device_config(Some(urdf));
        assert_eq!(c.limits.v_max_mps, 0.4);
        assert_eq!(c.limits.omega_max_radps, 1.0);
    }
}
