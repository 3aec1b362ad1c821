//! The `hokuyo` node's parameters (`[process.NAME.params]`): where the sensor
//! is, the scan window, and every deadline of the driver (docs/protocols.md
//! §5 item 1: deadlines everywhere).

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::device::DeviceConfig;
use crate::timesync::SyncConfig;
use crate::transport::{DEFAULT_TCP_PORT, Endpoint};

/// Parameters of the Hokuyo driver. Give exactly one of `device` and `tcp`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HokuyoParams {
    /// Serial device of a USB UTM-30LX, best a stable
    /// `/dev/serial/by-id/usb-Hokuyo_…` link (docs/protocols.md §4.1 #6).
    #[serde(default)]
    pub device: Option<String>,
    /// `host[:port]` of a UTM-30LX-EW (port 10940 if not given).
    #[serde(default)]
    pub tcp: Option<String>,
    /// Serial baud rate (USB-CDC ignores it; urg_node2's default).
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Beam window in the laser frame, degrees; default the sensor's whole
    /// range from PP. The launcher fills them from the URDF's laser.
    #[serde(default)]
    pub angle_min_deg: Option<f64>,
    #[serde(default)]
    pub angle_max_deg: Option<f64>,
    /// Adjacent steps merged into one beam (1..=99).
    #[serde(default = "default_cluster")]
    pub cluster: u8,
    /// Reply to one command during connect.
    #[serde(default = "default_reply_ms")]
    pub reply_timeout_ms: u64,
    /// TCP connect.
    #[serde(default = "default_connect_ms")]
    pub connect_timeout_ms: u64,
    /// No frame for this long: restart the stream.
    #[serde(default = "default_scan_timeout_ms")]
    pub scan_timeout_ms: u64,
    /// A scan older than this on arrival is stale and dropped; no fresh scan
    /// published for this long is reported as stale.
    #[serde(default = "default_stale_ms")]
    pub stale_ms: u64,
    /// Drain after QT: ends after this much silence.
    #[serde(default = "default_drain_quiet_ms")]
    pub drain_quiet_ms: u64,
    #[serde(default = "default_error_window_ms")]
    pub error_window_ms: u64,
    /// Errors within the window that restart the stream.
    #[serde(default = "default_error_limit")]
    pub error_limit: usize,
    /// Restarts within the window that re-open the link.
    #[serde(default = "default_restart_limit")]
    pub restart_limit: usize,
    #[serde(default = "default_backoff_min_ms")]
    pub backoff_min_ms: u64,
    #[serde(default = "default_backoff_max_ms")]
    pub backoff_max_ms: u64,
    /// A time-stamp disagreement beyond this is a clock warp (urg_node2: 100 ms).
    #[serde(default = "default_warp_ms")]
    pub warp_ms: u64,
    /// Fixed transport latency subtracted from stamps (USB ≈ 1 ms).
    #[serde(default)]
    pub latency_ms: f64,
}

fn default_baud() -> u32 {
    115_200
}
fn default_cluster() -> u8 {
    1
}
fn default_reply_ms() -> u64 {
    500
}
fn default_connect_ms() -> u64 {
    1000
}
fn default_scan_timeout_ms() -> u64 {
    250
}
fn default_stale_ms() -> u64 {
    100
}
fn default_drain_quiet_ms() -> u64 {
    60
}
fn default_error_window_ms() -> u64 {
    5000
}
fn default_error_limit() -> usize {
    4
}
fn default_restart_limit() -> usize {
    2
}
fn default_backoff_min_ms() -> u64 {
    100
}
fn default_backoff_max_ms() -> u64 {
    5000
}
fn default_warp_ms() -> u64 {
    100
}

/// A parameter that cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("give exactly one of `device` (serial) and `tcp` (address)")]
    Endpoint,
    #[error("{what} must be in {range}, got {value}")]
    Range {
        what: &'static str,
        value: f64,
        range: &'static str,
    },
}

impl HokuyoParams {
    /// Parameters for a serial device with every default.
    pub fn serial(path: &str) -> Self {
        Self::from_endpoint(Some(path.to_owned()), None)
    }

    /// Parameters for a TCP sensor with every default.
    pub fn tcp(address: &str) -> Self {
        Self::from_endpoint(None, Some(address.to_owned()))
    }

    fn from_endpoint(device: Option<String>, tcp: Option<String>) -> Self {
        HokuyoParams {
            device,
            tcp,
            baud: default_baud(),
            angle_min_deg: None,
            angle_max_deg: None,
            cluster: default_cluster(),
            reply_timeout_ms: default_reply_ms(),
            connect_timeout_ms: default_connect_ms(),
            scan_timeout_ms: default_scan_timeout_ms(),
            stale_ms: default_stale_ms(),
            drain_quiet_ms: default_drain_quiet_ms(),
            error_window_ms: default_error_window_ms(),
            error_limit: default_error_limit(),
            restart_limit: default_restart_limit(),
            backoff_min_ms: default_backoff_min_ms(),
            backoff_max_ms: default_backoff_max_ms(),
            warp_ms: default_warp_ms(),
            latency_ms: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), ParamsError> {
        if self.device.is_some() == self.tcp.is_some()
            || self.device.as_deref().is_some_and(str::is_empty)
            || self.tcp.as_deref().is_some_and(str::is_empty)
        {
            return Err(ParamsError::Endpoint);
        }
        let range = |what, value: f64, ok: bool, range| {
            if ok {
                Ok(())
            } else {
                Err(ParamsError::Range { what, value, range })
            }
        };
        range("baud", f64::from(self.baud), self.baud > 0, "> 0")?;
        range(
            "cluster",
            f64::from(self.cluster),
            (1..=99).contains(&self.cluster),
            "1..=99",
        )?;
        for (what, angle) in [
            ("angle_min_deg", self.angle_min_deg),
            ("angle_max_deg", self.angle_max_deg),
        ] {
            if let Some(a) = angle {
                range(
                    what,
                    a,
                    a.is_finite() && (-180.0..=180.0).contains(&a),
                    "[-180, 180]",
                )?;
            }
        }
        if let (Some(lo), Some(hi)) = (self.angle_min_deg, self.angle_max_deg) {
            range("angle_min_deg", lo, lo < hi, "< angle_max_deg")?;
        }
        for (what, ms) in [
            ("reply_timeout_ms", self.reply_timeout_ms),
            ("connect_timeout_ms", self.connect_timeout_ms),
            ("scan_timeout_ms", self.scan_timeout_ms),
            ("stale_ms", self.stale_ms),
            ("drain_quiet_ms", self.drain_quiet_ms),
            ("error_window_ms", self.error_window_ms),
            ("backoff_min_ms", self.backoff_min_ms),
            ("warp_ms", self.warp_ms),
        ] {
            range(what, ms as f64, (1..=60_000).contains(&ms), "1..=60000")?;
        }
        range(
            "backoff_max_ms",
            self.backoff_max_ms as f64,
            self.backoff_max_ms >= self.backoff_min_ms && self.backoff_max_ms <= 600_000,
            "backoff_min_ms..=600000",
        )?;
        range(
            "error_limit",
            self.error_limit as f64,
            self.error_limit >= 1,
            ">= 1",
        )?;
        range(
            "latency_ms",
            self.latency_ms,
            self.latency_ms.is_finite() && (0.0..1000.0).contains(&self.latency_ms),
            "[0, 1000)",
        )?;
        Ok(())
    }

    /// Where to connect.
    pub fn endpoint(&self) -> Result<Endpoint, ParamsError> {
        match (&self.device, &self.tcp) {
            (Some(path), None) => Ok(Endpoint::Serial {
                path: path.clone(),
                baud: self.baud,
            }),
            (None, Some(address)) => {
                // An address without a port gets the -EW's (a bare IPv6
                // address must be bracketed: `[::1]`).
                let has_port = address.rsplit_once(':').is_some_and(|(host, port)| {
                    !host.ends_with(':') && port.parse::<u16>().is_ok() && !address.ends_with(']')
                });
                let address = if has_port {
                    address.clone()
                } else {
                    format!("{address}:{DEFAULT_TCP_PORT}")
                };
                Ok(Endpoint::Tcp {
                    address,
                    connect_timeout: Duration::from_millis(self.connect_timeout_ms),
                })
            }
            _ => Err(ParamsError::Endpoint),
        }
    }

    /// The device state machine's configuration.
    pub fn device_config(&self) -> DeviceConfig {
        let ms = Duration::from_millis;
        DeviceConfig {
            angle_min_rad: self.angle_min_deg.map(f64::to_radians),
            angle_max_rad: self.angle_max_deg.map(f64::to_radians),
            cluster: self.cluster,
            reply_timeout: ms(self.reply_timeout_ms),
            scan_timeout: ms(self.scan_timeout_ms),
            drain_quiet: ms(self.drain_quiet_ms),
            drain_max: ms(self
                .drain_quiet_ms
                .saturating_mul(6)
                .max(self.reply_timeout_ms)),
            max_age: ms(self.stale_ms),
            error_window: ms(self.error_window_ms),
            error_limit: self.error_limit,
            restart_limit: self.restart_limit,
            backoff_min: ms(self.backoff_min_ms),
            backoff_max: ms(self.backoff_max_ms),
            latency: Duration::from_secs_f64(self.latency_ms / 1000.0),
            sync: SyncConfig {
                warp_ns: self.warp_ms * 1_000_000,
                ..SyncConfig::default()
            },
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    #[test]
    fn defaults_are_valid_and_unknown_keys_refused() {
        let p: HokuyoParams = toml::from_str("device = '/dev/ttyACM0'").unwrap();
        assert!(p.validate().is_ok());
        assert_eq!(p.baud, 115_200);
        assert!(toml::from_str::<HokuyoParams>("device = 'x'\nbaudrate = 9600").is_err());
    }

    #[test]
    fn exactly_one_endpoint_and_ranges_are_checked() {
        let p: HokuyoParams = toml::from_str("").unwrap();
        assert_eq!(p.validate(), Err(ParamsError::Endpoint));
        let p: HokuyoParams = toml::from_str("device = 'a'\ntcp = 'b'").unwrap();
        assert_eq!(p.validate(), Err(ParamsError::Endpoint));
        let p: HokuyoParams = toml::from_str("device = 'a'\ncluster = 0").unwrap();
        assert!(p.validate().unwrap_err().to_string().contains("cluster"));
        let p: HokuyoParams =
            toml::from_str("device = 'a'\nangle_min_deg = 10.0\nangle_max_deg = -10.0").unwrap();
        assert!(p.validate().is_err());
        let p: HokuyoParams = toml::from_str("device = 'a'\nscan_timeout_ms = 0").unwrap();
        assert!(
            p.validate()
                .unwrap_err()
                .to_string()
                .contains("scan_timeout_ms")
        );
    }

    #[test]
    fn a_tcp_address_without_port_gets_10940() {
        let port = |a: &str| match HokuyoParams::tcp(a).endpoint().unwrap() {
            Endpoint::Tcp { address, .. } => address,
            Endpoint::Serial { .. } => String::new(),
        };
        assert_eq!(port("192.168.0.10"), "192.168.0.10:10940");
        assert_eq!(port("192.168.0.10:1234"), "192.168.0.10:1234");
        assert_eq!(port("[::1]"), "[::1]:10940");
        assert_eq!(port("[::1]:5"), "[::1]:5");
    }
}
