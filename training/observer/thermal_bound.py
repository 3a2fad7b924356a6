"""Grey-box thermal bound: a second temperature cue for the safety supervisor, beside the observer.

The CNN-LSTM observer is accurate inside its training domain but, like any regression network, it
can flatten out outside it (the paper, sec. VI, names the rib -> skull shift as such a risk). The
bound is a physical model with three fitted numbers, so it extrapolates the way heat does: linearly
in cutting power. The surface rise of a moving heat source grows with the power and falls with the
feed (Jaeger's moving-source solution: as v^-0.5 at high Peclet number; the exponent 0.3 is the
intermediate regime of these feeds); the cutting power is proportional to the force times the
spindle speed. So, per feature window (``hop_s`` apart),

    u = F_rms * n / 1e4 * (V_REF / max(v_f, V_MIN))^0.3
    dT_bound = c_1 lag(u, tau_1) + c_2 lag(u, tau_2) + margin

with first-order lags (fast local heating, slow bulk heating), ``c >= 0`` by non-negative least
squares on the labelled rows of the training sessions, (tau_1, tau_2) picked from a grid, and
``margin`` the ``quantile`` of the training residuals, so the bound sits above the labels that often.

>>> import numpy as np
>>> tb = ThermalBound(taus_s=(0.6, 4.0), coefs=(0.3, 0.3), margin_c=1.0, hop_s=0.05)
>>> f = tb.filter()
>>> out = [f.update(10.0, 20000.0, 3.0) for _ in range(2000)]  # 100 s at a steady 10 N, 20 krpm
>>> round(out[-1], 2)  # steady state: (0.3 + 0.3) * 10 * 2 + 1
13.0
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import nnls
from scipy.signal import lfilter

from training.observer.groove_heat import GrooveHeatConfig

V_REF_MM_S = 3.0
V_MIN_MM_S = 0.3
FEED_EXPONENT = 0.3
TAU_GRID_S = ((0.3, 0.6, 1.0), (2.0, 4.0, 8.0))


def heat_input(f_rms_n, n_rpm, v_f_mm_s) -> np.ndarray:
    """Power proxy ``u`` of the moving heat source (F_rms [N] * n [rpm] / 1e4 * feed factor)."""
    f = np.asarray(f_rms_n, dtype=float)
    n = np.asarray(n_rpm, dtype=float)
    v = np.maximum(np.asarray(v_f_mm_s, dtype=float), V_MIN_MM_S)
    return np.maximum(f, 0.0) * np.maximum(n, 0.0) / 1e4 * (V_REF_MM_S / v) ** FEED_EXPONENT


def lagged(u: np.ndarray, taus_s, hop_s: float) -> np.ndarray:
    """First-order lags of ``u`` (m,) sampled every ``hop_s`` [s]: (m, len(taus_s)), from rest."""
    if hop_s <= 0:
        raise ValueError(f"hop_s must be > 0, got {hop_s}")
    u = np.asarray(u, dtype=float)
    cols = []
    for tau in taus_s:
        if tau <= 0:
            raise ValueError(f"time constants must be > 0, got {tau}")
        a = math.exp(-hop_s / tau)
        cols.append(lfilter([1.0 - a], [1.0, -a], u))
    return np.stack(cols, axis=1) if cols else np.zeros((len(u), 0))


@dataclass(frozen=True)
class ThermalBound:
    """Fitted bound: lag time constants [s], gains [C per unit of ``u``], margin [C], window hop [s]."""

    taus_s: tuple[float, float]
    coefs: tuple[float, float]
    margin_c: float
    hop_s: float
    quantile: float = 0.99
    r2: float = float("nan")
    mae_c: float = float("nan")

    def predict(self, f_rms_n, n_rpm, v_f_mm_s) -> np.ndarray:
        """Bound [C] per window of one run (arrays in time order, from the run's start)."""
        x = lagged(heat_input(f_rms_n, n_rpm, v_f_mm_s), self.taus_s, self.hop_s)
        return x @ np.asarray(self.coefs) + self.margin_c

    def filter(self, groove: GrooveHeatConfig | None = None) -> "ThermalBoundFilter":
        """A streaming evaluator with its own state (one per trial); ``groove`` adds the heat earlier laps
        left where the tool is (:mod:`training.observer.groove_heat`)."""
        return ThermalBoundFilter(self, groove)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "ThermalBound":
        return cls(taus_s=tuple(float(x) for x in d["taus_s"]), coefs=tuple(float(x) for x in d["coefs"]),
                   margin_c=float(d["margin_c"]), hop_s=float(d["hop_s"]),
                   quantile=float(d.get("quantile", 0.99)), r2=float(d.get("r2", float("nan"))),
                   mae_c=float(d.get("mae_c", float("nan"))))


class ThermalBoundFilter:
    """``update(f_rms, n, v_f)`` once per feature window -> the bound [C]; equals ``predict``.

    With a ``groove`` config, ``update`` also takes the tool's bone-frame position and whether it cuts,
    and the bound adds the groove-heat term (``groove_c``) fed by the slow lag's part of the bound."""

    def __init__(self, bound: ThermalBound, groove: GrooveHeatConfig | None = None):
        self.bound = bound
        self._a = np.exp(-bound.hop_s / np.asarray(bound.taus_s))
        self._c = np.asarray(bound.coefs)
        self._y = np.zeros(len(bound.taus_s))
        self._slow = int(np.argmax(bound.taus_s))
        self._groove = groove.state() if groove is not None and groove.enabled else None
        self._windows = 0
        self.groove_c = 0.0

    @property
    def has_groove(self) -> bool:
        """Whether the bound carries the groove-heat term."""
        return self._groove is not None

    def update(self, f_rms_n: float, n_rpm: float, v_f_mm_s: float, p_bone_mm=None, cutting: bool = False) -> float:
        u = float(heat_input(f_rms_n, n_rpm, v_f_mm_s))
        self._y = self._a * self._y + (1.0 - self._a) * u
        if self._groove is not None and p_bone_mm is not None:
            slow = float(self._y[self._slow] * self._c[self._slow])
            self.groove_c = self._groove.update(p_bone_mm, slow, cutting, self._windows * self.bound.hop_s)
        self._windows += 1
        return float(self._y @ self._c + self.bound.margin_c + self.groove_c)

    def predict_change(self, f_rms_n, n_rpm, v_f_mm_s, horizon_s: float) -> np.ndarray:
        """How much the bound [C] would change if the cut went on for ``horizon_s`` at each candidate's
        force [N], speed [rpm] and feed [mm/s] (arrays (k,)), from the state now; the state is unchanged."""
        u = heat_input(f_rms_n, n_rpm, v_f_mm_s)
        decay = np.exp(-horizon_s / np.asarray(self.bound.taus_s))
        y_t = decay[None, :] * self._y[None, :] + (1.0 - decay[None, :]) * np.asarray(u, float)[:, None]
        return (y_t - self._y[None, :]) @ self._c


def fit_thermal_bound(runs, hop_s: float, quantile: float = 0.99, tau_grid=TAU_GRID_S) -> ThermalBound:
    """Fit the bound on labelled runs.

    Parameters
    ----------
    runs : iterable of (f_rms [N], n [rpm], v_f [mm/s], dT_label [C], label_ok) arrays, one tuple per
        run in time order (the lags start from rest at each run's first window)
    hop_s : window hop [s]
    quantile : the share of training labels the bound must lie above (sets ``margin_c``)

    Returns
    -------
    ThermalBound, with ``r2`` and ``mae_c`` of the fit without the margin.
    """
    if not 0.5 <= quantile < 1:
        raise ValueError(f"quantile must be in [0.5, 1), got {quantile}")
    runs = [tuple(np.asarray(a) for a in r) for r in runs]
    if not runs:
        raise ValueError("no runs to fit the thermal bound on")
    u = [heat_input(f, n, v) for f, n, v, _, _ in runs]
    y = np.concatenate([np.asarray(d, float)[np.asarray(ok, bool)] for _, _, _, d, ok in runs])
    if len(y) < 10 or not np.isfinite(y).all():
        raise ValueError(f"need at least 10 finite labels to fit the thermal bound, got {len(y)}")
    best = None
    for t1 in tau_grid[0]:
        for t2 in tau_grid[1]:
            x = np.vstack([lagged(ui, (t1, t2), hop_s)[np.asarray(r[4], bool)] for ui, r in zip(u, runs)])
            c, _ = nnls(x, y)
            res = y - x @ c
            sse = float(res @ res)
            if best is None or sse < best[0]:
                best = (sse, (t1, t2), c, res)
    _, taus, c, res = best
    r2 = 1.0 - float(res.var()) / max(float(y.var()), 1e-12)
    return ThermalBound(taus_s=taus, coefs=(float(c[0]), float(c[1])),
                        margin_c=float(max(0.0, np.quantile(res, quantile))), hop_s=hop_s, quantile=quantile,
                        r2=r2, mae_c=float(np.abs(res).mean()))


__all__ = ["ThermalBound", "ThermalBoundFilter", "fit_thermal_bound", "heat_input", "lagged"]
