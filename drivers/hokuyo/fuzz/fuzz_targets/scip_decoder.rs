//! Fuzzes everything the driver does with bytes from the sensor: the framer
//! over arbitrarily split input, reply parsing, scan decoding (with the
//! invariants a decoded scan must satisfy), PP / VV / II lines, and command
//! parsing (the emulator's side). docs/protocols.md §1.2–1.6.

#![no_main]

use hokuyo::codec::{self, Command, Framer, SensorParams};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if data.is_empty() {
        return;
    }
    // The first byte picks where reads are split and the expected count.
    let split = usize::from(data[0]) + 1;
    let expected = usize::from(data[0]) * 5;
    let bytes = &data[1..];
    let mut framer = Framer::new();
    let mut values = Vec::new();
    for chunk in bytes.chunks(split) {
        framer.push(chunk);
        while let Some(message) = framer.next_frame() {
            let Ok(message) = message else { continue };
            assert!(message.len() <= codec::MAX_FRAME + split);
            let Ok(frame) = codec::parse_frame(message) else {
                continue;
            };
            // The count the driver expects: from the echo of an MD/GD request
            // (as the device does), else from the first byte.
            let (bare, _) = codec::split_tag(frame.echo);
            let expected = match Command::parse(bare.get(..13.min(bare.len())).unwrap_or_default())
                .or_else(|_| Command::parse(bare))
            {
                Ok(Command::StreamDistances(r) | Command::GetDistances(r)) => r.values(),
                _ => expected,
            };
            for width in [2, 3, 4] {
                if let Ok(stamp) = codec::decode_scan(&frame, width, expected, &mut values) {
                    assert!(stamp < 1 << 24);
                    assert_eq!(values.len(), expected);
                    assert!(values.iter().all(|&v| v < 1 << (6 * width)));
                }
            }
            if let Ok(params) = SensorParams::from_frame(&frame) {
                assert!(params.dmin_mm < params.dmax_mm && params.amin <= params.amax);
                let _ = params.angle_step(f64::from(data[0]) - 128.0);
                let _ = params.step_angle_rad(params.amax);
            }
            for line in frame.lines() {
                let _ = codec::param_line(line);
                let _ = codec::checked_line(line);
            }
        }
    }
    let (bare, _) = codec::split_tag(bytes);
    if let Ok(command) = Command::parse(bare) {
        let mut line = Vec::new();
        command.encode(&mut line);
        line.pop();
        assert_eq!(Command::parse(&line).ok(), Some(command));
    }
});
