"""Twin backends: every device family served by one shared ``twin.TwinPlant``.

The plant produces all streams of a tick at once; ``TwinHub.poll`` advances it to the session time
and hands each device its part, so all twin devices stay sample-synchronous. The DAQ sees volts on
the NI-9220's 16-bit grid and reports ADC codes, as the real module does.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from schemas.align import quantise
from twin import LineProtocol, TwinPlant, TwinProfile, specimen_from_id
from twin import TwinRig as TwinRigParams

from ..devices.base import (
    AnalogBlock,
    AnalogChannel,
    DaqDevice,
    Device,
    FrameTruth,
    RobotBlock,
    RobotState,
    Spindle,
    SpindleBlock,
    ThermalCamera,
    ThermalFrame,
    TruthBlock,
)
from ..rig import Rig, TwinOptions

LAYER_NAMES = {0: "air", 1: "cortical", 2: "cancellous", 3: "diploe"}
CLOSED_LOOP_SENSOR_BLOCK_S = 0.050
"""A closed-loop twin rig delivers the DAQ, camera, spindle and truth data in blocks this long [s]."""
CONFIGURED_CAMERA_LATENCY_S = 0.050
"""The latency the lab enters for the camera (a nominal figure); the twin's true latency differs, and
labeling estimates the remainder against the force onset."""


class TwinHub:
    """Owns the plant and its protocol driver; devices pull their buffered data from it.

    ``options`` (``acq.rig.TwinOptions``) says which transect of the specimen the plant cuts, its profile
    (the lab nuisances it models, ``twin.TwinProfile``) and the volume [mm^3] the burr had removed before
    this session (0: a new burr).
    """

    def __init__(self, specimen_id: str, seed: int, params: TwinRigParams, driver: LineProtocol,
                 options: TwinOptions = TwinOptions(), sensor_block_ticks: int = 1):
        if isinstance(sensor_block_ticks, bool) or not isinstance(sensor_block_ticks, int) or sensor_block_ticks < 1:
            raise ValueError(f"sensor_block_ticks must be an int >= 1, got {sensor_block_ticks!r}")
        self.sensor_block_ticks = sensor_block_ticks
        self.options = options
        profile, tool_wear_mm3 = TwinProfile.from_name(options.profile), options.tool_wear_mm3
        sf = options.specimen_file
        if sf is None:
            self.specimen, constants = specimen_from_id(specimen_id, transect=options.transect), None
        elif sf.specimen_id != specimen_id:
            raise ValueError(f"the specimen file {sf.source or ''} is of {sf.specimen_id!r}, not of specimen "
                             f"{specimen_id!r}: give --specimen {sf.specimen_id}")
        else:
            self.specimen, constants = sf.specimen_for(options.transect), sf.plant_constants()
            profile = sf.apply_to_profile(profile)
        self.params = params
        self.tool_wear_mm3 = float(tool_wear_mm3)
        self.plant = TwinPlant(self.specimen, seed=seed, rig=params, profile=profile, tool_wear_mm3=tool_wear_mm3,
                               constants=constants)
        self.driver = driver
        self.t0_ns: int | None = None
        self.buffers: dict[str, list] = {k: [] for k in ("daq", "ir", "robot", "spindle", "truth")}
        self.frame_truth: list[FrameTruth] = []  # filled by the camera as it timestamps frames

    def start(self, t0_ns: int) -> None:
        if self.t0_ns is None:
            self.t0_ns = int(t0_ns)

    def poll(self, t_ns: int) -> None:
        """Advance the plant to ``t_ns``. The robot's read-out comes every tick; the sensors' data (DAQ,
        camera, spindle, truth) come in blocks of ``sensor_block_ticks`` ticks, ending on a tick index
        that is a multiple of it, as from a DAQ read loop of that many samples (1: every tick)."""
        if self.t0_ns is None:
            return
        t_s = (t_ns - self.t0_ns) / 1e9
        if self.sensor_block_ticks == 1:
            b = self.plant.advance_to(t_s, controller=self.driver)
            self._robot(b)
            self._sensors(b)
            return
        plant = self.plant
        first = plant.tick
        self._robot(plant.advance_kinematics_to(t_s, controller=self.driver))
        k = self.sensor_block_ticks
        if plant.tick // k > first // k:
            self._sensors(plant.flush_physics())

    def _robot(self, b) -> None:
        if len(b.robot_t_s):
            self.buffers["robot"].append(RobotBlock(_ns(self.t0_ns, b.robot_t_s), b.q, b.q_cmd, b.tcp_pos,
                                                    b.tcp_quat, b.tcp_pos_cmd))

    def _sensors(self, b) -> None:
        t0 = self.t0_ns
        if len(b.daq_volts):
            self.buffers["daq"].append((int(b.daq_first_index), b.daq_volts))
        for t_s, raw, t_exp, occl in zip(b.ir_t_s, b.ir_raw, b.ir_exposure_t_s, b.ir_occluded):
            self.buffers["ir"].append((t0 + int(round(t_s * 1e9)), raw, t0 + int(round(t_exp * 1e9)), bool(occl)))
        if len(b.spindle_t_s):
            self.buffers["spindle"].append(SpindleBlock(_ns(t0, b.spindle_t_s), b.n_cmd, b.n_meas,
                                                        np.zeros(len(b.spindle_t_s), bool)))
        if len(b.truth_t_s):
            self.buffers["truth"].append(TruthBlock(_ns(t0, b.truth_t_s), b.dT,
                                                    [LAYER_NAMES.get(int(v), "unknown") for v in b.layer],
                                                    b.hardness, b.depth_mm, b.cutting))

    def take(self, kind: str) -> list:
        out, self.buffers[kind] = self.buffers[kind], []
        return out


def _ns(t0: int, t_s: np.ndarray) -> np.ndarray:
    return t0 + np.round(np.asarray(t_s) * 1e9).astype(np.int64)


class TwinDaq(DaqDevice):
    def __init__(self, hub: TwinHub):
        super().__init__()
        self.hub = hub
        p = hub.params
        self.fs_hz = float(p.daq_fs_hz)
        self._lsb = p.lsb_v
        vpu = p.channel_scale()
        self.channels = tuple(
            AnalogChannel(name, f"cDAQ1Mod1/{phys}", unit, self._lsb / v, float(v))
            for name, phys, unit, v in zip(p.daq_channels, p.daq_physical_channels, p.daq_units, vpu))
        self._expected = 0

    def start(self, clock) -> None:
        super().start(clock)
        self.hub.start(clock.now_ns())
        self.t_first_ns = self.hub.t0_ns

    def describe(self) -> dict[str, Any]:
        return {"backend": "twin", "model": "NI-9220 (twin)", "fs_hz": self.fs_hz, "bits": 16, "range_v": 10.0,
                "channels": [c.to_dict() for c in self.channels]}

    def read(self) -> list[AnalogBlock]:
        out = []
        for first, volts in self.hub.take("daq"):
            if first != self._expected:
                self.counters.gaps += 1
                self.counters.events.append(("gap", "warning", {"stream": "daq", "expected_index": self._expected,
                                                                "got_index": first}))
            codes = quantise(volts, self._lsb)
            out.append(AnalogBlock(first, codes))
            self._expected = first + len(codes)
        return out


class TwinCamera(ThermalCamera):
    def __init__(self, hub: TwinHub, configured_latency_s: float = CONFIGURED_CAMERA_LATENCY_S):
        super().__init__()
        self.hub = hub
        p = hub.params
        self.width, self.height, self.fps = p.ir_width, p.ir_height, p.ir_fps
        self.latency_ns = int(round(configured_latency_s * 1e9))
        self._k = 0

    def describe(self) -> dict[str, Any]:
        p = self.hub.params
        cal = {"fx": p.ir_fx_px, "fy": p.ir_fy_px, "cx": p.ir_cx_px, "cy": p.ir_cy_px,
               "world_to_camera": [list(r) for r in p.ir_world_to_camera], "emissivity": p.ir_emissivity,
               "reflected_temp_k": p.ir_reflected_temp_k, "raw_per_kelvin": 64,
               "latency_s": self.latency_ns / 1e9}
        return {"backend": "twin", "model": "InfiRay T3Pro (twin)", "width": self.width, "height": self.height,
                "fps": self.fps, "layout": "raw16", "calibration": cal}

    def read(self) -> list[ThermalFrame]:
        out = []
        for t_arrival, raw, t_exposure, occluded in self.hub.take("ir"):
            t_ns = t_arrival - self.latency_ns
            out.append(ThermalFrame(t_ns, self._k, raw))
            self.hub.frame_truth.append(FrameTruth(t_ns, t_exposure, occluded))
            self._k += 1
        return out


class TwinRobot(RobotState):
    def __init__(self, hub: TwinHub):
        super().__init__()
        self.hub = hub
        self.rate_hz = hub.params.robot_rate_hz

    def describe(self) -> dict[str, Any]:
        return {"backend": "twin", "model": "KUKA LBR iiwa 14 R820 (twin)", "rate_hz": self.rate_hz,
                "urdf": "data/robots/iiwa14.urdf", "tool": {"cutter_radius_mm": self.hub.params.cutter_radius_mm}}

    def read(self) -> list[RobotBlock]:
        return self.hub.take("robot")

    def command_joints(self, q_rad: np.ndarray) -> None:
        if self.hub.driver is not None:
            raise RuntimeError("the twin robot follows its open-loop protocol; use protocol='closed_loop'")
        self.hub.plant.command_joints(np.asarray(q_rad, dtype=float))

    def latest_q(self) -> np.ndarray:
        return self.hub.plant.q.copy()


class TwinSpindle(Spindle):
    def __init__(self, hub: TwinHub):
        super().__init__()
        self.hub = hub
        self.rate_hz = hub.params.spindle_rate_hz

    def set_speed(self, n_rpm: float) -> None:
        if self.hub.driver is None:
            self.hub.plant.command_spindle(float(n_rpm))
        else:
            v_f, _, a_p = self.hub.driver.action
            self.hub.driver.set_action(v_f, float(n_rpm), a_p)

    def describe(self) -> dict[str, Any]:
        return {"backend": "twin", "model": "Nakanishi NR3060 via Beckhoff I/O (twin)", "rate_hz": self.rate_hz}

    def read(self) -> list[SpindleBlock]:
        return self.hub.take("spindle")


class TwinTruth(Device):
    family = "truth"

    def __init__(self, hub: TwinHub):
        super().__init__()
        self.hub = hub

    def describe(self) -> dict[str, Any]:
        return {"backend": "twin", "fields": ["dT", "layer", "hardness", "depth_mm", "cutting"]}

    def read(self) -> list[TruthBlock]:
        return self.hub.take("truth")

    def read_frames(self) -> list[FrameTruth]:
        out, self.hub.frame_truth = self.hub.frame_truth, []
        return out


class TwinRig(Rig):
    """The digital twin as a rig: the embedded default of every command."""

    name = "twin"

    def __init__(self, specimen_id: str, *, seed: int = 0, v_f: float = 3.0, n: float = 20000.0, a_p: float = 1.0,
                 protocol: str = "line", params: TwinRigParams | None = None, options: TwinOptions = TwinOptions(),
                 sensor_block_s: float | None = None):
        """``protocol="line"``: the twin's open-loop line cut (``acq record``); ``"closed_loop"``: the
        caller commands joints and spindle through ``robot.command_joints`` and ``spindle.set_speed``.
        ``options`` (``acq.rig.TwinOptions``: transect, profile, burr wear before the session [mm^3]) go to
        the plant and into ``describe()``. ``sensor_block_s``: the sensors' data (DAQ, camera, spindle,
        truth) come in blocks this long [s] (whole ticks, at least one), the robot's state every tick; None: one tick for ``line``,
        ``CLOSED_LOOP_SENSOR_BLOCK_S`` for ``closed_loop``."""
        if protocol not in ("line", "closed_loop"):
            raise ValueError(f"the twin rig runs protocol 'line' or 'closed_loop', got {protocol!r}")
        params = params or TwinRigParams()
        self.protocol = protocol
        self.driver = LineProtocol(v_f=v_f, n=n, a_p=a_p) if protocol == "line" else None
        # closed loop: the sensors' data in 50 ms blocks, a DAQ read every 2560 samples at 51.2 kHz (the feature
        # hop, so every F_rms window is complete when its block arrives); the robot's state every tick
        if sensor_block_s is None:
            sensor_block_s = params.tick_s if protocol == "line" else CLOSED_LOOP_SENSOR_BLOCK_S
        if not (isinstance(sensor_block_s, (int, float)) and math.isfinite(sensor_block_s) and sensor_block_s > 0):
            raise ValueError(f"sensor_block_s must be a number > 0, got {sensor_block_s!r}")
        block = max(1, int(round(sensor_block_s / params.tick_s)))
        self.hub = TwinHub(specimen_id, seed, params, self.driver, options, sensor_block_ticks=block)
        self.daq, self.camera = TwinDaq(self.hub), TwinCamera(self.hub)
        self.robot, self.spindle, self.truth = TwinRobot(self.hub), TwinSpindle(self.hub), TwinTruth(self.hub)

    def poll(self, t_ns: int) -> None:
        self.hub.poll(t_ns)

    def apply_action(self, v_f: float, n: float, a_p: float) -> None:
        if self.driver is None:
            raise RuntimeError("a closed-loop twin rig takes joint and spindle commands, not actions")
        self.driver.set_action(v_f=v_f, n=n, a_p=a_p)

    def protocol_duration_s(self) -> float:
        if self.driver is None:
            raise RuntimeError("a closed-loop twin rig has no protocol length; give a duration")
        return float(self.driver.default_duration_s(self.hub.specimen))

    @property
    def plant(self):
        """The twin plant (geometry for planners, truth for evaluation; never a sensor)."""
        return self.hub.plant

    def describe(self) -> dict[str, Any]:
        s = self.hub.specimen
        return {"name": self.name, "twin": self.hub.params.to_dict(), "options": self.hub.options.to_dict(),
                "profile": self.hub.plant.profile.to_dict(), "tool_wear_mm3": self.hub.tool_wear_mm3,
                "specimen": {"id": getattr(s, "specimen_id", None) or getattr(s, "id", None),
                             "kind": getattr(s, "kind", None), "transect": getattr(s, "transect", None)}}
