#!/usr/bin/env python3
"""Camera-side sender for the echelon `zed` adapter.

Runs on the computer the ZED is plugged into, next to the ZED SDK, and sends one
detection datagram (drivers/zed/DATAGRAM.md, format version 1) per camera frame
over UDP to the adapter -- also when nothing was detected, so that silence means
"the camera side is dead" (docs/protocols.md section 3.6).

Two detectors:

  --detector sdk    The ZED SDK's own object detection and tracking
                    (ZED 2, 2i, X, X Mini; not the first-generation ZED, whose SDK
                    has no object detection -- docs/protocols.md section 3.1).
                    Positions are the SDK's 3-D centroids; the SDK gives no yaw,
                    so the adapter publishes range and bearing without heading.
  --detector aruco  For any ZED, including the first generation: an ArUco marker
                    on the back of the leader, found with OpenCV in the left image;
                    its position from the ZED's depth (point cloud) at the marker's
                    centre, its yaw from the marker's pose (cv2.solvePnP), shifted
                    by --marker-offset to the leader's centre. This also gives the
                    relative heading of eq. (5.3).

Frames: the camera is opened with COORDINATE_SYSTEM.RIGHT_HANDED_Z_UP_X_FWD,
UNIT.METER and REFERENCE_FRAME.CAMERA (x forward, y left, z up, metres, from the
left lens; docs/protocols.md section 3.3), the frame the adapter expects.

Failures: a failed grab sends a grab-error heartbeat (at most 1 Hz); after
--reopen-after consecutive failures the camera is closed and opened again (a USB
camera that dropped off the bus, docs/protocols.md section 4.3 #4, #5). Run it
under a supervisor that restarts it (systemd `Restart=always`).

Not runnable without a ZED and its SDK (pyzed, CUDA). The packing code needs
neither: `python3 zed_sender.py --write-fixture FILE` writes a known frame, which
the Rust tests decode (drivers/zed/tests/fixtures/python_frame.bin).

Usage on the camera computer:

    python3 zed_sender.py --to 127.0.0.1:5560 --detector sdk
    python3 zed_sender.py --to 127.0.0.1:5560 --detector aruco --marker-id 7 \\
        --marker-size 0.15 --marker-offset 0.25
"""

import argparse
import math
import socket
import struct
import sys
import time
import zlib

VERSION = 1
MAGIC = b"ZOD"
MAX_OBJECTS = 24
AGE_UNKNOWN = 0xFFFFFFFF
FLAG_TRACKING = 1 << 0
FLAG_GRAB_ERROR = 1 << 1
OBJECT_FLAG_YAW = 1 << 0
MAX_POSITION_M = 100.0

# OBJECT_TRACKING_STATE as numbered in zed_msgs/Object.msg.
STATE_OFF, STATE_OK, STATE_SEARCHING, STATE_TERMINATE = 0, 1, 2, 3

_HEADER = struct.Struct("<3sBIQQBBH")  # 28 bytes
_OBJECT = struct.Struct("<iBBBB3f3f3ffI")  # 52 bytes


class Detection:
    """One object in the camera frame (x forward, y left, z up, metres)."""

    def __init__(self, obj_id, position, state=STATE_OK, confidence=100, label=0,
                 velocity=(math.nan,) * 3, dimensions=(math.nan,) * 3, yaw=None,
                 age_ms=None):
        self.obj_id = int(obj_id)
        self.position = tuple(float(v) for v in position)
        self.state = int(state)
        self.confidence = int(max(0, min(100, round(confidence))))
        self.label = int(label) & 0xFF
        self.velocity = tuple(float(v) for v in velocity)
        self.dimensions = tuple(float(v) for v in dimensions)
        self.yaw = None if yaw is None else float(yaw)
        self.age_ms = AGE_UNKNOWN if age_ms is None else int(age_ms)

    def valid(self):
        """What the adapter would refuse is not sent (it would cost the frame)."""
        if not all(math.isfinite(v) and abs(v) <= MAX_POSITION_M for v in self.position):
            return False
        if self.yaw is not None and not (math.isfinite(self.yaw) and abs(self.yaw) <= 2 * math.pi):
            return False
        return not any(math.isinf(v) for v in self.velocity + self.dimensions)


def pack_frame(seq, t_frame_ns, t_send_ns, detections, tracking=True, grab_error=False):
    """The datagram of one frame (DATAGRAM.md). Keeps the nearest MAX_OBJECTS."""
    objects = [d for d in detections if d.valid()]
    objects.sort(key=lambda d: math.hypot(d.position[0], d.position[1]))
    objects = objects[:MAX_OBJECTS]
    if grab_error:
        objects = []
    flags = (FLAG_TRACKING if tracking else 0) | (FLAG_GRAB_ERROR if grab_error else 0)
    t_send_ns = max(t_send_ns, t_frame_ns)
    body = _HEADER.pack(MAGIC, VERSION, seq & 0xFFFFFFFF, t_frame_ns, t_send_ns,
                        len(objects), flags, 0)
    for d in objects:
        body += _OBJECT.pack(
            d.obj_id, d.label, d.state, OBJECT_FLAG_YAW if d.yaw is not None else 0,
            d.confidence, *d.position, *d.velocity, *d.dimensions,
            d.yaw if d.yaw is not None else 0.0, d.age_ms)
    return body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def now_ns():
    """The camera host's clock, as the SDK stamps images (CLOCK_REALTIME)."""
    return time.time_ns()


# --------------------------------------------------------------------------------
# Detectors (need the ZED SDK)
# --------------------------------------------------------------------------------

def open_camera(sl, args, with_od):
    cam = sl.Camera()
    init = sl.InitParameters()
    init.camera_resolution = getattr(sl.RESOLUTION, args.resolution)
    init.camera_fps = args.fps
    init.coordinate_system = sl.COORDINATE_SYSTEM.RIGHT_HANDED_Z_UP_X_FWD
    init.coordinate_units = sl.UNIT.METER
    init.depth_maximum_distance = args.max_depth
    err = cam.open(init)
    if err != sl.ERROR_CODE.SUCCESS:
        raise RuntimeError(f"open the camera: {err}")
    if with_od:
        # Object tracking needs positional tracking (SDK requirement).
        cam.enable_positional_tracking(sl.PositionalTrackingParameters())
        od = sl.ObjectDetectionParameters()
        od.enable_tracking = True
        # SDK 4 names the enum OBJECT_DETECTION_MODEL, SDK 3 DETECTION_MODEL.
        models = getattr(sl, "OBJECT_DETECTION_MODEL", None) or sl.DETECTION_MODEL
        od.detection_model = getattr(models, args.model)
        err = cam.enable_object_detection(od)
        if err != sl.ERROR_CODE.SUCCESS:
            cam.close()
            raise RuntimeError(
                f"enable object detection: {err} (the first-generation ZED has none: "
                "use --detector aruco)")
    return cam


def sdk_state(sl, state):
    return {
        sl.OBJECT_TRACKING_STATE.OFF: STATE_OFF,
        sl.OBJECT_TRACKING_STATE.OK: STATE_OK,
        sl.OBJECT_TRACKING_STATE.SEARCHING: STATE_SEARCHING,
        sl.OBJECT_TRACKING_STATE.TERMINATE: STATE_TERMINATE,
    }.get(state, STATE_OFF)


class SdkDetector:
    """The SDK's object detection (ZED 2/2i/X)."""

    def __init__(self, sl, args):
        self.sl = sl
        self.objects = sl.Objects()
        self.od_runtime = sl.ObjectDetectionRuntimeParameters()
        self.od_runtime.detection_confidence_threshold = args.min_confidence

    def detect(self, cam):
        sl = self.sl
        cam.retrieve_objects(self.objects, self.od_runtime)
        out = []
        for o in self.objects.object_list:
            out.append(Detection(
                o.id, o.position, state=sdk_state(sl, o.tracking_state),
                confidence=o.confidence, label=int(o.label.value),
                velocity=o.velocity, dimensions=o.dimensions,
                # The SDK does not say whether an OK object was seen in this
                # frame or predicted (prediction_timeout, docs/protocols.md
                # section 3.2): age unknown.
                yaw=None, age_ms=None))
        return out


class ArucoDetector:
    """An ArUco marker on the leader (any ZED, including the first generation)."""

    def __init__(self, sl, args, cam):
        import cv2
        import numpy as np
        self.cv2, self.np, self.sl = cv2, np, sl
        self.args = args
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, args.aruco_dict))
        self.detector = cv2.aruco.ArucoDetector(dictionary, cv2.aruco.DetectorParameters())
        calib = cam.get_camera_information().camera_configuration.calibration_parameters.left_cam
        self.k = np.array([[calib.fx, 0, calib.cx], [0, calib.fy, calib.cy], [0, 0, 1]])
        h = args.marker_size / 2
        # Marker corners in the marker's frame (OpenCV order: TL, TR, BR, BL).
        self.corners3d = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float32)
        self.image = sl.Mat()
        self.cloud = sl.Mat()

    def detect(self, cam):
        cv2, np, sl = self.cv2, self.np, self.sl
        cam.retrieve_image(self.image, sl.VIEW.LEFT)
        cam.retrieve_measure(self.cloud, sl.MEASURE.XYZ)
        gray = cv2.cvtColor(self.image.get_data(), cv2.COLOR_BGRA2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        out = []
        if ids is None:
            return out
        for quad, marker_id in zip(corners, ids.flatten()):
            if self.args.marker_id >= 0 and marker_id != self.args.marker_id:
                continue
            u, v = quad[0].mean(axis=0)
            err, xyz = self.cloud.get_value(int(round(u)), int(round(v)))
            if err != sl.ERROR_CODE.SUCCESS or not all(math.isfinite(c) for c in xyz[:3]):
                continue  # no depth at the marker: not a detection
            ok, rvec, _ = cv2.solvePnP(self.corners3d, quad[0], self.k, None,
                                       flags=cv2.SOLVEPNP_IPPE_SQUARE)
            yaw = None
            if ok:
                rot, _ = cv2.Rodrigues(rvec)
                normal = rot[:, 2]  # out of the marker's face, optical frame (x right, y down, z fwd)
                # The marker faces backwards on the leader: the leader's forward
                # is -normal. Optical -> camera frame: x = z, y = -x.
                fx, fy = -normal[2], normal[0]
                yaw = math.atan2(fy, fx)
            x, y, z = (float(c) for c in xyz[:3])
            if yaw is not None:
                x += self.args.marker_offset * math.cos(yaw)
                y += self.args.marker_offset * math.sin(yaw)
            out.append(Detection(int(marker_id), (x, y, z), state=STATE_OFF,
                                 confidence=100, yaw=yaw, age_ms=0))
        return out


def run(args):
    import pyzed.sl as sl  # the ZED SDK's Python API; only needed here

    host, port = args.to.rsplit(":", 1)
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
    target = (host.strip("[]"), int(port))
    seq = 0
    failures = 0
    last_heartbeat = 0.0
    cam = open_camera(sl, args, with_od=args.detector == "sdk")
    detector = SdkDetector(sl, args) if args.detector == "sdk" else ArucoDetector(sl, args, cam)
    runtime = sl.RuntimeParameters()
    runtime.measure3D_reference_frame = sl.REFERENCE_FRAME.CAMERA
    print(f"sending {args.detector} detections to {args.to}", file=sys.stderr)
    while True:
        err = cam.grab(runtime)
        if err == sl.ERROR_CODE.SUCCESS:
            failures = 0
            t_frame = cam.get_timestamp(sl.TIME_REFERENCE.IMAGE).get_nanoseconds()
            detections = detector.detect(cam)
            data = pack_frame(seq, t_frame, now_ns(), detections,
                              tracking=args.detector == "sdk")
        else:
            failures += 1
            if failures >= args.reopen_after:
                print(f"grab failed {failures} times ({err}): re-opening the camera",
                      file=sys.stderr)
                cam.close()
                cam = open_camera(sl, args, with_od=args.detector == "sdk")
                if args.detector == "aruco":
                    detector = ArucoDetector(sl, args, cam)
                failures = 0
            if time.monotonic() - last_heartbeat < 1.0:
                continue
            last_heartbeat = time.monotonic()
            t = now_ns()
            data = pack_frame(seq, t, t, [], grab_error=True)
        sock.sendto(data, target)
        seq += 1


def write_fixture(path):
    """A known frame, decoded by the Rust tests (datagram.rs)."""
    detections = [
        Detection(3, (2.5, 0.25, -0.125), confidence=87, label=2,
                  velocity=(0.5, 0.0, math.nan), yaw=0.5, age_ms=0),
        Detection(9, (4.0, -1.0, 0.0), state=STATE_SEARCHING, confidence=40),
    ]
    with open(path, "wb") as f:
        f.write(pack_frame(41, 1_700_000_000_000_000_000, 1_700_000_000_020_000_000, detections))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--to", default="127.0.0.1:5560", help="the adapter's UDP address (HOST:PORT)")
    p.add_argument("--detector", choices=["sdk", "aruco"], default="sdk")
    p.add_argument("--model", default="MULTI_CLASS_BOX_FAST", help="SDK detection model")
    p.add_argument("--min-confidence", type=float, default=40.0)
    p.add_argument("--resolution", default="HD720")
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--max-depth", type=float, default=10.0, help="m (wrapper default, section 3.5)")
    p.add_argument("--aruco-dict", default="DICT_4X4_50")
    p.add_argument("--marker-id", type=int, default=-1, help="-1: every marker")
    p.add_argument("--marker-size", type=float, default=0.15, help="marker side (m)")
    p.add_argument("--marker-offset", type=float, default=0.0,
                   help="from the marker forward to the leader's centre (m)")
    p.add_argument("--reopen-after", type=int, default=30, help="consecutive grab failures")
    p.add_argument("--write-fixture", metavar="FILE", help="write a known datagram and exit")
    args = p.parse_args()
    if args.write_fixture:
        write_fixture(args.write_fixture)
        return 0
    run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
