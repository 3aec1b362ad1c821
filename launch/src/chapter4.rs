//! The chapter 4 conditions of `echelon check`: for every `leader_follower`
//! controller, (4.10) with k_p = 0.2785 (with the thesis's ξ_α and the corrected
//! one), the Theorem 4.1 convergence sets, (4.13) and Algorithm 4.1's k_αo bound
//! (docs/algorithms.md §4). Broken conditions are warnings, never errors: the controller
//! saturates every command (docs/algorithms.md §4: warn, do not reject).

use controller::leader_follower::ConditionReport;

use controller::LeaderFollowerParams;

use crate::manifest::{Manifest, Process};

/// Every `leader_follower` controller process of `manifest` with its robot and
/// its `[leader_follower]` table (defaults filled in).
pub fn controllers(manifest: &Manifest) -> Vec<(&Process, LeaderFollowerParams)> {
    manifest
        .processes
        .iter()
        .filter(|p| p.kind == "controller")
        .filter_map(|p| {
            let params: controller::ControllerParams =
                toml::Value::Table(p.params.clone()).try_into().ok()?;
            (params.strategy == controller::StrategyKind::LeaderFollower)
                .then(|| (p, params.leader_follower_params()))
        })
        .collect()
}

/// Per `leader_follower` controller process: its name and its conditions.
pub fn conditions(manifest: &Manifest) -> Vec<(String, ConditionReport)> {
    controllers(manifest)
        .into_iter()
        .filter_map(|(p, lp)| Some((p.name.clone(), lp.conditions()?)))
        .collect()
}

/// `echelon check` for a controller process: it runs for a robot of the stack, and
/// a `leader_follower` controller's robot follows someone (`leader = "…"` in
/// `[robots]`: whom its camera looks for) and has a camera in its URDF; otherwise
/// it would search forever.
pub fn check_controller(manifest: &Manifest, process: &Process) -> anyhow::Result<()> {
    let placement = crate::scenario::placement(manifest, process.robot.as_deref())?;
    if !controllers(manifest)
        .iter()
        .any(|(p, _)| p.name == process.name)
    {
        return Ok(());
    }
    let robot = placement.robot.name;
    if placement.leader.is_none() {
        anyhow::bail!(
            "strategy \"leader_follower\": robot {robot} follows no robot (give it `leader = \"…\"` in [robots.{robot}])"
        );
    }
    let urdf = manifest.robots.get(&robot).and_then(|r| r.urdf.as_ref());
    if let Some(urdf) = urdf
        && sim::robot::load_robot(urdf)?.camera.is_none()
    {
        anyhow::bail!(
            "strategy \"leader_follower\": robot {robot} has no camera in {}",
            urdf.display()
        );
    }
    Ok(())
}
