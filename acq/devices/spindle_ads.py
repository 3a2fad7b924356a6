"""Spindle through a Beckhoff PLC over ADS (``pyads``): named PLC variables, batched reads by handle.

The PLC holds three variables (names from the rig file): the speed command [rpm] (REAL), the measured
speed [rpm] (REAL) and the controller's error flag (BOOL). ``set_speed`` refuses speeds outside the
rig's range and the command written to the PLC moves towards the target at most ``ramp_rpm_s``; every
``read()`` polls the PLC at ``rate_hz`` with one ``read_list_by_name`` (one ADS sum-read of the three
variables through cached handles and symbol info). A lost connection stops the stream with an event and
``read()`` raises ``DeviceError``; a set error flag is reported in ``fault`` and as an event once.

The twin behind this protocol (a PLC for ``pyads.testserver.AdsTestServer``) is
``acq.devices.twins.spindle_plc.TwinSpindlePlc``; this module never imports it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..clock import Clock
from .base import DeviceError, Spindle, SpindleBlock


class AdsSpindle(Spindle):
    """Spindle speed command and read-back over ADS (see the module docstring)."""

    def __init__(self, *, address: str = "127.0.0.1", ams_net_id: str = "", ams_port: int = 851,
                 n_min_rpm: float = 5000.0, n_max_rpm: float = 40000.0, ramp_rpm_s: float = 25000.0,
                 rate_hz: float = 100.0, var_speed_cmd: str = "GVL.fSpindleSpeedCmd",
                 var_speed_meas: str = "GVL.fSpindleSpeedAct", var_error: str = "GVL.bSpindleError",
                 var_enable: str = "GVL.bSpindleEnable", model: str = "", connect_timeout_s: float = 3.0):
        super().__init__()
        if not 0 <= n_min_rpm < n_max_rpm:
            raise ValueError(f"need 0 <= n_min_rpm < n_max_rpm, got {n_min_rpm}, {n_max_rpm}")
        if not ramp_rpm_s > 0 or not rate_hz > 0:
            raise ValueError("ramp_rpm_s and rate_hz must be positive")
        self.address, self.ams_net_id = address, ams_net_id or f"{address}.1.1"
        self.ams_port, self.model = int(ams_port), model
        self.n_range = (float(n_min_rpm), float(n_max_rpm))
        self.ramp_rpm_s, self.rate_hz = float(ramp_rpm_s), float(rate_hz)
        self.vars = {"cmd": var_speed_cmd, "meas": var_speed_meas, "error": var_error, "enable": var_enable}
        self.connect_timeout_s = float(connect_timeout_s)
        self._plc = None
        self._target = self._cmd = 0.0
        self._t_last: int | None = None
        self._fault_reported = False
        self._lost: str | None = None

    @classmethod
    def from_rig_section(cls, s: dict[str, Any]) -> "AdsSpindle":
        return cls(address=s["address"], ams_net_id=s["ams_net_id"], ams_port=s["ams_port"],
                   n_min_rpm=s["n_min_rpm"], n_max_rpm=s["n_max_rpm"], ramp_rpm_s=s["ramp_rpm_s"],
                   rate_hz=s["rate_hz"], var_speed_cmd=s["var_speed_cmd"], var_speed_meas=s["var_speed_meas"],
                   var_error=s["var_error"], var_enable=s["var_enable"], model=s["model"],
                   connect_timeout_s=s["connect_timeout_s"])

    def _where(self) -> str:
        return f"spindle at {self.address} (AMS {self.ams_net_id}:{self.ams_port})"

    def describe(self) -> dict[str, Any]:
        return {"backend": "ads", "model": self.model, "address": self.address, "ams_net_id": self.ams_net_id,
                "ams_port": self.ams_port, "rate_hz": self.rate_hz, "n_range_rpm": list(self.n_range),
                "ramp_rpm_s": self.ramp_rpm_s, "variables": dict(self.vars)}

    def connect(self) -> None:
        import pyads

        _check_port_answers(self.address, 48898, self.connect_timeout_s, self._where())
        self._plc = pyads.Connection(self.ams_net_id, self.ams_port, self.address)
        try:
            self._plc.open()
            self._plc.set_timeout(int(self.connect_timeout_s * 1000))
            values = self._plc.read_list_by_name([self.vars["cmd"], self.vars["meas"], self.vars["error"]])
        except pyads.ADSError as exc:
            self.close()
            raise DeviceError(f"{self._where()}: spindle.var_*: cannot read the PLC variables "
                              f"({', '.join(self.vars.values())}): {exc}") from None
        self._cmd = float(values[self.vars["cmd"]])
        self._target = self._cmd

    def start(self, clock: Clock) -> None:
        super().start(clock)
        self._t_last = clock.now_ns()

    def close(self) -> None:
        if self._plc is not None:
            try:
                self._plc.close()
            except Exception:
                pass
            self._plc = None

    def set_speed(self, n_rpm: float) -> None:
        """Set the target speed [rpm]; the command ramps towards it at ``ramp_rpm_s``."""
        lo, hi = self.n_range
        if not (lo <= float(n_rpm) <= hi or float(n_rpm) == 0.0):
            raise ValueError(f"n={n_rpm:g} rpm is outside the spindle's range [{lo:g}, {hi:g}] rpm (or 0 to stop)")
        self._target = float(n_rpm)

    def read(self) -> list[SpindleBlock]:
        """Advance the ramp and poll the PLC once per ``1 / rate_hz`` elapsed; one block per call."""
        import pyads

        if self._lost:
            raise DeviceError(self._lost)
        if self._plc is None:
            raise DeviceError(f"{self._where()}: read() before connect()")
        now = self.clock.now_ns()
        if now - self._t_last < 1e9 / self.rate_hz:
            return []
        dt = (now - self._t_last) / 1e9
        self._t_last = now
        step = self.ramp_rpm_s * dt
        self._cmd += float(np.clip(self._target - self._cmd, -step, step))
        try:
            self._plc.write_by_name(self.vars["cmd"], self._cmd, pyads.PLCTYPE_REAL)
            values = self._plc.read_list_by_name([self.vars["cmd"], self.vars["meas"], self.vars["error"]])
        except (pyads.ADSError, OSError) as exc:
            self._lost = f"{self._where()}: stream stopped: connection lost ({exc})"
            self.counters.events.append(("device_lost", "error", {"stream": "spindle", "message": self._lost}))
            return []
        fault = bool(values[self.vars["error"]])
        if fault and not self._fault_reported:
            self.counters.events.append(("spindle_fault", "error", {"stream": "spindle",
                                                                    "variable": self.vars["error"]}))
        self._fault_reported = fault
        return [SpindleBlock(np.array([now], np.int64), np.array([float(values[self.vars["cmd"]])]),
                             np.array([float(values[self.vars["meas"]])]), np.array([fault]))]


def _check_port_answers(host: str, port: int, timeout_s: float, where: str) -> None:
    """Fail fast (``DeviceError``) when nothing listens on ``host:port`` (the ADS router port)."""
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise DeviceError(f"{where}: spindle.address: no ADS router answers on {host}:{port} "
                          f"within {timeout_s:g} s ({exc.strerror or exc})") from None
