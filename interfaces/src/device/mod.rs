//! What the device drivers share (docs/architecture.md §7): where a driver finds
//! its device ([`DeviceLink`]: a serial `device` or a `tcp` address, and a baud
//! rate), and, for their emulators (feature `test-support`), a pseudo-terminal
//! behind a stable link ([`pty`]).

#[cfg(feature = "test-support")]
pub mod pty;

use serde::{Deserialize, Serialize};

/// The `device` / `tcp` / `baud` parameters of a driver whose device is on a
/// serial port or behind a TCP socket, `BAUD` the driver's default baud rate.
/// A driver's parameters take it with `#[serde(flatten)]`, so a manifest writes
/// the three keys beside the driver's own. Give exactly one of `device` and
/// `tcp` ([`DeviceLink::validate`]).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Serialize)]
pub struct DeviceLink<const BAUD: u32> {
    /// Serial device, best a stable `/dev/serial/by-id/…` link.
    #[serde(default)]
    pub device: Option<String>,
    /// `host[:port]`; the driver's port if none is given (a bare IPv6 address
    /// is bracketed: `[::1]`).
    #[serde(default)]
    pub tcp: Option<String>,
    /// Serial baud rate (ignored over TCP).
    #[serde(default = "default_baud::<BAUD>")]
    pub baud: u32,
}

fn default_baud<const BAUD: u32>() -> u32 {
    BAUD
}

/// A [`DeviceLink`] that cannot be opened.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceLinkError {
    #[error("give exactly one of `device` (serial) and `tcp` (address)")]
    Endpoint,
    #[error("baud must be > 0")]
    Baud,
}

/// Where a [`DeviceLink`] leads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkTarget {
    /// A serial device at a baud rate.
    Serial { path: String, baud: u32 },
    /// A TCP address `host:port`.
    Tcp { address: String },
}

impl<const BAUD: u32> DeviceLink<BAUD> {
    /// A serial device at the default baud rate.
    pub fn serial(path: &str) -> Self {
        DeviceLink {
            device: Some(path.to_owned()),
            tcp: None,
            baud: BAUD,
        }
    }

    /// A TCP address.
    pub fn tcp(address: &str) -> Self {
        DeviceLink {
            device: None,
            tcp: Some(address.to_owned()),
            baud: BAUD,
        }
    }

    /// Exactly one of `device` and `tcp`, neither empty, and a baud rate.
    pub fn validate(&self) -> Result<(), DeviceLinkError> {
        if self.device.is_some() == self.tcp.is_some()
            || self.device.as_deref().is_some_and(str::is_empty)
            || self.tcp.as_deref().is_some_and(str::is_empty)
        {
            return Err(DeviceLinkError::Endpoint);
        }
        if self.baud == 0 {
            return Err(DeviceLinkError::Baud);
        }
        Ok(())
    }

    /// Where to connect: a TCP address without a port gets `default_port`.
    pub fn target(&self, default_port: u16) -> Result<LinkTarget, DeviceLinkError> {
        match (&self.device, &self.tcp) {
            (Some(path), None) => Ok(LinkTarget::Serial {
                path: path.clone(),
                baud: self.baud,
            }),
            (None, Some(address)) => Ok(LinkTarget::Tcp {
                address: with_port(address, default_port),
            }),
            _ => Err(DeviceLinkError::Endpoint),
        }
    }
}

impl<const BAUD: u32> Default for DeviceLink<BAUD> {
    /// Neither a device nor an address yet (not valid until one is given).
    fn default() -> Self {
        DeviceLink {
            device: None,
            tcp: None,
            baud: BAUD,
        }
    }
}

/// `address`, with `:port` appended unless it has a port (`[::1]` has none,
/// `[::1]:5` and `host:5` have one).
fn with_port(address: &str, port: u16) -> String {
    let has_port = address.rsplit_once(':').is_some_and(|(host, p)| {
        !host.ends_with(':') && p.parse::<u16>().is_ok() && !address.ends_with(']')
    });
    if has_port {
        address.to_owned()
    } else {
        format!("{address}:{port}")
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    type Link = DeviceLink<9600>;

    #[test]
    fn exactly_one_endpoint_is_valid() {
        assert_eq!(Link::default().validate(), Err(DeviceLinkError::Endpoint));
        assert!(Link::serial("/dev/ttyUSB0").validate().is_ok());
        assert!(Link::tcp("localhost").validate().is_ok());
        let both = Link {
            tcp: Some("b".into()),
            ..Link::serial("a")
        };
        assert_eq!(both.validate(), Err(DeviceLinkError::Endpoint));
        assert_eq!(Link::serial("").validate(), Err(DeviceLinkError::Endpoint));
        let no_baud = Link {
            baud: 0,
            ..Link::serial("a")
        };
        assert_eq!(no_baud.validate(), Err(DeviceLinkError::Baud));
    }

    #[test]
    fn the_baud_rate_defaults_to_the_drivers() {
        let link: DeviceLink<115_200> =
            serde_json::from_str(r#"{"device": "/dev/ttyACM0"}"#).unwrap();
        assert_eq!(link.baud, 115_200);
        assert_eq!(
            link.target(1).unwrap(),
            LinkTarget::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 115_200
            }
        );
        let link: Link = serde_json::from_str(r#"{"device": "a", "baud": 38400}"#).unwrap();
        assert_eq!(link.baud, 38400);
    }

    #[test]
    fn a_tcp_address_without_port_gets_the_drivers() {
        let address = |a: &str| match Link::tcp(a).target(10940).unwrap() {
            LinkTarget::Tcp { address } => address,
            LinkTarget::Serial { .. } => String::new(),
        };
        assert_eq!(address("192.168.0.10"), "192.168.0.10:10940");
        assert_eq!(address("192.168.0.10:1234"), "192.168.0.10:1234");
        assert_eq!(address("localhost"), "localhost:10940");
        assert_eq!(address("[::1]"), "[::1]:10940");
        assert_eq!(address("[::1]:5"), "[::1]:5");
    }
}
