//! The simulator: every robot of a stack, its laser, its camera's leader
//! detections and its odometry, in one process, publishing exactly the topics
//! the hardware drivers publish (docs/architecture.md §6).

pub mod node;
pub mod params;
pub mod robot;
pub mod scene;
pub mod simulation;
pub mod spec;
pub mod world;
