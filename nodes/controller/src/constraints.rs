//! The bounded constraint functions of docs/algorithms.md §2 (chapters 3 and 5): the
//! obstacle and inter-robot functions g_o, w_o, n, w_n (eqs. 3.3–3.6, 5.22, 5.23),
//! connectivity c, w_c (3.7, 3.8), their products G and W (3.9, 5.24), the bounded
//! potential ϕ (3.10, 5.25) and its gradient (3.17–3.19, 5.28), and the region
//! labelling of Definition 3.3 / 5.2 by W.
//!
//! Gradients are with respect to the robot's own position p, the other point q
//! fixed. ∇G is the product rule Σ_j ∇f_j ∏_{i≠j} f_i, folded one factor at a
//! time, never the thesis's G·Σ∇f_j/f_j, which divides by zero on a boundary
//! (docs/algorithms.md §2 Note).

use interfaces::msg::Region;

/// Invalid constraint parameters.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ConstraintError {
    #[error(
        "a separation constraint needs finite r ≥ 0, δ > 0 and 0 ≤ µ ≤ δ, got r = {r_m}, δ = {delta_m}, µ = {mu_m}"
    )]
    Separation { r_m: f64, delta_m: f64, mu_m: f64 },
    #[error(
        "a connectivity constraint needs finite 0 < δ_c < R and 0 ≤ µ_c ≤ δ_c, got R = {range_m}, δ_c = {delta_m}, µ_c = {mu_m}"
    )]
    Connectivity {
        range_m: f64,
        delta_m: f64,
        mu_m: f64,
    },
    #[error("the potential needs finite γ > 0 and α > 0, got γ = {gamma}, α = {alpha}")]
    Potential { gamma: f64, alpha: f64 },
}

/// `−s²/w² + 2s/w`: the quadratic ramp from 0 (s = 0) to 1 (s = w) shared by every
/// function of docs/algorithms.md §2.
#[inline]
fn ramp(s: f64, w: f64) -> f64 {
    let t = s / w;
    t * (2.0 - t)
}

/// d/ds of [`ramp`]: `2(w − s)/w²`.
#[inline]
fn ramp_slope(s: f64, w: f64) -> f64 {
    2.0 * (w - s) / (w * w)
}

/// A "stay at least r away" constraint: the obstacle pair g_o, w_o (3.3, 3.4 /
/// 5.22) or one inter-robot pair n_ik, w_n,ik (3.5, 3.6 / 5.23). `r` is the safe
/// distance, `δ` the buffer in which g rises from 0 to 1, `µ` the transition band at
/// the buffer's outer edge in which w rises from 0 to 1. µ = 0 makes w a step (the
/// ablation of Fig. 3.7, docs/algorithms.md §3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Separation {
    pub r_m: f64,
    pub delta_m: f64,
    pub mu_m: f64,
}

impl Separation {
    pub fn new(r_m: f64, delta_m: f64, mu_m: f64) -> Result<Self, ConstraintError> {
        let ok = r_m.is_finite()
            && delta_m.is_finite()
            && mu_m.is_finite()
            && r_m >= 0.0
            && delta_m > 0.0
            && mu_m >= 0.0
            && mu_m <= delta_m;
        if ok {
            Ok(Self { r_m, delta_m, mu_m })
        } else {
            Err(ConstraintError::Separation { r_m, delta_m, mu_m })
        }
    }

    /// Where the free zone begins: g = w = 1 from here on.
    #[inline]
    pub fn free_from_m(&self) -> f64 {
        self.r_m + self.delta_m
    }

    /// g(d) of eq. (3.3) / (5.22): 0 below r, the ramp over [r, r + δ), 1 beyond.
    #[inline]
    pub fn g(&self, d: f64) -> f64 {
        if d < self.r_m {
            0.0
        } else if d < self.r_m + self.delta_m {
            ramp(d - self.r_m, self.delta_m)
        } else {
            1.0
        }
    }

    /// dg/dd: `−2(d − δ − r)/δ²` inside the buffer, 0 elsewhere (the scalar factor of
    /// eq. 3.17). At d = r it takes the buffer's value 2/δ (g is one-sided there).
    #[inline]
    pub fn dg_dd(&self, d: f64) -> f64 {
        if d >= self.r_m && d < self.r_m + self.delta_m {
            ramp_slope(d - self.r_m, self.delta_m)
        } else {
            0.0
        }
    }

    /// w(d) of eq. (3.4) / (5.22): 0 below r + δ − µ, with s = d − r − δ + µ the ramp
    /// `−s²/µ² + 2s/µ` up to r + δ, 1 beyond. With µ = 0 a step at r + δ.
    #[inline]
    pub fn w(&self, d: f64) -> f64 {
        let edge = self.r_m + self.delta_m;
        if d >= edge {
            1.0
        } else if d < edge - self.mu_m || self.mu_m == 0.0 {
            0.0
        } else {
            ramp(d - edge + self.mu_m, self.mu_m)
        }
    }

    /// The per-constraint gradient bound b_j of docs/algorithms.md §2: 2/δ in the buffer
    /// outside the band, 2µ/δ² inside the band, 0 in the free zone (and below r, where
    /// the gradient is 0).
    #[inline]
    pub fn gradient_bound(&self, d: f64) -> f64 {
        let edge = self.r_m + self.delta_m;
        if d >= edge || d < self.r_m {
            0.0
        } else if d >= edge - self.mu_m {
            2.0 * self.mu_m / (self.delta_m * self.delta_m)
        } else {
            2.0 / self.delta_m
        }
    }

    /// The factor of robot position `p` against the other point `q` (an obstacle
    /// point or a neighbour), with ∇ = dg/dd · (p − q)/d (3.17, 3.18).
    pub fn factor(&self, p: [f64; 2], q: [f64; 2]) -> Factor {
        let diff = [p[0] - q[0], p[1] - q[1]];
        let d = diff[0].hypot(diff[1]);
        let slope = self.dg_dd(d);
        // d = 0 lies below r (> 0) or is the degenerate r = 0 point: no direction.
        let gradient = if slope != 0.0 && d > 0.0 {
            [slope * diff[0] / d, slope * diff[1] / d]
        } else {
            [0.0, 0.0]
        };
        Factor {
            value: self.g(d),
            gradient,
            weight: self.w(d),
            gradient_bound: self.gradient_bound(d),
        }
    }
}

/// A "stay within R" link of the desired graph N_f(i), c_ij and w_c,ij (3.7, 3.8): c
/// falls from 1 to 0 over the buffer [R − δ_c, R], w_c from 1 to 0 over the band
/// [R − δ_c, R − δ_c + µ_c].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Connectivity {
    pub range_m: f64,
    pub delta_m: f64,
    pub mu_m: f64,
}

impl Connectivity {
    pub fn new(range_m: f64, delta_m: f64, mu_m: f64) -> Result<Self, ConstraintError> {
        let ok = range_m.is_finite()
            && delta_m.is_finite()
            && mu_m.is_finite()
            && delta_m > 0.0
            && delta_m < range_m
            && mu_m >= 0.0
            && mu_m <= delta_m;
        if ok {
            Ok(Self {
                range_m,
                delta_m,
                mu_m,
            })
        } else {
            Err(ConstraintError::Connectivity {
                range_m,
                delta_m,
                mu_m,
            })
        }
    }

    /// c(d) of eq. (3.7): 1 below R − δ_c; with s = d + 2δ_c − R the ramp
    /// `−s²/δ_c² + 2s/δ_c` on [R − δ_c, R]; 0 beyond R.
    #[inline]
    pub fn c(&self, d: f64) -> f64 {
        let (r, dc) = (self.range_m, self.delta_m);
        if d < r - dc {
            1.0
        } else if d <= r {
            ramp(d + 2.0 * dc - r, dc)
        } else {
            0.0
        }
    }

    /// dc/dd: `−2(d + δ_c − R)/δ_c²` on [R − δ_c, R], 0 elsewhere (the scalar factor of
    /// eq. 3.19).
    #[inline]
    pub fn dc_dd(&self, d: f64) -> f64 {
        let (r, dc) = (self.range_m, self.delta_m);
        if d >= r - dc && d <= r {
            ramp_slope(d + 2.0 * dc - r, dc)
        } else {
            0.0
        }
    }

    /// w_c(d) of eq. (3.8): 1 below R − δ_c; with s = d + δ_c + µ_c − R the ramp
    /// `−s²/µ_c² + 2s/µ_c` up to R − δ_c + µ_c; 0 beyond. With µ_c = 0 a step.
    #[inline]
    pub fn w(&self, d: f64) -> f64 {
        let edge = self.range_m - self.delta_m;
        if d < edge {
            1.0
        } else if d >= edge + self.mu_m || self.mu_m == 0.0 {
            0.0
        } else {
            ramp(d - edge + self.mu_m, self.mu_m)
        }
    }

    /// b_j of docs/algorithms.md §2 for a link: 2/δ_c in the buffer beyond the band, 2µ_c/δ_c²
    /// in the band, 0 in the free zone and beyond R.
    #[inline]
    pub fn gradient_bound(&self, d: f64) -> f64 {
        let edge = self.range_m - self.delta_m;
        if d < edge || d > self.range_m {
            0.0
        } else if d < edge + self.mu_m {
            2.0 * self.mu_m / (self.delta_m * self.delta_m)
        } else {
            2.0 / self.delta_m
        }
    }

    /// The factor of robot position `p` against linked neighbour `q`, with
    /// ∇ = dc/dd · (p − q)/d (3.19).
    pub fn factor(&self, p: [f64; 2], q: [f64; 2]) -> Factor {
        let diff = [p[0] - q[0], p[1] - q[1]];
        let d = diff[0].hypot(diff[1]);
        let slope = self.dc_dd(d);
        let gradient = if slope != 0.0 && d > 0.0 {
            [slope * diff[0] / d, slope * diff[1] / d]
        } else {
            [0.0, 0.0]
        };
        Factor {
            value: self.c(d),
            gradient,
            weight: self.w(d),
            gradient_bound: self.gradient_bound(d),
        }
    }
}

/// One constraint evaluated at the robot's position: f_j, ∇f_j, its transition
/// weight w_j and its gradient bound b_j.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Factor {
    pub value: f64,
    pub gradient: [f64; 2],
    pub weight: f64,
    pub gradient_bound: f64,
}

impl Factor {
    /// A constraint in its free zone (or none at all).
    pub const FREE: Factor = Factor {
        value: 1.0,
        gradient: [0.0, 0.0],
        weight: 1.0,
        gradient_bound: 0.0,
    };
}

/// G = ∏ f_j (3.9, 5.24) with ∇G, W = ∏ w_j, and Σ b_j, built one factor at a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Product {
    pub g: f64,
    pub gradient: [f64; 2],
    pub w: f64,
    /// Σ_j b_j: ‖∇G‖ ≤ this, since every f_i ≤ 1.
    pub gradient_bound: f64,
}

impl Default for Product {
    fn default() -> Self {
        Self::ONE
    }
}

impl Product {
    /// The empty product: no constraint.
    pub const ONE: Product = Product {
        g: 1.0,
        gradient: [0.0, 0.0],
        w: 1.0,
        gradient_bound: 0.0,
    };

    /// `self · f`, by the product rule ∇(G f) = ∇G f + G ∇f: folding every factor
    /// this way gives Σ_j ∇f_j ∏_{i≠j} f_i with no division (docs/algorithms.md §2 Note).
    #[must_use]
    #[inline]
    pub fn times(self, f: Factor) -> Product {
        Product {
            g: self.g * f.value,
            gradient: [
                self.gradient[0] * f.value + self.g * f.gradient[0],
                self.gradient[1] * f.value + self.g * f.gradient[1],
            ],
            w: self.w * f.weight,
            gradient_bound: self.gradient_bound + f.gradient_bound,
        }
    }

    /// The region of Definition 3.3 / 5.2, labelled by W (docs/algorithms.md §2 Note).
    pub fn zone(&self) -> Zone {
        Zone::of(self.g, self.w)
    }
}

/// The region of Definition 3.3 / 5.2 by W, plus the case the definitions exclude.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Zone {
    /// W = 1: every constraint is in its free zone (then G = 1).
    Safe,
    /// 0 < W < 1.
    Transition,
    /// W = 0 with G > 0.
    Dangerous,
    /// G = 0: a constraint is violated (inside r, or beyond R). The theorems assume
    /// this never happens; in discrete time with noise it can.
    Violated,
}

impl Zone {
    pub fn of(g: f64, w: f64) -> Zone {
        if g <= 0.0 || g.is_nan() {
            Zone::Violated
        } else if w >= 1.0 {
            Zone::Safe
        } else if w > 0.0 {
            Zone::Transition
        } else {
            Zone::Dangerous
        }
    }

    /// The message code. [`Zone::Violated`] is reported as `Dangerous` (with G = 0 in
    /// the status and `StopReason::Infeasible`).
    pub fn region(self) -> Region {
        match self {
            Zone::Safe => Region::Safe,
            Zone::Transition => Region::Transition,
            Zone::Dangerous | Zone::Violated => Region::Dangerous,
        }
    }
}

/// The bounded potential ϕ = γ / (γ^α + G)^{1/α} of eq. (3.10) / (5.25).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Potential {
    pub gamma: f64,
    pub alpha: f64,
}

impl Potential {
    pub fn new(gamma: f64, alpha: f64) -> Result<Self, ConstraintError> {
        if gamma.is_finite() && alpha.is_finite() && gamma > 0.0 && alpha > 0.0 {
            Ok(Self { gamma, alpha })
        } else {
            Err(ConstraintError::Potential { gamma, alpha })
        }
    }

    /// ϕ(G).
    #[inline]
    pub fn phi(&self, g: f64) -> f64 {
        self.gamma / (self.gamma.powf(self.alpha) + g).powf(1.0 / self.alpha)
    }

    /// ∇ϕ = −γ ∇G / (α (γ^α + G)^{1/α + 1}) (3.10 / 5.28).
    #[inline]
    pub fn gradient(&self, product: &Product) -> [f64; 2] {
        let scale = -self.gamma
            / (self.alpha * (self.gamma.powf(self.alpha) + product.g).powf(1.0 / self.alpha + 1.0));
        [scale * product.gradient[0], scale * product.gradient[1]]
    }

    /// The range of ϕ over G ∈ [0, 1]: [γ/(γ^α + 1)^{1/α}, γ/γ] = [ϕ(1), 1].
    pub fn bounds(&self) -> (f64, f64) {
        (self.phi(1.0), self.phi(0.0))
    }

    /// 1/(α γ^α), the largest |dϕ/dG| over G ≥ 0 (at G = 0): ‖∇ϕ‖ ≤ this · ‖∇G‖,
    /// the factor of the thesis's input bounds (docs/algorithms.md §3).
    pub fn gradient_gain_bound(&self) -> f64 {
        1.0 / (self.alpha * self.gamma.powf(self.alpha))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn obstacle() -> Separation {
        // Table 5.1: r_o = 0.5, δ_o = 0.3, µ_o = 0.2.
        Separation::new(0.5, 0.3, 0.2).unwrap()
    }

    fn link() -> Connectivity {
        // Table 3.1: R = 3, δ_c = 0.3, µ_c = 0.2.
        Connectivity::new(3.0, 0.3, 0.2).unwrap()
    }

    /// At every breakpoint b, f(b − ε), f(b), f(b + ε) differ by at most what a
    /// function with slope ≤ `lipschitz` can do over 2ε: no jump.
    fn assert_continuous(name: &str, f: impl Fn(f64) -> f64, lipschitz: f64, breakpoints: &[f64]) {
        for &b in breakpoints {
            for eps in [1e-6, 1e-9] {
                let (lo, at, hi) = (f(b - eps), f(b), f(b + eps));
                let jump = (lo - hi).abs().max((at - lo).abs()).max((at - hi).abs());
                assert!(
                    jump <= 2.0 * lipschitz * eps * (1.0 + 1e-6) + 1e-15,
                    "{name} jumps by {jump} at {b} (ε = {eps}): {lo}, {at}, {hi}"
                );
            }
        }
    }

    #[test]
    fn every_function_is_continuous_at_its_breakpoints() {
        let o = obstacle();
        let bp = [o.r_m, o.r_m + o.delta_m - o.mu_m, o.r_m + o.delta_m];
        assert_continuous("g_o", |d| o.g(d), 2.0 / o.delta_m, &bp);
        assert_continuous("w_o", |d| o.w(d), 2.0 / o.mu_m, &bp);
        let c = link();
        let bp = [
            c.range_m - c.delta_m,
            c.range_m - c.delta_m + c.mu_m,
            c.range_m,
        ];
        assert_continuous("c", |d| c.c(d), 2.0 / c.delta_m, &bp);
        assert_continuous("w_c", |d| c.w(d), 2.0 / c.mu_m, &bp);
        let p = Potential::new(1.0, 1.0).unwrap();
        assert_continuous("ϕ", |g| p.phi(g), p.gradient_gain_bound(), &[0.0, 1.0]);
        // g's slope is continuous where g meets the free zone (the ramp is flat at 1):
        // the potential's gradient does not jump at r + δ (nor c's at R − δ_c).
        let curvature = 2.0 / (o.delta_m * o.delta_m);
        assert_continuous("dg/dd", |d| o.dg_dd(d), curvature, &[o.r_m + o.delta_m]);
        let curvature = 2.0 / (c.delta_m * c.delta_m);
        assert_continuous("dc/dd", |d| c.dc_dd(d), curvature, &[c.range_m - c.delta_m]);
    }

    #[test]
    fn functions_take_their_defining_values() {
        let o = obstacle();
        assert_eq!(o.g(0.49), 0.0);
        assert_eq!(o.g(0.5), 0.0);
        assert_eq!(o.g(0.8), 1.0);
        // Midway through the buffer: −(0.15)²/0.09 + 2·0.15/0.3 = −0.25 + 1 = 0.75.
        assert!((o.g(0.65) - 0.75).abs() < 1e-12);
        // w: 0 below 0.6, at 0.7: s = 0.1, −0.01/0.04 + 0.2/0.2 = 0.75.
        assert_eq!(o.w(0.599), 0.0);
        assert!((o.w(0.7) - 0.75).abs() < 1e-12);
        assert_eq!(o.w(0.8), 1.0);
        let c = link();
        assert_eq!(c.c(2.69), 1.0);
        assert!((c.c(2.85) - 0.75).abs() < 1e-12); // s = 0.45: −2.25 + 3 = 0.75
        assert_eq!(c.c(3.01), 0.0);
        assert_eq!(c.w(2.69), 1.0);
        assert!((c.w(2.8) - 0.75).abs() < 1e-12); // s = 0.3: −2.25 + 3 = 0.75
        assert_eq!(c.w(2.91), 0.0);
        // The ablation: µ = 0 makes w a step at r + δ.
        let step = Separation::new(0.5, 0.3, 0.0).unwrap();
        assert_eq!(step.w(0.7999), 0.0);
        assert_eq!(step.w(0.8), 1.0);
    }

    #[test]
    fn invalid_parameters_are_refused() {
        assert!(Separation::new(0.5, 0.3, 0.31).is_err());
        assert!(Separation::new(0.5, 0.0, 0.0).is_err());
        assert!(Separation::new(-0.1, 0.3, 0.2).is_err());
        assert!(Separation::new(f64::NAN, 0.3, 0.2).is_err());
        assert!(Connectivity::new(3.0, 3.0, 0.2).is_err());
        assert!(Connectivity::new(3.0, 0.3, 0.4).is_err());
        assert!(Potential::new(0.0, 1.0).is_err());
        assert!(Potential::new(1.0, -1.0).is_err());
    }

    /// True if `d ± h` straddles one of `breakpoints` (a gradient may jump there).
    fn straddles(d: f64, h: f64, breakpoints: &[f64]) -> bool {
        breakpoints.iter().any(|&b| (d - b).abs() <= 2.0 * h)
    }

    fn central_difference(f: impl Fn([f64; 2]) -> f64, p: [f64; 2], h: f64) -> [f64; 2] {
        [
            (f([p[0] + h, p[1]]) - f([p[0] - h, p[1]])) / (2.0 * h),
            (f([p[0], p[1] + h]) - f([p[0], p[1] - h])) / (2.0 * h),
        ]
    }

    fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).hypot(a[1] - b[1])
    }

    const H: f64 = 1e-6;

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    proptest! {
        #[test]
        fn separation_gradient_matches_a_central_difference(
            px in -2.0..2.0f64, py in -2.0..2.0f64, qx in -2.0..2.0f64, qy in -2.0..2.0f64,
        ) {
            let o = obstacle();
            let (p, q) = ([px, py], [qx, qy]);
            prop_assume!(!straddles(dist(p, q), H, &[0.0, o.r_m, o.r_m + o.delta_m]));
            let fd = central_difference(|x| o.g(dist(x, q)), p, H);
            let f = o.factor(p, q);
            prop_assert!(close(f.gradient, fd, 1e-6), "{:?} vs {:?}", f.gradient, fd);
        }

        #[test]
        fn connectivity_gradient_matches_a_central_difference(
            px in -4.0..4.0f64, py in -4.0..4.0f64, qx in -4.0..4.0f64, qy in -4.0..4.0f64,
        ) {
            let c = link();
            let (p, q) = ([px, py], [qx, qy]);
            prop_assume!(!straddles(dist(p, q), H, &[0.0, c.range_m - c.delta_m, c.range_m]));
            let fd = central_difference(|x| c.c(dist(x, q)), p, H);
            let f = c.factor(p, q);
            prop_assert!(close(f.gradient, fd, 1e-6), "{:?} vs {:?}", f.gradient, fd);
        }

        /// ∇G of an obstacle, two neighbours and a link, against G's own central
        /// difference; and ∇ϕ against ϕ(G)'s.
        #[test]
        fn product_and_potential_gradients_match_central_differences(
            px in -1.0..1.0f64, py in -1.0..1.0f64,
            ox in -1.5..1.5f64, oy in -1.5..1.5f64,
            n1x in -1.5..1.5f64, n1y in -1.5..1.5f64,
            n2x in -1.5..1.5f64, n2y in -1.5..1.5f64,
            gamma in 0.2..3.0f64, alpha in 0.3..3.0f64,
        ) {
            let o = obstacle();
            let n = Separation::new(0.5, 0.3, 0.2).unwrap();
            let c = Connectivity::new(2.0, 0.3, 0.2).unwrap();
            let p = [px, py];
            let (obs, n1, n2) = ([ox, oy], [n1x, n1y], [n2x, n2y]);
            let sep_bp = [0.0, 0.5, 0.8];
            let link_bp = [0.0, 1.7, 2.0];
            prop_assume!(!straddles(dist(p, obs), H, &sep_bp));
            prop_assume!(!straddles(dist(p, n1), H, &sep_bp));
            prop_assume!(!straddles(dist(p, n2), H, &sep_bp));
            prop_assume!(!straddles(dist(p, n1), H, &link_bp));
            let product = |x: [f64; 2]| {
                Product::ONE
                    .times(o.factor(x, obs))
                    .times(n.factor(x, n1))
                    .times(n.factor(x, n2))
                    .times(c.factor(x, n1))
            };
            let g_of = |x: [f64; 2]| product(x).g;
            let here = product(p);
            let fd = central_difference(g_of, p, H);
            prop_assert!(close(here.gradient, fd, 1e-6), "∇G {:?} vs {:?}", here.gradient, fd);
            // ‖∇G‖ ≤ Σ b_j.
            let norm = here.gradient[0].hypot(here.gradient[1]);
            prop_assert!(norm <= here.gradient_bound + 1e-12, "{} > {}", norm, here.gradient_bound);
            let pot = Potential::new(gamma, alpha).unwrap();
            let fd = central_difference(|x| pot.phi(g_of(x)), p, H);
            let grad = pot.gradient(&here);
            prop_assert!(close(grad, fd, 1e-6), "∇ϕ {:?} vs {:?}", grad, fd);
            // ‖∇ϕ‖ ≤ ‖∇G‖/(α γ^α), the factor of the thesis's input bounds.
            let bound = pot.gradient_gain_bound() * norm;
            prop_assert!(grad[0].hypot(grad[1]) <= bound * (1.0 + 1e-12) + 1e-15);
        }

        #[test]
        fn phi_stays_within_its_bounds_and_falls_with_g(
            g1 in 0.0..1.0f64, g2 in 0.0..1.0f64, gamma in 0.1..5.0f64, alpha in 0.1..5.0f64,
        ) {
            let p = Potential::new(gamma, alpha).unwrap();
            let (lo, hi) = p.bounds();
            prop_assert!((hi - 1.0).abs() < 1e-12);
            prop_assert!((lo - gamma / (gamma.powf(alpha) + 1.0).powf(1.0 / alpha)).abs() < 1e-12);
            for g in [g1, g2] {
                let phi = p.phi(g);
                prop_assert!(phi >= lo - 1e-12 && phi <= hi + 1e-12, "{} not in [{}, {}]", phi, lo, hi);
            }
            if g1 < g2 {
                prop_assert!(p.phi(g1) >= p.phi(g2));
            }
        }
    }

    #[test]
    fn the_product_gradient_is_finite_where_a_factor_is_zero() {
        // At d = r exactly g_o = 0 but ∇g_o = 2/δ ≠ 0: the thesis's G·Σ∇f/f is 0/0 here.
        let o = obstacle();
        let n = Separation::new(0.5, 0.3, 0.2).unwrap();
        let p = [0.0, 0.0];
        let obs = [0.5, 0.0];
        let nb = [0.0, 0.7]; // in n's buffer: 0 < n < 1
        let product = Product::ONE.times(o.factor(p, obs)).times(n.factor(p, nb));
        assert_eq!(product.g, 0.0);
        let expected_x = -(2.0 / 0.3) * n.g(0.7); // pointing away from the obstacle (−x)
        assert!(product.gradient[0].is_finite() && product.gradient[1].is_finite());
        assert!((product.gradient[0] - expected_x).abs() < 1e-12);
        assert_eq!(product.gradient[1], 0.0);
        assert_eq!(product.zone(), Zone::Violated);
    }

    #[test]
    fn regions_are_labelled_by_w() {
        let o = obstacle();
        let p = [0.0, 0.0];
        let at = |d: f64| Product::ONE.times(o.factor(p, [d, 0.0]));
        assert_eq!(at(3.0).zone(), Zone::Safe);
        assert_eq!(at(0.8).zone(), Zone::Safe);
        assert_eq!(at(0.7).zone(), Zone::Transition);
        assert_eq!(at(0.55).zone(), Zone::Dangerous);
        assert_eq!(at(0.4).zone(), Zone::Violated);
        // Definition 5.2 would call this "transition" (one robot in a µ band) although
        // the obstacle is deep in its buffer; by W it is dangerous (docs/algorithms.md §2 Note).
        let mixed = at(0.55).times(o.factor(p, [0.0, 0.7]));
        assert_eq!(mixed.zone(), Zone::Dangerous);
        assert_eq!(Zone::Violated.region(), Region::Dangerous);
        assert_eq!(Zone::Transition.region(), Region::Transition);
    }

    #[test]
    fn gradient_bounds_follow_the_zones() {
        let o = obstacle();
        assert_eq!(o.gradient_bound(0.4), 0.0);
        assert!((o.gradient_bound(0.55) - 2.0 / 0.3).abs() < 1e-12);
        assert!((o.gradient_bound(0.7) - 2.0 * 0.2 / 0.09).abs() < 1e-12);
        assert_eq!(o.gradient_bound(0.9), 0.0);
        // The bounds hold: |dg/dd| ≤ b everywhere.
        for i in 0..=1000 {
            let d = i as f64 * 0.001;
            assert!(o.dg_dd(d).abs() <= o.gradient_bound(d) + 1e-12, "at {d}");
        }
        let c = link();
        for i in 0..=4000 {
            let d = i as f64 * 0.001;
            assert!(c.dc_dd(d).abs() <= c.gradient_bound(d) + 1e-12, "at {d}");
        }
    }
}
