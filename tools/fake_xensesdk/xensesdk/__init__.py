"""A stand-in for the Xense SDK (`xensesdk`) for tests: the names, shapes, units, signs and
start-up behaviour of the real SDK as its documentation and the SDK itself define them, with a
simulated gel instead of a camera. It lets `tools/xense_bridge.py` run its real path (the one
that calls the SDK) without hardware; put this folder first on PYTHONPATH.

What it reproduces (each is a convention the bridge must convert or cope with):
- `Sensor.create(cam_id, config_path=None, api=None, check_serial=True, rectify_size=None,
  mac_addr=None)`: a serial that is not connected raises `ValueError("Bad serial number")`;
  creating takes a while (`FAKE_XENSE_CREATE_S`, default 0.8 s) and takes the SDK's zero
  (its reference) from the live gel, so a gel touched at creation reads the release as a pull.
- `Sensor.scanSerialNumber()`: the connected serials (`FAKE_XENSE_SERIALS`, comma-separated).
- `selectSensorInfo(*types)`: `Rectify` BGR uint8 `(700, 400, 3)`, or `rectify_size=(w, h)`
  (width first) as `(h, w, 3)`; `Force` `(35, 20, 3)` N per node and `ForceResultant` `(6,)`
  with pressing as **negative z** and torques about the pad centre `(0, 1.557, 0)` cm;
  `Mesh3DInit` and `Mesh3DFlow` `(35, 20, 3)` in **centimetres** (x +-0.865, y 0.10-3.01);
  `TimeStamp` the wall clock after processing, s; `CaptureTimeStamp` the camera's capture
  time, s, on the camera's own clock. The camera runs at 60 Hz; the processing pipeline at
  `FAKE_XENSE_PROC_HZ` (default 21.7, what the pipeline reached on a laptop CPU), so frames
  are skipped between calls and the call blocks until the next processed frame.
- `calibrateSensor()`: takes a new zero (the gel must be free); `release()`.

The simulated gel presses and releases a blob periodically (`FAKE_XENSE_PERIOD_S`, default 1 s):
depth `max(0, sin(2 pi t / period - pi / 2))` mm (at rest for the first quarter period) at `BLOB_CENTER_CM` (x 0.3, y 2.0 cm: 3 mm and 4.43 mm
off the pad centre), pushed along +y as well; with
`FAKE_XENSE_TOUCHED_AT_CREATE=1` it is held 1 mm deep while `create` runs.
"""

import enum
import math
import os
import time

import numpy as np

ROWS, COLS = 35, 20
CAMERA_HZ = 60.0
TORQUE_CENTER_CM = (0.0, 1.557, 0.0)
# Where the simulated blob presses, cm in the SDK's mesh frame: off the pad centre, so that its
# torques about the centre are not zero.
BLOB_CENTER_CM = (0.3, 2.0)
_PEAK_N_PER_MM = 0.05
_SHEAR = 0.3


def _env(name, default):
    return os.environ.get("FAKE_XENSE_" + name, default)


def _mesh_init():
    m = np.zeros((ROWS, COLS, 3), np.float32)
    m[..., 0] = np.linspace(-0.865, 0.865, COLS)[None, :]
    m[..., 1] = np.linspace(0.10, 3.01, ROWS)[:, None]
    return m


class Sensor:
    class OutputType(enum.Enum):
        Rectify = 1
        Difference = 2
        Depth = 3
        Force = 4
        ForceNorm = 5
        ForceResultant = 6
        Marker2D = 7
        Mesh3D = 8
        Mesh3DInit = 9
        Mesh3DFlow = 10
        TimeStamp = 11
        CaptureTimeStamp = 12

    @staticmethod
    def scanSerialNumber():
        return {s: i for i, s in enumerate(x for x in _env("SERIALS", "OG000001").split(",") if x)}

    @classmethod
    def create(cls, cam_id=0, config_path=None, api=None, check_serial=True, rectify_size=None, mac_addr=None):
        if check_serial and str(cam_id) not in cls.scanSerialNumber():
            raise ValueError("Bad serial number")
        s = cls(str(cam_id), rectify_size)
        time.sleep(float(_env("CREATE_S", "0.8")))
        s._reference = s._depth_mm(time.monotonic())
        s._created = time.monotonic()
        return s

    def __init__(self, serial, rectify_size):
        self.serial = serial
        self._rectify_wh = tuple(rectify_size) if rectify_size else (400, 700)
        self._start = time.monotonic()
        self._created = None
        self._reference = 0.0
        self._period = float(_env("PERIOD_S", "1.0"))
        self._proc_dt = 1.0 / float(_env("PROC_HZ", "21.7"))
        self._touched_at_create = _env("TOUCHED_AT_CREATE", "0") == "1"
        self._next_proc = None
        # The camera's clock: its own origin, not the wall clock nor the monotonic one.
        self._camera_epoch = 5000.0
        self._released = False

    def _depth_mm(self, t):
        if self._created is None:
            return 1.0 if self._touched_at_create else 0.0
        # At rest for the first quarter period after creation, then pressing and releasing.
        return max(0.0, math.sin(2.0 * math.pi * (t - self._created) / self._period - 0.5 * math.pi))

    def calibrateSensor(self):
        self._reference = self._depth_mm(time.monotonic())

    def release(self):
        self._released = True

    def _fields(self, depth_mm):
        """Node forces (N, pressing = -z) and mesh flow (cm, pressing = -z) for a blob."""
        init = _mesh_init()
        cx, cy = BLOB_CENTER_CM
        r2 = ((init[..., 0] - cx) / 0.4) ** 2 + ((init[..., 1] - cy) / 0.6) ** 2
        blob = np.exp(-r2).astype(np.float32)
        force = np.zeros((ROWS, COLS, 3), np.float32)
        force[..., 2] = -_PEAK_N_PER_MM * depth_mm * blob
        force[..., 1] = _SHEAR * _PEAK_N_PER_MM * depth_mm * blob
        flow = np.zeros((ROWS, COLS, 3), np.float32)
        flow[..., 2] = -0.1 * depth_mm * blob
        flow[..., 1] = 0.01 * depth_mm * blob
        return force, flow

    def selectSensorInfo(self, *types):
        if self._released:
            raise RuntimeError("sensor released")
        now = time.monotonic()
        if self._next_proc is None or self._next_proc < now:
            self._next_proc = now
        time.sleep(max(0.0, self._next_proc - now))
        self._next_proc += self._proc_dt
        # The newest camera frame before this processing tick.
        k = math.floor((time.monotonic() - self._start) * CAMERA_HZ)
        t_cap = self._start + k / CAMERA_HZ
        depth = self._depth_mm(t_cap) - self._reference
        force, flow = self._fields(depth)
        init = _mesh_init()
        lever = init - np.array(TORQUE_CENTER_CM, np.float32)
        torque = np.cross(lever, force).reshape(-1, 3).sum(axis=0)
        resultant = np.concatenate([force.reshape(-1, 3).sum(axis=0), torque]).astype(np.float32)
        w, h = self._rectify_wh
        shade = int(np.clip(120 + 100 * depth, 0, 255))
        rect = np.empty((h, w, 3), np.uint8)
        rect[..., 0] = 200  # B
        rect[..., 1] = shade  # G
        rect[..., 2] = 50  # R
        out = {
            Sensor.OutputType.Rectify: rect,
            Sensor.OutputType.Force: force,
            Sensor.OutputType.ForceResultant: resultant,
            Sensor.OutputType.Mesh3DInit: init,
            Sensor.OutputType.Mesh3DFlow: flow,
            Sensor.OutputType.Mesh3D: init + flow,
            Sensor.OutputType.TimeStamp: np.float64(time.time()),
            Sensor.OutputType.CaptureTimeStamp: np.float64(self._camera_epoch + t_cap),
        }
        return tuple(out.get(t) for t in types)
