//! The Pioneer 3-AT base driver (docs/architecture.md §7): ARCOS over serial or TCP.
//!
//! `codec` is the pure wire format, `transport` the byte links, `device` the
//! connection state machine with its fail-safe (a host-side command timeout
//! that stops the robot, a stop before anything else on any fault, ENABLE 0 +
//! CLOSE on shutdown), `params` the typed parameters and `node` the IPC glue:
//! `{robot}/cmd` in, `{robot}/base` out, as the simulator does.
//! `emulator` (feature `test-support`) is an ARCOS robot on a pseudo-terminal
//! or a TCP socket, with injectable faults.
//!
//! # Ports
//!
//! Node kind `pioneer`, one per robot `{r}` (docs/architecture.md §7):
//!
//! | | topic / device | type |
//! |---|---|---|
//! | in | `{r}/cmd` | [`BaseCommand`](interfaces::msg::BaseCommand) |
//! | in / out | the robot: `device` (serial) or `tcp` (MobileSim, port 8101) | ARCOS |
//! | out | `{r}/base`, one per SIP (10 Hz) | [`BaseState`](interfaces::msg::BaseState) |

pub mod codec;
pub mod device;
#[cfg(feature = "test-support")]
pub mod emulator;
pub mod node;
pub mod params;
pub mod transport;
