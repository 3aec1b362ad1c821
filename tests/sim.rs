//! The simulator as its users meet it: launched from a manifest as a real
//! process, driven in lockstep by a controller (here the test itself), and
//! judged on what it publishes.

use std::collections::BTreeMap;
use std::process::Command;
use std::time::Duration;

use interfaces::msg::{BaseCommand, GroundTruth, Header, Message, Tick};
use interfaces::robot_model::BodyVelocity;
use interfaces::runtime::{Publication, Runtime, Subscription};
use interfaces::topic::names;

use crate::support::{self, LaunchedStack, unique_domain, wait_until};

const TIMEOUT: Duration = Duration::from_secs(60);

/// A lockstep manifest around one `sim` process.
fn sim_manifest(
    name: &str,
    robots: &str,
    world: Option<&str>,
    params: &str,
    duration_s: f64,
) -> std::path::PathBuf {
    let repo = support::repo();
    let world = world
        .map(|w| {
            format!(
                "world = \"{}\"\n",
                repo.join("launch/worlds").join(w).display()
            )
        })
        .unwrap_or_default();
    // The test is every robot's controller, from outside the manifest.
    let external: Vec<String> = robots
        .lines()
        .filter_map(|l| l.trim().strip_prefix("[robots.")?.strip_suffix(']'))
        .map(|r| format!("\"{r}/cmd\""))
        .collect();
    let external = external.join(", ");
    let robots = robots.replace("URDF", &repo.join("robots/p3at.urdf").display().to_string());
    support::write_manifest(
        name,
        &format!(
            "name = \"{name}\"\nmode = \"lockstep\"\nseed = 11\nduration_s = {duration_s}\n{world}\n\
             external = [{external}]\n{robots}\n\
             [process.sim]\nkind = \"sim\"\nends_stack = true\n[process.sim.params]\n{params}\n"
        ),
    )
}

/// The test as the stack's controller: answers every tick with a command per
/// robot, and hands every tick and truth to `observe`.
struct Controller {
    clock: Subscription<Tick>,
    truth: Subscription<GroundTruth>,
    cmds: Vec<Publication<BaseCommand>>,
}

impl Controller {
    /// Subscribes first, then opens the command outputs: the simulator starts
    /// stepping when it sees them, and then our inputs are already connected.
    fn new(rt: &Runtime, robots: &[&str]) -> Controller {
        let clock = rt.subscribe(&names::CLOCK.name()).unwrap();
        let truth = rt.subscribe(&names::TRUTH.name()).unwrap();
        let cmds = robots
            .iter()
            .map(|r| rt.publish(&names::CMD.of(r)).unwrap())
            .collect();
        Controller { clock, truth, cmds }
    }

    /// Runs until the stack ends; `command(step, robot)` gives each robot's
    /// command (`None`: send nothing). Returns the truth of every step.
    fn drive(
        &mut self,
        stack: &mut LaunchedStack,
        mut command: impl FnMut(u64, usize) -> Option<BodyVelocity>,
    ) -> Vec<GroundTruth> {
        let mut truths = BTreeMap::new();
        let mut finished = false;
        wait_until(TIMEOUT, || {
            let _ = self.clock.wait_for_wakeup(Duration::from_millis(20));
            self.truth
                .for_each(|t| {
                    truths.insert(t.header.stamp_ns, *t);
                })
                .unwrap();
            let mut ticks = Vec::new();
            self.clock.for_each(|t| ticks.push(*t)).unwrap();
            for tick in ticks {
                for (i, port) in self.cmds.iter_mut().enumerate() {
                    if let Some(v) = command(tick.step, i) {
                        let header = Header {
                            stamp_ns: tick.header.stamp_ns,
                            ..Header::EMPTY
                        };
                        port.publish(&BaseCommand::new(header, v)).unwrap();
                    }
                }
            }
            finished = stack.child.try_wait().unwrap().is_some();
            finished
        });
        assert!(finished, "the lockstep run did not end");
        self.truth
            .for_each(|t| {
                truths.insert(t.header.stamp_ns, *t);
            })
            .unwrap();
        truths.into_values().collect()
    }
}

#[test]
fn constant_v_and_omega_trace_the_closed_form_circle() {
    let domain = unique_domain("circle");
    let manifest = sim_manifest(
        "circle",
        "[robots.r0]\nurdf = \"URDF\"\nstart = { x_m = 1.0, y_m = -2.0, theta_deg = 30.0 }",
        None,
        "",
        5.0,
    );
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let rt = support::test_runtime(&domain, "controller");
    let mut controller = Controller::new(&rt, &["r0"]);
    let (v, w) = (0.3, 0.2);
    let truths = controller.drive(&mut stack, |_, _| {
        Some(BodyVelocity {
            v_mps: v,
            omega_radps: w,
        })
    });
    assert!(
        stack.wait_exit(TIMEOUT).unwrap().success(),
        "{:?}",
        stack.log
    );
    assert!(truths.len() >= 140, "only {} steps", truths.len());
    let (x0, y0, th0) = (1.0_f64, -2.0_f64, 30f64.to_radians());
    for truth in &truths {
        let t = truth.header.stamp_ns as f64 * 1e-9;
        let th = th0 + w * t;
        let x = x0 + v / w * (th.sin() - th0.sin());
        let y = y0 - v / w * (th.cos() - th0.cos());
        let pose = truth.poses()[0];
        assert!(
            (pose.x - x).abs() < 1e-9 && (pose.y - y).abs() < 1e-9,
            "t = {t}: {pose:?} vs ({x}, {y})"
        );
        assert!(interfaces::geometry::angle_diff(pose.theta, th).abs() < 1e-9);
    }
}

fn bytes_of<T: Message>(m: &T) -> &[u8] {
    // Messages are repr(C) with no implicit padding (checked at compile time in
    // `interfaces::msg`), so every byte is initialised.
    unsafe { std::slice::from_raw_parts((m as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// FNV-1a over every message of every topic, per topic, in arrival order.
fn record_run(seed: u64) -> BTreeMap<String, (usize, u64)> {
    let domain = unique_domain("det");
    let manifest = sim_manifest(
        &format!("det{seed}"),
        "[robots.leader]\nurdf = \"URDF\"\nrole = \"leader\"\nstart = { x_m = 1.5, y_m = 0.0 }\n\
         [robots.f1]\nurdf = \"URDF\"\nleader = \"leader\"\nstart = { x_m = 0.0, y_m = 0.0 }",
        Some("ch5.toml"),
        "wheel_noise_stddev_mps = 0.02\nencoder_noise_stddev_mps = 0.01",
        3.0,
    );
    let mut stack = LaunchedStack::launch(&manifest, &domain, &["--seed", &seed.to_string()]);
    let rt = support::test_runtime(&domain, "recorder");
    let mut hashes: BTreeMap<String, (usize, u64)> = BTreeMap::new();
    macro_rules! topics {
        ($($name:expr => $topic:expr),* $(,)?) => {{
            ( $( ($name.to_string(), rt.subscribe(&$topic).unwrap()), )* )
        }};
    }
    let subs = topics!(
        "leader/scan" => names::SCAN.of("leader"),
        "f1/scan" => names::SCAN.of("f1"),
        "f1/leader_detection" => names::LEADER_DETECTION.of("f1"),
        "leader/base" => names::BASE.of("leader"),
        "f1/base" => names::BASE.of("f1"),
        "f1/pose" => names::POSE.of("f1"),
    );
    let mut fold = |name: &str, bytes: &[u8]| {
        let entry = hashes
            .entry(name.to_owned())
            .or_insert((0, 0xcbf2_9ce4_8422_2325));
        entry.0 += 1;
        for b in bytes {
            entry.1 = (entry.1 ^ u64::from(*b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    let mut controller = Controller::new(&rt, &["leader", "f1"]);
    let truths = {
        let subs = &subs;
        let fold = &mut fold;
        controller.drive(&mut stack, |step, robot| {
            subs.0.1.for_each(|m| fold(&subs.0.0, bytes_of(m))).unwrap();
            subs.1.1.for_each(|m| fold(&subs.1.0, bytes_of(m))).unwrap();
            subs.2.1.for_each(|m| fold(&subs.2.0, bytes_of(m))).unwrap();
            subs.3.1.for_each(|m| fold(&subs.3.0, bytes_of(m))).unwrap();
            subs.4.1.for_each(|m| fold(&subs.4.0, bytes_of(m))).unwrap();
            subs.5.1.for_each(|m| fold(&subs.5.0, bytes_of(m))).unwrap();
            let t = step as f64 * 0.0333;
            Some(match robot {
                0 => BodyVelocity {
                    v_mps: 0.3,
                    omega_radps: 0.1 * (0.5 * t).sin(),
                },
                _ => BodyVelocity {
                    v_mps: 0.25,
                    omega_radps: 0.05,
                },
            })
        })
    };
    subs.0.1.for_each(|m| fold(&subs.0.0, bytes_of(m))).unwrap();
    subs.1.1.for_each(|m| fold(&subs.1.0, bytes_of(m))).unwrap();
    subs.2.1.for_each(|m| fold(&subs.2.0, bytes_of(m))).unwrap();
    subs.3.1.for_each(|m| fold(&subs.3.0, bytes_of(m))).unwrap();
    subs.4.1.for_each(|m| fold(&subs.4.0, bytes_of(m))).unwrap();
    subs.5.1.for_each(|m| fold(&subs.5.0, bytes_of(m))).unwrap();
    for truth in &truths {
        fold("sim/truth", bytes_of(truth));
    }
    assert!(
        stack.wait_exit(TIMEOUT).unwrap().success(),
        "{:?}",
        stack.log
    );
    hashes
}

#[test]
fn the_same_seed_gives_byte_identical_sensor_and_truth_streams() {
    let a = record_run(5);
    let b = record_run(5);
    for (topic, (count, _)) in &a {
        assert!(*count > 10, "{topic}: only {count} messages");
    }
    assert_eq!(a.len(), 7, "{a:?}");
    assert_eq!(a, b, "two runs with seed 5 differ");
    let c = record_run(6);
    assert_ne!(
        a["f1/base"].1, c["f1/base"].1,
        "the seed does not reach the wheel noise"
    );
    assert_ne!(
        a["f1/scan"].1, c["f1/scan"].1,
        "the seed does not reach the laser noise"
    );
}

#[test]
fn a_silent_controller_is_stopped_each_step_and_the_run_goes_on() {
    let domain = unique_domain("silent");
    let manifest = sim_manifest(
        "silent",
        "[robots.r0]\nurdf = \"URDF\"\nstart = { x_m = 0.0, y_m = 0.0 }\n\
         [robots.r1]\nurdf = \"URDF\"\nstart = { x_m = 0.0, y_m = 3.0 }",
        None,
        "command_deadline_ms = 20\nstart_timeout_s = 0.5",
        1.0,
    );
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let rt = support::test_runtime(&domain, "controller");
    // Only r0 has a controller, and it goes silent after one second... of
    // stack time: it answers steps 0..15 only.
    let mut controller = Controller::new(&rt, &["r0"]);
    let truths = controller.drive(&mut stack, |step, _| {
        (step < 15).then_some(BodyVelocity {
            v_mps: 0.5,
            omega_radps: 0.0,
        })
    });
    let status = stack.wait_exit(TIMEOUT).expect("the simulator hung");
    assert!(status.success(), "{:?}", stack.log);
    let last = truths.last().unwrap();
    assert!(
        last.header.stamp_ns as f64 * 1e-9 > 0.95,
        "the run stopped early"
    );
    let r0 = last.poses()[0];
    let r1 = last.poses()[1];
    assert!(
        (r0.x - 0.5 * 15.0 * 0.0333).abs() < 1e-6,
        "r0 moved only while commanded: {r0:?}"
    );
    assert_eq!(
        (r1.x, r1.y),
        (0.0, 3.0),
        "r1 had no controller and must not move"
    );
    assert!(
        stack.log.iter().any(|l| l.contains("no command from r1")),
        "{:?}",
        stack.log
    );
}

/// Ctrl-C while the simulator waits for its controllers (here: none ever
/// comes, and it would wait ten minutes): it stops at once, by itself, instead
/// of making the launcher kill it after the grace period.
#[test]
fn an_interrupt_while_waiting_for_controllers_stops_the_simulator_cleanly() {
    let domain = unique_domain("startint");
    let manifest = sim_manifest(
        "startint",
        "[robots.r0]\nurdf = \"URDF\"\nstart = { x_m = 0.0, y_m = 0.0 }",
        None,
        "start_timeout_s = 600.0",
        10.0,
    );
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    assert!(
        wait_until(TIMEOUT, || stack
            .drain_log()
            .iter()
            .any(|l| l.contains("sim ready"))),
        "the simulator never became ready: {:?}",
        stack.log
    );
    stack.interrupt();
    let status = stack
        .wait_exit(TIMEOUT)
        .expect("the launcher hung after Ctrl-C");
    let log = stack.log.join("\n");
    assert!(
        log.contains("stopping before the first step") && log.contains("stopped by signal"),
        "the simulator did not stop by itself: {log}"
    );
    assert!(
        !log.contains("killing it"),
        "the simulator had to be killed: {log}"
    );
    assert!(
        status.code().is_some(),
        "the launcher died of a signal: {status:?}"
    );
}

#[test]
fn bad_robots_and_worlds_are_refused_before_anything_starts() {
    let repo = support::repo();
    let urdf = std::fs::read_to_string(repo.join("robots/p3at.urdf")).unwrap();
    let dir = std::env::temp_dir().join(format!("echelon-sim-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let broken = dir.join("broken.urdf");
    std::fs::write(&broken, urdf.replacen("<robot", "<robot><unclosed", 1)).unwrap();
    let bad_world = dir.join("bad_world.toml");
    std::fs::write(
        &bad_world,
        "name = \"w\"\n[[disk]]\ncenter = [1.0, 1.0]\nradius = -0.5\n",
    )
    .unwrap();
    let inside = dir.join("inside.toml");
    std::fs::write(
        &inside,
        "name = \"w\"\n[[disk]]\nname = \"pillar\"\ncenter = [0.0, 0.0]\nradius = 0.5\n",
    )
    .unwrap();
    let cases = [
        (
            format!("urdf = \"{}\"", broken.display()),
            None,
            "broken.urdf",
        ),
        (
            format!("urdf = \"{}\"", repo.join("robots/p3at.urdf").display()),
            Some(&bad_world),
            "bad_world.toml:4",
        ),
        (
            format!("urdf = \"{}\"", repo.join("robots/p3at.urdf").display()),
            Some(&inside),
            "pillar",
        ),
    ];
    for (robot, world, expect) in cases {
        let world = world
            .map(|w| format!("world = \"{}\"\n", w.display()))
            .unwrap_or_default();
        let manifest = support::write_manifest(
            "bad-sim",
            &format!(
                "name = \"badsim\"\nmode = \"lockstep\"\n{world}[robots.r0]\n{robot}\n\
                 [process.sim]\nkind = \"sim\"\n"
            ),
        );
        for sub in ["check", "launch"] {
            let domain = unique_domain("badsim");
            let mut command = Command::new(support::echelon());
            command.arg(sub).arg(&manifest);
            if sub == "launch" {
                command.arg("--domain").arg(domain.name());
            }
            let output = command.output().unwrap();
            let stderr = String::from_utf8_lossy(&output.stderr);
            assert_eq!(output.status.code(), Some(2), "{sub}: {stderr}");
            assert!(
                stderr.contains(expect),
                "{sub}: wanted {expect:?} in {stderr}"
            );
        }
    }
}
