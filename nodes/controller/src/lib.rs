//! The `controller` process (docs/architecture.md §2): turns the pipeline's output of a tick into
//! the robot's velocity command of that tick.
//!
//! Strategies, chosen by `strategy` in the parameters:
//! - `flexible` (chapter 5, [`flexible`]): a follower tracks `{r}/reference` with
//!   (5.21) in the safe region and the multi-objective law (5.31) near obstacles
//!   and neighbours;
//! - `path` ([`path`]): a leader drives a waypoint path with (4.11, 4.12) and the
//!   obstacle avoidance of Algorithm 4.1;
//! - `leader_follower` (chapter 4, [`leader_follower`]): a follower keeps its leader
//!   at (ρ_d, α_d) from camera detections with (4.7)–(4.9), Algorithm 4.1 on top,
//!   and Algorithm 4.2 when the leader is lost;
//! - `virtual_structure` (chapter 3, [`virtual_structure`]): each robot tracks its
//!   slot of a virtual leader's rigid structure with (3.11)–(3.13), avoiding
//!   obstacles and neighbours and keeping its desired links.
//!
//! Libraries the other chapters share: [`constraints`] (the bounded constraint
//! functions and potential of docs/algorithms.md §2) and [`flexibility`] (Theorems 5.1 and
//! 5.2, for `echelon check` and `echelon flexibility`). [`obstacle`] extracts the
//! nearest laser point. Everything but [`node`] is pure (no IPC).
//!
//! # Ports
//!
//! Node kind `controller`, one per robot `{r}` (docs/architecture.md §2). Every strategy
//! publishes `{r}/cmd` ([`BaseCommand`](interfaces::msg::BaseCommand), saturated to the robot's limits) and
//! `{r}/control_status` ([`ControlStatus`](interfaces::msg::ControlStatus): strategy, region, G, W, stop reason) once
//! per tick; what it reads depends on the strategy:
//!
//! | strategy | in | types |
//! |---|---|---|
//! | `flexible` | `{r}/reference` (trigger), `{r}/leader_estimate`, `{r}/scan`, `{r}/base` | [`Reference`](interfaces::msg::Reference), [`RelativePoseEstimate`](interfaces::msg::RelativePoseEstimate), [`LaserScan`](interfaces::msg::LaserScan), [`BaseState`](interfaces::msg::BaseState) |
//! | `path` | `sim/clock` (trigger), `{r}/pose`, `{r}/scan` | [`Tick`](interfaces::msg::Tick), [`LocalisationPose`](interfaces::msg::LocalisationPose), [`LaserScan`](interfaces::msg::LaserScan) |
//! | `leader_follower` | `sim/clock` (trigger), `{r}/leader_detection`, `{r}/scan`, `{r}/base` | [`Tick`](interfaces::msg::Tick), [`LeaderDetection`](interfaces::msg::LeaderDetection), [`LaserScan`](interfaces::msg::LaserScan), [`BaseState`](interfaces::msg::BaseState) |
//! | `virtual_structure` | `sim/clock` (trigger), `{r}/pose`, `fleet/reference`, `{r}/scan`, `fleet/{n}/pose` of the others | [`Tick`](interfaces::msg::Tick), [`LocalisationPose`](interfaces::msg::LocalisationPose), [`FormationReference`](interfaces::msg::FormationReference), [`LaserScan`](interfaces::msg::LaserScan), [`LocalisationPose`](interfaces::msg::LocalisationPose) |
//!
//! `virtual_structure` also publishes `fleet/{r}/pose` ([`LocalisationPose`](interfaces::msg::LocalisationPose)), the
//! pose it used, first thing in its tick.

pub mod constraints;
pub mod flexibility;
pub mod flexible;
pub mod leader_follower;
pub mod node;
pub mod obstacle;
pub mod params;
pub mod path;
pub mod recovery;
pub mod virtual_structure;

pub use node::{ControllerError, run};
pub use params::{
    ControllerParams, FlexibleParams, LeaderFollowerParams, ParamsError, PathParams, StrategyKind,
    VirtualStructureParams,
};
