"""The closed loop of one trial: servo loop (Algorithm 2) and decision loop on one clock, as explicit phases.

Both loops are scheduled on the session clock (``VirtualClock`` on the twin: deterministic and faster
than real time; ``WallClock`` on real devices): each tick sleeps until its due time, polls the rig,
routes every device's blocks through the session pipeline (:class:`acq.session.SessionRun`, which also
writes them), takes what the loop needs from them, then runs. The planners take the specimen's geometry
from a :class:`~runtime.registration.SpecimenRegistration` (on the twin, sampled from the plant; on a real
rig, the lab's registration file); the twin's truth is used for evaluation only.

Phases (:class:`Phase`), changed only by :meth:`ClosedLoop._advance_phase` and each logged as a
``phase`` event::

    approach --(servo reaches the first cut waypoint)--> cut
    approach, cut --(path finished: completed)--> retract
    approach, cut --(supervisor retract: a fault)--> retract
    retract --(retract path finished)--> done

``hold`` is a sub-state of approach and cut: the supervisor holds the feed (a watchdog fault or a
cooling dwell) and the servo stands still until it clears.
"""

from __future__ import annotations

import gc
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Iterator

import numpy as np

from acq.session import Delivered, SessionRun

from .belief import CUTTING_FORCE_N, Decision, DecisionLoop
from .config import TrialConfig
from .ir_correction import IrFeedback
from .kinematics import IiwaKinematics, quat_to_rot
from .planner import APPROACH, CUT, RETRACT, LinePlanner, SpiralPlanner, Waypoints, straight
from .planner.path import Planner
from .registration import SpecimenRegistration
from .safety import HOLD, SafetySupervisor, SensorStatus
from .safety import RETRACT as MODE_RETRACT
from .safety_filter import FilterConfig, SafetyFilter
from .servo import VelocityServo


class Phase(str, Enum):
    APPROACH = "approach"
    CUT = "cut"
    RETRACT = "retract"
    DONE = "done"


MOVING = (Phase.APPROACH, Phase.CUT)


@contextmanager
def paused_gc() -> Iterator[None]:
    """Pause the cyclic garbage collector for the block (the loop collects the young generations in its
    slack instead, never inside a tick), then restore the state it found."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


@dataclass
class LoopRecord:
    """What the loop keeps for the summary (decision ticks and per-window / per-truth-sample values)."""

    decisions: list[Decision] = field(default_factory=list)
    window_f_rms: list[float] = field(default_factory=list)
    truth_dT: list[np.ndarray] = field(default_factory=list)
    truth_t_ns: list[np.ndarray] = field(default_factory=list)
    tip_bone_mm: list[np.ndarray] = field(default_factory=list)
    completed: bool = False
    end_reason: str = ""
    t_end_ns: int = 0
    servo_late_ns: list[int] = field(default_factory=list)  # how late each servo tick started
    decision_compute_ns: list[int] = field(default_factory=list)  # compute time of each decision tick
    filter_changes: list[tuple[float, float]] = field(default_factory=list)  # (policy - sent) v_f, n per filtered tick
    filter_holds: int = 0  # filtered episodes that reached the feed floor
    filter_reflexes: int = 0  # force reflexes between decisions (ClosedLoop._force_reflex)
    ticks_in_cut: int = 0

    def filter_summary(self, decision_dt_s: float) -> dict:
        """The safety filter's figures for the summary: ticks filtered, time filtered [s], mean change of the
        feed [mm/s] and speed [rpm] (policy's minus sent) over the filtered ticks, feed-floor episodes."""
        ch = np.asarray(self.filter_changes, dtype=float).reshape(-1, 2)
        return {"filter_ticks": int(len(ch)), "filter_time_s": float(len(ch) * decision_dt_s),
                "filter_share": float(len(ch) / self.ticks_in_cut) if self.ticks_in_cut else 0.0,
                "filter_mean_dv_f_mm_s": float(ch[:, 0].mean()) if len(ch) else 0.0,
                "filter_mean_dn_rpm": float(ch[:, 1].mean()) if len(ch) else 0.0,
                "filter_holds": int(self.filter_holds), "filter_reflexes": int(self.filter_reflexes)}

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


@dataclass
class Sensed:
    """The newest of what the devices told the loop; times on the session clock [ns] (None: never)."""

    last_daq_ns: int | None = None
    last_camera_ns: int | None = None
    last_robot_ns: int | None = None
    daq_same_since_ns: int | None = None  # force codes frozen since (a stuck DAQ repeats its last sample)
    daq_codes_prev: np.ndarray | None = None
    p_meas_m: np.ndarray | None = None  # measured TCP position
    n_meas_rpm: float = 0.0
    f_rms_n: float | None = None
    dT_hat_c: float | None = None
    dT_hi_c: float | None = None

    def daq_unchanged_s(self, t_ns: int) -> float:
        return 0.0 if self.daq_same_since_ns is None else (t_ns - self.daq_same_since_ns) / 1e9

    def note_force_codes(self, t_first: int, f: np.ndarray) -> None:
        same = self.daq_codes_prev is not None and bool(np.all(f == f[0])) and bool(
            np.array_equal(f[0], self.daq_codes_prev))
        if not same:
            self.daq_same_since_ns = None
        elif self.daq_same_since_ns is None:
            self.daq_same_since_ns = t_first
        self.daq_codes_prev = f[-1].copy()


@dataclass
class Commanded:
    """The action in force: feed v_f [mm/s], spindle speed n [rpm], depth/pitch a_p [mm]."""

    v_f: float
    n: float
    a_p: float


@dataclass
class Schedule:
    """When the two loops tick next on the session clock [ns], and the instant being run.

    ``t_end``: the time limit (the supervisor trips ``timeout`` at the first instant after it while
    moving); ``over``: the run is finished (phase done, or 30 s past the limit)."""

    servo_ns: int
    dec_ns: int
    t_end: int
    max_duration_s: float
    t_servo: int
    t_dec: int
    t_last: int
    timed_out: bool = False
    over: bool = False
    t: int = 0  # the instant's due time
    now: int = 0  # its time on the clock after the sleep
    decided: bool = False  # the instant had a decision tick

    @classmethod
    def of(cls, t0: int, cfg: TrialConfig, max_duration_s: float) -> "Schedule":
        servo_ns, dec_ns = int(round(1e9 / cfg.servo.rate_hz)), int(round(1e9 / cfg.decision_hz))
        return cls(servo_ns, dec_ns, t0 + int(round(max_duration_s * 1e9)), max_duration_s, t0 + servo_ns,
                   t0 + dec_ns, t0)

    def next_ns(self) -> int:
        """The next instant's due time: the earlier of the two loops' next ticks."""
        return min(self.t_servo, self.t_dec)


def make_planner(cfg: TrialConfig, registration: SpecimenRegistration) -> Planner:
    """The rib line (protocol ``line``) or the skull spiral (``spiral``) on the registered geometry."""
    origin = np.asarray(registration.origin_mm, dtype=float)
    if cfg.protocol == "line":
        if registration.kind != "rib":
            raise ValueError(f"protocol 'line' needs a rib specimen, got {cfg.specimen!r}")
        return LinePlanner(registration.width_mm, origin)
    if registration.kind != "skull":
        raise ValueError(f"protocol 'spiral' needs a skull specimen, got {cfg.specimen!r}")
    return SpiralPlanner(registration.contours, origin, registration.curvature_radius_mm,
                         min_clearance_mm=cfg.safety.min_clearance_mm, inner_z=registration.inner_z)


def make_filter(cfg: FilterConfig, safety, decision: DecisionLoop) -> SafetyFilter:
    """The trial's safety filter: the policy's thresholds, the observer bundle's force exponents, and the
    thermal bound's prediction of the cue (none without a bound: then only the force is filtered)."""
    bound = decision.bound_filter
    predict = None
    if bound is not None:
        def predict(cand, force, horizon_s):
            return bound.predict_change(force, cand[:, 1], cand[:, 0], horizon_s)
    return SafetyFilter(cfg, safety.f_max_n, safety.dT_max_c, getattr(decision.observer, "force_model", None),
                        predict)


class ClosedLoop:
    """Runs one trial through ``session`` (its rig, clock and writer) with ``decision``."""

    def __init__(self, cfg: TrialConfig, session: SessionRun, decision: DecisionLoop, kin: IiwaKinematics,
                 initial_action: tuple[float, float, float], source: str,
                 registration: SpecimenRegistration) -> None:
        self.cfg, self.session, self.decision, self.kin, self.source = cfg, session, decision, kin, source
        self.rig, self.clock = session.rig, session.clock
        self.cmd = Commanded(*initial_action)
        self.t0 = self.clock.now_ns()
        filtering = cfg.filter.enabled and source != "constant"
        safety_cfg = replace(cfg.safety, dwell_margin_c=cfg.filter.dwell_margin_c) if filtering else cfg.safety
        self.safety = SafetySupervisor(safety_cfg, self.t0)
        self.rec = LoopRecord()
        self.sensed = Sensed()
        self.origin_mm = np.asarray(registration.origin_mm, dtype=float)
        self.planner = make_planner(cfg, registration)
        self.phase = Phase.APPROACH
        self.holding = False
        self._rejected_a_p: float | None = None  # the last pitch command refused (logged once)
        self.filter = make_filter(cfg.filter if filtering else FilterConfig(enabled=False), cfg.safety, decision)
        self._filter_floor = False  # the filter is holding the feed at its floor
        self._policy_action: tuple[float, float, float] | None = None  # the policy's newest action (filtered)
        # the newest loaded operating point (F_rms [N], the action it was measured at): the filter's
        # anchor while the tool is in the cut but unloaded (stopped by a dwell or a hold)
        self._loaded_anchor: tuple[float, tuple[float, float, float]] | None = None
        self._ramping = False  # an intervention lowered the feed: it comes back at the filter's rise rate
        self._now_ns = self.t0
        self._pending: Decision | None = None  # a decision waiting for an external action (act)
        self.schedule: Schedule | None = None  # set by begin()
        self._live_safety, self._live_wp = 0, None  # what the live view was shown (_show_live)
        cam = getattr(self.rig, "camera", None)
        self.ir = (IrFeedback(cfg.ir_correction, cam.describe(), session.manifest.rig)
                   if cam is not None and cfg.ir_correction.enabled else None)

    # ---- phases ------------------------------------------------------------------------------
    def _to(self, t_ns: int, phase: Phase, why: str) -> None:
        self.session.event(t_ns, "phase", {"from": self.phase.value, "to": phase.value, "why": why})
        self.phase = phase

    def _advance_phase(self, t_ns: int, mode: str) -> None:
        """Every phase change (module docstring), and the hold sub-state."""
        s = self.servo
        if self.phase in MOVING:
            if mode == MODE_RETRACT:
                self._to(t_ns, Phase.RETRACT, f"supervisor: {self.safety.retract_cause}")
                self._retract()
            elif s.finished:
                self.rec.completed = True
                self._to(t_ns, Phase.RETRACT, "path finished")
                self._retract()
            elif self.phase is Phase.APPROACH and self._cutting():
                self._to(t_ns, Phase.CUT, "first cut waypoint")
        elif self.phase is Phase.RETRACT and s.finished:
            self._to(t_ns, Phase.DONE, "retracted")
        holding = mode == HOLD and self.phase in MOVING
        if holding != self.holding:
            self.session.event(t_ns, "phase", {"from": self.phase.value, "to": self.phase.value,
                                               "hold": holding, "why": "supervisor hold" if holding else "resumed"})
            self.holding = holding

    # ---- device data -------------------------------------------------------------------------
    def take(self, got: Delivered) -> None:
        """What the loop needs from one routing of the devices: features, freshness, pose, speed, truth."""
        sensed, lay, tare = self.sensed, self.session.layout, self.session.tare
        daq = self.rig.daq
        for t_first, blk in got.daq:
            if len(blk.codes) == 0:
                continue
            sensed.last_daq_ns = t_first + round((len(blk.codes) - 1) * 1e9 / daq.fs_hz)
            sensed.note_force_codes(t_first, blk.codes[:, lay.force_idx])
            phys = blk.codes * lay.scale
            force = phys[:, lay.force_idx]
            if tare.offsets is not None:  # the session's tare (acq.tare), as the derived force table has it
                force -= tare.offsets
            n_rpm = sensed.n_meas_rpm if sensed.n_meas_rpm > 0 else self.cmd.n
            p_bone = None if sensed.p_meas_m is None else self._bone(sensed.p_meas_m * 1e3)
            if self.decision.feed(force, phys[:, lay.audio_idx], n_rpm, self.cmd.v_f, p_bone, self.phase is Phase.CUT):
                sensed.f_rms_n = self.decision.latest_f_rms
                self.rec.window_f_rms.append(sensed.f_rms_n)
                self._force_reflex(t_first, sensed.f_rms_n)
        if got.frames:
            sensed.last_camera_ns = got.frames[-1].t_ns
            if self.ir is not None:
                cutting = self.phase is Phase.CUT and (sensed.f_rms_n or 0.0) > CUTTING_FORCE_N
                for fr in got.frames:
                    innovation = self.ir.frame(fr.t_ns, fr.raw, self.cmd.a_p, cutting)
                    if innovation is not None:
                        self.session.event(self._now_ns, "ir_label", {"frame_t_ns": fr.t_ns, "innovation": innovation,
                                                                  "bias": self.ir.tracker.bias})
        for rb in got.robot:
            if len(rb.t_ns):
                if self.ir is not None:
                    self.ir.robot(rb.t_ns, rb.tcp_pos, rb.tcp_quat, self.phase is Phase.CUT)
                sensed.last_robot_ns = int(rb.t_ns[-1])
                sensed.p_meas_m = np.asarray(rb.tcp_pos[-1], dtype=float)
                self.rec.tip_bone_mm.append(rb.tcp_pos * 1e3 - self.origin_mm)
        for sb in got.spindle:
            if len(sb.t_ns):
                sensed.n_meas_rpm = float(sb.n_meas[-1])
        for tb in got.truth:
            self.rec.truth_dT.append(np.asarray(tb.dT, dtype=float))
            self.rec.truth_t_ns.append(np.asarray(tb.t_ns, dtype=np.int64))

    def drain(self, t_ns: int) -> None:
        """Route every device's new blocks (written by the session) and take what the loop needs."""
        self._now_ns = t_ns
        self.take(self.session.route(t_ns))
        if self.session.live is not None:
            self._show_live(t_ns)

    def _show_live(self, t_ns: int) -> None:
        """The live view (``--live``) only: the supervisor's new safety events as they happen (the session
        file gets them at the trial's end), and the planned path whenever it changed."""
        live, events = self.session.live, self.safety.events
        for t, detail in events[self._live_safety:]:
            live.event(t, "safety", detail, "warning")
        self._live_safety = len(events)
        wp = getattr(getattr(self, "servo", None), "wp", None)
        if wp is not None and wp is not self._live_wp:
            self._live_wp = wp
            live.plan(t_ns, wp.pos_mm / 1e3)

    # ---- planning -----------------------------------------------------------------------------
    def _bone(self, p_mm_world: np.ndarray) -> np.ndarray:
        return p_mm_world - self.origin_mm

    def _cutting(self) -> bool:
        s = self.servo
        return s.i_next < len(s.wp) and int(s.wp.kind[s.i_next]) == CUT

    def _replan(self, t_ns: int, a_p: float) -> None:
        s = self.servo
        if self.phase not in MOVING or s.finished:
            return  # the path is done: a late pitch command must not start it again
        new = self.planner.replan(self._bone(s.p_ref_mm), a_p, self._cutting())
        if isinstance(new, str):
            # the policy asks again every tick: log a refusal once per distinct request
            if self._rejected_a_p is None or abs(a_p - self._rejected_a_p) > self.cfg.depth_deadband_mm:
                self.safety.reject(t_ns, "pitch_rejected", new, a_p=a_p)
                self._rejected_a_p = a_p
            return
        self._rejected_a_p = None
        jump = float(np.linalg.norm(new.pos_mm[0] - s.p_ref_mm))
        s.set_waypoints(new)
        self.cmd.a_p = a_p
        self.session.event(t_ns, "note", {"replan": True, "a_p": a_p, "jump_mm": jump})

    def _retract(self) -> None:
        s = self.servo
        axis = quat_to_rot(s.quat_ref)[:, 2]  # tool axis (points into the bone)
        end = s.p_ref_mm - self.cfg.safety.retract_mm * axis
        pts = straight(s.p_ref_mm, end, 0.1)
        s.set_waypoints(Waypoints(pts, np.tile(s.quat_ref, (len(pts), 1)), np.zeros(len(pts)),
                                  np.full(len(pts), RETRACT, np.int8), pts - self.origin_mm))

    # ---- the ticks ---------------------------------------------------------------------------
    def start(self) -> None:
        q0 = self.rig.robot.latest_q()
        p0, _ = self.kin.fk(q0)
        wp = self.planner.initial(self._bone(p0 * 1e3), self.cmd.a_p)
        self.servo = VelocityServo(self.cfg.servo, self.kin, q0, wp)
        self.rig.spindle.set_speed(self.cmd.n)
        self.session.event(self.t0, "phase", {"from": None, "to": self.phase.value, "why": "start"})
        self.session.event(self.t0, "action", {"v_f": self.cmd.v_f, "n": self.cmd.n, "a_p": self.cmd.a_p,
                                               "source": "initial"})

    def sensor_status(self, t_ns: int) -> SensorStatus:
        """What the supervisor checks this servo tick."""
        s, sensed = self.servo, self.sensed
        p_bone = self._bone(s.p_ref_mm)
        limit = None
        if self._cutting() or self.phase is Phase.RETRACT:
            limit = self.planner.dura_limit_z_mm(p_bone, self.cfg.safety.dura_margin_mm)
        track = None
        if sensed.p_meas_m is not None and len(self.rec.tip_bone_mm):
            d = s.p_cmd_m - sensed.p_meas_m
            track = math.sqrt(float(d @ d)) * 1e3
        return SensorStatus(t_ns=t_ns, last_daq_ns=sensed.last_daq_ns, last_camera_ns=sensed.last_camera_ns,
                            last_robot_ns=sensed.last_robot_ns, daq_unchanged_s=sensed.daq_unchanged_s(t_ns),
                            f_rms_n=sensed.f_rms_n, dT_hat_c=sensed.dT_hat_c, tracking_error_mm=track,
                            z_ref_mm=float(p_bone[2]), z_limit_mm=limit, dT_bound_c=self.decision.dT_bound,
                            dT_hi_c=sensed.dT_hi_c)

    def servo_tick(self, t_ns: int, dt_meas_s: float) -> bool:
        """One Algorithm-2 tick at ``t_ns``; returns False when the trial is over (phase done)."""
        s = self.servo
        self._advance_phase(t_ns, self.safety.update(self.sensor_status(t_ns)))
        if self.phase is Phase.DONE:
            return False
        kind = int(s.wp.kind[min(s.i_next, len(s.wp) - 1)])
        s.v_ref = {CUT: self.cmd.v_f, APPROACH: self.cfg.servo.approach_mm_s}.get(kind, self.cfg.servo.retract_mm_s)
        q, reason = s.step(dt_meas_s, self.sensed.p_meas_m, hold=self.holding)
        if kind == CUT:
            self.planner.follow(s.wp, s.i_next)
        self.safety.servo_fault(reason)
        if reason is None:
            self.rig.robot.command_joints(q)
        return True

    def decision_tick(self, t_ns: int) -> Decision | None:
        """One decision tick: the belief, then the policy's action applied. With an external actor
        (``DecisionLoop(external=True)``) the action is left to the caller: a decision that wants one is
        returned and :meth:`act` applies it (None: no decision wants an action)."""
        d = self._observe(t_ns)
        if d is None:
            return None
        if self.decision.external:
            self._pending = d
            return d
        self._apply(t_ns, d)
        return None

    def _observe(self, t_ns: int) -> Decision | None:
        """The decision tick up to the action: belief, faults, cues and the ``belief`` event; returns the
        decision when it is to be acted on (valid, while moving)."""
        d = self.decision.decide(t_ns)
        if d is None:
            return None
        if self.decision.external and d.valid:  # the action in force, until the caller gives one
            d = replace(d, action=(self.cmd.v_f, self.cmd.n, self.cmd.a_p))
        self.rec.decisions.append(d)
        self.safety.decision_fault(None if d.valid else d.fault)
        self.sensed.dT_hat_c = d.dT_hat if math.isfinite(d.dT_hat) else None
        bias = 0.0
        if self.ir is not None and d.valid:
            self.ir.tracker.note(d.t_ns, d.dT_hat)
            bias = self.ir.tracker.bias
        self.sensed.dT_hi_c = self._observer_cue(d, bias)
        if not d.valid or self.phase not in MOVING:
            return None
        self.session.event(t_ns, "belief", {"dT_hat": d.dT_hat, "f_rms": d.f_rms, "s_ent": d.s_ent,
                                            "p": list(d.p), "dT_bound": d.dT_bound, "dT_hi": d.dT_hi,
                                            "ood": d.ood, "ir_bias": bias, "dT_safe": self.sensed.dT_hi_c,
                                            "dT_groove": d.dT_groove})
        return d

    def _apply(self, t_ns: int, d: Decision) -> tuple[float, float, float]:
        """Send ``d.action`` (through the safety filter while cutting): feed, spindle, depth; returns what
        was sent."""
        v_f, n, a_p = self._filtered(t_ns, d, self.sensed.dT_hi_c)
        self.session.event(t_ns, "action", {"v_f": v_f, "n": n, "a_p": a_p, "source": self.source})
        self.cmd.v_f = v_f
        if abs(n - self.cmd.n) > 1.0:
            self.cmd.n = n
            self.rig.spindle.set_speed(n)
        if abs(a_p - self.cmd.a_p) > self.cfg.depth_deadband_mm:
            self._replan(t_ns, a_p)
        return v_f, n, a_p

    def act(self, action: tuple[float, float, float]) -> tuple[float, float, float]:
        """The external actor's ``action`` (v_f mm/s, n rpm, a_p mm) for the decision :meth:`step_until`
        returned: it replaces that decision's action in the record, is sent as the policy's would be, and
        the rest of that instant runs (the servo tick at the same time). Returns the action sent."""
        if self._pending is None:
            raise RuntimeError("no decision is waiting for an action")
        d, self._pending = replace(self._pending, action=tuple(float(x) for x in action)), None
        self.rec.decisions[-1] = d
        sent = self._apply(d.t_ns, d)
        self._instant_tail()
        return sent

    def _observer_cue(self, d: Decision, bias: float) -> float | None:
        """The observer's cue for the safety layers: dT_hi, and once IR labels have measured the observer's
        bias, at least dT_hat + bias + the label's own error allowance (None: neither exists)."""
        if not d.valid:
            return None
        cues = [d.dT_hi] if d.dT_hi is not None else []
        if self.ir is not None and self.ir.tracker.active:
            cues.append(d.dT_hat + bias + self.cfg.ir_correction.label_margin_c)
        return max(cues) if cues else None

    def _moving_action(self) -> tuple[float, float, float]:
        """The feed and speed the tool actually moves and turns at, which lag the command (servo acceleration
        limit, spindle ramp): the force now was measured there, so the force model is anchored there."""
        c, s = self.cmd, self.servo
        return max(s.v_bar if s.v_bar > 0 else s.v, 0.05), self.sensed.n_meas_rpm or c.n, c.a_p

    def _force_ahead(self) -> float | None:
        """F_rms one hop ahead [N]: the newest window plus its rise over the one before. Windows overlap (a
        0.1 s window every 0.05 s), so a step of the force, as at a layer boundary, first shows as half a
        step; the rise says the other half is coming. Never below the newest window; None before one."""
        w = self.rec.window_f_rms
        if not w:
            return None
        return w[-1] + max(0.0, w[-1] - w[-2]) if len(w) > 1 else w[-1]

    def _force_reflex(self, t_ns: int, f_rms_n: float) -> None:
        """Between decisions, on each new feature window: when F_rms has reached the filter's force limit
        (a layer boundary the burr just entered, e.g. diploe into the inner table), send at once the
        closest action the force model admits, so the feed falls within one window instead of at the
        next decision. It only ever lowers the command; the next decision tick filters the policy's
        action anew."""
        f_ahead = self._force_ahead()
        if (self.phase is not Phase.CUT or not self.filter.cfg.enabled or self.holding
                or f_ahead < self.filter.f_max - self.filter.cfg.force_margin_n):
            return
        wanted = self._policy_action or (self.cmd.v_f, self.cmd.n, self.cmd.a_p)
        out = self.filter.choose(wanted, self._moving_action(), f_ahead, None)
        if not out.filtered or out.action[0] >= self.cmd.v_f:
            return
        self.rec.filter_reflexes += 1
        self._ramping = True
        self.session.event(t_ns, "filter", {"policy": list(wanted), "sent": list(out.action), "reflex": True,
                                            "predicted_force_n": out.predicted_force_n, "predicted_cue_c": None,
                                            "admissible": out.admissible, "hold": out.hold})
        self.cmd.v_f = out.action[0]
        if abs(out.action[1] - self.cmd.n) > 1.0:
            self.cmd.n = out.action[1]
            self.rig.spindle.set_speed(self.cmd.n)

    def _feed_cap(self) -> float | None:
        """The highest feed the filter may send this decision tick [mm/s]: after an intervention (during a
        supervisor hold, from the floor) the feed in force plus the rise rate times the decision period;
        None when nothing has intervened since the policy's feed was last sent."""
        c = self.filter.cfg
        if c.feed_rise_mm_s2 is None or not (self._ramping or self.holding):
            return None
        base = c.feed_floor_mm_s if self.holding else max(self.cmd.v_f, c.feed_floor_mm_s)
        return base + c.feed_rise_mm_s2 / self.cfg.decision_hz

    def _force_anchor(self, f_now: float, f_ahead: float) -> tuple[float, float, tuple[float, float, float]]:
        """(F_rms now, F_rms one hop ahead, the action they were measured at) for the filter's predictions.

        While the tool cuts at or above the feed floor with a load, that is the newest window at the moving
        action, and it becomes the anchor. When the load is gone in the middle of the cut (the feed was held
        by a dwell or stopped at the floor, so no chip forms), the newest windows say nothing about the
        force the next feed will meet: the bone is still there. The last loaded point is used instead, so
        a resumption is filtered as the cut it is, not admitted at full feed because the tool is idle."""
        moving = self._moving_action()
        c = self.filter.cfg
        if f_now >= c.min_force_n and moving[0] >= c.feed_floor_mm_s:
            self._loaded_anchor = (f_now, moving)
            return f_now, f_ahead, moving
        if f_now < c.min_force_n and self._loaded_anchor is not None:
            f_a, a = self._loaded_anchor
            return f_a, max(f_a, f_ahead), a
        return f_now, f_ahead, moving

    def _filtered(self, t_ns: int, d: Decision, dT_hi: float | None) -> tuple[float, float, float]:
        """The safety filter between the policy's action and the devices while cutting; a changed action is
        logged as a ``filter`` event with both. ``dT_hi``: the observer's cue for the safety layers."""
        if self.phase is not Phase.CUT or not self.filter.cfg.enabled:
            return d.action
        self.rec.ticks_in_cut += 1
        cue = SafetySupervisor.temperature(SensorStatus(t_ns=t_ns, last_daq_ns=None, last_camera_ns=None,
                                                        last_robot_ns=None, daq_unchanged_s=0.0, f_rms_n=None,
                                                        dT_hat_c=d.dT_hat, tracking_error_mm=None,
                                                        dT_bound_c=d.dT_bound, dT_hi_c=dT_hi))[0]
        cap = self._feed_cap()
        self._policy_action = d.action
        f_now = max(self.rec.window_f_rms[-self.filter.cfg.force_windows:], default=d.f_rms)
        f_ahead = max(f_now, self._force_ahead() or f_now)  # the force constraint looks one hop ahead
        f_now, f_ahead, moving = self._force_anchor(f_now, f_ahead)
        out = self.filter.choose(d.action, moving, f_ahead, cue, f_heat_n=f_now, feed_cap_mm_s=cap)
        self._ramping = self.holding or out.action[0] < d.action[0] - 1e-9
        if out.hold and not self._filter_floor:
            self.rec.filter_holds += 1
        self._filter_floor = out.hold
        if not out.filtered:
            return d.action
        self.rec.filter_changes.append((d.action[0] - out.action[0], d.action[1] - out.action[1]))
        self.session.event(t_ns, "filter", {"policy": list(d.action), "sent": list(out.action),
                                            "predicted_force_n": out.predicted_force_n,
                                            "predicted_cue_c": out.predicted_cue_c, "admissible": out.admissible,
                                            "hold": out.hold})
        return out.action

    def run(self, max_duration_s: float) -> LoopRecord:
        """Run both loops until the path and the final retract are done, a safety stop, or the time limit."""
        self.begin(max_duration_s)
        with paused_gc():
            self.step_until(None)
            self.settle()
        return self.end()

    def begin(self, max_duration_s: float) -> None:
        """Start the trial (first path, spindle, ``phase`` and ``action`` events) and its schedule."""
        self.start()
        self.schedule = Schedule.of(self.t0, self.cfg, max_duration_s)

    def end(self) -> LoopRecord:
        """The record, with why and when the trial ended."""
        self.rec.end_reason = "completed" if self.rec.completed else (self.safety.retract_cause or "stopped")
        self.rec.t_end_ns = self.clock.now_ns()
        return self.rec

    def step_until(self, t_stop_ns: int | None) -> Decision | None:
        """Run the loops' instants due up to ``t_stop_ns`` [ns, session clock] (None: to the end of the
        trial). With an external actor, stop at the first decision that wants an action and return it
        (the instant is finished by :meth:`act`); None once the instants are run or the trial is over."""
        sc = self.schedule
        while not sc.over and (t_stop_ns is None or sc.next_ns() <= t_stop_ns):
            if self._instant_head() is not None:
                return self._pending
            self._instant_tail()
        return None

    def _instant_head(self) -> Decision | None:
        """The next scheduled instant up to its decision tick: the time limit, the poll and, when due, the
        decision tick (returns a decision that waits for an external action)."""
        sc = self.schedule
        t = sc.next_ns()
        if t > sc.t_end and self.phase in MOVING:
            sc.timed_out = True
            self.safety.trip(t, "timeout", f"trial exceeded {sc.max_duration_s:g} s")
        now = self._poll(t)
        sc.t, sc.now, sc.decided = t, now, t == sc.t_dec
        if not sc.decided:
            return None
        c0 = time.perf_counter_ns()
        pending = self.decision_tick(now)
        self.rec.decision_compute_ns.append(time.perf_counter_ns() - c0)
        sc.t_dec += sc.dec_ns
        return pending

    def _instant_tail(self) -> None:
        """The rest of the instant: the servo tick when due, the writer's pump, the young-generation
        collection after a decision, and the end of the run (phase done, or 30 s past the time limit)."""
        sc = self.schedule
        t, now = sc.t, sc.now
        if t == sc.t_servo:
            self.rec.servo_late_ns.append(now - t)
            alive = self.servo_tick(now, (now - sc.t_last) / 1e9)
            sc.t_last, sc.t_servo = now, sc.t_servo + sc.servo_ns
            if not alive:
                sc.over = True
                return
        self.session.pump()  # the slack after the ticks: messages are encoded here, never beside a tick
        if sc.decided:
            gc.collect(1)  # young objects only, so well under a tick
        if sc.timed_out and now > sc.t_end + int(30e9):
            sc.over = True

    def _poll(self, t_ns: int) -> int:
        """Sleep until ``t_ns``, advance simulated devices, route and take their data; returns the time."""
        self.clock.sleep_until(t_ns)
        now = self.clock.now_ns()
        self.rig.poll(now)
        self.drain(now)
        return now

    def settle(self) -> None:
        """Stop the spindle and record it stopping and the robot settling on its last command."""
        self.rig.spindle.set_speed(0.0)
        t_servo, servo_ns = self.schedule.t_servo, self.schedule.servo_ns
        for _ in range(10):
            t_servo += servo_ns
            self._poll(t_servo)
            self.session.pump()
