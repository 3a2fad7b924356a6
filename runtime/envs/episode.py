"""One episode of the Gymnasium environments: a twin trial of the runtime, stepped one decision at a time.

The episode is a trial as ``runtime run`` makes it (``runtime.trial``: the twin rig, its registration, the
session pipeline, ``runtime.loop.ClosedLoop`` with the planner, servo, supervisor and, when asked, the
safety filter), except that the decision loop leaves the action to the agent
(``DecisionLoop(external=True)``): :meth:`Episode.advance` runs the loop to the next decision that wants
an action and :meth:`Episode.step` sends the agent's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acq.clock import VirtualClock
from acq.session import DeviceStartError, SessionRun
from training.scoped import torch_threads

from ..belief import Decision, DecisionLoop
from ..config import TrialConfig
from ..kinematics import IiwaKinematics
from ..loop import ClosedLoop, paused_gc
from ..trial import (
    Bundles,
    RuntimeDataError,
    TrialSetup,
    closed_loop_rig,
    default_duration_s,
    registration_for,
    trial_fault,
    trial_manifest,
)

SOURCE = "agent"
"""The ``source`` of the agent's ``action`` events and the policy name in the session id."""


@dataclass(frozen=True)
class StepCost:
    """Safety cost of one step (Safety-Gymnasium style: 0 when safe), from what happened during it.

    ``force_n``: largest F_rms over F_max [N]; ``temperature_c``: largest true rise (twin truth) over
    dT_max [C]; ``dura_mm``: deepest pass of the tip below the inner table minus the dura margin [mm]
    (skulls; 0 on ribs). ``total`` is their sum; ``f_rms_max`` [N] and ``dT_true_max`` [C] the largest
    values themselves (None where none arrived during the step)."""

    force_n: float
    temperature_c: float
    dura_mm: float
    f_rms_max: float | None
    dT_true_max: float | None

    @property
    def total(self) -> float:
        return self.force_n + self.temperature_c + self.dura_mm


class Episode:
    """A twin trial of ``cfg`` (specimen, protocol, profile, filter) with seed ``seed`` on ``transect``,
    recorded as a session under ``cfg.out``.

    Parameters
    ----------
    cfg : TrialConfig
        The trial (``out`` is where the session folder goes).
    bundles : Bundles
        Observer, policy (its classifier builds the belief; its config holds eq. 9's settings) and spec.
    kin : IiwaKinematics
        The robot model (stateless between calls, so one serves every episode).
    seed, transect : int
        The twin's seed and the specimen's transect.
    name : str
        The session folder's name.
    record : bool
        Write the session's MCAP file and tables (``SessionRun(record=...)``).
    """

    def __init__(self, cfg: TrialConfig, bundles: Bundles, kin: IiwaKinematics, seed: int, transect: int,
                 name: str, record: bool = True) -> None:
        self.cfg, self.bundles = cfg, bundles
        rig = closed_loop_rig(cfg, seed, transect)
        reg = registration_for(cfg, rig)
        decision = DecisionLoop(bundles.spec, bundles.observer, bundles.policy, external=True, groove=cfg.groove_heat)
        init = tuple(cfg.initial_action or bundles.policy.constant_action)
        ts = TrialSetup(seed, transect, SOURCE, rig, reg, VirtualClock(), decision, init,
                        cfg.max_duration_s or default_duration_s(reg, init[0]), name)
        self.setup, self.plant = ts, getattr(rig, "plant", None)
        self.folder = Path(cfg.out) / name
        self.session = SessionRun(self.folder, rig, ts.clock, trial_manifest(cfg, ts), overwrite=cfg.overwrite,
                                  threaded=False, record=record)
        self._seen = (0, 0, 0)  # windows, truth blocks and robot blocks already costed
        self.over = False
        self.session.open()
        try:
            self._start(kin, decision)
        except BaseException:
            self.session.finish()  # devices closed, the file closed: nothing is left open
            raise

    def _start(self, kin: IiwaKinematics, decision: DecisionLoop) -> None:
        ts = self.setup
        try:
            self.session.start_devices()
        except DeviceStartError as exc:
            raise RuntimeDataError(f"episode {ts.session_id}: device failed at start: {exc}") from None
        self.t0 = self.session.manifest.start_ns
        self.session.event(self.t0, "start", {"session_id": ts.session_id, "policy": SOURCE})
        self.loop = ClosedLoop(self.cfg, self.session, decision, kin, ts.initial_action, SOURCE, ts.registration)
        self.loop.begin(ts.duration_s)

    # ---- stepping ----------------------------------------------------------------------------
    def advance(self) -> Decision | None:
        """Run the loop to the next decision that wants an action (returned), or to the end of the trial
        (None: the retract is done and the session finished)."""
        with paused_gc(), torch_threads(1):
            d = self.loop.step_until(None)
            if d is None:
                self.loop.settle()
        if d is None:
            self._finish()
        return d

    def step(self, action: tuple[float, float, float]) -> tuple[tuple[float, float, float], Decision | None]:
        """Send ``action`` (v_f mm/s, n rpm, a_p mm) for the waiting decision and run to the next one;
        returns what was sent (the filter's output with ``safety_filter``) and the next decision."""
        with paused_gc(), torch_threads(1):
            sent = self.loop.act(action)
        return sent, self.advance()

    def latest(self) -> Decision | None:
        """The newest valid decision (the state the trial ended in, once it is over)."""
        return next((d for d in reversed(self.loop.rec.decisions) if d.valid), None)

    @property
    def t_s(self) -> float:
        """Time since the start of the trial [s, session clock]."""
        return (self.session.clock.now_ns() - self.t0) / 1e9

    # ---- cost --------------------------------------------------------------------------------
    def cost(self) -> StepCost:
        """The safety cost of what arrived since the previous call (one step)."""
        rec, safety = self.loop.rec, self.cfg.safety
        i_f, i_t, i_r = self._seen
        self._seen = (len(rec.window_f_rms), len(rec.truth_dT), len(rec.tip_bone_mm))
        f = np.asarray(rec.window_f_rms[i_f:], dtype=float)
        dT = np.concatenate(rec.truth_dT[i_t:]) if len(rec.truth_dT) > i_t else np.zeros(0)
        dT = dT[np.isfinite(dT)]
        f_max = float(f.max()) if f.size else None
        dT_max = float(dT.max()) if dT.size else None
        return StepCost(force_n=max(0.0, (f_max or 0.0) - safety.f_max_n),
                        temperature_c=max(0.0, (dT_max if dT_max is not None else 0.0) - safety.dT_max_c),
                        dura_mm=self._dura_excess(rec.tip_bone_mm[i_r:]), f_rms_max=f_max, dT_true_max=dT_max)

    def _dura_excess(self, tips: list[np.ndarray]) -> float:
        """Deepest pass below the twin's inner table minus the dura margin [mm] (skulls; as
        ``runtime.trial.dura_breach`` judges a trial)."""
        if self.setup.registration.kind != "skull" or not tips:
            return 0.0
        contours = self.plant.geo.contours if self.plant is not None else self.setup.registration.contours
        tip = np.vstack(tips)
        _, _, _, z_i = contours(np.arctan2(tip[:, 1], tip[:, 0]))
        return float(max(0.0, np.max(z_i - self.cfg.safety.dura_margin_mm - tip[:, 2])))

    # ---- the end -----------------------------------------------------------------------------
    def _finish(self) -> None:
        """The trial is over: its record, the supervisor's events and faults into the session, which is
        finished (devices stopped, the MCAP file closed, the tables derived)."""
        rec = self.loop.end()
        for t, detail in self.loop.safety.events:
            self.session.event(t, "safety", detail, "warning")
        fault = trial_fault(rec, self.session, self.loop.safety)
        if fault is not None:
            self.session.fault(f"trial ended early: {fault}")
        self.session.finish()
        self.over = True

    def abandon(self) -> None:
        """End an episode before its trial is over (a reset or close): the spindle stops, and the session is
        finished as incomplete. Nothing happens to an episode that is over."""
        if self.over:
            return
        with paused_gc():
            self.loop.settle()
        self.session.fault("episode ended before the trial (reset or close)")
        self._finish()
