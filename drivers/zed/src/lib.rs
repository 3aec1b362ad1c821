//! The ZED leader-detection adapter (docs/architecture.md §7, docs/protocols.md §3).
//!
//! The first-generation ZED's SDK has no object detection, and the SDK is a C++/
//! Python library with CUDA: the detector runs on the camera side, in its own
//! process (`sender/zed_sender.py`), and sends one datagram per camera frame over
//! UDP. This crate turns those datagrams into the measurement of eqs. (4.2) and
//! (5.3), `{robot}/leader_detection`:
//!
//! - [`datagram`]: the versioned wire format and its pure codec (DATAGRAM.md);
//! - [`adapter`]: pure: camera frame → robot frame through the camera mount,
//!   gating, leader association, rejection of bad input, camera staleness;
//! - [`node`]: the UDP socket and the publication;
//! - `replay` (feature `test-support`): a sender of a known trajectory, for the
//!   tests and for running the adapter without a camera.
//!
//! # Ports
//!
//! Node kind `zed`, one per robot `{r}` with a camera (docs/architecture.md §7):
//!
//! | | topic / socket | type |
//! |---|---|---|
//! | in | UDP `bind` (127.0.0.1:5560): one datagram per camera frame | DATAGRAM.md v1 |
//! | out | `{r}/leader_detection`, one per accepted frame; an empty one while the camera is stale | [`LeaderDetection`](interfaces::msg::LeaderDetection) |

pub mod adapter;
pub mod datagram;
pub mod node;
pub mod params;
#[cfg(feature = "test-support")]
pub mod replay;
