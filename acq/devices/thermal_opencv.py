"""InfiRay thermal cameras through OpenCV (V4L2 on Linux), decoding the raw 16-bit radiometric frame.

OpenCV's RGB conversion is switched off (``CAP_PROP_CONVERT_RGB = 0``) so a frame arrives as the
camera's bytes. How those bytes hold the thermal image depends on the camera class; a ``FrameLayout``
says it, and ``LAYOUTS`` registers the known ones:

- ``p2_yuyv`` (P2 / P2 Pro class): a 256 x 384 YUYV frame; the upper 192 rows are the false-colour
  picture, the lower 192 rows hold the radiometric image as little-endian uint16, Kelvin x 64.
- ``raw16``: a plain 16-bit image (Y16 streams, recorded image sequences), Kelvin x 64.
- ``t3_meta`` (T3 class): the radiometric image followed by metadata rows, dropped by the decoder.
  Check the row count against the camera's documentation before relying on it.

Add a layout by registering another ``FrameLayout``; ``decode_frame`` is the one decode path for
live capture and for recorded frames.

Frames are timestamped at capture (when OpenCV returns them) minus the configured latency. A gap of
more than 1.5 frame periods counts the missing frames as drops; a frame identical to the one before
counts as a duplicate and is not passed on; both are events.
"""

from __future__ import annotations

import queue
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..clock import Clock
from .base import DeviceError, ThermalCamera, ThermalFrame


@dataclass(frozen=True)
class FrameLayout:
    """Where the radiometric image sits in a captured frame.

    ``capture_shape`` (rows, cols) of the frame as captured in 16-bit words (one YUYV pixel pair is one
    word); the thermal image is ``rows thermal_row0 .. thermal_row0 + height`` of it.
    """

    name: str
    width: int
    height: int
    capture_shape: tuple[int, int]
    thermal_row0: int
    fourcc: str | None  # what to request from V4L2; None: leave as is
    note: str = ""


LAYOUTS: dict[str, FrameLayout] = {
    "p2_yuyv": FrameLayout("p2_yuyv", 256, 192, (384, 256), 192, "YUYV",
                           "P2 class: upper half picture, lower half uint16 LE Kelvin x 64"),
    "raw16": FrameLayout("raw16", 256, 192, (192, 256), 0, "Y16", "plain 16-bit radiometric image"),
    "t3_meta": FrameLayout("t3_meta", 256, 192, (194, 256), 0, "Y16",
                           "T3 class: radiometric rows first, 2 metadata rows after"),
}


def decode_frame(frame: np.ndarray, layout: FrameLayout) -> np.ndarray:
    """A captured frame -> the radiometric image (height, width) uint16, Kelvin x 64.

    Parameters
    ----------
    frame : ndarray
        As OpenCV returns it with RGB conversion off: uint8 ``(rows, cols, 2)`` (YUYV) or flat
        ``(1, rows * cols * 2)``, or uint16 ``(rows, cols)`` (16-bit images).
    layout : FrameLayout

    Raises
    ------
    ValueError
        The frame's size does not match the layout.
    """
    rows, cols = layout.capture_shape
    a = np.ascontiguousarray(frame)
    if a.dtype == np.uint8:
        if a.size != rows * cols * 2:
            raise ValueError(f"frame of {a.size} bytes does not match layout {layout.name} "
                             f"({rows} x {cols} x 2 bytes)")
        words = a.reshape(-1).view("<u2").reshape(rows, cols)
    elif a.dtype == np.uint16:
        if a.shape != (rows, cols):
            raise ValueError(f"frame shape {a.shape} does not match layout {layout.name} ({rows}, {cols})")
        words = a
    else:
        raise ValueError(f"frame dtype must be uint8 or uint16, got {a.dtype}")
    return words[layout.thermal_row0:layout.thermal_row0 + layout.height, :layout.width].astype(np.uint16)


def encode_p2_frame(raw: np.ndarray, picture: np.ndarray | None = None) -> np.ndarray:
    """The inverse for tests and recordings: raw (192, 256) uint16 -> a P2 split frame (384, 256) of
    16-bit words (upper half: a YUYV picture, lower half: the raw image)."""
    raw = np.asarray(raw, dtype=np.uint16)
    if raw.shape != (192, 256):
        raise ValueError(f"raw must be (192, 256), got {raw.shape}")
    if picture is None:  # grey YUYV picture from the raw image: Y = scaled raw, U = V = 128
        span = max(int(raw.max()) - int(raw.min()), 1)
        y = ((raw.astype(np.int64) - int(raw.min())) * 255 // span).astype(np.uint16)
        picture = y | np.uint16(128 << 8)
    return np.concatenate([np.asarray(picture, np.uint16), raw]).astype("<u2")


class OpenCVThermalCamera(ThermalCamera):
    """An InfiRay camera (or a recorded frame sequence) through ``cv2.VideoCapture``.

    Parameters
    ----------
    address : int or str
        V4L2 index or ``/dev/videoN``; or an image-sequence pattern (``frames/f_%04d.png``) or a video
        file, read at ``fps``.
    layout : str
        A key of ``LAYOUTS``.
    latency_s : float
        Configured capture latency [s], subtracted from the capture time.
    """

    def __init__(self, address: int | str = 0, *, layout: str = "p2_yuyv", fps: float = 25.0,
                 latency_s: float = 0.05, model: str = "", calibration: dict | None = None,
                 connect_timeout_s: float = 3.0):
        super().__init__()
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
        if not fps > 0 or not 0 <= latency_s < 1:
            raise ValueError(f"need fps > 0 and 0 <= latency_s < 1, got {fps}, {latency_s}")
        self.address, self.layout = address, LAYOUTS[layout]
        self.width, self.height, self.fps = self.layout.width, self.layout.height, float(fps)
        self.latency_ns = int(round(latency_s * 1e9))
        self.model, self.calibration = model, dict(calibration or {})
        self.connect_timeout_s = connect_timeout_s
        self.is_file = isinstance(address, str) and not address.startswith("/dev/")
        self._cap = None
        self._frames: queue.Queue = queue.Queue()
        self._events: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fatal: str | None = None
        self.duplicates = 0
        self.stats = {"frames": 0, "fps_measured": float("nan")}

    @classmethod
    def from_rig_section(cls, s: dict[str, Any]) -> "OpenCVThermalCamera":
        cal = {k: v for k, v in s["calibration"].items() if v is not None}
        return cls(s["address"], layout=s["layout"], fps=s["fps"], latency_s=s["latency_s"], model=s["model"],
                   calibration=cal, connect_timeout_s=s["connect_timeout_s"])

    def _where(self) -> str:
        return f"camera {self.model or 'InfiRay'} at {self.address}"

    def describe(self) -> dict[str, Any]:
        cal = {"raw_per_kelvin": 64, "latency_s": self.latency_ns / 1e9, **self.calibration}
        return {"backend": "opencv", "model": self.model, "address": str(self.address), "width": self.width,
                "height": self.height, "fps": self.fps, "layout": self.layout.name, "calibration": cal}

    def connect(self) -> None:
        import cv2

        if self.is_file:
            cap = cv2.VideoCapture(self.address, cv2.CAP_IMAGES if "%" in self.address else cv2.CAP_ANY)
        else:
            cap = cv2.VideoCapture(self.address, cv2.CAP_V4L2)
            if self.layout.fourcc == "YUYV":
                cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"YUYV"))
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.layout.capture_shape[1])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.layout.capture_shape[0])
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        if not cap.isOpened():
            raise DeviceError(f"{self._where()}: camera.address: cannot open the capture device")
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
        ok, frame = cap.read()
        if not ok:
            cap.release()
            raise DeviceError(f"{self._where()}: camera.address: no frame within {self.connect_timeout_s:g} s")
        try:
            self._first = decode_frame(frame, self.layout)
        except ValueError as exc:
            cap.release()
            raise DeviceError(f"{self._where()}: camera.layout: {exc}") from None
        self._cap = cap

    def start(self, clock: Clock) -> None:
        super().start(clock)
        if self._cap is None:
            raise DeviceError(f"{self._where()}: start() before connect()")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def read(self) -> list[ThermalFrame]:
        out = []
        while not self._frames.empty():
            out.append(self._frames.get_nowait())
        while not self._events.empty():
            kind, level, detail = self._events.get_nowait()
            if kind == "drop":
                self.counters.drops += detail["frames"]
            self.counters.events.append((kind, level, detail))
        if not out and self._fatal and (self._thread is None or not self._thread.is_alive()):
            raise DeviceError(self._fatal)
        return out

    def _run(self) -> None:
        period_ns = 1e9 / self.fps
        k, prev, t_prev, t0 = 0, None, None, None
        raw = self._first
        while not self._stop.is_set():
            if raw is None:
                if self.is_file and t_prev is not None:  # a recording plays at the camera's rate
                    self.clock.sleep_until(int(t_prev + period_ns))
                ok, frame = self._cap.read()
                if not ok:
                    self._fatal = f"{self._where()}: stream stopped: no frame (camera unplugged or stream ended)"
                    self._events.put(("device_lost", "error", {"stream": "ir", "message": self._fatal,
                                                               "frames": k}))
                    return
                try:
                    raw = decode_frame(frame, self.layout)
                except ValueError as exc:
                    self._fatal = f"{self._where()}: stream stopped: {exc}"
                    self._events.put(("device_lost", "error", {"stream": "ir", "message": self._fatal}))
                    return
            t = self.clock.now_ns()
            if prev is not None and np.array_equal(raw, prev):
                self.duplicates += 1
                self._events.put(("duplicate", "warning", {"stream": "ir", "frame": k, "t_ns": t}))
            else:
                if t_prev is not None and t - t_prev > 1.5 * period_ns:
                    missing = int(round((t - t_prev) / period_ns)) - 1
                    self._events.put(("drop", "warning", {"stream": "ir", "frames": missing, "before_frame": k}))
                self._frames.put(ThermalFrame(t - self.latency_ns, k, raw))
                k += 1
                t0 = t if t0 is None else t0
                self.stats["frames"] = k
                if k > 1:
                    self.stats["fps_measured"] = (k - 1) * 1e9 / (t - t0)
            prev, t_prev, raw = raw, t, None
