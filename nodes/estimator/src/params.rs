//! The estimator's parameters (`[process.<name>.params]`), with the defaults of
//! Table 5.1 (docs/algorithms.md §5) in one place: [`Params::default`].

use serde::{Deserialize, Serialize};

/// Parameters of the particle filter (Algorithm 5.1) and of its node.
///
/// Angles are given in degrees (the `_deg` keys, docs/algorithms.md §0) and converted to
/// radians once, when the filter is built. Every key is optional; a missing key
/// takes its Table 5.1 value.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Params {
    /// L, the number of particles (Table 5.1: 6000).
    pub particles: usize,
    /// N_thr: resample when N_eff = 1/Σ q² falls below it (Table 5.1: 3000).
    pub resample_threshold: usize,
    /// σ of the additive wheel-speed noise w of eqs. (5.1) and (5.19), applied to each
    /// wheel of the leader and of the follower, m/s (Table 5.1: 0.05).
    pub wheel_noise_stddev_mps: f64,
    /// σ of the range ρ of eq. (5.3), m (Table 5.1: 0.05).
    pub range_noise_stddev_m: f64,
    /// σ of the bearing α of eq. (5.3), degrees (Table 5.1: 0.3°).
    pub bearing_noise_stddev_deg: f64,
    /// σ of the relative heading ᶠθ_l of eq. (5.3), degrees (Table 5.1: 0.3°).
    pub heading_noise_stddev_deg: f64,
    /// σ in x and in y of the initial particles around the position of the first
    /// detection (the prior of Algorithm 5.1 step 1), m.
    pub init_xy_stddev_m: f64,
    /// σ of the initial particles' heading around the detected relative heading,
    /// degrees. (A first detection without a heading spreads the heading uniformly.)
    pub init_heading_stddev_deg: f64,
    /// A detection after a loss longer than this re-initialises the filter from that
    /// detection instead of being fused, s. Longer than the gaps the filter should
    /// bridge by prediction alone (the tests bridge 3 s).
    pub reinit_after_s: f64,
    /// The leader's wheel speeds (`{leader}/base`) are stale when the newest is older
    /// than this in stack time, s; the time update then holds the last ones.
    pub leader_input_timeout_s: f64,
    /// Ticks further apart than this, s: ticks were lost (this process or the
    /// clock stalled) and nothing predicted the relative motion over them, so
    /// the filter starts over from the next detection (no estimate until then)
    /// rather than report a stale cloud as the leader's pose.
    pub max_tick_gap_s: f64,
    /// While the leader's wheel speeds are stale, their noise σ is multiplied by this
    /// (≥ 1): the held input is a guess, and the particles must cover what the leader
    /// really did.
    pub stale_noise_factor: f64,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            particles: 6000,
            resample_threshold: 3000,
            wheel_noise_stddev_mps: 0.05,
            range_noise_stddev_m: 0.05,
            bearing_noise_stddev_deg: 0.3,
            heading_noise_stddev_deg: 0.3,
            init_xy_stddev_m: 0.1,
            init_heading_stddev_deg: 2.0,
            reinit_after_s: 5.0,
            leader_input_timeout_s: 0.5,
            max_tick_gap_s: 0.2,
            stale_noise_factor: 3.0,
        }
    }
}

/// The largest L accepted: 10⁶ particles are ~64 MB of buffers and far beyond one
/// control period on any machine this stack runs on.
pub const MAX_PARTICLES: usize = 1_000_000;

/// A parameter value the filter cannot run with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("particles must be in [1, {MAX_PARTICLES}], got {0}")]
    Particles(usize),
    #[error("resample_threshold must be at most particles ({particles}), got {threshold}")]
    Threshold { threshold: usize, particles: usize },
    #[error("{what} must be finite and {range}, got {value}")]
    Range {
        what: &'static str,
        value: f64,
        range: &'static str,
    },
}

impl Params {
    /// Checks every value; the filter and the node run only with parameters that pass.
    pub fn validate(&self) -> Result<(), ParamsError> {
        if self.particles == 0 || self.particles > MAX_PARTICLES {
            return Err(ParamsError::Particles(self.particles));
        }
        if self.resample_threshold > self.particles {
            return Err(ParamsError::Threshold {
                threshold: self.resample_threshold,
                particles: self.particles,
            });
        }
        let positive = [
            ("range_noise_stddev_m", self.range_noise_stddev_m),
            ("bearing_noise_stddev_deg", self.bearing_noise_stddev_deg),
            ("heading_noise_stddev_deg", self.heading_noise_stddev_deg),
            ("reinit_after_s", self.reinit_after_s),
            ("leader_input_timeout_s", self.leader_input_timeout_s),
            ("max_tick_gap_s", self.max_tick_gap_s),
        ];
        for (what, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ParamsError::Range {
                    what,
                    value,
                    range: "> 0",
                });
            }
        }
        let non_negative = [
            ("wheel_noise_stddev_mps", self.wheel_noise_stddev_mps),
            ("init_xy_stddev_m", self.init_xy_stddev_m),
            ("init_heading_stddev_deg", self.init_heading_stddev_deg),
        ];
        for (what, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ParamsError::Range {
                    what,
                    value,
                    range: "≥ 0",
                });
            }
        }
        if !(self.stale_noise_factor.is_finite() && self.stale_noise_factor >= 1.0) {
            return Err(ParamsError::Range {
                what: "stale_noise_factor",
                value: self.stale_noise_factor,
                range: "≥ 1",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_table_5_1_and_valid() {
        let p = Params::default();
        assert_eq!((p.particles, p.resample_threshold), (6000, 3000));
        assert_eq!(p.wheel_noise_stddev_mps, 0.05);
        assert_eq!(p.range_noise_stddev_m, 0.05);
        assert_eq!(p.bearing_noise_stddev_deg, 0.3);
        assert_eq!(p.heading_noise_stddev_deg, 0.3);
        // A 3 s detection gap must be bridged, not end in a re-initialisation.
        assert!(p.reinit_after_s > 3.0);
        p.validate().unwrap();
        // An empty table is the defaults.
        let parsed: Params = toml::from_str("").unwrap();
        assert_eq!(parsed, p);
    }

    #[test]
    fn toml_keys_parse_and_unknown_keys_are_rejected() {
        let p: Params = toml::from_str(
            "particles = 5000\nresample_threshold = 2500\nbearing_noise_stddev_deg = 0.5\n",
        )
        .unwrap();
        assert_eq!((p.particles, p.resample_threshold), (5000, 2500));
        assert_eq!(p.bearing_noise_stddev_deg, 0.5);
        let e = toml::from_str::<Params>("bearing_noise_stddev_rad = 0.01").unwrap_err();
        assert!(e.to_string().contains("bearing_noise_stddev_rad"), "{e}");
    }

    #[test]
    fn invalid_values_are_named() {
        let bad = |f: fn(&mut Params)| {
            let mut p = Params::default();
            f(&mut p);
            p.validate().unwrap_err()
        };
        assert_eq!(bad(|p| p.particles = 0), ParamsError::Particles(0));
        assert!(matches!(
            bad(|p| p.resample_threshold = 7000),
            ParamsError::Threshold { .. }
        ));
        let e = bad(|p| p.range_noise_stddev_m = 0.0);
        assert!(e.to_string().contains("range_noise_stddev_m"), "{e}");
        let e = bad(|p| p.heading_noise_stddev_deg = f64::NAN);
        assert!(e.to_string().contains("heading_noise_stddev_deg"), "{e}");
        let e = bad(|p| p.wheel_noise_stddev_mps = -0.1);
        assert!(e.to_string().contains("wheel_noise_stddev_mps"), "{e}");
        let e = bad(|p| p.stale_noise_factor = 0.5);
        assert!(e.to_string().contains("stale_noise_factor"), "{e}");
        let e = bad(|p| p.reinit_after_s = f64::INFINITY);
        assert!(e.to_string().contains("reinit_after_s"), "{e}");
        let e = bad(|p| p.max_tick_gap_s = 0.0);
        assert!(e.to_string().contains("max_tick_gap_s"), "{e}");
        // Zero wheel noise and a zero threshold (never resample) are allowed.
        let p = Params {
            wheel_noise_stddev_mps: 0.0,
            resample_threshold: 0,
            ..Params::default()
        };
        p.validate().unwrap();
    }
}
