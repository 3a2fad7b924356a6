"""The real device backends never import a test twin: a production rig loads no simulator."""

import json
import subprocess
import sys

import pytest

REAL_BACKENDS = ("acq.devices.spindle_ads", "acq.devices.robot_dds", "acq.devices.daq_nidaqmx",
                 "acq.devices.thermal_opencv")
TWIN_MODULES = ("acq.devices.twins", "acq.devices.twin",
                "pyads.testserver")

_PROBE = """
import importlib, json, sys
importlib.import_module(sys.argv[1])
print(json.dumps(sorted(sys.modules)))
"""


def _modules_after_import(module: str) -> list[str]:
    res = subprocess.run([sys.executable, "-c", _PROBE, module], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.mark.parametrize("backend", REAL_BACKENDS)
def test_a_real_backend_imports_no_twin_module(backend):
    loaded = _modules_after_import(backend)
    assert backend in loaded
    twins = [m for m in loaded if any(m == t or m.startswith(t + ".") for t in TWIN_MODULES)]
    assert twins == [], f"{backend} imported {twins}"


def test_the_probe_sees_a_twin_module_when_one_is_imported():
    loaded = _modules_after_import("acq.devices.twins.spindle_plc")
    assert "acq.devices.twins.spindle_plc" in loaded and "acq.devices.spindle_ads" not in loaded
