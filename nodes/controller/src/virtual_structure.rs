//! Chapter 3's virtual-structure formation tracking (thesis §3.1–3.2, docs/algorithms.md §3): each
//! robot tracks its slot of a rigid structure carried by a virtual leader, with the
//! multi-region law (3.11)–(3.13): tracking with the saturated g(p̃) in the safe
//! region, the bounded potential of (3.10) over obstacle, inter-robot and
//! connectivity constraints (3.3)–(3.9) in the dangerous region, and the transition
//! functions W blending the two in between.
//!
//! Everything is in the global frame `{g}`: the robot's own pose (localisation), the
//! virtual leader x_d, the neighbours' positions, and the nearest laser point turned
//! into `{g}` with the robot's pose. Pure: no IPC (the node feeds it).

use interfaces::geometry::Pose2;
use interfaces::robot_model::{BodyVelocity, unicycle_step};

use crate::constraints::{Connectivity, Potential, Product, Separation, Zone};

/// Everything the law needs besides its inputs (Table 3.1 by default, see params).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualStructureConfig {
    /// κ > 0 of g(p̃) (3.12).
    pub kappa: f64,
    /// ζ > 0 of g(p̃): the largest tracking correction (m/s).
    pub zeta: f64,
    /// k_i > 0, the gain on ∇ϕ (3.13).
    pub k: f64,
    /// l > 0 (m): ω = [−sin θ, cos θ]·u / l (docs/algorithms.md §3 Note; the thesis has l = 1).
    pub l_m: f64,
    pub potential: Potential,
    /// r_o, δ_o, µ_o of (3.3, 3.4).
    pub obstacle: Separation,
    /// r_n, δ_n, µ_n of (3.5, 3.6).
    pub neighbour: Separation,
    /// R, δ_c, µ_c of (3.7, 3.8); R is also the range that defines N(i).
    pub link: Connectivity,
    /// R_s (m): with no obstacle point seen, a virtual one at this distance (≥ r_o +
    /// δ_o, so it has no effect; thesis §3.1.3).
    pub sensing_range_m: f64,
}

/// p_d,i = [x_d, y_d]ᵀ + R(θ_d) ˡp_i: the slot `slot` (in the virtual leader's frame
/// {l}, x ahead, y left) in `{g}` (the homogeneous transform T of thesis §3.1.1).
#[inline]
pub fn slot_position(reference: &Pose2, slot: [f64; 2]) -> [f64; 2] {
    reference.transform_point(slot)
}

/// g(p̃) of (3.12): κ p̃ while ‖p̃‖ ≤ ζ/κ, ζ p̃/‖p̃‖ beyond (continuous at ζ/κ, and
/// ‖g‖ ≤ ζ everywhere).
#[inline]
pub fn saturated_gain(error: [f64; 2], kappa: f64, zeta: f64) -> [f64; 2] {
    let norm = error[0].hypot(error[1]);
    if norm * kappa <= zeta {
        [kappa * error[0], kappa * error[1]]
    } else {
        [zeta * error[0] / norm, zeta * error[1] / norm]
    }
}

/// p̂̇_d,i(t) = (p_d,i(t + Ts) − p_d,i(t))/Ts (3.12), with x_d(t + Ts) from the virtual
/// leader's own (v, ω) held over the step (the exact discretisation of Lemma 5.3, the
/// one the virtual leader integrates with: the forward difference is then exact).
pub fn slot_rate(
    reference: &Pose2,
    v_mps: f64,
    omega_radps: f64,
    slot: [f64; 2],
    ts_s: f64,
) -> [f64; 2] {
    let next = unicycle_step(reference, BodyVelocity { v_mps, omega_radps }, ts_s);
    let (a, b) = (slot_position(reference, slot), slot_position(&next, slot));
    [(b[0] - a[0]) / ts_s, (b[1] - a[1]) / ts_s]
}

/// A neighbour k of robot i as the law sees it: its position, and whether (i, k) is
/// a desired link of N_f(i).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    pub position: [f64; 2],
    pub linked: bool,
}

/// The reference of one tick, as the virtual leader published it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationInput {
    /// x_d in `{g}`.
    pub pose: Pose2,
    pub v_mps: f64,
    pub omega_radps: f64,
}

/// What one step computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualStructureStep {
    /// p_d,i.
    pub slot: [f64; 2],
    /// p̃_i = p_d,i − p_i.
    pub error: [f64; 2],
    /// p̂̇_d,i.
    pub slot_rate: [f64; 2],
    /// u_t = p̂̇_d + g(p̃) (3.12).
    pub u_t: [f64; 2],
    /// u = u_t + u_a = W u_t − k ∇ϕ (3.13).
    pub u: [f64; 2],
    pub constraints: Product,
    pub zone: Zone,
    /// How many neighbours (|N(i)|) and links (|N_f(i)|) entered the constraints.
    pub neighbours: usize,
    pub links: usize,
    /// (3.11): v = [cos θ, sin θ]·u, ω = [−sin θ, cos θ]·u / l. Unsaturated; zero where
    /// G = 0 (no law applies: the caller stops).
    pub velocity: BodyVelocity,
}

impl VirtualStructureConfig {
    /// G = G_o G_n G_c and W = W_o W_n W_c (3.3)–(3.9) at robot position `p`, against
    /// the nearest obstacle point `obstacle` (`{g}`; a virtual one at R_s when none is
    /// seen), every neighbour within the communication range R (N(i), thesis §3.1.2) and
    /// every linked one (N_f(i); a link beyond R has c = 0, so G = 0). Returns the
    /// product and (|N(i)|, |N_f(i)|).
    pub fn constraints(
        &self,
        p: [f64; 2],
        obstacle: Option<[f64; 2]>,
        neighbours: &[Neighbour],
    ) -> (Product, usize, usize) {
        let obstacle = obstacle.unwrap_or([p[0] + self.sensing_range_m, p[1]]);
        let mut product = Product::ONE.times(self.obstacle.factor(p, obstacle));
        let (mut n, mut links) = (0, 0);
        for k in neighbours {
            let d = (p[0] - k.position[0]).hypot(p[1] - k.position[1]);
            if d <= self.link.range_m {
                n += 1;
                product = product.times(self.neighbour.factor(p, k.position));
            }
            if k.linked {
                links += 1;
                product = product.times(self.link.factor(p, k.position));
            }
        }
        (product, n, links)
    }

    /// One step of (3.11)–(3.13) for robot pose `pose` (`{g}`), slot `slot` of the
    /// formation `reference`, tick period `ts_s`.
    pub fn step(
        &self,
        pose: &Pose2,
        reference: &FormationInput,
        slot: [f64; 2],
        ts_s: f64,
        obstacle: Option<[f64; 2]>,
        neighbours: &[Neighbour],
    ) -> VirtualStructureStep {
        let p = pose.position();
        let p_d = slot_position(&reference.pose, slot);
        let error = [p_d[0] - p[0], p_d[1] - p[1]];
        let rate = if ts_s > 0.0 {
            slot_rate(
                &reference.pose,
                reference.v_mps,
                reference.omega_radps,
                slot,
                ts_s,
            )
        } else {
            // No period known: the continuous-time ṗ_d = v[cos θ_d, sin θ_d] + ω × ˡp.
            let (s, c) = reference.pose.theta.sin_cos();
            let arm = [p_d[0] - reference.pose.x, p_d[1] - reference.pose.y];
            [
                reference.v_mps * c - reference.omega_radps * arm[1],
                reference.v_mps * s + reference.omega_radps * arm[0],
            ]
        };
        let g = saturated_gain(error, self.kappa, self.zeta);
        let u_t = [rate[0] + g[0], rate[1] + g[1]];
        let (constraints, n, links) = self.constraints(p, obstacle, neighbours);
        let zone = constraints.zone();
        let grad = self.potential.gradient(&constraints);
        let w = constraints.w;
        let u = [w * u_t[0] - self.k * grad[0], w * u_t[1] - self.k * grad[1]];
        let velocity = if zone == Zone::Violated {
            BodyVelocity::default()
        } else {
            let (s, c) = pose.theta.sin_cos();
            BodyVelocity {
                v_mps: c * u[0] + s * u[1],
                omega_radps: (-s * u[0] + c * u[1]) / self.l_m,
            }
        };
        VirtualStructureStep {
            slot: p_d,
            error,
            slot_rate: rate,
            u_t,
            u,
            constraints,
            zone,
            neighbours: n,
            links,
            velocity,
        }
    }

    /// The bound on ‖u‖ of docs/algorithms.md §3 for a step: W(‖p̂̇_d‖ + ζ) + (k/(αγ^α)) Σ_j b_j.
    /// In the safe region it is the thesis's ‖p̂̇_d‖ + ζ, in the dangerous one at most
    /// its (2k/(αγ^α))(1/δ_o + |N|/δ_n + |N_f|/δ_c); it also covers overlapping regions.
    pub fn input_bound(&self, step: &VirtualStructureStep) -> f64 {
        let rate = step.slot_rate[0].hypot(step.slot_rate[1]);
        step.constraints.w * (rate + self.zeta)
            + self.k * self.potential.gradient_gain_bound() * step.constraints.gradient_bound
    }

    /// The thesis's dangerous-region bound (2k/(αγ^α))(1/δ_o + |N|/δ_n + |N_f|/δ_c).
    pub fn dangerous_bound(&self, neighbours: usize, links: usize) -> f64 {
        2.0 * self.k
            * self.potential.gradient_gain_bound()
            * (1.0 / self.obstacle.delta_m
                + neighbours as f64 / self.neighbour.delta_m
                + links as f64 / self.link.delta_m)
    }
}

/// The default desired links N_f: a minimum spanning tree of the slots (Kruskal),
/// edges by length, ties by the pair of indices (so the tree is the same on every
/// robot). Pairs `(i, j)` with i < j, in the order they were chosen.
pub fn minimum_spanning_tree(slots: &[[f64; 2]]) -> Vec<(usize, usize)> {
    let n = slots.len();
    let mut edges: Vec<(f64, usize, usize)> = Vec::with_capacity(n * n.saturating_sub(1) / 2);
    for i in 0..n {
        for j in i + 1..n {
            let d = (slots[i][0] - slots[j][0]).hypot(slots[i][1] - slots[j][1]);
            edges.push((d, i, j));
        }
    }
    edges.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut tree = Vec::with_capacity(n.saturating_sub(1));
    for (_, i, j) in edges {
        let (a, b) = (root(&mut parent, i), root(&mut parent, j));
        if a != b {
            parent[a] = b;
            tree.push((i, j));
        }
    }
    tree
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Table 3.1.
    fn table_3_1(bands: bool) -> VirtualStructureConfig {
        let mu = if bands { 0.2 } else { 0.0 };
        VirtualStructureConfig {
            kappa: 5.0,
            zeta: 0.5,
            k: 0.5,
            l_m: 1.0,
            potential: Potential::new(1.0, 1.0).unwrap(),
            obstacle: Separation::new(0.5, 0.3, mu).unwrap(),
            neighbour: Separation::new(0.5, 0.3, mu).unwrap(),
            link: Connectivity::new(3.0, 0.3, mu).unwrap(),
            sensing_range_m: 3.0,
        }
    }

    const SLOTS: [[f64; 2]; 5] = [[2.0, 0.0], [1.0, 1.0], [1.0, -1.0], [0.0, 2.0], [0.0, -2.0]];

    fn norm(v: [f64; 2]) -> f64 {
        v[0].hypot(v[1])
    }

    #[test]
    fn the_default_links_of_table_3_1_are_its_minimum_spanning_tree() {
        // docs/algorithms.md §3: 1–2, 1–3, 2–4, 3–5 (0-based here).
        let mut tree = minimum_spanning_tree(&SLOTS);
        tree.sort();
        assert_eq!(tree, vec![(0, 1), (0, 2), (1, 3), (2, 4)]);
        // Ties are broken by index: a unit square has four equal sides; the tree
        // takes (0,1), (0,2), (1,3) and never the diagonal.
        let square = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]];
        assert_eq!(minimum_spanning_tree(&square), vec![(0, 1), (0, 2), (1, 3)]);
        assert!(minimum_spanning_tree(&[[0.0, 0.0]]).is_empty());
        assert!(minimum_spanning_tree(&[]).is_empty());
    }

    #[test]
    fn slots_follow_the_virtual_leader() {
        // x_d = (0, 0, π/2): slot [2, 0] (2 m ahead) is at (0, 2), [1, 1] at (−1, 1).
        let xd = Pose2::new(0.0, 0.0, core::f64::consts::FRAC_PI_2);
        let p = slot_position(&xd, [2.0, 0.0]);
        assert!(p[0].abs() < 1e-12 && (p[1] - 2.0).abs() < 1e-12, "{p:?}");
        let p = slot_position(&xd, [1.0, 1.0]);
        assert!(
            (p[0] + 1.0).abs() < 1e-12 && (p[1] - 1.0).abs() < 1e-12,
            "{p:?}"
        );
        // The forward difference against the rigid-body velocity v t + ω × r.
        let rate = slot_rate(&xd, 0.5, 0.0, [1.0, 1.0], 0.0333);
        assert!(
            rate[0].abs() < 1e-9 && (rate[1] - 0.5).abs() < 1e-9,
            "{rate:?}"
        );
        let rate = slot_rate(&xd, 0.0, 0.1, [2.0, 0.0], 1e-4);
        // ω × r with r = (0, 2): (−0.2, 0).
        assert!(
            (rate[0] + 0.2).abs() < 1e-4 && rate[1].abs() < 1e-4,
            "{rate:?}"
        );
    }

    #[test]
    fn the_saturated_gain_is_continuous_and_bounded() {
        let (kappa, zeta) = (5.0, 0.5);
        let edge = zeta / kappa;
        for angle in [0.0, 1.0, 2.5, -2.0] {
            let dir = [f64::cos(angle), f64::sin(angle)];
            for eps in [1e-6, 1e-9] {
                let lo =
                    saturated_gain([dir[0] * (edge - eps), dir[1] * (edge - eps)], kappa, zeta);
                let hi =
                    saturated_gain([dir[0] * (edge + eps), dir[1] * (edge + eps)], kappa, zeta);
                let jump = (lo[0] - hi[0]).hypot(lo[1] - hi[1]);
                assert!(
                    jump <= 2.0 * kappa * eps * (1.0 + 1e-6),
                    "{jump} at ε = {eps}"
                );
            }
        }
        for r in [0.0, 0.05, 0.1, 0.2, 3.0, 1e6] {
            assert!(norm(saturated_gain([r, 0.0], kappa, zeta)) <= zeta + 1e-12);
        }
        assert_eq!(saturated_gain([0.0, 0.0], kappa, zeta), [0.0, 0.0]);
    }

    /// A central difference of f at p.
    fn central_difference(f: impl Fn([f64; 2]) -> f64, p: [f64; 2], h: f64) -> [f64; 2] {
        [
            (f([p[0] + h, p[1]]) - f([p[0] - h, p[1]])) / (2.0 * h),
            (f([p[0], p[1] + h]) - f([p[0], p[1] - h])) / (2.0 * h),
        ]
    }

    fn straddles(d: f64, h: f64, breakpoints: &[f64]) -> bool {
        breakpoints.iter().any(|&b| (d - b).abs() <= 2.0 * h)
    }

    const H: f64 = 1e-6;

    /// A random configuration around robot i: its pose, an obstacle point (or none),
    /// up to four neighbours, the first two linked.
    fn configuration() -> impl Strategy<Value = (Pose2, Option<[f64; 2]>, Vec<Neighbour>)> {
        (
            (-1.0..1.0f64, -1.0..1.0f64, -3.2..3.2f64),
            proptest::option::of((-2.0..2.0f64, -2.0..2.0f64)),
            proptest::collection::vec((-3.5..3.5f64, -3.5..3.5f64), 0..=4),
        )
            .prop_map(|((x, y, th), o, ns)| {
                let neighbours = ns
                    .into_iter()
                    .enumerate()
                    .map(|(k, (nx, ny))| Neighbour {
                        position: [nx, ny],
                        linked: k < 2,
                    })
                    .collect();
                (Pose2::new(x, y, th), o.map(|(a, b)| [a, b]), neighbours)
            })
    }

    fn breakpoints_hit(
        cfg: &VirtualStructureConfig,
        p: [f64; 2],
        obstacle: Option<[f64; 2]>,
        neighbours: &[Neighbour],
    ) -> bool {
        let dist = |q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]);
        let sep = |s: &Separation| [0.0, s.r_m, s.free_from_m()];
        let link = [0.0, cfg.link.range_m - cfg.link.delta_m, cfg.link.range_m];
        obstacle.is_some_and(|o| straddles(dist(o), H, &sep(&cfg.obstacle)))
            || neighbours.iter().any(|k| {
                let d = dist(k.position);
                // N(i) changes at R too.
                straddles(d, H, &sep(&cfg.neighbour)) || straddles(d, H, &link)
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, rng_seed: proptest::test_runner::RngSeed::Fixed(3), ..ProptestConfig::default() })]

        /// ∇G of the whole constraint set of (3.9) and ∇ϕ of (3.10) against central
        /// differences of G and ϕ(G), away from the points where a gradient jumps.
        #[test]
        fn constraint_and_potential_gradients_match_central_differences(
            (pose, obstacle, neighbours) in configuration(),
        ) {
            let cfg = table_3_1(true);
            let p = pose.position();
            prop_assume!(!breakpoints_hit(&cfg, p, obstacle, &neighbours));
            let g_of = |x: [f64; 2]| cfg.constraints(x, obstacle, &neighbours).0.g;
            let (here, _, _) = cfg.constraints(p, obstacle, &neighbours);
            let fd = central_difference(g_of, p, H);
            prop_assert!((here.gradient[0] - fd[0]).abs() < 1e-6 && (here.gradient[1] - fd[1]).abs() < 1e-6,
                "∇G {:?} vs {:?}", here.gradient, fd);
            let fd = central_difference(|x| cfg.potential.phi(g_of(x)), p, H);
            let grad = cfg.potential.gradient(&here);
            prop_assert!((grad[0] - fd[0]).abs() < 1e-6 && (grad[1] - fd[1]).abs() < 1e-6,
                "∇ϕ {:?} vs {:?}", grad, fd);
        }

        /// The input bounds of docs/algorithms.md §3 by region, over random configurations: safe ‖u‖ ≤
        /// ‖p̂̇_d‖ + ζ, dangerous ‖u‖ ≤ (2k/(αγ^α))(1/δ_o + |N|/δ_n + |N_f|/δ_c), and the
        /// general W(‖p̂̇_d‖ + ζ) + (k/(αγ^α)) Σ b_j everywhere (transition included).
        #[test]
        fn the_control_obeys_the_bounds_of_each_region(
            (pose, obstacle, neighbours) in configuration(),
            xd in (-2.0..2.0f64, -2.0..2.0f64, -3.2..3.2f64),
            v in 0.0..1.0f64, omega in -0.5..0.5f64, slot in 0usize..5, bands in proptest::bool::ANY,
        ) {
            let cfg = table_3_1(bands);
            let reference = FormationInput { pose: Pose2::new(xd.0, xd.1, xd.2), v_mps: v, omega_radps: omega };
            let step = cfg.step(&pose, &reference, SLOTS[slot], 0.0333, obstacle, &neighbours);
            let u = norm(step.u);
            let rate = norm(step.slot_rate);
            let tol = 1e-9;
            prop_assert!(u <= cfg.input_bound(&step) + tol, "‖u‖ = {} > {}", u, cfg.input_bound(&step));
            match step.zone {
                Zone::Safe => {
                    prop_assert!(u <= rate + cfg.zeta + tol, "safe: ‖u‖ = {} > {}", u, rate + cfg.zeta);
                    // Only tracking acts: u = u_t.
                    prop_assert!((step.u[0] - step.u_t[0]).abs() < 1e-12 && (step.u[1] - step.u_t[1]).abs() < 1e-12);
                }
                Zone::Dangerous => {
                    let bound = cfg.dangerous_bound(step.neighbours, step.links);
                    prop_assert!(u <= bound + tol, "dangerous: ‖u‖ = {} > {}", u, bound);
                    // Tracking is switched off: u = −k ∇ϕ.
                    let grad = cfg.potential.gradient(&step.constraints);
                    prop_assert!((step.u[0] + cfg.k * grad[0]).abs() < 1e-12);
                }
                Zone::Transition => {
                    prop_assert!(step.constraints.w > 0.0 && step.constraints.w < 1.0);
                    let thesis = rate + cfg.zeta + cfg.dangerous_bound(step.neighbours, step.links);
                    prop_assert!(u <= thesis + tol);
                }
                Zone::Violated => prop_assert_eq!(step.velocity, BodyVelocity::default()),
            }
            // (3.11) is a rotation of u by −θ (then ω scaled by 1/l): no gain, no loss.
            if step.zone != Zone::Violated {
                let body = step.velocity.v_mps.hypot(step.velocity.omega_radps * cfg.l_m);
                prop_assert!((body - u).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn in_free_space_the_robot_drives_onto_its_slot() {
        // Robot 1 of Table 3.1 starts 2 m behind its slot, heading π/2: u = p̂̇_d + ζ
        // along +y, v = 0.5 + 0.5 = 1 m/s, ω = 0.
        let cfg = table_3_1(true);
        let xd = FormationInput {
            pose: Pose2::new(0.0, 0.0, core::f64::consts::FRAC_PI_2),
            v_mps: 0.5,
            omega_radps: 0.0,
        };
        let pose = Pose2::new(0.0, 0.0, core::f64::consts::FRAC_PI_2);
        let step = cfg.step(&pose, &xd, SLOTS[0], 0.0333, None, &[]);
        assert_eq!(step.zone, Zone::Safe);
        assert!(
            (step.velocity.v_mps - 1.0).abs() < 1e-9,
            "{:?}",
            step.velocity
        );
        assert!(step.velocity.omega_radps.abs() < 1e-9);
        // On the slot: u = p̂̇_d only.
        let on = Pose2::new(0.0, 2.0, core::f64::consts::FRAC_PI_2);
        let step = cfg.step(&on, &xd, SLOTS[0], 0.0333, None, &[]);
        assert!(
            (step.velocity.v_mps - 0.5).abs() < 1e-9,
            "{:?}",
            step.velocity
        );
    }

    #[test]
    fn near_an_obstacle_the_robot_is_pushed_away_and_tracking_fades() {
        let cfg = table_3_1(true);
        let xd = FormationInput {
            pose: Pose2::new(0.0, 0.0, 0.0),
            v_mps: 0.5,
            omega_radps: 0.0,
        };
        // Slot far ahead (+x), an obstacle 0.6 m ahead: dangerous, u points back.
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let step = cfg.step(&pose, &xd, [5.0, 0.0], 0.0333, Some([0.6, 0.0]), &[]);
        assert_eq!(step.zone, Zone::Dangerous);
        assert!(step.u[0] < 0.0 && step.velocity.v_mps < 0.0, "{step:?}");
        // In the transition band (0.7 m): tracking is weighted by 0 < W < 1.
        let step = cfg.step(&pose, &xd, [5.0, 0.0], 0.0333, Some([0.7, 0.0]), &[]);
        assert_eq!(step.zone, Zone::Transition);
        // A neighbour inside r_n: G = 0, no law, zero command.
        let n = [Neighbour {
            position: [0.3, 0.0],
            linked: false,
        }];
        let step = cfg.step(&pose, &xd, [5.0, 0.0], 0.0333, None, &n);
        assert_eq!(step.zone, Zone::Violated);
        assert_eq!(step.velocity, BodyVelocity::default());
        // A linked neighbour near the edge of R pulls the robot towards it.
        let n = [Neighbour {
            position: [-2.9, 0.0],
            linked: true,
        }];
        let step = cfg.step(&pose, &xd, [0.0, 0.0], 0.0333, None, &n);
        assert_eq!((step.neighbours, step.links), (1, 1));
        assert!(step.u[0] < 0.0, "{step:?}");
        // An unlinked robot beyond R is not a neighbour.
        let n = [Neighbour {
            position: [3.5, 0.0],
            linked: false,
        }];
        let step = cfg.step(&pose, &xd, [0.0, 0.0], 0.0333, None, &n);
        assert_eq!((step.neighbours, step.links, step.zone), (0, 0, Zone::Safe));
    }

    #[test]
    fn without_transition_bands_w_is_a_step() {
        // The Fig. 3.7 ablation: W jumps from 0 to 1 at r_o + δ_o, never in between.
        let cfg = table_3_1(false);
        let p = [0.0, 0.0];
        for i in 0..=200 {
            let d = 0.5 + i as f64 * 0.002;
            let (c, _, _) = cfg.constraints(p, Some([d, 0.0]), &[]);
            assert!(c.w == 0.0 || c.w == 1.0, "W = {} at {d}", c.w);
            assert_eq!(c.w == 1.0, d >= 0.8);
        }
    }

    #[test]
    fn a_seeded_sweep_visits_every_region_within_its_bound() {
        // The property test above samples widely; this sweep makes sure each
        // region is actually met (and bounded) with seeded configurations.
        let cfg = table_3_1(true);
        let mut seen = [0usize; 4];
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = |lo: f64, hi: f64| {
            // xorshift64*: deterministic.
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            let x = (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64;
            lo + (hi - lo) * x
        };
        for _ in 0..20_000 {
            let pose = Pose2::new(0.0, 0.0, uniform(-3.2, 3.2));
            let angle = uniform(-3.2, 3.2);
            let d = uniform(0.45, 1.0);
            let obstacle = Some([d * angle.cos(), d * angle.sin()]);
            let k = uniform(0.45, 3.1);
            let b = uniform(-3.2, 3.2);
            let neighbours = [Neighbour {
                position: [k * b.cos(), k * b.sin()],
                linked: uniform(0.0, 1.0) < 0.5,
            }];
            let reference = FormationInput {
                pose: Pose2::new(uniform(-1.0, 1.0), uniform(-1.0, 1.0), uniform(-3.2, 3.2)),
                v_mps: 0.5,
                omega_radps: 0.01,
            };
            let step = cfg.step(&pose, &reference, SLOTS[0], 0.0333, obstacle, &neighbours);
            let u = norm(step.u);
            assert!(u <= cfg.input_bound(&step) + 1e-9);
            let i = match step.zone {
                Zone::Safe => 0,
                Zone::Transition => 1,
                Zone::Dangerous => {
                    assert!(u <= cfg.dangerous_bound(step.neighbours, step.links) + 1e-9);
                    2
                }
                Zone::Violated => 3,
            };
            seen[i] += 1;
        }
        assert!(seen.iter().all(|&n| n > 100), "regions visited: {seen:?}");
    }
}
