//! The virtual leader's parameters (`[process.X.params]`): its start pose and its
//! (v, ω) profile. Defaults: Table 3.1 (v = 0.5 + 0.1 sin(0.1t), ω = 0.01 cos(0.1t)),
//! and the start (0, 0, π/2) that docs/algorithms.md §3 assumes (not printed in the thesis).

use interfaces::geometry::Pose2;
use serde::{Deserialize, Serialize};

use crate::Profile;

/// `mean + amplitude · sin(frequency · t + phase)`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sinusoid {
    pub mean: f64,
    pub amplitude: f64,
    /// rad/s.
    pub frequency_radps: f64,
    /// 90 makes it a cosine.
    pub phase_deg: f64,
}

impl Default for Sinusoid {
    fn default() -> Self {
        Self {
            mean: 0.0,
            amplitude: 0.0,
            frequency_radps: 0.0,
            phase_deg: 0.0,
        }
    }
}

impl Sinusoid {
    #[inline]
    pub fn at(&self, t_s: f64) -> f64 {
        self.mean
            + self.amplitude * (self.frequency_radps * t_s + self.phase_deg.to_radians()).sin()
    }

    fn finite(&self) -> bool {
        [
            self.mean,
            self.amplitude,
            self.frequency_radps,
            self.phase_deg,
        ]
        .iter()
        .all(|x| x.is_finite())
    }

    /// The largest |value| over all t.
    pub fn peak(&self) -> f64 {
        self.mean.abs() + self.amplitude.abs()
    }
}

/// Where the virtual leader starts, in `{g}`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Start {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_deg: f64,
}

impl Default for Start {
    fn default() -> Self {
        Self {
            x_m: 0.0,
            y_m: 0.0,
            theta_deg: 90.0,
        }
    }
}

/// Parameters of a `virtual_leader` process.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    pub start: Start,
    /// v(t) (m/s).
    pub v_mps: Sinusoid,
    /// ω(t) (rad/s).
    pub omega_radps: Sinusoid,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            start: Start::default(),
            // Table 3.1: v = 0.5 + 0.1 sin(0.1 t).
            v_mps: Sinusoid {
                mean: 0.5,
                amplitude: 0.1,
                frequency_radps: 0.1,
                phase_deg: 0.0,
            },
            // Table 3.1: ω = 0.01 cos(0.1 t).
            omega_radps: Sinusoid {
                mean: 0.0,
                amplitude: 0.01,
                frequency_radps: 0.1,
                phase_deg: 90.0,
            },
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("{0} must be finite")]
    NotFinite(&'static str),
    #[error("v_mps reaches {0} m/s: beyond 10 m/s, not a robot formation")]
    TooFast(f64),
}

impl Params {
    pub fn validate(&self) -> Result<(), ParamsError> {
        let s = &self.start;
        if ![s.x_m, s.y_m, s.theta_deg].iter().all(|x| x.is_finite()) {
            return Err(ParamsError::NotFinite("start"));
        }
        if !self.v_mps.finite() {
            return Err(ParamsError::NotFinite("v_mps"));
        }
        if !self.omega_radps.finite() {
            return Err(ParamsError::NotFinite("omega_radps"));
        }
        if self.v_mps.peak() > 10.0 {
            return Err(ParamsError::TooFast(self.v_mps.peak()));
        }
        Ok(())
    }

    pub fn profile(&self) -> Profile {
        Profile {
            v_mps: self.v_mps,
            omega_radps: self.omega_radps,
        }
    }

    pub fn start_pose(&self) -> Pose2 {
        Pose2::new(
            self.start.x_m,
            self.start.y_m,
            self.start.theta_deg.to_radians(),
        )
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn parameters_parse_with_defaults_and_refuse_what_cannot_run() {
        let p: Params = toml::from_str("").unwrap();
        assert_eq!(p, Params::default());
        p.validate().unwrap();
        let p: Params = toml::from_str("start = { x_m = 1.0 }\nv_mps = { mean = 0.3 }").unwrap();
        assert_eq!(p.start.theta_deg, 90.0);
        assert_eq!(p.v_mps.at(5.0), 0.3);
        assert!(toml::from_str::<Params>("speed = 1").is_err());
        assert!(toml::from_str::<Params>("v_mps = { avg = 1 }").is_err());
        let bad: Params = toml::from_str("v_mps = { mean = 20.0 }").unwrap();
        assert!(bad.validate().is_err());
        let bad: Params = toml::from_str("omega_radps = { mean = nan }").unwrap();
        assert!(bad.validate().is_err());
    }
}
