//! The `pioneer` node: `{robot}/cmd` in, `{robot}/base` out — the same topics
//! and types as the simulator, so a manifest swaps one for the other (docs/architecture.md §6).
//!
//! One thread: the runtime's wait loop wakes on a command or every
//! [`POLL_PERIOD`], and the device state machine does the rest (handshake,
//! SIPs, the command timeout, reconnects). On SIGINT/SIGTERM, and on any error
//! that ends the loop, the robot is stopped, its motors disabled and the
//! session closed before the process exits.

use std::time::{Duration, Instant};

use interfaces::msg::{BaseState, Header};
use interfaces::robot_model::VelocityLimits;
use interfaces::runtime::{Flow, LoopError, LoopExit, LoopSpec, Runtime, RuntimeError, Wake};
use interfaces::topic::names;

use crate::device::{Device, Measurement};
use crate::params::PioneerParams;

#[derive(Debug, thiserror::Error)]
pub enum PioneerNodeError {
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// How often the device is polled: SIPs come every 100 ms; 5 ms keeps the
/// added latency of a command or a SIP small.
pub const POLL_PERIOD: Duration = Duration::from_millis(5);

/// Runs the driver for `robot` until a signal. `urdf_limits`: the manifest
/// robot's limits, which cap the commands further.
pub fn run(
    rt: &Runtime,
    params: &PioneerParams,
    robot: &str,
    urdf_limits: Option<VelocityLimits>,
) -> Result<LoopExit, PioneerNodeError> {
    let cmd = rt.subscribe(&names::CMD.of(robot))?;
    let mut base = rt.publish(&names::BASE.of(robot))?;
    let config = params.device_config(urdf_limits);
    tracing::info!(
        "driving {robot} through {}; command timeout {} ms",
        config.endpoint,
        config.cmd_timeout.as_millis()
    );
    let mut device = Device::new(config, Instant::now());
    rt.ready();
    let spec = LoopSpec::new().input(cmd.listener()).interval(POLL_PERIOD);
    let mut bad_commands: u64 = 0;
    let result = rt.run_loop(spec, |wake| {
        let now = Instant::now();
        if let Wake::Input(_) = wake
            && let Some(command) = cmd.latest()?
        {
            if command.v_mps.is_finite() && command.omega_radps.is_finite() {
                device.set_command(command.velocity(), now);
            } else {
                bad_commands += 1;
                if bad_commands.is_power_of_two() {
                    tracing::warn!("{bad_commands} non-finite command(s) ignored");
                }
            }
        }
        let mut published: Result<(), RuntimeError> = Ok(());
        device.poll(now, |m| {
            if published.is_ok() {
                published = base.publish(&base_state(m, rt.now_ns())).map(|_| ());
            }
        });
        published?;
        Ok::<_, RuntimeError>(Flow::Continue)
    });
    // Whatever ended the loop, the robot stops first.
    device.shutdown();
    tracing::info!(
        "driver stats: {:?}, framing: {} bad checksums",
        device.stats,
        device.stats.bad_checksums
    );
    result.map_err(|e| match e {
        LoopError::Runtime(e) | LoopError::Node(e) => PioneerNodeError::Runtime(e),
    })
}

/// A measurement as the `{robot}/base` message.
pub fn base_state(m: &Measurement, stamp_ns: u64) -> BaseState {
    let mut state = BaseState::new(Header::new(stamp_ns), m.wheel_speeds, m.odom, m.velocity);
    state.set_motors_enabled(m.motors_enabled);
    state.set_estop(m.estop);
    state.set_stalled(m.stalled);
    state.set_battery_v(Some(m.battery_v));
    state
}
