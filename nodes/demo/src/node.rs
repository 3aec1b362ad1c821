//! The IPC glue of the demo nodes: ports, the wait loop, and what to do when an
//! input goes silent.

use std::time::Duration;

use interfaces::runtime::{Flow, LoopError, LoopExit, LoopSpec, Runtime, RuntimeError, Wake};
use interfaces::topic::TopicName;

use crate::{ParamsError, RelayParams, Stamp, TickerParams};

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error(transparent)]
    Params(#[from] ParamsError),
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
}

/// Publishes a [`Stamp`] on `params.output` every `1 / rate_hz` seconds.
pub fn run_ticker(rt: &Runtime, params: &TickerParams) -> Result<LoopExit, DemoError> {
    params.validate()?;
    let mut output = rt.publish(&TopicName::<Stamp>::new(params.output.as_str()))?;
    let period = Duration::from_secs_f64(1.0 / params.rate_hz);
    let pid = std::process::id();
    if !params.never_ready {
        rt.ready();
    }
    tracing::info!("ticking at {} Hz on {}", params.rate_hz, output.topic());
    let exit = loop {
        let exit = rt
            .run_loop(LoopSpec::new().interval(period), |wake| {
                if wake == Wake::Interval {
                    let seq = output.next_seq();
                    if params.fail_after_stamps.is_some_and(|n| seq >= n) {
                        return Err(DemoError::Params(ParamsError::InjectedFailure(seq)));
                    }
                    output.publish(&Stamp::originate(params.label, pid, seq, rt.now_ns()))?;
                }
                Ok::<_, DemoError>(Flow::Continue)
            })
            .map_err(|e| match e {
                LoopError::Runtime(e) => DemoError::Runtime(e),
                LoopError::Node(e) => e,
            })?;
        if exit == LoopExit::Signal && params.ignore_sigint {
            tracing::warn!("ignoring the signal (ignore_sigint = true)");
            continue;
        }
        break exit;
    };
    tracing::info!("stopped after {} stamps", output.next_seq());
    Ok(exit)
}

/// Forwards every [`Stamp`] from `params.input` to `params.output`, adding its
/// own pid to the path. In real time, warns once when the input has been silent
/// for `deadline_ms`, and again when it comes back.
pub fn run_relay(rt: &Runtime, params: &RelayParams) -> Result<LoopExit, DemoError> {
    params.validate()?;
    let input = rt.subscribe(&TopicName::<Stamp>::new(params.input.as_str()))?;
    let mut output = rt.publish(&TopicName::<Stamp>::new(params.output.as_str()))?;
    let deadline = Duration::from_millis(params.deadline_ms);
    let pid = std::process::id();
    let mut silent = false;
    rt.ready();
    let spec = LoopSpec::new().input_with_deadline(input.listener(), deadline);
    let exit = rt
        .run_loop(spec, |wake| {
            match wake {
                Wake::Input(_) => {
                    if silent {
                        tracing::info!("{} is back", input.topic());
                        silent = false;
                    }
                    let mut failure = None;
                    input.for_each(|stamp| {
                        if let Err(e) = output.publish(&stamp.relayed(pid)) {
                            failure = Some(e);
                        }
                    })?;
                    if let Some(e) = failure {
                        return Err(e);
                    }
                }
                Wake::DeadlineMissed(_) if !silent => {
                    tracing::warn!("{} silent for {} ms", input.topic(), params.deadline_ms);
                    silent = true;
                }
                _ => {}
            }
            Ok(Flow::Continue)
        })
        .map_err(loop_error)?;
    Ok(exit)
}

fn loop_error(e: LoopError<RuntimeError>) -> DemoError {
    match e {
        LoopError::Runtime(e) | LoopError::Node(e) => DemoError::Runtime(e),
    }
}
