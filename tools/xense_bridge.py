#!/usr/bin/env python3
"""Serve one Xense visuotactile sensor to TacWAM over a Unix socket (bridge protocol v1).

The Xense SDK (`xensesdk`) is closed and Python/C++ only; this sidecar is the one place that
calls it. The Rust side (`tactile_io::xense::XenseBridge`) connects, asks for an image size,
and reads frames: a 32-byte little-endian header (magic XBF1, header length, flags, sequence
number, sensor time in ns, image height and width, payload length) followed by the rectified
RGB image, Force 35x20x3, Mesh3DFlow 35x20x3 and ForceResultant (6), all float32.
See docs/hardware.md.

    python3 tools/xense_bridge.py --socket /tmp/xense-left.sock --serial OG000123
    python3 tools/xense_bridge.py --socket /tmp/x.sock --fake synthetic --frames 90

`--fake` serves generated frames without hardware (tests use it): `synthetic`, or one of the
malformed streams `bad-magic`, `nan`, `backwards`, `gap`, `short`, `wrong-size`.
Only the standard library is needed for `--fake`; the real mode needs `xensesdk` and numpy.
"""

import argparse
import json
import math
import os
import socket
import struct
import sys
import time

GRID = 35 * 20 * 3
HEADER = struct.Struct("<4sHHQQHHI")
assert HEADER.size == 32


def frame_bytes(seq, t_ns, h, w, image, force, flow, resultant, magic=b"XBF1"):
    floats = struct.pack("<%df" % (2 * GRID + 6), *force, *flow, *resultant)
    payload = bytes(image) + floats
    return HEADER.pack(magic, 32, 0, seq, t_ns, h, w, len(payload)) + payload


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


def serve_sensor(conn, h, w, serial, fps):  # pragma: no cover - needs the hardware
    import numpy as np
    from xensesdk import Sensor

    sensor = Sensor.create(serial)
    types = (Sensor.OutputType.Rectify, Sensor.OutputType.Force, Sensor.OutputType.Mesh3DFlow,
             Sensor.OutputType.ForceResultant, Sensor.OutputType.TimeStamp)
    seq = 0
    try:
        while True:
            rect, force, flow, resultant, stamp = sensor.selectSensorInfo(*types)
            # Rectify is BGR 700x400: to RGB, nearest-neighbour resize to the requested size.
            rgb = np.ascontiguousarray(rect[..., ::-1])
            ys = (np.arange(h) * rgb.shape[0] // h).clip(0, rgb.shape[0] - 1)
            xs = (np.arange(w) * rgb.shape[1] // w).clip(0, rgb.shape[1] - 1)
            img = rgb[ys][:, xs].astype(np.uint8)
            f = np.asarray(force, dtype=np.float32).reshape(-1)
            m = np.asarray(flow, dtype=np.float32).reshape(-1)
            r = np.asarray(resultant, dtype=np.float32).reshape(-1)
            t_ns = int(float(stamp) * 1e9)
            conn.sendall(frame_bytes(seq, t_ns, h, w, img.tobytes(), f, m, r))
            seq += 1
    finally:
        sensor.release()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--socket", required=True)
    ap.add_argument("--serial", default="")
    ap.add_argument("--fake", choices=["synthetic", "bad-magic", "nan", "backwards", "gap", "short", "wrong-size"])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--once", action="store_true", help="serve one client, then exit")
    args = ap.parse_args()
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
    while True:
        conn, _ = srv.accept()
        with conn:
            try:
                req = json.loads(conn.makefile("r").readline())
                if req.get("version") != 1:
                    conn.sendall(b'{"error": "protocol version 1 only"}\n')
                    continue
                h, w = int(req["image_height"]), int(req["image_width"])
                name = args.serial or ("fake-" + (args.fake or "none"))
                conn.sendall((json.dumps({"version": 1, "sensor": name, "fps": args.fps}) + "\n").encode())
                if args.fake:
                    serve_fake(conn, h, w, args.fake, args.frames, args.fps)
                else:
                    serve_sensor(conn, h, w, args.serial, args.fps)
            except (BrokenPipeError, ConnectionResetError):
                pass
        if args.once:
            return


if __name__ == "__main__":
    main()
