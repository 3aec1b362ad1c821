//! World files: the static obstacles of a scenario (disks, boxes, walls; docs/architecture.md §6).
//!
//! A world is TOML, read in two steps: serde structs with `deny_unknown_fields`
//! (so a typo is an error, not a silently missing obstacle), then validation into
//! the typed [`World`]. Every error names the file, the line and the element
//! (`wall #2 ("north")`), because a world that is wrong by one obstacle still
//! runs and only shows up as a strange result much later.
//!
//! ```toml
//! name = "ch5"
//! bounds = { min = [-6.0, -4.0], max = [24.0, 28.0] }   # optional, for plots
//! [[disk]]
//! name = "d1"              # optional; default "disk #1"
//! center = [4.0, 1.0]
//! radius = 0.4
//! [[box]]
//! center = [2.0, -1.0]
//! size = [0.6, 0.4]        # along its own x, y
//! yaw_deg = 30.0           # default 0
//! [[wall]]
//! from = [0.0, 3.0]
//! to = [10.0, 3.0]
//! thickness = 0.1          # default 0.1
//! ```

use std::collections::HashMap;
use std::ops::Range;
use std::path::Path;

use serde::Deserialize;
use thiserror::Error;
use toml::Spanned;

/// Wall thickness when the file gives none (m).
pub const DEFAULT_WALL_THICKNESS_M: f64 = 0.1;

/// A validated world: obstacles in file order, so that everything derived from
/// it (ray casts, collision reports, plots) is deterministic.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    pub name: String,
    /// The plot area, if the file gives one.
    pub bounds: Option<Bounds>,
    pub obstacles: Vec<Obstacle>,
}

/// An axis-aligned rectangle in `{g}` with `min < max` on both axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

/// One obstacle; `name` is the file's, or `"disk #2"` (kind and 1-based index
/// among that kind) when it gives none. Names are unique within a world.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    pub name: String,
    pub shape: ObstacleShape,
}

/// Obstacle geometry in `{g}`, metres and radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObstacleShape {
    Disk {
        center: [f64; 2],
        radius: f64,
    },
    /// A rectangle `size[0]` long along its own x axis and `size[1]` along its
    /// y axis, rotated by `yaw` about its centre.
    Box {
        center: [f64; 2],
        size: [f64; 2],
        yaw: f64,
    },
    /// A rectangle of `thickness` centred on the segment `from`–`to`, with
    /// flat ends exactly at `from` and `to` (no end caps: two walls that share
    /// an end point close the inner corner and leave a small outer notch).
    Wall {
        from: [f64; 2],
        to: [f64; 2],
        thickness: f64,
    },
}

/// Why a world file was refused.
#[derive(Debug, Error)]
pub enum WorldError {
    /// Not a readable world file: missing, not a regular file (a device, a
    /// FIFO, a directory), too large, not UTF-8 (`interfaces::user_file`).
    #[error("{path}: cannot read the world file: it {}", .error.reason())]
    Read {
        path: String,
        error: interfaces::user_file::UserFileError,
    },
    /// Not TOML, or not the schema: syntax, unknown keys, wrong types,
    /// missing fields.
    #[error("{}: {}{message}", location(.path, *.line), element_prefix(.element.as_deref()))]
    Schema {
        path: String,
        /// 1-based; `None` when the parser could not say where.
        line: Option<usize>,
        /// The element the line belongs to, when it can be told from the text.
        element: Option<String>,
        message: String,
    },
    /// Well-formed, but a value no world can have.
    #[error("{path}:{line}: {element}: {problem}")]
    Invalid {
        path: String,
        line: usize,
        /// `wall #2 ("north")`, `disk #1`, `bounds`, `name`.
        element: String,
        problem: Problem,
    },
}

impl WorldError {
    /// The 1-based line the error points at, if known.
    pub fn line(&self) -> Option<usize> {
        match self {
            WorldError::Read { error, .. } => error.line(),
            WorldError::Schema { line, .. } => *line,
            WorldError::Invalid { line, .. } => Some(*line),
        }
    }
}

/// What is wrong with a well-formed value.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum Problem {
    #[error("{field} must be finite, got {value}")]
    NotFinite { field: String, value: f64 },
    #[error("{field} must be > 0, got {value}")]
    NotPositive { field: String, value: f64 },
    #[error("zero-length wall: from and to are both [{}, {}]", .at[0], .at[1])]
    ZeroLengthWall { at: [f64; 2] },
    #[error("name {name:?} is already used on line {first_line}")]
    DuplicateName { name: String, first_line: usize },
    #[error("{field} must be [x, y] (two numbers), got {len}")]
    NotAPair { field: String, len: usize },
    #[error("name must not be empty")]
    EmptyName,
    #[error("min must be < max on both axes, got min [{}, {}], max [{}, {}]",
        .min[0], .min[1], .max[0], .max[1])]
    EmptyBounds { min: [f64; 2], max: [f64; 2] },
}

fn location(path: &str, line: Option<usize>) -> String {
    match line {
        Some(l) => format!("{path}:{l}"),
        None => path.to_owned(),
    }
}

fn element_prefix(element: Option<&str>) -> String {
    element.map(|e| format!("{e}: ")).unwrap_or_default()
}

/// Reads and validates a world file.
pub fn load_world(path: &Path) -> Result<World, WorldError> {
    let text = interfaces::user_file::read_text(path, interfaces::user_file::MAX_USER_FILE_BYTES)
        .map_err(|error| WorldError::Read {
        path: path.display().to_string(),
        error,
    })?;
    parse_world(path, &text)
}

/// Parses and validates world text; `path_for_messages` only names the file in
/// errors.
pub fn parse_world(path_for_messages: &Path, text: &str) -> Result<World, WorldError> {
    let path = path_for_messages.display().to_string();
    let raw: RawWorld = toml::from_str(text).map_err(|e| {
        let line = e.span().map(|s| line_of(text, s.start));
        WorldError::Schema {
            element: e.span().and_then(|s| element_at(text, s.start)),
            path: path.clone(),
            line,
            message: e.message().trim_end().to_owned(),
        }
    })?;
    Validator { path, text }.world(raw)
}

// ---------------------------------------------------------------------------
// The file as serde sees it.

/// A point or size as written: a list, checked to hold two numbers by the
/// validator (serde's `[f64; 2]` would silently drop a third with toml).
type Pair = Vec<f64>;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorld {
    name: Spanned<String>,
    #[serde(default)]
    bounds: Option<Spanned<RawBounds>>,
    #[serde(default)]
    disk: Vec<Spanned<RawDisk>>,
    #[serde(default, rename = "box")]
    boxes: Vec<Spanned<RawBox>>,
    #[serde(default)]
    wall: Vec<Spanned<RawWall>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBounds {
    min: Spanned<Pair>,
    max: Spanned<Pair>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDisk {
    name: Option<Spanned<String>>,
    center: Spanned<Pair>,
    radius: Spanned<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBox {
    name: Option<Spanned<String>>,
    center: Spanned<Pair>,
    size: Spanned<Pair>,
    yaw_deg: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWall {
    name: Option<Spanned<String>>,
    from: Spanned<Pair>,
    to: Spanned<Pair>,
    thickness: Option<Spanned<f64>>,
}

// ---------------------------------------------------------------------------
// Validation.

struct Validator<'a> {
    path: String,
    text: &'a str,
}

/// An obstacle on its way into the world, with what its messages need.
struct Pending {
    offset: usize,
    label: String,
    name: String,
    /// Where the name is written (or the element starts, for a default name).
    name_offset: usize,
    shape: ObstacleShape,
}

impl Validator<'_> {
    fn line(&self, offset: usize) -> usize {
        line_of(self.text, offset)
    }

    fn invalid(&self, span: Range<usize>, element: &str, problem: Problem) -> WorldError {
        WorldError::Invalid {
            path: self.path.clone(),
            line: self.line(span.start),
            element: element.to_owned(),
            problem,
        }
    }

    fn finite(&self, v: &Spanned<f64>, element: &str, field: &str) -> Result<f64, WorldError> {
        let x = *v.get_ref();
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.invalid(
                v.span(),
                element,
                Problem::NotFinite {
                    field: field.to_owned(),
                    value: x,
                },
            ))
        }
    }

    fn positive(&self, v: &Spanned<f64>, element: &str, field: &str) -> Result<f64, WorldError> {
        let x = self.finite(v, element, field)?;
        if x > 0.0 {
            Ok(x)
        } else {
            Err(self.invalid(
                v.span(),
                element,
                Problem::NotPositive {
                    field: field.to_owned(),
                    value: x,
                },
            ))
        }
    }

    fn point(&self, v: &Spanned<Pair>, element: &str, field: &str) -> Result<[f64; 2], WorldError> {
        let p: [f64; 2] = match v.get_ref().as_slice() {
            &[x, y] => [x, y],
            other => {
                return Err(self.invalid(
                    v.span(),
                    element,
                    Problem::NotAPair {
                        field: field.to_owned(),
                        len: other.len(),
                    },
                ));
            }
        };
        for (i, x) in p.iter().enumerate() {
            if !x.is_finite() {
                return Err(self.invalid(
                    v.span(),
                    element,
                    Problem::NotFinite {
                        field: format!("{field}[{i}]"),
                        value: *x,
                    },
                ));
            }
        }
        Ok(p)
    }

    fn extent(
        &self,
        v: &Spanned<Pair>,
        element: &str,
        field: &str,
    ) -> Result<[f64; 2], WorldError> {
        let p = self.point(v, element, field)?;
        for (i, x) in p.iter().enumerate() {
            if *x <= 0.0 {
                return Err(self.invalid(
                    v.span(),
                    element,
                    Problem::NotPositive {
                        field: format!("{field}[{i}]"),
                        value: *x,
                    },
                ));
            }
        }
        Ok(p)
    }

    /// The element's label for messages and its name (given, or the default).
    fn label(
        &self,
        kind: &str,
        index: usize,
        name: &Option<Spanned<String>>,
        element_offset: usize,
    ) -> Result<(String, String, usize), WorldError> {
        let default = format!("{kind} #{}", index + 1);
        match name {
            None => Ok((default.clone(), default, element_offset)),
            Some(n) => {
                let label = format!("{default} ({:?})", n.get_ref());
                if n.get_ref().trim().is_empty() {
                    return Err(self.invalid(n.span(), &label, Problem::EmptyName));
                }
                Ok((label, n.get_ref().clone(), n.span().start))
            }
        }
    }

    fn world(&self, raw: RawWorld) -> Result<World, WorldError> {
        let name = raw.name.get_ref().clone();
        if name.trim().is_empty() {
            return Err(self.invalid(raw.name.span(), "name", Problem::EmptyName));
        }
        let bounds = match &raw.bounds {
            None => None,
            Some(b) => Some(self.bounds(b)?),
        };

        let mut pending = Vec::with_capacity(raw.disk.len() + raw.boxes.len() + raw.wall.len());
        for (i, d) in raw.disk.iter().enumerate() {
            let (label, name, name_offset) =
                self.label("disk", i, &d.get_ref().name, d.span().start)?;
            let r = d.get_ref();
            let shape = ObstacleShape::Disk {
                center: self.point(&r.center, &label, "center")?,
                radius: self.positive(&r.radius, &label, "radius")?,
            };
            pending.push(Pending {
                offset: d.span().start,
                label,
                name,
                name_offset,
                shape,
            });
        }
        for (i, b) in raw.boxes.iter().enumerate() {
            let (label, name, name_offset) =
                self.label("box", i, &b.get_ref().name, b.span().start)?;
            let r = b.get_ref();
            let yaw_deg = match &r.yaw_deg {
                Some(y) => self.finite(y, &label, "yaw_deg")?,
                None => 0.0,
            };
            let shape = ObstacleShape::Box {
                center: self.point(&r.center, &label, "center")?,
                size: self.extent(&r.size, &label, "size")?,
                yaw: yaw_deg.to_radians(),
            };
            pending.push(Pending {
                offset: b.span().start,
                label,
                name,
                name_offset,
                shape,
            });
        }
        for (i, w) in raw.wall.iter().enumerate() {
            let (label, name, name_offset) =
                self.label("wall", i, &w.get_ref().name, w.span().start)?;
            let r = w.get_ref();
            let from = self.point(&r.from, &label, "from")?;
            let to = self.point(&r.to, &label, "to")?;
            let thickness = match &r.thickness {
                Some(t) => self.positive(t, &label, "thickness")?,
                None => DEFAULT_WALL_THICKNESS_M,
            };
            if from == to {
                return Err(self.invalid(
                    r.to.span(),
                    &label,
                    Problem::ZeroLengthWall { at: from },
                ));
            }
            pending.push(Pending {
                offset: w.span().start,
                label,
                name,
                name_offset,
                shape: ObstacleShape::Wall {
                    from,
                    to,
                    thickness,
                },
            });
        }

        // File order across kinds; serde hands each kind over separately.
        pending.sort_by_key(|p| p.offset);
        let mut first_use: HashMap<&str, usize> = HashMap::with_capacity(pending.len());
        for p in &pending {
            let line = self.line(p.name_offset);
            if let Some(&first_line) = first_use.get(p.name.as_str()) {
                return Err(WorldError::Invalid {
                    path: self.path.clone(),
                    line,
                    element: p.label.clone(),
                    problem: Problem::DuplicateName {
                        name: p.name.clone(),
                        first_line,
                    },
                });
            }
            first_use.insert(p.name.as_str(), line);
        }

        Ok(World {
            name,
            bounds,
            obstacles: pending
                .into_iter()
                .map(|p| Obstacle {
                    name: p.name,
                    shape: p.shape,
                })
                .collect(),
        })
    }

    fn bounds(&self, b: &Spanned<RawBounds>) -> Result<Bounds, WorldError> {
        let r = b.get_ref();
        let min = self.point(&r.min, "bounds", "min")?;
        let max = self.point(&r.max, "bounds", "max")?;
        if min[0] < max[0] && min[1] < max[1] {
            Ok(Bounds { min, max })
        } else {
            Err(self.invalid(b.span(), "bounds", Problem::EmptyBounds { min, max }))
        }
    }
}

/// 1-based line of a byte offset.
fn line_of(text: &str, offset: usize) -> usize {
    let end = offset.min(text.len());
    text.as_bytes()[..end]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// The element a byte offset falls in, told from the `[[kind]]` and `[bounds]`
/// headers before it (for serde's errors, which know only a span). Elements
/// written as inline arrays (`disk = [{ … }]`) are not recognised.
fn element_at(text: &str, offset: usize) -> Option<String> {
    let end = offset.min(text.len());
    let mut counts: HashMap<&str, usize> = HashMap::new();
    let mut current: Option<(&str, usize, usize)> = None; // kind, index, line start
    let mut line_start = 0;
    for line in text.split_inclusive('\n') {
        if line_start > end {
            break;
        }
        let t = line.trim();
        if let Some(rest) = t.strip_prefix("[[") {
            if let Some(kind) = rest.split("]]").next().map(str::trim) {
                let n = counts.entry(kind).or_insert(0);
                *n += 1;
                current = Some((kind, *n, line_start));
            }
        } else if t.starts_with('[') {
            let kind = t
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim();
            current = Some((kind, 0, line_start));
        } else if current.is_none() && t.starts_with("bounds") && line_start + line.len() > end {
            return Some("bounds".to_owned());
        }
        line_start += line.len();
    }
    let (kind, index, start) = current?;
    if index == 0 {
        return Some(kind.to_owned());
    }
    let label = format!("{kind} #{index}");
    Some(match element_name(&text[start..]) {
        Some(name) => format!("{label} ({name:?})"),
        None => label,
    })
}

/// The `name = "…"` of the element whose header starts `text`, if it has a
/// readable one.
fn element_name(text: &str) -> Option<String> {
    for line in text.split_inclusive('\n').skip(1) {
        let t = line.trim();
        if t.starts_with('[') {
            return None;
        }
        if t.starts_with("name") {
            let table: toml::Table = toml::from_str(t).ok()?;
            return table.get("name")?.as_str().map(str::to_owned);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<World, WorldError> {
        parse_world(Path::new("launch/worlds/bad.toml"), text)
    }

    fn err(text: &str) -> String {
        match parse(text) {
            Ok(w) => panic!("accepted: {w:?}"),
            Err(e) => e.to_string(),
        }
    }

    const GOOD: &str = r#"name = "t"
bounds = { min = [-1.0, -2.0], max = [10, 20] }
[[wall]]
name = "north"
from = [0.0, 3.0]
to = [10.0, 3.0]
[[disk]]
center = [4, 1]
radius = 0.4
[[box]]
name = "crate"
center = [2.0, -1.0]
size = [0.6, 0.4]
yaw_deg = 90.0
[[disk]]
name = "d2"
center = [5.0, 1.0]
radius = 0.25
"#;

    #[test]
    fn parses_in_file_order_with_defaults() {
        let w = parse(GOOD).unwrap();
        assert_eq!(w.name, "t");
        assert_eq!(
            w.bounds,
            Some(Bounds {
                min: [-1.0, -2.0],
                max: [10.0, 20.0]
            })
        );
        let names: Vec<&str> = w.obstacles.iter().map(|o| o.name.as_str()).collect();
        assert_eq!(names, ["north", "disk #1", "crate", "d2"]);
        assert_eq!(
            w.obstacles[0].shape,
            ObstacleShape::Wall {
                from: [0.0, 3.0],
                to: [10.0, 3.0],
                thickness: DEFAULT_WALL_THICKNESS_M
            }
        );
        assert_eq!(
            w.obstacles[1].shape,
            ObstacleShape::Disk {
                center: [4.0, 1.0],
                radius: 0.4
            }
        );
        match w.obstacles[2].shape {
            ObstacleShape::Box { yaw, size, .. } => {
                assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
                assert_eq!(size, [0.6, 0.4]);
            }
            ref s => panic!("{s:?}"),
        }
    }

    #[test]
    fn empty_world_is_fine() {
        let w = parse("name = \"free\"\n").unwrap();
        assert!(w.obstacles.is_empty());
        assert_eq!(w.bounds, None);
    }

    #[test]
    fn spec_example_message() {
        let text = r#"name = "x"
[[wall]]
from = [0.0, 0.0]
to = [1.0, 0.0]

[[wall]]
name = "north"
from = [0.0, 3.0]
to = [10.0, 3.0]


thickness = -0.1
"#;
        assert_eq!(
            err(text),
            r#"launch/worlds/bad.toml:12: wall #2 ("north"): thickness must be > 0, got -0.1"#
        );
        let e = parse(text).unwrap_err();
        assert_eq!(e.line(), Some(12));
        assert!(matches!(
            e,
            WorldError::Invalid {
                problem: Problem::NotPositive { .. },
                ..
            }
        ));
    }

    #[test]
    fn unknown_key_names_line_and_element() {
        let text = "name = \"x\"\n[[disk]]\ncenter = [0, 0]\nradius = 1\n[[disk]]\nname = \"d\"\ncenter = [0, 0]\nradus = 1\n";
        let e = parse(text).unwrap_err();
        assert!(matches!(e, WorldError::Schema { .. }), "{e:?}");
        let s = e.to_string();
        assert!(
            s.starts_with(r#"launch/worlds/bad.toml:8: disk #2 ("d"): unknown field `radus`"#),
            "{s}"
        );
    }

    #[test]
    fn unknown_top_level_key_and_kind() {
        let s = err("name = \"x\"\ngravity = 9.8\n");
        assert!(
            s.starts_with("launch/worlds/bad.toml:2: unknown field `gravity`"),
            "{s}"
        );
        let s = err("name = \"x\"\n[[cylinder]]\nradius = 1\n");
        assert!(s.starts_with("launch/worlds/bad.toml:2:"), "{s}");
        assert!(s.contains("cylinder"), "{s}");
        let s = err("name = \"x\"\n[bounds]\nmin = [0, 0]\nmax = [1, 1]\nmid = [0, 0]\n");
        assert!(
            s.starts_with("launch/worlds/bad.toml:5: bounds: unknown field `mid`"),
            "{s}"
        );
    }

    #[test]
    fn wrong_types() {
        let s = err("name = \"x\"\n[[disk]]\ncenter = [0, 0]\nradius = \"big\"\n");
        assert!(
            s.starts_with("launch/worlds/bad.toml:4: disk #1: invalid type"),
            "{s}"
        );
        let s = err("name = \"x\"\n[[box]]\ncenter = [0, 0, 0]\nsize = [1, 1]\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:3: box #1: center must be [x, y] (two numbers), got 3"
        );
        let s = err("name = \"x\"\n[[wall]]\nfrom = [0]\nto = [1, 1]\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:3: wall #1: from must be [x, y] (two numbers), got 1"
        );
        let s = err("name = \"x\"\n[[disk]]\ncenter = [0, \"a\"]\nradius = 1\n");
        assert!(
            s.starts_with("launch/worlds/bad.toml:3: disk #1: invalid type"),
            "{s}"
        );
        let s = err("name = 3\n");
        assert!(
            s.starts_with("launch/worlds/bad.toml:1: invalid type"),
            "{s}"
        );
        let s = err("name = \"x\"\n[[wall]]\nfrom = [0, 0]\n");
        assert!(s.contains("missing field `to`"), "{s}");
        assert!(s.starts_with("launch/worlds/bad.toml:"), "{s}");
    }

    #[test]
    fn syntax_error_has_line() {
        // The parser notices the missing `]` where `radius` begins.
        let s = err("name = \"x\"\n[[disk]]\ncenter = [0, 0\nradius = 1\n");
        assert!(s.starts_with("launch/worlds/bad.toml:4: disk #1: "), "{s}");
        let s = err("name = \"x\"\n\n[[wall]\n");
        assert!(s.starts_with("launch/worlds/bad.toml:3"), "{s}");
    }

    #[test]
    fn non_finite_numbers() {
        let s = err("name = \"x\"\n[[disk]]\ncenter = [nan, 0]\nradius = 1\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:3: disk #1: center[0] must be finite, got NaN"
        );
        let s = err("name = \"x\"\n[[disk]]\ncenter = [0, 0]\nradius = inf\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:4: disk #1: radius must be finite, got inf"
        );
        let s = err("name = \"x\"\n[[box]]\ncenter = [0, 0]\nsize = [1, 1]\nyaw_deg = -inf\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:5: box #1: yaw_deg must be finite, got -inf"
        );
        let s = err("name = \"x\"\n[[wall]]\nfrom = [0, 0]\nto = [1, inf]\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:4: wall #1: to[1] must be finite, got inf"
        );
        let s = err("name = \"x\"\nbounds = { min = [0, 0], max = [nan, 1] }\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:2: bounds: max[0] must be finite, got NaN"
        );
    }

    #[test]
    fn non_positive_sizes() {
        let s = err("name = \"x\"\n[[disk]]\ncenter = [0, 0]\nradius = 0\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:4: disk #1: radius must be > 0, got 0"
        );
        let s = err("name = \"x\"\n[[box]]\nname = \"b\"\ncenter = [0, 0]\nsize = [1, -0.5]\n");
        assert_eq!(
            s,
            r#"launch/worlds/bad.toml:5: box #1 ("b"): size[1] must be > 0, got -0.5"#
        );
        let s = err("name = \"x\"\n[[wall]]\nfrom = [0, 0]\nto = [1, 0]\nthickness = 0.0\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:5: wall #1: thickness must be > 0, got 0"
        );
    }

    #[test]
    fn zero_length_wall() {
        let s = err("name = \"x\"\n[[wall]]\nname = \"dot\"\nfrom = [1, 2]\nto = [1.0, 2.0]\n");
        assert_eq!(
            s,
            r#"launch/worlds/bad.toml:5: wall #1 ("dot"): zero-length wall: from and to are both [1, 2]"#
        );
    }

    #[test]
    fn duplicate_names() {
        let text = "name = \"x\"\n[[disk]]\nname = \"a\"\ncenter = [0, 0]\nradius = 1\n[[box]]\nname = \"a\"\ncenter = [5, 0]\nsize = [1, 1]\n";
        assert_eq!(
            err(text),
            r#"launch/worlds/bad.toml:7: box #1 ("a"): name "a" is already used on line 3"#
        );
        // A given name may not take a default one either.
        let text = "name = \"x\"\n[[disk]]\ncenter = [0, 0]\nradius = 1\n[[disk]]\nname = \"disk #1\"\ncenter = [5, 0]\nradius = 1\n";
        let e = parse(text).unwrap_err();
        assert_eq!(e.line(), Some(6), "{e}");
        assert!(matches!(
            e,
            WorldError::Invalid {
                problem: Problem::DuplicateName { first_line: 2, .. },
                ..
            }
        ));
    }

    #[test]
    fn empty_names_and_bounds() {
        let s = err("name = \"\"\n");
        assert_eq!(s, "launch/worlds/bad.toml:1: name: name must not be empty");
        let s = err("name = \"x\"\n[[disk]]\nname = \" \"\ncenter = [0, 0]\nradius = 1\n");
        assert_eq!(
            s,
            r#"launch/worlds/bad.toml:3: disk #1 (" "): name must not be empty"#
        );
        let s = err("name = \"x\"\n\nbounds = { min = [0, 0], max = [1, 0] }\n");
        assert_eq!(
            s,
            "launch/worlds/bad.toml:3: bounds: min must be < max on both axes, got min [0, 0], max [1, 0]"
        );
    }

    #[test]
    fn unreadable_file() {
        let e = load_world(Path::new("/nonexistent/w.toml")).unwrap_err();
        assert!(matches!(e, WorldError::Read { .. }));
        assert!(
            e.to_string()
                .starts_with("/nonexistent/w.toml: cannot read"),
            "{e}"
        );
    }
}
