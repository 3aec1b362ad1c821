//! The simulator: every robot of a stack, its laser, its camera's leader
//! detections and its odometry, in one process, publishing exactly the topics
//! the hardware drivers publish (docs/architecture.md §6).
//!
//! Modules: [`robot`] (the URDF), [`world`] (world files), [`scene`] (parry2d
//! geometry: ray casts, line of sight, collisions), [`simulation`] (the model, no IPC),
//! [`node`] (the glue).
//!
//! # Ports
//!
//! Node kind `sim`, one per simulated stack (docs/architecture.md §6), for every robot
//! `{r}` of the manifest:
//!
//! | | topic | type |
//! |---|---|---|
//! | in | `{r}/cmd` of every controlled robot | [`BaseCommand`](interfaces::msg::BaseCommand) |
//! | in | `recorder/progress` (lockstep: the recorder's window) | [`Tick`](interfaces::msg::Tick) |
//! | out | `{r}/scan`, at the laser's URDF rate | [`LaserScan`](interfaces::msg::LaserScan) |
//! | out | `{r}/leader_detection`, at the camera's rate | [`LeaderDetection`](interfaces::msg::LeaderDetection) |
//! | out | `{r}/base`, `{r}/pose`, every step | [`BaseState`](interfaces::msg::BaseState), [`LocalisationPose`](interfaces::msg::LocalisationPose) |
//! | out | `sim/truth`, every step (the recorder and the report only) | [`GroundTruth`](interfaces::msg::GroundTruth) |
//! | out | `sim/clock`, every step, after the step's data | [`Tick`](interfaces::msg::Tick) |

pub mod node;
pub mod params;
pub mod robot;
pub mod scene;
pub mod simulation;
pub mod spec;
pub mod world;
