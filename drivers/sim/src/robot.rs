//! Reading a robot's URDF into the simulator's [`RobotModel`] (docs/architecture.md §6).
//!
//! Links and joints come through `urdf-rs`. The Gazebo extension blocks, which
//! urdf-rs drops (docs/architecture.md §6), are read from the same text with
//! `roxmltree`: the diff-drive plugin with the body-velocity limits and the
//! laser and camera sensors. Every value the simulator uses is validated, and
//! an error names the file, the line and the element, so a broken description
//! stops the simulator at start-up and says where to look.
//!
//! What the file must contain (`robots/p3at.urdf` is the reference):
//! - `base_link` with one `<collision>` box: the footprint (length x, width y,
//!   centre x; axis-aligned and centred in y).
//! - A robot-level `<gazebo><plugin name="gz::sim::systems::DiffDrive">` (gz-sim's
//!   own parameter names): `<left_joint>`/`<right_joint>` name the driven wheels,
//!   which must be `continuous` joints turning about y whose child link has a
//!   cylinder; `<min_linear_velocity>`, `<max_linear_velocity>`,
//!   `<min_angular_velocity>` (= −max) and `<max_angular_velocity>` are the
//!   limits, and they must be within what the wheels' `<limit velocity>` ×
//!   radius allows. `<wheel_separation>`/`<wheel_radius>`, if given, must agree
//!   with the geometry to 1 mm.
//! - Optionally one laser: `<gazebo reference="LINK"><sensor type="ray">` (or
//!   `gpu_ray`, `lidar`, `gpu_lidar`), in the SDFormat layout.
//! - Optionally one leader-detection camera: `<sensor type="camera">` with a
//!   `<camera><horizontal_fov>` and an `<echelon:detection>` child in the
//!   [`ECHELON_NS`] namespace holding `range_min`, `range_max`,
//!   `range_stddev`, `bearing_stddev`, `heading_stddev`. Cameras without it
//!   are not detectors and are ignored.
//!
//! Sensor mounts are the fixed joint chain from `base_link` to the sensor's
//! link, then the sensor's `<pose>`, reduced to (x, y, yaw). A mount more than
//! [`MAX_MOUNT_TILT_RAD`] from level is rejected: a tilted planar laser would
//! measure slant ranges that the 2-D simulator cannot produce.

use std::collections::HashMap;
use std::f64::consts::TAU;
use std::path::{Path, PathBuf};

use interfaces::geometry::Pose2;
use interfaces::msg::LaserScan;
use interfaces::robot_model::{DiffDrive, VelocityLimits};
use roxmltree::{Document, Node};

use crate::spec::{CameraSpec, Footprint, LaserSpec, RobotModel};

/// The link every pose is expressed in.
pub const BASE_LINK: &str = "base_link";

/// XML namespace of echelon's own elements inside Gazebo blocks (declare it as
/// `xmlns:echelon="urn:echelon:urdf:1"` on `<robot>`). A prefix keeps them apart
/// from SDFormat's elements, which is what SDFormat 1.7 asks of custom elements.
pub const ECHELON_NS: &str = "urn:echelon:urdf:1";

/// How far a sensor mount may be from level (3°): at 3° a beam that should
/// reach 10 m on a level floor already rises 0.5 m.
pub const MAX_MOUNT_TILT_RAD: f64 = 3.0 * std::f64::consts::PI / 180.0;

/// Tolerance when two lengths in the file describe the same thing.
const LENGTH_TOL_M: f64 = 1e-3;

/// Relative slack when comparing limits against each other (rounding in the file).
const LIMIT_REL_TOL: f64 = 1e-4;

/// Elements allowed inside `<echelon:detection>`.
const DETECTION_FIELDS: [&str; 5] = [
    "range_min",
    "range_max",
    "range_stddev",
    "bearing_stddev",
    "heading_stddev",
];

/// Why a robot description was rejected.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    /// Not a readable URDF: missing, not a regular file (a device, a FIFO, a
    /// directory), too large, not UTF-8 (`interfaces::user_file`).
    #[error("{}: cannot read: it {}", .path.display(), .error.reason())]
    Io {
        path: PathBuf,
        error: interfaces::user_file::UserFileError,
    },
    #[error("{}:{line}: malformed XML: {message}", .path.display())]
    Xml {
        path: PathBuf,
        line: u32,
        message: String,
    },
    /// urdf-rs refused the links or joints (its errors carry no position).
    #[error("{}: invalid links or joints: {message}", .path.display())]
    Urdf { path: PathBuf, message: String },
    /// A value or structure the simulator cannot use, at `element`.
    #[error("{}{}: {element}: {problem}", .path.display(), line_suffix(.line))]
    Invalid {
        path: PathBuf,
        /// 1-based line of the element (or of its parent, if it is missing).
        line: Option<u32>,
        /// The element as a path from below `<robot>`, e.g.
        /// `<gazebo reference="laser"> <sensor name="hokuyo"> <ray><range><min>`.
        element: String,
        problem: Problem,
    },
}

fn line_suffix(line: &Option<u32>) -> String {
    line.map(|l| format!(":{l}")).unwrap_or_default()
}

/// What is wrong at the element named by [`RobotError::Invalid`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Problem {
    #[error("missing")]
    Missing,
    #[error("appears more than once")]
    Duplicate,
    #[error("not a number: {0:?}")]
    NotANumber(String),
    #[error("must be finite, got {0}")]
    NotFinite(f64),
    #[error("must be {expected}, got {got}")]
    OutOfRange { expected: String, got: f64 },
    #[error("link {0:?} does not exist")]
    NoSuchLink(String),
    #[error("joint {0:?} does not exist")]
    NoSuchJoint(String),
    #[error("the joint chain from link {link:?} does not reach base_link: {reason}")]
    NotAttached { link: String, reason: String },
    #[error(
        "mount is {tilt_deg:.1}° from level (at most {max_deg:.1}°): a planar sensor must be level"
    )]
    NotLevel { tilt_deg: f64, max_deg: f64 },
    #[error("{0}")]
    Inconsistent(String),
    #[error("not supported: {0}")]
    Unsupported(String),
}

/// Reads and validates the URDF at `path`.
pub fn load_robot(path: &Path) -> Result<RobotModel, RobotError> {
    let xml = interfaces::user_file::read_text(path, interfaces::user_file::MAX_USER_FILE_BYTES)
        .map_err(|error| RobotError::Io {
            path: path.to_path_buf(),
            error,
        })?;
    parse_robot(path, &xml)
}

/// Parses and validates URDF text; `path_for_messages` only names the file in
/// errors.
pub fn parse_robot(path_for_messages: &Path, xml: &str) -> Result<RobotModel, RobotError> {
    // roxmltree first: its errors have positions, urdf-rs's do not.
    let doc = Document::parse(xml).map_err(|e| RobotError::Xml {
        path: path_for_messages.to_path_buf(),
        line: e.pos().row,
        message: e.to_string(),
    })?;
    let root = doc.root_element();
    let ctx = Ctx {
        path: path_for_messages,
        doc: &doc,
    };
    if !root.has_tag_name("robot") {
        return Err(ctx.at(
            root,
            Problem::Unsupported("the root element must be <robot>".into()),
        ));
    }
    let robot = urdf_rs::read_from_string(xml).map_err(|e| RobotError::Urdf {
        path: path_for_messages.to_path_buf(),
        message: e.to_string(),
    })?;
    let tree = Tree::new(&ctx, &robot)?;

    let footprint = footprint(&ctx, &tree)?;
    let drive = drive(&ctx, &tree)?;
    check_gazebo_references(&ctx, &tree)?;
    let (laser, camera) = sensors(&ctx, &tree)?;
    Ok(RobotModel {
        name: robot.name.clone(),
        wheel_radius_m: drive.wheel_radius_m,
        drive: drive.drive,
        footprint,
        limits: drive.limits,
        laser,
        camera,
    })
}

// ---------------------------------------------------------------- messages

/// The file and its DOM, for building errors that point at elements.
struct Ctx<'d, 'x> {
    path: &'d Path,
    doc: &'d Document<'x>,
}

impl<'d, 'x> Ctx<'d, 'x> {
    fn line(&self, node: Node) -> u32 {
        self.doc.text_pos_at(node.range().start).row
    }

    /// An error at `node`.
    fn at(&self, node: Node, problem: Problem) -> RobotError {
        RobotError::Invalid {
            path: self.path.to_path_buf(),
            line: Some(self.line(node)),
            element: describe(node),
            problem,
        }
    }

    /// An error about `child`, missing below `parent` (e.g. `"<collision><geometry><box>"`).
    fn missing_below(&self, parent: Node, child: &str) -> RobotError {
        let base = describe(parent);
        let sep = if base.ends_with("\">") { " " } else { "" };
        RobotError::Invalid {
            path: self.path.to_path_buf(),
            line: Some(self.line(parent)),
            element: format!("{base}{sep}{child}"),
            problem: Problem::Missing,
        }
    }

    /// The single un-namespaced child element `name` of `parent`, if any.
    fn child(&self, parent: Node<'d, 'x>, name: &str) -> Result<Option<Node<'d, 'x>>, RobotError> {
        self.unique(parent, None, name)
    }

    /// The single child `name` in namespace `ns` (None = no namespace).
    fn unique(
        &self,
        parent: Node<'d, 'x>,
        ns: Option<&str>,
        name: &str,
    ) -> Result<Option<Node<'d, 'x>>, RobotError> {
        let mut found = parent.children().filter(|c| {
            c.is_element() && c.tag_name().name() == name && c.tag_name().namespace() == ns
        });
        let first = found.next();
        match found.next() {
            Some(dup) => Err(self.at(dup, Problem::Duplicate)),
            None => Ok(first),
        }
    }

    fn required(&self, parent: Node<'d, 'x>, name: &str) -> Result<Node<'d, 'x>, RobotError> {
        self.child(parent, name)?
            .ok_or_else(|| self.missing_below(parent, &format!("<{name}>")))
    }

    /// The element's text as a finite number.
    fn number(&self, node: Node) -> Result<f64, RobotError> {
        let text = node.text().unwrap_or("").trim();
        let value: f64 = text
            .parse()
            .map_err(|_| self.at(node, Problem::NotANumber(text.to_owned())))?;
        if value.is_finite() {
            Ok(value)
        } else {
            Err(self.at(node, Problem::NotFinite(value)))
        }
    }

    fn required_number(
        &self,
        parent: Node<'d, 'x>,
        name: &str,
    ) -> Result<(Node<'d, 'x>, f64), RobotError> {
        let node = self.required(parent, name)?;
        Ok((node, self.number(node)?))
    }

    fn out_of_range(&self, node: Node, expected: impl Into<String>, got: f64) -> RobotError {
        self.at(
            node,
            Problem::OutOfRange {
                expected: expected.into(),
                got,
            },
        )
    }

    /// A number that must be > 0 (rates, sizes).
    fn positive(&self, parent: Node<'d, 'x>, name: &str, unit: &str) -> Result<f64, RobotError> {
        let (node, v) = self.required_number(parent, name)?;
        if v > 0.0 {
            Ok(v)
        } else {
            Err(self.out_of_range(node, format!("> 0 {unit}"), v))
        }
    }

    /// A standard deviation: ≥ 0.
    fn stddev(&self, node: Node) -> Result<f64, RobotError> {
        let v = self.number(node)?;
        if v >= 0.0 {
            Ok(v)
        } else {
            Err(self.out_of_range(node, "≥ 0", v))
        }
    }
}

/// `<gazebo reference="laser"> <sensor name="hokuyo"> <ray><range><min>`: the
/// element and its ancestors below `<robot>`, with their identifying attributes.
fn describe(node: Node) -> String {
    let mut chain: Vec<Node> = node.ancestors().filter(Node::is_element).collect();
    if chain.len() > 1 {
        chain.pop(); // <robot>, unless the node is <robot> itself
    }
    chain.reverse();
    let mut out = String::new();
    for (i, n) in chain.iter().enumerate() {
        let tag = n.tag_name();
        let prefix = tag
            .namespace()
            .and_then(|ns| n.lookup_prefix(ns))
            .map(|p| format!("{p}:"))
            .unwrap_or_default();
        let attrs: String = ["reference", "name"]
            .iter()
            .filter_map(|a| n.attribute(*a).map(|v| format!(" {a}=\"{v}\"")))
            .collect();
        if !attrs.is_empty() && !out.is_empty() && !out.ends_with(' ') {
            out.push(' ');
        }
        out.push_str(&format!("<{prefix}{}{attrs}>", tag.name()));
        if !attrs.is_empty() && i + 1 < chain.len() {
            out.push(' ');
        }
    }
    out
}

// ------------------------------------------------------------------ frames

/// A rigid 3-D transform (rotation, translation): URDF origins compose in 3-D
/// even though the simulator only keeps x, y and yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    r: [[f64; 3]; 3],
    t: [f64; 3],
}

impl Frame {
    const IDENTITY: Frame = Frame {
        r: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        t: [0.0, 0.0, 0.0],
    };

    /// URDF's `<origin xyz rpy>`: R = Rz(yaw) Ry(pitch) Rx(roll), fixed axes.
    fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Frame {
        let (sr, cr) = rpy[0].sin_cos();
        let (sp, cp) = rpy[1].sin_cos();
        let (sy, cy) = rpy[2].sin_cos();
        Frame {
            r: [
                [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                [-sp, cp * sr, cp * cr],
            ],
            t: xyz,
        }
    }

    fn rotate(&self, v: [f64; 3]) -> [f64; 3] {
        let r = &self.r;
        [
            r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
        ]
    }

    /// `self ∘ child`: `child` given in this frame, returned in this frame's parent.
    fn then(&self, child: &Frame) -> Frame {
        let mut r = [[0.0; 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, cell) in row.iter_mut().enumerate() {
                *cell = (0..3).map(|k| self.r[i][k] * child.r[k][j]).sum();
            }
        }
        let rt = self.rotate(child.t);
        Frame {
            r,
            t: [self.t[0] + rt[0], self.t[1] + rt[1], self.t[2] + rt[2]],
        }
    }

    /// Angle between this frame's z axis and the parent's.
    fn tilt_rad(&self) -> f64 {
        self.r[2][2].clamp(-1.0, 1.0).acos()
    }

    /// Heading of this frame's x axis projected on the parent's xy plane.
    fn yaw(&self) -> f64 {
        self.r[1][0].atan2(self.r[0][0])
    }
}

fn joint_frame(j: &urdf_rs::Joint) -> Frame {
    Frame::from_xyz_rpy(*j.origin.xyz, *j.origin.rpy)
}

// -------------------------------------------------------------------- tree

/// The links and joints, indexed, with the DOM nodes they came from.
struct Tree<'r, 'd, 'x> {
    links: HashMap<&'r str, (&'r urdf_rs::Link, Node<'d, 'x>)>,
    joints: HashMap<&'r str, (&'r urdf_rs::Joint, Node<'d, 'x>)>,
    /// The joint whose child is the key link.
    parent_joint: HashMap<&'r str, &'r str>,
    root: Node<'d, 'x>,
}

impl<'r, 'd, 'x> Tree<'r, 'd, 'x> {
    fn new(ctx: &Ctx<'d, 'x>, robot: &'r urdf_rs::Robot) -> Result<Self, RobotError> {
        let root = ctx.doc.root_element();
        // The n-th element of that tag and name: urdf-rs drops positions, the
        // DOM keeps them.
        let named = |tag: &str, name: &str, nth: usize| {
            root.children()
                .filter(|n| n.has_tag_name(tag) && n.attribute("name") == Some(name))
                .nth(nth)
                .unwrap_or(root)
        };
        let mut tree = Tree {
            links: HashMap::new(),
            joints: HashMap::new(),
            parent_joint: HashMap::new(),
            root,
        };
        for link in &robot.links {
            if tree
                .links
                .insert(&link.name, (link, named("link", &link.name, 0)))
                .is_some()
            {
                return Err(ctx.at(named("link", &link.name, 1), Problem::Duplicate));
            }
        }
        for joint in &robot.joints {
            let node = named("joint", &joint.name, 0);
            if tree.joints.insert(&joint.name, (joint, node)).is_some() {
                return Err(ctx.at(named("joint", &joint.name, 1), Problem::Duplicate));
            }
            for (end, link) in [("parent", &joint.parent.link), ("child", &joint.child.link)] {
                if !tree.links.contains_key(link.as_str()) {
                    let at = ctx.child(node, end)?.unwrap_or(node);
                    return Err(ctx.at(at, Problem::NoSuchLink(link.clone())));
                }
            }
            if let Some(other) = tree.parent_joint.insert(&joint.child.link, &joint.name) {
                return Err(ctx.at(
                    node,
                    Problem::Inconsistent(format!(
                        "link {:?} is already the child of joint {other:?}: a link has one parent",
                        joint.child.link
                    )),
                ));
            }
        }
        Ok(tree)
    }

    fn link_node(&self, name: &str) -> Option<Node<'d, 'x>> {
        self.links.get(name).map(|(_, n)| *n)
    }

    /// Pose of `link` in base_link through fixed joints only. Chain errors are
    /// reported at `site` (the element that asked for this link).
    fn fixed_frame_of(
        &self,
        ctx: &Ctx<'d, 'x>,
        link: &str,
        site: Node,
    ) -> Result<Frame, RobotError> {
        let mut frame = Frame::IDENTITY;
        let mut current = link;
        let mut steps = 0;
        while current != BASE_LINK {
            let not_attached = |reason: String| {
                ctx.at(
                    site,
                    Problem::NotAttached {
                        link: link.to_owned(),
                        reason,
                    },
                )
            };
            let Some(jname) = self.parent_joint.get(current) else {
                return Err(not_attached(format!(
                    "it ends at link {current:?}, which is no joint's child"
                )));
            };
            let Some((joint, jnode)) = self.joints.get(jname) else {
                return Err(not_attached(format!("joint {jname:?} vanished")));
            };
            if joint.joint_type != urdf_rs::JointType::Fixed {
                return Err(ctx.at(
                    *jnode,
                    Problem::Unsupported(format!(
                        "a {:?} joint between base_link and link {link:?}: that mount must be rigid (type=\"fixed\")",
                        joint.joint_type
                    )),
                ));
            }
            frame = joint_frame(joint).then(&frame);
            current = &joint.parent.link;
            steps += 1;
            if steps > self.joints.len() {
                return Err(not_attached("the joints form a loop".into()));
            }
        }
        Ok(frame)
    }
}

// --------------------------------------------------------------- footprint

fn footprint(ctx: &Ctx, tree: &Tree) -> Result<Footprint, RobotError> {
    let Some(&(base, base_node)) = tree.links.get(BASE_LINK) else {
        return Err(ctx.missing_below(tree.root, "<link name=\"base_link\">"));
    };
    let collision_nodes: Vec<Node> = base_node
        .children()
        .filter(|n| n.has_tag_name("collision"))
        .collect();
    let mut boxes = base
        .collision
        .iter()
        .zip(collision_nodes)
        .filter_map(|(c, n)| match &c.geometry {
            urdf_rs::Geometry::Box { size } => Some((c, n, *size)),
            _ => None,
        });
    let Some((collision, node, size)) = boxes.next() else {
        return Err(ctx.missing_below(base_node, "<collision><geometry><box>"));
    };
    if let Some((_, second, _)) = boxes.next() {
        return Err(ctx.at(
            second,
            Problem::Unsupported(
                "a second collision box on base_link: the footprint is one box".into(),
            ),
        ));
    }
    let box_node = ctx
        .child(node, "geometry")?
        .and_then(|g| g.children().find(|c| c.has_tag_name("box")))
        .unwrap_or(node);
    for v in size.iter() {
        if !(v.is_finite() && *v > 0.0) {
            return Err(ctx.out_of_range(box_node, "a size with three finite values > 0 m", *v));
        }
    }
    let [ox, oy, _] = *collision.origin.xyz;
    let rpy = *collision.origin.rpy;
    if rpy.iter().any(|a| a.abs() > 1e-6) {
        return Err(ctx.at(
            node,
            Problem::Unsupported("a rotated footprint box (its <origin rpy> must be 0 0 0)".into()),
        ));
    }
    if oy.abs() > 1e-6 {
        return Err(ctx.at(
            node,
            Problem::Unsupported(format!(
                "a footprint box off-centre in y (<origin> y = {oy})"
            )),
        ));
    }
    if !ox.is_finite() {
        return Err(ctx.at(node, Problem::NotFinite(ox)));
    }
    Ok(Footprint {
        length_m: size[0],
        width_m: size[1],
        center_x_m: ox,
    })
}

// ------------------------------------------------------------------- drive

struct Drive {
    wheel_radius_m: f64,
    drive: DiffDrive,
    limits: VelocityLimits,
}

fn is_diff_drive(plugin: Node) -> bool {
    plugin
        .attribute("name")
        .is_some_and(|n| n.ends_with("systems::DiffDrive"))
        || plugin
            .attribute("filename")
            .is_some_and(|f| f.contains("diff-drive-system"))
}

/// One driven wheel as found through the plugin.
struct Wheel {
    y_m: f64,
    radius_m: f64,
    speed_limit_radps: f64,
}

fn drive(ctx: &Ctx, tree: &Tree) -> Result<Drive, RobotError> {
    let mut plugins = tree
        .root
        .children()
        .filter(|g| g.has_tag_name("gazebo") && g.attribute("reference").is_none())
        .flat_map(|g| {
            g.children()
                .filter(|p| p.has_tag_name("plugin") && is_diff_drive(*p))
        });
    let Some(plugin) = plugins.next() else {
        return Err(ctx.missing_below(
            tree.root,
            "<gazebo><plugin name=\"gz::sim::systems::DiffDrive\">",
        ));
    };
    if let Some(second) = plugins.next() {
        return Err(ctx.at(second, Problem::Duplicate));
    }

    let mut seen: Vec<&str> = Vec::new();
    let mut sides: [Vec<Wheel>; 2] = [Vec::new(), Vec::new()];
    for (side, tag) in ["left_joint", "right_joint"].iter().enumerate() {
        let elems: Vec<Node> = plugin.children().filter(|c| c.has_tag_name(*tag)).collect();
        if elems.is_empty() {
            return Err(ctx.missing_below(plugin, &format!("<{tag}>")));
        }
        for elem in elems {
            let name = elem.text().unwrap_or("").trim();
            if seen.contains(&name) {
                return Err(ctx.at(elem, Problem::Duplicate));
            }
            seen.push(name);
            let wheel = wheel(ctx, tree, elem, name)?;
            let left = side == 0;
            if (left && wheel.y_m <= 0.0) || (!left && wheel.y_m >= 0.0) {
                return Err(ctx.at(
                    elem,
                    Problem::Inconsistent(format!(
                        "a {} wheel must be at y {} 0 in base_link, joint {name:?} is at y = {}",
                        if left { "left" } else { "right" },
                        if left { ">" } else { "<" },
                        wheel.y_m
                    )),
                ));
            }
            sides[side].push(wheel);
        }
    }

    let all = sides.iter().flatten();
    let (r_lo, r_hi) = all.clone().fold((f64::INFINITY, 0.0f64), |(lo, hi), w| {
        (lo.min(w.radius_m), hi.max(w.radius_m))
    });
    if r_hi - r_lo > LENGTH_TOL_M {
        return Err(ctx.at(
            plugin,
            Problem::Inconsistent(format!(
                "the driven wheels' radii differ ({r_lo} m to {r_hi} m): a differential drive needs one radius"
            )),
        ));
    }
    let radius = all.clone().map(|w| w.radius_m).sum::<f64>() / seen.len() as f64;
    let mean_y = |ws: &[Wheel]| ws.iter().map(|w| w.y_m).sum::<f64>() / ws.len() as f64;
    let track = mean_y(&sides[0]) - mean_y(&sides[1]);
    let drive =
        DiffDrive::new(track).map_err(|e| ctx.at(plugin, Problem::Inconsistent(e.to_string())))?;

    for (tag, geometric) in [("wheel_separation", track), ("wheel_radius", radius)] {
        if let Some(node) = ctx.child(plugin, tag)? {
            let v = ctx.number(node)?;
            if (v - geometric).abs() > LENGTH_TOL_M {
                return Err(ctx.at(
                    node,
                    Problem::Inconsistent(format!(
                        "{v} m differs from the wheels' {geometric:.4} m (joints and cylinders) by more than 1 mm"
                    )),
                ));
            }
        }
    }

    let (vmin_node, v_min) = ctx.required_number(plugin, "min_linear_velocity")?;
    let (vmax_node, v_max) = ctx.required_number(plugin, "max_linear_velocity")?;
    let (wmin_node, w_min) = ctx.required_number(plugin, "min_angular_velocity")?;
    let (wmax_node, w_max) = ctx.required_number(plugin, "max_angular_velocity")?;
    if v_min > 0.0 {
        return Err(ctx.out_of_range(vmin_node, "≤ 0 m/s (0 = no reversing)", v_min));
    }
    if v_max < 0.0 {
        return Err(ctx.out_of_range(vmax_node, "≥ 0 m/s", v_max));
    }
    if w_max < 0.0 {
        return Err(ctx.out_of_range(wmax_node, "≥ 0 rad/s", w_max));
    }
    if (w_min + w_max).abs() > LIMIT_REL_TOL * w_max.max(1.0) {
        return Err(ctx.out_of_range(
            wmin_node,
            format!(
                "−max_angular_velocity = {} rad/s (the model limits |ω|)",
                -w_max
            ),
            w_min,
        ));
    }

    // What the wheels allow: the slowest driven wheel's <limit velocity> × radius.
    let wheel_rad_s = all
        .map(|w| w.speed_limit_radps)
        .fold(f64::INFINITY, f64::min);
    let wheel_mps = wheel_rad_s * radius;
    let slack = 1.0 + LIMIT_REL_TOL;
    for (node, v) in [(vmin_node, -v_min), (vmax_node, v_max)] {
        if v > wheel_mps * slack {
            return Err(ctx.at(
                node,
                Problem::Inconsistent(format!(
                    "{v} m/s is faster than the wheels allow: <limit velocity> {wheel_rad_s} rad/s × radius {radius} m = {wheel_mps:.4} m/s"
                )),
            ));
        }
    }
    let turn_max = 2.0 * wheel_mps / track;
    if w_max > turn_max * slack {
        return Err(ctx.at(
            wmax_node,
            Problem::Inconsistent(format!(
                "{w_max} rad/s is faster than the wheels allow: 2 × {wheel_mps:.4} m/s / track {track:.4} m = {turn_max:.4} rad/s"
            )),
        ));
    }
    let limits = VelocityLimits::new(v_min, v_max, w_max)
        .map_err(|e| ctx.at(plugin, Problem::Inconsistent(e.to_string())))?;
    Ok(Drive {
        wheel_radius_m: radius,
        drive,
        limits,
    })
}

/// The wheel driven by joint `name` (named at `elem` in the plugin).
fn wheel(ctx: &Ctx, tree: &Tree, elem: Node, name: &str) -> Result<Wheel, RobotError> {
    let Some(&(joint, jnode)) = tree.joints.get(name) else {
        return Err(ctx.at(elem, Problem::NoSuchJoint(name.to_owned())));
    };
    if joint.joint_type != urdf_rs::JointType::Continuous {
        return Err(ctx.at(
            jnode,
            Problem::Unsupported(format!(
                "a driven wheel on a {:?} joint: it must be type=\"continuous\"",
                joint.joint_type
            )),
        ));
    }
    let frame = tree
        .fixed_frame_of(ctx, &joint.parent.link, jnode)?
        .then(&joint_frame(joint));

    // The wheel must roll about base_link's y axis.
    let a = *joint.axis.xyz;
    let norm = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let axis = frame.rotate([a[0] / norm, a[1] / norm, a[2] / norm]);
    if !(norm.is_finite() && norm > 0.0) || axis[1].abs() < MAX_MOUNT_TILT_RAD.cos() {
        let at = ctx.child(jnode, "axis")?.unwrap_or(jnode);
        return Err(ctx.at(
            at,
            Problem::Inconsistent(format!(
                "a wheel must turn about y: this axis is ({:.3}, {:.3}, {:.3}) in base_link (a missing <axis> means 1 0 0)",
                axis[0], axis[1], axis[2]
            )),
        ));
    }

    let limit = joint.limit.velocity;
    if !(limit.is_finite() && limit > 0.0) {
        let at = ctx.child(jnode, "limit")?;
        let Some(at) = at else {
            return Err(ctx.missing_below(jnode, "<limit velocity>"));
        };
        return Err(ctx.out_of_range(
            at,
            "> 0 rad/s (the wheel speed limit, <limit velocity>)",
            limit,
        ));
    }

    let link_name = joint.child.link.as_str();
    let Some(&(link, lnode)) = tree.links.get(link_name) else {
        return Err(ctx.at(jnode, Problem::NoSuchLink(link_name.to_owned())));
    };
    let cylinder = |kind: &str, geoms: Vec<&urdf_rs::Geometry>| {
        let nodes: Vec<Node> = lnode.children().filter(|n| n.has_tag_name(kind)).collect();
        geoms.into_iter().zip(nodes).find_map(|(g, n)| match g {
            urdf_rs::Geometry::Cylinder { radius, .. } => Some((*radius, n)),
            _ => None,
        })
    };
    let found = cylinder(
        "collision",
        link.collision.iter().map(|c| &c.geometry).collect(),
    )
    .or_else(|| cylinder("visual", link.visual.iter().map(|v| &v.geometry).collect()));
    let Some((radius, node)) = found else {
        return Err(ctx.missing_below(lnode, "<collision><geometry><cylinder>"));
    };
    if !(radius.is_finite() && radius > 0.0) {
        let at = node
            .descendants()
            .find(|n| n.has_tag_name("cylinder"))
            .unwrap_or(node);
        return Err(ctx.out_of_range(at, "a radius > 0 m", radius));
    }
    Ok(Wheel {
        y_m: frame.t[1],
        radius_m: radius,
        speed_limit_radps: limit,
    })
}

// ----------------------------------------------------------------- sensors

/// Every `<gazebo reference=…>` must name a link (Gazebo would drop the block).
fn check_gazebo_references(ctx: &Ctx, tree: &Tree) -> Result<(), RobotError> {
    for g in tree.root.children().filter(|g| g.has_tag_name("gazebo")) {
        if let Some(r) = g.attribute("reference")
            && tree.link_node(r).is_none()
            && !tree.joints.contains_key(r)
        {
            return Err(ctx.at(g, Problem::NoSuchLink(r.to_owned())));
        }
    }
    Ok(())
}

type Sensors = (Option<LaserSpec>, Option<CameraSpec>);

fn sensors(ctx: &Ctx, tree: &Tree) -> Result<Sensors, RobotError> {
    let mut laser: Option<(LaserSpec, Node)> = None;
    let mut camera: Option<(CameraSpec, Node)> = None;
    for g in tree.root.children().filter(|g| g.has_tag_name("gazebo")) {
        for s in g
            .children()
            .filter(|s| s.is_element() && s.has_tag_name("sensor"))
        {
            let kind = s.attribute("type").unwrap_or("");
            let data = match kind {
                "ray" | "gpu_ray" => "ray",
                "lidar" | "gpu_lidar" => "lidar",
                "camera" => "camera",
                _ => continue,
            };
            if data == "camera" && detection_block(ctx, s)?.is_none() {
                continue; // an ordinary camera, not the leader detector
            }
            let Some(link) = g.attribute("reference") else {
                return Err(ctx.at(
                    s,
                    Problem::Inconsistent(
                        "a sensor must sit in <gazebo reference=\"LINK\">, naming the link it is mounted on".into(),
                    ),
                ));
            };
            if tree.link_node(link).is_none() {
                return Err(ctx.at(g, Problem::NoSuchLink(link.to_owned())));
            }
            let mount = tree.fixed_frame_of(ctx, link, g)?;
            if data == "camera" {
                if let Some((_, first)) = camera {
                    return Err(second_sensor(ctx, s, first, "leader-detection camera"));
                }
                camera = Some((camera_spec(ctx, s, mount)?, s));
            } else {
                if let Some((_, first)) = laser {
                    return Err(second_sensor(ctx, s, first, "laser"));
                }
                laser = Some((laser_spec(ctx, s, data, mount)?, s));
            }
        }
    }
    Ok((laser.map(|(l, _)| l), camera.map(|(c, _)| c)))
}

fn second_sensor(ctx: &Ctx, s: Node, first: Node, what: &str) -> RobotError {
    ctx.at(
        s,
        Problem::Unsupported(format!(
            "a second {what} (the first is on line {}): the simulator models one",
            ctx.line(first)
        )),
    )
}

/// `<pose>x y z roll pitch yaw</pose>` below `parent`, identity if absent.
fn pose_child(ctx: &Ctx, parent: Node) -> Result<Frame, RobotError> {
    let Some(node) = ctx.child(parent, "pose")? else {
        return Ok(Frame::IDENTITY);
    };
    if node.attribute("relative_to").is_some() {
        return Err(ctx.at(node, Problem::Unsupported("<pose relative_to=…>".into())));
    }
    let text = node.text().unwrap_or("").trim();
    let values: Vec<f64> = text
        .split_whitespace()
        .map(str::parse::<f64>)
        .collect::<Result<_, _>>()
        .map_err(|_| ctx.at(node, Problem::NotANumber(text.to_owned())))?;
    let [x, y, z, roll, pitch, yaw] = values[..] else {
        return Err(ctx.at(
            node,
            Problem::Unsupported(format!(
                "{} values, expected x y z roll pitch yaw",
                values.len()
            )),
        ));
    };
    if let Some(v) = values.iter().find(|v| !v.is_finite()) {
        return Err(ctx.at(node, Problem::NotFinite(*v)));
    }
    Ok(Frame::from_xyz_rpy([x, y, z], [roll, pitch, yaw]))
}

/// The sensor's pose in base_link as (x, y, yaw), refusing a tilted mount.
fn level_mount(ctx: &Ctx, sensor: Node, frame: Frame) -> Result<Pose2, RobotError> {
    let tilt = frame.tilt_rad();
    if tilt > MAX_MOUNT_TILT_RAD {
        return Err(ctx.at(
            sensor,
            Problem::NotLevel {
                tilt_deg: tilt.to_degrees(),
                max_deg: MAX_MOUNT_TILT_RAD.to_degrees(),
            },
        ));
    }
    Ok(Pose2::new(frame.t[0], frame.t[1], frame.yaw()))
}

fn update_rate(ctx: &Ctx, sensor: Node) -> Result<f64, RobotError> {
    ctx.positive(
        sensor,
        "update_rate",
        "Hz (0 means \"every step\" in Gazebo; give the sensor's rate)",
    )
}

fn laser_spec(ctx: &Ctx, s: Node, data: &str, link: Frame) -> Result<LaserSpec, RobotError> {
    let mount = level_mount(ctx, s, link.then(&pose_child(ctx, s)?))?;
    let rate_hz = update_rate(ctx, s)?;
    let ray = ctx.required(s, data)?;
    let scan = ctx.required(ray, "scan")?;
    let h = ctx.required(scan, "horizontal")?;

    let (samples_node, samples) = ctx.required_number(h, "samples")?;
    let max = LaserScan::MAX_BEAMS;
    if samples.fract() != 0.0 || samples < 1.0 || samples > max as f64 {
        return Err(ctx.out_of_range(
            samples_node,
            format!("a whole number from 1 to {max} (LaserScan::MAX_BEAMS)"),
            samples,
        ));
    }
    if let Some(res) = ctx.child(h, "resolution")? {
        let v = ctx.number(res)?;
        if v != 1.0 {
            return Err(ctx.at(
                res,
                Problem::Unsupported(format!(
                    "resolution {v}: only 1 (one range per sample) is modelled"
                )),
            ));
        }
    }
    let (min_node, angle_min) = ctx.required_number(h, "min_angle")?;
    let (max_node, angle_max) = ctx.required_number(h, "max_angle")?;
    if angle_min >= angle_max {
        return Err(ctx.out_of_range(min_node, format!("< max_angle ({angle_max})"), angle_min));
    }
    if angle_max - angle_min > TAU {
        return Err(ctx.out_of_range(
            max_node,
            format!(
                "at most min_angle + 2π = {} (a field of view in (0, 2π])",
                angle_min + TAU
            ),
            angle_max,
        ));
    }
    if let Some(v) = ctx.child(scan, "vertical")?
        && let Some(n) = ctx.child(v, "samples")?
    {
        let k = ctx.number(n)?;
        if k != 1.0 {
            return Err(ctx.at(
                n,
                Problem::Unsupported(format!("{k} vertical samples: the laser is planar")),
            ));
        }
    }

    let range = ctx.required(ray, "range")?;
    let (rmin_node, range_min) = ctx.required_number(range, "min")?;
    let (rmax_node, range_max) = ctx.required_number(range, "max")?;
    if range_max <= 0.0 {
        return Err(ctx.out_of_range(rmax_node, "> 0 m", range_max));
    }
    if !(range_min > 0.0 && range_min < range_max) {
        return Err(ctx.out_of_range(rmin_node, format!("> 0 and < max ({range_max})"), range_min));
    }

    let range_noise_stddev_m = match ctx.child(ray, "noise")? {
        None => 0.0,
        Some(noise) => gaussian_noise(ctx, noise)?,
    };
    Ok(LaserSpec {
        mount,
        beams: samples as usize,
        angle_min_rad: angle_min,
        angle_max_rad: angle_max,
        range_min_m: range_min,
        range_max_m: range_max,
        rate_hz,
        range_noise_stddev_m,
    })
}

/// SDFormat `<noise>`: zero-mean Gaussian is what the simulator models.
fn gaussian_noise(ctx: &Ctx, noise: Node) -> Result<f64, RobotError> {
    if let Some(t) = ctx.child(noise, "type")? {
        let kind = t.text().unwrap_or("").trim();
        if kind != "gaussian" {
            return Err(ctx.at(
                t,
                Problem::Unsupported(format!("noise type {kind:?}: only \"gaussian\"")),
            ));
        }
    }
    if let Some(m) = ctx.child(noise, "mean")? {
        let mean = ctx.number(m)?;
        if mean != 0.0 {
            return Err(ctx.at(
                m,
                Problem::Unsupported(format!("mean {mean}: a range bias is not modelled")),
            ));
        }
    }
    match ctx.child(noise, "stddev")? {
        Some(sd) => ctx.stddev(sd),
        None => Ok(0.0),
    }
}

/// The `<echelon:detection>` of a camera sensor. A `<detection>` in another (or
/// no) namespace is an error: it is almost certainly a missing prefix.
fn detection_block<'d, 'x>(
    ctx: &Ctx<'d, 'x>,
    s: Node<'d, 'x>,
) -> Result<Option<Node<'d, 'x>>, RobotError> {
    if let Some(stray) = s.children().find(|c| {
        c.is_element()
            && c.tag_name().name() == "detection"
            && c.tag_name().namespace() != Some(ECHELON_NS)
    }) {
        return Err(ctx.at(
            stray,
            Problem::Unsupported(format!(
                "<detection> outside the echelon namespace: write <echelon:detection> with xmlns:echelon=\"{ECHELON_NS}\" on <robot>"
            )),
        ));
    }
    ctx.unique(s, Some(ECHELON_NS), "detection")
}

fn camera_spec(ctx: &Ctx, s: Node, link: Frame) -> Result<CameraSpec, RobotError> {
    let cam = ctx.required(s, "camera")?;
    let frame = link.then(&pose_child(ctx, s)?).then(&pose_child(ctx, cam)?);
    let mount = level_mount(ctx, s, frame)?;
    let rate_hz = update_rate(ctx, s)?;
    let (fov_node, hfov) = ctx.required_number(cam, "horizontal_fov")?;
    if !(hfov > 0.0 && hfov <= TAU) {
        return Err(ctx.out_of_range(fov_node, "in (0, 2π] rad", hfov));
    }

    let Some(det) = detection_block(ctx, s)? else {
        return Err(ctx.missing_below(s, "<echelon:detection>"));
    };
    for c in det.children().filter(Node::is_element) {
        let name = c.tag_name();
        if name.namespace() != Some(ECHELON_NS) || !DETECTION_FIELDS.contains(&name.name()) {
            return Err(ctx.at(
                c,
                Problem::Unsupported(format!(
                    "unknown element: <echelon:detection> holds echelon:{}",
                    DETECTION_FIELDS.join(", echelon:")
                )),
            ));
        }
    }
    let field = |name: &str| -> Result<Node, RobotError> {
        ctx.unique(det, Some(ECHELON_NS), name)?
            .ok_or_else(|| ctx.missing_below(det, &format!("<echelon:{name}>")))
    };
    let min_node = field("range_min")?;
    let max_node = field("range_max")?;
    let range_min = ctx.number(min_node)?;
    let range_max = ctx.number(max_node)?;
    if range_max <= 0.0 {
        return Err(ctx.out_of_range(max_node, "> 0 m", range_max));
    }
    if !(range_min > 0.0 && range_min < range_max) {
        return Err(ctx.out_of_range(
            min_node,
            format!("> 0 and < range_max ({range_max})"),
            range_min,
        ));
    }
    Ok(CameraSpec {
        mount,
        range_min_m: range_min,
        range_max_m: range_max,
        hfov_rad: hfov,
        rate_hz,
        range_noise_stddev_m: ctx.stddev(field("range_stddev")?)?,
        bearing_noise_stddev_rad: ctx.stddev(field("bearing_stddev")?)?,
        heading_noise_stddev_rad: ctx.stddev(field("heading_stddev")?)?,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use std::process::Command;

    /// The shipped description, as text (so a test can edit it).
    const SHIPPED: &str = include_str!("../../../robots/p3at.urdf");

    fn shipped_path() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots/p3at.urdf")
    }

    /// The name errors should carry.
    fn msg_path() -> &'static Path {
        Path::new("robots/p3at.urdf")
    }

    /// The shipped text with `from` (which must occur exactly once) replaced.
    fn edit(from: &str, to: &str) -> String {
        assert_eq!(
            SHIPPED.matches(from).count(),
            1,
            "{from:?} must occur once in the URDF"
        );
        SHIPPED.replacen(from, to, 1)
    }

    /// The shipped text with every `from` (at least one) replaced.
    fn edit_all(from: &str, to: &str) -> String {
        assert!(SHIPPED.contains(from), "{from:?} not in the URDF");
        SHIPPED.replace(from, to)
    }

    /// The shipped text without the part from `start` up to and including `end`.
    fn cut(text: &str, start: &str, end: &str) -> String {
        let a = text
            .find(start)
            .unwrap_or_else(|| panic!("{start:?} not found"));
        let b = a
            + text[a..]
                .find(end)
                .unwrap_or_else(|| panic!("{end:?} not found"))
            + end.len();
        format!("{}{}", &text[..a], &text[b..])
    }

    fn model(xml: &str) -> RobotModel {
        parse_robot(msg_path(), xml).unwrap_or_else(|e| panic!("{e}"))
    }

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} != {b} (tol {tol})");
    }

    fn pose_close(p: Pose2, x: f64, y: f64, theta: f64) {
        assert!(
            (p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9 && (p.theta - theta).abs() < 1e-9,
            "{p:?} != ({x}, {y}, {theta})"
        );
    }

    /// 1-based line of the only occurrence of `needle` in the shipped file.
    fn line_of(needle: &str) -> u32 {
        assert_eq!(SHIPPED.matches(needle).count(), 1, "{needle:?}");
        let at = SHIPPED.find(needle).unwrap();
        SHIPPED[..at].matches('\n').count() as u32 + 1
    }

    #[test]
    fn shipped_p3at_has_the_numbers_written_in_it() {
        let m = load_robot(&shipped_path()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(m, model(SHIPPED));
        assert_eq!(m.name, "p3at");
        // Wheels: cylinder r = 0.111; joints at y = ±0.197.
        close(m.wheel_radius_m, 0.111, 1e-12);
        close(m.drive.track_m, 0.394, 1e-12);
        // Footprint: the 0.626 × 0.505 collision box centred on the axles.
        assert_eq!(
            m.footprint,
            Footprint {
                length_m: 0.626,
                width_m: 0.505,
                center_x_m: 0.0
            }
        );
        // Limits from the DiffDrive plugin.
        assert_eq!(m.limits, VelocityLimits::new(-1.2, 1.2, 5.235988).unwrap());
        close(m.limits.omega_max_radps, 300f64.to_radians(), 1e-6);

        let l = m.laser.expect("laser");
        assert_eq!(l.beams, 1081);
        assert_eq!(l.angle_min_rad, -2.35619449);
        assert_eq!(l.angle_max_rad, 2.35619449);
        close(l.angle_max_rad, 135f64.to_radians(), 1e-8);
        close(l.angle_increment_rad(), 0.25f64.to_radians(), 1e-10);
        assert_eq!((l.range_min_m, l.range_max_m), (0.023, 30.0));
        assert_eq!(l.rate_hz, 40.0);
        assert_eq!(l.range_noise_stddev_m, 0.01);
        // top_plate (0.003, 0, 0.274) ∘ laser_joint (0.127, 0, 0.046).
        pose_close(l.mount, 0.13, 0.0, 0.0);

        let c = m.camera.expect("camera");
        assert_eq!(c.hfov_rad, 1.48353);
        close(c.hfov_rad, 85f64.to_radians(), 1e-5);
        assert_eq!((c.range_min_m, c.range_max_m), (0.5, 6.0));
        assert_eq!(c.rate_hz, 30.0);
        assert_eq!(c.range_noise_stddev_m, 0.05);
        assert_eq!(c.bearing_noise_stddev_rad, 0.0087266);
        assert_eq!(c.heading_noise_stddev_rad, 0.0087266);
        close(c.bearing_noise_stddev_rad, 0.5f64.to_radians(), 1e-6);
        // top_plate (0.003, 0, 0.274) ∘ camera_joint (0.047, 0, 0.176).
        pose_close(c.mount, 0.05, 0.0, 0.0);
    }

    #[test]
    fn the_footprint_radius_is_the_farthest_corner_from_the_base_origin() {
        // The shipped box: 0.626 x 0.505 m centred on the axles, √(0.313² + 0.2525²).
        let shipped = model(SHIPPED).footprint.circumscribed_radius_m();
        close(shipped, 0.402_150, 1e-6);
        // A box 0.8 x 0.6 m whose centre is 0.1 m ahead of the base origin: the
        // front corners are farthest, at √(0.5² + 0.3²).
        let ahead = edit(
            "<collision>\n      <origin xyz=\"0 0 0.16\" rpy=\"0 0 0\"/>\n      <geometry><box size=\"0.626 0.505 0.22\"/>",
            "<collision>\n      <origin xyz=\"0.1 0 0.16\" rpy=\"0 0 0\"/>\n      <geometry><box size=\"0.8 0.6 0.22\"/>",
        );
        close(
            model(&ahead).footprint.circumscribed_radius_m(),
            0.5f64.hypot(0.3),
            1e-12,
        );
        // Behind the origin reaches as far as ahead of it.
        let behind = ahead.replace("xyz=\"0.1 0 0.16\"", "xyz=\"-0.1 0 0.16\"");
        close(
            model(&behind).footprint.circumscribed_radius_m(),
            0.5f64.hypot(0.3),
            1e-12,
        );
    }

    #[test]
    fn limits_are_within_what_the_wheels_allow() {
        // The file's own consistency, spelled out: <limit velocity> × r ≥ v_max
        // and 2 v_wheel / track ≥ ω_max.
        let m = model(SHIPPED);
        let v_wheel = 10.811 * m.wheel_radius_m;
        assert!(v_wheel >= m.limits.v_max_mps && v_wheel >= -m.limits.v_min_mps);
        assert!(2.0 * v_wheel / m.drive.track_m >= m.limits.omega_max_radps);
    }

    #[test]
    fn mounts_compose_the_joint_chain_and_sensor_pose() {
        // A yaw on the top plate turns both sensors' offsets and headings.
        let m = model(&edit(
            r#"<origin xyz="0.003 0 0.274" rpy="0 0 0"/>"#,
            r#"<origin xyz="0.003 0 0.274" rpy="0 0 0.3"/>"#,
        ));
        let (s, c) = 0.3f64.sin_cos();
        pose_close(m.laser.unwrap().mount, 0.003 + 0.127 * c, 0.127 * s, 0.3);
        pose_close(m.camera.unwrap().mount, 0.003 + 0.047 * c, 0.047 * s, 0.3);
        // The sensor's own <pose> comes after the link.
        let m = model(&edit(
            "<sensor type=\"ray\" name=\"hokuyo\">\n      <pose>0 0 0 0 0 0</pose>",
            "<sensor type=\"ray\" name=\"hokuyo\">\n      <pose>0.01 0.02 0.5 0 0 0.5</pose>",
        ));
        pose_close(m.laser.unwrap().mount, 0.14, 0.02, 0.5);
        // A slight tilt (1.7°) is accepted and does not move the 2-D mount.
        let m = model(&edit(
            r#"<origin xyz="0.127 0 0.046" rpy="0 0 0"/>"#,
            r#"<origin xyz="0.127 0 0.046" rpy="0 0.03 0"/>"#,
        ));
        pose_close(m.laser.unwrap().mount, 0.13, 0.0, 0.0);
        // Roll and pitch barely change the heading of a yawed camera.
        let m = model(&edit(
            r#"<origin xyz="0.047 0 0.176" rpy="0 0 0"/>"#,
            r#"<origin xyz="0.047 0 0.176" rpy="0.02 0.02 1.0"/>"#,
        ));
        close(m.camera.unwrap().mount.theta, 1.0, 1e-3);
    }

    #[test]
    fn sensors_are_optional() {
        let bare = cut(SHIPPED, "<gazebo reference=\"laser\">", "</gazebo>");
        let bare = cut(&bare, "<gazebo reference=\"camera\">", "</gazebo>");
        let m = model(&bare);
        assert_eq!((m.laser, m.camera), (None, None));
        // A camera without <echelon:detection> is not the leader detector.
        let plain = cut(SHIPPED, "<echelon:detection>\n", "</echelon:detection>");
        let m = model(&plain);
        assert!(m.camera.is_none() && m.laser.is_some());
    }

    #[test]
    fn errors_carry_file_line_and_element() {
        let e = parse_robot(msg_path(), &edit("<min>0.023</min>", "<min>-1</min>")).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "robots/p3at.urdf:{}: <gazebo reference=\"laser\"> <sensor name=\"hokuyo\"> <ray><range><min>: must be > 0 and < max (30), got -1",
                line_of("<min>0.023</min>")
            )
        );
        match e {
            RobotError::Invalid { line, problem, .. } => {
                assert_eq!(line, Some(line_of("<min>0.023</min>")));
                assert!(matches!(problem, Problem::OutOfRange { got, .. } if got == -1.0));
            }
            other => panic!("{other:?}"),
        }
        let e = load_robot(Path::new("/nonexistent/robot.urdf")).unwrap_err();
        assert!(matches!(e, RobotError::Io { .. }));
        assert!(
            e.to_string()
                .starts_with("/nonexistent/robot.urdf: cannot read"),
            "{e}"
        );
    }

    /// Collects the failures of [`Rejections::check`], so one run reports them all.
    #[derive(Default)]
    struct Rejections(Vec<String>);

    impl Rejections {
        /// `xml` must be rejected with a message naming the file and containing `want`.
        fn check(&mut self, what: &str, xml: &str, want: &str) {
            match parse_robot(msg_path(), xml) {
                Ok(_) => self.0.push(format!("{what}: accepted")),
                Err(e) => {
                    let msg = e.to_string();
                    eprintln!("{what}: {msg}");
                    if !msg.starts_with("robots/p3at.urdf") || !msg.contains(want) {
                        self.0
                            .push(format!("{what}:\n   got  {msg}\n   want {want}"));
                    }
                }
            }
        }
    }

    #[test]
    fn broken_structure_is_rejected_naming_the_element() {
        let mut r = Rejections::default();
        r.check(
            "unclosed",
            &SHIPPED.replace("</robot>", ""),
            ": malformed XML: ",
        );
        r.check(
            "undeclared namespace",
            &edit(r#" xmlns:echelon="urn:echelon:urdf:1""#, ""),
            "malformed XML: an unknown namespace prefix 'echelon'",
        );
        r.check(
            "joint without child",
            &edit(r#"<child link="camera"/>"#, ""),
            "robots/p3at.urdf: invalid links or joints: ",
        );
        r.check(
            "no base_link",
            &edit_all("base_link", "chassis"),
            r#"<robot name="p3at"> <link name="base_link">: missing"#,
        );
        r.check(
            "duplicate link",
            &edit(
                r#"<link name="top_plate"/>"#,
                r#"<link name="top_plate"/><link name="top_plate"/>"#,
            ),
            r#"<link name="top_plate">: appears more than once"#,
        );
        let laser_parent = "<parent link=\"top_plate\"/>\n    <child link=\"laser\"/>";
        r.check(
            "joint parent does not exist",
            &edit(
                laser_parent,
                "<parent link=\"nowhere\"/><child link=\"laser\"/>",
            ),
            r#"<joint name="laser_joint"> <parent>: link "nowhere" does not exist"#,
        );
        let base_collision = "<collision>\n      <origin xyz=\"0 0 0.16\" rpy=\"0 0 0\"/>\n      \
                              <geometry><box size=\"0.626 0.505 0.22\"/>";
        r.check(
            "no collision box on base_link",
            &edit(
                base_collision,
                "<collision><geometry><cylinder radius=\"0.3\" length=\"0.2\"/>",
            ),
            r#"<link name="base_link"> <collision><geometry><box>: missing"#,
        );
        r.check(
            "negative footprint",
            &edit(base_collision, &base_collision.replace("0.626", "-0.626")),
            r#"<link name="base_link"> <collision><geometry><box>: must be a size with three finite values > 0 m, got -0.626"#,
        );
        r.check(
            "rotated footprint",
            &edit(
                base_collision,
                &base_collision.replace("rpy=\"0 0 0\"", "rpy=\"0 0 0.5\""),
            ),
            r#"<link name="base_link"> <collision>: not supported: a rotated footprint box"#,
        );
        r.check(
            "footprint off-centre",
            &edit(base_collision, &base_collision.replace("xyz=\"0 0 0.16\"", "xyz=\"0 0.1 0.16\"")),
            r#"<link name="base_link"> <collision>: not supported: a footprint box off-centre in y"#,
        );

        // Sensor mounts.
        r.check(
            "sensor on a missing link",
            &edit(
                r#"<gazebo reference="laser">"#,
                r#"<gazebo reference="lidar">"#,
            ),
            r#"<gazebo reference="lidar">: link "lidar" does not exist"#,
        );
        r.check(
            "sensor without a link",
            &edit(r#"<gazebo reference="laser">"#, "<gazebo>"),
            r#"<gazebo> <sensor name="hokuyo">: a sensor must sit in <gazebo reference="LINK">"#,
        );
        let to_mast = "<parent link=\"mast\"/>\n    <child link=\"laser\"/>";
        r.check(
            "laser chain ends in an orphan",
            &edit(laser_parent, to_mast)
                .replace(r#"<link name="top_plate"/>"#, r#"<link name="top_plate"/><link name="mast"/>"#),
            r#"<gazebo reference="laser">: the joint chain from link "laser" does not reach base_link: it ends at link "mast""#,
        );
        r.check(
            "laser chain in a loop",
            &edit(
                laser_parent,
                &format!(
                    "{to_mast}</joint><link name=\"mast\"/><joint name=\"loop\" type=\"fixed\">\
                     <parent link=\"laser\"/><child link=\"mast\"/>"
                ),
            ),
            r#"<gazebo reference="laser">: the joint chain from link "laser" does not reach base_link: the joints form a loop"#,
        );
        let hokuyo = r#"<gazebo reference="laser"> <sensor name="hokuyo">"#;
        r.check(
            "tilted laser",
            &edit(
                r#"xyz="0.127 0 0.046" rpy="0 0 0""#,
                r#"xyz="0.127 0 0.046" rpy="0 0.1 0""#,
            ),
            &format!("{hokuyo}: mount is 5.7° from level (at most 3.0°)"),
        );
        r.check(
            "tilted through the chain",
            &edit(
                r#"xyz="0.003 0 0.274" rpy="0 0 0""#,
                r#"xyz="0.003 0 0.274" rpy="0.1 0 0""#,
            ),
            &format!("{hokuyo}: mount is 5.7° from level"),
        );
        r.check(
            "camera on a moving joint",
            &edit(
                r#"<joint name="camera_joint" type="fixed">"#,
                r#"<joint name="camera_joint" type="continuous">"#,
            ),
            r#"<joint name="camera_joint">: not supported: a Continuous joint between base_link and link "camera""#,
        );
        assert!(r.0.is_empty(), "{}", r.0.join("\n"));
    }

    #[test]
    fn broken_drive_is_rejected_naming_the_element() {
        let mut r = Rejections::default();
        let plugin = r#"<gazebo> <plugin name="gz::sim::systems::DiffDrive"> "#;
        r.check(
            "no drive plugin",
            &edit_all("DiffDrive", "Ackermann").replace("diff-drive-system", "ackermann-system"),
            r#"<robot name="p3at"> <gazebo><plugin name="gz::sim::systems::DiffDrive">: missing"#,
        );
        r.check(
            "no left wheels",
            &edit_all("<left_joint>", "<!-- <left_joint>")
                .replace("</left_joint>", "</left_joint> -->"),
            &format!("{plugin}<left_joint>: missing"),
        );
        let front_left = "<left_joint>front_left_wheel_joint</left_joint>";
        r.check(
            "wheel joint does not exist",
            &edit(front_left, "<left_joint>front_left_wheel</left_joint>"),
            &format!("{plugin}<left_joint>: joint \"front_left_wheel\" does not exist"),
        );
        r.check(
            "wheel listed twice",
            &edit("<left_joint>back_left_wheel_joint</left_joint>", front_left),
            &format!("{plugin}<left_joint>: appears more than once"),
        );
        let wheel = r#"<link name="p3at_front_left_wheel"> <collision><geometry><cylinder>"#;
        r.check(
            "wheel without cylinder",
            &edit_all(
                r#"<cylinder radius="0.111" length="0.075"/>"#,
                r#"<sphere radius="0.111"/>"#,
            ),
            &format!("{wheel}: missing"),
        );
        r.check(
            "negative wheel radius",
            &edit_all(r#"radius="0.111""#, r#"radius="-0.111""#),
            &format!("{wheel}: must be a radius > 0 m, got -0.111"),
        );
        r.check(
            "left wheel on the right",
            &edit(r#"xyz="0.135 0.197 0.111""#, r#"xyz="0.135 -0.197 0.111""#),
            &format!("{plugin}<left_joint>: a left wheel must be at y > 0"),
        );
        let fl_joint = r#"<joint name="front_left_wheel_joint""#;
        r.check(
            "wheel on a fixed joint",
            &edit(&format!("{fl_joint} type=\"continuous\">"), &format!("{fl_joint} type=\"fixed\">")),
            r#"<joint name="front_left_wheel_joint">: not supported: a driven wheel on a Fixed joint"#,
        );
        r.check(
            "wheel axis along x",
            &edit_all(r#"<axis xyz="0 1 0"/>"#, r#"<axis xyz="1 0 0"/>"#),
            r#"<joint name="front_left_wheel_joint"> <axis>: a wheel must turn about y"#,
        );
        r.check(
            "no wheel speed limit",
            &edit_all(r#"velocity="10.811""#, r#"velocity="0""#),
            r#"<joint name="front_left_wheel_joint"> <limit>: must be > 0 rad/s"#,
        );
        r.check(
            "different wheel radii",
            &edit(
                r#"<link name="p3at_back_right_wheel">"#,
                r#"<link name="p3at_back_right_wheel"><collision><geometry><cylinder radius="0.12" length="0.075"/></geometry></collision>"#,
            ),
            &format!("{}: the driven wheels' radii differ", plugin.trim_end()),
        );
        r.check(
            "wheel_separation disagrees",
            &edit("<wheel_separation>0.394<", "<wheel_separation>0.4<"),
            &format!("{plugin}<wheel_separation>: 0.4 m differs from the wheels' 0.3940 m"),
        );
        r.check(
            "v_max faster than the wheels",
            &edit("<max_linear_velocity>1.2<", "<max_linear_velocity>2.0<"),
            &format!("{plugin}<max_linear_velocity>: 2 m/s is faster than the wheels allow"),
        );
        r.check(
            "omega_max faster than the wheels",
            &edit_all("5.235988", "7"),
            &format!("{plugin}<max_angular_velocity>: 7 rad/s is faster than the wheels allow"),
        );
        r.check(
            "v_min positive",
            &edit("<min_linear_velocity>-1.2<", "<min_linear_velocity>0.5<"),
            &format!("{plugin}<min_linear_velocity>: must be ≤ 0 m/s"),
        );
        r.check(
            "asymmetric omega",
            &edit(
                "<min_angular_velocity>-5.235988<",
                "<min_angular_velocity>-1<",
            ),
            &format!("{plugin}<min_angular_velocity>: must be −max_angular_velocity"),
        );
        r.check(
            "missing limit",
            &edit("<max_angular_velocity>5.235988</max_angular_velocity>", ""),
            &format!("{plugin}<max_angular_velocity>: missing"),
        );
        assert!(r.0.is_empty(), "{}", r.0.join("\n"));
    }

    #[test]
    fn broken_laser_is_rejected_naming_the_element() {
        let mut r = Rejections::default();
        let h = r#"<gazebo reference="laser"> <sensor name="hokuyo"> <ray><scan><horizontal>"#;
        let samples = "<samples>1081</samples>";
        let beams = "must be a whole number from 1 to 1440 (LaserScan::MAX_BEAMS)";
        r.check(
            "zero beams",
            &edit(samples, "<samples>0</samples>"),
            &format!("{h}<samples>: {beams}, got 0"),
        );
        r.check(
            "too many beams",
            &edit(samples, "<samples>1441</samples>"),
            &format!("{h}<samples>: {beams}, got 1441"),
        );
        r.check(
            "fractional beams",
            &edit(samples, "<samples>80.5</samples>"),
            &format!("{h}<samples>: {beams}, got 80.5"),
        );
        r.check(
            "beams NaN",
            &edit(samples, "<samples>many</samples>"),
            &format!("{h}<samples>: not a number: \"many\""),
        );
        r.check(
            "min angle above max",
            &edit("<min_angle>-2.35619449<", "<min_angle>2.4<"),
            &format!("{h}<min_angle>: must be < max_angle (2.35619449), got 2.4"),
        );
        r.check(
            "fov above 2π",
            &edit("<min_angle>-2.35619449<", "<min_angle>-3.5<")
                .replace("<max_angle>2.35619449<", "<max_angle>3.5<"),
            &format!("{h}<max_angle>: must be at most min_angle + 2π"),
        );
        r.check(
            "interpolated beams",
            &edit("<resolution>1</resolution>", "<resolution>2</resolution>"),
            &format!("{h}<resolution>: not supported: resolution 2"),
        );
        let s = r#"<gazebo reference="laser"> <sensor name="hokuyo"> "#;
        let min = "<min>0.023</min>";
        r.check(
            "range min above max",
            &edit(min, "<min>31</min>"),
            &format!("{s}<ray><range><min>: must be > 0 and < max (30), got 31"),
        );
        r.check(
            "range min 0",
            &edit(min, "<min>0</min>"),
            &format!("{s}<ray><range><min>: must be > 0 and < max (30), got 0"),
        );
        r.check(
            "range missing",
            &edit(min, ""),
            &format!("{s}<ray><range><min>: missing"),
        );
        r.check(
            "range max NaN",
            &edit("<max>30.0</max>", "<max>NaN</max>"),
            &format!("{s}<ray><range><max>: must be finite, got NaN"),
        );
        r.check(
            "range max inf",
            &edit("<max>30.0</max>", "<max>inf</max>"),
            &format!("{s}<ray><range><max>: must be finite, got inf"),
        );
        r.check(
            "laser rate 0",
            &edit("<update_rate>40<", "<update_rate>0<"),
            &format!("{s}<update_rate>: must be > 0 Hz"),
        );
        r.check(
            "negative laser noise",
            &edit("<stddev>0.01</stddev>", "<stddev>-0.01</stddev>"),
            &format!("{s}<ray><noise><stddev>: must be ≥ 0, got -0.01"),
        );
        r.check(
            "laser noise bias",
            &edit("<mean>0.0</mean>", "<mean>0.1</mean>"),
            &format!("{s}<ray><noise><mean>: not supported: mean 0.1"),
        );
        r.check(
            "bad sensor pose",
            &edit(
                "<pose>0 0 0 0 0 0</pose>\n      <always_on>true</always_on>\n      <visualize>",
                "<pose>0 0 0 0 0</pose><visualize>",
            ),
            &format!("{s}<pose>: not supported: 5 values"),
        );
        let block = &SHIPPED[SHIPPED.find(r#"<gazebo reference="laser">"#).unwrap()..];
        let block = &block[..block.find("</gazebo>").unwrap() + "</gazebo>".len()];
        r.check(
            "second laser",
            &edit(block, &format!("{block}\n{}", block.replace("hokuyo", "hokuyo2"))),
            r#"<gazebo reference="laser"> <sensor name="hokuyo2">: not supported: a second laser (the first is on line"#,
        );
        assert!(r.0.is_empty(), "{}", r.0.join("\n"));
    }

    #[test]
    fn broken_camera_is_rejected_naming_the_element() {
        let mut r = Rejections::default();
        let s = r#"<gazebo reference="camera"> <sensor name="zed"> "#;
        let fov = "<horizontal_fov>1.48353</horizontal_fov>";
        let at_fov =
            format!("{s}<camera name=\"zed_left\"> <horizontal_fov>: must be in (0, 2π] rad");
        r.check(
            "hfov 0",
            &edit(fov, "<horizontal_fov>0</horizontal_fov>"),
            &format!("{at_fov}, got 0"),
        );
        r.check(
            "hfov 7",
            &edit(fov, "<horizontal_fov>7</horizontal_fov>"),
            &format!("{at_fov}, got 7"),
        );
        r.check(
            "camera rate",
            &edit("<update_rate>30<", "<update_rate>-30<"),
            &format!("{s}<update_rate>: must be > 0 Hz"),
        );
        let d = format!("{s}<echelon:detection>");
        let range_min = "<echelon:range_min>0.5</echelon:range_min>";
        let want_min = format!("{d}<echelon:range_min>: must be > 0 and < range_max (6)");
        r.check(
            "range_min 0",
            &edit(range_min, "<echelon:range_min>0</echelon:range_min>"),
            &format!("{want_min}, got 0"),
        );
        r.check(
            "range_min > max",
            &edit(range_min, "<echelon:range_min>7</echelon:range_min>"),
            &format!("{want_min}, got 7"),
        );
        r.check(
            "negative bearing noise",
            &edit(
                "<echelon:bearing_stddev>0.0087266<",
                "<echelon:bearing_stddev>-0.1<",
            ),
            &format!("{d}<echelon:bearing_stddev>: must be ≥ 0, got -0.1"),
        );
        r.check(
            "missing heading noise",
            &edit(
                "<echelon:heading_stddev>0.0087266</echelon:heading_stddev>",
                "",
            ),
            &format!("{d}<echelon:heading_stddev>: missing"),
        );
        r.check(
            "unknown detection field",
            &edit(
                "<echelon:range_max>6.0</echelon:range_max>",
                "<echelon:range_max>6.0</echelon:range_max><echelon:fov>1</echelon:fov>",
            ),
            &format!("{d}<echelon:fov>: not supported: unknown element"),
        );
        r.check(
            "detection without namespace",
            &edit("<echelon:detection>\n", "<detection>\n")
                .replace("</echelon:detection>", "</detection>"),
            &format!("{s}<detection>: not supported: <detection> outside the echelon namespace"),
        );
        assert!(r.0.is_empty(), "{}", r.0.join("\n"));
    }

    /// liburdfdom's checker must accept the file (CI installs liburdfdom-tools).
    #[test]
    fn shipped_urdf_passes_check_urdf() {
        let path = shipped_path();
        match Command::new("check_urdf").arg(&path).output() {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                eprintln!(
                    "note: check_urdf not on PATH (apt-get install liburdfdom-tools); skipped"
                );
            }
            Err(e) => panic!("running check_urdf: {e}"),
            Ok(out) => {
                let stdout = String::from_utf8_lossy(&out.stdout);
                let stderr = String::from_utf8_lossy(&out.stderr);
                assert!(
                    out.status.success() && stdout.contains("Successfully Parsed XML"),
                    "check_urdf {}:\n{stdout}\n{stderr}",
                    path.display()
                );
            }
        }
    }
}
