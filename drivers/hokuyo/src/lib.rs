//! Hokuyo UTM-30LX laser driver: SCIP 2.0 over USB-CDC serial or TCP
//! (the -EW), publishing `{robot}/scan` exactly as the simulator does
//! (docs/architecture.md §7; the protocol with sources is docs/protocols.md §1).
//!
//! - [`codec`]: the pure SCIP 2.0 codec (commands, reply framing, checksums,
//!   character decoding, status and error codes);
//! - [`transport`]: serial and TCP links behind one trait;
//! - [`timesync`]: the 24-bit sensor clock unwrapped and mapped to the host;
//! - [`device`]: the state machine (probe, PP, MD, recovery, reconnect);
//! - [`node`]: the IPC glue; [`params`]: its typed parameters;
//! - `emulator` (feature `test-support`): a UTM-30LX on a pseudo-terminal or
//!   TCP, with injectable faults, speaking the real byte protocol.
//!
//! # Ports
//!
//! Node kind `hokuyo`, one per robot `{r}` (docs/architecture.md §7):
//!
//! | | topic / device | type |
//! |---|---|---|
//! | in | the sensor: `device` (USB-CDC serial) or `tcp` (the -EW, port 10940) | SCIP 2.0 |
//! | out | `{r}/scan`, one per scan (40 Hz), never a stale one | [`LaserScan`](interfaces::msg::LaserScan) |

pub mod codec;
pub mod device;
#[cfg(feature = "test-support")]
pub mod emulator;
pub mod node;
pub mod params;
pub mod timesync;
pub mod transport;
