"""The twin's spindle controller as a Beckhoff PLC behind ``pyads.testserver.AdsTestServer``.

``TwinSpindlePlc`` holds the three PLC variables the ADS backend (``acq.devices.spindle_ads``) reads and
lets the measured speed follow the command at the twin's acceleration; ``wait_listening`` waits until a
test server started in another thread accepts connections.
"""

from __future__ import annotations

import socket
import struct
import time

import numpy as np


def wait_listening(host: str, port: int, timeout_s: float = 2.0) -> None:
    """Block until a server started in another thread accepts TCP connections on ``host:port``.

    ``AdsTestServer.start()`` returns before its thread calls ``listen()``; a client that connects at
    once can be refused. Raises ``TimeoutError`` naming the port after ``timeout_s``.
    """
    t_end = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > t_end:
                raise TimeoutError(f"nothing listens on {host}:{port} after {timeout_s:g} s") from None
            time.sleep(0.01)


class TwinSpindlePlc:
    """The twin's spindle controller as a PLC: an ``AdvancedHandler`` holding the three variables.

    The measured speed follows the command with the twin's acceleration limit (``accel_rpm_s``), updated
    on every ADS request; ``fault=True`` sets the error flag.
    """

    def __init__(self, *, accel_rpm_s: float = 25_000.0, var_speed_cmd: str = "GVL.fSpindleSpeedCmd",
                 var_speed_meas: str = "GVL.fSpindleSpeedAct", var_error: str = "GVL.bSpindleError"):
        from pyads import constants
        from pyads.testserver.advanced_handler import AdvancedHandler, PLCVariable

        plc = self

        class _Handler(AdvancedHandler):
            def handle_request(self, request):
                plc._advance()
                return super().handle_request(request)

        self.handler = _Handler()
        self.accel_rpm_s = float(accel_rpm_s)
        self.names = (var_speed_cmd, var_speed_meas, var_error)
        self._vars = {name: PLCVariable(name, value, ads_type, sym)
                      for name, value, ads_type, sym in ((var_speed_cmd, 0.0, constants.ADST_REAL32, "REAL"),
                                                         (var_speed_meas, 0.0, constants.ADST_REAL32, "REAL"),
                                                         (var_error, False, constants.ADST_BIT, "BOOL"))}
        for v in self._vars.values():
            self.handler.add_variable(v)
        self._t = time.monotonic()  # the PLC's own cycle clock (the twin hardware, not the session)

    def _advance(self) -> None:
        now = time.monotonic()
        dt, self._t = now - self._t, now
        cmd = struct.unpack("<f", self._vars[self.names[0]].value)[0]
        meas = struct.unpack("<f", self._vars[self.names[1]].value)[0]
        step = self.accel_rpm_s * dt
        self._vars[self.names[1]].value = struct.pack("<f", meas + float(np.clip(cmd - meas, -step, step)))

    @property
    def measured_rpm(self) -> float:
        return struct.unpack("<f", self._vars[self.names[1]].value)[0]

    def set_fault(self, on: bool = True) -> None:
        self._vars[self.names[2]].value = struct.pack("<?", bool(on))
