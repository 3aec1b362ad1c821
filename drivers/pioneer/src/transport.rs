//! Byte links to the robot: a serial port (9600 baud by default, docs/protocols.md
//! §2.1) or a TCP socket (port 8101, MobileSim and serial-over-TCP bridges). The
//! device state machine sees only [`Link`], so both are driven the same way and
//! the transport choice really switches (docs/protocols.md §4.2 item 6).

use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

/// MobileSim's (and p2os's) default TCP port (docs/protocols.md §2.1).
pub const DEFAULT_TCP_PORT: u16 = 8101;
/// ARIA's connect baud (docs/protocols.md §2.1).
pub const DEFAULT_BAUD: u32 = 9600;

/// Where the robot is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// A serial device (`/dev/ttyUSB0`) at a baud rate.
    Serial { path: String, baud: u32 },
    /// A TCP address (`localhost:8101`).
    Tcp { address: String },
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Serial { path, baud } => write!(f, "{path} at {baud} baud"),
            Endpoint::Tcp { address } => write!(f, "tcp://{address}"),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("open {endpoint}: {reason}")]
    Open { endpoint: String, reason: String },
    #[error("the device closed the link")]
    Closed,
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    #[error("cannot change the baud rate: {0}")]
    Baud(String),
}

/// A byte link as the device state machine uses it: never blocks longer than
/// the timeout it is given.
pub trait Link: Send {
    /// Reads what is available, waiting at most `timeout`; `Ok(0)` when nothing
    /// arrived. A vanished device is an error ([`LinkError::Closed`] or I/O).
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, LinkError>;
    /// Writes all of `bytes`.
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), LinkError>;
    /// Changes the local baud rate (serial only).
    fn set_baud(&mut self, baud: u32) -> Result<(), LinkError>;
    /// The current baud rate, if the link has one.
    fn baud(&self) -> Option<u32>;
}

/// Opens `endpoint`, giving up after `timeout` (TCP connect).
pub fn open(endpoint: &Endpoint, timeout: Duration) -> Result<Box<dyn Link>, LinkError> {
    let fail = |reason: String| LinkError::Open {
        endpoint: endpoint.to_string(),
        reason,
    };
    match endpoint {
        Endpoint::Serial { path, baud } => {
            let port = serialport::new(path, *baud)
                .data_bits(serialport::DataBits::Eight)
                .parity(serialport::Parity::None)
                .stop_bits(serialport::StopBits::One)
                .flow_control(serialport::FlowControl::None)
                .timeout(Duration::from_millis(10))
                .open_native()
                .map_err(|e| fail(e.to_string()))?;
            let _ = serialport::SerialPort::clear(&port, serialport::ClearBuffer::All);
            Ok(Box::new(SerialLink { port, baud: *baud }))
        }
        Endpoint::Tcp { address } => {
            let addrs: Vec<_> = address
                .to_socket_addrs()
                .map_err(|e| fail(e.to_string()))?
                .collect();
            let mut last = String::from("no address");
            for addr in addrs {
                match TcpStream::connect_timeout(&addr, timeout) {
                    Ok(stream) => {
                        stream.set_nodelay(true).map_err(|e| fail(e.to_string()))?;
                        return Ok(Box::new(TcpLink { stream }));
                    }
                    Err(e) => last = e.to_string(),
                }
            }
            Err(fail(last))
        }
    }
}

/// A timed-out read is "nothing yet"; end of file is a vanished device.
fn read_outcome(result: std::io::Result<usize>) -> Result<usize, LinkError> {
    match result {
        Ok(0) => Err(LinkError::Closed),
        Ok(n) => Ok(n),
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
            ) =>
        {
            Ok(0)
        }
        Err(e) => Err(LinkError::Io(e)),
    }
}

struct SerialLink {
    port: serialport::TTYPort,
    baud: u32,
}

impl Link for SerialLink {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, LinkError> {
        use serialport::SerialPort;
        self.port
            .set_timeout(timeout.max(Duration::from_millis(1)))
            .map_err(|e| LinkError::Io(e.into()))?;
        read_outcome(self.port.read(buf))
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.port.write_all(bytes)?;
        Ok(())
    }

    fn set_baud(&mut self, baud: u32) -> Result<(), LinkError> {
        use serialport::SerialPort;
        self.port
            .set_baud_rate(baud)
            .map_err(|e| LinkError::Baud(e.to_string()))?;
        self.baud = baud;
        Ok(())
    }

    fn baud(&self) -> Option<u32> {
        Some(self.baud)
    }
}

struct TcpLink {
    stream: TcpStream,
}

impl Link for TcpLink {
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, LinkError> {
        self.stream
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))))?;
        read_outcome(self.stream.read(buf))
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.stream.write_all(bytes)?;
        Ok(())
    }

    fn set_baud(&mut self, _baud: u32) -> Result<(), LinkError> {
        Err(LinkError::Baud("a TCP link has no baud rate".into()))
    }

    fn baud(&self) -> Option<u32> {
        None
    }
}
