"""A rig: the set of devices a session records, known (with their schemas) before anything connects."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from twin.profile import PROFILES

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


TWIN_PROFILES = PROFILES
"""The twin's profiles (``twin.TwinProfile``): ``realistic``, the default, adds a lab's nuisances."""


@dataclass(frozen=True)
class TwinOptions:
    """What a twin rig needs beyond the specimen and the seed.

    ``transect``: which line across the rib (flap position on the skull) is cut, k >= 0; ``profile``:
    ``realistic`` or ``ideal`` (``docs/twin.md``); ``tool_wear_mm3``: the volume the burr removed before
    this session (0: a new burr); ``specimen_file``: a specimen file's constants
    (``acq.specimen_file.SpecimenFile``, e.g. from ``acq twin-calibrate``), which must name the session's
    specimen, or None for the twin's own."""

    transect: int = 0
    profile: str = "realistic"
    tool_wear_mm3: float = 0.0
    specimen_file: Any = None

    def __post_init__(self):
        if isinstance(self.transect, bool) or not isinstance(self.transect, int) or self.transect < 0:
            raise ValueError(f"transect must be an int >= 0, got {self.transect!r}")
        if self.profile not in TWIN_PROFILES:
            raise ValueError(f"twin profile must be one of {', '.join(TWIN_PROFILES)}, got {self.profile!r}")
        if not self.tool_wear_mm3 >= 0:
            raise ValueError(f"tool_wear_mm3 must be >= 0, got {self.tool_wear_mm3!r}")
        from .specimen_file import SpecimenFile

        if self.specimen_file is not None and not isinstance(self.specimen_file, SpecimenFile):
            raise ValueError(f"specimen_file must be an acq.specimen_file.SpecimenFile or None, got "
                             f"{type(self.specimen_file).__name__}")

    def to_dict(self) -> dict:
        out = asdict(replace(self, specimen_file=None))
        out["specimen_file"] = None if self.specimen_file is None else self.specimen_file.to_dict()
        return out


def make_rig(rig: str | Path, *, specimen: str, seed: int, protocol: str = "line",
             action: tuple[float, float, float] = (3.0, 20000.0, 1.0), twin: TwinOptions = TwinOptions()) -> Rig:
    """The one rule for ``--rig``: ``"twin"`` (the embedded default) or the path of an existing rig file.

    ``protocol`` is the twin's: ``"line"`` (the open-loop cut ``acq record`` runs, at ``action`` =
    (v_f mm/s, n rpm, a_p mm)) or ``"closed_loop"`` (the runtime commands joints and spindle). The twin
    (or a rig file's twin devices) uses ``specimen``, ``seed`` and ``twin``. Raises ``UsageError`` for a
    bad ``rig`` value, rig file or specimen id, ``DataError`` when a device backend cannot be built.
    """
    from schemas.errors import DataError, UsageError

    from .devices.base import DeviceError

    if str(rig) == "twin":
        from .devices.twin import TwinRig

        v_f, n, a_p = action
        try:
            return TwinRig(specimen, seed=seed, v_f=v_f, n=n, a_p=a_p, protocol=protocol, options=twin)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if not Path(rig).is_file():
        raise UsageError(f"--rig: {str(rig)!r} is neither 'twin' nor a rig file (e.g. data/rigs/paper.toml)")
    from .real_rig import RigFromFile
    from .rigfile import RigFileError

    try:
        return RigFromFile(rig, specimen=specimen, seed=seed, twin=twin)
    except (RigFileError, OSError) as exc:
        raise UsageError(str(exc)) from None
    except (DeviceError, ValueError) as exc:
        raise DataError(f"{rig}: {exc}") from None
