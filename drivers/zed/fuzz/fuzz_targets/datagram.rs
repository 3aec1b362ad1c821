//! The detection datagram parser on arbitrary bytes: it must never panic, and
//! whatever it accepts must survive re-encoding unchanged in meaning.
#![no_main]

use libfuzzer_sys::fuzz_target;
use zed::datagram::{MAX_LEN, decode, encode};

fuzz_target!(|data: &[u8]| {
    if let Ok(frame) = decode(data) {
        let mut buf = [0u8; MAX_LEN];
        let n = encode(&frame, &mut buf);
        // The codec is a bijection up to the unused yaw slot: re-decoding gives
        // the same frame, and re-encoding that gives the same bytes.
        let again = decode(&buf[..n]).expect("an accepted frame re-encodes to a valid datagram");
        let mut buf2 = [0u8; MAX_LEN];
        let n2 = encode(&again, &mut buf2);
        assert_eq!(&buf[..n], &buf2[..n2]);
        assert_eq!(n, data.len());
    }
});
