"""Decision loop: streaming features -> observer -> classifier -> belief -> dual-head policy -> action.

The features are those of ``features build``: the same :class:`features.FeatureSpec`, the same
:class:`features.StreamingExtractor`, DAQ codes turned into physical units with the channel scales, and
the spindle's measured speed per window. Every completed window (50 ms hop) enters the observer's
history, as in training; the decision tick (default 10 Hz) reads the newest H rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from features import FeatureSpec, StreamingExtractor
from schemas.rig import rig_limits_low_high
from training.observer.groove_heat import GrooveHeatConfig

#: F_rms [N] above which a window in the cut phase is in the bone (IR labels are taken, the groove heats)
CUTTING_FORCE_N = 2.0


@dataclass(frozen=True, kw_only=True)
class Decision:
    """One decision tick, by keyword: observation (dT_hat [C], f_rms [N], s_ent), belief probabilities
    ``p``, action (v_f mm/s, n rpm, a_p mm); ``valid`` False with ``fault`` when unusable."""

    t_ns: int
    dT_hat: float
    f_rms: float
    s_ent: float
    p: tuple[float, ...]
    action: tuple[float, float, float]
    valid: bool = True
    fault: str | None = None
    dT_bound: float | None = None  # the grey-box thermal bound [C] (None: the bundle has none)
    dT_groove: float | None = None  # its groove-heat term [C] (None: the trial runs without it)
    dT_hi: float | None = None  # the observer's conformal upper bound [C] (None: the bundle has none)
    ood: float | None = None  # the observer input's OOD score (<= 1 inside the training support)


class DecisionLoop:
    """Features, observer history and policy of one trial.

    Parameters
    ----------
    spec : FeatureSpec
        The runtime's features (bundles with another hash are refused when loaded).
    observer, policy
        ``training.Observer`` and ``training.Policy`` (inference only).
    constant : bool
        Act with ``policy.constant_action`` (the paper's constant baseline) instead of the actor; the
        belief is still computed and logged.
    constant_action : (3,) or None
        With ``constant``, this action instead of the bundle's (e.g. a learned trial's temporal mean).
    action_range : ((3,), (3,))
        Lowest and highest acceptable action [v_f mm/s, n rpm, a_p mm]; outside -> fault (default: the
        rig's limits, ``schemas.rig.RIG_LIMITS``).
    external : bool
        The action comes from outside (an agent stepping ``runtime.envs``): ``decide`` gives the belief
        only, its ``action`` NaN until the caller pairs it with one (``ClosedLoop.act``).
    """

    def __init__(self, spec: FeatureSpec, observer, policy, constant: bool = False,
                 action_range=rig_limits_low_high(), constant_action=None, external: bool = False,
                 groove: GrooveHeatConfig | None = None) -> None:
        self.spec, self.observer, self.policy, self.constant = spec, observer, policy, constant
        self.external = external
        self.constant_action = tuple(float(x) for x in (constant_action or policy.constant_action))
        self.extractor = StreamingExtractor(spec)
        cols = list(spec.columns)
        missing = [c for c in observer.input_columns if c not in cols]
        if missing:
            raise ValueError(f"observer inputs {missing} are not features of the runtime FeatureSpec")
        self._idx = np.array([cols.index(c) for c in observer.input_columns])
        self._cols = cols
        self.h = int(observer.history)
        self._hist = np.zeros((self.h, len(self._idx)))
        self._rows = 0
        self._last: dict | None = None
        self.lo, self.hi = np.asarray(action_range[0], float), np.asarray(action_range[1], float)
        tb = getattr(observer, "thermal_bound", None)
        self._bound = tb.filter(groove) if tb is not None else None
        self.dT_bound: float | None = None

    @property
    def bound_filter(self):
        """The thermal bound's streaming filter of this trial (None: the observer bundle has no bound)."""
        return self._bound

    @property
    def rows_seen(self) -> int:
        """Feature windows completed since the start of the trial."""
        return self._rows

    def feed(self, force_n: np.ndarray, audio_pa: np.ndarray, n_rpm: float, v_f_mm_s: float,
             p_bone_mm: np.ndarray | None = None, in_cut: bool = False) -> int:
        """Append DAQ samples (force (n, 6) [N, N m], audio (n,) [Pa]) at spindle speed ``n_rpm`` and
        commanded feed ``v_f_mm_s``; returns the number of feature windows completed. ``p_bone_mm`` (the
        tool's measured position in the registered bone frame [mm]) and ``in_cut`` (the loop is in its cut
        phase) feed the thermal bound's groove-heat term, when the trial has one."""
        out = self.extractor.push(force_n, audio_pa, n_rpm=n_rpm)
        m = len(out["f_rms"])
        if m == 0:
            return 0
        if self._bound is not None:
            for f in out["f_rms"]:
                self.dT_bound = self._bound.update(float(f), n_rpm, v_f_mm_s, p_bone_mm,
                                                   in_cut and float(f) > CUTTING_FORCE_N)
        block = np.column_stack([out[c] for c in self.observer.input_columns])
        hist = self._hist
        for row in block[-self.h:]:
            if self._rows < self.h:
                hist[self._rows] = row
            else:
                hist[:-1] = hist[1:]
                hist[-1] = row
            self._rows += 1
        self._rows += max(0, m - self.h)
        self._last = {c: float(out[c][-1]) for c in ("f_rms", "s_ent")}
        return m

    @property
    def latest_f_rms(self) -> float | None:
        """F_rms [N] of the newest completed window (None before the first)."""
        return None if self._last is None else self._last["f_rms"]

    def history(self) -> np.ndarray:
        """Observer input rows (min(rows, H), n_inputs), oldest first."""
        return self._hist[: min(self._rows, self.h)]

    def decide(self, t_ns: int) -> Decision | None:
        """Observer + belief + policy on the newest window; ``None`` before the first window."""
        if self._last is None:
            return None
        f, s = self._last["f_rms"], self._last["s_ent"]

        def fault(why: str, dT_hat: float = math.nan, p: tuple = (), a: tuple = (math.nan,) * 3) -> Decision:
            return Decision(t_ns=t_ns, dT_hat=dT_hat, f_rms=f, s_ent=s, p=p, action=a, valid=False, fault=why)

        try:
            dT_hat = float(self.observer.predict_latest(self.history()))
        except ValueError as exc:
            return fault(f"observer: {exc}")
        if not math.isfinite(dT_hat):
            return fault("observer output is not finite", dT_hat)
        try:
            b = self.policy.belief(dT_hat, f, s)
        except ValueError as exc:
            return fault(f"belief: {exc}", dT_hat)
        p = tuple(float(x) for x in b[3:])
        if self.external:
            return self._decision(t_ns, dT_hat, f, s, p, (math.nan,) * 3)
        a = self.constant_action if self.constant else tuple(float(x) for x in self.policy.act(b))
        arr = np.asarray(a)
        if not np.all(np.isfinite(arr)):
            return fault("policy output is not finite", dT_hat, p, a)
        if np.any(arr < self.lo) or np.any(arr > self.hi):
            return fault(f"policy action {tuple(round(x, 3) for x in a)} is out of range", dT_hat, p, a)
        return self._decision(t_ns, dT_hat, f, s, p, a)

    def _decision(self, t_ns: int, dT_hat: float, f: float, s: float, p: tuple, a: tuple) -> Decision:
        """A valid decision with the observer's upper bound and OOD score and the thermal bound."""
        hi = (self.observer.upper_latest(self.history(), dT_hat, self.dT_bound)
              if hasattr(self.observer, "upper_latest") else None)
        return Decision(t_ns=t_ns, dT_hat=dT_hat, f_rms=f, s_ent=s, p=p, action=a, dT_bound=self.dT_bound,
                        dT_hi=None if hi is None else hi[0], ood=None if hi is None else hi[1],
                        dT_groove=self._bound.groove_c if self._bound is not None and self._bound.has_groove else None)
