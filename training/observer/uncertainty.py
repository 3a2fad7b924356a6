"""The observer's upper bound dT_hi: split-conformal calibration on a specimen it never saw, widened
out of the training support.

dT_hat is a regression; the safety filter needs a number the true rise stays below. Split conformal
prediction gives one with a finite-sample guarantee when calibration and use are exchangeable: the
residuals r = dT_true - dT_hat on a calibration set, scaled by a width function w, give the quantile q
with ceil((n + 1)(1 - alpha)) of the n scaled residuals at or below it, and

    dT_hi = dT_hat + q * w(x),    w(x) = 1 + ood_gain * clip(s(x) - 1, 0, ood_cap - 1)

covers a new point with probability >= 1 - alpha. The calibration set is the observer's held-out
specimen (one fold of leave-one-specimen-out), so q is the error on a new specimen, not on new windows
of a known one; without a held-out specimen it is the test sessions (known specimens: optimistic, and
the bundle says so).

s(x) is an out-of-distribution score of the input window: the Mahalanobis distance of its summary (the
mean of the standardised rows over the window and its newest row) from the training windows, divided
by the distance 99 % of training windows stay within. Inside the support s <= 1 and the width is q; a
window twice as far as the support's edge widens it by ``ood_gain``, and the widening stops at
``ood_cap`` (far outside, the distance says only "unknown": the width would grow without telling more,
and the physics bound and the IR labels take over). A regression network flattens out past its labels,
so the width must grow where the input leaves the support, whatever the calibration set (which is
inside it) says.

**The physics model as a second branch** (``physics``; off when False). The network and the grey-box
thermal bound (``training.observer.thermal_bound``, a model of the heat input that knows nothing of the
training labels' range) are two estimators of one rise. The bound covers the truth when either branch
does:

    dT_hi = max(dT_hat + q * w(x), B0(x) + q),    B0 = thermal bound - its margin,

where the OOD widening w belongs to the network's branch only (the heat-input model does not flatten
outside the network's support). With r = dT_true - dT_hat and the disagreement d = max(0, B0 - dT_hat),
truth <= dT_hi exactly when min(r / w, r - d) <= q, so q is the split-conformal quantile of that score on
the held-out residuals (any score fixed before calibration keeps the guarantee where calibration and use
are exchangeable). It matters where they are not: a rib-trained observer on a skull reads inside its
feature support (s < 1) while the bone runs hotter than any rib label, which the OOD score cannot see
and the heat-input model can.

>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> train = rng.standard_normal((500, 4, 2)).astype(np.float32)
>>> ood = fit_ood(train)
>>> bool(ood.score(train).mean() < 1.0), bool(ood.score(train + 5.0).min() > 1.0)
(True, True)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import rankdata

OOD_REF_QUANTILE = 0.99
SHRINKAGE = 0.1


def window_summary(windows: np.ndarray) -> np.ndarray:
    """Standardised windows (n, H, c) -> (n, 2c): the mean over the window and the newest row."""
    w = np.asarray(windows, dtype=np.float64)
    if w.ndim != 3 or w.shape[1] < 1:
        raise ValueError(f"windows must be (n, H, c) with H >= 1, got shape {w.shape}")
    return np.concatenate([w.mean(axis=1), w[:, -1, :]], axis=1)


@dataclass(frozen=True)
class OodModel:
    """Mean and precision of the training windows' summaries, and the distance ``d_ref`` that
    ``OOD_REF_QUANTILE`` of them stay within."""

    mean: tuple[float, ...]
    precision: tuple[tuple[float, ...], ...]
    d_ref: float

    def score(self, windows: np.ndarray) -> np.ndarray:
        """s(x) of standardised windows (n, H, c): Mahalanobis distance / ``d_ref`` (n,)."""
        z = window_summary(windows) - np.asarray(self.mean)
        d2 = np.einsum("ij,jk,ik->i", z, np.asarray(self.precision), z)
        return np.sqrt(np.maximum(d2, 0.0)) / self.d_ref

    def to_dict(self) -> dict:
        return {"mean": list(self.mean), "precision": [list(r) for r in self.precision], "d_ref": self.d_ref}

    @classmethod
    def from_dict(cls, d: dict) -> "OodModel":
        return cls(tuple(float(x) for x in d["mean"]), tuple(tuple(float(x) for x in r) for r in d["precision"]),
                   float(d["d_ref"]))


def fit_ood(windows: np.ndarray, max_windows: int = 20000, seed: int = 0) -> OodModel:
    """The OOD model of standardised training windows (n, H, c) (a seeded subsample of ``max_windows``);
    the covariance is shrunk ``SHRINKAGE`` of the way to its diagonal so it inverts with few windows."""
    z = window_summary(windows)
    if len(z) < 10:
        raise ValueError(f"need at least 10 training windows for the OOD model, got {len(z)}")
    if len(z) > max_windows:
        z = z[np.random.default_rng(seed).choice(len(z), max_windows, replace=False)]
    mu = z.mean(axis=0)
    cov = np.cov(z, rowvar=False)
    cov = (1 - SHRINKAGE) * cov + SHRINKAGE * np.diag(np.diag(cov)) + 1e-9 * np.eye(len(mu))
    prec = np.linalg.inv(cov)
    d = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", z - mu, prec, z - mu), 0.0))
    return OodModel(tuple(mu.tolist()), tuple(tuple(r) for r in prec.tolist()),
                    float(max(np.quantile(d, OOD_REF_QUANTILE), 1e-9)))


def disagreement(dT_hat, dT_bound, margin_c: float) -> np.ndarray:
    """d = max(0, dT_bound - margin_c - dT_hat) [C]: how much hotter the thermal bound without its margin
    reads than the network (0 where the bound is missing).

    >>> disagreement([10.0, 20.0], [16.0, 22.0], 4.0).tolist()
    [2.0, 0.0]
    """
    d = np.asarray(dT_bound, dtype=float) - float(margin_c) - np.asarray(dT_hat, dtype=float)
    return np.where(np.isfinite(d), np.maximum(d, 0.0), 0.0)


@dataclass(frozen=True)
class UpperBound:
    """dT_hi = dT_hat + q_c * w(s), w = 1 + ood_gain * clip(s - 1, 0, ood_cap - 1); with ``physics``, the
    largest of that and dT_hat + d + q_c (d the physics model's disagreement, ``disagreement``);
    ``calibration`` names the calibration set, ``n_cal`` its size, ``alpha`` the miscoverage it was
    calibrated for."""

    q_c: float
    ood: OodModel
    alpha: float = 0.01
    ood_gain: float = 1.0
    calibration: str = ""
    n_cal: int = 0
    ood_cap: float = 2.0
    physics: bool = False

    def widening(self, score) -> np.ndarray:
        """w(s) = 1 + ood_gain * clip(s - 1, 0, ood_cap - 1)."""
        return 1.0 + self.ood_gain * np.clip(np.asarray(score, dtype=float) - 1.0, 0.0, self.ood_cap - 1.0)

    def width(self, score, disagreement_c=None) -> np.ndarray:
        """dT_hi - dT_hat [C] for OOD scores ``score`` and the physics model's disagreements
        ``disagreement_c`` [C] (``disagreement``; used when ``physics`` is set, None counts as 0)."""
        w = self.q_c * self.widening(score)
        if self.physics and disagreement_c is not None:
            w = np.maximum(w, self.q_c + np.maximum(np.asarray(disagreement_c, dtype=float), 0.0))
        return w

    def upper(self, dT_hat, score, disagreement_c=None) -> np.ndarray:
        return np.asarray(dT_hat, dtype=float) + self.width(score, disagreement_c)

    def to_dict(self) -> dict:
        return {"q_c": self.q_c, "alpha": self.alpha, "ood_gain": self.ood_gain, "ood_cap": self.ood_cap,
                "calibration": self.calibration, "n_cal": self.n_cal, "ood": self.ood.to_dict(),
                "physics": self.physics}

    @classmethod
    def from_dict(cls, d: dict) -> "UpperBound":
        return cls(float(d["q_c"]), OodModel.from_dict(d["ood"]), float(d["alpha"]), float(d["ood_gain"]),
                   str(d.get("calibration", "")), int(d.get("n_cal", 0)), float(d.get("ood_cap", 2.0)),
                   bool(d.get("physics", False)))


def conformal_quantile(scores: np.ndarray, alpha: float) -> float:
    """The split-conformal quantile: the ceil((n + 1)(1 - alpha))-th smallest score (+inf when n is too
    small for that rank).

    >>> conformal_quantile(np.arange(1.0, 100.0), 0.1)  # n = 99: the 90th smallest
    90.0
    """
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    s = np.sort(np.asarray(scores, dtype=float))
    k = math.ceil((len(s) + 1) * (1 - alpha))
    return float(s[k - 1]) if 1 <= k <= len(s) else math.inf


def calibrate(dT_true, dT_hat, ood_score, ood: OodModel, alpha: float = 0.01, ood_gain: float = 1.0,
              calibration: str = "", ood_cap: float = 2.0, groups=None, disagreement_c=None) -> UpperBound:
    """The upper bound from calibration residuals (labelled windows of specimens the observer was not
    trained on). ``q_c`` is never below 0 (dT_hi >= dT_hat).

    ``disagreement_c`` (n,) [C], optional: the thermal bound's disagreement with the network at each
    residual (``disagreement``); given, the bound has the physics model as its second branch
    (``physics``: the score is min(r / w, r - d)).

    ``groups`` (n,), optional: the specimen of each residual. Then each specimen gets its own conformal
    quantile and ``q_c`` is the largest: the bound then holds at level ``1 - alpha`` on each held-out
    specimen, not only on their pooled windows (where the specimen with most labels would decide), and
    a new specimen's quantile exceeds the largest of K held-out ones with probability at most
    1 / (K + 1) when the specimens are exchangeable.

    >>> rng = np.random.default_rng(1)
    >>> ood = fit_ood(rng.standard_normal((50, 2, 1)))
    >>> r = np.concatenate([rng.normal(0, 1, 400), rng.normal(0, 3, 400)])  # two specimens, one worse
    >>> g = np.repeat(["a", "b"], 400)
    >>> zeros = np.zeros(800)
    >>> pooled = calibrate(r, zeros, zeros, ood, 0.05).q_c
    >>> per = calibrate(r, zeros, zeros, ood, 0.05, groups=g).q_c
    >>> bool(per > pooled), bool(np.mean(r[400:] <= per) >= 0.95)
    (True, True)
    """
    if ood_cap < 1:
        raise ValueError(f"ood_cap must be >= 1, got {ood_cap}")
    r = np.asarray(dT_true, float) - np.asarray(dT_hat, float)
    w = UpperBound(0.0, ood, alpha, ood_gain, "", 0, ood_cap).widening(ood_score)
    keep = np.isfinite(r) & np.isfinite(w)
    if keep.sum() < 20:
        raise ValueError(f"need at least 20 calibration labels for the upper bound, got {int(keep.sum())}")
    scaled = r / np.where(keep, w, 1.0)
    physics = disagreement_c is not None
    if physics:  # covered when either branch covers: the network's (r / w <= q) or the physics one (r - d <= q)
        d = np.asarray(disagreement_c, float)
        if d.shape != r.shape:
            raise ValueError(f"disagreement_c must have one entry per residual ({r.shape}), got {d.shape}")
        d = np.where(np.isfinite(d), np.maximum(d, 0.0), 0.0)  # no bound there: no physics branch to add
        scaled = np.minimum(scaled, r - d)
    if groups is None:
        q = _group_quantile(scaled[keep], alpha)
    else:
        g = np.asarray(groups)
        if g.shape != r.shape:
            raise ValueError(f"groups must have one entry per residual ({r.shape}), got {g.shape}")
        q = max(_group_quantile(scaled[keep & (g == k)], alpha, str(k)) for k in dict.fromkeys(g[keep].tolist()))
    return UpperBound(max(0.0, q), ood, alpha, ood_gain, calibration, int(keep.sum()), ood_cap, physics)


def _group_quantile(scores: np.ndarray, alpha: float, name: str = "") -> float:
    q = conformal_quantile(scores, alpha)
    if not math.isfinite(q):
        where = f" of {name}" if name else ""
        raise ValueError(f"{len(scores)} calibration labels{where} are too few for alpha = {alpha} "
                         f"(need at least {math.ceil(1 / alpha) - 1})")
    return q


def coverage(dT_true, dT_hi) -> float | None:
    """Share of finite labels at or below the bound (None without any)."""
    t, h = np.asarray(dT_true, float), np.asarray(dT_hi, float)
    ok = np.isfinite(t) & np.isfinite(h)
    return float(np.mean(t[ok] <= h[ok])) if ok.any() else None


def auroc(negatives, positives) -> float | None:
    """Area under the ROC curve of a score separating ``positives`` (e.g. skull windows) from ``negatives``
    (rib windows): the Mann-Whitney probability that a positive scores above a negative (ties count half).

    >>> auroc([0.1, 0.2, 0.3], [0.25, 0.4])
    0.8333333333333334
    """
    a, b = np.asarray(negatives, float), np.asarray(positives, float)
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if not len(a) or not len(b):
        return None
    ranks = rankdata(np.concatenate([a, b]))  # ties share their mean rank
    r_pos = ranks[len(a):].sum()
    return float((r_pos - len(b) * (len(b) + 1) / 2) / (len(a) * len(b)))


__all__ = ["OodModel", "UpperBound", "auroc", "calibrate", "conformal_quantile", "coverage", "disagreement",
           "fit_ood", "window_summary"]
