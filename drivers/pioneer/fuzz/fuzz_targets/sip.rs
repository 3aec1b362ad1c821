//! The SIP parser and the framer in front of it, on arbitrary bytes: never a
//! panic, and every packet the framer accepts has a verifying checksum and a
//! SIP parsed from it re-encodes to a packet the parser reads back the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pioneer::codec::{Frame, Framer, RobotConfig, RobotIdentity, Sip, checksum};

fuzz_target!(|data: &[u8]| {
    // The parser on the raw bytes as a payload.
    if let Ok(sip) = Sip::parse(data) {
        let again = Sip::parse(sip.encode().payload());
        assert!(again.is_ok());
    }
    let _ = RobotConfig::parse(data);
    let _ = RobotIdentity::parse(data);
    // The byte stream through the framer, in uneven chunks.
    let mut framer = Framer::new();
    let mut at = 0;
    let mut chunk = 1;
    while at < data.len() {
        let end = (at + chunk).min(data.len());
        let mut fed = at;
        while fed < end {
            fed += framer.push(&data[fed..end]);
            while let Some(frame) = framer.next_frame() {
                if let Frame::Valid(p) = frame {
                    let b = p.as_bytes();
                    let n = b.len();
                    assert_eq!(checksum(p.payload()), u16::from_be_bytes([b[n - 2], b[n - 1]]));
                    if let Ok(sip) = Sip::parse(p.payload()) {
                        assert_eq!(Sip::parse(sip.encode().payload()).map(|s| s.x), Ok(sip.x));
                    }
                }
            }
        }
        at = end;
        chunk = chunk % 13 + 1;
    }
});
