"""Reading a features dataset (docs/interfaces.md "datasets") and cutting it for training.

A dataset is a folder with ``dataset.json`` and Parquet files under ``specimen=<id>/``; one row per
50 ms window. This module never splits by window: splits are by session, or leave one specimen out.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from features.spec import FeatureSpec
from training.errors import DataError, UsageError

MANIFEST_KEYS = ("format", "feature_spec", "feature_spec_hash", "observer_columns")
BASE_COLUMNS = ("session_id", "specimen", "episode", "t_ns", "v_f", "n", "a_p", "f_rms", "s_ent",
                "dT_label", "label_ok", "episode_end")
MODALITIES = ("both", "force", "sound")


@dataclass(frozen=True)
class Dataset:
    """A loaded dataset.

    Attributes
    ----------
    root : Path
        The dataset folder.
    manifest : dict
        The parsed ``dataset.json``.
    manifest_sha256 : str
        SHA-256 of the ``dataset.json`` bytes (recorded in every bundle trained on it).
    frame : polars.DataFrame
        All rows, sorted by ``session_id`` then ``t_ns``.
    """

    root: Path
    manifest: dict
    manifest_sha256: str
    frame: pl.DataFrame

    @property
    def feature_spec_hash(self) -> str:
        return str(self.manifest["feature_spec_hash"])

    @property
    def hop_s(self) -> float:
        """Feature hop [s]: rows of one session are this far apart (the FeatureSpec default if unrecorded)."""
        return float((self.manifest.get("feature_spec") or {}).get("hop_s", FeatureSpec.hop_s))

    @property
    def observer_columns(self) -> list[str]:
        return list(self.manifest["observer_columns"])

    @property
    def sessions(self) -> list[str]:
        return self.frame.get_column("session_id").unique(maintain_order=True).to_list()

    @property
    def specimens(self) -> list[str]:
        return sorted(self.frame.get_column("specimen").unique().to_list())


def load_dataset(root: str | Path) -> Dataset:
    """Load and check a dataset folder.

    Raises
    ------
    DataError
        When ``dataset.json`` or the Parquet files are missing, keys or columns are absent, or no
        row has ``label_ok``.
    """
    root = Path(root)
    man_path = root / "dataset.json"
    if not man_path.is_file():
        raise DataError(f"no dataset.json in {root}")
    raw = man_path.read_bytes()
    try:
        manifest = json.loads(raw)
    except json.JSONDecodeError as exc:
        raise DataError(f"{man_path} is not valid JSON: {exc}") from None
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise DataError(f"{man_path} lacks keys: {', '.join(missing)}")
    if not list(root.glob("**/*.parquet")):
        raise DataError(f"no Parquet files under {root}")
    frame = pl.scan_parquet(str(root / "**/*.parquet"), hive_partitioning=True).collect()
    need = list(BASE_COLUMNS) + list(manifest["observer_columns"])
    absent = [c for c in need if c not in frame.columns]
    if absent:
        raise DataError(f"dataset {root} lacks columns: {', '.join(absent)}")
    frame = frame.with_columns(pl.col("specimen").cast(pl.Utf8), pl.col("session_id").cast(pl.Utf8))
    frame = frame.sort(["session_id", "t_ns"])
    if not frame.get_column("label_ok").any():
        raise DataError(f"dataset {root} has no rows with label_ok")
    return Dataset(root, manifest, hashlib.sha256(raw).hexdigest(), frame)


def modality_columns(observer_columns: list[str], modality: str,
                     modalities: dict[str, list[str]] | None = None) -> list[str]:
    """Observer inputs for a modality.

    ``modalities`` is the dataset manifest's ``observer_modalities`` (``{"force": [...], "sound": [...]}``,
    written by ``features build``). Without it, force descriptors are the columns whose name starts with
    ``f`` (``f_rms``, ``fx_rms``, ``f_peak``, ...) and every other observer column counts as sound.
    ``"both"`` keeps all columns in their given order.
    """
    if modality not in MODALITIES:
        raise UsageError(f"modality must be one of {MODALITIES}, got {modality!r}")
    if modality == "both":
        cols = list(observer_columns)
    elif modalities and modality in modalities:
        wanted = set(modalities[modality])
        cols = [c for c in observer_columns if c in wanted]
    elif modality == "force":
        cols = [c for c in observer_columns if c.startswith("f")]
    else:
        cols = [c for c in observer_columns if not c.startswith("f")]
    if not cols:
        raise DataError(f"no observer columns for modality {modality!r} among {observer_columns}")
    return cols


def split_sessions(sessions: list[str], seed: int, val_fraction: float = 0.15,
                   test_fraction: float = 0.15) -> tuple[list[str], list[str], list[str]]:
    """Shuffle sessions with ``seed`` and cut them into (train, val, test); never by window.

    At least one session goes to each of val and test when there are three or more sessions.
    """
    if not 0 <= val_fraction < 1 or not 0 <= test_fraction < 1 or val_fraction + test_fraction >= 1:
        raise ValueError("val_fraction and test_fraction must be in [0, 1) and sum below 1")
    if len(sessions) < 3:
        raise DataError(f"need at least 3 sessions to split, got {len(sessions)}")
    order = sorted(sessions)
    np.random.default_rng(seed).shuffle(order)
    n = len(order)
    n_test = max(1, round(test_fraction * n))
    n_val = max(1, round(val_fraction * n))
    n_test = min(n_test, n - 2)
    n_val = min(n_val, n - n_test - 1)
    return order[n_test + n_val:], order[n_test:n_test + n_val], order[:n_test]


def session_bounds(session_ids: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges ``[start, stop)`` of runs of equal ``session_ids`` (rows already grouped)."""
    if len(session_ids) == 0:
        return []
    change = np.flatnonzero(session_ids[1:] != session_ids[:-1]) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(session_ids)]])
    return list(zip(starts.tolist(), stops.tolist()))


def history_windows(x: np.ndarray, history: int) -> np.ndarray:
    """Causal windows of one session, edge-padded on the left.

    Parameters
    ----------
    x : ndarray, shape (n_rows, n_inputs)
        Rows of one session in time order.
    history : int
        Window length H (rows).

    Returns
    -------
    ndarray, shape (n_rows, H, n_inputs)
        Window ``i`` holds rows ``i-H+1 .. i``; rows before the first are copies of row 0, so a row
        with fewer than H predecessors sees its available history preceded by the first window.
    """
    if x.ndim != 2:
        raise ValueError(f"x must be 2-D (n_rows, n_inputs), got shape {x.shape}")
    if history < 1:
        raise ValueError(f"history must be >= 1, got {history}")
    if len(x) == 0:
        return np.zeros((0, history, x.shape[1]), dtype=x.dtype)
    padded = np.concatenate([np.repeat(x[:1], history - 1, axis=0), x], axis=0)
    view = np.lib.stride_tricks.sliding_window_view(padded, history, axis=0)  # (n, c, H)
    return np.ascontiguousarray(view.transpose(0, 2, 1))


def pad_history(history_rows: np.ndarray, history: int) -> np.ndarray:
    """Left-pad (or trim) a live history to ``history`` rows the same way as ``history_windows``."""
    h = np.asarray(history_rows, dtype=np.float64)
    if h.ndim != 2 or len(h) == 0:
        raise ValueError(f"history_rows must have shape (1..H, n_inputs), got {h.shape}")
    if len(h) >= history:
        return h[-history:]
    return np.concatenate([np.repeat(h[:1], history - len(h), axis=0), h], axis=0)
