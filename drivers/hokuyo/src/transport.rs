//! The byte links to a sensor: USB-CDC serial (`/dev/ttyACM*`, through
//! `serialport` without libudev) or TCP (the UTM-30LX-EW, port 10940)
//! (docs/protocols.md §1.1). The device state machine is generic over
//! [`Connector`], so tests can plug in any link.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

/// The UTM-30LX-EW's SCIP port (§1.1, urg_node `ip_port`).
pub const DEFAULT_TCP_PORT: u16 = 10940;

/// How long one write may block before the link counts as dead.
const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("open {what}: {source}")]
    Open {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("the link was closed by the other end")]
    Closed,
    #[error("link I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// One open link.
pub trait Transport {
    /// Writes all of `bytes` (bounded by a write timeout).
    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError>;
    /// Reads what arrives within `timeout` into `buf`; `Ok(0)` means nothing
    /// arrived. A closed link is an error, never `Ok(0)`.
    fn receive(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError>;
}

/// Opens links, from scratch every time (§4.1 #5: re-open the device handle
/// on every reconnect).
pub trait Connector {
    type Link: Transport;
    fn connect(&mut self) -> Result<Self::Link, TransportError>;
    /// What is connected to, for logs.
    fn describe(&self) -> String;
}

/// Where the sensor is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// A serial device (USB-CDC: the baud rate is ignored by the device but set
    /// anyway, §1.1), preferably a stable `/dev/serial/by-id/…` link (§4.1 #6).
    Serial { path: String, baud: u32 },
    /// A TCP address `host:port`.
    Tcp {
        address: String,
        connect_timeout: Duration,
    },
}

/// A link opened from an [`Endpoint`].
pub enum Link {
    Serial(Box<serialport::TTYPort>),
    Tcp(TcpStream),
}

impl Connector for Endpoint {
    type Link = Link;

    fn connect(&mut self) -> Result<Link, TransportError> {
        match self {
            Endpoint::Serial { path, baud } => {
                let port = serialport::new(path.as_str(), *baud)
                    .timeout(Duration::from_millis(10))
                    .flow_control(serialport::FlowControl::None)
                    .open_native()
                    .map_err(|e| TransportError::Open {
                        what: path.clone(),
                        source: std::io::Error::from(e),
                    })?;
                Ok(Link::Serial(Box::new(port)))
            }
            Endpoint::Tcp {
                address,
                connect_timeout,
            } => {
                let open_error = |source| TransportError::Open {
                    what: address.clone(),
                    source,
                };
                let addrs: Vec<SocketAddr> =
                    address.to_socket_addrs().map_err(open_error)?.collect();
                let mut last = std::io::Error::new(ErrorKind::NotFound, "no address");
                for addr in addrs {
                    match TcpStream::connect_timeout(&addr, *connect_timeout) {
                        Ok(stream) => {
                            stream.set_nodelay(true).map_err(open_error)?;
                            stream
                                .set_write_timeout(Some(WRITE_TIMEOUT))
                                .map_err(open_error)?;
                            return Ok(Link::Tcp(stream));
                        }
                        Err(e) => last = e,
                    }
                }
                Err(open_error(last))
            }
        }
    }

    fn describe(&self) -> String {
        match self {
            Endpoint::Serial { path, baud } => format!("serial {path} at {baud} Bd"),
            Endpoint::Tcp { address, .. } => format!("tcp {address}"),
        }
    }
}

impl Transport for Link {
    fn send(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        let result = match self {
            Link::Serial(port) => {
                serialport::SerialPort::set_timeout(port.as_mut(), WRITE_TIMEOUT)
                    .map_err(std::io::Error::from)?;
                port.write_all(bytes).and_then(|()| port.flush())
            }
            Link::Tcp(stream) => stream.write_all(bytes),
        };
        result.map_err(|e| match e.kind() {
            ErrorKind::BrokenPipe | ErrorKind::ConnectionReset | ErrorKind::WriteZero => {
                TransportError::Closed
            }
            _ => TransportError::Io(e),
        })
    }

    fn receive(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        // A zero timeout means "block forever" to both APIs: never ask for it.
        let timeout = timeout.max(Duration::from_millis(1));
        let result = match self {
            Link::Serial(port) => {
                serialport::SerialPort::set_timeout(port.as_mut(), timeout)
                    .map_err(std::io::Error::from)?;
                port.read(buf)
            }
            Link::Tcp(stream) => {
                stream.set_read_timeout(Some(timeout))?;
                stream.read(buf)
            }
        };
        match result {
            Ok(0) => Err(TransportError::Closed),
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => Ok(0),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(0),
            Err(e) if matches!(e.kind(), ErrorKind::BrokenPipe | ErrorKind::ConnectionReset) => {
                Err(TransportError::Closed)
            }
            Err(e) => Err(TransportError::Io(e)),
        }
    }
}
