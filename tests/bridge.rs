//! The bridge against the real protocol: a Zenoh peer in this test sends it
//! frames on the wire, good and bad, and the stack's shared memory shows what
//! got through (docs/architecture.md §9).

use std::process::Command;
use std::time::Duration;

use interfaces::msg::{
    BaseState, BridgeStatus, BridgeTopicStats, Header, raw_bytes, type_fingerprint,
};
use interfaces::runtime::monotonic_ns;
use interfaces::topic::names;
use zenoh::Wait;

use crate::support::{self, LaunchedStack, unique_domain, wait_until};

const WAIT: Duration = Duration::from_secs(20);

/// A frame as the exporting bridge writes it (nodes/bridge, `FrameHeader`).
fn frame(fingerprint: u64, seq: u64, clock_offset_ns: i64, body: &[u8]) -> Vec<u8> {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    let mut head = [0u8; bridge::FRAME_HEADER_LEN];
    bridge::FrameHeader {
        fingerprint,
        seq,
        sent_ns: wall,
        clock_offset_ns,
    }
    .encode(&mut head);
    let mut out = head.to_vec();
    out.extend_from_slice(body);
    out
}

fn this_hosts_clock_offset() -> i64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i128;
    (wall - monotonic_ns() as i128) as i64
}

#[test]
fn a_bridge_publishes_whole_messages_only_and_counts_what_it_refused() {
    let domain = unique_domain("bridge");
    let port = support::free_loopback_port();
    let rt = support::test_runtime(&domain, "test");
    let base = rt.subscribe(&names::BASE.of("leader")).unwrap();
    let status = rt.subscribe(&names::BRIDGE_STATUS.of("b")).unwrap();

    let mut node = Command::new(support::echelon());
    node.args(["node", "bridge", "--name", "b-bridge", "--domain"])
        .arg(domain.name())
        .arg("--params")
        .arg(format!(
            "name = \"b\"\nlisten = [\"tcp/127.0.0.1:{port}\"]\nstatus_interval_ms = 50\n\
             import = [{{ from = \"x\", topics = [\"leader/base\"] }}]"
        ));
    let mut bridge = LaunchedStack::spawn(node);

    // This test is bridge "x": it offers leader/base, and the bridge opens
    // the topic's publisher in the domain.
    let mut config = zenoh::Config::default();
    config
        .insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    config
        .insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let session = zenoh::open(config).wait().unwrap();
    let _offer = session
        .liveliness()
        .declare_token("echelon/alive/x/leader/base")
        .wait()
        .unwrap();
    assert!(
        wait_until(WAIT, || base.port_counts().0 == 1),
        "the bridge never opened leader/base: {:#?}",
        bridge.drain_log()
    );

    let fingerprint = type_fingerprint::<BaseState>();
    let offset = this_hosts_clock_offset();
    let mut good = BaseState::default();
    let stamp = monotonic_ns();
    good.header = Header::new(stamp);
    good.header.seq = 7;
    let body = raw_bytes(&good);
    let publisher = session
        .declare_publisher("echelon/data/x/leader/base")
        .wait()
        .unwrap();
    let bad: Vec<Vec<u8>> = vec![
        b"hello".to_vec(),                                      // no frame at all
        frame(fingerprint ^ 1, 0, offset, body),                // another message type
        frame(fingerprint, 1, offset, &body[..body.len() - 1]), // one byte short
        {
            let mut f = frame(fingerprint, 2, offset, body);
            f[0] = b'X'; // another protocol
            f
        },
    ];
    // The good one goes last: once it is through, the bad ones were handled.
    let mut received = Vec::new();
    let delivered = wait_until(WAIT, || {
        for f in &bad {
            publisher.put(f.clone()).wait().unwrap();
        }
        publisher
            .put(frame(fingerprint, 3, offset, body))
            .wait()
            .unwrap();
        base.for_each(|m| received.push(*m)).unwrap();
        !received.is_empty()
    });
    assert!(
        delivered,
        "no message came through: {:#?}",
        bridge.drain_log()
    );
    for m in &received {
        assert_eq!(m.header.seq, 7, "the header travels as it was sent");
        assert_eq!(
            m.header.stamp_ns, stamp,
            "on one host the stamp stays as it was"
        );
        assert_eq!(
            raw_bytes(m)[8..],
            body[8..],
            "the rest of the message is untouched"
        );
    }

    // The status counts the refused frames and the good ones.
    let mut stats = None::<BridgeTopicStats>;
    let counted = wait_until(WAIT, || {
        status
            .for_each(|s: &BridgeStatus| {
                stats = s
                    .topics()
                    .iter()
                    .find(|t| t.topic.as_str() == "leader/base")
                    .copied();
            })
            .unwrap();
        stats.is_some_and(|t| t.rejected >= 4 && t.sent >= 1)
    });
    let stats = stats.expect("no bridge status");
    assert!(counted, "status: {stats:?}");
    assert_eq!(stats.direction, BridgeTopicStats::IMPORT);
    assert_eq!(stats.alive, 1);
    drop(publisher);
    let _ = session.close().wait();
    bridge.interrupt();
    let exit = bridge.wait_exit(WAIT).expect("the bridge did not stop");
    assert!(exit.success(), "the bridge failed: {:#?}", bridge.log);
}

#[test]
fn a_bridge_reconnects_by_itself_when_the_far_side_crashes_and_restarts() {
    let domain = unique_domain("rebridge");
    let port = support::free_loopback_port();
    // The leader's bridge listens and is restarted when it dies; the
    // follower's connects to it, as in launch/robot/*.toml.
    let manifest = support::write_manifest(
        &format!("rebridge-{port}"),
        &format!(
            r#"name = "rebridge"
mode = "realtime"

[process.leader-bridge]
kind = "bridge"
restart = {{ policy = "on-failure", max_restarts = 3, backoff_ms = 200, max_backoff_ms = 1000 }}
[process.leader-bridge.params]
name = "leader"
listen = ["tcp/127.0.0.1:{port}"]
export = ["leader/base"]
lease_ms = 500

[process.f1-bridge]
kind = "bridge"
domain = "f1"
after = ["leader-bridge"]
[process.f1-bridge.params]
name = "f1"
connect = ["tcp/127.0.0.1:{port}"]
import = [{{ from = "leader", topics = ["leader/base"] }}]
lease_ms = 500
"#
        ),
    );
    let mut stack = LaunchedStack::launch(&manifest, &domain, &[]);
    let near = support::test_runtime(&domain, "test-leader");
    let far_domain = domain.sub("f1").unwrap();
    let far = support::test_runtime(&far_domain, "test-f1");
    let mut source = near.publish(&names::BASE.of("leader")).unwrap();
    let sink = far.subscribe(&names::BASE.of("leader")).unwrap();

    // Sends until a message sent from now on arrives on the far side.
    let crosses = |source: &mut interfaces::runtime::Publication<BaseState>| {
        let first = source.next_seq();
        wait_until(WAIT, || {
            source.publish(&BaseState::default()).unwrap();
            let mut arrived = false;
            sink.for_each(|m| arrived |= m.header.seq >= first).unwrap();
            arrived
        })
    };
    assert!(
        crosses(&mut source),
        "nothing crossed: {:#?}",
        stack.drain_log()
    );

    let pid: i32 = stack
        .drain_log()
        .iter()
        .find_map(|line| {
            let (_, rest) = line.split_once("leader-bridge ready (pid ")?;
            rest.split(')').next()?.parse().ok()
        })
        .expect("no `leader-bridge ready (pid N)` line");
    // SAFETY: kill(2) on a process this test's stack started.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    assert!(
        wait_until(WAIT, || !support::pid_alive(pid as u32)),
        "the leader's bridge did not die"
    );

    // The supervisor restarts the leader's bridge; the follower's reconnects
    // by itself, the offer returns, and messages cross again.
    assert!(
        crosses(&mut source),
        "nothing crossed after the restart: {:#?}",
        stack.drain_log()
    );
    stack.interrupt();
    let exit = stack.wait_exit(WAIT).expect("the stack did not stop");
    assert!(exit.success(), "the stack failed: {:#?}", stack.log);
}
