//! The driver's state machine against the ARCOS emulator, over a real
//! pseudo-terminal and a real TCP socket: handshake (including from a session
//! left open), motion in and measurements out, the command timeout, every
//! injected fault, shutdown. Conditions are waited for with deadlines; the only
//! time measurements are the emulator's own timestamps, with margins.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::{Duration, Instant};

use interfaces::robot_model::BodyVelocity;
use pioneer::codec::cmd;
use pioneer::device::{Device, DeviceConfig, Measurement, MotionLimits, Phase};
use pioneer::emulator::{Emulator, EmulatorConfig, Fault};
use pioneer::transport::Endpoint;

fn config(endpoint: Endpoint) -> DeviceConfig {
    DeviceConfig {
        endpoint,
        switch_baud: None,
        cmd_timeout: Duration::from_millis(500),
        silence_timeout: Duration::from_millis(600),
        reply_timeout: Duration::from_millis(300),
        reconnect_backoff: Duration::from_millis(100),
        reconnect_backoff_max: Duration::from_millis(400),
        max_bad_checksums: 10,
        checksum_window: Duration::from_secs(2),
        enable_motors: true,
        limits: MotionLimits {
            v_max_mps: 0.7,
            omega_max_radps: 2.0,
            trans_accel_mps2: 1.0,
            trans_decel_mps2: 2.0,
            rot_accel_radps2: 2.0,
            rot_decel_radps2: 4.0,
        },
    }
}

fn pty_endpoint(emu: &Emulator) -> Endpoint {
    Endpoint::Serial {
        path: emu.address().to_owned(),
        baud: 9600,
    }
}

fn tcp_endpoint(emu: &Emulator) -> Endpoint {
    Endpoint::Tcp {
        address: emu.address().to_owned(),
    }
}

/// Drives `device` (polling every 2 ms, re-sending `command` every 50 ms if
/// given) until `done` holds for the latest measurement, or `timeout`.
struct Harness {
    device: Device,
    last: Option<Measurement>,
    measurements: u64,
    command: Option<BodyVelocity>,
    last_command_at: Option<Instant>,
}

impl Harness {
    fn new(config: DeviceConfig) -> Harness {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_test_writer()
            .try_init();
        Harness {
            device: Device::new(config, Instant::now()),
            last: None,
            measurements: 0,
            command: None,
            last_command_at: None,
        }
    }

    fn run_until(&mut self, timeout: Duration, mut done: impl FnMut(&Harness) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            if let Some(c) = self.command
                && self
                    .last_command_at
                    .is_none_or(|t| now.duration_since(t) >= Duration::from_millis(50))
            {
                self.device.set_command(c, now);
                self.last_command_at = Some(now);
            }
            let mut got = None;
            self.device.poll(now, |m| got = Some(*m));
            if let Some(m) = got {
                self.last = Some(m);
                self.measurements += 1;
            }
            if done(self) {
                return true;
            }
            if now >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn running(&mut self) -> bool {
        self.run_until(Duration::from_secs(10), |h| {
            h.device.phase() == Phase::Running && h.last.is_some()
        })
    }

    /// Measurements keep arriving: `n` more within a generous deadline.
    fn measurements_flow(&mut self, n: u64) -> bool {
        let start = self.measurements;
        self.run_until(Duration::from_secs(10), |h| h.measurements >= start + n)
    }
}

#[test]
fn handshake_recovers_a_session_left_open_by_a_previous_client() {
    let emu = Emulator::pty(EmulatorConfig::default()).unwrap();
    emu.inject(Fault::SessionLeftOpen);
    assert!(emu.snapshot().open);
    let mut h = Harness::new(config(pty_endpoint(&emu)));
    assert!(h.running(), "no handshake: phase {:?}", h.device.phase());
    assert!(
        h.device.stats.stale_sessions_closed >= 1,
        "{:?}",
        h.device.stats
    );
    assert!(
        emu.snapshot().closes >= 1,
        "the stale session was not closed"
    );
    assert_eq!(h.device.identity().subtype.as_str(), "p3at-sh");
    // CONFIG arrives with a wrong checksum (as on real robots) and is accepted
    // on its fields; the firmware watchdog is read from it.
    assert_eq!(h.device.robot_config().map(|c| c.watchdog_ms), Some(2000));
    assert!(h.run_until(Duration::from_secs(5), |h| {
        h.last.is_some_and(|m| m.motors_enabled)
    }));
    assert!(emu.snapshot().motors_enabled);
}

#[test]
fn commanded_motion_moves_the_robot_and_comes_back_in_base_state() {
    let emu = Emulator::tcp(EmulatorConfig::default()).unwrap();
    let mut h = Harness::new(config(tcp_endpoint(&emu)));
    assert!(h.running());
    h.command = Some(BodyVelocity {
        v_mps: 0.3,
        omega_radps: 0.2,
    });
    // RVEL is whole °/s: 0.2 rad/s = 11.46 °/s → 11 °/s.
    let omega = 11f64.to_radians();
    let reached = h.run_until(Duration::from_secs(10), |h| {
        h.last.is_some_and(|m| {
            (m.velocity.v_mps - 0.3).abs() < 0.005 && (m.velocity.omega_radps - omega).abs() < 0.005
        })
    });
    assert!(reached, "last measurement {:?}", h.last);
    let m = h.last.unwrap();
    // Wheel speeds: v ∓ ω·d/2 with the P3-AT's effective track 2/0.0034 m/1000.
    let half = omega * (2.0 / 0.0034) / 2000.0;
    assert!(
        (m.wheel_speeds.left_mps - (0.3 - half)).abs() < 0.005,
        "{m:?}"
    );
    assert!(
        (m.wheel_speeds.right_mps - (0.3 + half)).abs() < 0.005,
        "{m:?}"
    );
    // Odometry follows the emulated robot.
    assert!(h.run_until(Duration::from_secs(10), |h| {
        h.last.is_some_and(|m| m.odom.x > 0.2)
    }));
    let snap = emu.snapshot();
    let m = h.last.unwrap();
    assert!(
        (m.odom.x - snap.x_mm / 1000.0).abs() < 0.1,
        "{m:?} vs {snap:?}"
    );
    assert!((m.odom.theta - snap.th_rad).abs() < 0.1);
    let log = emu.motion_log();
    assert!(log.iter().any(|e| e.command == cmd::VEL && e.value == 300));
    assert!(log.iter().any(|e| e.command == cmd::RVEL && e.value == 11));
    // Limits are applied: 2 m/s is cut to v_max 0.7 m/s.
    h.command = Some(BodyVelocity {
        v_mps: 2.0,
        omega_radps: 0.0,
    });
    assert!(h.run_until(Duration::from_secs(5), |_| {
        emu.motion_log()
            .iter()
            .any(|e| e.command == cmd::VEL && e.value == 700)
    }));
    assert!(
        !emu.motion_log()
            .iter()
            .any(|e| e.command == cmd::VEL && e.value > 700)
    );
}

#[test]
fn stale_commands_stop_the_robot_after_the_timeout_and_not_before() {
    let emu = Emulator::pty(EmulatorConfig::default()).unwrap();
    let mut h = Harness::new(config(pty_endpoint(&emu)));
    assert!(h.running());
    h.command = Some(BodyVelocity {
        v_mps: 0.2,
        omega_radps: 0.0,
    });
    assert!(h.run_until(Duration::from_secs(5), |_| emu.snapshot().v_mmps >= 199.0));
    // The publisher stops.
    h.command = None;
    let last_command = h.last_command_at.unwrap();
    assert!(h.run_until(Duration::from_secs(5), |_| emu.snapshot().v_mmps == 0.0));
    let stop = emu
        .motion_log()
        .into_iter()
        .find(|e| e.at > last_command && e.command == cmd::VEL && e.value == 0)
        .expect("a VEL 0 after the last command");
    let after = stop.at.duration_since(last_command);
    assert!(
        after >= Duration::from_millis(500),
        "stopped early, after {after:?}"
    );
    assert!(
        after < Duration::from_millis(500 + 100),
        "stopped late, after {after:?}"
    );
    assert_eq!(h.device.stats.command_timeouts, 1);
    // The stale velocity is not re-sent after the stop (only the stop or PULSE):
    // keep driving the device past another keep-alive period or two.
    let until = Instant::now() + Duration::from_millis(600);
    h.run_until(Duration::from_secs(2), |_| Instant::now() >= until);
    assert!(
        !emu.motion_log()
            .iter()
            .any(|e| e.at > stop.at && e.command == cmd::VEL && e.value != 0)
    );
    assert_eq!(
        emu.snapshot().watchdog_trips,
        0,
        "the host stopped it, not the firmware"
    );
}

/// Runs the robot at 0.2 m/s, injects `fault`, and checks the driver comes back
/// (reconnecting if `reconnects`) and drives the robot again.
fn survives(emu: &Emulator, h: &mut Harness, fault: Fault, reconnects: bool) {
    h.command = Some(BodyVelocity {
        v_mps: 0.2,
        omega_radps: 0.0,
    });
    assert!(h.running(), "{fault:?}: not running before");
    let connects = h.device.stats.connects;
    let faults = h.device.stats.faults;
    emu.inject(fault);
    if reconnects {
        assert!(
            h.run_until(Duration::from_secs(15), |h| h.device.stats.connects
                > connects
                && h.device.phase() == Phase::Running),
            "{fault:?}: no reconnect ({:?}, phase {:?})",
            h.device.stats,
            h.device.phase()
        );
        assert!(h.device.stats.faults > faults);
    }
    assert!(h.measurements_flow(5), "{fault:?}: no measurements after");
    assert!(
        h.run_until(Duration::from_secs(10), |h| h.last.is_some_and(|m| (m
            .velocity
            .v_mps
            - 0.2)
            .abs()
            < 0.005)),
        "{fault:?}: the robot does not drive again: {:?}",
        h.last
    );
}

#[test]
fn survives_every_fault_on_a_pty_and_reconnects() {
    let emu = Emulator::pty(EmulatorConfig::default()).unwrap();
    let mut h = Harness::new(config(pty_endpoint(&emu)));
    // A few bad checksums: resynchronised, no reconnect.
    survives(&emu, &mut h, Fault::BadChecksums(3), false);
    assert!(h.device.stats.bad_checksums >= 3);
    // Garbage as from a poor USB-serial adapter: resynchronised.
    survives(&emu, &mut h, Fault::Garbage(2000), false);
    // A burst of bad checksums beyond the limit: reconnect.
    survives(&emu, &mut h, Fault::BadChecksums(40), true);
    // Silence: stop, reconnect.
    survives(
        &emu,
        &mut h,
        Fault::Silence(Duration::from_millis(1500)),
        true,
    );
    // The device disappears (the pty closes) and comes back under its link.
    survives(
        &emu,
        &mut h,
        Fault::Disappear(Duration::from_millis(1500)),
        true,
    );
    // The e-stop bit is published.
    emu.inject(Fault::EStop(true));
    assert!(h.run_until(Duration::from_secs(5), |h| {
        h.last.is_some_and(|m| m.estop && m.velocity.v_mps == 0.0)
    }));
    emu.inject(Fault::EStop(false));
    assert!(h.run_until(Duration::from_secs(5), |h| h.last.is_some_and(|m| !m.estop)));
}

#[test]
fn survives_the_tcp_device_vanishing_and_silence() {
    let emu = Emulator::tcp(EmulatorConfig::default()).unwrap();
    let mut h = Harness::new(config(tcp_endpoint(&emu)));
    survives(
        &emu,
        &mut h,
        Fault::Disappear(Duration::from_millis(1200)),
        true,
    );
    survives(
        &emu,
        &mut h,
        Fault::Silence(Duration::from_millis(1200)),
        true,
    );
    survives(&emu, &mut h, Fault::Garbage(500), false);
}

#[test]
fn a_fault_stops_the_robot_before_reconnecting() {
    let emu = Emulator::pty(EmulatorConfig::default()).unwrap();
    let mut h = Harness::new(config(pty_endpoint(&emu)));
    h.command = Some(BodyVelocity {
        v_mps: 0.3,
        omega_radps: 0.0,
    });
    assert!(h.running());
    assert!(h.run_until(Duration::from_secs(5), |_| emu.snapshot().v_mmps >= 299.0));
    let before = Instant::now();
    emu.inject(Fault::BadChecksums(40));
    let faults = h.device.stats.faults;
    assert!(h.run_until(Duration::from_secs(10), |h| h.device.stats.faults > faults));
    let faulted = Instant::now();
    // The stop reaches the robot (its input was fine; only its SIPs were bad)
    // before the driver reconnects (its back-off is 100 ms).
    let stop = |emu: &Emulator| {
        emu.motion_log()
            .into_iter()
            .find(|e| e.at > before && e.command == cmd::VEL && e.value == 0)
    };
    let deadline = Instant::now() + Duration::from_secs(5);
    while stop(&emu).is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
    let stop = stop(&emu).expect("no stop after the fault");
    assert!(
        stop.at < faulted + Duration::from_millis(50),
        "the stop came {:?} after the fault: that is the reconnect's, not the fault's",
        stop.at.duration_since(faulted)
    );
}

#[test]
fn shutdown_stops_disables_and_closes() {
    let emu = Emulator::tcp(EmulatorConfig::default()).unwrap();
    let mut h = Harness::new(config(tcp_endpoint(&emu)));
    h.command = Some(BodyVelocity {
        v_mps: 0.2,
        omega_radps: 0.1,
    });
    assert!(h.running());
    assert!(h.run_until(Duration::from_secs(5), |_| emu.snapshot().v_mmps > 100.0));
    h.device.shutdown();
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline && emu.snapshot().open {
        std::thread::sleep(Duration::from_millis(5));
    }
    let snap = emu.snapshot();
    assert!(!snap.open && !snap.motors_enabled, "{snap:?}");
    let log = emu.motion_log();
    let n = log.len();
    assert_eq!((log[n - 2].command, log[n - 2].value), (cmd::VEL, 0));
    assert_eq!((log[n - 1].command, log[n - 1].value), (cmd::RVEL, 0));
}

#[test]
fn baud_switch_to_38400_and_fallback_to_9600() {
    let emu = Emulator::pty(EmulatorConfig::default()).unwrap();
    let mut c = config(pty_endpoint(&emu));
    c.switch_baud = Some(38400);
    let mut h = Harness::new(c.clone());
    assert!(h.running());
    assert_eq!(emu.snapshot().host_baud, Some(2));
    assert_eq!(h.device.baud(), Some(38400));
    drop(h);

    let emu = Emulator::pty(EmulatorConfig {
        hostbaud_unanswered: true,
        ..EmulatorConfig::default()
    })
    .unwrap();
    c.endpoint = pty_endpoint(&emu);
    let mut h = Harness::new(c);
    assert!(h.running());
    assert_eq!(emu.snapshot().host_baud, Some(2));
    assert_eq!(h.device.baud(), Some(9600), "no fallback");
    assert!(h.measurements_flow(5));
}

#[test]
fn sip_tail_rotvel_is_used_when_present() {
    let emu = Emulator::tcp(EmulatorConfig {
        sip_tail: true,
        ..EmulatorConfig::default()
    })
    .unwrap();
    let mut h = Harness::new(config(tcp_endpoint(&emu)));
    h.command = Some(BodyVelocity {
        v_mps: 0.0,
        omega_radps: 0.5,
    });
    assert!(h.running());
    let omega = 29f64.to_radians(); // 0.5 rad/s = 28.6 °/s → 29 °/s
    assert!(h.run_until(Duration::from_secs(5), |h| {
        h.last
            .is_some_and(|m| (m.velocity.omega_radps - omega).abs() < 1e-6)
    }));
    assert!((h.last.unwrap().battery_v - 13.1).abs() < 1e-4);
}
