"""Backends by device family: ``BACKENDS[family][name]`` is the device class, twin and real side by side.

Classes are imported when looked up, so a rig that uses only the twin needs none of the hardware client
libraries (``nidaqmx``, ``opencv-python-headless``, ``pyads``, ``cyclonedds``). Real backends build
from their rig-file section with ``from_rig_section(section)``; twin backends take a ``TwinHub``.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping

_PATHS: dict[str, dict[str, str]] = {
    "daq": {"twin": "acq.devices.twin:TwinDaq", "nidaqmx": "acq.devices.daq_nidaqmx:NidaqmxDaq"},
    "camera": {"twin": "acq.devices.twin:TwinCamera", "opencv": "acq.devices.thermal_opencv:OpenCVThermalCamera"},
    "spindle": {"twin": "acq.devices.twin:TwinSpindle", "ads": "acq.devices.spindle_ads:AdsSpindle"},
    "robot": {"twin": "acq.devices.twin:TwinRobot", "dds": "acq.devices.robot_dds:DdsRobot"},
}


class _Family(Mapping):
    def __init__(self, paths: dict[str, str]):
        self._paths = paths

    def __getitem__(self, name: str) -> type:
        module, cls = self._paths[name].split(":")
        return getattr(importlib.import_module(module), cls)

    def __iter__(self):
        return iter(self._paths)

    def __len__(self) -> int:
        return len(self._paths)


BACKENDS: dict[str, Mapping[str, type]] = {family: _Family(p) for family, p in _PATHS.items()}
"""family ("daq", "camera", "spindle", "robot") -> backend name -> device class."""
