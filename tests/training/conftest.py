"""Synthetic features datasets for the training tests (docs/interfaces.md "datasets" layout).

Each session holds one constant action from the paper grid and cuts cortical / cancellous / cortical
bone. Force follows a simple power law in depth, feed and speed scaled by hardness; sound descriptors
follow hardness and speed; the temperature rise is a first-order lag (tau = 1.5 s) of the cutting
power, so that the current window alone cannot tell it (the observer needs history).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pytest

HOP_S = 0.05
TAU_S = 1.5
OBSERVER_COLUMNS = ["f_rms", "f_peak", "f_z_mean", "s_ent", "s_rms", "a_centroid"]
SPEC = {"window_s": 0.1, "hop_s": 0.05, "descriptors": OBSERVER_COLUMNS}
SPEC_HASH = "synthetic-spec-0001"


def session_frame(rng: np.random.Generator, specimen: str, session_id: str, v_f: float, n: float, a_p: float,
                  hardness_scale: float, rows: int = 200, t0_ns: int = 1_700_000_000_000_000_000) -> pl.DataFrame:
    """One synthetic session, ``rows`` windows of 50 ms."""
    k = np.arange(rows)
    frac = k / rows
    layer_h = np.where((frac < 0.3) | (frac >= 0.7), 1.0, 0.45) * hardness_scale
    entry = np.clip(k / 8.0, 0.0, 1.0)
    hard = layer_h * entry
    force_ss = 9.0 * hard * a_p**0.9 * v_f**0.55 * (n / 20000.0) ** -0.3
    f = force_ss * (1 + 0.04 * rng.standard_normal(rows))
    dT_ss = 0.95 * force_ss * (n / 20000.0) ** 0.5
    dT = np.zeros(rows)
    for i in range(1, rows):
        dT[i] = dT[i - 1] + HOP_S / TAU_S * (dT_ss[i] - dT[i - 1])
    s_ent = 0.55 + 0.25 * (1 - layer_h / max(hardness_scale, 1e-9)) * entry + 0.02 * rng.standard_normal(rows)
    label = dT + 0.3 * rng.standard_normal(rows)
    ok = rng.random(rows) > 0.05
    label = np.where(ok | (rng.random(rows) < 0.5), label, np.nan)
    return pl.DataFrame({
        "session_id": [session_id] * rows, "episode": np.zeros(rows, np.int64),
        "t_ns": t0_ns + (k * 50_000_000).astype(np.int64),
        "v_f": np.full(rows, v_f), "n": np.full(rows, n), "a_p": np.full(rows, a_p),
        "f_rms": f, "f_peak": f * (1.4 + 0.05 * rng.standard_normal(rows)),
        "f_z_mean": 0.6 * f + 0.3 * rng.standard_normal(rows), "s_ent": s_ent,
        "s_rms": 0.01 * f * n / 20000 * (1 + 0.05 * rng.standard_normal(rows)),
        "a_centroid": n / 60 * 2 * (1 + 0.02 * rng.standard_normal(rows)) + 200 * hard,
        "dT_label": label, "label_ok": ok, "label_flag": np.where(ok, "ok", "occluded"),
        "episode_start": k == 0, "episode_end": k == rows - 1,
    })


def make_dataset(root: Path, specimens=("rib-01", "rib-02", "rib-03"), sessions_per_specimen: int = 6,
                 rows: int = 200, seed: int = 0) -> Path:
    """Write a synthetic dataset folder at ``root`` and return it."""
    rng = np.random.default_rng(seed)
    root.mkdir(parents=True, exist_ok=True)
    for si, spec in enumerate(specimens):
        frames = []
        for j in range(sessions_per_specimen):
            v_f = float(rng.choice([1, 2, 3, 4, 5]))
            n = float(rng.choice([15000, 20000, 25000, 30000]))
            a_p = float(rng.choice([0.5, 1.0, 1.5]))
            frames.append(session_frame(rng, spec, f"{spec}-s{j:02d}", v_f, n, a_p, 0.9 + 0.1 * si, rows,
                                        t0_ns=1_700_000_000_000_000_000 + j * 10**12))
        part = root / f"specimen={spec}"
        part.mkdir(exist_ok=True)
        pl.concat(frames).write_parquet(part / "part-0.parquet")
    manifest = {"format": 1, "feature_spec": SPEC, "feature_spec_hash": SPEC_HASH,
                "observer_columns": OBSERVER_COLUMNS, "inputs": {}, "software_version": "test"}
    (root / "dataset.json").write_text(json.dumps(manifest, indent=2))
    return root


@pytest.fixture(scope="session")
def synth_dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("ds") / "dataset")


@pytest.fixture(scope="session")
def tiny_observer_config():
    from training.observer.train import ObserverConfig

    def make(ds, out, **kw):
        base = {"dataset": str(ds), "out": str(out), "epochs": 12, "history": 24, "conv_channels": 12, "lstm_hidden": 16,
                    "batch_size": 128, "lr": 5e-3, "dropout": 0.0, "patience": 4, "write_report": False}
        base.update(kw)
        return ObserverConfig(**base)

    return make


@pytest.fixture(scope="session")
def trained_observer(synth_dataset, tiny_observer_config, tmp_path_factory):
    from training.observer.train import run

    out = tmp_path_factory.mktemp("obs") / "observer"
    metrics = run(tiny_observer_config(synth_dataset, out, holdout_specimen="rib-03", write_report=True))
    return out, metrics
