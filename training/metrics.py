"""Regression figures of merit (pure numpy)."""

from __future__ import annotations

import numpy as np


def regression_metrics(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, float]:
    """R^2, MAE and bias (mean of prediction minus truth) of ``y_pred`` against ``y_true``.

    Parameters
    ----------
    y_true, y_pred : ndarray, shape (n,)
        Truth and prediction in the same unit (deg C for the observer).

    Returns
    -------
    dict
        ``r2`` (1 - SS_res / SS_tot; NaN when the truth is constant), ``mae``, ``bias``, ``n``.
    """
    y_true = np.asarray(y_true, dtype=np.float64)
    y_pred = np.asarray(y_pred, dtype=np.float64)
    if y_true.shape != y_pred.shape or y_true.ndim != 1:
        raise ValueError(f"y_true and y_pred must be 1-D of equal shape, got {y_true.shape}, {y_pred.shape}")
    if len(y_true) == 0:
        raise ValueError("y_true is empty")
    err = y_pred - y_true
    ss_tot = float(np.sum((y_true - y_true.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err**2)) / ss_tot if ss_tot > 0 else float("nan")
    return {"r2": r2, "mae": float(np.mean(np.abs(err))), "bias": float(np.mean(err)), "n": len(err)}
