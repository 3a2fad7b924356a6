"""Loading an observer bundle and predicting dT_hat causally, in batch and incrementally."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import torch

from training.bundle import module_from_state, read_bundle
from training.dataset import history_windows, pad_history
from training.errors import DataError
from training.lean import LeanObserverNet, check_close
from training.observer.force_model import ForceModel
from training.observer.model import ObserverNet
from training.observer.thermal_bound import ThermalBound
from training.observer.uncertainty import UpperBound, disagreement


def build_net(cfg: dict, n_inputs: int) -> ObserverNet:
    """The network described by an observer config dict."""
    return ObserverNet(n_inputs, conv_channels=cfg["conv_channels"], kernel_size=cfg["kernel_size"],
                       dilations=tuple(cfg["dilations"]), lstm_hidden=cfg["lstm_hidden"],
                       lstm_layers=cfg["lstm_layers"], dropout=cfg["dropout"])


class Observer:
    """A trained observer: normalisation + network, in evaluation mode.

    Attributes
    ----------
    input_columns : list[str]
        Dataset columns the observer reads, in order.
    history : int
        Window length H in rows (50 ms hop by default, so 40 rows = 2 s).
    feature_spec_hash : str
    thermal_bound : ThermalBound or None
        The grey-box temperature bound fitted beside the network (the supervisor's second cue).
    force_model : ForceModel
        The safety filter's force exponents (Kienzle's defaults when the bundle has no fit).
    upper_bound : UpperBound or None
        The conformal upper bound dT_hi with its OOD score (``training.observer.uncertainty``).
    config, metrics : dict
    """

    def __init__(self, net: ObserverNet, config: dict, normalisation: dict, metrics: dict | None = None):
        self.net = net.eval()
        self.config = config
        self.metrics = metrics or {}
        self.input_columns = list(normalisation["input_columns"])
        self.history = int(config["history"])
        self.feature_spec_hash = str(config["feature_spec_hash"])
        self._mean = np.asarray(normalisation["mean"], dtype=np.float64)
        self._std = np.asarray(normalisation["std"], dtype=np.float64)
        self._t_mean = float(normalisation["target_mean"])
        self._t_std = float(normalisation["target_std"])
        tb = config.get("thermal_bound")
        self.thermal_bound = ThermalBound.from_dict(tb) if tb else None
        self.force_model = ForceModel.from_dict(config.get("force_model"))
        ub = config.get("upper_bound")
        self.upper_bound = UpperBound.from_dict(ub) if ub else None
        self._lean = LeanObserverNet(self.net)
        probe = np.random.default_rng(0).standard_normal((2, self.history, self.n_inputs)).astype(np.float32)
        with torch.inference_mode():
            ref = self.net(torch.from_numpy(probe))[:, -1]
        check_close("observer", np.array([self._lean(w) for w in probe]), ref)

    @property
    def n_inputs(self) -> int:
        return len(self.input_columns)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        """Raw input rows (..., n_inputs) -> standardised float32."""
        return ((np.asarray(x, dtype=np.float64) - self._mean) / self._std).astype(np.float32)

    def predict_windows(self, windows: np.ndarray, batch: int = 4096) -> np.ndarray:
        """Standardised windows (n, H, n_inputs) -> dT_hat [C] at the last step of each, shape (n,)."""
        out = np.empty(len(windows), dtype=np.float64)
        with torch.inference_mode():
            for i in range(0, len(windows), batch):
                y = self.net(torch.from_numpy(np.ascontiguousarray(windows[i:i + batch])))[:, -1]
                out[i:i + batch] = y.double().numpy()
        return out * self._t_std + self._t_mean

    def predict(self, df) -> np.ndarray:
        """dT_hat [C] per row of a features frame, causally within each session.

        Parameters
        ----------
        df : polars.DataFrame (or pandas)
            Rows of one or more sessions with ``session_id``, ``t_ns`` and the input columns; rows of a
            session must be in ``t_ns`` order (sessions may follow one another in any order).

        Returns
        -------
        ndarray, shape (n_rows,)
            Row ``i`` uses only its own and earlier windows of its session, at most H of them.
        """
        if not isinstance(df, pl.DataFrame):
            df = pl.from_pandas(df)
        missing = [c for c in ["session_id", "t_ns", *self.input_columns] if c not in df.columns]
        if missing:
            raise DataError(f"frame lacks observer columns: {', '.join(missing)}")
        x = df.select(self.input_columns).to_numpy().astype(np.float64)
        if not np.isfinite(x).all():
            raise DataError("observer inputs contain NaN or infinite values")
        sid = df.get_column("session_id").cast(pl.Utf8).to_numpy()
        t = df.get_column("t_ns").to_numpy()
        out = np.empty(len(df), dtype=np.float64)
        for s in np.unique(sid):
            idx = np.flatnonzero(sid == s)
            if np.any(np.diff(t[idx]) < 0):
                raise DataError(f"rows of session {s} are not ordered by t_ns")
            out[idx] = self.predict_windows(history_windows(self.normalise(x[idx]), self.history))
        return out

    def predict_latest(self, history: np.ndarray) -> float:
        """dT_hat [C] of the newest row of a live history, shape (1..H, n_inputs), oldest first.

        Pass the session's rows from its start while fewer than H exist; the same left padding as in
        training is applied, so this equals ``predict`` on the same rows (to float32 rounding: one window
        goes through the lean NumPy pass, ``training.lean``, checked against the network at load).
        """
        h = np.asarray(history, dtype=np.float64)
        if h.ndim != 2 or h.shape[1] != self.n_inputs:
            raise ValueError(f"history must have shape (rows, {self.n_inputs}), got {h.shape}")
        if not np.isfinite(h).all():
            raise ValueError("history contains NaN or infinite values")
        y = self._lean(self.normalise(pad_history(h, self.history)))
        return y * self._t_std + self._t_mean

    def upper_latest(self, history: np.ndarray, dT_hat: float,
                     dT_bound: float | None = None) -> tuple[float, float] | None:
        """(dT_hi [C], OOD score) of the newest row of a live history (as ``predict_latest``), or None
        when the bundle has no upper bound. ``dT_bound`` [C]: the thermal bound at the same window (with
        its runtime terms), for a bound calibrated with the physics model's disagreement."""
        ub = self.upper_bound
        if ub is None:
            return None
        window = self.normalise(pad_history(np.asarray(history, dtype=np.float64), self.history))[None]
        score = float(ub.ood.score(window)[0])
        d = None
        if ub.physics and dT_bound is not None and self.thermal_bound is not None:
            d = float(disagreement(dT_hat, dT_bound, self.thermal_bound.margin_c))
        return float(ub.upper(dT_hat, score, d)), score


def load_observer(path: str | Path, expected_spec_hash: str | None = None) -> Observer:
    """Load an observer bundle; refuse one whose FeatureSpec hash differs from ``expected_spec_hash``."""
    b = read_bundle(path, "observer", expected_spec_hash)
    net = module_from_state(lambda: build_net(b.config, len(b.normalisation["input_columns"])), b.state)
    return Observer(net, b.config, b.normalisation, b.metrics)


__all__ = ["Observer", "build_net", "load_observer"]
