//! The `zed` node's parameters (`[process.NAME.params]`). The camera's mount, range
//! limits and field of view come from the robot's URDF through the launcher
//! (`launch/src/scenario.rs` `camera`); a value given here overrides the URDF's.

use std::net::SocketAddr;

use interfaces::geometry::Pose2;
use serde::{Deserialize, Serialize};

use crate::adapter::AdapterConfig;

/// What the URDF says about the camera (the launcher resolves it; this crate does
/// not read URDFs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraView {
    /// Pose of the camera frame in the body frame.
    pub mount: Pose2,
    pub range_min_m: f64,
    pub range_max_m: f64,
    pub hfov_rad: f64,
}

mod defaults {
    pub fn bind() -> String {
        // Loopback: the sender runs on the robot's computer, and nothing off the
        // robot should be able to inject a leader.
        "127.0.0.1:5560".to_owned()
    }
    pub fn camera_timeout_ms() -> u64 {
        // Six frames at 30 Hz, two at the ~10 Hz of object detection on a
        // Jetson (docs/protocols.md §4.3 #2).
        250
    }
    pub fn max_frame_age_ms() -> u64 {
        200 // docs/protocols.md §3.6
    }
    pub fn min_confidence() -> u8 {
        50 // the SDK's default detection confidence threshold
    }
    pub fn max_detection_age_ms() -> u32 {
        100
    }
    pub fn reassociation_radius_m() -> f64 {
        0.5
    }
    pub fn max_relative_speed_mps() -> f64 {
        1.5 // v̄_f + v̄_l of Table 4.1
    }
    pub fn leader_timeout_ms() -> u64 {
        1000
    }
}

/// Parameters of the ZED adapter.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ZedParams {
    /// UDP address to receive datagrams on. Loopback unless the sender runs on
    /// another computer; port 0 picks a free port (logged at start).
    #[serde(default = "defaults::bind")]
    pub bind: String,
    /// Camera frame in the body frame: [x_m, y_m, yaw_deg] (default: the URDF's).
    #[serde(default)]
    pub camera_mount: Option<[f64; 3]>,
    /// Range gate (m) (default: the URDF's `<echelon:detection>` range).
    #[serde(default)]
    pub range_min_m: Option<f64>,
    #[serde(default)]
    pub range_max_m: Option<f64>,
    /// Full horizontal field of view (deg) (default: the URDF's `horizontal_fov`).
    #[serde(default)]
    pub hfov_deg: Option<f64>,
    /// No frame from a working camera for this long: the camera is stale, and
    /// an empty detection is published every timeout until it is back.
    #[serde(default = "defaults::camera_timeout_ms")]
    pub camera_timeout_ms: u64,
    /// A frame older than this on arrival is refused.
    #[serde(default = "defaults::max_frame_age_ms")]
    pub max_frame_age_ms: u64,
    /// Lowest confidence (0–100) that counts as a detection.
    #[serde(default = "defaults::min_confidence")]
    pub min_confidence: u8,
    /// Only objects with this label are the leader (default: any).
    #[serde(default)]
    pub label: Option<u8>,
    /// The SDK id to start following (default: the nearest candidate).
    #[serde(default)]
    pub leader_id: Option<i32>,
    /// An object last detected longer ago than this is an SDK prediction.
    #[serde(default = "defaults::max_detection_age_ms")]
    pub max_detection_age_ms: u32,
    /// Re-association radius when the SDK's id changes (m), growing with
    /// `max_relative_speed_mps` × the time since the leader was seen.
    #[serde(default = "defaults::reassociation_radius_m")]
    pub reassociation_radius_m: f64,
    #[serde(default = "defaults::max_relative_speed_mps")]
    pub max_relative_speed_mps: f64,
    /// Unseen this long, the leader's identity is forgotten.
    #[serde(default = "defaults::leader_timeout_ms")]
    pub leader_timeout_ms: u64,
}

impl Default for ZedParams {
    fn default() -> Self {
        ZedParams {
            bind: defaults::bind(),
            camera_mount: None,
            range_min_m: None,
            range_max_m: None,
            hfov_deg: None,
            camera_timeout_ms: defaults::camera_timeout_ms(),
            max_frame_age_ms: defaults::max_frame_age_ms(),
            min_confidence: defaults::min_confidence(),
            label: None,
            leader_id: None,
            max_detection_age_ms: defaults::max_detection_age_ms(),
            reassociation_radius_m: defaults::reassociation_radius_m(),
            max_relative_speed_mps: defaults::max_relative_speed_mps(),
            leader_timeout_ms: defaults::leader_timeout_ms(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("bind = {0:?}: not an IP address and port")]
    Bind(String),
    #[error("{key} = {value}: {expected}")]
    Invalid {
        key: &'static str,
        value: String,
        expected: &'static str,
    },
    #[error(
        "no {0}: give it in the parameters, or run the node for a robot whose URDF has a leader-detection camera"
    )]
    Missing(&'static str),
}

fn invalid(key: &'static str, value: impl ToString, expected: &'static str) -> ParamsError {
    ParamsError::Invalid {
        key,
        value: value.to_string(),
        expected,
    }
}

impl ZedParams {
    /// Checks every value that is given (the URDF's are checked by its reader).
    pub fn validate(&self) -> Result<(), ParamsError> {
        self.bind_addr()?;
        if let Some(m) = self.camera_mount
            && m.iter().any(|v| !v.is_finite())
        {
            return Err(invalid("camera_mount", format!("{m:?}"), "finite numbers"));
        }
        for (key, value) in [
            ("range_min_m", self.range_min_m),
            ("range_max_m", self.range_max_m),
        ] {
            if let Some(v) = value
                && !(v.is_finite() && v >= 0.0)
            {
                return Err(invalid(key, v, "a finite range ≥ 0 m"));
            }
        }
        if let (Some(lo), Some(hi)) = (self.range_min_m, self.range_max_m)
            && lo >= hi
        {
            return Err(invalid("range_min_m", lo, "less than range_max_m"));
        }
        if let Some(f) = self.hfov_deg
            && !(f > 0.0 && f <= 360.0)
        {
            return Err(invalid("hfov_deg", f, "in (0, 360] deg"));
        }
        for (key, value) in [
            ("camera_timeout_ms", self.camera_timeout_ms),
            ("max_frame_age_ms", self.max_frame_age_ms),
            ("leader_timeout_ms", self.leader_timeout_ms),
        ] {
            if value == 0 {
                return Err(invalid(key, value, "> 0 ms"));
            }
        }
        if self.min_confidence > 100 {
            return Err(invalid("min_confidence", self.min_confidence, "0–100"));
        }
        if !(self.reassociation_radius_m.is_finite() && self.reassociation_radius_m > 0.0) {
            return Err(invalid(
                "reassociation_radius_m",
                self.reassociation_radius_m,
                "a finite radius > 0 m",
            ));
        }
        if !(self.max_relative_speed_mps.is_finite() && self.max_relative_speed_mps >= 0.0) {
            return Err(invalid(
                "max_relative_speed_mps",
                self.max_relative_speed_mps,
                "a finite speed ≥ 0 m/s",
            ));
        }
        Ok(())
    }

    pub fn bind_addr(&self) -> Result<SocketAddr, ParamsError> {
        self.bind
            .parse()
            .map_err(|_| ParamsError::Bind(self.bind.clone()))
    }

    /// The adapter's configuration: these parameters over the URDF's camera.
    pub fn config(&self, urdf: Option<CameraView>) -> Result<AdapterConfig, ParamsError> {
        self.validate()?;
        let mount = match (self.camera_mount, urdf) {
            (Some([x, y, yaw_deg]), _) => Pose2::new(x, y, yaw_deg.to_radians()),
            (None, Some(view)) => view.mount,
            (None, None) => return Err(ParamsError::Missing("camera_mount")),
        };
        let pick = |given: Option<f64>, from_urdf: Option<f64>, name| {
            given.or(from_urdf).ok_or(ParamsError::Missing(name))
        };
        let range_min_m = pick(self.range_min_m, urdf.map(|v| v.range_min_m), "range_min_m")?;
        let range_max_m = pick(self.range_max_m, urdf.map(|v| v.range_max_m), "range_max_m")?;
        let hfov_rad = pick(
            self.hfov_deg.map(f64::to_radians),
            urdf.map(|v| v.hfov_rad),
            "hfov_deg",
        )?;
        if range_min_m >= range_max_m {
            return Err(invalid(
                "range_min_m",
                range_min_m,
                "less than range_max_m (after the URDF's values)",
            ));
        }
        let ms = |v: u64| v.saturating_mul(1_000_000);
        Ok(AdapterConfig {
            mount,
            range_min_m,
            range_max_m,
            hfov_rad,
            min_confidence: self.min_confidence,
            label: self.label,
            leader_id: self.leader_id,
            max_frame_age_ns: ms(self.max_frame_age_ms),
            max_detection_age_ms: self.max_detection_age_ms,
            reassociation_radius_m: self.reassociation_radius_m,
            max_relative_speed_mps: self.max_relative_speed_mps,
            leader_timeout_ns: ms(self.leader_timeout_ms),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ZedParams, String> {
        let p: ZedParams = toml::from_str(text).map_err(|e| e.to_string())?;
        p.validate().map_err(|e| e.to_string())?;
        Ok(p)
    }

    #[test]
    fn defaults_bind_to_loopback_and_take_the_camera_from_the_urdf() {
        let p = parse("").unwrap();
        assert!(p.bind_addr().unwrap().ip().is_loopback());
        assert_eq!(p.config(None), Err(ParamsError::Missing("camera_mount")));
        let urdf = CameraView {
            mount: Pose2::new(0.1, 0.0, 0.2),
            range_min_m: 0.5,
            range_max_m: 6.0,
            hfov_rad: 1.5,
        };
        let c = p.config(Some(urdf)).unwrap();
        assert_eq!(
            (c.mount, c.range_min_m, c.range_max_m, c.hfov_rad),
            (urdf.mount, 0.5, 6.0, 1.5)
        );
        let over = parse("camera_mount = [0.2, -0.1, 90.0]\nrange_max_m = 5.0\nhfov_deg = 100.0")
            .unwrap()
            .config(Some(urdf))
            .unwrap();
        assert_eq!(over.mount, Pose2::new(0.2, -0.1, 90f64.to_radians()));
        assert_eq!((over.range_min_m, over.range_max_m), (0.5, 5.0));
        assert!((over.hfov_rad - 100f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn unknown_keys_and_impossible_values_are_refused() {
        assert!(
            parse("bnid = \"127.0.0.1:1\"")
                .unwrap_err()
                .contains("unknown field")
        );
        for bad in [
            "bind = \"localhost\"",
            "camera_mount = [0.0, nan, 0.0]",
            "range_min_m = 3.0\nrange_max_m = 2.0",
            "range_max_m = -1.0",
            "hfov_deg = 0.0",
            "hfov_deg = 400.0",
            "camera_timeout_ms = 0",
            "max_frame_age_ms = 0",
            "min_confidence = 101",
            "reassociation_radius_m = 0.0",
            "max_relative_speed_mps = inf",
        ] {
            assert!(parse(bad).is_err(), "{bad} was accepted");
        }
    }
}
