"""Device interfaces: one abstract base per device family.

Each device states its data schema (channels, rates, frame size) before it connects, so the recorder
can register streams and write the manifest first. Real backends and twin backends implement the same
base; the recorder never branches on a device's class.

Lifecycle: ``connect()`` -> ``start(clock)`` -> ``read()`` (repeatedly, non-blocking: returns what
arrived since the last call) -> ``stop()`` -> ``close()``. Devices are context managers.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..clock import Clock


class DeviceError(RuntimeError):
    """A device failed (not answering, lost, misconfigured). The message names the device."""


@dataclass(frozen=True)
class AnalogChannel:
    """One DAQ input: ``value [unit] = code * scale`` with ``code`` the signed 16-bit ADC code."""

    name: str
    physical_channel: str
    unit: str
    scale: float
    volts_per_unit: float

    def to_dict(self) -> dict[str, Any]:
        return dict(name=self.name, physical_channel=self.physical_channel, unit=self.unit,
                    scale=self.scale, volts_per_unit=self.volts_per_unit)


@dataclass
class AnalogBlock:
    """Contiguous DAQ samples: ``codes (n, n_channels)`` int16, the first at DAQ index ``first_index``."""

    first_index: int
    codes: np.ndarray


@dataclass
class ThermalFrame:
    t_ns: int  # capture time: arrival minus the configured latency
    frame_index: int
    raw: np.ndarray  # (height, width) uint16, Kelvin x 64


@dataclass
class RobotBlock:
    t_ns: np.ndarray  # (m,)
    q: np.ndarray  # (m, 7) rad, measured
    q_cmd: np.ndarray  # (m, 7) rad
    tcp_pos: np.ndarray  # (m, 3) m, tool tip
    tcp_quat: np.ndarray  # (m, 4) xyzw
    tcp_pos_cmd: np.ndarray  # (m, 3) m


@dataclass
class SpindleBlock:
    t_ns: np.ndarray
    n_cmd: np.ndarray  # rpm
    n_meas: np.ndarray  # rpm
    fault: np.ndarray  # bool


@dataclass
class TruthBlock:
    t_ns: np.ndarray
    dT: np.ndarray
    layer: list[str]
    hardness: np.ndarray
    depth_mm: np.ndarray
    cutting: np.ndarray


@dataclass
class FrameTruth:
    t_ns: int  # the frame's recorded time
    exposure_t_ns: int
    occluded: bool


@dataclass
class Counters:
    drops: int = 0
    gaps: int = 0
    events: list[tuple[str, str, dict]] = field(default_factory=list)  # (kind, level, detail) to log

    def take_events(self) -> list[tuple[str, str, dict]]:
        out, self.events = self.events, []
        return out


class Device(ABC):
    family: str = "device"

    def __init__(self) -> None:
        self.counters = Counters()

    def connect(self) -> None:
        """Open the connection; raise ``DeviceError`` naming the device if it does not answer."""

    def start(self, clock: Clock) -> None:
        self.clock = clock

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """The manifest entry: backend, model, rates, channels, calibration."""

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
        self.close()


class DaqDevice(Device):
    family = "daq"
    fs_hz: float
    channels: tuple[AnalogChannel, ...]
    t_first_ns: int | None = None  # hardware time of sample 0

    @abstractmethod
    def read(self) -> list[AnalogBlock]: ...


class ThermalCamera(Device):
    family = "thermal_camera"
    width: int
    height: int
    fps: float

    @abstractmethod
    def read(self) -> list[ThermalFrame]: ...


class RobotState(Device):
    """Joint states in, joint position commands out (the LBR FRI position interface)."""

    family = "robot"
    rate_hz: float

    @abstractmethod
    def read(self) -> list[RobotBlock]: ...

    @abstractmethod
    def command_joints(self, q_rad: np.ndarray) -> None:
        """Send a joint position command (7,) [rad]; the caller has checked limits."""

    @abstractmethod
    def latest_q(self) -> np.ndarray:
        """The most recent measured joint positions (7,) [rad]."""


class Spindle(Device):
    family = "spindle"
    rate_hz: float

    @abstractmethod
    def set_speed(self, n_rpm: float) -> None: ...

    @abstractmethod
    def read(self) -> list[SpindleBlock]: ...
