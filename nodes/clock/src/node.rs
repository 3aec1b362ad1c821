//! The IPC glue of the clock: an interval loop that publishes `sim/clock`.

use std::time::Duration;

use interfaces::msg::{Header, Tick};
use interfaces::runtime::{Flow, LoopError, LoopExit, LoopSpec, Runtime, RuntimeError, Wake};
use interfaces::topic::names;

use crate::{ClockParams, ParamsError, due_tick};

#[derive(Debug, thiserror::Error)]
pub enum ClockError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// Publishes a [`Tick`] every `params.period_s` until SIGINT/SIGTERM. A wake
/// that comes late publishes the newest due tick once (steps may be skipped,
/// never repeated), and says so.
pub fn run(rt: &Runtime, params: &ClockParams) -> Result<LoopExit, ClockError> {
    params.validate()?;
    let period_ns = params.period_ns();
    let mut clock = rt.publish(&names::CLOCK.name())?;
    rt.ready();
    let start_ns = rt.now_ns();
    let mut last_step: Option<u64> = None;
    tracing::info!(
        "ticking every {} ms on {}",
        params.period_s * 1e3,
        clock.topic()
    );
    let spec = LoopSpec::new().interval(Duration::from_nanos(period_ns));
    let exit = rt
        .run_loop(spec, |wake| {
            if wake == Wake::Interval {
                let (step, due_ns) = due_tick(start_ns, period_ns, rt.now_ns());
                if last_step.is_some_and(|last| step <= last) {
                    return Ok(Flow::Continue);
                }
                if let Some(last) = last_step
                    && step > last + 1
                {
                    tracing::warn!("late by {} tick(s): skipped", step - last - 1);
                }
                last_step = Some(step);
                let mut header = Header::EMPTY;
                header.stamp_ns = due_ns;
                clock.publish(&Tick {
                    header,
                    step,
                    period_ns,
                })?;
            }
            Ok::<_, ClockError>(Flow::Continue)
        })
        .map_err(|e| match e {
            LoopError::Runtime(e) => ClockError::Runtime(e),
            LoopError::Node(e) => e,
        })?;
    Ok(exit)
}
