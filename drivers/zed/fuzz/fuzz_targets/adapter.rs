//! The whole adapter on arbitrary datagram sequences: the input is cut into
//! datagrams (2-byte little-endian length, then that many bytes) arriving at
//! times advanced by a third byte. Whatever arrives, the adapter never panics,
//! and every detection it accepts is finite and inside its gates.
#![no_main]

use interfaces::geometry::Pose2;
use libfuzzer_sys::fuzz_target;
use zed::adapter::{Adapter, AdapterConfig};

fuzz_target!(|data: &[u8]| {
    let config = AdapterConfig {
        mount: Pose2::new(0.3, -0.15, 0.4),
        range_min_m: 0.5,
        range_max_m: 6.0,
        hfov_rad: 1.5,
        min_confidence: 0,
        label: None,
        leader_id: None,
        max_frame_age_ns: u64::MAX / 4,
        max_detection_age_ms: u32::MAX,
        reassociation_radius_m: 0.5,
        max_relative_speed_mps: 1.5,
        leader_timeout_ns: 1_000_000_000,
    };
    let reach = 6.0 + 0.3f64.hypot(0.15);
    let mut adapter = Adapter::new(config);
    let mut now: u64 = 1_000_000_000;
    let mut rest = data;
    while rest.len() >= 3 {
        let len = usize::from(u16::from_le_bytes([rest[0], rest[1]]));
        now += u64::from(rest[2]) * 1_000_000;
        rest = &rest[3..];
        let (datagram, tail) = rest.split_at(len.min(rest.len()));
        rest = tail;
        if let Ok(accepted) = adapter.on_datagram(datagram, now) {
            let d = accepted.detection;
            assert!(d.header.stamp_ns <= now);
            if let Some(r) = d.range_m() {
                assert!(r.is_finite() && r <= reach + 1e-6);
                assert!(d.bearing_rad().is_some_and(f64::is_finite));
            }
        }
    }
    let c = adapter.counters();
    assert!(c.accepted + c.rejected_total() > 0 || data.len() < 3);
});
