//! The JSON Schemas of every JSON channel, written by hand.
//!
//! The Foxglove ones (`foxglove.*`) carry the fields and `required` lists of
//! Foxglove's well-known schemas (docs.foxglove.dev, "Message schemas"), built
//! from the same small blocks (time, Vector3, Quaternion, Pose, Color); Foxglove
//! picks its panel by the schema *name*, and uses the schema text for message
//! paths and autocompletion. The `echelon.viz.*` ones describe the scalar views
//! for the Plot and Raw Message panels. Every view the recorder writes is
//! validated against its schema in the tests.
//!
//! Self-contained: no `$ref`, which older Foxglove versions refuse.

use serde_json::{Map, Value, json};

/// The JSON schema of one kind of JSON channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum SchemaKind {
    LaserScan,
    PoseInFrame,
    PosesInFrame,
    FrameTransforms,
    SceneUpdate,
    Log,
    Detection,
    Base,
    Command,
    Estimate,
    Reference,
    Control,
    Truth,
    Fleet,
}

impl SchemaKind {
    /// The schema name, which is what Foxglove dispatches panels on.
    pub fn name(self) -> &'static str {
        match self {
            SchemaKind::LaserScan => "foxglove.LaserScan",
            SchemaKind::PoseInFrame => "foxglove.PoseInFrame",
            SchemaKind::PosesInFrame => "foxglove.PosesInFrame",
            SchemaKind::FrameTransforms => "foxglove.FrameTransforms",
            SchemaKind::SceneUpdate => "foxglove.SceneUpdate",
            SchemaKind::Log => "foxglove.Log",
            SchemaKind::Detection => "echelon.viz.LeaderDetection",
            SchemaKind::Base => "echelon.viz.BaseState",
            SchemaKind::Command => "echelon.viz.BaseCommand",
            SchemaKind::Estimate => "echelon.viz.RelativePoseEstimate",
            SchemaKind::Reference => "echelon.viz.Reference",
            SchemaKind::Control => "echelon.viz.ControlStatus",
            SchemaKind::Truth => "echelon.viz.GroundTruth",
            SchemaKind::Fleet => "echelon.viz.FormationReference",
        }
    }

    /// The schema as JSON.
    pub fn schema(self) -> Value {
        let s = match self {
            SchemaKind::LaserScan => laser_scan(),
            SchemaKind::PoseInFrame => object(
                &[
                    ("timestamp", time()),
                    ("frame_id", string()),
                    ("pose", pose()),
                ],
                &["timestamp", "frame_id", "pose"],
            ),
            SchemaKind::PosesInFrame => object(
                &[
                    ("timestamp", time()),
                    ("frame_id", string()),
                    ("poses", array(pose())),
                ],
                &["timestamp", "frame_id", "poses"],
            ),
            SchemaKind::FrameTransforms => {
                object(&[("transforms", array(frame_transform()))], &["transforms"])
            }
            SchemaKind::SceneUpdate => scene_update(),
            SchemaKind::Log => log(),
            SchemaKind::Detection => object(
                &[
                    ("stamp_ns", uint()),
                    ("detected", boolean()),
                    ("range_m", number()),
                    ("bearing_rad", number()),
                    ("relative_heading_rad", number()),
                    ("x_m", number()),
                    ("y_m", number()),
                    ("confidence", number()),
                ],
                &["stamp_ns", "detected", "confidence"],
            ),
            SchemaKind::Base => object(
                &[
                    ("stamp_ns", uint()),
                    ("v_mps", number()),
                    ("omega_radps", number()),
                    ("wheel_left_mps", number()),
                    ("wheel_right_mps", number()),
                    ("odom_x_m", number()),
                    ("odom_y_m", number()),
                    ("odom_theta_rad", number()),
                    ("battery_v", number()),
                    ("motors_enabled", boolean()),
                    ("estop", boolean()),
                    ("stalled", boolean()),
                ],
                &[
                    "stamp_ns",
                    "v_mps",
                    "omega_radps",
                    "wheel_left_mps",
                    "wheel_right_mps",
                    "odom_x_m",
                    "odom_y_m",
                    "odom_theta_rad",
                    "motors_enabled",
                    "estop",
                    "stalled",
                ],
            ),
            SchemaKind::Command => object(
                &[
                    ("stamp_ns", uint()),
                    ("v_mps", number()),
                    ("omega_radps", number()),
                ],
                &["stamp_ns", "v_mps", "omega_radps"],
            ),
            SchemaKind::Estimate => object(
                &[
                    ("stamp_ns", uint()),
                    ("valid", boolean()),
                    ("x_m", number()),
                    ("y_m", number()),
                    ("theta_rad", number()),
                    ("sigma_x_m", number()),
                    ("sigma_y_m", number()),
                    ("sigma_theta_rad", number()),
                    ("n_eff", number()),
                    ("particles", uint()),
                    ("n_eff_ratio", number()),
                    ("measurement_updated", boolean()),
                    ("leader_input_stale", boolean()),
                ],
                &[
                    "stamp_ns",
                    "valid",
                    "n_eff",
                    "particles",
                    "measurement_updated",
                    "leader_input_stale",
                ],
            ),
            SchemaKind::Reference => object(
                &[
                    ("stamp_ns", uint()),
                    ("valid", boolean()),
                    ("e_x_m", number()),
                    ("e_y_m", number()),
                    ("e_theta_rad", number()),
                    ("e_norm_m", number()),
                    ("v_mps", number()),
                    ("omega_radps", number()),
                    ("curvature_per_m", number()),
                ],
                &["stamp_ns", "valid"],
            ),
            SchemaKind::Control => object(
                &[
                    ("stamp_ns", uint()),
                    ("strategy", string()),
                    ("strategy_code", uint()),
                    ("region", string()),
                    ("region_code", uint()),
                    ("stop_reason", string()),
                    ("stop_reason_code", uint()),
                    ("stopped", boolean()),
                    ("constraint_g", number()),
                    ("weight_w", number()),
                    ("obstacle_distance_m", number()),
                    ("obstacle_bearing_rad", number()),
                    ("saturated", boolean()),
                ],
                &[
                    "stamp_ns",
                    "strategy",
                    "strategy_code",
                    "region",
                    "region_code",
                    "stop_reason",
                    "stop_reason_code",
                    "stopped",
                    "saturated",
                ],
            ),
            SchemaKind::Truth => object(
                &[
                    ("stamp_ns", uint()),
                    ("any_collision", boolean()),
                    (
                        "robots",
                        array(object(
                            &[
                                ("name", string()),
                                ("x_m", number()),
                                ("y_m", number()),
                                ("theta_rad", number()),
                                ("v_mps", number()),
                                ("omega_radps", number()),
                                ("collided", boolean()),
                            ],
                            &[
                                "name",
                                "x_m",
                                "y_m",
                                "theta_rad",
                                "v_mps",
                                "omega_radps",
                                "collided",
                            ],
                        )),
                    ),
                ],
                &["stamp_ns", "any_collision", "robots"],
            ),
            SchemaKind::Fleet => object(
                &[
                    ("stamp_ns", uint()),
                    ("x_m", number()),
                    ("y_m", number()),
                    ("theta_rad", number()),
                    ("v_mps", number()),
                    ("omega_radps", number()),
                ],
                &[
                    "stamp_ns",
                    "x_m",
                    "y_m",
                    "theta_rad",
                    "v_mps",
                    "omega_radps",
                ],
            ),
        };
        titled(self.name(), s)
    }

    /// The schema as the bytes stored in the file (compact, deterministic:
    /// serde_json's maps are ordered).
    pub fn bytes(self) -> Vec<u8> {
        self.schema().to_string().into_bytes()
    }
}

// ---------------------------------------------------------------------------------------
// Building blocks
// ---------------------------------------------------------------------------------------

fn titled(title: &str, mut schema: Value) -> Value {
    if let Value::Object(map) = &mut schema {
        map.insert("title".into(), Value::String(title.into()));
    }
    schema
}

fn object(properties: &[(&str, Value)], required: &[&str]) -> Value {
    let props: Map<String, Value> = properties
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect();
    json!({ "type": "object", "properties": props, "required": required })
}

fn number() -> Value {
    json!({ "type": "number" })
}

fn uint() -> Value {
    json!({ "type": "integer", "minimum": 0 })
}

fn string() -> Value {
    json!({ "type": "string" })
}

fn boolean() -> Value {
    json!({ "type": "boolean" })
}

fn array(items: Value) -> Value {
    json!({ "type": "array", "items": items })
}

/// An integer enum, as Foxglove writes its enums: `oneOf` of titled consts.
fn enumeration(title: &str, values: &[(&str, u32)]) -> Value {
    let one_of: Vec<Value> = values
        .iter()
        .map(|(name, code)| json!({ "title": name, "const": code }))
        .collect();
    json!({ "title": title, "oneOf": one_of })
}

fn time() -> Value {
    titled(
        "time",
        object(
            &[
                ("sec", uint()),
                (
                    "nsec",
                    json!({ "type": "integer", "minimum": 0, "maximum": 999_999_999 }),
                ),
            ],
            &["sec", "nsec"],
        ),
    )
}

fn duration() -> Value {
    titled(
        "duration",
        object(
            &[
                ("sec", json!({ "type": "integer" })),
                (
                    "nsec",
                    json!({ "type": "integer", "minimum": 0, "maximum": 999_999_999 }),
                ),
            ],
            &["sec", "nsec"],
        ),
    )
}

fn vector3() -> Value {
    titled(
        "foxglove.Vector3",
        object(
            &[("x", number()), ("y", number()), ("z", number())],
            &["x", "y", "z"],
        ),
    )
}

fn point3() -> Value {
    titled(
        "foxglove.Point3",
        object(
            &[("x", number()), ("y", number()), ("z", number())],
            &["x", "y", "z"],
        ),
    )
}

fn quaternion() -> Value {
    titled(
        "foxglove.Quaternion",
        object(
            &[
                ("x", number()),
                ("y", number()),
                ("z", number()),
                ("w", number()),
            ],
            &["x", "y", "z", "w"],
        ),
    )
}

fn pose() -> Value {
    titled(
        "foxglove.Pose",
        object(
            &[("position", vector3()), ("orientation", quaternion())],
            &["position", "orientation"],
        ),
    )
}

fn color() -> Value {
    titled(
        "foxglove.Color",
        object(
            &[
                ("r", number()),
                ("g", number()),
                ("b", number()),
                ("a", number()),
            ],
            &["r", "g", "b", "a"],
        ),
    )
}

fn frame_transform() -> Value {
    titled(
        "foxglove.FrameTransform",
        object(
            &[
                ("timestamp", time()),
                ("parent_frame_id", string()),
                ("child_frame_id", string()),
                ("translation", vector3()),
                ("rotation", quaternion()),
            ],
            &[
                "timestamp",
                "parent_frame_id",
                "child_frame_id",
                "translation",
                "rotation",
            ],
        ),
    )
}

fn laser_scan() -> Value {
    object(
        &[
            ("timestamp", time()),
            ("frame_id", string()),
            ("pose", pose()),
            ("start_angle", number()),
            ("end_angle", number()),
            ("ranges", array(number())),
            ("intensities", array(number())),
        ],
        &[
            "timestamp",
            "frame_id",
            "pose",
            "start_angle",
            "end_angle",
            "ranges",
            "intensities",
        ],
    )
}

fn log() -> Value {
    object(
        &[
            ("timestamp", time()),
            (
                "level",
                enumeration(
                    "foxglove.LogLevel",
                    &[
                        ("UNKNOWN", 0),
                        ("DEBUG", 1),
                        ("INFO", 2),
                        ("WARNING", 3),
                        ("ERROR", 4),
                        ("FATAL", 5),
                    ],
                ),
            ),
            ("message", string()),
            ("name", string()),
            ("file", string()),
            ("line", uint()),
        ],
        &["timestamp", "level", "message", "name", "file", "line"],
    )
}

fn scene_update() -> Value {
    let deletion = titled(
        "foxglove.SceneEntityDeletion",
        object(
            &[
                ("timestamp", time()),
                (
                    "type",
                    enumeration(
                        "foxglove.SceneEntityDeletionType",
                        &[("MATCHING_ID", 0), ("ALL", 1)],
                    ),
                ),
                ("id", string()),
            ],
            &["timestamp", "type", "id"],
        ),
    );
    let key_value = titled(
        "foxglove.KeyValuePair",
        object(&[("key", string()), ("value", string())], &["key", "value"]),
    );
    let arrow = titled(
        "foxglove.ArrowPrimitive",
        object(
            &[
                ("pose", pose()),
                ("shaft_length", number()),
                ("shaft_diameter", number()),
                ("head_length", number()),
                ("head_diameter", number()),
                ("color", color()),
            ],
            &[
                "pose",
                "shaft_length",
                "shaft_diameter",
                "head_length",
                "head_diameter",
                "color",
            ],
        ),
    );
    let sized = |title: &str| {
        titled(
            title,
            object(
                &[("pose", pose()), ("size", vector3()), ("color", color())],
                &["pose", "size", "color"],
            ),
        )
    };
    let cylinder = titled(
        "foxglove.CylinderPrimitive",
        object(
            &[
                ("pose", pose()),
                ("size", vector3()),
                ("bottom_scale", number()),
                ("top_scale", number()),
                ("color", color()),
            ],
            &["pose", "size", "bottom_scale", "top_scale", "color"],
        ),
    );
    let line = titled(
        "foxglove.LinePrimitive",
        object(
            &[
                (
                    "type",
                    enumeration(
                        "foxglove.LineType",
                        &[("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)],
                    ),
                ),
                ("pose", pose()),
                ("thickness", number()),
                ("scale_invariant", boolean()),
                ("points", array(point3())),
                ("color", color()),
                ("colors", array(color())),
                ("indices", array(uint())),
            ],
            &[
                "type",
                "pose",
                "thickness",
                "scale_invariant",
                "points",
                "color",
                "colors",
                "indices",
            ],
        ),
    );
    let triangles = titled(
        "foxglove.TriangleListPrimitive",
        object(
            &[
                ("pose", pose()),
                ("points", array(point3())),
                ("color", color()),
                ("colors", array(color())),
                ("indices", array(uint())),
            ],
            &["pose", "points", "color", "colors", "indices"],
        ),
    );
    let text = titled(
        "foxglove.TextPrimitive",
        object(
            &[
                ("pose", pose()),
                ("billboard", boolean()),
                ("font_size", number()),
                ("scale_invariant", boolean()),
                ("color", color()),
                ("text", string()),
            ],
            &[
                "pose",
                "billboard",
                "font_size",
                "scale_invariant",
                "color",
                "text",
            ],
        ),
    );
    let model = titled(
        "foxglove.ModelPrimitive",
        object(
            &[
                ("pose", pose()),
                ("scale", vector3()),
                ("color", color()),
                ("override_color", boolean()),
                ("url", string()),
                ("media_type", string()),
                (
                    "data",
                    json!({ "type": "string", "contentEncoding": "base64" }),
                ),
            ],
            &[
                "pose",
                "scale",
                "color",
                "override_color",
                "url",
                "media_type",
                "data",
            ],
        ),
    );
    let entity = titled(
        "foxglove.SceneEntity",
        object(
            &[
                ("timestamp", time()),
                ("frame_id", string()),
                ("id", string()),
                ("lifetime", duration()),
                ("frame_locked", boolean()),
                ("metadata", array(key_value)),
                ("arrows", array(arrow)),
                ("cubes", array(sized("foxglove.CubePrimitive"))),
                ("spheres", array(sized("foxglove.SpherePrimitive"))),
                ("cylinders", array(cylinder)),
                ("lines", array(line)),
                ("triangles", array(triangles)),
                ("texts", array(text)),
                ("models", array(model)),
            ],
            &[
                "timestamp",
                "frame_id",
                "id",
                "lifetime",
                "frame_locked",
                "metadata",
                "arrows",
                "cubes",
                "spheres",
                "cylinders",
                "lines",
                "triangles",
                "texts",
                "models",
            ],
        ),
    );
    object(
        &[("deletions", array(deletion)), ("entities", array(entity))],
        &["deletions", "entities"],
    )
}
