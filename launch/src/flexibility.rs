//! `echelon flexibility FILE` and the Theorem 5.2 check of `echelon check`:
//! which constant leader curvatures the manifest's formation can hold
//! (Definition 5.1, Theorems 5.1 and 5.2, docs/algorithms.md §5), and whether the
//! leader's path stays inside the flexible range.
//!
//! The formation comes from the followers' `reference` processes
//! (`slot_along_m`, `slot_left_m`), the leader's speed from its `path`
//! controller (`cruise_speed_mps`), the limits from the followers' URDFs.

use anyhow::{Context, Result};
use controller::flexibility::{FlexibilityReport, Slot};

use crate::manifest::Manifest;

/// The leader's path controller's params, if the manifest has one.
fn leader_path(manifest: &Manifest) -> Option<controller::PathParams> {
    manifest.processes.iter().find_map(|p| {
        if p.kind != "controller" {
            return None;
        }
        let params: controller::ControllerParams =
            toml::Value::Table(p.params.clone()).try_into().ok()?;
        params.path
    })
}

/// The report for `manifest`'s formation; `None` if it has no follower slots.
pub fn report(manifest: &Manifest, leader_speed: Option<f64>) -> Result<Option<FlexibilityReport>> {
    let mut slots = Vec::new();
    let mut limits = None;
    for p in &manifest.processes {
        if p.kind != "reference" {
            continue;
        }
        let params: reference::Params = toml::Value::Table(p.params.clone())
            .try_into()
            .with_context(|| format!("process {}", p.name))?;
        let name = p.robot.clone().unwrap_or_else(|| p.name.clone());
        let placement = crate::scenario::placement(manifest, p.robot.as_deref())?;
        limits.get_or_insert(placement.robot.limits);
        slots.push((
            name,
            Slot {
                p_m: params.slot_along_m,
                q_m: params.slot_left_m,
            },
        ));
    }
    let Some(limits) = limits else {
        return Ok(None);
    };
    let v_l = leader_speed
        .or_else(|| leader_path(manifest).map(|p| p.cruise_speed_mps))
        .unwrap_or(0.4);
    Ok(Some(FlexibilityReport::new(slots, v_l, limits)?))
}

/// A warning when the leader's path needs a curvature outside the flexible
/// range (Theorem 5.2); `None` when it fits or there is nothing to check.
pub fn path_warning(manifest: &Manifest) -> Result<Option<String>> {
    let (Some(report), Some(path)) = (report(manifest, None)?, leader_path(manifest)) else {
        return Ok(None);
    };
    let (lo, hi) = path.path()?.curvature_range();
    if report.flexible.contains_interval(lo, hi) {
        Ok(None)
    } else {
        Ok(Some(format!(
            "the leader's path needs curvatures [{lo:.3}, {hi:.3}] 1/m, outside the formation's flexible range {} (Theorem 5.2): a follower will saturate in the turns",
            report.flexible
        )))
    }
}
