//! The IPC glue: `{r}/base` in, `{r}/pose` out, one for one.

use interfaces::runtime::{Flow, LoopError, LoopExit, LoopSpec, Runtime, RuntimeError};
use interfaces::topic::names;

use crate::pose_of;

/// Republishes every `{robot}/base` odometry as `{robot}/pose` until
/// SIGINT/SIGTERM. Nothing in, nothing out: a consumer's own input deadline
/// sees a silent base as a stale pose.
pub fn run(rt: &Runtime, robot: &str) -> Result<LoopExit, RuntimeError> {
    let base = rt.subscribe(&names::BASE.of(robot))?;
    let mut pose = rt.publish(&names::POSE.of(robot))?;
    rt.ready();
    tracing::info!("{} from the odometry of {}", pose.topic(), base.topic());
    let spec = LoopSpec::new().input(base.listener());
    rt.run_loop(spec, |_| {
        base.for_each(|b| {
            if let Err(e) = pose.publish(&pose_of(b)) {
                tracing::warn!("{e}");
            }
        })?;
        Ok::<_, RuntimeError>(Flow::Continue)
    })
    .map_err(|e| match e {
        LoopError::Runtime(e) | LoopError::Node(e) => e,
    })
}
