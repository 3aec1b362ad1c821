//! The IPC glue: `sim/clock` in, `fleet/reference` out, one reference per tick,
//! stamped with the tick's time. Every tick that arrived is answered, in order (in
//! lockstep each one is waited for by the controllers). A silent clock means no
//! reference: the controllers' own input deadlines stop the robots.

use interfaces::msg::{FormationReference, Header};
use interfaces::runtime::{Flow, LoopError, LoopExit, LoopSpec, Runtime, RuntimeError};
use interfaces::topic::names;

use crate::{Params, ParamsError, VirtualLeader};

#[derive(Debug, thiserror::Error)]
pub enum VirtualLeaderError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// Publishes `fleet/reference` for every tick until SIGINT/SIGTERM.
pub fn run(rt: &Runtime, params: &Params) -> Result<LoopExit, VirtualLeaderError> {
    params.validate()?;
    let clock = rt.subscribe(&names::CLOCK.name())?;
    let mut reference = rt.publish(&names::FLEET_REFERENCE.name())?;
    let mut leader = VirtualLeader::new(params.profile(), params.start_pose());
    rt.ready();
    tracing::info!(
        "virtual leader from ({:.2}, {:.2}, {:.1}°) on {}",
        params.start.x_m,
        params.start.y_m,
        params.start.theta_deg,
        reference.topic()
    );
    let spec = LoopSpec::new().input(clock.listener());
    rt.run_loop(spec, |_| {
        let mut result = Ok(());
        clock.for_each(|tick| {
            rt.clock().observe(tick.header.stamp_ns);
            match leader.at_step(tick.step, tick.period_ns as f64 * 1e-9) {
                Ok(state) => {
                    let header = Header::new(tick.header.stamp_ns);
                    let m = FormationReference::new(
                        header,
                        state.pose,
                        state.velocity.v_mps,
                        state.velocity.omega_radps,
                    );
                    if let Err(e) = reference.publish(&m) {
                        result = Err(e);
                    }
                }
                Err(e) => tracing::warn!("tick {} ignored: {e}", tick.step),
            }
        })?;
        result.map(|()| Flow::Continue)
    })
    .map_err(|e| match e {
        LoopError::Runtime(e) | LoopError::Node(e) => VirtualLeaderError::Runtime(e),
    })
}
