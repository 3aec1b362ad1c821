//! The `sim` node's parameters (`[process.sim.params]`) and the faults it
//! injects: camera outages (Table 4.1), laser beams that fail for a while (the
//! chapter 3 experiment), odometry slip.

use serde::{Deserialize, Serialize};

/// Parameters of the simulator.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimParams {
    /// Simulation step = control period Ts (docs/algorithms.md §0: 33.3 ms).
    #[serde(default = "default_step_s")]
    pub step_s: f64,
    /// Robots whose `{r}/cmd` the simulator waits for in lockstep (default:
    /// every robot). A robot that is not controlled stands still.
    #[serde(default)]
    pub controlled: Option<Vec<String>>,
    /// Lockstep: how long (wall clock) to wait for a step's commands before the
    /// missing robots are stopped for that step. Real time: a command older
    /// than this is stale and the robot stops.
    #[serde(default = "default_deadline_ms")]
    pub command_deadline_ms: u64,
    /// Lockstep: how long to wait for every controlled robot's command
    /// publisher before the first step (then the run starts anyway).
    #[serde(default = "default_start_timeout_s")]
    pub start_timeout_s: f64,
    /// σ of the additive wheel-speed noise w of eq. (5.1), m/s.
    #[serde(default)]
    pub wheel_noise_stddev_mps: f64,
    /// σ of the encoders' measurement noise, m/s.
    #[serde(default)]
    pub encoder_noise_stddev_mps: f64,
    /// Noise of the localisation stand-in `{r}/pose` (as AMCL would give).
    #[serde(default)]
    pub localisation: LocalisationNoise,
    /// Scheduled camera outages: no leader detection in these windows.
    #[serde(default)]
    pub camera_outages: Vec<Window>,
    /// Laser malfunctions: a fraction of the beams fails in these windows.
    #[serde(default)]
    pub laser_faults: Vec<LaserFault>,
    /// Odometry slip: the wheels turn, the robot moves `factor` as far.
    #[serde(default)]
    pub slips: Vec<Slip>,
    /// Lockstep: how many steps the recorder (if one runs) may lag behind
    /// before the simulator waits for it, so that it never loses a message.
    /// 1..=56: the recorder's queues hold 64 messages a topic, one a step, plus
    /// its commit lag. A wide window lets a recorder at idle priority catch up
    /// in the gaps instead of holding the step: the default is the widest (at
    /// 32, Table 5.1 held up to 225 steps a run for the recorder, 0.36 s; at
    /// 56, none in 9 runs).
    #[serde(default = "default_recorder_window")]
    pub recorder_window_steps: u64,
    /// Replaces the URDF's camera detection values for every robot, e.g. to
    /// run Table 5.1 (1–5 m, 100°) on the P3-AT's ZED description.
    #[serde(default)]
    pub camera: Option<CameraOverride>,
}

/// Camera detection values that override the URDF's (each optional).
#[derive(Debug, Clone, Copy, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraOverride {
    pub range_min_m: Option<f64>,
    pub range_max_m: Option<f64>,
    pub hfov_deg: Option<f64>,
    pub rate_hz: Option<f64>,
    pub range_noise_stddev_m: Option<f64>,
    pub bearing_noise_stddev_deg: Option<f64>,
    pub heading_noise_stddev_deg: Option<f64>,
}

impl CameraOverride {
    /// `spec` with the overridden values.
    pub fn apply(&self, spec: &mut crate::spec::CameraSpec) {
        let set = |target: &mut f64, value: Option<f64>| {
            if let Some(v) = value {
                *target = v;
            }
        };
        set(&mut spec.range_min_m, self.range_min_m);
        set(&mut spec.range_max_m, self.range_max_m);
        set(&mut spec.hfov_rad, self.hfov_deg.map(f64::to_radians));
        set(&mut spec.rate_hz, self.rate_hz);
        set(&mut spec.range_noise_stddev_m, self.range_noise_stddev_m);
        set(
            &mut spec.bearing_noise_stddev_rad,
            self.bearing_noise_stddev_deg.map(f64::to_radians),
        );
        set(
            &mut spec.heading_noise_stddev_rad,
            self.heading_noise_stddev_deg.map(f64::to_radians),
        );
    }

    fn validate(&self) -> Result<(), ParamsError> {
        let positive = [
            ("camera.range_max_m", self.range_max_m),
            ("camera.hfov_deg", self.hfov_deg),
            ("camera.rate_hz", self.rate_hz),
        ];
        for (what, value) in positive {
            if let Some(v) = value
                && !(v.is_finite() && v > 0.0)
            {
                return Err(ParamsError::Range {
                    what,
                    value: v,
                    range: "> 0",
                });
            }
        }
        let non_negative = [
            ("camera.range_min_m", self.range_min_m),
            ("camera.range_noise_stddev_m", self.range_noise_stddev_m),
            (
                "camera.bearing_noise_stddev_deg",
                self.bearing_noise_stddev_deg,
            ),
            (
                "camera.heading_noise_stddev_deg",
                self.heading_noise_stddev_deg,
            ),
        ];
        for (what, value) in non_negative {
            if let Some(v) = value
                && !(v.is_finite() && v >= 0.0)
            {
                return Err(ParamsError::Negative { what, value: v });
            }
        }
        if let Some(fov) = self.hfov_deg
            && fov > 360.0
        {
            return Err(ParamsError::Range {
                what: "camera.hfov_deg",
                value: fov,
                range: "(0, 360]",
            });
        }
        if let (Some(lo), Some(hi)) = (self.range_min_m, self.range_max_m)
            && lo >= hi
        {
            return Err(ParamsError::Range {
                what: "camera.range_min_m",
                value: lo,
                range: "< range_max_m",
            });
        }
        Ok(())
    }
}

fn default_step_s() -> f64 {
    0.0333
}
fn default_deadline_ms() -> u64 {
    1000
}
fn default_start_timeout_s() -> f64 {
    10.0
}
fn default_recorder_window() -> u64 {
    56
}

impl Default for SimParams {
    fn default() -> Self {
        SimParams {
            step_s: default_step_s(),
            controlled: None,
            command_deadline_ms: default_deadline_ms(),
            start_timeout_s: default_start_timeout_s(),
            wheel_noise_stddev_mps: 0.0,
            encoder_noise_stddev_mps: 0.0,
            localisation: LocalisationNoise::default(),
            camera_outages: Vec::new(),
            laser_faults: Vec::new(),
            slips: Vec::new(),
            recorder_window_steps: default_recorder_window(),
            camera: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LocalisationNoise {
    #[serde(default = "default_xy")]
    pub xy_stddev_m: f64,
    #[serde(default = "default_theta")]
    pub theta_stddev_rad: f64,
}

fn default_xy() -> f64 {
    0.02
}
fn default_theta() -> f64 {
    0.01
}

impl Default for LocalisationNoise {
    fn default() -> Self {
        LocalisationNoise {
            xy_stddev_m: default_xy(),
            theta_stddev_rad: default_theta(),
        }
    }
}

/// A time window of one robot, in stack seconds: `[from_s, to_s)`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Window {
    pub robot: String,
    pub from_s: f64,
    pub to_s: f64,
}

impl Window {
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.from_s && t_s < self.to_s
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LaserFault {
    pub robot: String,
    pub from_s: f64,
    pub to_s: f64,
    /// Fraction of beams that fail (return nothing), 0..=1; default all.
    #[serde(default = "one")]
    pub fraction: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Slip {
    pub robot: String,
    pub from_s: f64,
    pub to_s: f64,
    /// How far the robot really moves for the wheel travel the encoders see.
    pub factor: f64,
}

fn one() -> f64 {
    1.0
}

/// A parameter that cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("step_s must be in (0, 1] s, got {0}")]
    Step(f64),
    #[error("recorder_window_steps must be in 1..=56, got {0}")]
    RecorderWindow(u64),
    #[error("{what} must be finite and >= 0, got {value}")]
    Negative { what: &'static str, value: f64 },
    #[error("{what} for robot {robot:?}: from_s {from} must be < to_s {to}, both >= 0")]
    WindowOrder {
        what: &'static str,
        robot: String,
        from: f64,
        to: f64,
    },
    #[error("{what}: {value} out of range {range}")]
    Range {
        what: &'static str,
        value: f64,
        range: &'static str,
    },
}

impl SimParams {
    /// Checks values that do not depend on the robots of the stack.
    pub fn validate(&self) -> Result<(), ParamsError> {
        if let Some(camera) = &self.camera {
            camera.validate()?;
        }
        if !(self.step_s > 0.0 && self.step_s <= 1.0) {
            return Err(ParamsError::Step(self.step_s));
        }
        if !(1..=56).contains(&self.recorder_window_steps) {
            return Err(ParamsError::RecorderWindow(self.recorder_window_steps));
        }
        for (what, value) in [
            ("wheel_noise_stddev_mps", self.wheel_noise_stddev_mps),
            ("encoder_noise_stddev_mps", self.encoder_noise_stddev_mps),
            ("localisation.xy_stddev_m", self.localisation.xy_stddev_m),
            (
                "localisation.theta_stddev_rad",
                self.localisation.theta_stddev_rad,
            ),
            ("start_timeout_s", self.start_timeout_s),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ParamsError::Negative { what, value });
            }
        }
        let windows = self
            .camera_outages
            .iter()
            .map(|w| ("camera_outages", &w.robot, w.from_s, w.to_s))
            .chain(
                self.laser_faults
                    .iter()
                    .map(|f| ("laser_faults", &f.robot, f.from_s, f.to_s)),
            )
            .chain(
                self.slips
                    .iter()
                    .map(|s| ("slips", &s.robot, s.from_s, s.to_s)),
            );
        for (what, robot, from, to) in windows {
            if !(from.is_finite() && to.is_finite() && from >= 0.0 && from < to) {
                return Err(ParamsError::WindowOrder {
                    what,
                    robot: robot.clone(),
                    from,
                    to,
                });
            }
        }
        for fault in &self.laser_faults {
            if !(0.0..=1.0).contains(&fault.fraction) {
                return Err(ParamsError::Range {
                    what: "laser_faults.fraction",
                    value: fault.fraction,
                    range: "[0, 1]",
                });
            }
        }
        for slip in &self.slips {
            if !(0.0..=1.0).contains(&slip.factor) {
                return Err(ParamsError::Range {
                    what: "slips.factor",
                    value: slip.factor,
                    range: "[0, 1]",
                });
            }
        }
        Ok(())
    }

    /// All robot names the parameters refer to, for checking against the stack.
    pub fn referenced_robots(&self) -> impl Iterator<Item = &str> {
        self.controlled
            .iter()
            .flatten()
            .map(String::as_str)
            .chain(self.camera_outages.iter().map(|w| w.robot.as_str()))
            .chain(self.laser_faults.iter().map(|f| f.robot.as_str()))
            .chain(self.slips.iter().map(|s| s.robot.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_thesis_period_and_valid() {
        let p: SimParams = toml::from_str("").unwrap();
        assert_eq!(p.step_s, 0.0333);
        assert!(p.validate().is_ok());
    }

    #[test]
    fn bad_values_are_named() {
        let p: SimParams =
            toml::from_str("[[camera_outages]]\nrobot = 'f1'\nfrom_s = 5.0\nto_s = 2.0").unwrap();
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("camera_outages") && e.contains("f1"), "{e}");
        let p: SimParams = toml::from_str("wheel_noise_stddev_mps = -1.0").unwrap();
        assert!(
            p.validate()
                .unwrap_err()
                .to_string()
                .contains("wheel_noise")
        );
        assert!(toml::from_str::<SimParams>("step = 1.0").is_err());
    }
}
