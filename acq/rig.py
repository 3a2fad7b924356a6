"""A rig: the set of devices a session records, known (with their schemas) before anything connects."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

from .devices.base import DaqDevice, Device, RobotState, Spindle, ThermalCamera


class Rig(ABC):
    """The devices of one recording. ``poll(t_ns)`` lets simulated devices produce data up to ``t_ns``;
    real devices acquire on their own threads and ignore it."""

    name: str
    daq: DaqDevice
    camera: ThermalCamera
    robot: RobotState
    spindle: Spindle
    truth: Device | None = None
    needs_wall_clock: bool = False  # real devices acquire in real time: the session runs on the wall clock

    @property
    def devices(self) -> list[Device]:
        return [d for d in (self.daq, self.camera, self.robot, self.spindle, self.truth) if d is not None]

    def poll(self, t_ns: int) -> None:
        """Advance simulated devices to ``t_ns``; a no-op for real hardware."""

    @abstractmethod
    def apply_action(self, v_f: float, n: float, a_p: float) -> None:
        """Set feed [mm/s], spindle speed [rpm] and depth of cut [mm] of the running protocol."""

    @abstractmethod
    def protocol_duration_s(self) -> float:
        """The protocol's own length [s] (used when no duration is given)."""

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """The manifest's ``rig`` entry."""
