"""The closed loop of one trial: device I/O, servo loop (Algorithm 2) and decision loop on one clock.

Both loops are scheduled on the session clock (``VirtualClock`` on the twin: deterministic and faster
than real time; ``WallClock`` on real devices): each tick sleeps until its due time, polls the rig,
drains every device into the session writer and the loop's buffers, then runs. The planners take the
specimen's geometry from a :class:`~runtime.registration.SpecimenRegistration` (on the twin, sampled from
the plant; on a real rig, the lab's registration file); the twin's truth is used for evaluation only.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field

import numpy as np

from acq.devices.base import DeviceError

from .belief import Decision, DecisionLoop
from .config import TrialConfig
from .kinematics import IiwaKinematics, quat_to_rot
from .planner import APPROACH, CUT, RETRACT, LinePlanner, SpiralPlanner, Waypoints, straight
from .registration import SpecimenRegistration
from .safety import HOLD, SafetySupervisor, SensorStatus
from .safety import RETRACT as MODE_RETRACT
from .servo import VelocityServo


@dataclass
class LoopRecord:
    """What the loop keeps for the summary (decision ticks and per-window / per-truth-sample values)."""

    decisions: list[Decision] = field(default_factory=list)
    window_f_rms: list[float] = field(default_factory=list)
    truth_dT: list[np.ndarray] = field(default_factory=list)
    tip_bone_mm: list[np.ndarray] = field(default_factory=list)
    completed: bool = False
    end_reason: str = ""
    t_end_ns: int = 0
    servo_late_ns: list[int] = field(default_factory=list)  # how late each servo tick started
    decision_compute_ns: list[int] = field(default_factory=list)  # compute time of each decision tick

    def timing(self) -> dict:
        """Loop timing for the summary [ms]: servo-tick start lateness (0 on the virtual clock) and the
        decision tick's compute time (p50, p99, max)."""
        out = {}
        for name, v in (("servo_late", self.servo_late_ns), ("decision_compute", self.decision_compute_ns)):
            a = np.asarray(v, dtype=float) / 1e6
            out.update({f"{name}_p50_ms": float(np.percentile(a, 50)) if a.size else None,
                        f"{name}_p99_ms": float(np.percentile(a, 99)) if a.size else None,
                        f"{name}_max_ms": float(a.max()) if a.size else None})
        return out


class ClosedLoop:
    """Runs one trial on ``rig`` with ``decision`` (a :class:`DecisionLoop`), writing into ``writer``."""

    def __init__(self, cfg: TrialConfig, rig, clock, writer, decision: DecisionLoop, kin: IiwaKinematics,
                 initial_action: tuple[float, float, float], source: str,
                 registration: SpecimenRegistration) -> None:
        self.cfg, self.rig, self.clock, self.writer, self.decision, self.kin = cfg, rig, clock, writer, decision, kin
        self.source = source
        self.v_f, self.n, self.a_p = initial_action
        self._rejected_a_p: float | None = None  # the last pitch command refused (logged once)
        self.t0 = clock.now_ns()
        self.safety = SafetySupervisor(cfg.safety, self.t0)
        self.rec = LoopRecord()
        self.registration = registration
        self.origin_mm = np.asarray(registration.origin_mm, dtype=float)
        if cfg.protocol == "line":
            if registration.kind != "rib":
                raise ValueError(f"protocol 'line' needs a rib specimen, got {cfg.specimen!r}")
            self.planner = LinePlanner(registration.width_mm, self.origin_mm)
        else:
            if registration.kind != "skull":
                raise ValueError(f"protocol 'spiral' needs a skull specimen, got {cfg.specimen!r}")
            self.planner = SpiralPlanner(registration.contours, self.origin_mm, registration.curvature_radius_mm,
                                         min_clearance_mm=cfg.safety.min_clearance_mm)
        daq = rig.daq
        self._force_idx = [i for i, c in enumerate(daq.channels) if c.name != "p"]
        self._audio_idx = [i for i, c in enumerate(daq.channels) if c.name == "p"][0]
        self._scale = np.array([c.scale for c in daq.channels])
        self.last = {"daq": None, "camera": None, "robot": None}
        self._daq_codes_prev: np.ndarray | None = None
        self._daq_same_since: int | None = None
        self.p_meas_m: np.ndarray | None = None
        self.n_meas = 0.0
        self.f_rms: float | None = None
        self.dT_hat: float | None = None
        self.phi_hint = 0.0
        self.retracting = False
        self.finishing = False
        self.lost: dict[str, str] = {}  # device family -> the error that stopped it

    # ---- device I/O -------------------------------------------------------------------------
    def _read(self, dev) -> list:
        """``dev.read()``; a device that fails delivers nothing from then on, so its watchdog trips (hold,
        then retract) and the trial ends in a safe state with the device's message in the events."""
        if dev.family in self.lost:
            return []
        try:
            return dev.read()
        except DeviceError as exc:
            self.lost[dev.family] = str(exc)
            self.writer.add_event(self.clock.now_ns(), "error", {"device": dev.family, "message": str(exc)}, "error")
            return []

    def drain(self, t_ns: int) -> None:
        """Move everything the devices produced into the writer and the loop's buffers."""
        rig, w = self.rig, self.writer
        daq = rig.daq
        for blk in self._read(daq):
            t_first = daq.t_first_ns + round(blk.first_index * 1e9 / daq.fs_hz)
            w.add_force(t_first, blk.first_index, daq.fs_hz, [daq.channels[i] for i in self._force_idx],
                        blk.codes[:, self._force_idx])
            w.add_audio(t_first, daq.fs_hz, blk.codes[:, self._audio_idx])
            if len(blk.codes) == 0:
                continue
            self.last["daq"] = t_first + round((len(blk.codes) - 1) * 1e9 / daq.fs_hz)
            f = blk.codes[:, self._force_idx]
            same = self._daq_codes_prev is not None and bool(np.all(f == f[0])) and bool(
                np.array_equal(f[0], self._daq_codes_prev))
            if not same:
                self._daq_same_since = None
            elif self._daq_same_since is None:
                self._daq_same_since = t_first
            self._daq_codes_prev = f[-1].copy()
            phys = blk.codes * self._scale
            n_rpm = self.n_meas if self.n_meas > 0 else self.n
            if self.decision.feed(phys[:, self._force_idx], phys[:, self._audio_idx], n_rpm, self.v_f):
                self.f_rms = self.decision._last["f_rms"]
                self.rec.window_f_rms.append(self.f_rms)
        for fr in self._read(rig.camera):
            w.add_ir(fr)
            self.last["camera"] = fr.t_ns
        for rb in self._read(rig.robot):
            w.add_robot(rb)
            if len(rb.t_ns):
                self.last["robot"] = int(rb.t_ns[-1])
                self.p_meas_m = np.asarray(rb.tcp_pos[-1], dtype=float)
                self.rec.tip_bone_mm.append(rb.tcp_pos * 1e3 - self.origin_mm)
        for sb in self._read(rig.spindle):
            w.add_spindle(sb)
            if len(sb.t_ns):
                self.n_meas = float(sb.n_meas[-1])
        if rig.truth is not None:
            for tb in rig.truth.read():
                w.add_truth(tb)
                self.rec.truth_dT.append(np.asarray(tb.dT, dtype=float))
            for ft in rig.truth.read_frames():
                w.add_frame_truth(ft)
        for dev in rig.devices:
            for kind, level, detail in dev.counters.take_events():
                w.add_event(t_ns, kind, {"device": dev.family, **detail}, level)

    # ---- planning -----------------------------------------------------------------------------
    def _bone(self, p_mm_world: np.ndarray) -> np.ndarray:
        return p_mm_world - self.origin_mm

    def _cutting(self) -> bool:
        s = self.servo
        return s.i_next < len(s.wp) and int(s.wp.kind[s.i_next]) == CUT

    def _replan(self, t_ns: int, a_p: float) -> None:
        s = self.servo
        if s.finished or self.finishing or self.retracting:
            return  # the path is done: a late pitch command must not start it again
        p = self._bone(s.p_ref_mm)
        if isinstance(self.planner, SpiralPlanner):
            new = self.planner.replan(p, a_p, self._cutting(), self.phi_hint)
        else:
            new = self.planner.replan(p, a_p, self._cutting())
        if isinstance(new, str):
            # the policy asks again every tick: log a refusal once per distinct request
            if self._rejected_a_p is None or abs(a_p - self._rejected_a_p) > self.cfg.depth_deadband_mm:
                self.safety.reject(t_ns, "pitch_rejected", new, a_p=a_p)
                self._rejected_a_p = a_p
            return
        self._rejected_a_p = None
        jump = float(np.linalg.norm(new.pos_mm[0] - s.p_ref_mm))
        s.set_waypoints(new)
        self.a_p = a_p
        self.writer.add_event(t_ns, "note", {"replan": True, "a_p": a_p, "jump_mm": jump})

    def _retract(self, t_ns: int) -> None:
        s = self.servo
        axis = quat_to_rot(s.quat_ref)[:, 2]  # tool axis (points into the bone)
        end = s.p_ref_mm - self.cfg.safety.retract_mm * axis
        pts = straight(s.p_ref_mm, end, 0.1)
        s.set_waypoints(Waypoints(pts, np.tile(s.quat_ref, (len(pts), 1)), np.zeros(len(pts)),
                                  np.full(len(pts), RETRACT, np.int8), pts - self.origin_mm))
        self.retracting = True

    # ---- the loops ---------------------------------------------------------------------------
    def start(self) -> None:
        q0 = self.rig.robot.latest_q()
        p0, _ = self.kin.fk(q0)
        wp = self.planner.initial(self._bone(p0 * 1e3), self.a_p)
        self.servo = VelocityServo(self.cfg.servo, self.kin, q0, wp)
        self.rig.spindle.set_speed(self.n)
        self.writer.add_event(self.t0, "action", {"v_f": self.v_f, "n": self.n, "a_p": self.a_p, "source": "initial"})

    def servo_tick(self, t_ns: int, dt_meas_s: float) -> bool:
        """One Algorithm-2 tick at ``t_ns``; returns False when the trial is over."""
        s, saf = self.servo, self.safety
        limit = None
        p_bone = self._bone(s.p_ref_mm)
        if self._cutting() or self.retracting:
            limit = self.planner.dura_limit_z_mm(p_bone, self.cfg.safety.dura_margin_mm) if isinstance(
                self.planner, SpiralPlanner) else self.planner.dura_limit_z_mm(p_bone)
        track = None
        if self.p_meas_m is not None and len(self.rec.tip_bone_mm):
            d = s.p_cmd_m - self.p_meas_m
            track = math.sqrt(float(d @ d)) * 1e3
        same = 0.0 if self._daq_same_since is None else (t_ns - self._daq_same_since) / 1e9
        st = SensorStatus(t_ns, self.last["daq"], self.last["camera"], self.last["robot"], same, self.f_rms,
                          self.dT_hat, track, float(p_bone[2]), limit, self.decision.dT_bound)
        mode = saf.update(st)
        if mode == MODE_RETRACT and not self.retracting:
            self._retract(t_ns)
        if s.finished:
            if self.retracting:
                return False
            self.rec.completed = not self.retracting
            self.finishing = True
            self._retract(t_ns)
        kind = int(s.wp.kind[min(s.i_next, len(s.wp) - 1)])
        if kind == CUT:
            s.v_ref = self.v_f
        elif kind == APPROACH:
            s.v_ref = self.cfg.servo.approach_mm_s
        else:
            s.v_ref = self.cfg.servo.retract_mm_s
        hold = mode == HOLD and not self.retracting
        q, reason = s.step(dt_meas_s, self.p_meas_m, hold=hold)
        if isinstance(self.planner, SpiralPlanner) and kind == CUT and s.i_next < len(s.wp):
            self.phi_hint = float(s.wp.phase[max(s.i_next - 1, 0)])
        saf.servo_fault(reason)
        if reason is None:
            self.rig.robot.command_joints(q)
        return True

    def decision_tick(self, t_ns: int) -> None:
        d = self.decision.decide(t_ns)
        if d is None:
            return
        self.rec.decisions.append(d)
        self.safety.decision_fault(None if d.valid else d.fault)
        self.dT_hat = d.dT_hat if math.isfinite(d.dT_hat) else None
        if not d.valid or self.retracting:
            return
        self.writer.add_event(t_ns, "belief", {"dT_hat": d.dT_hat, "f_rms": d.f_rms, "s_ent": d.s_ent, "p": list(d.p),
                                               "dT_bound": d.dT_bound})
        v_f, n, a_p = d.action
        self.writer.add_event(t_ns, "action", {"v_f": v_f, "n": n, "a_p": a_p, "source": self.source})
        self.v_f = v_f
        if abs(n - self.n) > 1.0:
            self.n = n
            self.rig.spindle.set_speed(n)
        if abs(a_p - self.a_p) > self.cfg.depth_deadband_mm:
            self._replan(t_ns, a_p)

    def run(self, max_duration_s: float) -> LoopRecord:
        """Run both loops until the path and the final retract are done, a safety stop, or the time limit."""
        self.start()
        gc_was_enabled = gc.isenabled()
        gc.disable()  # the collector runs in the slack after each decision tick, never inside a tick
        try:
            self._run_ticks(max_duration_s)
        finally:
            if gc_was_enabled:
                gc.enable()
        self.rec.end_reason = "completed" if self.rec.completed else (self.safety.retract_cause or "stopped")
        self.rec.t_end_ns = self.clock.now_ns()
        return self.rec

    def _run_ticks(self, max_duration_s: float) -> None:
        clock, w = self.clock, self.writer
        servo_ns = int(round(1e9 / self.cfg.servo.rate_hz))
        dec_ns = int(round(1e9 / self.cfg.decision_hz))
        t_end = self.t0 + int(round(max_duration_s * 1e9))
        t_servo, t_dec, t_last = self.t0 + servo_ns, self.t0 + dec_ns, self.t0
        timed_out = False
        while True:
            t = min(t_servo, t_dec)
            if t > t_end and not self.retracting:
                timed_out = True
                self.safety.trip(t, "timeout", f"trial exceeded {max_duration_s:g} s")
            clock.sleep_until(t)
            now = clock.now_ns()
            self.rig.poll(now)
            self.drain(now)
            decided = t == t_dec
            if decided:
                c0 = time.perf_counter_ns()
                self.decision_tick(now)
                self.rec.decision_compute_ns.append(time.perf_counter_ns() - c0)
                t_dec += dec_ns
            if t == t_servo:
                self.rec.servo_late_ns.append(now - t)
                alive = self.servo_tick(now, (now - t_last) / 1e9)
                t_last = now
                t_servo += servo_ns
                if not alive:
                    break
            w.pump()  # the slack after the ticks: the session's messages are encoded here, never beside a tick
            if decided:
                gc.collect(1)  # young objects only, so well under a tick
            if timed_out and now > t_end + int(30e9):
                break
        self.rig.spindle.set_speed(0.0)
        for _ in range(10):  # record the spindle stop and the robot settling on its last command
            t_servo += servo_ns
            clock.sleep_until(t_servo)
            self.rig.poll(clock.now_ns())
            self.drain(clock.now_ns())
            w.pump()
