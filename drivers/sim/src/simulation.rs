//! The simulation itself, with no IPC: robots moved by the exact discretisation
//! of Lemma 5.3 with seeded wheel noise, lasers cast against the world and the
//! other robots, the camera's leader detection, localisation, odometry,
//! collisions and ground truth. `node.rs` publishes what this computes.
//!
//! Determinism: time is an integer count of steps; every random draw comes from
//! a per-robot, per-purpose stream seeded from the stack seed and a stable name
//! (`interfaces::seed`), and is drawn in a fixed order. The same scenario,
//! seed and commands give the same bytes.

use interfaces::geometry::{Pose2, angle_diff, wrap_angle};
use interfaces::msg::{
    BaseState, GroundTruth, Header, LaserScan, LeaderDetection, LocalisationPose, Tick,
};
use interfaces::robot_model::{BodyVelocity, WheelSpeeds, diff_drive_step};
use interfaces::seed::stream_seed;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::params::{ParamsError, SimParams};
use crate::scene::{RobotBody, Scene, bodies_overlap};
use crate::spec::RobotModel;
use crate::world::World;

/// One robot of the scenario, as the manifest and its URDF describe it.
#[derive(Debug, Clone)]
pub struct RobotSetup {
    pub name: String,
    pub model: RobotModel,
    pub start: Pose2,
    /// The robot whose detections this one's camera produces.
    pub leader: Option<String>,
}

/// Why a scenario cannot be simulated.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error("sim parameters name robot {0:?}, which is not in the stack")]
    UnknownRobot(String),
    #[error("robot {robot:?} follows {leader:?}, which is not in the stack")]
    UnknownLeader { robot: String, leader: String },
    #[error("robot {robot:?} starts inside obstacle {obstacle:?}")]
    StartsInObstacle { robot: String, obstacle: String },
    #[error("robots {0:?} and {1:?} start overlapping")]
    StartsOverlapping(String, String),
    #[error("{0} robots: the ground-truth message holds at most {max}", max = GroundTruth::MAX_ROBOTS)]
    TooManyRobots(usize),
    #[error("robot {0:?}: its laser has more beams than a scan message holds")]
    TooManyBeams(String),
}

struct Streams {
    wheels: Xoshiro256PlusPlus,
    encoders: Xoshiro256PlusPlus,
    laser: Xoshiro256PlusPlus,
    camera: Xoshiro256PlusPlus,
    localisation: Xoshiro256PlusPlus,
}

impl Streams {
    fn new(seed: u64, robot: &str) -> Streams {
        let stream = |purpose: &str| {
            Xoshiro256PlusPlus::seed_from_u64(stream_seed(seed, &format!("sim/{robot}/{purpose}")))
        };
        Streams {
            wheels: stream("wheels"),
            encoders: stream("encoders"),
            laser: stream("laser"),
            camera: stream("camera"),
            localisation: stream("localisation"),
        }
    }
}

struct SimRobot {
    setup: RobotSetup,
    leader: Option<usize>,
    truth: Pose2,
    odom: Pose2,
    /// What the encoders measured over the last step.
    measured: WheelSpeeds,
    /// The body velocity the robot really had over the last step.
    velocity: BodyVelocity,
    /// The last step's motion was refused because it collided.
    collided: bool,
    streams: Streams,
    laser_due_ns: u64,
    camera_due_ns: u64,
}

/// The whole simulated world, stepped by [`Simulation::advance`].
pub struct Simulation {
    scene: Scene,
    params: SimParams,
    robots: Vec<SimRobot>,
    /// Reused every step: the robots' bodies for ray casts and collisions.
    bodies: Vec<RobotBody>,
    /// Reused every scan: the ranges of one scan before noise.
    ranges: Vec<f64>,
    step: u64,
    step_ns: u64,
    /// Stack time of step 0: 0 in lockstep; the monotonic clock at the start in
    /// real time, so stamps agree with the other processes' clocks.
    epoch_ns: u64,
}

/// Nanoseconds of a period in Hz (≥ 1 ns).
fn period_ns(rate_hz: f64) -> u64 {
    ((1e9 / rate_hz).round() as u64).max(1)
}

fn gauss(rng: &mut Xoshiro256PlusPlus, sigma: f64) -> f64 {
    let z: f64 = StandardNormal.sample(rng);
    z * sigma
}

impl Simulation {
    pub fn new(
        world: &World,
        robots: Vec<RobotSetup>,
        params: SimParams,
        seed: u64,
    ) -> Result<Simulation, SetupError> {
        params.validate()?;
        if robots.len() > GroundTruth::MAX_ROBOTS {
            return Err(SetupError::TooManyRobots(robots.len()));
        }
        for name in params.referenced_robots() {
            if !robots.iter().any(|r| r.name == name) {
                return Err(SetupError::UnknownRobot(name.to_owned()));
            }
        }
        let scene = Scene::new(world);
        let mut robots = robots;
        if let Some(camera) = &params.camera {
            for setup in &mut robots {
                if let Some(spec) = setup.model.camera.as_mut() {
                    camera.apply(spec);
                }
            }
        }
        let mut sim_robots = Vec::with_capacity(robots.len());
        for setup in &robots {
            if setup
                .model
                .laser
                .is_some_and(|l| l.beams > LaserScan::MAX_BEAMS)
            {
                return Err(SetupError::TooManyBeams(setup.name.clone()));
            }
            let leader = match &setup.leader {
                Some(name) => {
                    Some(robots.iter().position(|r| &r.name == name).ok_or_else(|| {
                        SetupError::UnknownLeader {
                            robot: setup.name.clone(),
                            leader: name.clone(),
                        }
                    })?)
                }
                None => None,
            };
            let body = RobotBody {
                pose: setup.start,
                footprint: setup.model.footprint,
            };
            if let Some(obstacle) = scene.collides_with_world(&body) {
                return Err(SetupError::StartsInObstacle {
                    robot: setup.name.clone(),
                    obstacle: obstacle.to_owned(),
                });
            }
            sim_robots.push(SimRobot {
                leader,
                truth: setup.start,
                odom: Pose2::default(),
                measured: WheelSpeeds::default(),
                velocity: BodyVelocity::default(),
                collided: false,
                streams: Streams::new(seed, &setup.name),
                laser_due_ns: 0,
                camera_due_ns: 0,
                setup: setup.clone(),
            });
        }
        let bodies: Vec<RobotBody> = sim_robots
            .iter()
            .map(|r| RobotBody {
                pose: r.truth,
                footprint: r.setup.model.footprint,
            })
            .collect();
        for (i, a) in bodies.iter().enumerate() {
            for (j, b) in bodies.iter().enumerate().skip(i + 1) {
                if bodies_overlap(a, b) {
                    return Err(SetupError::StartsOverlapping(
                        sim_robots[i].setup.name.clone(),
                        sim_robots[j].setup.name.clone(),
                    ));
                }
            }
        }
        let step_ns = (params.step_s * 1e9).round() as u64;
        Ok(Simulation {
            scene,
            params,
            robots: sim_robots,
            bodies,
            ranges: vec![0.0; LaserScan::MAX_BEAMS],
            step: 0,
            step_ns,
            epoch_ns: 0,
        })
    }

    /// Steps taken so far.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Stack time of the current step, ns.
    pub fn time_ns(&self) -> u64 {
        self.epoch_ns + self.step * self.step_ns
    }

    /// Time since step 0, s (what fault windows and durations count).
    pub fn elapsed_s(&self) -> f64 {
        (self.step * self.step_ns) as f64 * 1e-9
    }

    /// Sets the stack time of step 0 (real-time mode: the monotonic clock).
    pub fn set_epoch_ns(&mut self, epoch_ns: u64) {
        self.epoch_ns = epoch_ns;
    }

    pub fn step_ns(&self) -> u64 {
        self.step_ns
    }

    /// Real time: how many whole steps the wall clock `now_ns` is past the
    /// next one (0 while the simulator keeps up): the steps it did not run.
    pub fn steps_behind(&self, now_ns: u64) -> u64 {
        let due = now_ns.saturating_sub(self.epoch_ns) / self.step_ns.max(1);
        due.saturating_sub(self.step + 1)
    }

    /// Real time: moves the clock `steps` steps on without simulating them,
    /// after the simulator did not run (stopped, starved), so that its
    /// stamps stay on the wall clock rather than behind it by the stall. The
    /// world is the simulator: it stood still meanwhile, so no robot moved,
    /// and the encoders measured nothing over the gap.
    pub fn skip(&mut self, steps: u64) {
        if steps == 0 {
            return;
        }
        for robot in &mut self.robots {
            robot.velocity = BodyVelocity::default();
            robot.measured = WheelSpeeds::default();
        }
        self.step += steps;
    }

    fn time_s(&self) -> f64 {
        self.elapsed_s()
    }

    pub fn robot_count(&self) -> usize {
        self.robots.len()
    }

    pub fn robot_name(&self, i: usize) -> &str {
        &self.robots[i].setup.name
    }

    pub fn model(&self, i: usize) -> &RobotModel {
        &self.robots[i].setup.model
    }

    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// Ground-truth pose of robot `i`.
    pub fn truth(&self, i: usize) -> Pose2 {
        self.robots[i].truth
    }

    fn header(&self) -> Header {
        Header {
            stamp_ns: self.time_ns(),
            ..Header::EMPTY
        }
    }

    /// The control tick of the current step.
    pub fn tick(&self) -> Tick {
        Tick {
            header: self.header(),
            step: self.step,
            period_ns: self.step_ns,
        }
    }

    /// What the base driver would publish: the encoders' wheel speeds over the
    /// last step, odometry integrated from them, and status.
    pub fn base_state(&self, i: usize) -> BaseState {
        let r = &self.robots[i];
        let velocity = r.setup.model.drive.body_from_wheels(r.measured);
        let mut state = BaseState::new(self.header(), r.measured, r.odom, velocity);
        state.set_motors_enabled(true);
        state.set_stalled(r.collided);
        state.set_battery_v(Some(12.6));
        state
    }

    /// The localisation stand-in: truth plus Gaussian noise (as AMCL would).
    pub fn localisation(&mut self, i: usize) -> LocalisationPose {
        let header = self.header();
        let noise = self.params.localisation;
        let r = &mut self.robots[i];
        let rng = &mut r.streams.localisation;
        let pose = Pose2::new(
            r.truth.x + gauss(rng, noise.xy_stddev_m),
            r.truth.y + gauss(rng, noise.xy_stddev_m),
            r.truth.theta + gauss(rng, noise.theta_stddev_rad),
        );
        let (sxy, sth) = (noise.xy_stddev_m.powi(2), noise.theta_stddev_rad.powi(2));
        LocalisationPose {
            header,
            pose,
            covariance: [[sxy, 0.0, 0.0], [0.0, sxy, 0.0], [0.0, 0.0, sth]],
        }
    }

    /// Robot `i`'s laser scan for this step into `out`, if it has a laser and a
    /// scan is due (at most one per step: sensors faster than the tick are
    /// sampled at the tick, docs/architecture.md §3). Ranges are in the laser frame.
    pub fn scan(&mut self, i: usize, out: &mut LaserScan) -> bool {
        let now = self.time_ns();
        let t_s = self.time_s();
        let Some(laser) = self.robots[i].setup.model.laser else {
            return false;
        };
        if now < self.robots[i].laser_due_ns {
            return false;
        }
        let period = period_ns(laser.rate_hz);
        while self.robots[i].laser_due_ns <= now {
            self.robots[i].laser_due_ns += period;
        }
        let failing: f64 = self
            .params
            .laser_faults
            .iter()
            .filter(|f| f.robot == self.robots[i].setup.name && t_s >= f.from_s && t_s < f.to_s)
            .map(|f| f.fraction)
            .fold(0.0, f64::max);
        self.sync_bodies();
        let origin = self.robots[i].truth.compose(&laser.mount);
        let increment = laser.angle_increment_rad();
        out.header = self.header();
        out.angle_min_rad = laser.angle_min_rad;
        out.angle_increment_rad = increment;
        out.range_min_m = laser.range_min_m;
        out.range_max_m = laser.range_max_m;
        out.scan_period_s = 1.0 / laser.rate_hz;
        out.time_increment_s = 0.0;
        let _ = out.set_len(laser.beams);
        let ranges = &mut self.ranges[..laser.beams];
        self.scene
            .cast_scan(origin, &laser, &self.bodies, Some(i), ranges);
        let robot = &mut self.robots[i];
        for (beam, &hit) in ranges.iter().enumerate() {
            let hit = hit.is_finite().then_some(hit);
            // Draw both numbers for every beam so the stream does not depend on
            // what the beam hit.
            let noise = gauss(&mut robot.streams.laser, laser.range_noise_stddev_m);
            let fails = rand::RngExt::random::<f64>(&mut robot.streams.laser) < failing;
            let _ = match hit {
                _ if fails => out.set(beam, 0.0, false),
                // No echo within range: clear (nothing there out to range_max).
                None => out.set_clear(beam),
                Some(d) => {
                    let r = d + noise;
                    if r >= laser.range_min_m && r <= laser.range_max_m {
                        out.set(beam, r as f32, true)
                    } else if r > laser.range_max_m {
                        out.set_clear(beam)
                    } else {
                        out.set(beam, 0.0, false)
                    }
                }
            };
        }
        true
    }

    /// Robot `i`'s detection of its leader for this step, if it has a camera and
    /// a leader and a camera frame is due: `Some` for every frame, with the
    /// values present only when the leader is within range, inside the field of
    /// view, in line of sight, and no outage is scheduled. In the robot's base
    /// frame, eq. (4.2): range ρ, bearing α, relative heading θ_l − θ_f.
    pub fn detection(&mut self, i: usize) -> Option<LeaderDetection> {
        let now = self.time_ns();
        let t_s = self.time_s();
        let camera = self.robots[i].setup.model.camera?;
        let leader = self.robots[i].leader?;
        if now < self.robots[i].camera_due_ns {
            return None;
        }
        let period = period_ns(camera.rate_hz);
        while self.robots[i].camera_due_ns <= now {
            self.robots[i].camera_due_ns += period;
        }
        self.sync_bodies();
        let follower = self.robots[i].truth;
        let target = self.robots[leader].truth;
        let cam = follower.compose(&camera.mount);
        let in_cam = cam.between(&target);
        let cam_range = in_cam.x.hypot(in_cam.y);
        let cam_bearing = in_cam.y.atan2(in_cam.x);
        let outage = self
            .params
            .camera_outages
            .iter()
            .any(|w| w.robot == self.robots[i].setup.name && w.contains(t_s));
        let visible = !outage
            && cam_range >= camera.range_min_m
            && cam_range <= camera.range_max_m
            && cam_bearing.abs() <= camera.hfov_rad / 2.0
            && self.scene.segment_clear(
                [cam.x, cam.y],
                [target.x, target.y],
                &self.bodies,
                &[i, leader],
            );
        let rel = follower.between(&target);
        let rng = &mut self.robots[i].streams.camera;
        let noise = [
            gauss(rng, camera.range_noise_stddev_m),
            gauss(rng, camera.bearing_noise_stddev_rad),
            gauss(rng, camera.heading_noise_stddev_rad),
        ];
        let header = self.header();
        Some(if visible {
            LeaderDetection::new(
                header,
                Some(rel.x.hypot(rel.y) + noise[0]),
                Some(wrap_angle(rel.y.atan2(rel.x) + noise[1])),
                Some(wrap_angle(
                    angle_diff(target.theta, follower.theta) + noise[2],
                )),
                1.0,
            )
        } else {
            LeaderDetection::new(header, None, None, None, 0.0)
        })
    }

    /// Ground truth of every robot into `out`.
    pub fn ground_truth(&self, out: &mut GroundTruth) {
        out.clear();
        out.header = self.header();
        for r in &self.robots {
            let _ = out.push(r.truth, r.velocity, r.collided);
        }
    }

    fn sync_bodies(&mut self) {
        for (body, robot) in self.bodies.iter_mut().zip(&self.robots) {
            body.pose = robot.truth;
        }
    }

    /// Moves every robot by one step under `commands[i]` (`None`: stop), held
    /// over the step (Lemma 5.3), saturated to the robot's limits, with wheel
    /// noise w of eq. (5.1). A motion that would collide with the world or
    /// another robot is refused: the robot stays and is flagged as collided.
    pub fn advance(&mut self, commands: &[Option<BodyVelocity>]) {
        let ts = self.step_ns as f64 * 1e-9;
        let t_s = self.time_s();
        self.sync_bodies();
        for i in 0..self.robots.len() {
            let command = commands.get(i).copied().flatten().unwrap_or_default();
            let slip = self
                .params
                .slips
                .iter()
                .filter(|s| s.robot == self.robots[i].setup.name && t_s >= s.from_s && t_s < s.to_s)
                .map(|s| s.factor)
                .fold(1.0, f64::min);
            let wheel_sigma = self.params.wheel_noise_stddev_mps;
            let encoder_sigma = self.params.encoder_noise_stddev_mps;
            let robot = &mut self.robots[i];
            let model = &robot.setup.model;
            let command = model.limits.saturate(command);
            let wheels = model.drive.wheels_from_body(command);
            let moving = command.v_mps != 0.0 || command.omega_radps != 0.0;
            // A robot told to stop stands still: wheel noise is noise of the
            // turning wheels (eq. 5.1), not of a braked robot.
            let noise = if moving {
                WheelSpeeds {
                    left_mps: gauss(&mut robot.streams.wheels, wheel_sigma),
                    right_mps: gauss(&mut robot.streams.wheels, wheel_sigma),
                }
            } else {
                WheelSpeeds::default()
            };
            let turning = WheelSpeeds {
                left_mps: wheels.left_mps + noise.left_mps,
                right_mps: wheels.right_mps + noise.right_mps,
            };
            let ground = WheelSpeeds {
                left_mps: turning.left_mps * slip,
                right_mps: turning.right_mps * slip,
            };
            let next = diff_drive_step(
                &robot.truth,
                &model.drive,
                ground,
                WheelSpeeds::default(),
                ts,
            );
            let mut body = self.bodies[i];
            body.pose = next;
            let hits_world = self.scene.collides_with_world(&body);
            let hits_robot = self
                .bodies
                .iter()
                .enumerate()
                .position(|(j, other)| j != i && bodies_overlap(&body, other));
            let robot = &mut self.robots[i];
            if hits_world.is_some() || hits_robot.is_some() {
                if !robot.collided {
                    let with = hits_world
                        .map(str::to_owned)
                        .or_else(|| hits_robot.map(|j| format!("robot {}", self.robots_name(j))))
                        .unwrap_or_default();
                    tracing::warn!(
                        "t = {:.2} s: {} collides with {with}; it stops",
                        t_s,
                        self.robots[i].setup.name
                    );
                }
                let robot = &mut self.robots[i];
                robot.collided = true;
                robot.velocity = BodyVelocity::default();
                robot.measured = WheelSpeeds::default();
                continue;
            }
            robot.collided = false;
            robot.truth = next;
            robot.velocity = robot.setup.model.drive.body_from_wheels(ground);
            robot.measured = WheelSpeeds {
                left_mps: turning.left_mps + gauss(&mut robot.streams.encoders, encoder_sigma),
                right_mps: turning.right_mps + gauss(&mut robot.streams.encoders, encoder_sigma),
            };
            robot.odom = diff_drive_step(
                &robot.odom,
                &robot.setup.model.drive,
                robot.measured,
                WheelSpeeds::default(),
                ts,
            );
            self.bodies[i].pose = next;
        }
        self.step += 1;
    }

    fn robots_name(&self, j: usize) -> &str {
        &self.robots[j].setup.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::parse_world;
    use std::path::Path;

    fn p3at() -> RobotModel {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots/p3at.urdf");
        let mut model = crate::robot::load_robot(&path).unwrap();
        if let Some(laser) = model.laser.as_mut() {
            laser.range_noise_stddev_m = 0.0;
        }
        if let Some(camera) = model.camera.as_mut() {
            camera.range_noise_stddev_m = 0.0;
            camera.bearing_noise_stddev_rad = 0.0;
            camera.heading_noise_stddev_rad = 0.0;
        }
        model
    }

    fn setup(name: &str, start: Pose2, leader: Option<&str>) -> RobotSetup {
        RobotSetup {
            name: name.to_owned(),
            model: p3at(),
            start,
            leader: leader.map(str::to_owned),
        }
    }

    fn world(text: &str) -> World {
        parse_world(Path::new("test.toml"), &format!("name = \"t\"\n{text}")).unwrap()
    }

    /// Beam index of laser-frame angle `a`.
    fn beam(scan: &LaserScan, a: f64) -> usize {
        ((a - scan.angle_min_rad) / scan.angle_increment_rad).round() as usize
    }

    #[test]
    fn laser_ranges_match_analytic_distances_to_a_wall_a_disk_and_a_robot() {
        let w = world(
            "[[wall]]\nfrom = [5.0, -10.0]\nto = [5.0, 10.0]\nthickness = 0.1\n\
             [[disk]]\ncenter = [0.0, 3.0]\nradius = 0.5\n",
        );
        let robots = vec![
            setup("r0", Pose2::new(0.0, 0.0, 0.0), None),
            setup("r1", Pose2::new(0.0, -3.0, 0.0), None),
        ];
        let mut sim = Simulation::new(&w, robots, SimParams::default(), 1).unwrap();
        let model = p3at();
        let mount = model.laser.unwrap().mount;
        let mut scan = LaserScan::empty();
        assert!(sim.scan(0, &mut scan));
        assert_eq!(scan.len(), 1081);
        // Straight ahead: the wall's near face at x = 4.95.
        let ahead = scan.range_m(beam(&scan, 0.0)).unwrap() as f64;
        assert!((ahead - (4.95 - mount.x)).abs() < 1e-4, "wall: {ahead}");
        // Left (+90°): the disk, hit at x = mount.x on its lower half.
        let left = scan
            .range_m(beam(&scan, std::f64::consts::FRAC_PI_2))
            .unwrap() as f64;
        let disk = 3.0 - (0.25 - mount.x * mount.x).sqrt() - mount.y;
        assert!((left - disk).abs() < 1e-4, "disk: {left} vs {disk}");
        // Right (−90°): r1's footprint, its left side at y = −3 + width/2,
        // if the beam passes within its length.
        let fp = model.footprint;
        assert!((mount.x - fp.center_x_m).abs() < fp.length_m / 2.0);
        let right = scan
            .range_m(beam(&scan, -std::f64::consts::FRAC_PI_2))
            .unwrap() as f64;
        let robot = 3.0 - fp.width_m / 2.0 + mount.y;
        assert!((right - robot).abs() < 1e-4, "robot: {right} vs {robot}");
        // At 45° the ray x = y passes between the disk and the wall's reach? It
        // hits the wall at x = 4.95 (the disk is at x = 0): range = √2 · (4.95 − x_l).
        let diag = scan
            .range_m(beam(&scan, std::f64::consts::FRAC_PI_4))
            .unwrap() as f64;
        let expected = (4.95 - mount.x) * std::f64::consts::SQRT_2;
        assert!(
            (diag - expected).abs() < 1e-3,
            "diagonal: {diag} vs {expected}"
        );
    }

    #[test]
    fn failed_beams_are_invalid_during_a_laser_fault_only() {
        let w = world("[[wall]]\nfrom = [3.0, -10.0]\nto = [3.0, 10.0]\n");
        let params: SimParams = toml::from_str(
            "[[laser_faults]]\nrobot = \"r0\"\nfrom_s = 0.1\nto_s = 0.2\nfraction = 1.0",
        )
        .unwrap();
        let mut sim =
            Simulation::new(&w, vec![setup("r0", Pose2::default(), None)], params, 1).unwrap();
        let mut scan = LaserScan::empty();
        let stop = [Some(BodyVelocity::default())];
        let mut seen = Vec::new();
        for _ in 0..10 {
            if sim.scan(0, &mut scan) {
                seen.push((sim.elapsed_s(), scan.valid_beams().count()));
            }
            sim.advance(&stop);
        }
        for (t, valid) in seen {
            if (0.1..0.2).contains(&t) {
                assert_eq!(valid, 0, "t = {t}");
            } else {
                assert!(valid > 100, "t = {t}: {valid} valid beams");
            }
        }
    }

    /// Whether a follower at `f` should see a leader at `l` (same maths as the
    /// model, written out: camera pose, range, field of view, a box that blocks).
    fn expect_visible(
        f: Pose2,
        l: Pose2,
        model: &RobotModel,
        block: Option<([f64; 2], [f64; 2])>,
    ) -> bool {
        let camera = model.camera.unwrap();
        let cam = f.compose(&camera.mount);
        let rel = cam.between(&l);
        let range = rel.x.hypot(rel.y);
        let in_fov = rel.y.atan2(rel.x).abs() <= camera.hfov_rad / 2.0;
        let blocked = block.is_some_and(|(lo, hi)| {
            // Slab test of the segment cam → leader against an axis-aligned box.
            let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
            for k in 0..2 {
                let (p, d) = ([cam.x, cam.y][k], [l.x - cam.x, l.y - cam.y][k]);
                if d.abs() < 1e-12 {
                    if p < lo[k] || p > hi[k] {
                        return false;
                    }
                } else {
                    let (a, b) = ((lo[k] - p) / d, (hi[k] - p) / d);
                    t0 = t0.max(a.min(b));
                    t1 = t1.min(a.max(b));
                }
            }
            t0 <= t1
        });
        range >= camera.range_min_m && range <= camera.range_max_m && in_fov && !blocked
    }

    fn detections(
        sim: &mut Simulation,
        steps: usize,
        cmd: [Option<BodyVelocity>; 2],
        block: Option<([f64; 2], [f64; 2])>,
    ) -> (usize, usize) {
        let model = p3at();
        let (mut seen, mut hidden) = (0, 0);
        for _ in 0..steps {
            if let Some(d) = sim.detection(1) {
                let expected = expect_visible(sim.truth(1), sim.truth(0), &model, block);
                assert_eq!(d.has_position(), expected, "t = {:.2} s", sim.elapsed_s());
                if expected {
                    let rel = sim.truth(1).between(&sim.truth(0));
                    assert!((d.range_m().unwrap() - rel.x.hypot(rel.y)).abs() < 1e-9);
                    assert!((d.bearing_rad().unwrap() - rel.y.atan2(rel.x)).abs() < 1e-9);
                    seen += 1;
                } else {
                    hidden += 1;
                }
            }
            sim.advance(&cmd);
        }
        (seen, hidden)
    }

    #[test]
    fn the_leader_vanishes_outside_the_field_of_view_and_comes_back() {
        let robots = vec![
            setup("leader", Pose2::new(2.0, 0.0, 0.0), None),
            setup("f1", Pose2::new(0.0, 0.0, 0.0), Some("leader")),
        ];
        let mut sim = Simulation::new(&world(""), robots, SimParams::default(), 1).unwrap();
        // The follower turns on the spot through a full circle.
        let turn = [
            None,
            Some(BodyVelocity {
                v_mps: 0.0,
                omega_radps: 1.0,
            }),
        ];
        let (seen, hidden) = detections(&mut sim, 200, turn, None);
        assert!(seen > 5 && hidden > 5, "seen {seen}, hidden {hidden}");
    }

    #[test]
    fn the_leader_vanishes_beyond_range_and_comes_back() {
        let far = p3at().camera.unwrap().range_max_m;
        let robots = vec![
            setup("leader", Pose2::new(far - 1.0, 0.0, 0.0), None),
            setup("f1", Pose2::new(0.0, 0.0, 0.0), Some("leader")),
        ];
        let mut sim = Simulation::new(&world(""), robots, SimParams::default(), 1).unwrap();
        // The leader drives away past the range limit, then back.
        let away = [
            Some(BodyVelocity {
                v_mps: 1.0,
                omega_radps: 0.0,
            }),
            None,
        ];
        let (seen, hidden) = detections(&mut sim, 90, away, None);
        assert!(seen > 3 && hidden > 3, "seen {seen}, hidden {hidden}");
        let back = [
            Some(BodyVelocity {
                v_mps: -1.0,
                omega_radps: 0.0,
            }),
            None,
        ];
        let (seen_back, _) = detections(&mut sim, 120, back, None);
        assert!(seen_back > 3, "the leader did not come back into range");
    }

    #[test]
    fn the_leader_vanishes_behind_a_box_and_comes_back() {
        let w = world("[[box]]\ncenter = [2.0, 0.0]\nsize = [0.3, 0.6]\n");
        let robots = vec![
            setup(
                "leader",
                Pose2::new(4.0, -2.0, std::f64::consts::FRAC_PI_2),
                None,
            ),
            setup("f1", Pose2::new(0.0, 0.0, 0.0), Some("leader")),
        ];
        let mut sim = Simulation::new(&w, robots, SimParams::default(), 1).unwrap();
        // The leader crosses behind the box (seen from the follower) and out.
        let cross = [
            Some(BodyVelocity {
                v_mps: 0.5,
                omega_radps: 0.0,
            }),
            None,
        ];
        let block = Some(([1.85, -0.3], [2.15, 0.3]));
        let (seen, hidden) = detections(&mut sim, 240, cross, block);
        assert!(seen > 10 && hidden > 3, "seen {seen}, hidden {hidden}");
    }

    #[test]
    fn no_detection_during_a_scheduled_outage_then_it_comes_back() {
        let robots = vec![
            setup("leader", Pose2::new(2.0, 0.0, 0.0), None),
            setup("f1", Pose2::new(0.0, 0.0, 0.0), Some("leader")),
        ];
        let params: SimParams =
            toml::from_str("[[camera_outages]]\nrobot = \"f1\"\nfrom_s = 0.5\nto_s = 1.0").unwrap();
        let mut sim = Simulation::new(&world(""), robots, params, 1).unwrap();
        let stop = [None, None];
        for _ in 0..60 {
            let t = sim.elapsed_s();
            if let Some(d) = sim.detection(1) {
                assert_eq!(d.has_position(), !(0.5..1.0).contains(&t), "t = {t:.3}");
            }
            sim.advance(&stop);
        }
    }

    #[test]
    fn start_poses_inside_obstacles_or_overlapping_are_refused() {
        let w = world("[[disk]]\nname = \"pillar\"\ncenter = [0.0, 0.0]\nradius = 0.3\n");
        let err = Simulation::new(
            &w,
            vec![setup("r0", Pose2::default(), None)],
            SimParams::default(),
            1,
        )
        .err()
        .unwrap();
        assert!(err.to_string().contains("pillar"), "{err}");
        let overlapping = vec![
            setup("a", Pose2::new(5.0, 0.0, 0.0), None),
            setup("b", Pose2::new(5.2, 0.0, 0.0), None),
        ];
        let err = Simulation::new(&w, overlapping, SimParams::default(), 1)
            .err()
            .unwrap();
        assert!(err.to_string().contains("overlapping"), "{err}");
    }

    #[test]
    fn a_robot_that_would_collide_stops_and_is_flagged() {
        let w = world("[[wall]]\nname = \"east\"\nfrom = [1.0, -5.0]\nto = [1.0, 5.0]\n");
        let mut sim = Simulation::new(
            &w,
            vec![setup("r0", Pose2::default(), None)],
            SimParams::default(),
            1,
        )
        .unwrap();
        let forward = [Some(BodyVelocity {
            v_mps: 0.5,
            omega_radps: 0.0,
        })];
        let mut truth = GroundTruth::empty();
        let mut collided_at = None;
        for _ in 0..120 {
            sim.advance(&forward);
            sim.ground_truth(&mut truth);
            if truth.collided(0) && collided_at.is_none() {
                collided_at = Some(sim.truth(0));
            }
        }
        let stopped = collided_at.expect("never collided");
        assert_eq!(sim.truth(0), stopped, "kept moving after the collision");
        let front = stopped.x + p3at().footprint.center_x_m + p3at().footprint.length_m / 2.0;
        assert!(
            front < 0.95 && front > 0.95 - 0.5 * 0.0333 - 1e-9,
            "front at {front}"
        );
    }

    #[test]
    fn skipped_steps_move_the_clock_on_wall_time_and_nothing_else() {
        let w = world("");
        let mut sim = Simulation::new(
            &w,
            vec![setup("r0", Pose2::default(), None)],
            SimParams::default(),
            1,
        )
        .unwrap();
        let epoch = 5_000_000_000;
        sim.set_epoch_ns(epoch);
        let step = sim.step_ns();
        let forward = [Some(BodyVelocity {
            v_mps: 0.5,
            omega_radps: 0.0,
        })];
        for _ in 0..3 {
            sim.advance(&forward);
        }
        // On time: the next step is due now, nothing missed.
        assert_eq!(sim.steps_behind(epoch + 4 * step), 0);
        assert_eq!(sim.steps_behind(epoch + 4 * step + step - 1), 0);
        // Stopped for 2 s: the wall clock is 60 steps past the next one.
        let now = epoch + 4 * step + 60 * step + step / 2;
        let behind = sim.steps_behind(now);
        assert_eq!(behind, 60);
        let (truth, odom) = (sim.truth(0), sim.base_state(0).odom);
        sim.skip(behind);
        assert_eq!(sim.step(), 63);
        assert_eq!(sim.truth(0), truth, "a skipped step moved the robot");
        let base = sim.base_state(0);
        assert_eq!(base.odom, odom, "a skipped step moved the odometry");
        assert_eq!(base.wheel_speeds, WheelSpeeds::default());
        // The next step is stamped on the wall clock, within one step of it.
        sim.advance(&forward);
        assert_eq!(sim.steps_behind(now), 0);
        assert!(sim.time_ns() <= now && now - sim.time_ns() < step);
        assert_ne!(
            sim.truth(0),
            truth,
            "the robot did not move on after the skip"
        );
    }
}
