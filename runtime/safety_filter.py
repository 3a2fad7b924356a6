"""Safety filter: every decision tick, send the admissible action closest to the policy's own.

The supervisor (:mod:`runtime.safety`) acts once a limit is crossed: it holds the feed until the bone has
cooled (stop-and-go) or retracts. The filter acts before: it predicts, for candidate actions, the force
and the temperature cue over a short horizon and keeps the action inside both thresholds, so the feed and
the spindle speed change continuously, as the paper's continuous head would.

Predictions use models that do not depend on the training distribution of the observer:

* **Force** (Kienzle's law, the power form of the specific cutting force): the force scales as a power of
  the chip load and depth, so around the action in force ``a_0`` with the measured F_rms ``F_0``,

      F(a) = F_0 (v_f / v_f0)^e_v (n / n0)^e_n (a_p / a_p0)^e_a

  with the exponents of :class:`training.observer.force_model.ForceModel` (fitted on the training sessions
  by ``train observer`` and shipped in the observer bundle).
* **Temperature**: the grey-box thermal bound (:mod:`training.observer.thermal_bound`), a moving heat
  source through two lags, advanced over ``horizon_s`` at the candidate's heat input. The predicted cue
  is the supervisor's cue now (the largest of the observer's dT_hi, its IR-corrected estimate and the
  thermal bound) plus the change the bound predicts.

An action is admissible when its predicted force is below ``f_max - force_margin_n`` and its predicted
cue below the barrier :meth:`SafetyFilter.cue_limit` (towards ``dT_max - dT_margin_c``). Candidates are
the policy's action with the feed scaled down on a grid, each with the spindle speed moved on a grid;
the closest admissible one (distance in units of the rig's action ranges) is sent. When none is
admissible the coolest candidate is sent, which at the feed floor is a feed hold. The pitch a_p is
never changed (a re-plan of the path is the policy's decision).

>>> from schemas.rig import DT_MAX_C, F_MAX_N
>>> flt = SafetyFilter(FilterConfig(), f_max_n=F_MAX_N, dT_max_c=DT_MAX_C)
>>> a = flt.choose((4.0, 20000.0, 1.0), current=(4.0, 20000.0, 1.0), f_now_n=40.0, cue_now_c=None)
>>> bool(a.filtered), a.action[0] < 4.0, a.predicted_force_n <= F_MAX_N - FilterConfig().force_margin_n
(True, True, True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.rig import ACTION_RANGES, RIG_LIMITS
from training.observer.force_model import ForceModel


@dataclass(frozen=True)
class FilterConfig:
    """The safety filter's settings.

    ``horizon_s``: how far ahead the temperature is predicted [s]; ``dT_margin_c`` / ``force_margin_n``:
    how far below the policy's thresholds the predictions must stay; ``feed_steps``: the feed grid (the
    policy's feed times 1, ..., 1/feed_steps, and the floor); ``speed_step_rpm`` / ``speed_steps``: the
    spindle-speed grid on either side of the policy's; ``feed_floor_mm_s``: the lowest feed the filter
    sends (at or below it a tick counts as a feed hold); ``min_force_n``: below this F_rms the tool is not
    in the bone and the force constraint is not predicted from it; ``force_windows``: the force is
    predicted from the largest F_rms of this many newest windows (the burr's load fluctuates between
    decisions). ``decay_per_s`` (gamma) makes the temperature constraint a discrete control barrier: with
    h = threshold - cue, the predicted h after ``horizon_s`` must be at least (1 - gamma horizon) h now, so the
    cue approaches the threshold gradually and, above it, must fall. ``dwell_margin_c``: with the filter
    the supervisor's cooling dwell starts this far above the policy threshold (the last layer).
    ``feed_rise_mm_s2``: after an intervention (a filtered tick, a force reflex or a supervisor hold) the
    sent feed comes back to the policy's at most this fast [mm/s per s] (None: at once). The force and the
    heat of a resumed cut build up faster than a feature window shows them: a feed restored in one step
    meets its full load before the next decision can see it, which is stop-and-go by another name.
    """

    enabled: bool = True
    horizon_s: float = 1.0
    decay_per_s: float = 0.5
    dT_margin_c: float = 1.0
    force_margin_n: float = 0.5
    feed_steps: int = 16
    speed_step_rpm: float = 2500.0
    speed_steps: int = 2
    feed_floor_mm_s: float = 0.3
    min_force_n: float = 2.0
    force_windows: int = 1
    dwell_margin_c: float = 2.0
    feed_rise_mm_s2: float | None = 2.0

    def __post_init__(self):
        if not 0 < self.decay_per_s * self.horizon_s <= 1:
            raise ValueError(f"need 0 < decay_per_s * horizon_s <= 1, got {self.decay_per_s * self.horizon_s}")
        if self.force_windows < 1:
            raise ValueError(f"force_windows must be >= 1, got {self.force_windows}")
        if not self.horizon_s > 0:
            raise ValueError(f"horizon_s must be > 0, got {self.horizon_s}")
        if self.feed_steps < 1 or self.speed_steps < 0:
            raise ValueError(f"need feed_steps >= 1 and speed_steps >= 0, got {self.feed_steps}, {self.speed_steps}")
        if self.feed_rise_mm_s2 is not None and not self.feed_rise_mm_s2 > 0:
            raise ValueError(f"feed_rise_mm_s2 must be > 0 or None, got {self.feed_rise_mm_s2}")
        for name in ("dT_margin_c", "force_margin_n", "speed_step_rpm", "min_force_n"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not RIG_LIMITS["v_f"][0] <= self.feed_floor_mm_s:
            raise ValueError(f"feed_floor_mm_s must be >= the rig's lowest feed {RIG_LIMITS['v_f'][0]}")


@dataclass(frozen=True)
class Filtered:
    """One tick's outcome: the action to send, whether it differs from the policy's, and the predictions
    for it (force [N], temperature cue [C]; None where not predicted); ``admissible`` False when no
    candidate met both constraints (the coolest was sent)."""

    action: tuple[float, float, float]
    filtered: bool
    predicted_force_n: float | None
    predicted_cue_c: float | None
    admissible: bool = True
    hold: bool = False


_SCALE = np.array([ACTION_RANGES[k][1] - ACTION_RANGES[k][0] for k in ("v_f", "n", "a_p")])


class SafetyFilter:
    """Chooses the sent action each decision tick (:meth:`choose`); keeps no state between ticks except
    what the caller passes in, so a tick is a pure function of its inputs."""

    def __init__(self, cfg: FilterConfig, f_max_n: float, dT_max_c: float, force_model: ForceModel | None = None,
                 predict_cue=None) -> None:
        self.cfg, self.f_max, self.dT_max = cfg, float(f_max_n), float(dT_max_c)
        self.force_model = force_model or ForceModel()
        self._predict_cue = predict_cue  # (candidates (k, 3), forces (k,), horizon_s) -> change of the cue [C]

    def candidates(self, policy_action, feed_cap_mm_s: float | None = None) -> np.ndarray:
        """(k, 3) candidate actions, the policy's first; feeds at or above the floor (and the cap, when it is
        below the policy's feed), speeds in the rig's limits, the policy's a_p."""
        c = self.cfg
        v, n, a_p = (float(x) for x in policy_action)
        extra = [feed_cap_mm_s] if feed_cap_mm_s is not None and c.feed_floor_mm_s < feed_cap_mm_s < v else []
        feeds = np.unique(np.r_[v * np.arange(c.feed_steps, 0, -1) / c.feed_steps, c.feed_floor_mm_s, extra])
        feeds = np.clip(feeds, c.feed_floor_mm_s, max(v, c.feed_floor_mm_s))[::-1]
        lo, hi = RIG_LIMITS["n"]
        speeds = np.clip(n + c.speed_step_rpm * np.arange(-c.speed_steps, c.speed_steps + 1), lo, hi)
        grid = np.array([(fv, fn, a_p) for fv in np.unique(feeds) for fn in np.unique(speeds)])
        first = np.array([[max(v, c.feed_floor_mm_s) if v > 0 else v, n, a_p]])
        return np.vstack([first, grid])

    def cue_limit(self, cue_now_c: float) -> float:
        """The highest admissible predicted cue [C] after ``horizon_s``, given the cue now (the barrier).

        >>> f = SafetyFilter(FilterConfig(horizon_s=1.0, decay_per_s=0.5, dT_margin_c=1.0), 27.0, 30.0)
        >>> f.cue_limit(25.0), f.cue_limit(31.0)  # 4 C below 29: may close half of it; 2 C above: must fall 1 C
        (27.0, 30.0)
        """
        thr = self.dT_max - self.cfg.dT_margin_c
        return thr - (1.0 - self.cfg.decay_per_s * self.cfg.horizon_s) * (thr - cue_now_c)

    def choose(self, policy_action, current, f_now_n: float | None, cue_now_c: float | None,
               f_heat_n: float | None = None, feed_cap_mm_s: float | None = None) -> Filtered:
        """The action to send.

        Parameters
        ----------
        policy_action : (v_f mm/s, n rpm, a_p mm) the policy asks for
        current : the action in force, at which ``f_now_n`` was measured
        f_now_n : F_rms of the newest window [N] (None before the first)
        cue_now_c : the supervisor's temperature cue now [C]: max(observer upper bound, thermal bound)
            (None: no temperature constraint)
        f_heat_n : the F_rms [N] the heat prediction starts from, when it differs from the force
            constraint's ``f_now_n`` (which may look ahead of the newest window); None: ``f_now_n``
        feed_cap_mm_s : the highest feed admissible this tick (the ramp back after an intervention,
            ``FilterConfig.feed_rise_mm_s2``); None: no cap. The floor is always admissible by it.
        """
        pa = tuple(float(x) for x in policy_action)
        if not self.cfg.enabled:
            return Filtered(pa, False, None, None)
        cand = self.candidates(pa, feed_cap_mm_s)
        ok = np.ones(len(cand), bool)
        if feed_cap_mm_s is not None:
            ok &= cand[:, 0] <= max(feed_cap_mm_s, self.cfg.feed_floor_mm_s) + 1e-9
        force = heat_force = None
        if f_now_n is not None and f_now_n >= self.cfg.min_force_n:
            scale = self.force_model.scale(cand, current)
            force = f_now_n * scale
            heat_force = force if f_heat_n is None else f_heat_n * scale
            ok &= force <= self.f_max - self.cfg.force_margin_n
        cue = None
        if cue_now_c is not None and self._predict_cue is not None:
            f_for_heat = heat_force if heat_force is not None else np.zeros(len(cand))
            cue = cue_now_c + self._predict_cue(cand, f_for_heat, self.cfg.horizon_s)
            ok &= cue <= self.cue_limit(cue_now_c)
        if ok[0]:
            return Filtered(pa, False, _at(force, 0), _at(cue, 0))
        if ok.any():
            dist = np.linalg.norm((cand - cand[0]) / _SCALE, axis=1)
            i = int(np.flatnonzero(ok)[np.argmin(dist[ok])])
            admissible = True
        else:  # nothing is safe enough: the coolest (then the lowest force) candidate
            key = np.lexsort(((force if force is not None else np.zeros(len(cand))),
                              (cue if cue is not None else np.zeros(len(cand)))))
            i = int(key[0])
            admissible = False
        a = tuple(float(x) for x in cand[i])
        return Filtered(a, True, _at(force, i), _at(cue, i), admissible,
                        hold=a[0] <= self.cfg.feed_floor_mm_s + 1e-9)


def _at(arr, i: int) -> float | None:
    return None if arr is None else float(arr[i])


__all__ = ["FilterConfig", "Filtered", "SafetyFilter"]
