//! A world's static obstacles as the stack shares them (docs/architecture.md §6):
//! the simulator reads them from a world file (`sim::world`), the recorder draws
//! them, the report plots them.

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
