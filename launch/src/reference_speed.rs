//! `check`'s warning for a chapter 3 reference faster than the robots can
//! follow: each robot's slot moves with the virtual leader's (v, ω) and its
//! own lever arm, v_slot = (v − ω y, ω x) for the slot (x, y) in the leader's
//! frame. A robot only converges to its slot if it can go faster than the slot
//! does, to close its error: when the slot's peak speed over the run leaves
//! less than [`HEADROOM`] of the robot's v̄ (or the leader's turn rate less
//! than that of ω̄), the robot lags its slot for as long as it lasts (seen: a
//! virtual leader at 0.8 m/s, P3-ATs of v̄ = 1.2 m/s, a robot 1.1 m behind its
//! slot to the end).

use crate::manifest::{ErrorKind, Manifest, ManifestError};

/// The share of v̄ and ω̄ kept free for closing an error.
pub const HEADROOM: f64 = 0.4;

/// How finely the run's reference is sampled, s.
const SAMPLE_S: f64 = 0.05;
/// The stretch sampled when the manifest gives no duration, s.
const DEFAULT_SPAN_S: f64 = 600.0;

/// The warnings for every virtual-structure robot of `manifest` whose slot
/// is too fast for its limits, at the line of its controller's params.
pub fn warnings(manifest: &Manifest) -> Vec<ManifestError> {
    let Some(leader) = manifest
        .processes
        .iter()
        .find(|p| p.kind == "virtual_leader")
    else {
        return Vec::new();
    };
    let Ok(leader) = toml::Value::Table(leader.params.clone()).try_into::<virtual_leader::Params>()
    else {
        return Vec::new();
    };
    let profile = leader.profile();
    let span_s = manifest
        .duration
        .map_or(DEFAULT_SPAN_S, |d| d.as_secs_f64())
        .min(DEFAULT_SPAN_S);
    let samples: Vec<(f64, f64)> = (0..=(span_s / SAMPLE_S) as usize)
        .map(|k| {
            let u = profile.at(k as f64 * SAMPLE_S);
            (u.v_mps, u.omega_radps)
        })
        .collect();
    let mut out = Vec::new();
    for process in manifest.processes.iter().filter(|p| p.kind == "controller") {
        let Ok(params) =
            toml::Value::Table(process.params.clone()).try_into::<controller::ControllerParams>()
        else {
            continue;
        };
        let (Some(vs), Some(robot)) = (params.virtual_structure, process.robot.as_deref()) else {
            continue;
        };
        let Some(&[x, y]) = vs.slots.get(robot) else {
            continue;
        };
        let Ok(placement) = crate::scenario::placement(manifest, Some(robot)) else {
            continue;
        };
        let limits = placement.robot.limits;
        if let Some(text) = slot_warning(robot, [x, y], &samples, limits) {
            out.push(manifest.error_at(
                &["process", &process.name, "params"],
                ErrorKind::Stack,
                text,
            ));
        }
    }
    out
}

/// The warning for one slot, or `None` when its robot keeps its headroom.
fn slot_warning(
    robot: &str,
    [x, y]: [f64; 2],
    samples: &[(f64, f64)],
    limits: interfaces::robot_model::VelocityLimits,
) -> Option<String> {
    let peak_speed = samples
        .iter()
        .map(|&(v, w)| (v - w * y).hypot(w * x))
        .fold(0.0, f64::max);
    let peak_turn = samples.iter().map(|&(_, w)| w.abs()).fold(0.0, f64::max);
    let usable = 1.0 - HEADROOM;
    let mut problems = Vec::new();
    if peak_speed > usable * limits.v_max_mps {
        problems.push(format!(
            "its slot ({x}, {y}) moves at up to {peak_speed:.2} m/s, above {:.0} % of its v̄ = {:.2} m/s ({:.2} m/s)",
            usable * 100.0,
            limits.v_max_mps,
            usable * limits.v_max_mps
        ));
    }
    if peak_turn > usable * limits.omega_max_radps {
        problems.push(format!(
            "the reference turns at up to {peak_turn:.2} rad/s, above {:.0} % of its ω̄ = {:.2} rad/s",
            usable * 100.0,
            limits.omega_max_radps
        ));
    }
    (!problems.is_empty()).then(|| {
        format!(
            "{robot} cannot close an error to its slot: {}; it needs {:.0} % of its limits free to catch up (slow the virtual leader, or move the slot nearer its path)",
            problems.join("; "),
            HEADROOM * 100.0
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use interfaces::robot_model::VelocityLimits;

    fn limits() -> VelocityLimits {
        VelocityLimits {
            v_min_mps: -1.2,
            v_max_mps: 1.2,
            omega_max_radps: 5.0,
        }
    }

    /// The slot's speed is the reference's with its lever arm: straight at
    /// 0.5 m/s any slot is fine; at 0.8 m/s none is; turning at 0.3 rad/s,
    /// a slot 1.5 m to the outside runs 0.45 m/s faster than the leader.
    #[test]
    fn a_slot_faster_than_its_robot_can_catch_is_warned_with_the_numbers() {
        let straight = |v: f64| vec![(v, 0.0); 10];
        assert_eq!(
            slot_warning("r1", [0.0, 2.0], &straight(0.5), limits()),
            None
        );
        let fast = slot_warning("r1", [0.0, 2.0], &straight(0.8), limits()).unwrap();
        assert!(
            fast.contains("0.80 m/s") && fast.contains("v̄ = 1.20"),
            "{fast}"
        );
        let turning = vec![(0.4, 0.3); 10];
        // Outside the turn (right of a left turn): 0.4 + 0.3 · 1.5 = 0.85 m/s.
        let outer = slot_warning("r2", [0.0, -1.5], &turning, limits()).unwrap();
        assert!(outer.contains("0.85 m/s"), "{outer}");
        // Inside: 0.4 − 0.45, slower than the leader.
        assert_eq!(slot_warning("r3", [0.0, 1.5], &turning, limits()), None);
    }
}
