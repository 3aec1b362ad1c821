//! The Pioneer driver as a real process (`echelon node pioneer`) against the
//! ARCOS emulator on a pseudo-terminal, commanded by another real process.
//! When that publisher is SIGKILLed, the emulated robot's wheels must be still
//! within the command timeout (0.5 s) plus one SIP period (0.1 s): asserted on
//! the emulator's own timestamps, measured, never by sleeping
//! (docs/protocols.md §4.2 item 1).

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ::pioneer::codec::cmd;
use ::pioneer::emulator::{Emulator, EmulatorConfig, Fault};
use interfaces::msg::{BaseCommand, BaseState, Header};
use interfaces::robot_model::BodyVelocity;
use interfaces::runtime::monotonic_ns;
use interfaces::topic::names;

use crate::support::{self, LaunchedStack, unique_domain, wait_until};

const ROBOT: &str = "p1";
const SPEED_MPS: f64 = 0.15;
/// The publisher's period (it publishes well above 1/timeout, docs/protocols.md §4.2).
const PUBLISH_PERIOD: Duration = Duration::from_millis(20);
const HELPER_ENV: &str = "ECHELON_PIONEER_TEST_PUBLISHER_DOMAIN";

/// Not a test: the command publisher, run as its own process by
/// `sigkill_of_the_command_publisher_stops_the_robot` (this harness binary
/// re-executed with this test selected). Publishes `{ROBOT}/cmd` until killed
/// (bounded at 2 minutes).
#[test]
#[ignore = "helper process of sigkill_of_the_command_publisher_stops_the_robot"]
fn cmd_publisher_process() {
    let Ok(domain) = std::env::var(HELPER_ENV) else {
        return;
    };
    let domain = interfaces::runtime::Domain::new(&domain).unwrap();
    let rt = support::test_runtime(&domain, "cmd-publisher");
    let mut port = rt.publish(&names::CMD.of(ROBOT)).unwrap();
    let end = Instant::now() + Duration::from_secs(120);
    while Instant::now() < end {
        let command = BaseCommand::new(
            Header::new(monotonic_ns()),
            BodyVelocity {
                v_mps: SPEED_MPS,
                omega_radps: 0.0,
            },
        );
        port.publish(&command).unwrap();
        std::thread::sleep(PUBLISH_PERIOD);
    }
}

fn spawn_publisher(domain: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args([
            "pioneer::cmd_publisher_process",
            "--exact",
            "--ignored",
            "--nocapture",
        ])
        .env(HELPER_ENV, domain)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn sigkill_of_the_command_publisher_stops_the_robot() {
    let domain = unique_domain("pioneer");
    let emu = Emulator::pty(EmulatorConfig::default()).unwrap();
    // A previous driver died with the robot open: the handshake must cope.
    emu.inject(Fault::SessionLeftOpen);
    let rt = support::test_runtime(&domain, "test");
    let base = rt.subscribe(&names::BASE.of(ROBOT)).unwrap();

    let mut driver = Command::new(support::echelon());
    driver
        .args([
            "node",
            "pioneer",
            "--robot",
            ROBOT,
            "--name",
            "p1/pioneer",
            "--domain",
        ])
        .arg(domain.name())
        .arg("--params")
        // A stiff deceleration so that the stop itself takes a fraction of
        // the SIP period (the emulator integrates it).
        .arg(format!(
            "device = \"{}\"\ntrans_decel_mps2 = 3.0\nreply_timeout_s = 0.3",
            emu.address()
        ));
    let mut driver = LaunchedStack::spawn(driver);
    let mut publisher = spawn_publisher(domain.name());

    // The robot moves, and the driver reports it on `{robot}/base`.
    let mut last: Option<BaseState> = None;
    let moving = wait_until(Duration::from_secs(30), || {
        base.for_each(|s| last = Some(*s)).unwrap();
        last.is_some_and(|s| s.motors_enabled() && (s.velocity.v_mps - SPEED_MPS).abs() < 0.005)
            && emu.snapshot().v_mmps >= SPEED_MPS * 1000.0 - 1.0
    });
    assert!(
        moving,
        "the robot did not move: {:?}, {:?}\n{}",
        last,
        emu.snapshot(),
        driver.drain_log().join("\n")
    );
    let state = last.unwrap();
    assert!(!state.estop());
    assert!(state.battery_v().is_some());
    assert!(state.header.seq > 0 || state.header.stamp_ns > 0);

    // SIGKILL the publisher: no goodbye, no last command.
    let killed_at = Instant::now();
    publisher.kill().unwrap();
    publisher.wait().unwrap();
    assert!(
        wait_until(Duration::from_secs(10), || {
            let s = emu.snapshot();
            s.v_mmps == 0.0 && s.omega_degps == 0.0
        }),
        "the robot never stopped: {:?}",
        emu.snapshot()
    );
    let wheels = emu.wheel_log();
    let still = wheels
        .iter()
        .find(|w| w.at > killed_at && w.left_mmps == 0.0 && w.right_mmps == 0.0)
        .expect("a still sample after the kill");
    let stopped_after = still.at.duration_since(killed_at);
    let stop_command = emu
        .motion_log()
        .into_iter()
        .find(|e| e.at > killed_at && e.command == cmd::VEL && e.value == 0)
        .expect("the driver sent a stop");
    let commanded_after = stop_command.at.duration_since(killed_at);
    eprintln!(
        "publisher SIGKILLed: stop sent after {commanded_after:?}, wheels still after {stopped_after:?}"
    );
    // 0.5 s timeout + one 100 ms SIP period.
    assert!(
        stopped_after <= Duration::from_millis(600),
        "the wheels stopped {stopped_after:?} after the kill"
    );
    // Not early: the last command (≤ one publish period before the kill)
    // was honoured for the whole timeout.
    assert!(
        commanded_after + PUBLISH_PERIOD >= Duration::from_millis(500),
        "stopped early, {commanded_after:?} after the kill"
    );
    assert_eq!(
        emu.snapshot().watchdog_trips,
        0,
        "the host stopped it, not the firmware"
    );

    // Orderly shutdown of the driver: ENABLE 0 and CLOSE reach the robot.
    driver.interrupt();
    let status = driver.wait_exit(Duration::from_secs(10));
    assert!(
        status.is_some_and(|s| s.success()),
        "{status:?}\n{}",
        driver.log.join("\n")
    );
    let s = emu.snapshot();
    assert!(!s.open && !s.motors_enabled, "{s:?}");
    assert!(
        s.closes >= 2,
        "the stale session and ours were closed: {s:?}"
    );
}

#[test]
fn pioneer_params_are_checked_before_anything_runs() {
    let out = Command::new(support::echelon())
        .args([
            "node",
            "pioneer",
            "--robot",
            ROBOT,
            "--params",
            "device = \"/dev/null\"\ntcp = \"x\"",
        ])
        .env("ECHELON_DOMAIN", "pioneer-params-check")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("exactly one of `device`"), "{err}");
}
