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

/// Where the leader's planned path brings two robots of the formation too
/// close: followers on their slots (`slot_along_m` behind the leader along its
/// path, `slot_left_m` to its left) and the leader on its path, sampled every
/// [`CLEARANCE_STEP_M`] of the leader's arc length. A follower and its leader
/// must stay farther apart than the follower's `r_n` (its controller keeps
/// it, against the leader only); two followers than the sum of their bodies'
/// circumscribed radii (no controller keeps that). One warning per pair, with
/// the stretch of the path and the closest distance. Curvature inside the
/// flexible range (Theorem 5.2) does not imply this: on a tight corner the
/// slot behind the leader along the path cuts in towards it.
pub fn slot_clearance_warnings(manifest: &Manifest) -> Result<Vec<String>> {
    let Some(path) = leader_path(manifest) else {
        return Ok(Vec::new());
    };
    let path = path.path()?;
    let Some(driver) = manifest.processes.iter().find_map(|p| {
        let params: controller::ControllerParams =
            toml::Value::Table(p.params.clone()).try_into().ok()?;
        params.path.as_ref().and(p.robot.clone())
    }) else {
        return Ok(Vec::new());
    };
    // The followers on the driver's path: (name, slot, r_n against the leader, body radius).
    let mut followers = Vec::new();
    for p in manifest.processes.iter().filter(|p| p.kind == "reference") {
        let Some(robot) = p.robot.as_deref() else {
            continue;
        };
        if manifest.robots.get(robot).and_then(|r| r.leader.as_deref()) != Some(driver.as_str()) {
            continue;
        }
        let params: reference::Params = toml::Value::Table(p.params.clone())
            .try_into()
            .with_context(|| format!("process {}", p.name))?;
        let r_n = manifest
            .processes
            .iter()
            .filter(|c| c.kind == "controller" && c.robot.as_deref() == Some(robot))
            .find_map(|c| {
                let params: controller::ControllerParams =
                    toml::Value::Table(c.params.clone()).try_into().ok()?;
                params.flexible.map(|f| f.r_n_m)
            });
        let radius = crate::scenario::placement(manifest, Some(robot))?
            .robot
            .radius_m;
        followers.push((
            robot.to_owned(),
            params.slot_along_m,
            params.slot_left_m,
            r_n,
            radius,
        ));
    }
    if followers.is_empty() {
        return Ok(Vec::new());
    }
    let slot_at = |s: f64, along: f64, left: f64| {
        let p = path.at(s - along);
        let (sin, cos) = p.heading_rad.sin_cos();
        [p.position[0] - left * sin, p.position[1] + left * cos]
    };
    // Pairs: (a, b, limit, description).
    let mut pairs: Vec<(Option<usize>, usize, f64, String)> = Vec::new();
    for (i, (name, _, _, r_n, _)) in followers.iter().enumerate() {
        if let Some(r_n) = r_n {
            pairs.push((
                None,
                i,
                *r_n,
                format!("{name}'s slot and {driver} (r_n = {r_n} m)"),
            ));
        }
        for (j, (other, _, _, _, radius)) in followers.iter().enumerate().skip(i + 1) {
            let limit = followers[i].4 + radius;
            pairs.push((
                Some(j),
                i,
                limit,
                format!("the slots of {name} and {other} (their bodies: {limit:.3} m)"),
            ));
        }
    }
    let mut out = Vec::new();
    for (a, b, limit, what) in pairs {
        // The first too-close stretch (from, to, closest, where), and how many more.
        let mut first: Option<(f64, f64, f64, [f64; 2])> = None;
        let (mut inside, mut more) = (false, 0usize);
        let (along_b, left_b) = (followers[b].1, followers[b].2);
        let start = along_b.max(a.map_or(0.0, |a| followers[a].1));
        let steps = ((path.length() - start).max(0.0) / CLEARANCE_STEP_M) as usize;
        for k in 0..=steps {
            let s = start + k as f64 * CLEARANCE_STEP_M;
            let pb = slot_at(s, along_b, left_b);
            let pa = match a {
                None => path.at(s).position,
                Some(a) => slot_at(s, followers[a].1, followers[a].2),
            };
            let d = (pa[0] - pb[0]).hypot(pa[1] - pb[1]);
            let was_inside = inside;
            inside = d < limit;
            if !inside {
                continue;
            }
            match &mut first {
                None => first = Some((s, s, d, pb)),
                Some(f) if was_inside && more == 0 => {
                    f.1 = s;
                    if d < f.2 {
                        (f.2, f.3) = (d, pb);
                    }
                }
                Some(_) if !was_inside => more += 1,
                Some(_) => {}
            }
        }
        if let Some((s0, s1, dmin, at)) = first {
            out.push(format!(
                "{what} come {dmin:.2} m apart on the leader's path from {s0:.1} m to {s1:.1} m of its arc length (near ({:.1}, {:.1})){}: widen the path's corners (corner_radius_m) or move the slots",
                at[0],
                at[1],
                if more > 0 { format!(", and in {more} more stretch(es)") } else { String::new() }
            ));
        }
    }
    Ok(out)
}

/// The step of the leader's arc length at which slot clearances are sampled (m).
pub const CLEARANCE_STEP_M: f64 = 0.05;
