//! The ZED adapter as a process: `echelon node zed`, started by the launcher for
//! robot f1 (its camera mount, range and field of view from the P3-AT's URDF),
//! fed by the replay sender over real UDP on loopback. Asserted on the
//! `f1/leader_detection` messages the test receives and on the adapter's log.

use std::net::SocketAddr;
use std::time::Duration;

use interfaces::msg::LeaderDetection;
use interfaces::runtime::Subscription;
use interfaces::topic::names;
use zed::datagram::{self, Frame, MAX_LEN, Object};
use zed::replay::{CircleTrajectory, ReplaySender, camera_clock_ns};

use crate::support::{self, LaunchedStack, unique_domain, wait_until};

const TIMEOUT: Duration = Duration::from_secs(20);
const LISTENING: &str = "listening for detection datagrams on udp://";

fn manifest(name: &str) -> std::path::PathBuf {
    let urdf = support::repo().join("robots/p3at.urdf");
    support::write_manifest(
        name,
        &format!(
            r#"
name = "{name}"

[robots.f1]
urdf = "{urdf}"
leader = "leader"
start = {{ x_m = 0.0, y_m = 0.0, theta_deg = 0.0 }}

[robots.leader]
urdf = "{urdf}"
role = "leader"
start = {{ x_m = 2.0, y_m = 0.0, theta_deg = 0.0 }}

[process.zed]
kind = "zed"
robot = "f1"
[process.zed.params]
bind = "127.0.0.1:0"
camera_timeout_ms = 300
# Generous, so a loaded test machine never makes a good frame late; the stale
# case below is 10 s old.
max_frame_age_ms = 3000
"#,
            urdf = urdf.display()
        ),
    )
}

/// The measurement the adapter must produce for an object seen at `p` (camera
/// frame) with yaw `yaw` (camera frame), written out with plain trigonometry
/// from the URDF's mount: the body-frame position, its range and bearing, and
/// the heading = mount yaw + object yaw, eqs. (4.2), (5.3).
fn expected(mount: interfaces::geometry::Pose2, p: [f32; 3], yaw: f32) -> (f64, f64, f64) {
    let (x, y) = (f64::from(p[0]), f64::from(p[1]));
    let bx = mount.x + x * mount.theta.cos() - y * mount.theta.sin();
    let by = mount.y + x * mount.theta.sin() + y * mount.theta.cos();
    let heading = (mount.theta + f64::from(yaw) + std::f64::consts::PI)
        .rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    (bx.hypot(by), by.atan2(bx), heading)
}

/// Waits for the next message with a position (skipping "not seen" ones); more
/// than one at once means a datagram produced a detection it should not have.
fn next_with_position(sub: &Subscription<LeaderDetection>) -> Option<LeaderDetection> {
    let mut found: Vec<LeaderDetection> = Vec::new();
    wait_until(TIMEOUT, || {
        let _ = sub.wait_for_wakeup(Duration::from_millis(20));
        sub.for_each(|d| {
            if d.has_position() {
                found.push(*d);
            }
        })
        .unwrap();
        !found.is_empty()
    });
    assert!(found.len() <= 1, "more detections than frames: {found:?}");
    found.pop()
}

fn reseal(mut b: Vec<u8>) -> Vec<u8> {
    let body = b.len() - 4;
    let crc = datagram::crc32(&b[..body]);
    b[body..].copy_from_slice(&crc.to_le_bytes());
    b
}

fn close(what: &str, a: f64, b: f64) {
    // f32 on the wire: a few µm and µrad.
    assert!((a - b).abs() < 1e-5, "{what}: {a} vs {b}");
}

#[test]
fn zed_adapter_process_turns_udp_datagrams_into_leader_detections_and_refuses_bad_ones() {
    let domain = unique_domain("zed");
    let path = manifest("zed-adapter");
    let camera = sim::robot::load_robot(&support::repo().join("robots/p3at.urdf"))
        .unwrap()
        .camera
        .unwrap();
    let mut stack = LaunchedStack::launch(&path, &domain, &[]);
    let mut addr: Option<SocketAddr> = None;
    assert!(
        wait_until(TIMEOUT, || {
            addr = stack.drain_log().iter().find_map(|l| {
                let rest = &l[l.find(LISTENING)? + LISTENING.len()..];
                rest.split_whitespace().next()?.parse().ok()
            });
            addr.is_some()
        }),
        "the adapter never said where it listens: {:#?}",
        stack.log
    );
    let addr = addr.unwrap();
    assert!(addr.ip().is_loopback());
    let rt = support::test_runtime(&domain, "consumer");
    let sub = rt.subscribe(&names::LEADER_DETECTION.of("f1")).unwrap();
    let mut sender = ReplaySender::new(addr).unwrap();

    let leader = CircleTrajectory {
        center_m: [2.5, 0.0],
        radius_m: 0.5,
        rate_radps: 0.8,
        z_m: 0.1,
        id: 1,
    };
    let distractor = Object::at(99, [4.0, -1.2, 0.0]);
    let frame = |seq: u32, objects: &[Object]| {
        let send = camera_clock_ns();
        let mut f = Frame::new(seq, send - 20_000_000, send);
        for o in objects {
            f.push(*o).unwrap();
        }
        f
    };
    // Bad datagrams carry a decoy far from the trajectory: if one leaked
    // through, the next detection would be the decoy's.
    let decoy = Object::at(1, [4.9, 1.0, 0.0]);
    type Make = fn(&[u8], &[u8]) -> Vec<u8>;
    let bad: [(&str, Make); 8] = [
        ("oversized", |_, decoy| {
            let mut b = decoy.to_vec();
            b.resize(MAX_LEN + 100, 0);
            b
        }),
        ("malformed", |_, _| {
            b"{\"v\":1,\"seq\":5,\"objects\":[]}".to_vec()
        }),
        ("malformed", |_, decoy| decoy[..decoy.len() / 2].to_vec()),
        ("bad_checksum", |_, decoy| {
            let mut b = decoy.to_vec();
            b[40] ^= 0x04;
            b
        }),
        ("unsupported_version", |_, decoy| {
            let mut b = decoy.to_vec();
            b[3] = 2;
            reseal(b)
        }),
        ("non_finite", |_, decoy| {
            let mut b = decoy.to_vec();
            b[28 + 12..28 + 16].copy_from_slice(&f32::INFINITY.to_le_bytes());
            reseal(b)
        }),
        ("out_of_range", |_, decoy| {
            let mut b = decoy.to_vec();
            b[28 + 8..28 + 12].copy_from_slice(&150f32.to_le_bytes());
            reseal(b)
        }),
        ("duplicate", |good, _| good.to_vec()),
    ];

    // 40 frames of the leader; from frame 20 a second object is in view, and at
    // frame 25 the SDK renumbers the leader (1 -> 2). After every third good
    // frame, one bad datagram of the next kind.
    let mut bad_kinds = bad.iter();
    let mut newest = None;
    for k in 0..40u32 {
        let mut o = leader.object_at(f64::from(k) * 0.1);
        if k >= 25 {
            o.id = 2;
        }
        let objects: Vec<Object> = if k >= 20 {
            vec![distractor, o]
        } else {
            vec![o]
        };
        let f = frame(k, &objects);
        let good = ReplaySender::encode(&f);
        sender.send_bytes(&good).unwrap();
        let d = next_with_position(&sub)
            .unwrap_or_else(|| panic!("no detection for frame {k}: {:#?}", stack.drain_log()));
        let (rho, alpha, heading) = expected(camera.mount, o.position_m, o.yaw_rad.unwrap());
        close("range", d.range_m().unwrap(), rho);
        close("bearing", d.bearing_rad().unwrap(), alpha);
        close("heading", d.relative_heading_rad().unwrap(), heading);
        assert!((d.confidence() - 0.9).abs() < 1e-6);
        if k % 3 == 1
            && let Some((_, make)) = bad_kinds.next()
        {
            let mut decoyed = Frame::new(k, f.frame_time_ns, f.send_time_ns);
            decoyed.push(decoy).unwrap();
            sender
                .send_bytes(&make(&good, &ReplaySender::encode(&decoyed)))
                .unwrap();
        }
        newest = Some(f);
    }
    let newest = newest.unwrap();
    assert!(bad_kinds.next().is_none(), "every bad kind was sent");
    // A frame older than the newest (reordered) and one whose image is 10 s
    // old (stale), both with the decoy; then a good one.
    let mut reordered = Frame::new(
        newest.seq - 5,
        newest.frame_time_ns - 500_000_000,
        newest.send_time_ns - 500_000_000,
    );
    reordered.push(decoy).unwrap();
    sender.send_frame(&reordered).unwrap();
    let send = camera_clock_ns();
    let mut stale = Frame::new(newest.seq + 1, send - 10_000_000_000, send);
    stale.push(decoy).unwrap();
    sender.send_frame(&stale).unwrap();
    let mut o = leader.object_at(4.1);
    o.id = 2;
    sender
        .send_frame(&frame(newest.seq + 2, &[distractor, o]))
        .unwrap();
    let d = next_with_position(&sub).unwrap();
    close(
        "range after the refusals",
        d.range_m().unwrap(),
        expected(camera.mount, o.position_m, 0.0).0,
    );

    // The camera falls silent: "leader not seen" follows, and the log says why.
    let mut empties = 0;
    assert!(
        wait_until(TIMEOUT, || {
            let _ = sub.wait_for_wakeup(Duration::from_millis(20));
            sub.for_each(|d| {
                assert!(!d.has_position(), "a detection while the camera is silent");
                empties += 1;
            })
            .unwrap();
            empties >= 2 && stack.drain_log().iter().any(|l| l.contains("camera stale"))
        }),
        "no stale report: {:#?}",
        stack.log
    );
    // It comes back.
    let mut back = leader.object_at(5.0);
    back.id = 2;
    sender.send_frame(&frame(newest.seq + 3, &[back])).unwrap();
    let d = next_with_position(&sub).unwrap();
    close(
        "range when back",
        d.range_m().unwrap(),
        expected(camera.mount, back.position_m, 0.0).0,
    );

    stack.interrupt();
    let status = stack.wait_exit(TIMEOUT).expect("the launcher did not exit");
    let log = stack.log.join("\n");
    assert!(status.success(), "{log}");
    assert!(log.contains("camera back"), "{log}");
    assert!(log.contains("re-associated by position"), "{log}");
    // Every refusal counted by its reason, in the final report.
    let report = stack
        .log
        .iter()
        .rev()
        .find(|l| l.contains("frames accepted"))
        .unwrap_or_else(|| panic!("no final report: {log}"));
    for (reason, count) in [
        ("oversized", 1),
        ("malformed", 2),
        ("bad_checksum", 1),
        ("unsupported_version", 1),
        ("non_finite", 1),
        ("out_of_range", 1),
        ("stale", 1),
        ("reordered", 1),
        ("duplicate", 1),
    ] {
        assert!(
            report.contains(&format!("{reason} {count}")),
            "{reason}: expected {count} in {report}"
        );
    }
    assert!(report.contains("rejected 10 "), "{report}");
    assert!(report.contains("re-associations 1,"), "{report}");
}
