"""Safety supervisor between the decision loop and the devices.

Hard limits (force, temperature, dura) retract at once; the force's after two windows above it (or one
far above). The temperature hard limit acts on the estimates (dT_hat and the thermal bound); the
observer's upper bound dT_hi, a "might be", acts on the cooling dwell and the safety filter. The temperature the supervisor checks is the
largest of the observer's dT_hat, its conformal upper bound dT_hi and the grey-box thermal bound (a physical model of the heat input that
extrapolates where the network may not). Above the policy's own threshold ``dT_max`` it holds the feed
until that temperature has fallen ``thermal_hysteresis_c`` below it (a cooling dwell), and retracts if
it has not within ``thermal_hold_max_s``. Watchdog faults (stale DAQ, camera or robot
state, frozen DAQ, NaN or out-of-range observer/policy output, refused servo commands, tracking error)
hold the feed and retract when they persist longer than ``hold_s``. Retract is latched: once started the
trial ends. Every intervention is recorded as an event ``(t_ns, detail)`` with ``detail["cause"]`` and
``detail["action"]`` (``hold``, ``resume``, ``retract``, ``reject``).
"""

from __future__ import annotations

from dataclasses import dataclass

from .config import SafetyConfig

RUN, HOLD, RETRACT = "run", "hold", "retract"


@dataclass(frozen=True, kw_only=True)
class SensorStatus:
    """What the supervisor sees each servo tick, by keyword; times on the session clock [ns] (None: never
    seen), force [N], temperatures [C], lengths [mm]."""

    t_ns: int
    last_daq_ns: int | None
    last_camera_ns: int | None
    last_robot_ns: int | None
    daq_unchanged_s: float
    f_rms_n: float | None
    dT_hat_c: float | None
    tracking_error_mm: float | None
    z_ref_mm: float | None = None
    z_limit_mm: float | None = None
    dT_bound_c: float | None = None
    dT_hi_c: float | None = None


class SafetySupervisor:
    """Latching supervisor: ``update(status) -> mode`` with mode ``run``, ``hold`` or ``retract``."""

    def __init__(self, cfg: SafetyConfig, t0_ns: int) -> None:
        self.cfg = cfg
        self.t0_ns = int(t0_ns)
        self.mode = RUN
        self.events: list[tuple[int, dict]] = []
        self._since: dict[str, int] = {}  # active soft fault -> onset t_ns
        self._decision_fault: str | None = None
        self._servo_fault: str | None = None
        self.retract_cause: str | None = None
        self._thermal_since: int | None = None  # onset of the current cooling dwell
        self._dwell_done_s = 0.0  # total of the dwells that have ended
        self._force_since: int | None = None  # F_rms above the hard limit since

    # ---- inputs from the loops --------------------------------------------------------------
    def decision_fault(self, reason: str | None) -> None:
        """Observer/policy output unusable (``reason``) or usable again (``None``)."""
        self._decision_fault = reason

    def servo_fault(self, reason: str | None) -> None:
        """The servo refused a command (joint limit, IK) or sent one again (``None``)."""
        self._servo_fault = reason

    def reject(self, t_ns: int, cause: str, reason: str, **detail) -> None:
        """Log a rejected command (e.g. a pitch change with too little remaining clearance)."""
        self._event(t_ns, cause, "reject", reason, **detail)

    def _event(self, t_ns: int, cause: str, action: str, reason: str, **detail) -> None:
        self.events.append((int(t_ns), {"cause": cause, "action": action, "reason": reason,
                                        "t_s": (t_ns - self.t0_ns) / 1e9, **detail}))

    def trip(self, t_ns: int, cause: str, reason: str, **detail) -> str:
        """Start the (latched) retract for ``cause``."""
        if self.mode != RETRACT:
            self.mode = RETRACT
            self.retract_cause = cause
            self._event(t_ns, cause, "retract", reason, **detail)
        return self.mode

    # ---- the check ------------------------------------------------------------------------
    def soft_faults(self, s: SensorStatus) -> dict[str, str]:
        """Active watchdog faults: cause -> reason, in priority order (sensor watchdogs first, then the
        decision loop, the servo and tracking, which a sensor fault can cause)."""
        c, out = self.cfg, {}
        for name, last, limit in (("daq_stale", s.last_daq_ns, c.daq_timeout_s),
                                  ("camera_stale", s.last_camera_ns, c.camera_timeout_s),
                                  ("robot_stale", s.last_robot_ns, c.robot_timeout_s)):
            ref = self.t0_ns if last is None else last
            age = (s.t_ns - ref) / 1e9
            if age > limit:
                out[name] = f"no {name.split('_')[0]} data for {age:.3f} s (limit {limit} s)"
        if s.daq_unchanged_s > c.frozen_window_s:
            out["daq_frozen"] = f"force codes unchanged for {s.daq_unchanged_s:.3f} s"
        if self._decision_fault:
            out["decision"] = self._decision_fault
        if self._servo_fault:
            out["servo"] = self._servo_fault
        if s.tracking_error_mm is not None and s.tracking_error_mm > c.tracking_limit_mm:
            out["tracking"] = f"tracking error {s.tracking_error_mm:.2f} mm above {c.tracking_limit_mm} mm"
        return out

    def update(self, s: SensorStatus) -> str:
        """Check the hard limits and watchdogs at ``s.t_ns``; return the mode for this servo tick."""
        if self.mode == RETRACT:
            return self.mode
        c = self.cfg
        tripped = self._force_check(s)
        if tripped is not None:
            return tripped
        temp, source = self.temperature(s)
        hard, hard_source = self.temperature(s, with_upper=False)  # estimates, not the upper bound
        if hard is not None and hard > c.dT_limit_c:
            return self.trip(s.t_ns, "temperature", f"{hard_source} {hard:.1f} C above the hard limit "
                             f"{c.dT_limit_c:.1f} C", value=hard, source=hard_source)
        if s.z_ref_mm is not None and s.z_limit_mm is not None and s.z_ref_mm < s.z_limit_mm:
            return self.trip(s.t_ns, "dura", f"target z {s.z_ref_mm:.2f} mm below the limit {s.z_limit_mm:.2f} mm")
        cooling = self._thermal_dwell(s, temp, source)
        if cooling is not None:
            return cooling
        faults = self.soft_faults(s)
        for cause in list(self._since):
            if cause not in faults:
                del self._since[cause]
                self._event(s.t_ns, cause, "resume", "fault cleared")
        for cause, reason in faults.items():
            if cause not in self._since:
                self._since[cause] = s.t_ns
                self._event(s.t_ns, cause, "hold", reason)
            elif (s.t_ns - self._since[cause]) / 1e9 > c.hold_s:
                # retract now, but name the root cause: faults are in priority order, sensors first (a
                # frozen or lost sensor makes the observer's input NaN, not the other way round)
                root = next(iter(faults))
                why = faults[root] if root == cause else f"{faults[root]} (and {cause}: {reason})"
                return self.trip(s.t_ns, root, f"{why}; persisted beyond {c.hold_s} s")
        self.mode = HOLD if faults or self._thermal_since is not None else RUN
        return self.mode

    def _force_check(self, s: SensorStatus) -> str | None:
        """The force hard limit: retract when F_rms stays above it for ``force_persist_s`` (two windows: a
        strut of porous bone breaking is a one-window impulse, not an overload) or exceeds it by
        ``force_spike_margin_n`` at once."""
        c, f = self.cfg, s.f_rms_n
        if f is None or f <= c.force_limit_n:
            self._force_since = None
            return None
        if self._force_since is None:
            self._force_since = s.t_ns
        held = (s.t_ns - self._force_since) / 1e9
        if f > c.force_limit_n + c.force_spike_margin_n or held >= c.force_persist_s:
            return self.trip(s.t_ns, "force", f"F_rms {f:.1f} N above the hard limit {c.force_limit_n:.1f} N"
                             + (f" for {held:.2f} s" if held > 0 else ""), value=f)
        return None

    @staticmethod
    def temperature(s: SensorStatus, with_upper: bool = True) -> tuple[float | None, str]:
        """The temperature rise the limits act on: max(dT_hat, dT_hi, thermal bound), and which one it is
        (dT_hi >= dT_hat where the observer has an upper bound); ``with_upper`` False leaves dT_hi out
        (the estimates alone, for the hard limit)."""
        cues = [(v, name) for v, name in ((s.dT_hat_c, "dT_hat"), (s.dT_hi_c if with_upper else None, "dT_hi"),
                                          (s.dT_bound_c, "thermal bound")) if v is not None]
        if not cues:
            return None, ""
        return max(cues)

    def _thermal_dwell(self, s: SensorStatus, temp: float | None, source: str) -> str | None:
        """Start, end or time out the cooling dwell; returns a mode only when it retracts. The dwell starts
        above ``dT_max_c + dwell_margin_c`` (the margin is for a safety filter in front, which keeps the cue
        at the threshold itself) and ends ``thermal_hysteresis_c`` below ``dT_max_c``."""
        c = self.cfg
        if not c.thermal_hold or temp is None:
            return None
        start = c.dT_max_c + c.dwell_margin_c
        if self._thermal_since is None:
            if temp > start:
                self._thermal_since = s.t_ns
                self._event(s.t_ns, "temperature_dwell", "hold", f"{source} {temp:.1f} C above "
                            f"{start:.1f} C: feed held to cool", value=temp, source=source)
        elif temp < c.dT_max_c - c.thermal_hysteresis_c:
            held_s = (s.t_ns - self._thermal_since) / 1e9
            self._event(s.t_ns, "temperature_dwell", "resume", f"{source} {temp:.1f} C: cooled", held_s=held_s)
            self._dwell_done_s += held_s
            self._thermal_since = None
        elif (s.t_ns - self._thermal_since) / 1e9 > c.thermal_hold_max_s:
            return self.trip(s.t_ns, "temperature", f"{source} {temp:.1f} C still above "
                             f"{c.dT_max_c - c.thermal_hysteresis_c:.1f} C after a {c.thermal_hold_max_s:g} s "
                             "cooling dwell", value=temp, source=source)
        return None

    def cooling_dwell_s(self, t_ns: int) -> float:
        """Time [s] the feed has been held to cool, up to ``t_ns`` (a dwell still open counts so far)."""
        open_s = 0.0 if self._thermal_since is None else max(0.0, (t_ns - self._thermal_since) / 1e9)
        return self._dwell_done_s + open_s

    def interventions(self) -> list[dict]:
        """Every event as ``{t_ns, cause, action, reason, ...}`` for the summary."""
        return [{"t_ns": t, **d} for t, d in self.events]
