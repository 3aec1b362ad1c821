#![allow(clippy::unwrap_used)]
fn main() {
    let path = std::env::args().nth(1).unwrap();
    let every: usize = std::env::args()
        .nth(2)
        .map(|s| s.parse().unwrap())
        .unwrap_or(30);
    let rec = echelon::report::read(std::path::Path::new(&path)).unwrap();
    let m = rec.manifest.as_ref().unwrap();
    let s = echelon::report::virtual_structure(m).unwrap();
    let names: Vec<String> = m.robots.keys().cloned().collect();
    let refs: std::collections::BTreeMap<u64, _> = rec
        .formation_references
        .iter()
        .map(|r| (r.header.stamp_ns, r))
        .collect();
    let world = sim::world::load_world(m.world.as_ref().unwrap()).unwrap();
    let scene = sim::scene::Scene::new(&world);
    for (k, t) in rec.truths.iter().enumerate() {
        if k % every != 0 {
            continue;
        }
        let Some(r) = refs.get(&t.header.stamp_ns) else {
            continue;
        };
        let mut line = format!(
            "t={:5.1} xd=({:5.2},{:5.2})",
            t.header.stamp_ns as f64 * 1e-9,
            r.pose.x,
            r.pose.y
        );
        for (i, n) in names.iter().enumerate() {
            let p = t.robot(i).unwrap().pose;
            let pd = r.pose.transform_point(s.slots[n]);
            let e = (p.x - pd[0]).hypot(p.y - pd[1]);
            let cmd = rec
                .commands
                .get(n)
                .and_then(|c| c.iter().find(|c| c.header.stamp_ns == t.header.stamp_ns));
            let clr = scene.clearance([p.x, p.y]).map(|c| c.0).unwrap_or(99.0);
            line += &format!(
                " | {n} ({:5.2},{:5.2},{:4.0}°) e={:4.2} c={:4.2} v={:5.2} w={:5.2}",
                p.x,
                p.y,
                p.theta.to_degrees(),
                e,
                clr,
                cmd.map_or(f64::NAN, |c| c.v_mps),
                cmd.map_or(f64::NAN, |c| c.omega_radps)
            );
        }
        println!("{line}");
    }
}
