//! The control tick and the controller's status.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize, Serializer};

use super::bits;
use super::{Header, message};

// ---------------------------------------------------------------------------------------
// Tick
// ---------------------------------------------------------------------------------------

/// The control tick of docs/architecture.md §3, `sim/clock` (or the robot's clock topic): published by
/// the one tick source (the simulator, or a clock node / the base driver on a robot)
/// once per period Ts. `header.stamp_ns` is the time of step `step`; every stage runs
/// once per tick on the data of that tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("echelon/Tick/v1")]
pub struct Tick {
    pub header: Header,
    /// k, counting from 0 at the start of the run.
    pub step: u64,
    /// Ts in ns (33.3 ms = 33_333_333 ns by default).
    pub period_ns: u64,
}

message!(
    Tick,
    "echelon/Tick/v1",
    size = 64,
    fields = [header, step, period_ns]
);

// ---------------------------------------------------------------------------------------
// Codes
// ---------------------------------------------------------------------------------------

/// Defines a field-less code enum with `code()` / `from_code()` conversions.
macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident : $repr:ty { $($(#[$vm:meta])* $v:ident = $c:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        #[repr($repr)]
        pub enum $name {
            $($(#[$vm])* $v = $c),+
        }

        impl $name {
            /// Every variant, in code order.
            pub const ALL: &'static [$name] = &[$($name::$v),+];

            /// The wire code.
            #[inline]
            pub const fn code(self) -> $repr {
                self as $repr
            }

            /// The variant with this wire code, if any.
            #[inline]
            pub const fn from_code(code: $repr) -> Option<Self> {
                match code {
                    $($c => Some($name::$v),)+
                    _ => None,
                }
            }
        }
    };
}

code_enum! {
    /// The controller strategy (docs/architecture.md §2), chosen in the manifest.
    Strategy: u8 {
        /// Not controlling: commanding a stop.
        Stopped = 0,
        /// Chapter 5: flexible formation from the relative pose.
        Flexible = 1,
        /// Chapter 4: vision-based leader-follower.
        LeaderFollower = 2,
        /// Chapter 3: virtual-structure formation tracking.
        VirtualStructure = 3,
        /// A leader driving a waypoint path with (4.11–4.12).
        Path = 4,
    }
}

code_enum! {
    /// The region of Definition 3.3 / 5.2, labelled by W (docs/algorithms.md §2 Note).
    Region: u8 {
        /// The strategy has no W (leader_follower, path, stopped).
        NotApplicable = 0,
        /// W = 1.
        Safe = 1,
        /// 0 < W < 1.
        Transition = 2,
        /// W = 0, G > 0.
        Dangerous = 3,
    }
}

code_enum! {
    /// Why the controller commands a stop.
    StopReason: u16 {
        /// Not stopped.
        NotStopped = 0,
        /// The strategy is `stopped` (by manifest or request).
        Commanded = 1,
        /// An input missed its deadline (docs/architecture.md §3).
        InputDeadlineMissed = 2,
        /// No reference yet (Algorithm 5.3 history too short).
        NoReference = 3,
        /// The leader is lost and the search timed out (Algorithm 4.2).
        LeaderLost = 4,
        /// G = 0: a constraint is violated, no feasible motion (3.9).
        Infeasible = 5,
        /// The process is shutting down.
        Shutdown = 6,
        /// The base reports an emergency stop.
        EmergencyStop = 7,
        /// An input or output was not finite.
        NonFinite = 8,
        /// Too few laser beams see the sector ahead (failed beams, error
        /// codes): blindness, not free space.
        LaserBlind = 9,
        /// A safety stop the recovery could not get the robot out of within
        /// its time: standing until the way is free.
        Trapped = 10,
    }
}

// ---------------------------------------------------------------------------------------
// ControlStatus
// ---------------------------------------------------------------------------------------

/// The nearest obstacle point seen by the controller, in the robot's body frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Obstacle {
    pub distance_m: f64,
    pub bearing_rad: f64,
}

/// What the controller did this tick and why, `{r}/control_status`: published by the
/// controller once per tick beside `{r}/cmd`, for the recorder, the report and
/// debugging.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("echelon/ControlStatus/v1")]
pub struct ControlStatus {
    pub header: Header,
    strategy: u8,
    region: u8,
    stop_reason: u16,
    flags: u32,
    constraint_g: f64,
    weight_w: f64,
    obstacle_distance_m: f64,
    obstacle_bearing_rad: f64,
}

message!(
    ControlStatus,
    "echelon/ControlStatus/v1",
    size = 88,
    fields = [
        header,
        strategy,
        region,
        stop_reason,
        flags,
        constraint_g,
        weight_w,
        obstacle_distance_m,
        obstacle_bearing_rad,
    ]
);

impl ControlStatus {
    /// `constraint_g` and `weight_w` hold values.
    pub const CONSTRAINTS_PRESENT: u32 = 1 << 0;
    /// An obstacle point was within sensing range.
    pub const OBSTACLE_PRESENT: u32 = 1 << 1;
    /// The command was changed by saturation to the robot's limits.
    pub const SATURATED: u32 = 1 << 2;
    /// The command is the recovery's from a safety stop, not a law's.
    pub const RECOVERING: u32 = 1 << 3;

    /// Strategy `stopped`, nothing else known.
    pub const fn empty() -> Self {
        Self {
            header: Header::EMPTY,
            strategy: Strategy::Stopped.code(),
            region: Region::NotApplicable.code(),
            stop_reason: StopReason::NotStopped.code(),
            flags: 0,
            constraint_g: 0.0,
            weight_w: 0.0,
            obstacle_distance_m: 0.0,
            obstacle_bearing_rad: 0.0,
        }
    }

    pub fn new(header: Header, strategy: Strategy) -> Self {
        let mut s = Self::empty();
        s.header = header;
        s.strategy = strategy.code();
        s
    }

    /// `None` for a code this build does not know.
    #[inline]
    pub fn strategy(&self) -> Option<Strategy> {
        Strategy::from_code(self.strategy)
    }
    #[inline]
    pub fn region(&self) -> Option<Region> {
        Region::from_code(self.region)
    }
    #[inline]
    pub fn stop_reason(&self) -> Option<StopReason> {
        StopReason::from_code(self.stop_reason)
    }
    /// G of (3.9) / (5.25), if the strategy computes it.
    #[inline]
    pub fn constraint_g(&self) -> Option<f64> {
        bits::opt(self.flags, Self::CONSTRAINTS_PRESENT, self.constraint_g)
    }
    /// W of (3.9) / (5.26), if the strategy computes it.
    #[inline]
    pub fn weight_w(&self) -> Option<f64> {
        bits::opt(self.flags, Self::CONSTRAINTS_PRESENT, self.weight_w)
    }
    #[inline]
    pub fn nearest_obstacle(&self) -> Option<Obstacle> {
        bits::opt(
            self.flags,
            Self::OBSTACLE_PRESENT,
            Obstacle {
                distance_m: self.obstacle_distance_m,
                bearing_rad: self.obstacle_bearing_rad,
            },
        )
    }
    #[inline]
    pub fn saturated(&self) -> bool {
        bits::get(self.flags, Self::SATURATED)
    }
    /// The raw flag bits.
    #[inline]
    pub fn flags(&self) -> u32 {
        self.flags
    }

    pub fn set_strategy(&mut self, s: Strategy) {
        self.strategy = s.code();
    }
    pub fn set_region(&mut self, r: Region) {
        self.region = r.code();
    }
    pub fn set_stop_reason(&mut self, r: StopReason) {
        self.stop_reason = r.code();
    }
    /// Sets G and W (`None`: the strategy has none).
    pub fn set_constraints(&mut self, g_w: Option<(f64, f64)>) {
        let (g, w) = g_w.unwrap_or((0.0, 0.0));
        self.constraint_g = g;
        self.weight_w = w;
        bits::set(&mut self.flags, Self::CONSTRAINTS_PRESENT, g_w.is_some());
    }
    pub fn set_nearest_obstacle(&mut self, o: Option<Obstacle>) {
        let o2 = o.unwrap_or(Obstacle {
            distance_m: 0.0,
            bearing_rad: 0.0,
        });
        self.obstacle_distance_m = o2.distance_m;
        self.obstacle_bearing_rad = o2.bearing_rad;
        bits::set(&mut self.flags, Self::OBSTACLE_PRESENT, o.is_some());
    }
    pub fn set_saturated(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::SATURATED, on);
    }
    pub fn set_recovering(&mut self, on: bool) {
        bits::set(&mut self.flags, Self::RECOVERING, on);
    }
}

impl Default for ControlStatus {
    fn default() -> Self {
        Self::empty()
    }
}

/// A code as its name, or as the raw number if this build does not know it.
#[derive(Serialize)]
#[serde(untagged)]
enum Code<T, R> {
    Known(T),
    Unknown(R),
}

fn code<T, R: Copy>(decoded: Option<T>, raw: R) -> Code<T, R> {
    match decoded {
        Some(t) => Code::Known(t),
        None => Code::Unknown(raw),
    }
}

#[derive(Serialize)]
#[serde(rename = "ControlStatus")]
struct ControlStatusJson<'a> {
    header: &'a Header,
    strategy: Code<Strategy, u8>,
    region: Code<Region, u8>,
    stop_reason: Code<StopReason, u16>,
    constraint_g: Option<f64>,
    weight_w: Option<f64>,
    nearest_obstacle: Option<Obstacle>,
    saturated: bool,
}

/// Codes as snake_case names, absent values as `null`.
impl Serialize for ControlStatus {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        ControlStatusJson {
            header: &self.header,
            strategy: code(self.strategy(), self.strategy),
            region: code(self.region(), self.region),
            stop_reason: code(self.stop_reason(), self.stop_reason),
            constraint_g: self.constraint_g(),
            weight_w: self.weight_w(),
            nearest_obstacle: self.nearest_obstacle(),
            saturated: self.saturated(),
        }
        .serialize(s)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn unknown_codes_from_another_build_decode_to_none() {
        let mut raw = ControlStatus::new(Header::new(1), Strategy::Path);
        raw.strategy = 200; // as a newer build might write
        raw.stop_reason = 999;
        assert_eq!(raw.strategy(), None);
        assert_eq!(raw.stop_reason(), None);
        let v = serde_json::to_value(raw).unwrap();
        assert_eq!(v["strategy"], serde_json::json!(200));
        assert_eq!(v["stop_reason"], serde_json::json!(999));
        assert_eq!(v["region"], serde_json::json!("not_applicable"));
    }
}
