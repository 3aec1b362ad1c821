//! The replay sender (feature `test-support`): the camera side without a camera.
//! It sends real datagrams over a real UDP socket, so the adapter under test
//! cannot tell it from `sender/zed_sender.py`; the tests use it, and the
//! `zed-replay` binary runs it against an adapter by hand.

use std::io;
use std::net::{SocketAddr, UdpSocket};

use crate::datagram::{self, Frame, MAX_LEN, Object};

/// The camera host's clock, `CLOCK_REALTIME` in ns, as the ZED SDK stamps images
/// (`sl::Timestamp`, docs/protocols.md §3.6).
pub fn camera_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Sends datagrams to one adapter.
pub struct ReplaySender {
    socket: UdpSocket,
    to: SocketAddr,
    buf: [u8; MAX_LEN],
}

impl ReplaySender {
    /// A sender bound to an ephemeral port on the side of `to`'s address family.
    pub fn new(to: SocketAddr) -> io::Result<ReplaySender> {
        let local: SocketAddr = if to.ip().is_loopback() {
            if to.is_ipv4() {
                "127.0.0.1:0"
            } else {
                "[::1]:0"
            }
        } else if to.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        }
        .parse()
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, format!("{e}")))?;
        Ok(ReplaySender {
            socket: UdpSocket::bind(local)?,
            to,
            buf: [0; MAX_LEN],
        })
    }

    /// Encodes and sends one frame.
    pub fn send_frame(&mut self, frame: &Frame) -> io::Result<usize> {
        let n = datagram::encode(frame, &mut self.buf);
        self.socket.send_to(&self.buf[..n], self.to)
    }

    /// Sends any bytes (for malformed datagrams).
    pub fn send_bytes(&self, bytes: &[u8]) -> io::Result<usize> {
        self.socket.send_to(bytes, self.to)
    }

    /// The bytes of `frame`, for tests that corrupt them before sending.
    pub fn encode(frame: &Frame) -> Vec<u8> {
        let mut buf = [0u8; MAX_LEN];
        let n = datagram::encode(frame, &mut buf);
        buf[..n].to_vec()
    }
}

/// A leader driving a circle in front of the camera, as the camera sees it: the
/// centroid in the camera frame (x forward, y left, z up) and its heading there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleTrajectory {
    /// Centre of the circle in the camera frame (m).
    pub center_m: [f64; 2],
    pub radius_m: f64,
    /// Angular speed around the circle (rad/s, counter-clockwise positive).
    pub rate_radps: f64,
    /// Height of the centroid above the camera (m).
    pub z_m: f64,
    /// The SDK id the leader carries.
    pub id: i32,
}

impl CircleTrajectory {
    /// The leader at `t_s`: tracked, detected this frame, with its yaw (the
    /// tangent of the circle).
    pub fn object_at(&self, t_s: f64) -> Object {
        let phase = self.rate_radps * t_s;
        let (s, c) = phase.sin_cos();
        let x = self.center_m[0] + self.radius_m * c;
        let y = self.center_m[1] + self.radius_m * s;
        let yaw = interfaces::geometry::wrap_angle(
            phase + core::f64::consts::FRAC_PI_2 * self.rate_radps.signum(),
        );
        let mut o = Object::at(self.id, [x as f32, y as f32, self.z_m as f32]);
        o.confidence = 90;
        o.yaw_rad = Some(yaw as f32);
        o
    }
}
