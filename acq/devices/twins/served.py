"""One closed-loop twin plant on the wall clock, served behind the four real device protocols.

``ServedTwin`` runs a ``TwinRig(protocol="closed_loop")`` in real time and exposes it the way the
paper's rig exposes the hardware, so a closed loop through a rig file runs the genuine client
libraries against one coherent plant:

- **DAQ:** ``TwinDaqServer`` (the NI gRPC Device Server protocol, read by ``nidaqmx``) streams the
  plant's force and microphone volts, sample-aligned with the task's start;
- **spindle:** a ``pyads`` ``AdsTestServer`` holds the PLC variables; the commanded speed goes to the
  plant's spindle and the plant's measured speed comes back;
- **robot:** a Cyclone DDS participant publishes every joint state of the twin robot on the ROS 2
  topic and feeds received joint-position commands to it;
- **camera:** the IR frames are written as a 16-bit PNG sequence that ``cv2.VideoCapture`` plays. The
  sequence (re)starts whenever a DAQ task starts (a client session begins), with the newest
  ``camera_buffer_frames`` frames already there, so the reader stays that many frame periods behind
  live; the rig file declares that buffer in ``camera.latency_s``. One client session at a time.

``rig_file_text()`` gives the rig file that points at all four. The plant's truth (temperature rise,
layer) stays on this side, for tests to check the cut.
"""

from __future__ import annotations

import os
import struct
import threading
import time
from pathlib import Path

import numpy as np

from ..robot_dds import COMMAND_TYPES, JOINT_NAMES, Header, JointState, Time, _Node
from .daq_server import TwinDaqServer, route_inputs
from .spindle_plc import TwinSpindlePlc, wait_listening

ADS_PORT = 48898


class _PlantDaqSource:
    """The served plant's DAQ volts for one task: task sample ``i`` is plant sample ``i + offset``."""

    def __init__(self, served: "ServedTwin", fs_hz: float):
        if abs(fs_hz - served.params.daq_fs_hz) > 1e-9:
            raise ValueError(f"the twin DAQ samples at {served.params.daq_fs_hz} Hz, the task asked {fs_hz:g} Hz")
        self.served, self.offset = served, 0
        self._phys = [int(p[2:]) for p in served.params.daq_physical_channels]
        self._rng = np.random.default_rng(served.seed + 9220)

    def bind(self, t_origin_ns: int) -> None:
        self.offset = self.served.on_daq_start(t_origin_ns)

    def volts(self, first: int, n: int, ai: list[int]) -> np.ndarray:
        return route_inputs(self.served.daq_volts(first + self.offset, n), self._phys, ai, self._rng)


class _CoupledPlc(TwinSpindlePlc):
    """The PLC variables only: the plant's spindle does the ramp, the served twin copies values over."""

    def _advance(self) -> None:
        pass

    @property
    def command_rpm(self) -> float:
        return struct.unpack("<f", self._vars[self.names[0]].value)[0]

    def set_measured(self, rpm: float) -> None:
        self._vars[self.names[1]].value = struct.pack("<f", float(rpm))


class ServedTwin:
    """The twin behind nidaqmx-gRPC, ADS, DDS and an image sequence (see the module docstring).

    Parameters
    ----------
    specimen : str
        Twin specimen id (``rib-04``, ``skull-a``, ...).
    frames_dir : path
        Folder for the IR image sequence (created; must be empty or absent).
    seed : int
    dds_domain : int
        DDS domain of the robot topics (all traffic on 127.0.0.1).
    lifetime_s : float
        Stop by itself after this many seconds (tests never leave servers behind).
    camera_buffer_frames : int
        Frames already in the sequence when it starts (the reader's lag, in frame periods).
    """

    KEEP_S = 10
    """Seconds of DAQ samples and camera frames kept for the clients."""

    def __init__(self, specimen: str, frames_dir: str | Path, *, seed: int = 0, dds_domain: int = 0,
                 lifetime_s: float = 120.0, camera_buffer_frames: int = 5):
        from twin import TwinRig as TwinRigParams

        from ..twin import TwinRig

        self.specimen, self.seed, self.dds_domain = specimen, int(seed), int(dds_domain)
        self.frames_dir = Path(frames_dir)
        if self.frames_dir.exists() and any(self.frames_dir.iterdir()):
            raise FileExistsError(f"{self.frames_dir} is not empty")
        # the servers hand out whatever the plant produced up to now: its sensors' data every tick
        self.rig = TwinRig(specimen, seed=seed, protocol="closed_loop", sensor_block_s=TwinRigParams().tick_s)
        self.params = self.rig.hub.params
        self.lifetime_s, self.camera_buffer_frames = float(lifetime_s), int(camera_buffer_frames)
        self.lock = threading.RLock()
        self._daq: list[tuple[int, np.ndarray]] = []
        self._daq_end = 0  # one past the newest plant DAQ sample
        self._frames: list[np.ndarray] = []  # the newest camera_buffer_frames frames (a restart writes them first)
        self._frame_k: int | None = None  # next file index once the sequence runs
        self.truth_dT: list[np.ndarray] = []
        self.truth_layers: set[str] = set()
        self.commands = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0_ns: int | None = None

    # ---- lifecycle ---------------------------------------------------------------------------
    def start(self) -> "ServedTwin":
        from pyads.testserver import AdsTestServer

        self.frames_dir.mkdir(parents=True, exist_ok=True)
        self.daq_server = TwinDaqServer(source=lambda fs: _PlantDaqSource(self, fs), lifetime_s=self.lifetime_s)
        self.daq_server.start()
        self.t0_ns = self.daq_server.clock.now_ns()
        self.rig.hub.start(self.t0_ns)
        self.plc = _CoupledPlc(accel_rpm_s=self.params.spindle_accel_rpm_s)
        t_end = time.monotonic() + 2.0
        while True:  # a server that just closed may hold the port for one more select() period
            try:
                self.ads_server = AdsTestServer(self.plc.handler, ip_address="127.0.0.1", port=ADS_PORT,
                                                logging=False)
                break
            except OSError:
                if time.monotonic() > t_end:
                    self.stop()
                    raise
                time.sleep(0.05)
        self.ads_server.start()
        wait_listening("127.0.0.1", ADS_PORT)
        self.node = _Node(self.dds_domain, "127.0.0.1")
        from cyclonedds.core import Policy, Qos

        self.js_writer = self.node.writer("/lbr/joint_states", JointState,
                                          Qos(Policy.Reliability.Reliable(max_blocking_time=0),
                                              Policy.History.KeepLast(10)))
        self.cmd_reader = self.node.reader("/lbr/command/joint_position", COMMAND_TYPES["lbr_joint_position"])
        self._thread = threading.Thread(target=self._run, name="served twin", daemon=True)
        self._thread.start()
        t_end = time.monotonic() + 5.0  # the camera's buffer fills before any client may start
        while time.monotonic() < t_end:
            with self.lock:
                if len(self._frames) >= self.camera_buffer_frames:
                    break
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        if getattr(self, "daq_server", None) is not None:
            self.daq_server.stop()
            self.daq_server = None
        if getattr(self, "ads_server", None) is not None:
            self.ads_server.close()
            self.ads_server.join(2.0)  # its thread leaves select() and releases port 48898 for the next server
            self.ads_server = None

    def __enter__(self) -> "ServedTwin":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def rig_file_text(self) -> str:
        """A rig file whose four devices are this twin's four servers."""
        p = self.params
        latency = p.ir_latency_s + self.camera_buffer_frames / p.ir_fps
        chans = "".join(f'[[daq.channels]]\nname = "{n}"\nphysical = "{ph}"\nunit = "{u}"\nvolts_per_unit = {v}\n'
                        for n, ph, u, v in zip(p.daq_channels, p.daq_physical_channels,
                                               p.daq_units, (*p.force_sens_v_per_unit, p.mic_sens_v_per_pa)))
        w2c = "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in p.ir_world_to_camera) + "]"
        return f'''# The twin served behind the real protocols (acq.devices.twins.served.ServedTwin)
name = "served-twin"
description = "twin {self.specimen} behind NI gRPC, ADS, DDS and an image sequence"

[daq]
backend = "nidaqmx"
address = "{self.daq_server.address}"
fs_hz = {p.daq_fs_hz}
block_s = 0.02
{chans}
[camera]
backend = "opencv"
address = "{self.frames_dir / 'f_%05d.png'}"
layout = "raw16"
fps = {p.ir_fps}
latency_s = {latency!r}

[camera.calibration]
fx = {p.ir_fx_px!r}
fy = {p.ir_fy_px!r}
cx = {p.ir_cx_px!r}
cy = {p.ir_cy_px!r}
emissivity = {p.ir_emissivity!r}
reflected_temp_k = {p.ir_reflected_temp_k!r}
world_to_camera = {w2c}

[spindle]
backend = "ads"
address = "127.0.0.1"
ams_net_id = "127.0.0.1.1.1"
ramp_rpm_s = {p.spindle_accel_rpm_s!r}

[robot]
backend = "dds"
domain_id = {self.dds_domain}
stale_s = 0.2
'''

    # ---- the plant ---------------------------------------------------------------------------
    def on_daq_start(self, t_origin_ns: int) -> int:
        """A DAQ task starts at ``t_origin_ns`` (a client session begins): restart the camera sequence with
        the newest buffered frames; return the task's sample offset in the plant."""
        with self.lock:
            self._advance(t_origin_ns)
            for f in self.frames_dir.glob("f_*.png"):
                f.unlink()
            self._frame_k = 0
            for raw in self._frames:
                self._write_frame(raw)
            return int(round((t_origin_ns - self.t0_ns) * self.params.daq_fs_hz / 1e9))

    def daq_volts(self, first: int, n: int) -> np.ndarray:
        """Plant DAQ samples ``first .. first + n`` (advancing the plant up to them)."""
        with self.lock:
            end = first + n
            if self._daq_end < end:
                t = self.t0_ns + int((end + round(self.params.daq_fs_hz * self.params.tick_s)) * 1e9 / self.params.daq_fs_hz)
                self._advance(t)
            blocks = [(i, v) for i, v in self._daq if i + len(v) > first and i < end]
            if not blocks or blocks[0][0] > first:
                raise ValueError(f"DAQ samples from {first} are no longer buffered")
            i0 = blocks[0][0]
            data = np.concatenate([v for _, v in blocks])[first - i0:end - i0]
            return data.astype(np.float64)

    def _run(self) -> None:
        t_end = time.monotonic() + self.lifetime_s
        period = self.params.tick_s
        while not self._stop.is_set() and time.monotonic() < t_end:
            with self.lock:
                for msg in self.cmd_reader.take(N=64):
                    # a writer that leaves (the client closed) arrives as an InvalidSample with no data
                    if len(getattr(msg, "joint_position", ())) == 7:
                        self.rig.robot.command_joints(np.asarray(msg.joint_position, dtype=float))
                        self.commands += 1
                self.rig.spindle.set_speed(max(0.0, self.plc.command_rpm))
                self._advance(self.daq_server.clock.now_ns())
            self._stop.wait(period)

    def _advance(self, t_ns: int) -> None:
        rig = self.rig
        rig.poll(t_ns)
        for first, volts in rig.hub.take("daq"):
            self._daq.append((int(first), volts))
            self._daq_end = int(first) + len(volts)
        keep = self._daq_end - self.KEEP_S * self.params.daq_fs_hz
        while len(self._daq) > 1 and self._daq[0][0] + len(self._daq[0][1]) < keep:
            self._daq.pop(0)
        for rb in rig.robot.read():
            for t, q in zip(rb.t_ns, rb.q):
                t = int(t)
                self.js_writer.write(JointState(Header(Time(t // 10**9, t % 10**9), "lbr_link_0"),
                                                list(JOINT_NAMES), [float(v) for v in q], [0.0] * 7, [0.0] * 7))
        for sb in rig.spindle.read():
            if len(sb.n_meas):
                self.plc.set_measured(float(sb.n_meas[-1]))
        for fr in rig.camera.read():
            self._frames = (self._frames + [fr.raw])[-self.camera_buffer_frames:]
            if self._frame_k is not None:
                self._write_frame(fr.raw)
        for tb in rig.truth.read():
            self.truth_dT.append(np.asarray(tb.dT, dtype=float))
            self.truth_layers.update(tb.layer)
        rig.truth.read_frames()

    def _write_frame(self, raw: np.ndarray) -> None:
        import cv2

        k = self._frame_k or 0
        path = self.frames_dir / f"f_{k:05d}.png"
        tmp = self.frames_dir / f".tmp_{k:05d}.png"
        if not cv2.imwrite(str(tmp), raw):
            raise OSError(f"cannot write {tmp}")
        os.replace(tmp, path)  # the reader never sees a half-written frame
        old = self.frames_dir / f"f_{k - int(self.KEEP_S * self.params.ir_fps):05d}.png"
        if old.exists():  # the reader is a few frames behind: frames older than KEEP_S are not needed
            old.unlink()
        self._frame_k = k + 1

    def max_true_dT(self) -> float:
        return float(np.max(np.concatenate(self.truth_dT))) if self.truth_dT else 0.0
