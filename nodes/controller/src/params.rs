//! The controller's parameters: one table per process, `strategy` choosing the law,
//! and one optional sub-table per strategy (`[flexible]`, `[path]`,
//! `[virtual_structure]`).
//!
//! Defaults live in the `Default` impls (and [`defaults`] for the top level), nowhere
//! else: Table 5.1 for `flexible`; Table 4.1 for the path-following and avoidance
//! gains of `path`, except where noted; Table 3.1 for `virtual_structure`.

use interfaces::robot_model::VelocityLimits;
use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::constraints::{Connectivity, ConstraintError, Potential, Separation};
use crate::flexible::{FlexibleConfig, MultiObjectiveGains, TrackingGains};
use crate::leader_follower::{self, Barrier, ConditionReport, LeaderFollowerConfig, SearchConfig};
use crate::path::{AvoidanceGains, FollowingGains, Path, PathError, PathFollower};
use crate::virtual_structure::{VirtualStructureConfig, minimum_spanning_tree};

/// The control law a process runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StrategyKind {
    /// Chapter 5: a follower tracking `{r}/reference`, (5.21) and (5.31).
    Flexible,
    /// A leader driving a waypoint path, (4.11, 4.12) with Algorithm 4.1.
    Path,
    /// Chapter 4: a follower keeping its leader at (ρ_d, α_d) from the camera,
    /// (4.7)–(4.9) with Algorithms 4.1 and 4.2.
    LeaderFollower,
    /// Chapter 3: a slot of the virtual leader's structure, (3.11)–(3.13).
    VirtualStructure,
}

impl StrategyKind {
    pub fn name(self) -> &'static str {
        match self {
            StrategyKind::Flexible => "flexible",
            StrategyKind::Path => "path",
            StrategyKind::LeaderFollower => "leader_follower",
            StrategyKind::VirtualStructure => "virtual_structure",
        }
    }
}

/// The top-level defaults.
pub mod defaults {
    /// Inputs older than this (stack time) are stale: the controller stops. Three
    /// ticks of 33.3 ms.
    pub fn input_timeout_s() -> f64 {
        0.1
    }

    /// The Hokuyo on the P3-AT's top plate: x = 0.13 m, y = 0, yaw 0°
    /// (robots/p3at.urdf).
    pub fn laser_mount() -> [f64; 3] {
        [0.13, 0.0, 0.0]
    }

    /// The sector ahead the laser must see: the half-plane the robot drives
    /// into.
    pub fn laser_sector_deg() -> f64 {
        180.0
    }

    /// Half of that sector's beams must see (an echo, or none within range).
    pub fn laser_min_seeing() -> f64 {
        0.5
    }
}

/// `params` of a `controller` process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerParams {
    pub strategy: StrategyKind,
    /// Staleness bound of every input, judged on stamps (stack time), s.
    #[serde(default = "defaults::input_timeout_s")]
    pub input_timeout_s: f64,
    /// The laser's pose on the base, `[x_m, y_m, yaw_deg]`.
    #[serde(default = "defaults::laser_mount")]
    pub laser_mount: [f64; 3],
    /// The full width of the sector ahead (about the body's x axis) whose
    /// beams must see for the robot to move, degrees.
    #[serde(default = "defaults::laser_sector_deg")]
    pub laser_sector_deg: f64,
    /// The share of that sector's beams that must see (an echo, or none
    /// within range); fewer, and the robot stops as `laser_blind`.
    #[serde(default = "defaults::laser_min_seeing")]
    pub laser_min_seeing: f64,
    /// The way out of a safety stop (flexible and virtual_structure).
    #[serde(default)]
    pub recovery: crate::recovery::RecoveryParams,
    /// Parameters of `strategy = "flexible"` (all optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flexible: Option<FlexibleParams>,
    /// Parameters of `strategy = "path"` (its waypoints are required).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathParams>,
    /// Parameters of `strategy = "leader_follower"` (all optional: Table 4.1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub leader_follower: Option<LeaderFollowerParams>,
    /// Parameters of `strategy = "virtual_structure"` (its slots are required).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub virtual_structure: Option<VirtualStructureParams>,
}

/// `[flexible]`: Table 5.1 by default, but r_n = 0.81 m (two P3-AT bodies; Table 5.1 prints 0.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlexibleParams {
    /// ζ ∈ (0, 1) of (5.21).
    pub zeta: f64,
    /// b > 0 of (5.21).
    pub b: f64,
    /// ρ > 0 of (5.31).
    pub rho: f64,
    /// k_f > 0 of (5.31).
    pub k_f: f64,
    /// l > 0 (m): ω = u_y / l.
    pub l_m: f64,
    /// γ > 0 of (5.25).
    pub gamma: f64,
    /// α > 0 of (5.25).
    pub alpha: f64,
    pub r_o_m: f64,
    pub delta_o_m: f64,
    /// 0 makes W_o a step (the ablation of Fig. 3.7).
    pub mu_o_m: f64,
    pub r_n_m: f64,
    pub delta_n_m: f64,
    pub mu_n_m: f64,
    /// R_s (m): obstacle points beyond are ignored, and a virtual one sits here.
    pub sensing_range_m: f64,
    /// Laser points within the known robot's radius plus this (m) of its estimated
    /// position are not obstacles.
    pub mask_margin_m: f64,
    /// ᶠp̂̇_r differences two references at most this far apart (s); otherwise it is
    /// the reference's own feed-forward.
    pub max_reference_gap_s: f64,
}

impl Default for FlexibleParams {
    fn default() -> Self {
        Self {
            zeta: 0.9,
            b: 1.0,
            rho: 2.0,
            k_f: 0.8,
            l_m: 1.0,
            gamma: 1.0,
            alpha: 1.0,
            r_o_m: 0.5,
            delta_o_m: 0.3,
            mu_o_m: 0.2,
            // Table 5.1 prints 0.5 m, less than two P3-AT bodies (0.804 m between
            // base origins: `echelon check` refuses it); the default keeps them apart.
            r_n_m: 0.81,
            delta_n_m: 0.3,
            mu_n_m: 0.2,
            sensing_range_m: 3.0,
            mask_margin_m: 0.2,
            max_reference_gap_s: 0.1,
        }
    }
}

/// `[path]`: the waypoints and the gains of (4.11, 4.12) and Algorithm 4.1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PathParams {
    /// `[[x, y], ...]` in `{g}` (m), at least 2.
    pub waypoints: Vec<[f64; 2]>,
    /// v_follow (m/s): the leader's cruise speed (ch5: 0.4, 64 m in 160 s).
    pub cruise_speed_mps: f64,
    /// Corners are rounded with arcs of this radius (m); 0 keeps them sharp. 1 m keeps
    /// the Table 5.1 formation within its flexibility (|c| ≤ 4 at 0.4 m/s).
    pub corner_radius_m: f64,
    /// Done when the target is at the end and the robot within this of it along the
    /// path (m).
    pub goal_tolerance_m: f64,
    pub k1: f64,
    pub k2: f64,
    pub gamma: f64,
    pub theta_delta_deg: f64,
    pub beta_delta: f64,
    /// ρ_o,safe (m).
    pub rho_safe_m: f64,
    /// ρ_o,sen (m).
    pub rho_sen_m: f64,
    pub beta_ao: f64,
    /// k_αo: 0.7, not Table 4.1's 1, so that k_αo ≤ ω̄/G_αo holds for the P3-AT
    /// (≤ 0.754 with ω̄ = 5.236 rad/s).
    pub k_ao: f64,
    pub alpha_od_deg: f64,
    pub v_avoid_mps: f64,
    /// The nearest obstacle is looked for (and reported) within this range (m).
    pub sensing_range_m: f64,
}

impl Default for PathParams {
    fn default() -> Self {
        Self {
            waypoints: Vec::new(),
            cruise_speed_mps: 0.4,
            corner_radius_m: 1.0,
            goal_tolerance_m: 0.1,
            k1: 1.0,
            k2: 1.0,
            gamma: 1.0,
            theta_delta_deg: 60.0,
            beta_delta: 1.0,
            rho_safe_m: 0.5,
            rho_sen_m: 0.8,
            beta_ao: 6.0,
            k_ao: 0.7,
            alpha_od_deg: 99.0,
            v_avoid_mps: 0.3,
            sensing_range_m: 3.0,
        }
    }
}

/// `[leader_follower]`: Table 4.1 by default (docs/algorithms.md §4), except where noted.
/// Angles in degrees (`_deg`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LeaderFollowerParams {
    /// ρ_min = max(d_min, d_safe), ρ_d, ρ_max of (4.4, 4.7) (m).
    pub rho_min_m: f64,
    pub rho_d_m: f64,
    pub rho_max_m: f64,
    /// α_min, α_d, α_max of (4.4, 4.8).
    pub alpha_min_deg: f64,
    pub alpha_d_deg: f64,
    pub alpha_max_deg: f64,
    pub beta_rho: f64,
    pub beta_alpha: f64,
    /// k_rho, delta_rho, k_alpha, delta_alpha, v_bar_l_mps, v_bar_f_mps,
    /// omega_bar_f_radps: the gains and bounds of (4.9), as the strategy takes them.
    #[serde(flatten)]
    pub law: leader_follower::TrackingLaw,
    /// v_follow of (4.11, 4.12) (m/s), on the way to the last seen leader position.
    pub v_follow_mps: f64,
    pub k1: f64,
    pub k2: f64,
    pub gamma: f64,
    pub theta_delta_deg: f64,
    pub beta_delta: f64,
    /// ρ_o,safe, ρ_o,sen (m), β_αo, k_αo, α_od, v_avoid of Algorithm 4.1.
    pub rho_safe_m: f64,
    pub rho_sen_m: f64,
    pub beta_ao: f64,
    pub k_ao: f64,
    pub alpha_od_deg: f64,
    pub v_avoid_mps: f64,
    /// The nearest obstacle is looked for (and reported) within this range (m).
    pub sensing_range_m: f64,
    /// Laser points within the leader's radius plus this (m) of its position are
    /// not obstacles while it is tracked.
    pub mask_margin_m: f64,
    /// loss_after_s, hold_s, search_omega_radps, search_timeout_s,
    /// goal_tolerance_m: Algorithm 4.2's timing (our choices, not the thesis's).
    #[serde(flatten)]
    pub search: SearchConfig,
}

impl Default for LeaderFollowerParams {
    fn default() -> Self {
        Self {
            rho_min_m: 1.0,
            rho_d_m: 1.5,
            rho_max_m: 3.0,
            alpha_min_deg: -35.0,
            alpha_d_deg: 0.0,
            alpha_max_deg: 35.0,
            beta_rho: 10.0,
            beta_alpha: 1.0,
            law: leader_follower::TrackingLaw::default(),
            v_follow_mps: 0.3,
            k1: 1.0,
            k2: 1.0,
            gamma: 1.0,
            theta_delta_deg: 60.0,
            beta_delta: 1.0,
            rho_safe_m: 0.5,
            rho_sen_m: 0.8,
            beta_ao: 6.0,
            k_ao: 1.0,
            alpha_od_deg: 99.0,
            v_avoid_mps: 0.3,
            sensing_range_m: 3.0,
            mask_margin_m: 0.2,
            search: SearchConfig::default(),
        }
    }
}

/// `[virtual_structure]`: the formation (every robot's slot, the desired links) and
/// the gains of (3.3)–(3.13), Table 3.1 by default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VirtualStructureParams {
    /// ˡp_i of every robot of the formation, `{ r1 = [x, y], … }` in the virtual
    /// leader's frame (m, x ahead, y left). The same table on every robot.
    pub slots: BTreeMap<String, [f64; 2]>,
    /// The desired links N_f, `[["r1", "r2"], …]`; default: a minimum spanning tree
    /// of the slots (ties broken by robot name).
    pub links: Option<Vec<[String; 2]>>,
    /// κ of g(p̃) (3.12).
    pub kappa: f64,
    /// ζ of g(p̃) (m/s).
    pub zeta: f64,
    /// k_i, the gain on ∇ϕ (3.13).
    pub k: f64,
    /// l (m): ω = [−sin θ, cos θ]·u / l (3.11).
    pub l_m: f64,
    /// γ of (3.10).
    pub gamma: f64,
    /// α of (3.10).
    pub alpha: f64,
    pub r_o_m: f64,
    pub delta_o_m: f64,
    pub mu_o_m: f64,
    pub r_n_m: f64,
    pub delta_n_m: f64,
    pub mu_n_m: f64,
    /// R (m): robots this close can talk (N(i)) and linked ones must stay this close.
    pub comm_range_m: f64,
    pub delta_c_m: f64,
    pub mu_c_m: f64,
    /// R_s (m): obstacle points beyond are ignored; a virtual one sits here.
    pub sensing_range_m: f64,
    /// `false` removes the transition bands (µ_o = µ_n = µ_c = 0, W a step): the
    /// ablation of Fig. 3.7, whose inputs chatter.
    pub transition_bands: bool,
    /// Laser points within a known neighbour's radius plus this (m) of its position
    /// are not obstacles (the inter-robot constraint accounts for it).
    pub mask_margin_m: f64,
}

impl Default for VirtualStructureParams {
    fn default() -> Self {
        Self {
            slots: BTreeMap::new(),
            links: None,
            kappa: 5.0,
            zeta: 0.5,
            k: 0.5,
            l_m: 1.0,
            gamma: 1.0,
            alpha: 1.0,
            r_o_m: 0.5,
            delta_o_m: 0.3,
            mu_o_m: 0.2,
            r_n_m: 0.5,
            delta_n_m: 0.3,
            mu_n_m: 0.2,
            comm_range_m: 3.0,
            delta_c_m: 0.3,
            mu_c_m: 0.2,
            sensing_range_m: 3.0,
            transition_bands: true,
            mask_margin_m: 0.2,
        }
    }
}

/// The formation of `[virtual_structure]`: robots in name order, their slots, and
/// the desired links as index pairs (i < j).
#[derive(Debug, Clone, PartialEq)]
pub struct Formation {
    pub robots: Vec<String>,
    pub slots: Vec<[f64; 2]>,
    pub links: Vec<(usize, usize)>,
}

impl Formation {
    pub fn index(&self, robot: &str) -> Option<usize> {
        self.robots.iter().position(|r| r == robot)
    }

    /// The slot of `robot`.
    pub fn slot(&self, robot: &str) -> Option<[f64; 2]> {
        self.index(robot).map(|i| self.slots[i])
    }

    /// True if (a, b) is a desired link.
    pub fn linked(&self, a: usize, b: usize) -> bool {
        self.links.contains(&(a.min(b), a.max(b)))
    }
}

impl VirtualStructureParams {
    /// The formation: slots checked, links resolved (or the default tree), and the
    /// link graph connected (N_f must keep the whole group connected, thesis §3.1.5).
    pub fn formation(&self) -> Result<Formation, ParamsError> {
        let invalid = |reason: String| ParamsError::Invalid {
            key: "virtual_structure.slots",
            reason,
        };
        if self.slots.is_empty() {
            return Err(invalid("at least one robot's slot is needed".to_owned()));
        }
        let robots: Vec<String> = self.slots.keys().cloned().collect();
        let slots: Vec<[f64; 2]> = self.slots.values().copied().collect();
        if let Some((name, _)) = self
            .slots
            .iter()
            .find(|(_, s)| !(s[0].is_finite() && s[1].is_finite()))
        {
            return Err(invalid(format!("the slot of {name} is not finite")));
        }
        let links = match &self.links {
            None => minimum_spanning_tree(&slots),
            Some(given) => {
                let mut out = Vec::with_capacity(given.len());
                for [a, b] in given {
                    let find = |n: &String| {
                        robots
                            .iter()
                            .position(|r| r == n)
                            .ok_or_else(|| ParamsError::Invalid {
                                key: "virtual_structure.links",
                                reason: format!("{n} has no slot"),
                            })
                    };
                    let (i, j) = (find(a)?, find(b)?);
                    if i == j {
                        return Err(ParamsError::Invalid {
                            key: "virtual_structure.links",
                            reason: format!("{a} cannot link to itself"),
                        });
                    }
                    let pair = (i.min(j), i.max(j));
                    if !out.contains(&pair) {
                        out.push(pair);
                    }
                }
                out
            }
        };
        // Connected: a walk over the links from robot 0 reaches every robot.
        let mut reached = vec![false; robots.len()];
        let mut stack = vec![0];
        while let Some(i) = stack.pop() {
            if std::mem::replace(&mut reached[i], true) {
                continue;
            }
            for &(a, b) in &links {
                if a == i && !reached[b] {
                    stack.push(b);
                } else if b == i && !reached[a] {
                    stack.push(a);
                }
            }
        }
        if let Some(i) = reached.iter().position(|r| !r) {
            return Err(ParamsError::Invalid {
                key: "virtual_structure.links",
                reason: format!("the links do not connect {} to the formation", robots[i]),
            });
        }
        Ok(Formation {
            robots,
            slots,
            links,
        })
    }

    /// A formation that cannot sit in its own safe region (Definition 3.3): two
    /// slots inside each other's inter-robot buffer, or a desired link longer
    /// than R − δ_c in the slots themselves.
    pub fn warnings(&self) -> Vec<String> {
        let Ok(f) = self.formation() else {
            return Vec::new();
        };
        let dist = |i: usize, j: usize| {
            let (a, b) = (f.slots[i], f.slots[j]);
            (a[0] - b[0]).hypot(a[1] - b[1])
        };
        let mut out = Vec::new();
        let buffer = self.r_n_m + self.delta_n_m;
        for i in 0..f.robots.len() {
            for j in i + 1..f.robots.len() {
                if dist(i, j) < buffer {
                    out.push(format!(
                        "the slots of {} and {} are {:.2} m apart, inside r_n + δ_n = {buffer:.2} m: they are never both in the safe region",
                        f.robots[i],
                        f.robots[j],
                        dist(i, j)
                    ));
                }
            }
        }
        let reach = self.comm_range_m - self.delta_c_m;
        for &(i, j) in &f.links {
            if dist(i, j) > reach {
                out.push(format!(
                    "the link {}–{} is {:.2} m long in the slots, beyond R − δ_c = {reach:.2} m: the formation strains it",
                    f.robots[i],
                    f.robots[j],
                    dist(i, j)
                ));
            }
        }
        out
    }

    /// The law these parameters describe (µ = 0 everywhere without the bands).
    pub fn config(&self) -> Result<VirtualStructureConfig, ParamsError> {
        positive("virtual_structure.kappa", self.kappa)?;
        positive("virtual_structure.zeta", self.zeta)?;
        positive("virtual_structure.k", self.k)?;
        positive("virtual_structure.l_m", self.l_m)?;
        non_negative("virtual_structure.mask_margin_m", self.mask_margin_m)?;
        let band = |mu: f64| if self.transition_bands { mu } else { 0.0 };
        let constraint = |key| move |source| ParamsError::Constraint { key, source };
        let potential = Potential::new(self.gamma, self.alpha)
            .map_err(constraint("virtual_structure.gamma/alpha"))?;
        let obstacle = Separation::new(self.r_o_m, self.delta_o_m, band(self.mu_o_m))
            .map_err(constraint("virtual_structure.r_o_m/delta_o_m/mu_o_m"))?;
        let neighbour = Separation::new(self.r_n_m, self.delta_n_m, band(self.mu_n_m))
            .map_err(constraint("virtual_structure.r_n_m/delta_n_m/mu_n_m"))?;
        let link = Connectivity::new(self.comm_range_m, self.delta_c_m, band(self.mu_c_m))
            .map_err(constraint(
                "virtual_structure.comm_range_m/delta_c_m/mu_c_m",
            ))?;
        // The µ of the table must be valid even when the bands are switched off.
        if !self.transition_bands {
            Separation::new(self.r_o_m, self.delta_o_m, self.mu_o_m)
                .map_err(constraint("virtual_structure.r_o_m/delta_o_m/mu_o_m"))?;
            Separation::new(self.r_n_m, self.delta_n_m, self.mu_n_m)
                .map_err(constraint("virtual_structure.r_n_m/delta_n_m/mu_n_m"))?;
            Connectivity::new(self.comm_range_m, self.delta_c_m, self.mu_c_m).map_err(
                constraint("virtual_structure.comm_range_m/delta_c_m/mu_c_m"),
            )?;
        }
        require(
            self.sensing_range_m.is_finite() && self.sensing_range_m >= obstacle.free_from_m(),
            "virtual_structure.sensing_range_m",
            "finite and ≥ r_o_m + delta_o_m (a virtual obstacle there must have no effect)",
            self.sensing_range_m,
        )?;
        Ok(VirtualStructureConfig {
            kappa: self.kappa,
            zeta: self.zeta,
            k: self.k,
            l_m: self.l_m,
            potential,
            obstacle,
            neighbour,
            link,
            sensing_range_m: self.sensing_range_m,
        })
    }
}

/// Parameters that cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamsError {
    #[error("{key}: {reason}")]
    Invalid { key: &'static str, reason: String },
    #[error("{key}: {source}")]
    Constraint {
        key: &'static str,
        source: ConstraintError,
    },
    #[error("path.waypoints: {0}")]
    Path(#[from] PathError),
    #[error("strategy = \"{strategy}\" does not use a [{table}] table")]
    UnusedTable {
        strategy: &'static str,
        table: &'static str,
    },
    #[error("strategy = \"path\" needs a [path] table with its waypoints")]
    MissingPath,
    #[error("strategy = \"virtual_structure\" needs a [virtual_structure] table with the slots")]
    MissingVirtualStructure,
    #[error("{table}.{source}")]
    InTable {
        table: &'static str,
        source: Box<ParamsError>,
    },
    #[error("leader_follower: {0}")]
    LeaderFollower(#[from] leader_follower::LeaderFollowerError),
}

impl ParamsError {
    fn in_table(table: &'static str) -> impl FnOnce(ParamsError) -> ParamsError {
        move |e| ParamsError::InTable {
            table,
            source: Box::new(e),
        }
    }
}

/// The (4.11, 4.12) gains, shared by `[path]` and `[leader_follower]` (keys without
/// the table's name).
fn check_following(g: &FollowingGains, theta_delta_deg: f64) -> Result<(), ParamsError> {
    positive("k1", g.k1)?;
    positive("k2", g.k2)?;
    positive("gamma", g.gamma)?;
    positive("beta_delta", g.beta_delta)?;
    let td = theta_delta_deg;
    require(
        td.is_finite() && td > 0.0 && td <= 90.0,
        "theta_delta_deg",
        "in (0, 90]",
        td,
    )
}

/// The Algorithm 4.1 gains, shared by `[path]` and `[leader_follower]`.
fn check_avoidance(
    a: &AvoidanceGains,
    alpha_od_deg: f64,
    sensing_range_m: f64,
) -> Result<(), ParamsError> {
    positive("rho_safe_m", a.rho_safe_m)?;
    require(
        a.rho_sen_m.is_finite() && a.rho_sen_m > a.rho_safe_m,
        "rho_sen_m",
        "finite and > rho_safe_m",
        a.rho_sen_m,
    )?;
    require(
        sensing_range_m.is_finite() && sensing_range_m >= a.rho_sen_m,
        "sensing_range_m",
        "finite and ≥ rho_sen_m",
        sensing_range_m,
    )?;
    positive("beta_ao", a.beta_ao)?;
    non_negative("k_ao", a.k_ao)?;
    let od = alpha_od_deg;
    require(
        od.is_finite() && od > 0.0 && od <= 180.0,
        "alpha_od_deg",
        "in (0, 180]",
        od,
    )?;
    non_negative("v_avoid_mps", a.v_avoid_mps)
}

/// `Err` unless `ok`, naming the key and the rule.
fn require(ok: bool, key: &'static str, rule: &str, value: f64) -> Result<(), ParamsError> {
    if ok {
        Ok(())
    } else {
        Err(ParamsError::Invalid {
            key,
            reason: format!("must be {rule}, got {value}"),
        })
    }
}

fn positive(key: &'static str, value: f64) -> Result<(), ParamsError> {
    require(
        value.is_finite() && value > 0.0,
        key,
        "finite and > 0",
        value,
    )
}

fn non_negative(key: &'static str, value: f64) -> Result<(), ParamsError> {
    require(
        value.is_finite() && value >= 0.0,
        key,
        "finite and ≥ 0",
        value,
    )
}

impl ControllerParams {
    /// Checks everything that can be checked without the robot: ranges, the path,
    /// and that only the chosen strategy's table is given.
    /// What the laser must see ahead for the robot to move.
    pub fn sight(&self) -> crate::obstacle::Sight {
        crate::obstacle::Sight {
            half_width_rad: (self.laser_sector_deg / 2.0).to_radians(),
            min_seeing: self.laser_min_seeing,
        }
    }

    pub fn validate(&self) -> Result<(), ParamsError> {
        positive("input_timeout_s", self.input_timeout_s)?;
        for (i, v) in self.laser_mount.iter().enumerate() {
            const KEYS: [&str; 3] = ["laser_mount[0]", "laser_mount[1]", "laser_mount[2]"];
            require(v.is_finite(), KEYS[i], "finite", *v)?;
        }
        require(
            self.laser_sector_deg > 0.0 && self.laser_sector_deg <= 360.0,
            "laser_sector_deg",
            "in (0, 360]",
            self.laser_sector_deg,
        )?;
        require(
            (0.0..=1.0).contains(&self.laser_min_seeing),
            "laser_min_seeing",
            "in [0, 1]",
            self.laser_min_seeing,
        )?;
        let r = &self.recovery;
        for (key, value) in [
            ("recovery.after_s", r.after_s),
            ("recovery.max_s", r.max_s),
            ("recovery.turn_rate_radps", r.turn_rate_radps),
            ("recovery.speed_mps", r.speed_mps),
            ("recovery.hazard_range_m", r.hazard_range_m),
        ] {
            positive(key, value)?;
        }
        require(
            r.clearance_m >= 0.0 && r.clearance_m.is_finite(),
            "recovery.clearance_m",
            ">= 0 and finite",
            r.clearance_m,
        )?;
        // Only the chosen strategy's table may be given.
        let tables = [
            ("flexible", self.flexible.is_some(), StrategyKind::Flexible),
            ("path", self.path.is_some(), StrategyKind::Path),
            (
                "leader_follower",
                self.leader_follower.is_some(),
                StrategyKind::LeaderFollower,
            ),
            (
                "virtual_structure",
                self.virtual_structure.is_some(),
                StrategyKind::VirtualStructure,
            ),
        ];
        if let Some((table, _, _)) = tables
            .iter()
            .find(|(_, given, kind)| *given && *kind != self.strategy)
        {
            return Err(ParamsError::UnusedTable {
                strategy: self.strategy.name(),
                table,
            });
        }
        match self.strategy {
            StrategyKind::Flexible => self.flexible_params().config().map(|_| ()),
            StrategyKind::Path => self
                .path
                .as_ref()
                .ok_or(ParamsError::MissingPath)?
                .follower()
                .map(|_| ()),
            StrategyKind::LeaderFollower => self.leader_follower_params().config().map(|_| ()),
            StrategyKind::VirtualStructure => {
                let vs = self
                    .virtual_structure
                    .as_ref()
                    .ok_or(ParamsError::MissingVirtualStructure)?;
                vs.formation()?;
                vs.config().map(|_| ())
            }
        }
    }

    /// The `[leader_follower]` table, or its defaults (Table 4.1).
    pub fn leader_follower_params(&self) -> LeaderFollowerParams {
        self.leader_follower.clone().unwrap_or_default()
    }

    /// The `[flexible]` table, or its defaults.
    pub fn flexible_params(&self) -> FlexibleParams {
        self.flexible.clone().unwrap_or_default()
    }

    /// Conditions of the thesis that depend on the robot's limits: broken ones are
    /// warnings, not errors (docs/algorithms.md §4: warn, do not reject, and saturate).
    pub fn warnings(&self, limits: &VelocityLimits) -> Vec<String> {
        match (&self.strategy, &self.path, &self.virtual_structure) {
            (StrategyKind::Path, Some(p), _) => p.warnings(limits),
            (StrategyKind::LeaderFollower, _, _) => self.leader_follower_params().warnings(limits),
            (StrategyKind::VirtualStructure, _, Some(vs)) => vs.warnings(),
            _ => Vec::new(),
        }
    }
}

impl FlexibleParams {
    /// The controller configuration these parameters describe.
    pub fn config(&self) -> Result<FlexibleConfig, ParamsError> {
        let zeta_ok = self.zeta > 0.0 && self.zeta < 1.0;
        require(zeta_ok, "flexible.zeta", "in (0, 1)", self.zeta)?;
        positive("flexible.b", self.b)?;
        positive("flexible.rho", self.rho)?;
        positive("flexible.k_f", self.k_f)?;
        positive("flexible.l_m", self.l_m)?;
        non_negative("flexible.mask_margin_m", self.mask_margin_m)?;
        positive("flexible.max_reference_gap_s", self.max_reference_gap_s)?;
        let potential =
            Potential::new(self.gamma, self.alpha).map_err(|source| ParamsError::Constraint {
                key: "flexible.gamma/alpha",
                source,
            })?;
        let obstacle =
            Separation::new(self.r_o_m, self.delta_o_m, self.mu_o_m).map_err(|source| {
                ParamsError::Constraint {
                    key: "flexible.r_o_m/delta_o_m/mu_o_m",
                    source,
                }
            })?;
        let neighbour =
            Separation::new(self.r_n_m, self.delta_n_m, self.mu_n_m).map_err(|source| {
                ParamsError::Constraint {
                    key: "flexible.r_n_m/delta_n_m/mu_n_m",
                    source,
                }
            })?;
        require(
            self.sensing_range_m.is_finite() && self.sensing_range_m >= obstacle.free_from_m(),
            "flexible.sensing_range_m",
            "finite and ≥ r_o_m + delta_o_m (a virtual obstacle there must have no effect)",
            self.sensing_range_m,
        )?;
        Ok(FlexibleConfig {
            tracking: TrackingGains {
                zeta: self.zeta,
                b: self.b,
            },
            multi: MultiObjectiveGains {
                rho: self.rho,
                k_f: self.k_f,
                l_m: self.l_m,
                potential,
            },
            obstacle,
            neighbour,
            sensing_range_m: self.sensing_range_m,
            max_reference_gap_ns: (self.max_reference_gap_s * 1e9).round() as u64,
        })
    }
}

impl PathParams {
    pub fn following_gains(&self) -> FollowingGains {
        FollowingGains::from_manifest(
            self.cruise_speed_mps,
            self.k1,
            self.k2,
            self.gamma,
            self.theta_delta_deg,
            self.beta_delta,
        )
    }

    pub fn avoidance_gains(&self) -> AvoidanceGains {
        AvoidanceGains::from_manifest(
            self.rho_safe_m,
            self.rho_sen_m,
            self.beta_ao,
            self.k_ao,
            self.alpha_od_deg,
            self.v_avoid_mps,
        )
    }

    /// The path (corners rounded).
    pub fn path(&self) -> Result<Path, ParamsError> {
        non_negative("path.corner_radius_m", self.corner_radius_m)?;
        Ok(Path::new(&self.waypoints, self.corner_radius_m)?)
    }

    /// The path follower these parameters describe.
    pub fn follower(&self) -> Result<PathFollower, ParamsError> {
        let path = self.path()?;
        positive("path.cruise_speed_mps", self.cruise_speed_mps)?;
        positive("path.goal_tolerance_m", self.goal_tolerance_m)?;
        check_following(&self.following_gains(), self.theta_delta_deg)
            .map_err(ParamsError::in_table("path"))?;
        check_avoidance(
            &self.avoidance_gains(),
            self.alpha_od_deg,
            self.sensing_range_m,
        )
        .map_err(ParamsError::in_table("path"))?;
        Ok(PathFollower::new(
            path,
            self.following_gains(),
            self.avoidance_gains(),
            self.goal_tolerance_m,
        ))
    }

    /// Conditions (4.13) and k_αo ≤ ω̄/G_αo against the robot's limits.
    pub fn warnings(&self, limits: &VelocityLimits) -> Vec<String> {
        let mut out = Vec::new();
        let g = self.following_gains();
        if g.v_follow_mps > limits.v_max_mps {
            out.push(format!(
                "path.cruise_speed_mps = {} exceeds v_max = {} m/s (4.13): the command saturates",
                g.v_follow_mps, limits.v_max_mps
            ));
        }
        if g.omega_bound() > limits.omega_max_radps {
            out.push(format!(
                "(4.13): k2 + θ_δ β_δ v + (2√3/9) γ v = {:.3} > ω_max = {:.3} rad/s: ω may saturate",
                g.omega_bound(),
                limits.omega_max_radps
            ));
        }
        let a = self.avoidance_gains();
        let k_max = limits.omega_max_radps / a.g_alpha_o();
        if a.k_ao > k_max {
            out.push(format!(
                "Algorithm 4.1: k_ao = {} > ω_max/G_αo = {:.3}: the avoidance turn saturates",
                a.k_ao, k_max
            ));
        }
        if a.v_avoid_mps > limits.v_max_mps {
            out.push(format!(
                "path.v_avoid_mps = {} exceeds v_max = {} m/s",
                a.v_avoid_mps, limits.v_max_mps
            ));
        }
        out
    }
}

impl LeaderFollowerParams {
    pub fn following_gains(&self) -> FollowingGains {
        FollowingGains::from_manifest(
            self.v_follow_mps,
            self.k1,
            self.k2,
            self.gamma,
            self.theta_delta_deg,
            self.beta_delta,
        )
    }

    pub fn avoidance_gains(&self) -> AvoidanceGains {
        AvoidanceGains::from_manifest(
            self.rho_safe_m,
            self.rho_sen_m,
            self.beta_ao,
            self.k_ao,
            self.alpha_od_deg,
            self.v_avoid_mps,
        )
    }

    /// The strategy's configuration these parameters describe.
    pub fn config(&self) -> Result<LeaderFollowerConfig, ParamsError> {
        const T: &str = "leader_follower";
        let rho = Barrier::new(
            "rho_min_m < rho_d_m < rho_max_m, beta_rho",
            self.beta_rho,
            self.rho_min_m,
            self.rho_d_m,
            self.rho_max_m,
        )?;
        require(
            self.rho_min_m > 0.0,
            "leader_follower.rho_min_m",
            "> 0",
            self.rho_min_m,
        )?;
        let alpha = Barrier::new(
            "alpha_min_deg < alpha_d_deg < alpha_max_deg, beta_alpha",
            self.beta_alpha,
            self.alpha_min_deg.to_radians(),
            self.alpha_d_deg.to_radians(),
            self.alpha_max_deg.to_radians(),
        )?;
        require(
            self.alpha_min_deg > -90.0 && self.alpha_max_deg < 90.0,
            "leader_follower.alpha_min_deg/alpha_max_deg",
            "inside (−90, 90) (the law divides by cos α)",
            self.alpha_max_deg.max(-self.alpha_min_deg),
        )?;
        let named = [
            ("k_rho", self.law.k_rho),
            ("delta_rho", self.law.delta_rho),
            ("k_alpha", self.law.k_alpha),
            ("delta_alpha", self.law.delta_alpha),
            ("v_bar_l_mps", self.law.v_bar_l_mps),
            ("v_bar_f_mps", self.law.v_bar_f_mps),
            ("omega_bar_f_radps", self.law.omega_bar_f_radps),
            ("v_follow_mps", self.v_follow_mps),
            ("loss_after_s", self.search.loss_after_s),
            ("search_timeout_s", self.search.search_timeout_s),
            ("goal_tolerance_m", self.search.goal_tolerance_m),
        ];
        for (key, value) in named {
            positive(key, value).map_err(ParamsError::in_table(T))?;
        }
        for (key, value) in [
            ("hold_s", self.search.hold_s),
            ("search_omega_radps", self.search.search_omega_radps),
            ("mask_margin_m", self.mask_margin_m),
        ] {
            non_negative(key, value).map_err(ParamsError::in_table(T))?;
        }
        let following = self.following_gains();
        check_following(&following, self.theta_delta_deg).map_err(ParamsError::in_table(T))?;
        let avoidance = self.avoidance_gains();
        check_avoidance(&avoidance, self.alpha_od_deg, self.sensing_range_m)
            .map_err(ParamsError::in_table(T))?;
        Ok(LeaderFollowerConfig {
            tracking: leader_follower::TrackingGains {
                rho,
                alpha,
                law: self.law,
            },
            following,
            avoidance,
            search: self.search,
        })
    }

    /// Conditions (4.10), (4.13) and k_αo (docs/algorithms.md §4); `None` if the table
    /// cannot run at all.
    pub fn conditions(&self) -> Option<ConditionReport> {
        let c = self.config().ok()?;
        Some(ConditionReport::evaluate(
            &c.tracking,
            &c.following,
            &c.avoidance,
        ))
    }

    /// The conditions that fail, and bounds beyond the robot's limits: warnings.
    pub fn warnings(&self, limits: &VelocityLimits) -> Vec<String> {
        let mut out = self.conditions().map(|c| c.warnings()).unwrap_or_default();
        if self.law.v_bar_f_mps > limits.v_max_mps.min(-limits.v_min_mps) {
            out.push(format!(
                "leader_follower.v_bar_f_mps = {} exceeds the robot's speed limits [{}, {}] m/s",
                self.law.v_bar_f_mps, limits.v_min_mps, limits.v_max_mps
            ));
        }
        if self.law.omega_bar_f_radps > limits.omega_max_radps {
            out.push(format!(
                "leader_follower.omega_bar_f_radps = {} exceeds the robot's ω_max = {} rad/s",
                self.law.omega_bar_f_radps, limits.omega_max_radps
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ControllerParams, toml::de::Error> {
        toml::from_str(text)
    }

    fn p3at() -> VelocityLimits {
        VelocityLimits::new(-1.2, 1.2, 5.235988).unwrap()
    }

    #[test]
    fn a_flexible_table_is_optional_and_defaults_to_table_5_1() {
        let p = parse("strategy = 'flexible'").unwrap();
        p.validate().unwrap();
        let cfg = p.flexible_params().config().unwrap();
        assert_eq!(cfg.tracking.zeta, 0.9);
        assert_eq!(cfg.multi.rho, 2.0);
        assert_eq!(cfg.multi.k_f, 0.8);
        assert_eq!(cfg.obstacle, Separation::new(0.5, 0.3, 0.2).unwrap());
        assert_eq!(p.laser_mount, [0.13, 0.0, 0.0]);
        let p = parse("strategy = 'flexible'\n[flexible]\nrho = 1.0\nb = 3.0").unwrap();
        p.validate().unwrap();
        assert_eq!(p.flexible_params().b, 3.0);
    }

    #[test]
    fn the_ch5_leader_path_parses_and_passes_its_conditions() {
        let p = parse(
            "strategy = 'path'\n[path]\nwaypoints = [[0, 0], [20, 0], [20, 24], [0, 24]]\ncruise_speed_mps = 0.4",
        )
        .unwrap();
        p.validate().unwrap();
        assert!(p.warnings(&p3at()).is_empty(), "{:?}", p.warnings(&p3at()));
        // Table 4.1's k_αo = 1 and ω̄_f = 2.5: both conditions the thesis breaks.
        let t41 =
            parse("strategy = 'path'\n[path]\nwaypoints = [[0, 0], [1, 0]]\nk_ao = 1.0\nk2 = 2.0")
                .unwrap();
        let w = t41.warnings(&VelocityLimits::new(-1.0, 1.0, 2.5).unwrap());
        assert_eq!(w.len(), 2, "{w:?}");
    }

    #[test]
    fn a_leader_follower_table_is_optional_and_defaults_to_table_4_1() {
        let p = parse("strategy = 'leader_follower'").unwrap();
        p.validate().unwrap();
        let c = p.leader_follower_params().config().unwrap();
        assert_eq!(
            (
                c.tracking.rho.min,
                c.tracking.rho.desired,
                c.tracking.rho.max
            ),
            (1.0, 1.5, 3.0)
        );
        assert!((c.tracking.alpha.max - 35f64.to_radians()).abs() < 1e-12);
        assert_eq!((c.tracking.law.k_rho, c.tracking.law.k_alpha), (0.007, 0.7));
        assert_eq!(
            (c.tracking.law.v_bar_f_mps, c.tracking.law.omega_bar_f_radps),
            (1.0, 2.5)
        );
        assert_eq!((c.following.v_follow_mps, c.avoidance.k_ao), (0.3, 1.0));
        // Table 4.1's two broken conditions are warnings, with the P3-AT's limits.
        let w = p.warnings(&p3at());
        assert_eq!(w.len(), 2, "{w:#?}");
        // Beyond the robot's limits: one more.
        let fast =
            parse("strategy = 'leader_follower'\n[leader_follower]\nv_bar_f_mps = 1.5").unwrap();
        assert!(
            fast.warnings(&p3at())
                .iter()
                .any(|w| w.contains("v_bar_f_mps"))
        );
        let bad = ["strategy = 'leader_follower'\n[leader_follower]\nrho_typo = 1.0"];
        for text in bad {
            assert!(parse(text).is_err(), "parsed: {text}");
        }
        let invalid = [
            "strategy = 'leader_follower'\n[leader_follower]\nrho_d_m = 0.5",
            "strategy = 'leader_follower'\n[leader_follower]\nalpha_max_deg = 95.0",
            "strategy = 'leader_follower'\n[leader_follower]\nk_rho = 0.0",
            "strategy = 'leader_follower'\n[leader_follower]\nrho_sen_m = 0.4",
            "strategy = 'leader_follower'\n[leader_follower]\ntheta_delta_deg = 120.0",
            "strategy = 'leader_follower'\n[path]\nwaypoints = [[0, 0], [1, 0]]",
            "strategy = 'path'\n[path]\nwaypoints = [[0, 0], [1, 0]]\n[leader_follower]\nk_rho = 0.01",
        ];
        for text in invalid {
            assert!(parse(text).unwrap().validate().is_err(), "accepted: {text}");
        }
        let e = parse("strategy = 'leader_follower'\n[leader_follower]\nk_rho = -1.0")
            .unwrap()
            .validate()
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "leader_follower.k_rho: must be finite and > 0, got -1"
        );
        // The shared (4.11, 4.12) checks still name the path's keys.
        let e = parse("strategy = 'path'\n[path]\nwaypoints = [[0, 0], [1, 0]]\nk1 = 0.0")
            .unwrap()
            .validate()
            .unwrap_err();
        assert_eq!(e.to_string(), "path.k1: must be finite and > 0, got 0");
    }

    #[test]
    fn what_cannot_run_is_refused() {
        assert!(parse("strategy = 'flexible'\nspeed = 1").is_err());
        assert!(parse("strategy = 'flexible'\n[flexible]\nrho_typo = 1").is_err());
        assert!(parse("strategy = 'orbit'").is_err());
        assert!(parse("input_timeout_s = 1.0").is_err()); // strategy is required
        let cases = [
            "strategy = 'path'",
            "strategy = 'path'\n[path]\nwaypoints = [[0, 0]]",
            "strategy = 'path'\n[path]\nwaypoints = [[0, 0], [0, 0]]",
            "strategy = 'path'\n[path]\nwaypoints = [[0, 0], [1, 0]]\nrho_sen_m = 0.4",
            "strategy = 'path'\n[path]\nwaypoints = [[0, 0], [1, 0]]\n[flexible]\nrho = 1.0",
            "strategy = 'flexible'\n[path]\nwaypoints = [[0, 0], [1, 0]]",
            "strategy = 'flexible'\n[flexible]\nzeta = 1.0",
            "strategy = 'flexible'\n[flexible]\nmu_o_m = 0.5",
            "strategy = 'flexible'\n[flexible]\nsensing_range_m = 0.7",
            "strategy = 'flexible'\ninput_timeout_s = 0.0",
        ];
        for text in cases {
            let p = parse(text).unwrap();
            assert!(p.validate().is_err(), "accepted: {text}");
        }
        let e = parse("strategy = 'flexible'\n[flexible]\nzeta = 1.5")
            .unwrap()
            .validate()
            .unwrap_err();
        assert!(e.to_string().contains("flexible.zeta"), "{e}");
    }

    const TABLE_3_1: &str = "strategy = 'virtual_structure'\n[virtual_structure]\nslots = { r1 = [2.0, 0.0], r2 = [1.0, 1.0], r3 = [1.0, -1.0], r4 = [0.0, 2.0], r5 = [0.0, -2.0] }";

    #[test]
    fn a_virtual_structure_table_defaults_to_table_3_1_with_the_tree_of_its_slots() {
        let p = parse(TABLE_3_1).unwrap();
        p.validate().unwrap();
        let vs = p.virtual_structure.clone().unwrap();
        let cfg = vs.config().unwrap();
        assert_eq!((cfg.kappa, cfg.zeta, cfg.k, cfg.l_m), (5.0, 0.5, 0.5, 1.0));
        assert_eq!(cfg.obstacle, Separation::new(0.5, 0.3, 0.2).unwrap());
        assert_eq!(cfg.link, Connectivity::new(3.0, 0.3, 0.2).unwrap());
        let f = vs.formation().unwrap();
        assert_eq!(f.robots, ["r1", "r2", "r3", "r4", "r5"]);
        // docs/algorithms.md §3: 1–2, 1–3, 2–4, 3–5.
        let mut links = f.links.clone();
        links.sort();
        assert_eq!(links, vec![(0, 1), (0, 2), (1, 3), (2, 4)]);
        assert!(f.linked(1, 0) && !f.linked(1, 2));
        assert_eq!(f.slot("r4"), Some([0.0, 2.0]));
        // The ablation: µ = 0 everywhere.
        let p = parse(&format!("{TABLE_3_1}\ntransition_bands = false")).unwrap();
        let cfg = p.virtual_structure.unwrap().config().unwrap();
        assert_eq!(
            (cfg.obstacle.mu_m, cfg.neighbour.mu_m, cfg.link.mu_m),
            (0.0, 0.0, 0.0)
        );
        // Links given by hand replace the tree.
        let p = parse(&format!(
            "{TABLE_3_1}\nlinks = [['r1', 'r2'], ['r2', 'r3'], ['r3', 'r4'], ['r4', 'r5']]"
        ))
        .unwrap();
        p.validate().unwrap();
        assert_eq!(
            p.virtual_structure.unwrap().formation().unwrap().links,
            vec![(0, 1), (1, 2), (2, 3), (3, 4)]
        );
    }

    #[test]
    fn a_formation_outside_its_own_safe_region_is_warned_about() {
        let p = parse(TABLE_3_1).unwrap();
        assert!(p.warnings(&p3at()).is_empty(), "{:?}", p.warnings(&p3at()));
        // r_n + δ_n = 1.5 m > √2: r1–r2, r1–r3, r2–r4, r3–r5 too close.
        let p = parse(&format!("{TABLE_3_1}\nr_n_m = 1.2")).unwrap();
        assert_eq!(p.warnings(&p3at()).len(), 4, "{:?}", p.warnings(&p3at()));
        // A hand-made link across the formation: r4–r5 is 4 m > R − δ_c.
        let p = parse(&format!(
            "{TABLE_3_1}\nlinks = [['r1', 'r2'], ['r1', 'r3'], ['r2', 'r4'], ['r4', 'r5']]"
        ))
        .unwrap();
        let w = p.warnings(&p3at());
        assert!(w.len() == 1 && w[0].contains("r4–r5"), "{w:?}");
    }

    #[test]
    fn a_virtual_structure_that_cannot_run_is_refused() {
        let cases = [
            "strategy = 'virtual_structure'",
            "strategy = 'virtual_structure'\n[virtual_structure]\nkappa = 5.0",
            &format!("{TABLE_3_1}\nlinks = [['r1', 'r2']]"),
            &format!("{TABLE_3_1}\nlinks = [['r1', 'r9'], ['r2', 'r3']]"),
            &format!("{TABLE_3_1}\nlinks = [['r1', 'r1']]"),
            &format!("{TABLE_3_1}\nzeta = 0.0"),
            &format!("{TABLE_3_1}\nmu_c_m = 0.4"),
            &format!("{TABLE_3_1}\nmu_c_m = 0.4\ntransition_bands = false"),
            &format!("{TABLE_3_1}\ncomm_range_m = 0.2"),
            &format!("{TABLE_3_1}\nsensing_range_m = 0.7"),
            "strategy = 'virtual_structure'\n[virtual_structure]\nslots = { r1 = [nan, 0.0] }",
            "strategy = 'flexible'\n[virtual_structure]\nslots = { r1 = [0.0, 0.0] }",
        ];
        for text in cases {
            let p = parse(text).unwrap();
            assert!(p.validate().is_err(), "accepted: {text}");
        }
        assert!(parse(&format!("{TABLE_3_1}\nkapa = 5.0")).is_err());
    }
}
