//! The `estimator` process: a particle filter of the leader's pose in the follower's
//! body frame, ᶠx_l (Algorithm 5.1, time update eq. (5.19), measurement eq. (5.3);
//! docs/algorithms.md §5).
//!
//! Each step (one control tick Ts):
//! 1. **Time update** (5.19), per particle m with fresh wheel-noise samples:
//!    x̃_l = f(x^m, u_w,l, w_l), x̃_f = f(0, u_w,f, w_f), x^m ← R(θ̃_f)(x̃_l − x̃_f), where
//!    f is the exact discretisation of Lemma 5.3 ([`interfaces::robot_model`]), u_w,l the
//!    leader's measured wheel speeds (`{leader}/base`) and u_w,f the follower's encoders.
//! 2. **Measurement update** if a detection y_k exists: each weight is multiplied by
//!    p(y_k | x^m), independent Gaussians in range, wrapped bearing and wrapped heading,
//!    over the components the detection has. Without a detection the weights are kept.
//!    The weights are kept in log space and normalised with a max subtraction
//!    (log-sum-exp), so a detection far from every particle cannot underflow them all.
//! 3. **N_eff** = 1/Σ q²; below N_thr, systematic (low-variance) resampling, q = 1/L.
//! 4. **Estimate**: weighted mean position, circular-mean heading, weighted covariance
//!    with wrapped heading deviations, computed before resampling (the weighted
//!    posterior has less Monte-Carlo noise than its resampled copy).
//!
//! The filter starts at the first detection that has a position (range and bearing),
//! and restarts from a detection that follows a loss longer than `reinit_after_s`.
//! Shorter gaps are bridged by prediction alone. Randomness comes from one seeded
//! stream; the buffers are allocated in [`ParticleFilter::new`] and [`ParticleFilter::step`]
//! does not allocate.
//!
//! The per-particle arithmetic lives in `kernel`: the same equations in a form that
//! needs no libm call per particle in the common case (each particle carries cos θ
//! and sin θ; small-angle series), tested against [`time_update_one`] (which is
//! (5.19) written with `interfaces::robot_model::diff_drive_step` and
//! `Pose2::between`) and against libm. That is what makes L = 6000 fit well inside a
//! 33 ms tick (see [`bench()`]).
//!
//! `node.rs` is the IPC glue; this file has no IPC in it.
//!
//! # Ports
//!
//! Node kind `estimator`, one per follower `{r}` whose leader is `{leader}`
//! (docs/architecture.md §2):
//!
//! | | topic | type |
//! |---|---|---|
//! | in, trigger | `sim/clock` | [`Tick`](interfaces::msg::Tick) |
//! | in | `{r}/leader_detection` | [`LeaderDetection`] |
//! | in | `{r}/base` (the follower's encoders) | [`BaseState`](interfaces::msg::BaseState) |
//! | in | `{leader}/base` (the leader's wheel speeds, possibly bridged) | [`BaseState`](interfaces::msg::BaseState) |
//! | out | `{r}/leader_estimate`, once per tick | [`RelativePoseEstimate`] |
//!
//! Parameters: [`Params`] (Table 5.1 by default).

mod kernel;
pub mod node;
mod params;

pub use params::{MAX_PARTICLES, Params, ParamsError};

use core::f64::consts::{PI, TAU};

use interfaces::geometry::{Pose2, angle_diff, wrap_angle};
use interfaces::msg::{Covariance3, Header, LeaderDetection, RelativePoseEstimate};
use interfaces::robot_model::{DiffDrive, WheelSpeeds, diff_drive_step};

use kernel::{Motions, ParticlesMut};
use rand::{RngExt, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

// ---------------------------------------------------------------------------------------
// Measurement
// ---------------------------------------------------------------------------------------

/// A detection y_k = [ρ, α, ᶠθ_l] of eq. (5.3), each component optional: the likelihood
/// uses only the present ones. Non-finite values count as absent.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    range_m: Option<f64>,
    bearing_rad: Option<f64>,
    heading_rad: Option<f64>,
}

impl Measurement {
    /// Range ρ (m), bearing α (rad) and relative heading ᶠθ_l = θ_l − θ_f (rad); the
    /// angles are wrapped to (−π, π].
    pub fn new(range_m: Option<f64>, bearing_rad: Option<f64>, heading_rad: Option<f64>) -> Self {
        let finite = |v: Option<f64>| v.filter(|x| x.is_finite());
        Self {
            range_m: finite(range_m),
            bearing_rad: finite(bearing_rad).map(wrap_angle),
            heading_rad: finite(heading_rad).map(wrap_angle),
        }
    }

    /// The measurement in a `{r}/leader_detection` message; `None` for a camera frame
    /// without the leader (no value present), which is no measurement at all.
    pub fn from_detection(d: &LeaderDetection) -> Option<Self> {
        let m = Self::new(d.range_m(), d.bearing_rad(), d.relative_heading_rad());
        (!m.is_empty()).then_some(m)
    }

    /// The exact measurement of a relative pose ᶠx_l, h(x) of eq. (5.3) without noise.
    pub fn of_pose(p: &Pose2) -> Self {
        Self::new(
            Some(p.x.hypot(p.y)),
            Some(p.y.atan2(p.x)),
            Some(wrap_angle(p.theta)),
        )
    }

    pub fn range_m(&self) -> Option<f64> {
        self.range_m
    }
    pub fn bearing_rad(&self) -> Option<f64> {
        self.bearing_rad
    }
    pub fn heading_rad(&self) -> Option<f64> {
        self.heading_rad
    }

    /// True if no component is present.
    pub fn is_empty(&self) -> bool {
        self.range_m.is_none() && self.bearing_rad.is_none() && self.heading_rad.is_none()
    }

    /// The detected position ᶠp_l = ρ [cos α, sin α], if range and bearing are present
    /// (what initialisation needs).
    pub fn position(&self) -> Option<[f64; 2]> {
        let (rho, alpha) = (self.range_m?, self.bearing_rad?);
        let (s, c) = alpha.sin_cos();
        Some([rho * c, rho * s])
    }
}

// ---------------------------------------------------------------------------------------
// Estimate
// ---------------------------------------------------------------------------------------

/// Why the particle set was (re)built from a detection in this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// The first detection with a position started the filter.
    Initialised,
    /// A detection after a loss longer than `reinit_after_s` restarted the filter.
    ReinitialisedAfterLoss,
    /// Every particle's likelihood was zero or not finite (which log-space weights
    /// only allow for a broken input): the filter restarted from this detection.
    ReinitialisedDegenerate,
}

/// The output of one step: the posterior summary of Algorithm 5.1 step 5 and what
/// happened in the step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The filter is initialised and `pose` is an estimate.
    pub valid: bool,
    /// Weighted mean position, circular-mean heading (wrapped to (−π, π]).
    pub pose: Pose2,
    /// Weighted covariance of (x, y, θ) about `pose`, heading deviations wrapped.
    pub covariance: Covariance3,
    /// N_eff = 1/Σ q² before any resampling of this step.
    pub n_eff: f64,
    /// L.
    pub particles: usize,
    /// The time update used held (stale) leader wheel speeds with widened noise.
    pub leader_input_stale: bool,
    /// A detection was fused (or (re)initialised the filter) in this step.
    pub measurement_updated: bool,
    /// The particles were resampled after this estimate was taken.
    pub resampled: bool,
    /// Set when the particle set was (re)built from this step's detection.
    pub event: Option<Event>,
}

impl Estimate {
    /// "No estimate yet" (before the first detection).
    pub fn invalid(particles: usize, leader_input_stale: bool) -> Self {
        Estimate {
            valid: false,
            pose: Pose2::IDENTITY,
            covariance: [[0.0; 3]; 3],
            n_eff: 0.0,
            particles,
            leader_input_stale,
            measurement_updated: false,
            resampled: false,
            event: None,
        }
    }

    /// The `{r}/leader_estimate` message with this header (stamp = t_k).
    pub fn to_message(&self, header: Header) -> RelativePoseEstimate {
        let particles = u32::try_from(self.particles).unwrap_or(u32::MAX);
        let mut msg = if self.valid {
            RelativePoseEstimate::new(header, self.pose, self.covariance, self.n_eff, particles)
        } else {
            let mut m = RelativePoseEstimate::empty();
            m.header = header;
            m.particles = particles;
            m
        };
        msg.set_leader_input_stale(self.leader_input_stale);
        msg.set_measurement_updated(self.measurement_updated);
        msg
    }
}

// ---------------------------------------------------------------------------------------
// The filter
// ---------------------------------------------------------------------------------------

/// The noise model in the filter's units (radians, 1/σ for the likelihood).
#[derive(Debug, Clone, Copy)]
struct Noise {
    wheel_mps: f64,
    stale_factor: f64,
    inv_range: f64,
    inv_bearing: f64,
    inv_heading: f64,
    init_xy_m: f64,
    init_heading_rad: f64,
}

/// The particle filter of Algorithm 5.1, L particles of ᶠx_l in structure-of-arrays
/// buffers allocated once.
pub struct ParticleFilter {
    noise: Noise,
    threshold: f64,
    reinit_after_ns: u64,
    leader: DiffDrive,
    follower: DiffDrive,
    rng: Xoshiro256PlusPlus,
    x: Vec<f64>,
    y: Vec<f64>,
    theta: Vec<f64>,
    /// cos θ and sin θ of each particle, carried through the time update (see
    /// `kernel`): the hot loops never call sin/cos on θ.
    cos: Vec<f64>,
    sin: Vec<f64>,
    /// ln q (normalised: ln Σ q = 0). The primary weights.
    log_w: Vec<f64>,
    /// q = exp(ln q), kept in step with `log_w`.
    w: Vec<f64>,
    /// Resampling targets, swapped with x, y, θ after a resample.
    scratch_x: Vec<f64>,
    scratch_y: Vec<f64>,
    scratch_theta: Vec<f64>,
    scratch_cos: Vec<f64>,
    scratch_sin: Vec<f64>,
    /// Source particle of each resampled slot (one spare slot at the end).
    resample_index: Vec<usize>,
    initialised: bool,
    since_measurement_ns: u64,
    last_leader: WheelSpeeds,
    last_follower: WheelSpeeds,
}

impl ParticleFilter {
    /// A filter with validated `params`, the leader's and the follower's drives (their
    /// axle lengths enter B in (5.19)) and the seed of its random stream
    /// (`stream_seed(seed, "{r}/estimator")`). Allocates every buffer.
    pub fn new(
        params: &Params,
        leader: DiffDrive,
        follower: DiffDrive,
        seed: u64,
    ) -> Result<Self, ParamsError> {
        params.validate()?;
        let l = params.particles;
        let noise = Noise {
            wheel_mps: params.wheel_noise_stddev_mps,
            stale_factor: params.stale_noise_factor,
            inv_range: 1.0 / params.range_noise_stddev_m,
            inv_bearing: 1.0 / params.bearing_noise_stddev_deg.to_radians(),
            inv_heading: 1.0 / params.heading_noise_stddev_deg.to_radians(),
            init_xy_m: params.init_xy_stddev_m,
            init_heading_rad: params.init_heading_stddev_deg.to_radians(),
        };
        let uniform = 1.0 / l as f64;
        Ok(ParticleFilter {
            noise,
            threshold: params.resample_threshold as f64,
            reinit_after_ns: (params.reinit_after_s * 1e9) as u64,
            leader,
            follower,
            rng: Xoshiro256PlusPlus::seed_from_u64(seed),
            x: vec![0.0; l],
            y: vec![0.0; l],
            theta: vec![0.0; l],
            cos: vec![1.0; l],
            sin: vec![0.0; l],
            log_w: vec![uniform.ln(); l],
            w: vec![uniform; l],
            scratch_x: vec![0.0; l],
            scratch_y: vec![0.0; l],
            scratch_theta: vec![0.0; l],
            scratch_cos: vec![0.0; l],
            scratch_sin: vec![0.0; l],
            resample_index: vec![0; l + 1],
            initialised: false,
            since_measurement_ns: 0,
            last_leader: WheelSpeeds::default(),
            last_follower: WheelSpeeds::default(),
        })
    }

    /// L.
    pub fn particles(&self) -> usize {
        self.x.len()
    }
    pub fn x(&self) -> &[f64] {
        &self.x
    }
    pub fn y(&self) -> &[f64] {
        &self.y
    }
    /// Particle headings, wrapped to (−π, π].
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }
    /// Normalised weights q (Σ q = 1).
    pub fn weights(&self) -> &[f64] {
        &self.w
    }
    pub fn is_initialised(&self) -> bool {
        self.initialised
    }
    /// Forgets the particles: the next detection initialises the filter again.
    pub fn reset(&mut self) {
        self.initialised = false;
        self.since_measurement_ns = 0;
        self.set_uniform_weights();
    }

    /// Time since the last fused detection (or the (re)initialisation), ns.
    pub fn since_measurement_ns(&self) -> u64 {
        self.since_measurement_ns
    }

    /// Draws the prior of Algorithm 5.1 step 1 around detection `m`: x, y ~ N(ᶠp_l,
    /// σ_init²), θ ~ N(ᶠθ_l, σ_θ,init²) (uniform on (−π, π] without a heading), with
    /// equal weights. False (and nothing changes) if `m` has no position.
    pub fn initialise(&mut self, m: &Measurement) -> bool {
        let Some([px, py]) = m.position() else {
            return false;
        };
        let (sxy, sth) = (self.noise.init_xy_m, self.noise.init_heading_rad);
        for i in 0..self.x.len() {
            self.x[i] = px + sxy * normal(&mut self.rng);
            self.y[i] = py + sxy * normal(&mut self.rng);
            self.theta[i] = match m.heading_rad {
                Some(h) => wrap_angle(h + sth * normal(&mut self.rng)),
                // (−π, π]: u ∈ [0, 1) maps to π − 2πu.
                None => wrap_angle(PI - TAU * self.rng.random::<f64>()),
            };
            (self.sin[i], self.cos[i]) = self.theta[i].sin_cos();
        }
        self.set_uniform_weights();
        self.initialised = true;
        self.since_measurement_ns = 0;
        true
    }

    /// One step of Algorithm 5.1 over Ts = `ts_ns`.
    ///
    /// `leader_wheels`: the leader's measured wheel speeds over the last step
    /// (`{leader}/base`); when `leader_input_stale`, the held last ones, and their noise
    /// is widened by `stale_noise_factor`. `follower_wheels`: this robot's encoders over
    /// the last step. Non-finite wheel speeds are replaced by the last finite ones (the
    /// leader's then count as stale). `detection`: y_k, if the camera saw the leader.
    pub fn step(
        &mut self,
        leader_wheels: WheelSpeeds,
        follower_wheels: WheelSpeeds,
        leader_input_stale: bool,
        detection: Option<Measurement>,
        ts_ns: u64,
    ) -> Estimate {
        let mut stale = leader_input_stale;
        if is_finite(leader_wheels) {
            self.last_leader = leader_wheels;
        } else {
            stale = true;
        }
        if is_finite(follower_wheels) {
            self.last_follower = follower_wheels;
        }
        let detection = detection.filter(|m| !m.is_empty());

        if !self.initialised {
            return match detection {
                Some(m) if self.initialise(&m) => self.rebuilt(Event::Initialised, stale),
                _ => Estimate::invalid(self.particles(), stale),
            };
        }
        self.since_measurement_ns = self.since_measurement_ns.saturating_add(ts_ns);
        if let Some(m) = detection
            && self.since_measurement_ns > self.reinit_after_ns
            && self.initialise(&m)
        {
            return self.rebuilt(Event::ReinitialisedAfterLoss, stale);
        }

        let ts_s = ts_ns as f64 * 1e-9;
        let leader_sigma = self.noise.wheel_mps * if stale { self.noise.stale_factor } else { 1.0 };
        self.time_update(self.last_leader, self.last_follower, leader_sigma, ts_s);

        let mut measurement_updated = false;
        if let Some(m) = detection {
            if self.measurement_update(&m) {
                measurement_updated = true;
                self.since_measurement_ns = 0;
            } else if self.initialise(&m) {
                return self.rebuilt(Event::ReinitialisedDegenerate, stale);
            } else {
                // A degenerate update from a detection without a position: forget
                // the weights rather than keep garbage.
                self.set_uniform_weights();
            }
        }
        let n_eff = self.n_eff();
        let mut estimate = self.summary(n_eff, stale);
        estimate.measurement_updated = measurement_updated;
        if n_eff < self.threshold {
            self.resample();
            estimate.resampled = true;
        }
        estimate
    }

    /// The estimate of the current particle set (invalid before initialisation).
    pub fn estimate(&self) -> Estimate {
        if self.initialised {
            self.summary(self.n_eff(), false)
        } else {
            Estimate::invalid(self.particles(), false)
        }
    }

    /// N_eff = 1/Σ q² (Algorithm 5.1 step 10).
    pub fn n_eff(&self) -> f64 {
        let s = sum_of_squares(&self.w);
        if s > 0.0 { 1.0 / s } else { 0.0 }
    }

    fn rebuilt(&self, event: Event, stale: bool) -> Estimate {
        let mut e = self.summary(self.n_eff(), stale);
        e.measurement_updated = true;
        e.event = Some(event);
        e
    }

    fn set_uniform_weights(&mut self) {
        let l = self.particles() as f64;
        self.w.fill(1.0 / l);
        self.log_w.fill(-l.ln());
    }

    /// Eq. (5.19) for every particle, with fresh noise w_l ~ N(0, σ_l²), w_f ~ N(0, σ_w²)
    /// on each wheel (`kernel::time_update_all`, checked against [`time_update_one`]).
    /// The weights do not change.
    fn time_update(&mut self, ul: WheelSpeeds, uf: WheelSpeeds, sigma_l: f64, ts_s: f64) {
        let sigma_f = self.noise.wheel_mps;
        let (inv_l, inv_f) = (1.0 / self.leader.track_m, 1.0 / self.follower.track_m);
        let l = self.x.len();
        // Draw the noise first (the only sequential part, one stream), staging each
        // particle's motion in the resampling scratch, which is free here.
        let (v_l, h_l) = (&mut self.scratch_x[..l], &mut self.scratch_y[..l]);
        let (v_f, h_f) = (&mut self.scratch_theta[..l], &mut self.scratch_cos[..l]);
        let mut max_abs_h: f64 = 0.0;
        for i in 0..l {
            let ll = ul.left_mps + sigma_l * normal(&mut self.rng);
            let lr = ul.right_mps + sigma_l * normal(&mut self.rng);
            let fl = uf.left_mps + sigma_f * normal(&mut self.rng);
            let fr = uf.right_mps + sigma_f * normal(&mut self.rng);
            (v_l[i], h_l[i]) = kernel::body(ll, lr, inv_l, ts_s);
            (v_f[i], h_f[i]) = kernel::body(fl, fr, inv_f, ts_s);
            max_abs_h = max_abs_h.max(h_l[i].abs()).max(h_f[i].abs());
        }
        let motions = Motions { v_l, h_l, v_f, h_f };
        let particles = ParticlesMut {
            x: &mut self.x,
            y: &mut self.y,
            theta: &mut self.theta,
            cos: &mut self.cos,
            sin: &mut self.sin,
        };
        kernel::time_update_all(particles, &motions, ts_s, max_abs_h);
    }

    /// Multiplies each weight by p(y | x^m) and normalises (Algorithm 5.1 steps 5, 9),
    /// in log space with a max subtraction: ln q ← ln q + ln p − (M + ln Σ exp(· − M)),
    /// M the largest term, so the heaviest particle keeps exp(0) = 1 before
    /// normalising and ln q stays exact where q itself underflows. False if no weight
    /// is left (every term −∞ or NaN, only possible for a broken input); the weights
    /// are then unchanged.
    fn measurement_update(&mut self, m: &Measurement) -> bool {
        let lik = Likelihood::new(m, &self.noise);
        let l = self.x.len();
        // The resampling scratch is free outside `resample`: it stages ln q + ln p.
        let staged = &mut self.scratch_x[..l];
        let (x, y, theta, log_w) = (
            &self.x[..l],
            &self.y[..l],
            &self.theta[..l],
            &self.log_w[..l],
        );
        // Every particle by the branch-free form, then the few whose bearing the
        // series does not cover by the general one.
        let mut uncovered = 0usize;
        for i in 0..l {
            let (ln_p, covered) = lik.ln_p_series(x[i], y[i], theta[i]);
            staged[i] = log_w[i] + ln_p;
            uncovered += usize::from(!covered);
        }
        if uncovered > 0 {
            for i in 0..l {
                if !lik.ln_p_series(x[i], y[i], theta[i]).1 {
                    staged[i] = log_w[i] + lik.ln_p(x[i], y[i], theta[i]);
                }
            }
        }
        let max = max_ignoring_nan(staged);
        if !max.is_finite() {
            return false;
        }
        let w = &mut self.w[..l];
        for i in 0..l {
            w[i] = kernel::exp_nonpositive(staged[i] - max); // NaN → 0
        }
        // sum ≥ 1: the maximal term contributes exp(0).
        let sum = sum(w);
        let inv = 1.0 / sum;
        let shift = max + sum.ln();
        let log_w = &mut self.log_w[..l];
        for i in 0..l {
            w[i] *= inv;
            log_w[i] = if staged[i].is_nan() {
                f64::NEG_INFINITY
            } else {
                staged[i] - shift
            };
        }
        true
    }

    /// Weighted mean, circular-mean heading and wrapped covariance (Algorithm 5.1
    /// step 14, docs/algorithms.md §5 step 5).
    fn summary(&self, n_eff: f64, stale: bool) -> Estimate {
        let (mut sx, mut sy, mut ss, mut sc) = (0.0, 0.0, 0.0, 0.0);
        for i in 0..self.x.len() {
            let q = self.w[i];
            sx += q * self.x[i];
            sy += q * self.y[i];
            ss += q * self.sin[i];
            sc += q * self.cos[i];
        }
        let total: f64 = self.w.iter().sum();
        let (mx, my) = (sx / total, sy / total);
        // atan2(Σ q sin θ, Σ q cos θ), `geometry::circular_mean` evaluated on the
        // carried cos/sin; undefined when the resultant vanishes (headings spread all
        // round, its `None`), then the heaviest particle's heading stands in.
        let resultant = ss.hypot(sc);
        let mth = if resultant > 1e-12 * total {
            wrap_angle(ss.atan2(sc))
        } else {
            self.heaviest_heading()
        };
        let mut cov = [[0.0; 3]; 3];
        let (mut cxx, mut cxy, mut cxt, mut cyy, mut cyt, mut ctt) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..self.x.len() {
            let q = self.w[i];
            let dx = self.x[i] - mx;
            let dy = self.y[i] - my;
            let dt = angle_diff(self.theta[i], mth);
            cxx += q * dx * dx;
            cxy += q * dx * dy;
            cxt += q * dx * dt;
            cyy += q * dy * dy;
            cyt += q * dy * dt;
            ctt += q * dt * dt;
        }
        let inv = 1.0 / total;
        cov[0] = [cxx * inv, cxy * inv, cxt * inv];
        cov[1] = [cxy * inv, cyy * inv, cyt * inv];
        cov[2] = [cxt * inv, cyt * inv, ctt * inv];
        Estimate {
            valid: true,
            pose: Pose2 {
                x: mx,
                y: my,
                theta: mth,
            },
            covariance: cov,
            n_eff,
            particles: self.particles(),
            leader_input_stale: stale,
            measurement_updated: false,
            resampled: false,
            event: None,
        }
    }

    fn heaviest_heading(&self) -> f64 {
        let mut best = 0;
        for i in 1..self.w.len() {
            if self.w[i] > self.w[best] {
                best = i;
            }
        }
        self.theta.get(best).copied().unwrap_or(0.0)
    }

    /// Systematic (low-variance) resampling: L points u_j = (u₀ + j)/L, u₀ ~ U[0, 1),
    /// each picks the particle whose cumulative-weight interval contains it; then
    /// q = 1/L (Algorithm 5.1 steps 11–12).
    ///
    /// Particle i receives the slots [N_{i−1}, N_i), N_i = #{j : u_j < C_i} =
    /// ⌈L C_i − u₀⌉ clamped to [0, L], C_i = Σ_{m≤i} q_m (the last particle takes what
    /// rounding leaves). Each particle writes its index at the start of its run and
    /// a running maximum fills the runs: no data-dependent branch, where the textbook
    /// double loop mispredicts about once per particle.
    fn resample(&mut self) {
        let l = self.particles();
        let lf = l as f64;
        let u0: f64 = self.rng.random::<f64>();
        let w = &self.w[..l];
        let index = &mut self.resample_index[..=l];
        index.fill(0);
        let last = l - 1;
        let (mut c, mut start) = (0.0, 0usize);
        for (i, &q) in w.iter().enumerate() {
            c += q;
            let t = c * lf - u0;
            let f = t as usize; // saturating: t ≤ 0 → 0
            let end = (f + usize::from((f as f64) < t)).min(l);
            // A particle with no slot writes where the next one starts, before it.
            index[start] = i;
            start = if i == last { l } else { end };
        }
        let mut run = 0;
        for slot in index[..l].iter_mut() {
            run = run.max(*slot);
            *slot = run;
        }
        let index = &self.resample_index[..l];
        let (x, y, theta, cos, sin) = (
            &self.x[..l],
            &self.y[..l],
            &self.theta[..l],
            &self.cos[..l],
            &self.sin[..l],
        );
        let sx = &mut self.scratch_x[..l];
        let sy = &mut self.scratch_y[..l];
        let st = &mut self.scratch_theta[..l];
        let sc = &mut self.scratch_cos[..l];
        let ss = &mut self.scratch_sin[..l];
        for (j, &i) in index.iter().enumerate() {
            sx[j] = x[i];
            sy[j] = y[i];
            st[j] = theta[i];
            sc[j] = cos[i];
            ss[j] = sin[i];
        }
        core::mem::swap(&mut self.x, &mut self.scratch_x);
        core::mem::swap(&mut self.y, &mut self.scratch_y);
        core::mem::swap(&mut self.theta, &mut self.scratch_theta);
        core::mem::swap(&mut self.cos, &mut self.scratch_cos);
        core::mem::swap(&mut self.sin, &mut self.scratch_sin);
        self.set_uniform_weights();
    }
}

/// The largest element, NaNs ignored (−∞ if there is none). Four running maxima, so
/// that the loop vectorises; the result does not depend on the order.
fn max_ignoring_nan(v: &[f64]) -> f64 {
    let mut m = [f64::NEG_INFINITY; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            m[k] = if c[k] > m[k] { c[k] } else { m[k] };
        }
    }
    for &x in rest {
        m[0] = if x > m[0] { x } else { m[0] };
    }
    let a = if m[1] > m[0] { m[1] } else { m[0] };
    let b = if m[3] > m[2] { m[3] } else { m[2] };
    if b > a { b } else { a }
}

/// Σ v with four running sums (a fixed order, so deterministic; vectorises).
fn sum(v: &[f64]) -> f64 {
    let mut s = [0.0; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            s[k] += c[k];
        }
    }
    for &x in rest {
        s[0] += x;
    }
    (s[0] + s[1]) + (s[2] + s[3])
}

/// Σ v² with four running sums, like [`sum`].
fn sum_of_squares(v: &[f64]) -> f64 {
    let mut s = [0.0; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            s[k] += c[k] * c[k];
        }
    }
    for &x in rest {
        s[0] += x * x;
    }
    (s[0] + s[1]) + (s[2] + s[3])
}

#[inline]
fn normal(rng: &mut Xoshiro256PlusPlus) -> f64 {
    StandardNormal.sample(rng)
}

#[inline]
fn is_finite(w: WheelSpeeds) -> bool {
    w.left_mps.is_finite() && w.right_mps.is_finite()
}

/// Eq. (5.19) for one particle `p` (ᶠx_l at k−1, in the follower frame at k−1):
/// x̃_l = f(p, u_l, w_l), x̃_f = f(0, u_f, w_f), result = R(θ̃_f)(x̃_l − x̃_f) with the
/// heading wrapped, i.e. x̃_l expressed in the follower frame at k.
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn time_update_one(
    p: &Pose2,
    leader: &DiffDrive,
    ul: WheelSpeeds,
    wl: WheelSpeeds,
    follower: &DiffDrive,
    uf: WheelSpeeds,
    wf: WheelSpeeds,
    ts_s: f64,
) -> Pose2 {
    let xl = diff_drive_step(p, leader, ul, wl, ts_s);
    let xf = diff_drive_step(&Pose2::IDENTITY, follower, uf, wf, ts_s);
    xf.between(&xl)
}

/// ln p(y | x) of eq. (5.3) with independent Gaussian ε, up to a constant:
/// −½ Σ over the present components of (r/σ)², with r_ρ = ρ − ‖p‖,
/// r_α = wrap(α − atan2(y, x)), r_θ = wrap(ᶠθ_l − θ). What does not depend on the
/// particle is computed once per detection: an absent component has weight 0
/// (σ⁻¹ = 0), and the bearing residual uses cos α, sin α (`kernel::bearing_residual`).
#[derive(Debug, Clone, Copy)]
struct Likelihood {
    rho: f64,
    inv_range: f64,
    cos_a: f64,
    sin_a: f64,
    inv_bearing: f64,
    has_bearing: bool,
    heading: f64,
    inv_heading: f64,
}

impl Likelihood {
    fn new(m: &Measurement, n: &Noise) -> Self {
        let (sin_a, cos_a) = m.bearing_rad.unwrap_or(0.0).sin_cos();
        Likelihood {
            rho: m.range_m.unwrap_or(0.0),
            inv_range: if m.range_m.is_some() {
                n.inv_range
            } else {
                0.0
            },
            cos_a,
            sin_a,
            inv_bearing: if m.bearing_rad.is_some() {
                n.inv_bearing
            } else {
                0.0
            },
            has_bearing: m.bearing_rad.is_some(),
            heading: m.heading_rad.unwrap_or(0.0),
            inv_heading: if m.heading_rad.is_some() {
                n.inv_heading
            } else {
                0.0
            },
        }
    }

    /// [`Likelihood::ln_p`] without a branch, and whether it holds: false when the
    /// bearing residual is outside the series' range (then the value lacks the
    /// bearing term and [`Likelihood::ln_p`] must be used).
    #[inline(always)]
    fn ln_p_series(&self, x: f64, y: f64, theta: f64) -> (f64, bool) {
        let r_rho = (self.rho - (x * x + y * y).sqrt()) * self.inv_range;
        let (alpha, covered) = kernel::bearing_residual_series(x, y, self.cos_a, self.sin_a);
        let r_alpha = if covered {
            alpha * self.inv_bearing
        } else {
            0.0
        };
        // Both angles are in (−π, π], so their difference is within wrap_near's range.
        let r_theta = kernel::wrap_near(self.heading - theta) * self.inv_heading;
        let ln_p = -0.5 * (r_rho * r_rho + r_alpha * r_alpha + r_theta * r_theta);
        (ln_p, covered || !self.has_bearing)
    }

    #[inline(always)]
    fn ln_p(&self, x: f64, y: f64, theta: f64) -> f64 {
        let r_rho = (self.rho - (x * x + y * y).sqrt()) * self.inv_range;
        let r_alpha = kernel::bearing_residual(x, y, self.cos_a, self.sin_a) * self.inv_bearing;
        let r_theta = angle_diff(self.heading, theta) * self.inv_heading;
        -0.5 * (r_rho * r_rho + r_alpha * r_alpha + r_theta * r_theta)
    }
}

// ---------------------------------------------------------------------------------------
// Benchmark
// ---------------------------------------------------------------------------------------

/// Median wall time of one [`ParticleFilter::step`] (µs) for each particle count, over
/// `steps` steps of a synthetic track with a detection every step (the worst case:
/// every step runs the measurement update, and N_thr = L/2 makes it resample often).
/// Runs on the calling thread, i.e. on one core. For `echelon bench estimator`.
pub fn bench(particles: &[usize], steps: usize) -> Vec<(usize, f64)> {
    use std::time::Instant;
    let mut out = Vec::with_capacity(particles.len());
    let drive = synthetic::drive();
    for &l in particles {
        let params = Params {
            particles: l,
            resample_threshold: l / 2,
            ..Params::default()
        };
        // A count the filter does not accept (0, > MAX_PARTICLES) is left out.
        let Ok(mut filter) = ParticleFilter::new(&params, drive, drive, 1) else {
            continue;
        };
        let mut track = synthetic::Track::new(7, synthetic::Motion::Weave);
        let mut times = Vec::with_capacity(steps);
        // A few untimed steps: initialise and settle.
        for _ in 0..5 {
            let s = track.advance();
            filter.step(
                s.leader_wheels,
                s.follower_wheels,
                false,
                s.detection,
                synthetic::TS_NS,
            );
        }
        for _ in 0..steps.max(1) {
            let s = track.advance();
            let start = Instant::now();
            let e = filter.step(
                s.leader_wheels,
                s.follower_wheels,
                false,
                s.detection,
                synthetic::TS_NS,
            );
            times.push(start.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(e);
        }
        times.sort_by(f64::total_cmp);
        let n = times.len();
        let median = if n % 2 == 1 {
            times[n / 2]
        } else {
            0.5 * (times[n / 2 - 1] + times[n / 2])
        };
        out.push((l, median));
    }
    out
}

/// A synthetic leader–follower run for the benchmark and the tests: both robots in
/// `{g}`, the true wheel speeds = measured + N(0, σ²) per wheel (the model of (5.19)
/// exactly), detections = h(truth) + noise (5.3).
#[doc(hidden)]
pub mod synthetic {
    use interfaces::geometry::{Pose2, wrap_angle};
    use interfaces::robot_model::{BodyVelocity, DiffDrive, WheelSpeeds, diff_drive_step};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    use rand_xoshiro::Xoshiro256PlusPlus;

    use super::Measurement;

    /// Ts = 33.3 ms.
    pub const TS_NS: u64 = 33_333_333;
    /// Table 5.1 noise.
    pub const WHEEL_SIGMA: f64 = 0.05;
    pub const RANGE_SIGMA: f64 = 0.05;
    pub const BEARING_SIGMA: f64 = 0.3 * core::f64::consts::PI / 180.0;
    pub const HEADING_SIGMA: f64 = 0.3 * core::f64::consts::PI / 180.0;

    /// A P3-AT-like drive (axle 0.4 m).
    pub fn drive() -> DiffDrive {
        DiffDrive { track_m: 0.4 }
    }

    #[derive(Debug, Clone, Copy, PartialEq, Eq)]
    pub enum Motion {
        /// The leader weaves (ω = 0.4 sin(0.3 t)) at 0.4 m/s, the follower pursues it.
        Weave,
        /// The leader turns on the spot 2 m ahead while the follower creeps forward
        /// and turns the other way: the relative heading sweeps through ±π.
        Spin,
    }

    pub struct Track {
        pub leader: Pose2,
        pub follower: Pose2,
        pub motion: Motion,
        pub k: u64,
        rng: Xoshiro256PlusPlus,
        /// Detections only while this returns true (time in s).
        pub visible: fn(f64) -> bool,
    }

    /// One step's inputs and the truth at its end.
    pub struct Sample {
        pub t_s: f64,
        pub leader_wheels: WheelSpeeds,
        pub follower_wheels: WheelSpeeds,
        pub detection: Option<Measurement>,
        /// ᶠx_l at the end of the step.
        pub truth: Pose2,
    }

    impl Track {
        pub fn new(seed: u64, motion: Motion) -> Track {
            Track {
                leader: Pose2::new(1.5, 0.5, 0.0),
                follower: Pose2::IDENTITY,
                motion,
                k: 0,
                rng: Xoshiro256PlusPlus::seed_from_u64(seed),
                visible: |_| true,
            }
        }

        fn gauss(&mut self, sigma: f64) -> f64 {
            let z: f64 = StandardNormal.sample(&mut self.rng);
            sigma * z
        }

        /// Advances one step Ts and returns what the filter sees.
        pub fn advance(&mut self) -> Sample {
            let ts = TS_NS as f64 * 1e-9;
            let t = self.k as f64 * ts;
            let d = drive();
            let rel = self.follower.between(&self.leader);
            let (vl, wl, vf, wf) = match self.motion {
                Motion::Weave => {
                    let (vl, wl) = (0.4, 0.4 * (0.3 * t).sin());
                    // Pursuit: keep ~1.6 m, steer at the leader.
                    let range = rel.x.hypot(rel.y);
                    let bearing = rel.y.atan2(rel.x);
                    (
                        vl,
                        wl,
                        (0.4 + 0.8 * (range - 1.6)).clamp(0.0, 0.8),
                        (1.5 * bearing).clamp(-1.0, 1.0),
                    )
                }
                Motion::Spin => (0.0, 0.5, 0.05, -0.1),
            };
            let ul = d.wheels_from_body(BodyVelocity {
                v_mps: vl,
                omega_radps: wl,
            });
            let uf = d.wheels_from_body(BodyVelocity {
                v_mps: vf,
                omega_radps: wf,
            });
            let nl = WheelSpeeds {
                left_mps: self.gauss(WHEEL_SIGMA),
                right_mps: self.gauss(WHEEL_SIGMA),
            };
            let nf = WheelSpeeds {
                left_mps: self.gauss(WHEEL_SIGMA),
                right_mps: self.gauss(WHEEL_SIGMA),
            };
            self.leader = diff_drive_step(&self.leader, &d, ul, nl, ts);
            self.follower = diff_drive_step(&self.follower, &d, uf, nf, ts);
            self.k += 1;
            let t_end = self.k as f64 * ts;
            let truth = self.follower.between(&self.leader);
            let detection = if (self.visible)(t_end) {
                let m = Measurement::of_pose(&truth);
                let (r, b, h) = (
                    self.gauss(RANGE_SIGMA),
                    self.gauss(BEARING_SIGMA),
                    self.gauss(HEADING_SIGMA),
                );
                Some(Measurement::new(
                    m.range_m().map(|v| v + r),
                    m.bearing_rad().map(|v| wrap_angle(v + b)),
                    m.heading_rad().map(|v| wrap_angle(v + h)),
                ))
            } else {
                None
            };
            Sample {
                t_s: t_end,
                leader_wheels: ul,
                follower_wheels: uf,
                detection,
                truth,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::synthetic::{Motion, Sample, TS_NS, Track};
    use super::*;
    use interfaces::geometry::rotation;
    use interfaces::robot_model::BodyVelocity;

    fn drive(track_m: f64) -> DiffDrive {
        DiffDrive::new(track_m).unwrap()
    }

    fn filter(l: usize, seed: u64) -> ParticleFilter {
        let params = Params {
            particles: l,
            resample_threshold: l / 2,
            ..Params::default()
        };
        ParticleFilter::new(&params, drive(0.4), drive(0.4), seed).unwrap()
    }

    /// A deterministic stream of test values in [lo, hi).
    struct Cases(Xoshiro256PlusPlus);
    impl Cases {
        fn new(seed: u64) -> Self {
            Cases(Xoshiro256PlusPlus::seed_from_u64(seed))
        }
        fn in_range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.0.random::<f64>()
        }
        fn wheels(&mut self) -> WheelSpeeds {
            WheelSpeeds {
                left_mps: self.in_range(-1.0, 1.0),
                right_mps: self.in_range(-1.0, 1.0),
            }
        }
    }

    fn close(a: &Pose2, b: &Pose2, tol: f64) -> bool {
        (a.x - b.x).abs() <= tol
            && (a.y - b.y).abs() <= tol
            && angle_diff(a.theta, b.theta).abs() <= tol
    }

    // --- eq. (5.19) ---------------------------------------------------------------

    #[test]
    fn time_update_is_eq_5_19_with_the_rotation_matrix() {
        let mut c = Cases::new(1);
        for _ in 0..2000 {
            let (dl, df) = (drive(c.in_range(0.2, 0.8)), drive(c.in_range(0.2, 0.8)));
            let p = Pose2::new(
                c.in_range(-5.0, 5.0),
                c.in_range(-5.0, 5.0),
                c.in_range(-PI, PI),
            );
            let (ul, wl, uf, wf) = (c.wheels(), c.wheels(), c.wheels(), c.wheels());
            let ts = c.in_range(0.001, 0.2);
            // x̃_l = f(x, u_l, w_l), x̃_f = f(0, u_f, w_f): Lemma 5.3 with [v, ω] = B(u + w).
            let xl = diff_drive_step(&p, &dl, ul, wl, ts);
            let xf = diff_drive_step(&Pose2::IDENTITY, &df, uf, wf, ts);
            // R(θ̃_f)(x̃_l − x̃_f), written out as the 3×3 matrix of docs/algorithms.md §0.
            let r = rotation(xf.theta);
            let d = [xl.x - xf.x, xl.y - xf.y, xl.theta - xf.theta];
            let want = Pose2::new(
                r[0][0] * d[0] + r[0][1] * d[1] + r[0][2] * d[2],
                r[1][0] * d[0] + r[1][1] * d[1] + r[1][2] * d[2],
                r[2][0] * d[0] + r[2][1] * d[1] + r[2][2] * d[2],
            );
            let got = time_update_one(&p, &dl, ul, wl, &df, uf, wf, ts);
            assert!(close(&got, &want, 1e-12), "{got:?} vs {want:?}");
            assert!(got.theta > -PI && got.theta <= PI);
        }
    }

    #[test]
    fn time_update_geometry() {
        let d = drive(0.4);
        let ts = 0.1;
        let p = Pose2::new(2.0, 0.5, 0.3);
        let zero = WheelSpeeds::default();
        // Both robots still: nothing moves.
        assert_eq!(time_update_one(&p, &d, zero, zero, &d, zero, zero, ts), p);
        // The follower drives 0.1 m forward: the leader is 0.1 m closer in x.
        let fwd = WheelSpeeds {
            left_mps: 1.0,
            right_mps: 1.0,
        };
        let q = time_update_one(&p, &d, zero, zero, &d, fwd, zero, ts);
        assert!(close(&q, &Pose2::new(1.9, 0.5, 0.3), 1e-12), "{q:?}");
        // The follower turns left on the spot by Δ: the leader appears rotated by −Δ.
        let spin = d.wheels_from_body(BodyVelocity {
            v_mps: 0.0,
            omega_radps: 1.0,
        });
        let q = time_update_one(&p, &d, zero, zero, &d, spin, zero, ts);
        let (s, c) = (-0.1f64).sin_cos();
        let want = Pose2::new(c * 2.0 - s * 0.5, s * 2.0 + c * 0.5, 0.2);
        assert!(close(&q, &want, 1e-12), "{q:?} vs {want:?}");
        // Both drive the same straight line side by side: the relative pose stays.
        let p = Pose2::new(0.0, 1.0, 0.0);
        let q = time_update_one(&p, &d, fwd, zero, &d, fwd, zero, ts);
        assert!(close(&q, &p, 1e-12), "{q:?}");
        // Noise enters before B: w on the leader's wheels moves it like a command.
        let q1 = time_update_one(&p, &d, zero, fwd, &d, zero, zero, ts);
        let q2 = time_update_one(&p, &d, fwd, zero, &d, zero, zero, ts);
        assert_eq!(q1, q2);
    }

    #[test]
    fn filter_time_update_without_noise_moves_every_particle_by_5_19() {
        let params = Params {
            particles: 50,
            resample_threshold: 0,
            wheel_noise_stddev_mps: 0.0,
            ..Params::default()
        };
        let (dl, df) = (drive(0.35), drive(0.5));
        let mut f = ParticleFilter::new(&params, dl, df, 3).unwrap();
        assert!(f.initialise(&Measurement::new(Some(2.0), Some(0.3), Some(3.1))));
        let before: Vec<Pose2> = (0..50)
            .map(|i| Pose2 {
                x: f.x[i],
                y: f.y[i],
                theta: f.theta[i],
            })
            .collect();
        let ul = WheelSpeeds {
            left_mps: 0.3,
            right_mps: 0.5,
        };
        let uf = WheelSpeeds {
            left_mps: 0.6,
            right_mps: 0.2,
        };
        let e = f.step(ul, uf, false, None, TS_NS);
        assert!(e.valid && !e.measurement_updated);
        let z = WheelSpeeds::default();
        for (i, p) in before.iter().enumerate() {
            let want = time_update_one(p, &dl, ul, z, &df, uf, z, TS_NS as f64 * 1e-9);
            let got = Pose2 {
                x: f.x[i],
                y: f.y[i],
                theta: f.theta[i],
            };
            assert!(close(&got, &want, 1e-12), "{got:?} vs {want:?}");
        }
    }

    // --- likelihood of eq. (5.3) -------------------------------------------------

    fn log_likelihood(m: &Measurement, x: f64, y: f64, theta: f64, n: &Noise) -> f64 {
        Likelihood::new(m, n).ln_p(x, y, theta)
    }

    fn ln_gauss(r: f64, sigma: f64) -> f64 {
        // ln N(r; 0, σ²) including its normaliser.
        -0.5 * (r / sigma).powi(2) - (sigma * (2.0 * PI).sqrt()).ln()
    }

    #[test]
    fn likelihood_is_the_product_of_three_gaussians() {
        let f = filter(10, 0);
        let n = f.noise;
        let (sr, sb, sh) = (0.05, 0.3f64.to_radians(), 0.3f64.to_radians());
        let norm = (sr * (2.0 * PI).sqrt()).ln()
            + (sb * (2.0 * PI).sqrt()).ln()
            + (sh * (2.0 * PI).sqrt()).ln();
        let mut c = Cases::new(2);
        for _ in 0..1000 {
            let (x, y, th) = (
                c.in_range(-4.0, 4.0),
                c.in_range(-4.0, 4.0),
                c.in_range(-PI, PI),
            );
            let (rho, alpha, h) = (
                c.in_range(0.5, 5.0),
                c.in_range(-PI, PI),
                c.in_range(-PI, PI),
            );
            let m = Measurement::new(Some(rho), Some(alpha), Some(h));
            let r_rho = rho - (x * x + y * y).sqrt();
            let r_alpha = wrap_angle(alpha - y.atan2(x));
            let r_h = wrap_angle(h - th);
            let want = ln_gauss(r_rho, sr) + ln_gauss(r_alpha, sb) + ln_gauss(r_h, sh) + norm;
            let got = log_likelihood(&m, x, y, th, &n);
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "{got} vs {want}"
            );
            // Absent components are left out.
            let m = Measurement::new(Some(rho), None, Some(h));
            let want = ln_gauss(r_rho, sr)
                + ln_gauss(r_h, sh)
                + (sr * (2.0 * PI).sqrt()).ln()
                + (sh * (2.0 * PI).sqrt()).ln();
            let got = log_likelihood(&m, x, y, th, &n);
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "{got} vs {want}"
            );
        }
        assert_eq!(
            log_likelihood(&Measurement::default(), 1.0, 2.0, 3.0, &n),
            0.0
        );
    }

    #[test]
    fn bearing_and_heading_residuals_wrap_across_pi() {
        let f = filter(10, 0);
        let n = f.noise;
        let e = 1e-3;
        // Particle straight behind at bearing π − e, heading π − e; measured −π + e:
        // the residuals are 2e, not 2π − 2e.
        let (x, y) = ((PI - e).cos() * 2.0, (PI - e).sin() * 2.0);
        let m = Measurement::new(None, Some(-PI + e), Some(-PI + e));
        let got = log_likelihood(&m, x, y, PI - e, &n);
        let want = -0.5 * ((2.0 * e * n.inv_bearing).powi(2) + (2.0 * e * n.inv_heading).powi(2));
        assert!((got - want).abs() < 1e-6 * want.abs(), "{got} vs {want}");
    }

    // --- weights, N_eff, resampling ------------------------------------------------

    /// A filter whose particles and weights are set by hand.
    fn with_particles(p: &[Pose2], w: &[f64]) -> ParticleFilter {
        let params = Params {
            particles: p.len(),
            resample_threshold: 0,
            ..Params::default()
        };
        let mut f = ParticleFilter::new(&params, drive(0.4), drive(0.4), 9).unwrap();
        let total: f64 = w.iter().sum();
        for (i, (p, w)) in p.iter().zip(w).enumerate() {
            f.x[i] = p.x;
            f.y[i] = p.y;
            f.theta[i] = p.theta;
            (f.sin[i], f.cos[i]) = p.theta.sin_cos();
            f.w[i] = w / total;
            f.log_w[i] = (w / total).ln();
        }
        f.initialised = true;
        f
    }

    #[test]
    fn measurement_update_is_bayes_rule_normalised() {
        let p = [
            Pose2::new(2.0, 0.0, 0.0),
            Pose2::new(2.03, 0.01, 0.004),
            Pose2::new(1.95, -0.02, -0.01),
            Pose2::new(2.1, 0.05, 0.02),
        ];
        let w = [0.1, 0.4, 0.3, 0.2];
        let mut f = with_particles(&p, &w);
        let m = Measurement::new(Some(2.02), Some(0.003), Some(0.002));
        assert!(f.measurement_update(&m));
        let lik: Vec<f64> = p
            .iter()
            .map(|p| log_likelihood(&m, p.x, p.y, p.theta, &f.noise).exp())
            .collect();
        let z: f64 = w.iter().zip(&lik).map(|(w, l)| w * l).sum();
        for i in 0..4 {
            let want = w[i] * lik[i] / z;
            assert!((f.w[i] - want).abs() < 1e-12, "{i}: {} vs {want}", f.w[i]);
            assert!((f.log_w[i] - want.ln()).abs() < 1e-9);
        }
        assert!((f.w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_detection_far_from_every_particle_does_not_underflow_the_weights() {
        let p = [
            Pose2::new(2.0, 0.0, 0.0),
            Pose2::new(2.5, 0.0, 0.0),
            Pose2::new(3.0, 0.0, 0.0),
        ];
        let mut f = with_particles(&p, &[1.0, 1.0, 1.0]);
        // 20 m further than any particle: ln p ≈ −½ (20/0.05)² ≈ −8·10⁴, exp underflows.
        let m = Measurement::new(Some(23.0), Some(0.0), Some(0.0));
        assert_eq!(log_likelihood(&m, 3.0, 0.0, 0.0, &f.noise).exp(), 0.0);
        assert!(f.measurement_update(&m));
        assert!((f.w.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert_eq!(
            f.w[2], 1.0,
            "the closest particle takes all the weight: {:?}",
            f.w
        );
        // ln q stays exact where q underflowed: the next, nearer detection still ranks them.
        let gap = f.log_w[2] - f.log_w[1];
        let want = log_likelihood(&m, 3.0, 0.0, 0.0, &f.noise)
            - log_likelihood(&m, 2.5, 0.0, 0.0, &f.noise);
        assert!((gap - want).abs() < 1e-6 * want, "{gap} vs {want}");
        // Through `step` as well: a fused measurement, no re-initialisation.
        let mut f = filter(500, 4);
        f.initialise(&Measurement::new(Some(2.0), Some(0.0), Some(0.0)));
        let z = WheelSpeeds::default();
        let e = f.step(
            z,
            z,
            false,
            Some(Measurement::new(Some(40.0), Some(2.0), Some(-2.0))),
            TS_NS,
        );
        assert!(
            e.valid && e.measurement_updated && e.event.is_none(),
            "{e:?}"
        );
        assert!(e.n_eff >= 1.0 && e.pose.is_finite());
    }

    #[test]
    fn n_eff_is_one_over_the_sum_of_squares() {
        let p = [Pose2::IDENTITY; 3];
        let f = with_particles(&p, &[0.5, 0.25, 0.25]);
        assert!((f.n_eff() - 1.0 / (0.25 + 0.0625 + 0.0625)).abs() < 1e-12);
        let f = with_particles(&[Pose2::IDENTITY; 8], &[1.0; 8]);
        assert!((f.n_eff() - 8.0).abs() < 1e-12);
        let f = with_particles(&[Pose2::IDENTITY; 4], &[1.0, 0.0, 0.0, 0.0]);
        assert!((f.n_eff() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn systematic_resampling_copies_each_particle_floor_or_ceil_of_l_q_times() {
        let l = 1000;
        let mut c = Cases::new(5);
        for _ in 0..20 {
            // Skewed weights, some near zero.
            let w: Vec<f64> = (0..l).map(|_| c.in_range(0.0, 1.0).powi(4)).collect();
            let p: Vec<Pose2> = (0..l)
                .map(|i| Pose2 {
                    x: i as f64,
                    y: 0.0,
                    theta: 0.0,
                })
                .collect();
            let mut f = with_particles(&p, &w);
            let q = f.w.clone();
            f.resample();
            let mut counts = vec![0usize; l];
            for &x in &f.x {
                counts[x as usize] += 1;
            }
            for i in 0..l {
                let lq = l as f64 * q[i];
                let (lo, hi) = (lq.floor() as usize, lq.ceil() as usize);
                assert!(
                    counts[i] >= lo && counts[i] <= hi,
                    "particle {i}: {} copies, L q = {lq}",
                    counts[i]
                );
            }
            assert_eq!(counts.iter().sum::<usize>(), l);
            // Order is kept (indices ascend) and the weights are 1/L again.
            assert!(f.x.windows(2).all(|w| w[0] <= w[1]));
            assert!(f.w.iter().all(|&q| q == 1.0 / l as f64));
            assert!((f.n_eff() - l as f64).abs() < 1e-6);
        }
    }

    #[test]
    fn resampling_happens_below_n_thr_only() {
        let mut f = filter(1000, 6);
        f.initialise(&Measurement::new(Some(2.0), Some(0.0), Some(0.0)));
        let z = WheelSpeeds::default();
        // A detection at the prior's mean lowers N_eff, but not below 500 for this prior?
        // Whatever it gives, the flag must follow the rule.
        for k in 0..30 {
            let m = Measurement::new(Some(2.0 + 0.01 * k as f64), Some(0.0), Some(0.0));
            let e = f.step(z, z, false, Some(m), TS_NS);
            assert_eq!(e.resampled, e.n_eff < 500.0, "{e:?}");
            if e.resampled {
                assert!((f.n_eff() - 1000.0).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn a_missing_detection_keeps_the_weights() {
        let params = Params {
            particles: 300,
            resample_threshold: 0,
            ..Params::default()
        };
        let mut f = ParticleFilter::new(&params, drive(0.4), drive(0.4), 8).unwrap();
        f.initialise(&Measurement::new(Some(2.0), Some(0.1), Some(0.0)));
        let z = WheelSpeeds::default();
        f.step(
            z,
            z,
            false,
            Some(Measurement::new(Some(2.05), Some(0.1), Some(0.01))),
            TS_NS,
        );
        let (w, lw) = (f.w.clone(), f.log_w.clone());
        assert!(
            f.n_eff() < 299.0,
            "weights must be non-uniform for this test"
        );
        let e = f.step(z, z, false, None, TS_NS);
        assert!(!e.measurement_updated && e.valid);
        assert_eq!(f.w, w);
        assert_eq!(f.log_w, lw);
        // An empty detection (camera frame without the leader) is no measurement.
        let e = f.step(z, z, false, Some(Measurement::new(None, None, None)), TS_NS);
        assert!(!e.measurement_updated);
        assert_eq!(f.w, w);
    }

    // --- estimate ----------------------------------------------------------------

    #[test]
    fn estimate_is_weighted_mean_circular_heading_and_wrapped_covariance() {
        let e = 0.1;
        let p = [Pose2::new(1.0, 2.0, PI - e), Pose2::new(3.0, 0.0, -PI + e)];
        let f = with_particles(&p, &[1.0, 1.0]);
        let est = f.estimate();
        assert!(est.valid);
        assert!((est.pose.x - 2.0).abs() < 1e-12 && (est.pose.y - 1.0).abs() < 1e-12);
        // Across the seam: the mean is π, not 0.
        assert!(
            angle_diff(est.pose.theta, PI).abs() < 1e-12,
            "{}",
            est.pose.theta
        );
        let c = est.covariance;
        let want = [[1.0, -1.0, e], [-1.0, 1.0, -e], [e, -e, e * e]];
        for i in 0..3 {
            for j in 0..3 {
                assert!(
                    (c[i][j] - want[i][j]).abs() < 1e-12,
                    "cov[{i}][{j}] = {} vs {}",
                    c[i][j],
                    want[i][j]
                );
            }
        }
        // Unequal weights against a direct evaluation of the definitions.
        let mut cs = Cases::new(11);
        let p: Vec<Pose2> = (0..100)
            .map(|_| {
                Pose2::new(
                    cs.in_range(-1.0, 1.0),
                    cs.in_range(-1.0, 1.0),
                    PI + cs.in_range(-0.5, 0.5),
                )
            })
            .collect();
        let w: Vec<f64> = (0..100).map(|_| cs.in_range(0.0, 1.0)).collect();
        let f = with_particles(&p, &w);
        let est = f.estimate();
        let total: f64 = w.iter().sum();
        let q: Vec<f64> = w.iter().map(|w| w / total).collect();
        let mx: f64 = p.iter().zip(&q).map(|(p, q)| q * p.x).sum();
        let ss: f64 = p.iter().zip(&q).map(|(p, q)| q * p.theta.sin()).sum();
        let sc: f64 = p.iter().zip(&q).map(|(p, q)| q * p.theta.cos()).sum();
        let mth = ss.atan2(sc);
        assert!((est.pose.x - mx).abs() < 1e-12);
        assert!(angle_diff(est.pose.theta, mth).abs() < 1e-12);
        let geometry_mean =
            interfaces::geometry::circular_mean(p.iter().map(|p| p.theta), w.iter().copied())
                .unwrap();
        assert!(angle_diff(est.pose.theta, geometry_mean).abs() < 1e-12);
        let ctt: f64 = p
            .iter()
            .zip(&q)
            .map(|(p, q)| q * angle_diff(p.theta, mth).powi(2))
            .sum();
        assert!((est.covariance[2][2] - ctt).abs() < 1e-12);
        assert!(
            est.covariance[2][2] < 0.1,
            "wrapped deviations keep it small"
        );
    }

    #[test]
    fn estimate_message_carries_the_flags() {
        let mut f = filter(100, 1);
        let z = WheelSpeeds::default();
        let e = f.step(z, z, true, None, TS_NS);
        assert!(!e.valid && e.leader_input_stale);
        let msg = e.to_message(Header::new(42));
        assert!(!msg.is_valid() && msg.leader_input_stale() && !msg.measurement_updated());
        assert_eq!((msg.header.stamp_ns, msg.particles), (42, 100));
        let e = f.step(
            z,
            z,
            false,
            Some(Measurement::new(Some(2.0), Some(0.0), None)),
            TS_NS,
        );
        assert!(e.valid && e.measurement_updated && e.event == Some(Event::Initialised));
        let msg = e.to_message(Header::new(43));
        assert!(msg.is_valid() && !msg.leader_input_stale() && msg.measurement_updated());
        assert_eq!(msg.pose, e.pose);
        assert_eq!(msg.covariance, e.covariance);
        assert_eq!(msg.n_eff, e.n_eff);
    }

    // --- initialisation ----------------------------------------------------------

    #[test]
    fn initialisation_draws_the_prior_around_the_first_detection() {
        let mut f = filter(6000, 12);
        let z = WheelSpeeds::default();
        // Nothing yet, or nothing usable: no estimate.
        assert!(!f.step(z, z, false, None, TS_NS).valid);
        assert!(
            !f.step(
                z,
                z,
                false,
                Some(Measurement::new(None, Some(0.2), Some(0.1))),
                TS_NS
            )
            .valid
        );
        assert!(!f.is_initialised());
        let m = Measurement::new(Some(2.0), Some(0.5), Some(3.0));
        let e = f.step(z, z, false, Some(m), TS_NS);
        assert!(e.valid && e.event == Some(Event::Initialised));
        let [px, py] = m.position().unwrap();
        let l = f.particles() as f64;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / l;
        let sd = |v: &[f64], m: f64| (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / l).sqrt();
        let (mx, my) = (mean(&f.x), mean(&f.y));
        assert!((mx - px).abs() < 0.01 && (my - py).abs() < 0.01);
        assert!((sd(&f.x, mx) - 0.1).abs() < 0.005 && (sd(&f.y, my) - 0.1).abs() < 0.005);
        let dth: Vec<f64> = f.theta.iter().map(|t| angle_diff(*t, 3.0)).collect();
        assert!((sd(&dth, 0.0) - 2f64.to_radians()).abs() < 0.003);
        assert!(f.theta.iter().all(|t| *t > -PI && *t <= PI));
        // Without a heading, the heading prior is uniform.
        let mut f = filter(6000, 13);
        assert!(f.initialise(&Measurement::new(Some(2.0), Some(0.0), None)));
        let (s, c): (f64, f64) = f
            .theta
            .iter()
            .fold((0.0, 0.0), |(s, c), t| (s + t.sin(), c + t.cos()));
        assert!(s.hypot(c) / l < 0.05, "mean resultant {}", s.hypot(c) / l);
    }

    #[test]
    fn same_seed_same_estimates_other_seed_other_estimates() {
        let run = |seed| {
            let mut f = filter(500, seed);
            let mut track = Track::new(3, Motion::Weave);
            (0..100)
                .map(|_| {
                    let s = track.advance();
                    f.step(
                        s.leader_wheels,
                        s.follower_wheels,
                        false,
                        s.detection,
                        TS_NS,
                    )
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }

    // --- missing leader input ----------------------------------------------------

    #[test]
    fn stale_leader_input_widens_the_noise() {
        let spread = |stale: bool| {
            let mut f = filter(4000, 21);
            f.initialise(&Measurement::new(Some(2.0), Some(0.0), Some(0.0)));
            f.noise.init_xy_m = 0.0;
            // Start from a point so that the spread is the time update's alone.
            f.x.fill(2.0);
            f.y.fill(0.0);
            f.theta.fill(0.0);
            f.cos.fill(1.0);
            f.sin.fill(0.0);
            let u = WheelSpeeds {
                left_mps: 0.3,
                right_mps: 0.3,
            };
            let mut e = f.estimate();
            for _ in 0..30 {
                e = f.step(u, u, stale, None, TS_NS);
            }
            assert_eq!(e.leader_input_stale, stale);
            e.covariance[2][2].sqrt()
        };
        let (fresh, stale) = (spread(false), spread(true));
        // Heading variance is (σ_l² + σ_f²)·k·(2 Ts/d)²/... : with σ_l = 3σ the ratio of
        // standard deviations is √((9 + 1)/(1 + 1)) ≈ 2.24.
        let ratio = stale / fresh;
        assert!((ratio - 5f64.sqrt()).abs() < 0.15, "ratio {ratio}");
    }

    #[test]
    fn non_finite_wheel_speeds_are_replaced_by_the_last_ones() {
        let mut f = filter(200, 2);
        f.initialise(&Measurement::new(Some(2.0), Some(0.0), Some(0.0)));
        let u = WheelSpeeds {
            left_mps: 0.2,
            right_mps: 0.3,
        };
        f.step(u, u, false, None, TS_NS);
        let nan = WheelSpeeds {
            left_mps: f64::NAN,
            right_mps: 0.0,
        };
        let e = f.step(nan, nan, false, None, TS_NS);
        assert!(e.leader_input_stale && e.pose.is_finite());
        assert!(
            f.x.iter()
                .chain(&f.y)
                .chain(&f.theta)
                .all(|v| v.is_finite())
        );
    }

    // --- whole runs on a synthetic track -----------------------------------------

    struct Run {
        samples: Vec<(Sample, Estimate)>,
    }

    fn run_track(motion: Motion, visible: fn(f64) -> bool, seconds: f64, seed: u64) -> Run {
        let mut f = ParticleFilter::new(
            &Params::default(),
            synthetic::drive(),
            synthetic::drive(),
            seed,
        )
        .unwrap();
        let mut track = Track::new(seed + 100, motion);
        track.visible = visible;
        let steps = (seconds / (TS_NS as f64 * 1e-9)) as usize;
        let samples = (0..steps)
            .map(|_| {
                let s = track.advance();
                let e = f.step(
                    s.leader_wheels,
                    s.follower_wheels,
                    false,
                    s.detection,
                    TS_NS,
                );
                (s, e)
            })
            .collect();
        Run { samples }
    }

    impl Run {
        fn position_error(s: &Sample, e: &Estimate) -> f64 {
            (e.pose.x - s.truth.x).hypot(e.pose.y - s.truth.y)
        }
        fn rmse(&self, from_s: f64, to_s: f64) -> (f64, f64) {
            let sel: Vec<_> = self
                .samples
                .iter()
                .filter(|(s, _)| s.t_s >= from_s && s.t_s < to_s)
                .collect();
            let n = sel.len() as f64;
            let pos = (sel
                .iter()
                .map(|(s, e)| Self::position_error(s, e).powi(2))
                .sum::<f64>()
                / n)
                .sqrt();
            let th = (sel
                .iter()
                .map(|(s, e)| angle_diff(e.pose.theta, s.truth.theta).powi(2))
                .sum::<f64>()
                / n)
                .sqrt();
            (pos, th)
        }
        fn events(&self) -> Vec<(f64, Event)> {
            self.samples
                .iter()
                .filter_map(|(s, e)| e.event.map(|ev| (s.t_s, ev)))
                .collect()
        }
    }

    #[test]
    fn converges_on_a_synthetic_leader_track() {
        let run = run_track(Motion::Weave, |_| true, 30.0, 1);
        let (pos, th) = run.rmse(2.0, 30.0);
        eprintln!(
            "weave: position RMSE {pos:.4} m, heading RMSE {:.3}°",
            th.to_degrees()
        );
        assert!(pos < 0.03, "position RMSE {pos} m");
        assert!(
            th < 0.5f64.to_radians(),
            "heading RMSE {}°",
            th.to_degrees()
        );
        assert_eq!(run.events().len(), 1);
        // The reported covariance is consistent with the error (not over-confident by
        // an order of magnitude).
        let (s, e) = &run.samples[run.samples.len() - 1];
        let sd = (e.covariance[0][0] + e.covariance[1][1]).sqrt();
        assert!(sd > 0.002 && sd < 0.1, "σ_xy {sd}");
        assert!(Run::position_error(s, e) < 5.0 * sd.max(0.01));
    }

    #[test]
    fn survives_a_3_s_detection_gap() {
        let gap = |t: f64| !(10.0..13.0).contains(&t);
        let run = run_track(Motion::Weave, gap, 25.0, 2);
        // Bridged by prediction alone: no re-initialisation, valid throughout.
        assert_eq!(
            run.events(),
            vec![(TS_NS as f64 * 1e-9, Event::Initialised)]
        );
        assert!(run.samples.iter().all(|(_, e)| e.valid));
        let worst_in_gap = run
            .samples
            .iter()
            .filter(|(s, _)| (10.0..13.0).contains(&s.t_s))
            .map(|(s, e)| Run::position_error(s, e))
            .fold(0.0, f64::max);
        let (before, _) = run.rmse(2.0, 10.0);
        let (after, th_after) = run.rmse(14.0, 25.0);
        eprintln!(
            "gap: RMSE before {before:.4} m, worst in gap {worst_in_gap:.3} m, after {after:.4} m ({:.3}°)",
            th_after.to_degrees()
        );
        assert!(worst_in_gap < 0.5, "{worst_in_gap} m");
        assert!(after < 0.03, "after the gap: {after} m");
        assert!(th_after < 0.5f64.to_radians());
        // The covariance grows in the gap and shrinks after it.
        let cov_at = |t: f64| {
            let (_, e) = run.samples.iter().find(|(s, _)| s.t_s >= t).unwrap();
            e.covariance[0][0] + e.covariance[1][1]
        };
        assert!(
            cov_at(12.9) > 4.0 * cov_at(9.9),
            "{} vs {}",
            cov_at(12.9),
            cov_at(9.9)
        );
        assert!(cov_at(14.0) < cov_at(12.9));
    }

    #[test]
    fn reinitialises_after_a_loss_longer_than_reinit_after_s() {
        let gap = |t: f64| !(10.0..16.0).contains(&t);
        let run = run_track(Motion::Weave, gap, 20.0, 3);
        let events = run.events();
        assert_eq!(events.len(), 2, "{events:?}");
        assert_eq!(events[1].1, Event::ReinitialisedAfterLoss);
        assert!((events[1].0 - 16.0).abs() < 0.05, "{events:?}");
        let (after, _) = run.rmse(17.0, 20.0);
        assert!(after < 0.05, "{after}");
    }

    #[test]
    fn handles_relative_headings_across_plus_minus_pi() {
        let run = run_track(Motion::Spin, |_| true, 40.0, 4);
        // The truth really sweeps through ±π several times.
        let near_pi = run
            .samples
            .iter()
            .filter(|(s, _)| s.truth.theta.abs() > 3.0)
            .count();
        let seam_crossings = run
            .samples
            .windows(2)
            .filter(|w| (w[0].0.truth.theta - w[1].0.truth.theta).abs() > PI)
            .count();
        assert!(
            near_pi > 30 && seam_crossings >= 2,
            "{near_pi} {seam_crossings}"
        );
        let worst = run
            .samples
            .iter()
            .filter(|(s, _)| s.t_s > 1.0)
            .map(|(s, e)| angle_diff(e.pose.theta, s.truth.theta).abs())
            .fold(0.0, f64::max);
        let (pos, th) = run.rmse(1.0, 40.0);
        eprintln!(
            "spin: worst heading error {:.3}°, RMSE {pos:.4} m {:.3}°",
            worst.to_degrees(),
            th.to_degrees()
        );
        assert!(
            worst < 2f64.to_radians(),
            "worst heading error {}°",
            worst.to_degrees()
        );
        assert!(pos < 0.03);
        // Heading variance stays small at the seam (wrapped deviations).
        let worst_var = run
            .samples
            .iter()
            .filter(|(s, _)| s.t_s > 1.0)
            .map(|(_, e)| e.covariance[2][2])
            .fold(0.0, f64::max);
        assert!(
            worst_var.sqrt() < 2f64.to_radians(),
            "σ_θ {}°",
            worst_var.sqrt().to_degrees()
        );
    }

    /// `cargo test --release -p estimator -- --ignored bench --nocapture`
    #[test]
    #[ignore]
    fn bench_step_time() {
        let r = bench(&[1_000, 6_000, 100_000], 300);
        for (l, us) in &r {
            println!(
                "L = {l:>7}: median step {us:>9.1} µs ({:.1} ns/particle)",
                us * 1e3 / *l as f64
            );
        }
    }
}
