//! `echelon bench sim`: how fast the simulator runs, alone (no other process,
//! commands answered instantly): the real-time factor of the chapter 5 world
//! with three robots and their lasers, and the cost of one 1081-beam scan
//! against the number of obstacles. Medians on a shared machine; never
//! asserted in tests.

use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use interfaces::geometry::Pose2;
use interfaces::msg::{GroundTruth, LaserScan};
use interfaces::robot_model::BodyVelocity;
use serde::Serialize;
use sim::params::SimParams;
use sim::simulation::{RobotSetup, Simulation};

use super::stats::Percentiles;

#[derive(Debug, Serialize)]
pub struct SimBench {
    pub real_time_factor: f64,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    pub steps: u64,
    pub robots: usize,
    pub scans: u64,
    pub laser_scan_us: Vec<LaserCost>,
}

#[derive(Debug, Serialize)]
pub struct LaserCost {
    pub obstacles: usize,
    pub beams: usize,
    pub per_scan_us: Percentiles,
}

/// The robot and the world of the bench, inside the binary: it runs wherever
/// it is installed, away from the source tree.
const P3AT_URDF: &str = include_str!("../../../robots/p3at.urdf");
const CH5_WORLD: &str = include_str!("../../worlds/ch5.toml");

fn robots(starts: &[(&str, Pose2, Option<&str>)]) -> Result<Vec<RobotSetup>> {
    let model = sim::robot::parse_robot(Path::new("p3at.urdf"), P3AT_URDF)?;
    Ok(starts
        .iter()
        .map(|(name, start, leader)| RobotSetup {
            name: (*name).to_owned(),
            model: model.clone(),
            start: *start,
            leader: leader.map(str::to_owned),
        })
        .collect())
}

pub fn run(seconds: f64, json: bool) -> Result<()> {
    let result = measure(seconds)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&result)?);
    } else {
        println!(
            "simulator alone, chapter 5 world, {} robots with lasers: {:.1} s simulated in {:.3} s = {:.0}x real time",
            result.robots, result.sim_seconds, result.wall_seconds, result.real_time_factor
        );
        println!(
            "{:>10} {:>6} {:>10} {:>10} {:>10}",
            "obstacles", "beams", "p50 µs", "p99 µs", "max µs"
        );
        for cost in &result.laser_scan_us {
            let p = &cost.per_scan_us;
            println!(
                "{:>10} {:>6} {:>10.1} {:>10.1} {:>10.1}",
                cost.obstacles, cost.beams, p.p50, p.p99, p.max
            );
        }
    }
    Ok(())
}

/// Runs the simulator alone for `seconds` of stack time, then the laser costs.
pub fn measure(seconds: f64) -> Result<SimBench> {
    anyhow::ensure!(seconds > 0.0, "--seconds must be > 0");
    super::watchdog::progress("sim", "the chapter 5 world, three robots");
    let world = sim::world::parse_world(Path::new("ch5.toml"), CH5_WORLD)?;
    let team = robots(&[
        ("leader", Pose2::new(0.0, 0.0, 0.0), None),
        ("f1", Pose2::new(-1.5, 0.6, 0.0), Some("leader")),
        ("f2", Pose2::new(-1.5, -0.6, 0.0), Some("leader")),
    ])?;
    let n = team.len();
    let mut sim =
        Simulation::new(&world, team, SimParams::default(), 1).context("set up the bench")?;
    let mut scan = LaserScan::empty();
    let mut truth = GroundTruth::empty();
    let commands = vec![
        Some(BodyVelocity {
            v_mps: 0.3,
            omega_radps: 0.05
        });
        n
    ];
    let steps = (seconds / sim.params().step_s).round() as u64;
    let mut scans = 0;
    let start = Instant::now();
    for _ in 0..steps {
        for i in 0..n {
            scans += u64::from(sim.scan(i, &mut scan));
            std::hint::black_box(sim.detection(i));
            std::hint::black_box(sim.base_state(i));
            std::hint::black_box(sim.localisation(i));
        }
        sim.ground_truth(&mut truth);
        sim.advance(&commands);
    }
    let wall = start.elapsed().as_secs_f64();
    let sim_seconds = sim.elapsed_s();

    let mut laser_scan_us = Vec::new();
    for obstacles in [0usize, 8, 32, 128] {
        laser_scan_us.push(laser_cost(obstacles)?);
    }
    Ok(SimBench {
        real_time_factor: sim_seconds / wall,
        sim_seconds,
        wall_seconds: wall,
        steps,
        robots: n,
        scans,
        laser_scan_us,
    })
}

/// One robot scanning among `obstacles` disks on a ring around it.
fn laser_cost(obstacles: usize) -> Result<LaserCost> {
    let mut text = String::from("name = \"bench\"\n");
    for k in 0..obstacles {
        let a = k as f64 * std::f64::consts::TAU / obstacles.max(1) as f64;
        let r = 3.0 + (k % 7) as f64;
        text.push_str(&format!(
            "[[disk]]\ncenter = [{:.3}, {:.3}]\nradius = 0.2\n",
            r * a.cos(),
            r * a.sin()
        ));
    }
    let world = sim::world::parse_world(Path::new("bench.toml"), &text)?;
    let team = robots(&[("r0", Pose2::new(0.0, 0.0, 0.0), None)])?;
    let beams = team[0].model.laser.map(|l| l.beams).unwrap_or(0);
    let mut sim = Simulation::new(&world, team, SimParams::default(), 1)?;
    let mut scan = LaserScan::empty();
    let mut samples = Vec::with_capacity(200);
    let still = [Some(BodyVelocity::default())];
    for _ in 0..200 {
        let t = Instant::now();
        std::hint::black_box(sim.scan(0, &mut scan));
        samples.push(t.elapsed().as_nanos() as u64);
        sim.advance(&still);
    }
    Ok(LaserCost {
        obstacles,
        beams,
        per_scan_us: Percentiles::of(&mut samples),
    })
}
