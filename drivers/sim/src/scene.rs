//! The simulator's geometry (docs/architecture.md §6): laser rays, the camera's line of sight
//! and collisions, against the world's obstacles and the robots' footprints.
//!
//! parry2d does the shape queries and stays inside this module: the public API
//! is f64 `[f64; 2]` and [`Pose2`] (docs/architecture.md §10). parry2d 0.31 computes in f32,
//! so every query is first moved, in f64, into the shape's own frame, and a
//! ray's origin is advanced to the shape's bounding circle before it is
//! rounded to f32. The error is then f32 rounding of the shape's size (about
//! 1e-6 m for a 20 m wall, 1e-7 m for a disk), not of the distance to `{g}`'s
//! origin or to the laser. No query calls a transcendental function inside
//! parry (rotations go in as cos/sin computed here in f64), so parry's
//! `enhanced-determinism` feature (libm instead of the platform's maths)
//! would change nothing these queries compute; it is not enabled.
//!
//! Shapes are built once per [`Scene`]; no query allocates.

use core::f64::consts::TAU;

use interfaces::geometry::Pose2;
use parry2d::math::{Pose as PPose, Rot2, Vector};
use parry2d::query::details::{
    intersection_test_ball_point_query, intersection_test_cuboid_cuboid,
    intersection_test_point_query_ball,
};
use parry2d::query::{PointQuery, Ray, RayCast};
use parry2d::shape::{Ball, Cuboid};

use crate::spec::{Footprint, LaserSpec};
use crate::world::{ObstacleShape, World};

/// A robot as the geometry sees it: its footprint box at its pose in `{g}`.
///
/// A body with a non-finite pose or a footprint that is not a finite positive
/// box is invisible to every query (it is never hit and never collides).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotBody {
    pub pose: Pose2,
    pub footprint: Footprint,
}

impl RobotBody {
    /// The centre of the footprint box in `{g}`.
    pub fn box_center(&self) -> [f64; 2] {
        self.pose.transform_point([self.footprint.center_x_m, 0.0])
    }
}

/// The world's obstacles, prepared for queries.
#[derive(Debug, Clone)]
pub struct Scene {
    /// In world-file order, so that "the first obstacle hit" is deterministic.
    obstacles: Vec<Placed>,
    names: Vec<String>,
}

/// A shape in its own frame, as parry wants it.
#[derive(Debug, Clone, Copy)]
enum Local {
    Ball(Ball),
    Cuboid(Cuboid),
}

/// A shape placed in `{g}`: its frame's origin and rotation (f64), and the
/// radius of a circle around that origin that contains it (for the cheap
/// rejections that come before parry).
#[derive(Debug, Clone, Copy)]
struct Placed {
    local: Local,
    center: [f64; 2],
    cos: f64,
    sin: f64,
    bound: f64,
}

/// Length of a vector. Not `f64::hypot`: that guards against overflow,
/// which metre-sized coordinates cannot reach, and is several times slower.
#[inline]
fn norm(v: [f64; 2]) -> f64 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

/// The beams of one scan: origin, direction of beam 0, increment, range.
#[derive(Debug, Clone, Copy)]
struct Fan {
    o: [f64; 2],
    a0: f64,
    inc: f64,
    max_range: f64,
}

/// Obstacles a scan sorts by distance at a time (on the stack).
const SORT_CHUNK: usize = 32;

/// Widening of a shape's angular interval in a scan, so that rounding never
/// drops a beam that the exact test would accept.
const ANGLE_MARGIN_RAD: f64 = 1e-9;

impl Placed {
    fn cuboid(center: [f64; 2], cos: f64, sin: f64, half: [f64; 2]) -> Placed {
        Placed {
            local: Local::Cuboid(Cuboid::new(Vector::new(half[0] as f32, half[1] as f32))),
            center,
            cos,
            sin,
            bound: norm(half),
        }
    }

    fn from_obstacle(shape: &ObstacleShape) -> Placed {
        match *shape {
            ObstacleShape::Disk { center, radius } => Placed {
                local: Local::Ball(Ball::new(radius as f32)),
                center,
                cos: 1.0,
                sin: 0.0,
                bound: radius,
            },
            ObstacleShape::Box { center, size, yaw } => {
                let (sin, cos) = yaw.sin_cos();
                Placed::cuboid(center, cos, sin, [size[0] / 2.0, size[1] / 2.0])
            }
            ObstacleShape::Wall {
                from,
                to,
                thickness,
            } => {
                let d = [to[0] - from[0], to[1] - from[1]];
                let len = d[0].hypot(d[1]);
                // No trigonometry: the wall's x axis is its direction.
                let (cos, sin) = if len > 0.0 {
                    (d[0] / len, d[1] / len)
                } else {
                    (1.0, 0.0)
                };
                let center = [(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0];
                Placed::cuboid(center, cos, sin, [len / 2.0, thickness / 2.0])
            }
        }
    }

    fn from_body(body: &RobotBody) -> Option<Placed> {
        let f = &body.footprint;
        let ok = body.pose.is_finite()
            && f.center_x_m.is_finite()
            && f.length_m.is_finite()
            && f.width_m.is_finite()
            && f.length_m > 0.0
            && f.width_m > 0.0;
        if !ok {
            return None;
        }
        let (sin, cos) = body.pose.theta.sin_cos();
        Some(Placed::cuboid(
            body.box_center(),
            cos,
            sin,
            [f.length_m / 2.0, f.width_m / 2.0],
        ))
    }

    /// A `{g}` point in this shape's frame.
    #[inline]
    fn local_point(&self, p: [f64; 2]) -> [f64; 2] {
        let dx = p[0] - self.center[0];
        let dy = p[1] - self.center[1];
        [
            self.cos * dx + self.sin * dy,
            -self.sin * dx + self.cos * dy,
        ]
    }

    /// A `{g}` direction in this shape's frame.
    #[inline]
    fn local_dir(&self, d: [f64; 2]) -> [f64; 2] {
        [
            self.cos * d[0] + self.sin * d[1],
            -self.sin * d[0] + self.cos * d[1],
        ]
    }

    /// Distance along the unit direction `d` from `o` to this shape, if it is
    /// at most `max`. An origin inside the shape gives 0 (solid shapes).
    #[inline]
    fn cast(&self, o: [f64; 2], d: [f64; 2], max: f64) -> Option<f64> {
        let v = [self.center[0] - o[0], self.center[1] - o[1]];
        let t = v[0] * d[0] + v[1] * d[1];
        let vv = v[0] * v[0] + v[1] * v[1];
        let r2 = self.bound * self.bound;
        let mut shift = 0.0;
        if vv > r2 {
            // Outside the bounding circle: the ray must enter it ahead, and
            // before `max`.
            if t <= 0.0 {
                return None;
            }
            let perp2 = vv - t * t;
            if perp2 > r2 {
                return None;
            }
            shift = (t - (r2 - perp2).max(0.0).sqrt()).max(0.0);
            if shift > max {
                return None;
            }
        }
        let start = self.local_point([o[0] + shift * d[0], o[1] + shift * d[1]]);
        let dir = self.local_dir(d);
        let ray = Ray::new(
            Vector::new(start[0] as f32, start[1] as f32),
            Vector::new(dir[0] as f32, dir[1] as f32),
        );
        // Round the limit up: the f64 comparison below has the last word.
        let limit = ((max - shift) as f32).next_up();
        let toi = match &self.local {
            Local::Ball(b) => b.cast_local_ray(&ray, limit, true),
            Local::Cuboid(c) => c.cast_local_ray(&ray, limit, true),
        }?;
        let dist = shift + f64::from(toi);
        (dist <= max).then_some(dist)
    }

    /// A lower bound on the distance from `p` to this shape, with room for
    /// the f32 rounding of both this and [`Placed::cast`], so that culling a
    /// beam with it never changes a scan's result.
    fn distance_lower_bound(&self, p: [f64; 2]) -> f64 {
        let reach = norm([self.center[0] - p[0], self.center[1] - p[1]]) + self.bound;
        self.distance_to(p) - (1e-4 + 1e-6 * reach)
    }

    /// Casts the beams of a scan that can reach this shape, lowering
    /// `ranges[i]` where it is hit nearer. `near` is
    /// [`Placed::distance_lower_bound`] from the scan's origin: a beam that
    /// already has a hit that near is skipped (shapes hidden behind nearer
    /// ones cost one comparison per beam).
    fn cast_beams(&self, fan: &Fan, near: f64, ranges: &mut [f64]) {
        let Fan {
            o,
            a0,
            inc,
            max_range,
        } = *fan;
        let reachable = near <= max_range; // false for NaN
        if !reachable {
            return;
        }
        let n = ranges.len();
        let v = [self.center[0] - o[0], self.center[1] - o[1]];
        let dist = norm(v);
        let visit = |i: usize, r: &mut f64| {
            if near >= *r {
                return;
            }
            let (s, c) = (a0 + inc * i as f64).sin_cos();
            if let Some(t) = self.cast(o, [c, s], r.min(max_range))
                && t < *r
            {
                *r = t;
            }
        };
        if !(inc > 0.0 && inc.is_finite()) || n < 2 || dist <= self.bound {
            for (i, r) in ranges.iter_mut().enumerate() {
                visit(i, r);
            }
            return;
        }
        // Only the beams inside the angle the bounding circle subtends.
        let half = (self.bound / dist).asin() + ANGLE_MARGIN_RAD;
        let lo = (v[1].atan2(v[0]) - half - a0).rem_euclid(TAU);
        let last = (n - 1) as f64;
        for k in [-1.0, 0.0, 1.0] {
            let from = lo + k * TAU;
            let i0 = (from / inc).ceil().max(0.0);
            let i1 = ((from + 2.0 * half) / inc).floor().min(last);
            if i0 > i1 {
                continue;
            }
            let (i0, i1) = (i0 as usize, i1 as usize);
            for (i, r) in ranges.iter_mut().enumerate().take(i1 + 1).skip(i0) {
                visit(i, r);
            }
        }
    }

    /// Whether two placed shapes overlap (touching counts).
    fn overlaps(&self, other: &Placed) -> bool {
        let v = [
            other.center[0] - self.center[0],
            other.center[1] - self.center[1],
        ];
        let reach = self.bound + other.bound;
        let near = v[0] * v[0] + v[1] * v[1] <= reach * reach; // false for NaN
        if !near {
            return false;
        }
        // `other`'s frame in `self`'s, without trigonometry.
        let t = self.local_point(other.center);
        let cos = self.cos * other.cos + self.sin * other.sin;
        let sin = self.cos * other.sin - self.sin * other.cos;
        let pos12 = PPose::from_parts(
            Vector::new(t[0] as f32, t[1] as f32),
            Rot2::from_cos_sin_unchecked(cos as f32, sin as f32),
        );
        match (&self.local, &other.local) {
            (Local::Cuboid(a), Local::Cuboid(b)) => intersection_test_cuboid_cuboid(&pos12, a, b),
            (Local::Cuboid(a), Local::Ball(b)) => {
                intersection_test_point_query_ball(&pos12, a, b).intersecting
            }
            (Local::Ball(a), Local::Cuboid(b)) => {
                intersection_test_ball_point_query(&pos12, a, b).intersecting
            }
            // Both circles are their own bounds, tested above.
            (Local::Ball(_), Local::Ball(_)) => true,
        }
    }

    /// Distance from a `{g}` point to this shape (0 inside).
    fn distance_to(&self, p: [f64; 2]) -> f64 {
        let q = self.local_point(p);
        let q = Vector::new(q[0] as f32, q[1] as f32);
        f64::from(match &self.local {
            Local::Ball(b) => b.distance_to_local_point(q, true),
            Local::Cuboid(c) => c.distance_to_local_point(q, true),
        })
    }
}

/// Whether two robots' footprints overlap (touching counts).
pub fn bodies_overlap(a: &RobotBody, b: &RobotBody) -> bool {
    match (Placed::from_body(a), Placed::from_body(b)) {
        (Some(a), Some(b)) => a.overlaps(&b),
        _ => false,
    }
}

impl Scene {
    /// Prepares the obstacles of a validated world (see
    /// [`crate::world::parse_world`]).
    pub fn new(world: &World) -> Scene {
        Scene {
            obstacles: world
                .obstacles
                .iter()
                .map(|o| Placed::from_obstacle(&o.shape))
                .collect(),
            names: world.obstacles.iter().map(|o| o.name.clone()).collect(),
        }
    }

    /// Number of obstacles.
    pub fn obstacle_count(&self) -> usize {
        self.obstacles.len()
    }

    /// Distance from `origin` along the direction `angle_rad` (in `{g}`) to
    /// the first obstacle or robot footprint, skipping `robots[exclude]` (the
    /// robot that carries the laser); `None` if nothing is within
    /// `max_range`. An origin inside a shape gives `Some(0.0)`. Non-finite
    /// input gives `None`.
    pub fn cast_ray(
        &self,
        origin: [f64; 2],
        angle_rad: f64,
        max_range: f64,
        robots: &[RobotBody],
        exclude: Option<usize>,
    ) -> Option<f64> {
        let valid = origin[0].is_finite()
            && origin[1].is_finite()
            && angle_rad.is_finite()
            && max_range >= 0.0;
        if !valid {
            return None;
        }
        let (s, c) = angle_rad.sin_cos();
        let d = [c, s];
        let mut best: Option<f64> = None;
        let mut consider = |p: &Placed| {
            if let Some(t) = p.cast(origin, d, best.unwrap_or(max_range)) {
                best = Some(best.map_or(t, |b| b.min(t)));
            }
        };
        for p in &self.obstacles {
            consider(p);
        }
        for (j, body) in robots.iter().enumerate() {
            if Some(j) != exclude
                && let Some(p) = Placed::from_body(body)
            {
                consider(&p);
            }
        }
        best
    }

    /// A whole scan at once: `ranges[i]` becomes the distance along beam `i`,
    /// at `laser.theta + spec.angle_min_rad + i·spec.angle_increment_rad()`
    /// from `laser`'s position (the laser frame in `{g}`), or `f64::INFINITY`
    /// if nothing is within `spec.range_max_m`. `ranges.len()` beams are cast
    /// (normally `spec.beams`). Each beam's value is exactly what
    /// [`Scene::cast_ray`] gives for the same angle; the scan is faster
    /// because each shape is tried only on the beams that can reach it.
    pub fn cast_scan(
        &self,
        laser: Pose2,
        spec: &LaserSpec,
        robots: &[RobotBody],
        exclude: Option<usize>,
        ranges: &mut [f64],
    ) {
        ranges.fill(f64::INFINITY);
        let max_range = spec.range_max_m;
        let a0 = laser.theta + spec.angle_min_rad;
        let inc = spec.angle_increment_rad();
        let valid = laser.is_finite() && a0.is_finite() && inc.is_finite() && max_range >= 0.0;
        if !valid {
            return;
        }
        let fan = Fan {
            o: [laser.x, laser.y],
            a0,
            inc,
            max_range,
        };
        // Nearest shapes first, so that the ones behind them are culled by
        // `near`; sorted on the stack, in chunks.
        for chunk in self.obstacles.chunks(SORT_CHUNK) {
            let mut order = [(0.0, 0); SORT_CHUNK];
            for (k, (slot, p)) in order.iter_mut().zip(chunk).enumerate() {
                *slot = (p.distance_lower_bound(fan.o), k);
            }
            let order = &mut order[..chunk.len()];
            order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            for &(near, k) in order.iter() {
                if let Some(p) = chunk.get(k) {
                    p.cast_beams(&fan, near, ranges);
                }
            }
        }
        for (j, body) in robots.iter().enumerate() {
            if Some(j) != exclude
                && let Some(p) = Placed::from_body(body)
            {
                p.cast_beams(&fan, p.distance_lower_bound(fan.o), ranges);
            }
        }
    }

    /// Line of sight from `a` to `b`: true if no obstacle and no robot other
    /// than those in `exclude` (the two robots at the ends) touches the
    /// segment. An end inside an obstacle blocks it.
    pub fn segment_clear(
        &self,
        a: [f64; 2],
        b: [f64; 2],
        robots: &[RobotBody],
        exclude: &[usize],
    ) -> bool {
        if !(a[0].is_finite() && a[1].is_finite() && b[0].is_finite() && b[1].is_finite()) {
            return false;
        }
        let v = [b[0] - a[0], b[1] - a[1]];
        let len = v[0].hypot(v[1]);
        // A zero-length segment is blocked only by a shape that contains it.
        let d = if len > 0.0 {
            [v[0] / len, v[1] / len]
        } else {
            [1.0, 0.0]
        };
        if self.obstacles.iter().any(|p| p.cast(a, d, len).is_some()) {
            return false;
        }
        !robots.iter().enumerate().any(|(j, body)| {
            !exclude.contains(&j)
                && Placed::from_body(body).is_some_and(|p| p.cast(a, d, len).is_some())
        })
    }

    /// The name of the first obstacle (in file order) that `body`'s footprint
    /// overlaps or touches.
    pub fn collides_with_world(&self, body: &RobotBody) -> Option<&str> {
        let b = Placed::from_body(body)?;
        self.obstacles
            .iter()
            .position(|p| b.overlaps(p))
            .and_then(|i| self.names.get(i))
            .map(String::as_str)
    }

    /// Distance from `point` to the nearest obstacle (0 inside one) and that
    /// obstacle's name; `None` in an empty world. For the robot–obstacle
    /// distances the thesis reports (Figs. 3.5(c), 5.5(d)).
    pub fn clearance(&self, point: [f64; 2]) -> Option<(f64, &str)> {
        let mut best: Option<(f64, usize)> = None;
        for (i, p) in self.obstacles.iter().enumerate() {
            let d = p.distance_to(point);
            if best.is_none_or(|(b, _)| d < b) {
                best = Some((d, i));
            }
        }
        let (d, i) = best?;
        Some((d, self.names.get(i)?.as_str()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::{Obstacle, load_world};
    use core::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
    use std::path::PathBuf;

    fn world(obstacles: Vec<(&str, ObstacleShape)>) -> Scene {
        Scene::new(&World {
            name: "test".into(),
            bounds: None,
            obstacles: obstacles
                .into_iter()
                .map(|(n, shape)| Obstacle {
                    name: n.into(),
                    shape,
                })
                .collect(),
        })
    }

    fn body(x: f64, y: f64, theta: f64, length: f64, width: f64, center_x: f64) -> RobotBody {
        RobotBody {
            pose: Pose2::new(x, y, theta),
            footprint: Footprint {
                length_m: length,
                width_m: width,
                center_x_m: center_x,
            },
        }
    }

    fn wall(from: [f64; 2], to: [f64; 2], thickness: f64) -> ObstacleShape {
        ObstacleShape::Wall {
            from,
            to,
            thickness,
        }
    }

    fn close(a: Option<f64>, b: f64, tol: f64) {
        match a {
            Some(a) => assert!((a - b).abs() <= tol, "got {a}, want {b}"),
            None => panic!("no hit, want {b}"),
        }
    }

    #[test]
    fn ray_perpendicular_to_wall() {
        let s = world(vec![("w", wall([5.0, -3.0], [5.0, 3.0], 0.2))]);
        close(s.cast_ray([0.0, 0.0], 0.0, 30.0, &[], None), 4.9, 1e-6);
        close(s.cast_ray([0.0, 2.5], 0.0, 30.0, &[], None), 4.9, 1e-6);
        close(s.cast_ray([8.0, 1.0], PI, 30.0, &[], None), 2.9, 1e-6);
        // Far from {g}'s origin the precision holds (the f32 work is local).
        let far = world(vec![("w", wall([1005.0, 997.0], [1005.0, 1003.0], 0.2))]);
        close(
            far.cast_ray([1000.0, 1000.0], 0.0, 30.0, &[], None),
            4.9,
            1e-6,
        );
        // Parallel beside it, and pointing away.
        assert_eq!(s.cast_ray([0.0, 3.2], 0.0, 30.0, &[], None), None);
        assert_eq!(s.cast_ray([0.0, 0.0], PI, 30.0, &[], None), None);
        // Inside the wall.
        assert_eq!(s.cast_ray([5.0, 0.0], 0.3, 30.0, &[], None), Some(0.0));
    }

    #[test]
    fn rays_to_a_disk_match_the_line_circle_intersection() {
        let (c, r) = ([6.0, 2.0], 1.0);
        let s = world(vec![(
            "d",
            ObstacleShape::Disk {
                center: c,
                radius: r,
            },
        )]);
        let o = [0.5, -0.25];
        let v = [c[0] - o[0], c[1] - o[1]];
        let to_center = v[1].atan2(v[0]);
        let mut hits = 0;
        for k in -40..=40 {
            let a = to_center + k as f64 * 0.005;
            let d = [a.cos(), a.sin()];
            let b = v[0] * d[0] + v[1] * d[1];
            let disc = b * b - (v[0] * v[0] + v[1] * v[1] - r * r);
            let got = s.cast_ray(o, a, 30.0, &[], None);
            if disc >= 1e-9 {
                close(got, b - disc.sqrt(), 1e-6);
                hits += 1;
            } else if disc < -1e-9 {
                assert_eq!(got, None, "angle {a}");
            }
        }
        assert!(hits > 20 && hits < 81, "{hits}");
    }

    #[test]
    fn rotated_box() {
        let b = |yaw: f64| {
            world(vec![(
                "b",
                ObstacleShape::Box {
                    center: [5.0, 0.0],
                    size: [2.0, 1.0],
                    yaw,
                },
            )])
        };
        close(b(0.0).cast_ray([0.0, 0.0], 0.0, 30.0, &[], None), 4.0, 1e-6);
        close(
            b(FRAC_PI_2).cast_ray([0.0, 0.0], 0.0, 30.0, &[], None),
            4.5,
            1e-6,
        );
        // At 45° a ray along x (and one along y from below) meets a long face
        // at 5 − 0.5·√2.
        let s = b(FRAC_PI_4);
        let want = 5.0 - 0.5 * 2f64.sqrt();
        close(s.cast_ray([0.0, 0.0], 0.0, 30.0, &[], None), want, 1e-6);
        close(
            s.cast_ray([5.0, -5.0], FRAC_PI_2, 30.0, &[], None),
            want,
            1e-6,
        );
        // The corner at local (1, 0.5), approached from where both of its
        // faces look at the ray, is the first point hit.
        let corner = [
            5.0 + (1.0 - 0.5) * FRAC_PI_4.cos(),
            (1.0 + 0.5) * FRAC_PI_4.sin(),
        ];
        let from = [corner[0] + 3.0, corner[1] + 4.0];
        let a = (corner[1] - from[1]).atan2(corner[0] - from[0]);
        close(s.cast_ray(from, a, 30.0, &[], None), 5.0, 1e-6);
    }

    #[test]
    fn another_robot_in_front_and_exclude() {
        let s = world(vec![]);
        let robots = [
            body(0.0, 0.0, 0.0, 0.6, 0.4, -0.05),
            // Turned 90°, box centre 0.1 ahead of its axle: spans x ∈ [2.8, 3.2].
            body(3.0, 0.0, FRAC_PI_2, 0.6, 0.4, 0.1),
        ];
        close(
            s.cast_ray([0.0, 0.0], 0.0, 30.0, &robots, Some(0)),
            2.8,
            1e-6,
        );
        // Without `exclude` the laser sits inside its own footprint.
        assert_eq!(s.cast_ray([0.0, 0.0], 0.0, 30.0, &robots, None), Some(0.0));
        assert_eq!(
            s.cast_ray([0.0, 0.0], 0.0, 30.0, &robots, Some(1)),
            Some(0.0)
        );
        // The box centre is at y = 0.1, long side along y: y ∈ [−0.2, 0.4].
        assert_eq!(s.cast_ray([0.0, 0.45], 0.0, 30.0, &robots, Some(0)), None);
        close(
            s.cast_ray([0.0, 0.35], 0.0, 30.0, &robots, Some(0)),
            2.8,
            1e-6,
        );
        // Behind the laser: nothing.
        assert_eq!(s.cast_ray([0.0, 0.0], PI, 30.0, &robots, Some(0)), None);
    }

    #[test]
    fn max_range() {
        let s = world(vec![("w", wall([5.0, -3.0], [5.0, 3.0], 0.2))]);
        assert_eq!(s.cast_ray([0.0, 0.0], 0.0, 4.0, &[], None), None);
        assert_eq!(s.cast_ray([0.0, 0.0], 0.0, 4.8999, &[], None), None);
        close(s.cast_ray([0.0, 0.0], 0.0, 4.9001, &[], None), 4.9, 1e-6);
        assert_eq!(s.cast_ray([0.0, 0.0], 0.0, f64::NAN, &[], None), None);
        assert_eq!(s.cast_ray([f64::NAN, 0.0], 0.0, 30.0, &[], None), None);
        close(
            s.cast_ray([0.0, 0.0], 0.0, f64::INFINITY, &[], None),
            4.9,
            1e-6,
        );
    }

    #[test]
    fn line_of_sight() {
        let s = world(vec![(
            "b",
            ObstacleShape::Box {
                center: [5.0, 0.0],
                size: [1.0, 1.0],
                yaw: 0.0,
            },
        )]);
        assert!(!s.segment_clear([0.0, 0.0], [10.0, 0.0], &[], &[]));
        assert!(!s.segment_clear([0.0, 0.4], [10.0, 0.4], &[], &[]));
        assert!(s.segment_clear([0.0, 0.6], [10.0, 0.6], &[], &[]));
        assert!(s.segment_clear([0.0, 2.0], [10.0, 2.0], &[], &[]));
        // Short of the box, and the other way round.
        assert!(s.segment_clear([0.0, 0.0], [4.4, 0.0], &[], &[]));
        assert!(!s.segment_clear([10.0, 0.0], [0.0, 0.0], &[], &[]));
        // A third robot between them blocks; the two at the ends do not.
        let robots = [
            body(0.0, 2.0, 0.0, 0.6, 0.4, 0.0),
            body(10.0, 2.0, PI, 0.6, 0.4, 0.0),
            body(5.0, 2.0, 1.0, 0.6, 0.4, 0.0),
        ];
        assert!(!s.segment_clear([0.0, 2.0], [10.0, 2.0], &robots, &[0, 1]));
        assert!(s.segment_clear([0.0, 2.0], [10.0, 2.0], &robots, &[0, 1, 2]));
        assert!(!s.segment_clear([0.0, 2.0], [10.0, 2.0], &robots, &[1, 2]));
        // Degenerate and non-finite segments.
        assert!(s.segment_clear([1.0, 1.0], [1.0, 1.0], &[], &[]));
        assert!(!s.segment_clear([5.0, 0.0], [5.0, 0.0], &[], &[]));
        assert!(!s.segment_clear([f64::NAN, 0.0], [1.0, 0.0], &[], &[]));
    }

    #[test]
    fn collision_with_walls_boxes_and_disks() {
        // Dyadic numbers, exact in f32: the footprint's front face lies on
        // the wall's face (wall x ∈ [5.0, 5.25]).
        let s = world(vec![
            ("east", wall([5.125, -2.0], [5.125, 2.0], 0.25)),
            (
                "disk",
                ObstacleShape::Disk {
                    center: [0.0, 5.0],
                    radius: 0.5,
                },
            ),
            (
                "diamond",
                ObstacleShape::Box {
                    center: [-5.0, 0.0],
                    size: [1.0, 1.0],
                    yaw: FRAC_PI_4,
                },
            ),
        ]);
        assert_eq!(
            s.collides_with_world(&body(4.75, 0.0, 0.0, 0.5, 0.5, 0.0)),
            Some("east")
        );
        assert_eq!(
            s.collides_with_world(&body(4.74, 0.0, 0.0, 0.5, 0.5, 0.0)),
            None
        );
        // The footprint offset counts: box centre 0.1 ahead of the axle.
        assert_eq!(
            s.collides_with_world(&body(4.625, 0.0, 0.0, 0.5, 0.5, 0.125)),
            Some("east")
        );
        assert_eq!(
            s.collides_with_world(&body(4.615, 0.0, 0.0, 0.5, 0.5, 0.125)),
            None
        );
        // Disk: the corner of an axis-aligned 1 m box, south-east of the disk
        // on its diagonal, 1 cm into the circle vs 1 cm out.
        let at = |gap: f64| {
            let k = (0.5 + gap + 0.5 * 2f64.sqrt()) / 2f64.sqrt();
            body(k, 5.0 - k, 0.0, 1.0, 1.0, 0.0)
        };
        assert_eq!(s.collides_with_world(&at(-0.01)), Some("disk"));
        assert_eq!(s.collides_with_world(&at(0.01)), None);
        // Rotated box: its corner points at the robot along x (x = −5 + √2/2).
        let tip = -5.0 + 0.5 * 2f64.sqrt();
        assert_eq!(
            s.collides_with_world(&body(tip + 0.24, 0.0, 0.0, 0.5, 0.5, 0.0)),
            Some("diamond")
        );
        assert_eq!(
            s.collides_with_world(&body(tip + 0.26, 0.0, 0.0, 0.5, 0.5, 0.0)),
            None
        );
        // An invisible (non-finite) body collides with nothing.
        assert_eq!(
            s.collides_with_world(&body(f64::NAN, 0.0, 0.0, 0.5, 0.5, 0.0)),
            None
        );
    }

    #[test]
    fn footprints_overlap() {
        let a = body(0.0, 0.0, 0.0, 1.0, 1.0, 0.0);
        assert!(bodies_overlap(&a, &body(0.9, 0.0, 0.0, 1.0, 1.0, 0.0)));
        assert!(bodies_overlap(&a, &body(1.0, 0.0, 0.0, 1.0, 1.0, 0.0))); // touching
        assert!(!bodies_overlap(&a, &body(1.01, 0.0, 0.0, 1.0, 1.0, 0.0)));
        // B turned 45° on A's diagonal shows A's corner a face, 0.5 m from
        // its centre: apart by √2·k − 0.5 − √2/2, although their axis-aligned
        // bounding boxes overlap (B's reaches √2/2 from its centre).
        let b = body(0.87, 0.87, FRAC_PI_4, 1.0, 1.0, 0.0); // +2.3 cm
        assert!(!bodies_overlap(&a, &b));
        let c = body(0.84, 0.84, FRAC_PI_4, 1.0, 1.0, 0.0); // −1.9 cm
        assert!(bodies_overlap(&a, &c));
        // Symmetric.
        assert!(!bodies_overlap(&b, &a));
    }

    #[test]
    fn clearance_is_the_distance_to_the_nearest_obstacle() {
        let s = world(vec![
            ("w", wall([5.0, -3.0], [5.0, 3.0], 0.2)),
            (
                "d",
                ObstacleShape::Disk {
                    center: [0.0, 4.0],
                    radius: 1.0,
                },
            ),
        ]);
        let (d, n) = s.clearance([0.0, 0.0]).unwrap();
        assert_eq!(n, "d");
        assert!((d - 3.0).abs() < 1e-6, "{d}");
        let (d, n) = s.clearance([4.0, 0.0]).unwrap();
        assert_eq!(n, "w");
        assert!((d - 0.9).abs() < 1e-6, "{d}");
        assert_eq!(s.clearance([5.0, 0.0]), Some((0.0, "w")));
        assert_eq!(world(vec![]).clearance([0.0, 0.0]), None);
    }

    fn laser(beams: usize, max: f64) -> LaserSpec {
        LaserSpec {
            mount: Pose2::IDENTITY,
            beams,
            angle_min_rad: -135f64.to_radians(),
            angle_max_rad: 135f64.to_radians(),
            range_min_m: 0.1,
            range_max_m: max,
            rate_hz: 40.0,
            range_noise_stddev_m: 0.01,
        }
    }

    #[test]
    fn scan_equals_beam_by_beam_casts() {
        let w = load_world(&worlds_dir().join("ch5.toml")).unwrap();
        let s = Scene::new(&w);
        let spec = laser(1081, 30.0);
        let robots = [
            body(0.3, 0.1, 0.2, 0.6, 0.5, 0.0),
            body(-1.2, 0.6, -0.3, 0.6, 0.5, 0.0),
            body(-2.9, -0.4, 0.0, 0.6, 0.5, 0.0),
        ];
        let mut ranges = vec![0.0; spec.beams];
        let poses = [
            Pose2::new(0.5, 0.1, 0.2),
            Pose2::new(19.0, 1.0, 2.0),
            Pose2::new(12.0, 24.0, -3.0),
            Pose2::new(-4.0, 0.0, PI),
        ];
        for laser_pose in poses {
            s.cast_scan(laser_pose, &spec, &robots, Some(0), &mut ranges);
            let inc = spec.angle_increment_rad();
            let mut hits = 0;
            for (i, r) in ranges.iter().enumerate() {
                let a = laser_pose.theta + spec.angle_min_rad + inc * i as f64;
                let one = s.cast_ray([laser_pose.x, laser_pose.y], a, 30.0, &robots, Some(0));
                assert_eq!(
                    one.unwrap_or(f64::INFINITY),
                    *r,
                    "beam {i} at {laser_pose:?}"
                );
                hits += usize::from(one.is_some());
            }
            assert!(hits > 500, "{hits}");
        }
    }

    // --- The shipped worlds -------------------------------------------------

    fn worlds_dir() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../launch/worlds")
    }

    /// A box over a start area, as a footprint: nothing may touch it.
    fn area(min: [f64; 2], max: [f64; 2]) -> RobotBody {
        body(
            (min[0] + max[0]) / 2.0,
            (min[1] + max[1]) / 2.0,
            0.0,
            max[0] - min[0],
            max[1] - min[1],
            0.0,
        )
    }

    /// Points every `step` metres along a polyline.
    fn along(path: &[[f64; 2]], step: f64) -> Vec<[f64; 2]> {
        let mut out = Vec::new();
        for w in path.windows(2) {
            let d = [w[1][0] - w[0][0], w[1][1] - w[0][1]];
            let n = (d[0].hypot(d[1]) / step).ceil() as usize;
            for k in 0..n {
                let f = k as f64 / n as f64;
                out.push([w[0][0] + f * d[0], w[0][1] + f * d[1]]);
            }
        }
        out.extend(path.last());
        out
    }

    /// Whether the cross-section of the way at `p` (along the normal `nrm`,
    /// ±`half_band`) has a free stretch at least `clear` wide.
    fn has_gap(s: &Scene, p: [f64; 2], nrm: [f64; 2], half_band: f64, clear: f64) -> bool {
        let mut run = 0.0;
        let step = 0.05;
        let mut u = -half_band;
        while u <= half_band {
            let q = [p[0] + u * nrm[0], p[1] + u * nrm[1]];
            if s.clearance(q).is_some_and(|(d, _)| d > 0.0) {
                run += step;
                if run >= clear {
                    return true;
                }
            } else {
                run = 0.0;
            }
            u += step;
        }
        false
    }

    #[test]
    fn ch3_world() {
        let w = load_world(&worlds_dir().join("ch3.toml")).unwrap();
        assert_eq!(w.name, "ch3");
        assert_eq!(w.obstacles.len(), 4);
        let kinds: Vec<bool> = w
            .obstacles
            .iter()
            .map(|o| matches!(o.shape, ObstacleShape::Disk { .. }))
            .collect();
        assert!(
            kinds.contains(&true) && kinds.contains(&false),
            "disks and boxes"
        );
        let s = Scene::new(&w);
        assert_eq!(s.collides_with_world(&area([-2.5, -2.5], [2.5, 2.5])), None);
        // Every obstacle lies on the formation's way: within the 4 m wide
        // band swept by the slots around the virtual leader's path of Table
        // 3.1 (v = 0.5 + 0.1 sin 0.1t, ω = 0.01 cos 0.1t, from (0, 0, π/2)).
        let (mut x, mut y, mut th) = (0.0f64, 0.0f64, FRAC_PI_2);
        let mut path = vec![[x, y]];
        let dt = 0.01;
        for k in 0..6000 {
            let t = k as f64 * dt;
            let v = 0.5 + 0.1 * (0.1 * t).sin();
            x += v * th.cos() * dt;
            y += v * th.sin() * dt;
            th += 0.01 * (0.1 * t).cos() * dt;
            path.push([x, y]);
        }
        for o in &w.obstacles {
            let c = match o.shape {
                ObstacleShape::Disk { center, .. } | ObstacleShape::Box { center, .. } => center,
                ObstacleShape::Wall { .. } => panic!("no walls in ch3"),
            };
            // The slots reach 2 m ahead of the leader and ±2 m to its sides.
            let near = path
                .iter()
                .any(|p| (c[0] - p[0]).abs() <= 2.0 && (0.0..=2.0).contains(&(c[1] - p[1])));
            assert!(near, "{} is off the formation's way", o.name);
        }
        assert!(w.bounds.is_some());
    }

    #[test]
    fn ch4_world() {
        let w = load_world(&worlds_dir().join("ch4.toml")).unwrap();
        assert_eq!(w.name, "ch4");
        let walls = w
            .obstacles
            .iter()
            .filter(|o| matches!(o.shape, ObstacleShape::Wall { .. }))
            .count();
        let boxes = w
            .obstacles
            .iter()
            .filter(|o| matches!(o.shape, ObstacleShape::Box { .. }))
            .count();
        assert_eq!((walls, boxes, w.obstacles.len()), (5, 3, 8));
        let s = Scene::new(&w);
        // Leader at the origin heading +x, followers 1.5 and 3 m behind.
        assert_eq!(s.collides_with_world(&area([-3.5, -1.5], [0.5, 1.5])), None);
        // The documented leader path keeps clear of everything by more than
        // ρ_o,safe = 0.5 m (Table 4.1) plus a P3-AT's half-width.
        let path = [
            [0.0, 0.0],
            [23.0, 0.0],
            [23.0, 4.0],
            [2.0, 4.0],
            [2.0, 8.0],
            [24.0, 8.0],
        ];
        for p in along(&path, 0.1) {
            let (d, n) = s.clearance(p).unwrap();
            assert!(d >= 0.6, "{p:?} is {d} m from {n}");
        }
    }

    #[test]
    fn ch5_world() {
        let w = load_world(&worlds_dir().join("ch5.toml")).unwrap();
        assert_eq!(w.name, "ch5");
        let disks = w
            .obstacles
            .iter()
            .filter(|o| matches!(o.shape, ObstacleShape::Disk { .. }))
            .count();
        assert_eq!(disks, 3);
        assert!(w.obstacles.len() > 3);
        let s = Scene::new(&w);
        // Leader at the origin heading +x, f1 at (−1.5, 0.5), f2 at (−3, −0.5).
        assert_eq!(s.collides_with_world(&area([-4.0, -1.5], [1.0, 1.5])), None);
        // Table 5.1's own start (leader (0, 1), followers (∓1, −1), all
        // heading π/2) fits too.
        for p in [[0.0, 1.0], [-1.0, -1.0], [1.0, -1.0]] {
            assert_eq!(
                s.collides_with_world(&body(p[0], p[1], FRAC_PI_2, 0.63, 0.5, 0.0)),
                None
            );
        }
        // The leader's path: clear of obstacles by more than r_o = 0.5 m plus
        // a half-width, and at every point a free strip ≥ 2.5 m across.
        let path: [[f64; 2]; 4] = [[0.0, 0.0], [20.0, 0.0], [20.0, 24.0], [0.0, 24.0]];
        for seg in path.windows(2) {
            let d = [seg[1][0] - seg[0][0], seg[1][1] - seg[0][1]];
            let len = d[0].hypot(d[1]);
            let nrm = [-d[1] / len, d[0] / len];
            for p in along(seg, 0.25) {
                let (c, n) = s.clearance(p).unwrap();
                assert!(c >= 0.8, "{p:?} is {c} m from {n}");
                assert!(has_gap(&s, p, nrm, 2.5, 2.5), "no 2.5 m gap at {p:?}");
            }
        }
    }
}
