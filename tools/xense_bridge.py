#!/usr/bin/env python3
"""Serve one Xense visuotactile sensor to TacWAM over a Unix socket (bridge protocol v2).

The Xense SDK (`xensesdk`) is closed and Python/C++ only; this sidecar is the one place that
calls it. The Rust side (`tactile_io::xense::XenseBridge`) connects, asks for an image size,
and reads frames: a 32-byte little-endian header (magic XBF1, header length, flags, sequence
number, sensor time in ns, image height and width, payload length) followed by the rectified
RGB image, Force 35x20x3, Mesh3DFlow 35x20x3 and ForceResultant (6), all float32, in the
project's conventions: forces in N with pressing as +z (the SDK reports pressing as -z), mesh
flow in mm (the SDK's Mesh3DFlow is in cm), torques in N m about the pad centre. See
docs/hardware.md.

    python3 tools/xense_bridge.py --socket /tmp/xense-left.sock --serial OG000123 --image-size 112x64
    python3 tools/xense_bridge.py --socket /tmp/x.sock --fake synthetic --frames 90

The sensor is created once per run (the SDK takes its zero at creation), zeroed with the gel
free, and the socket appears only then; a client's `{"command": "rezero"}` line re-zeroes it.
Frames go out on the `--fps` grid of the SDK's capture times (`seq` is the slot: a gap is a
real drop), stamped with the capture time on this process's monotonic clock; the achieved rate
goes to stderr every 5 s. A serial that is not connected is reported to every client, with the
connected ones.

`--fake` serves generated frames without hardware or SDK (tests use it): `synthetic`, or one of
the malformed streams `bad-magic`, `nan`, `backwards`, `gap`, `short`, `wrong-size`. The real
mode needs `xensesdk` (2.2.x: wheels for CPython 3.9, 3.10 and 3.12) and numpy; tests run it
against `tools/fake_xensesdk`, a stand-in with the SDK's names, units and signs.
"""

import argparse
import json
import math
import os
import socket
import struct
import sys
import time

VERSION = 2
GRID = 35 * 20 * 3
HEADER = struct.Struct("<4sHHQQHHI")
assert HEADER.size == 32


def frame_bytes(seq, t_ns, h, w, image, force, flow, resultant, magic=b"XBF1", flags=0):
    floats = struct.pack("<%df" % (2 * GRID + 6), *force, *flow, *resultant)
    payload = bytes(image) + floats
    return HEADER.pack(magic, 32, flags, seq, t_ns, h, w, len(payload)) + payload


def synthetic(k, h, w):
    """A pressing blob that grows and shrinks: deterministic in k."""
    depth = max(0.0, math.sin(k / 15.0))
    image = bytearray(h * w * 3)
    for y in range(h):
        for x in range(w):
            r2 = ((y - h / 2) / (h / 4)) ** 2 + ((x - w / 2) / (w / 4)) ** 2
            v = int(120 + 100 * depth * math.exp(-r2))
            i = (y * w + x) * 3
            image[i:i + 3] = bytes((v, 110, 255 - v))
    force = [0.0] * GRID
    for n in range(700):
        force[n * 3 + 2] = 0.01 * depth
    flow = [0.001 * depth] * GRID
    resultant = [0.0, 0.0, 7.0 * depth, 0.0, 0.0, 0.0]
    return image, force, flow, resultant


def serve_fake(conn, h, w, mode, frames, fps):
    t0 = 1_000_000_000
    for k in range(frames):
        image, force, flow, resultant = synthetic(k, h, w)
        seq, t_ns, magic = k, t0 + int(k * 1e9 / fps), b"XBF1"
        if mode == "bad-magic" and k == 3:
            magic = b"XXXX"
        if mode == "nan" and k == 3:
            force[5] = float("nan")
        if mode == "backwards" and k == 3:
            t_ns = t0
        if mode == "gap" and k >= 3:
            seq = k + 2
        hh, ww = (h + 1, w) if (mode == "wrong-size" and k == 3) else (h, w)
        if hh != h:
            image = bytearray(hh * ww * 3)
        data = frame_bytes(seq, t_ns, hh, ww, image, force, flow, resultant, magic)
        if mode == "short" and k == 3:
            conn.sendall(data[: len(data) // 2])
            return
        conn.sendall(data)
        time.sleep(1.0 / fps if fps > 0 else 0)


# The project's conventions (docs/hardware.md, `tactile_io::payload`): forces in N with pressing
# as +z (the SDK's -z), mesh flow in mm (the SDK's cm), torques in N m about the pad centre
# computed from the force field in that convention.
SDK_TORQUE_CENTER_CM = (0.0, 1.557, 0.0)
FLAG_REZEROED = 1


def pad_lever(np, mesh_init):
    """Each node's in-plane offset from the pad centre, m, from the SDK's Mesh3DInit (cm)."""
    lever = (np.asarray(mesh_init, dtype=np.float64).reshape(35, 20, 3) - np.asarray(SDK_TORQUE_CENTER_CM)) * 0.01
    lever[..., 2] = 0.0
    return lever


def to_project(np, force, flow, resultant, lever):
    """SDK readings -> the project's: force z negated, flow cm -> mm, the wrench's forces from
    the SDK's resultant (z negated) and its torques r x F about the pad centre over the nodes,
    in metres (`lever`, [`pad_lever`]; the SDK's own torques are about the same centre in its units and signs)."""
    f = np.asarray(force, dtype=np.float64).reshape(35, 20, 3).copy()
    f[..., 2] *= -1.0
    m = np.asarray(flow, dtype=np.float64).reshape(35, 20, 3) * 10.0
    r = np.asarray(resultant, dtype=np.float64).reshape(6)
    torque = np.cross(lever, f).reshape(-1, 3).sum(axis=0)
    wrench = np.array([r[0], r[1], -r[2], torque[0], torque[1], torque[2]])
    return f.astype(np.float32).reshape(-1), m.astype(np.float32).reshape(-1), wrench.astype(np.float32)


class RealSensor:  # pragma: no cover - the SDK (or tools/fake_xensesdk) provides `xensesdk`
    """The SDK's sensor, created once per sidecar run at the served image size and zeroed with
    the gel free; `error` says why it could not be opened (a bad serial: the connected ones)."""

    def __init__(self, serial, h, w):
        import numpy as np
        from xensesdk import Sensor

        self.np, self.Sensor, self.sensor, self.error = np, Sensor, None, None
        try:
            # rectify_size is width first.
            self.sensor = Sensor.create(serial, rectify_size=(w, h))
        except ValueError as e:
            found = Sensor.scanSerialNumber()
            serials = sorted(found.keys() if isinstance(found, dict) else found)
            self.error = "cannot open Xense sensor %r (%s); connected: %s" % (
                serial, e, ", ".join(serials) if serials else "none")
            return
        self.sensor.calibrateSensor()
        (mesh_init,) = self.sensor.selectSensorInfo(Sensor.OutputType.Mesh3DInit)
        self.lever = pad_lever(np, mesh_init)

    def rezero(self):
        self.sensor.calibrateSensor()

    def read(self):
        """The next processed frame: (capture time s, RGB image, force, flow, wrench), or None."""
        T = self.Sensor.OutputType
        rect, force, flow, resultant, cap = self.sensor.selectSensorInfo(
            T.Rectify, T.Force, T.Mesh3DFlow, T.ForceResultant, T.CaptureTimeStamp)
        if rect is None or force is None or flow is None or resultant is None or cap is None:
            return None
        rgb = self.np.ascontiguousarray(rect[..., ::-1], dtype=self.np.uint8)
        f, m, r = to_project(self.np, force, flow, resultant, self.lever)
        return float(cap), rgb, f, m, r

    def release(self):
        if self.sensor is not None:
            self.sensor.release()


def serve_sensor(conn, sensor, h, w, fps, status_every_s=5.0):  # pragma: no cover - needs xensesdk
    """Frames on the `fps` grid of the SDK's capture times: a frame goes out when its capture
    time reaches a new slot, `seq` is that slot, so a gap in `seq` is a slot with no new frame
    (a real drop); the time stamp is the capture time on this process's monotonic clock. A
    `{"command": "rezero"}` line from the client re-zeroes the sensor (the gel must be free)."""
    import select

    first_cap, mono0, last_slot = None, None, -1
    sent, missed, t_status = 0, 0, time.monotonic()
    pending = b""
    rezeroed = False
    while True:
        readable, _, _ = select.select([conn], [], [], 0)
        if readable:
            chunk = conn.recv(4096)
            if not chunk:
                return
            pending += chunk
            while b"\n" in pending:
                line, pending = pending.split(b"\n", 1)
                try:
                    cmd = json.loads(line.decode() or "{}").get("command")
                except ValueError:
                    cmd = None
                if cmd == "rezero":
                    sensor.rezero()
                    rezeroed = True
        frame = sensor.read()
        if frame is None:
            continue
        cap, rgb, f, m, r = frame
        if first_cap is None:
            first_cap, mono0 = cap, time.monotonic_ns()
        slot = int(math.floor((cap - first_cap) * fps + 0.5))
        if slot <= last_slot:
            continue
        if last_slot >= 0:
            missed += slot - last_slot - 1
        last_slot = slot
        t_ns = mono0 + int(round((cap - first_cap) * 1e9))
        flags = FLAG_REZEROED if rezeroed else 0
        rezeroed = False
        conn.sendall(frame_bytes(slot, t_ns, h, w, rgb.tobytes(), f.tolist(), m.tolist(), r.tolist(), flags=flags))
        sent += 1
        now = time.monotonic()
        if now - t_status >= status_every_s:
            span = max(cap - first_cap, 1e-9)
            print("xense %s: %d frames in %.1f s (%.1f Hz of %.1f asked), %d slots missed" % (
                getattr(sensor.sensor, "serial", "?"), sent, span, sent / span, fps, missed), file=sys.stderr, flush=True)
            t_status = now


def read_line(conn, limit=4096):
    """One request line, read byte by byte so nothing after it is swallowed by a buffer."""
    out = bytearray()
    while len(out) < limit:
        b = conn.recv(1)
        if not b or b == b"\n":
            break
        out += b
    return out.decode()


def parse_size(text):
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError("%r: expected HEIGHTxWIDTH, e.g. 112x64" % text)
    if h <= 0 or w <= 0 or h > 4096 or w > 4096:
        raise argparse.ArgumentTypeError("%r: sides must be 1-4096 px" % text)
    return h, w


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--socket", required=True)
    ap.add_argument("--serial", default="")
    ap.add_argument("--image-size", type=parse_size, default=(112, 64),
                    help="HEIGHTxWIDTH of the rectified images the sensor serves (the SDK resizes: rectify_size)")
    ap.add_argument("--fake", choices=["synthetic", "bad-magic", "nan", "backwards", "gap", "short", "wrong-size"])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--fps", type=float, default=30.0, help="frames per second served (a grid on the capture times)")
    ap.add_argument("--once", action="store_true", help="serve one client, then exit")
    args = ap.parse_args()
    if args.fps <= 0:
        ap.error("--fps must be above 0")
    sensor = None
    if not args.fake:
        # Created once per run, before the socket exists: the SDK takes its zero at creation, so
        # reconnecting clients must not re-create it (and the hello goes out only when frames can
        # follow).
        sensor = RealSensor(args.serial, *args.image_size)
        if sensor.error:
            print("xense_bridge: %s" % sensor.error, file=sys.stderr, flush=True)
    if os.path.exists(args.socket):
        os.unlink(args.socket)
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    # Bind and listen under a temporary name, then rename: the socket path appears only once it
    # accepts connections, so a client that waits for the path never meets "connection refused".
    staging = "%s.%d.tmp" % (args.socket, os.getpid())
    srv.bind(staging)
    srv.listen(1)
    os.rename(staging, args.socket)
    print("listening on %s" % args.socket, file=sys.stderr, flush=True)
    try:
        while True:
            conn, _ = srv.accept()
            with conn:
                try:
                    serve_client(conn, args, sensor)
                except (BrokenPipeError, ConnectionResetError):
                    pass
            if args.once:
                return
    finally:
        if sensor is not None:
            sensor.release()


def refuse(conn, message):
    conn.sendall((json.dumps({"error": message}) + "\n").encode())


def serve_client(conn, args, sensor):
    try:
        req = json.loads(read_line(conn))
    except ValueError:
        return refuse(conn, "the request is not one JSON line")
    if req.get("version") != VERSION:
        return refuse(conn, "protocol version %d only (the client speaks %r)" % (VERSION, req.get("version")))
    h, w = int(req["image_height"]), int(req["image_width"])
    if sensor is not None:
        if sensor.error:
            return refuse(conn, sensor.error)
        if (h, w) != tuple(args.image_size):
            return refuse(conn, "this sidecar serves %d x %d images (--image-size), the client asked for %d x %d" % (
                args.image_size[0], args.image_size[1], h, w))
    name = args.serial or ("fake-" + (args.fake or "none"))
    hello = {"version": VERSION, "sensor": name, "fps": args.fps,
             "units": "force N (+z pressing), flow mm, torque N m about the pad centre"}
    conn.sendall((json.dumps(hello) + "\n").encode())
    if args.fake:
        serve_fake(conn, h, w, args.fake, args.frames, args.fps)
    else:
        serve_sensor(conn, sensor, h, w, args.fps)


if __name__ == "__main__":
    main()
