use super::*;

fn params(toml_text: &str) -> BridgeParams {
    toml::from_str(toml_text).unwrap()
}

const FOLLOWER: &str = r#"
name = "f1"
connect = ["tcp/127.0.0.1:7447"]
export = ["f1/leader_estimate", "f1/cmd"]
import = [{ from = "leader", topics = ["leader/base"] }]
"#;

#[test]
fn a_follower_bridge_resolves_its_routes_and_keys() {
    let p = params(FOLLOWER);
    p.validate().unwrap();
    let routes = p.routes();
    assert_eq!(routes.len(), 3);
    assert_eq!(routes[0].topic, "f1/leader_estimate");
    assert_eq!(routes[1].direction, Direction::Export);
    assert_eq!(routes[1].data_key, "echelon/data/f1/f1/cmd");
    assert_eq!(routes[2].direction, Direction::Import);
    assert_eq!(routes[2].data_key, "echelon/data/leader/leader/base");
    assert_eq!(routes[2].offer_key, "echelon/alive/leader/leader/base");
    assert_eq!(p.sources().into_iter().collect::<Vec<_>>(), ["leader"]);
}

#[test]
fn unknown_keys_and_topics_are_refused_by_name() {
    let e = toml::from_str::<BridgeParams>("name = \"a\"\nconect = []").unwrap_err();
    assert!(e.to_string().contains("conect"), "{e}");
    let mut p = params(FOLLOWER);
    p.export.push("f1/bass".into());
    let e = p.validate().unwrap_err();
    assert!(e.to_string().contains("f1/bass"), "{e}");
    assert!(e.to_string().contains("export"), "{e}");
}

#[test]
fn the_ground_truth_never_crosses() {
    let mut p = params(FOLLOWER);
    p.export.push(
        interfaces::topic::names::CLOCK
            .name()
            .to_string()
            .replace("clock", "truth"),
    );
    assert!(matches!(p.validate(), Err(ParamsError::Truth(_))));
}

#[test]
fn a_topic_both_sent_and_received_is_refused() {
    // It would come back to where it came from, forever.
    let mut p = params(FOLLOWER);
    p.export.push("leader/base".into());
    let e = p.validate().unwrap_err();
    assert!(
        matches!(e, ParamsError::Duplicate { ref topic, .. } if topic == "leader/base"),
        "{e}"
    );
}

#[test]
fn a_bridge_needs_something_to_carry_and_someone_to_meet() {
    let mut p = params(FOLLOWER);
    p.connect.clear();
    assert_eq!(p.validate(), Err(ParamsError::NoEndpoint));
    p.multicast_scouting = true;
    p.validate().unwrap();
    let mut p = params(FOLLOWER);
    p.export.clear();
    p.import.clear();
    assert_eq!(p.validate(), Err(ParamsError::Nothing));
    for bad in ["127.0.0.1:7447", "tcp/", "tcp/1\"2"] {
        let mut p = params(FOLLOWER);
        p.connect = vec![bad.into()];
        assert!(
            matches!(p.validate(), Err(ParamsError::Endpoint(_))),
            "{bad}"
        );
    }
    let mut p = params(FOLLOWER);
    p.name = "f 1".into();
    assert!(matches!(p.validate(), Err(ParamsError::Name(_))));
    p.name = "f1".into();
    p.outage = Some(Outage {
        at_s: 10.0,
        for_s: 0.0,
    });
    assert!(matches!(p.validate(), Err(ParamsError::Outage(_))));
}

#[test]
fn frames_round_trip_and_refuse_what_does_not_fit() {
    let header = FrameHeader {
        fingerprint: 0x1234_5678_9abc_def0,
        seq: 41,
        sent_ns: 1_700_000_000_000_000_000,
        clock_offset_ns: -5,
    };
    let mut frame = vec![0u8; FRAME_HEADER_LEN];
    let mut head = [0u8; FRAME_HEADER_LEN];
    header.encode(&mut head);
    frame.copy_from_slice(&head);
    frame.extend_from_slice(&[7u8; 96]);
    let (back, body) = FrameHeader::decode(&frame, header.fingerprint, 96).unwrap();
    assert_eq!(back, header);
    assert_eq!(body, &[7u8; 96][..]);

    assert_eq!(
        FrameHeader::decode(&frame, header.fingerprint, 95),
        Err(FrameError::Length {
            got: 96,
            expected: 95
        })
    );
    assert!(matches!(
        FrameHeader::decode(&frame, 1, 96),
        Err(FrameError::Type { .. })
    ));
    assert_eq!(
        FrameHeader::decode(&frame[..10], header.fingerprint, 96),
        Err(FrameError::Short(10))
    );
    let mut other = frame.clone();
    other[0] = b'X';
    assert_eq!(
        FrameHeader::decode(&other, header.fingerprint, 96),
        Err(FrameError::Magic)
    );
}

#[test]
fn counters_count_sequence_gaps_as_drops_and_summarise_latency() {
    let route = params(FOLLOWER).routes().remove(2);
    let mut c = TopicCounters::new(&route);
    let src = SourceName::new("sim").unwrap();
    for seq in [0, 1, 2, 5, 6] {
        c.received(src, seq);
    }
    assert_eq!(c.stats().received, 5);
    assert_eq!(c.stats().dropped, 2, "3 and 4 are missing");
    // A new link starts its numbering again: no false drops.
    c.forget_sequence();
    c.received(src, 0);
    assert_eq!(c.stats().dropped, 2);

    for ns in 1..=100u64 {
        c.latency(ns * 1000);
    }
    let mut scratch = [0u64; 1024];
    let stats = c.take_stats(&mut scratch);
    assert_eq!(stats.latency_p50_ns, 51_000);
    assert_eq!(stats.latency_p99_ns, 99_000);
    assert_eq!(stats.latency_max_ns, 100_000);
    assert_eq!(stats.topic.as_str(), "leader/base");
    assert_eq!(stats.direction, interfaces::msg::BridgeTopicStats::IMPORT);
    // Latencies are per status interval.
    assert_eq!(c.take_stats(&mut scratch).latency_max_ns, 0);
}

#[test]
fn the_outage_window_is_in_stack_time() {
    let o = Some(Outage {
        at_s: 40.0,
        for_s: 2.0,
    });
    assert!(!in_outage(o, 39_999_000_000));
    assert!(in_outage(o, 40_000_000_000));
    assert!(in_outage(o, 41_900_000_000));
    assert!(!in_outage(o, 42_000_000_000));
    assert!(!in_outage(None, 41_000_000_000));
}

#[test]
fn stamps_cross_hosts_through_their_wall_clocks() {
    // Sender booted 100 s after the epoch of its wall clock; receiver 40 s.
    let (sender, receiver) = (100_000_000_000i64, 40_000_000_000i64);
    // Stamped 5 s after the sender's boot = 105 s wall = 65 s of the receiver.
    assert_eq!(restamp(5_000_000_000, sender, receiver), 65_000_000_000);
    // One host: unchanged, even though its offset was read at two instants.
    assert_eq!(restamp(123, sender, sender), 123);
    assert_eq!(restamp(123, sender, sender + 800), 123);
    // Never below zero.
    assert_eq!(restamp(1, 0, 10_000_000), 0);
}
