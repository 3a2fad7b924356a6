"""``features build``: a folder of sessions -> one training dataset (Parquet partitioned by specimen).

One row per feature window: the window's features (the batch extractor), the actions in force at the
window's end, the IR temperature-rise label resampled to the window (``labeling``), episode bounds.
Each session becomes ``specimen=<id>/<session_id>.parquet``; ``dataset.json`` records every input's
SHA-256, the FeatureSpec and its hash. Unchanged sessions are skipped on a rebuild; files are written
to a temporary name, then renamed.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np
import polars as pl

from schemas import SOFTWARE_VERSION, SessionFormatError, open_session, write_json_atomic
from schemas.align import asof
from schemas.executor import ExecutorConfig, TaskCounts, executor_session, map_tasks

from .batch import extract_batch
from .spec import FeatureSpec

DATASET_FORMAT = "rl-macro-dataset/1"
MANIFEST = "dataset.json"
INPUT_FILES = ("force.parquet", "audio.parquet", "ir.parquet", "robot.parquet", "spindle.parquet",
               "events.parquet")


@dataclass(frozen=True)
class BuildConfig:
    """``source``: where the sessions come from as the user named them, recorded per session in the
    manifest (a URL when ``sessions`` is its local copy; None: ``sessions`` resolved)."""

    sessions: Path
    out: Path
    spec: FeatureSpec = field(default_factory=FeatureSpec)
    workers: int = 1
    source: str | None = None

    def source_of(self, folder: Path) -> str:
        """The manifest's ``source`` of one session folder."""
        root = self.source.rstrip("/") if self.source else str(Path(self.sessions).resolve())
        return root if Path(folder).resolve() == Path(self.sessions).resolve() else f"{root}/{Path(folder).name}"


@dataclass
class BuildReport:
    built: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)  # session -> reason
    rows: int = 0
    latency_s: dict[str, float] = field(default_factory=dict)


def find_sessions(root: Path) -> list[Path]:
    root = Path(root)
    if (root / "session.json").is_file():
        return [root]
    return sorted(p.parent for p in root.glob("*/session.json"))


def input_digest(folder: Path, spec_hash: str) -> str:
    """Digest of a session's input files (from its manifest's SHA-256) and the spec: unchanged -> same."""
    m = json.loads((folder / "session.json").read_text())
    files = m.get("files", {})
    parts = [spec_hash] + [f"{n}:{files.get(n, {}).get('sha256', '')}" for n in INPUT_FILES]
    return hashlib.sha256("|".join(parts).encode()).hexdigest()


def session_rows(folder: Path, spec: FeatureSpec) -> tuple[pl.DataFrame, dict]:
    """Feature rows of one session, with its labels. Raises ``SessionFormatError`` naming a fault."""
    from labeling import label_session, labels_at

    s = open_session(folder)
    m = s.manifest
    fs = float(m.devices["daq"]["fs_hz"])
    if abs(fs - spec.fs_daq) > 1e-9:
        raise SessionFormatError(f"{folder}: DAQ rate {fs:g} Hz differs from the FeatureSpec's {spec.fs_daq} Hz")
    force = s.force.select(["fx", "fy", "fz", "mx", "my", "mz"]).to_numpy(order="fortran")
    audio = s.audio["p"].to_numpy()
    if len(force) != len(audio):
        raise SessionFormatError(f"{folder}: force has {len(force)} samples but audio {len(audio)}")
    n_win = spec.n_windows(len(force))
    if n_win == 0:
        raise SessionFormatError(f"{folder}: shorter than one feature window")
    t_first = int(m.devices["daq"].get("t_first_ns") or s.force["t_ns"][0])
    end_idx = spec.window_end_index(np.arange(n_win))
    t_ns = t_first + np.round((end_idx - 1) * (1e9 / fs)).astype(np.int64)  # last sample in the window
    spindle = s.spindle.sort("t_ns")
    n_rpm = asof(spindle["t_ns"].to_numpy(), spindle["n_meas"].to_numpy(), t_ns, default=np.nan)
    n_rpm = np.where(np.isfinite(n_rpm) & (n_rpm > 0), n_rpm, float(m.protocol.get("n", 20000.0)))
    feats = extract_batch(force, audio, spec, n_rpm=n_rpm)
    acts = s.actions().sort("t_ns")
    if acts.height == 0:
        raise SessionFormatError(f"{folder}: no action events (the applied v_f, n, a_p are unknown)")
    cols: dict[str, object] = {
        "session_id": [m.session_id] * n_win,
        "specimen": [m.specimen["id"]] * n_win,
        "episode": [m.session_id] * n_win,
        "t_ns": t_ns,
    }
    for a in ("v_f", "n", "a_p"):
        cols[a] = asof(acts["t_ns"].to_numpy(), acts[a].to_numpy(), t_ns, default=float(acts[a][0]))
    for name in spec.feature_names:
        cols[name] = feats[name]
    labels = label_session(s)
    dT, ok, flag = labels_at(labels, t_ns)
    cols["dT_label"] = dT
    cols["label_ok"] = ok
    cols["label_flag"] = flag
    cols["episode_start"] = np.arange(n_win) == 0
    cols["episode_end"] = np.arange(n_win) == n_win - 1
    info = {"latency_s": labels.latency_s, "label_coverage": float(np.mean(ok))}
    return pl.DataFrame(cols), info


def _build_one(folder: str, out: str, spec_dict: dict) -> tuple[str, str, int, dict]:
    spec = FeatureSpec.from_dict(spec_dict)
    folder_p = Path(folder)
    df, info = session_rows(folder_p, spec)
    specimen = df["specimen"][0]
    part = Path(out) / f"specimen={specimen}"
    part.mkdir(parents=True, exist_ok=True)
    final = part / f"{df['session_id'][0]}.parquet"
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}")
    df.drop("specimen").write_parquet(tmp, compression="zstd")
    os.replace(tmp, final)
    return df["session_id"][0], str(final.relative_to(out)), df.height, info


def build_dataset(cfg: BuildConfig, on_progress: Callable[[str, str], None] | None = None,
                  executor: ExecutorConfig | None = None,
                  on_tasks: Callable[[TaskCounts], None] | None = None) -> BuildReport:
    """Build or update the dataset at ``cfg.out`` from every session under ``cfg.sessions``.

    Each session to build is one task of ``executor`` (default: ``cfg.workers`` local processes);
    ``on_tasks`` sees the tasks done, running and failed. A session whose data is at fault is skipped
    (never retried)."""
    executor = executor or ExecutorConfig(workers=cfg.workers)
    spec = cfg.spec
    spec_hash = spec.hash()
    out = Path(cfg.out)
    folders = find_sessions(cfg.sessions)
    if not folders:
        raise FileNotFoundError(f"no sessions (folders with session.json) under {cfg.sessions}")
    old = json.loads((out / MANIFEST).read_text()) if (out / MANIFEST).is_file() else None
    if old and old.get("feature_spec_hash") != spec_hash:
        raise ValueError(f"{out} was built with FeatureSpec {old.get('feature_spec_hash')}, not {spec_hash}; "
                         "choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    prev = (old or {}).get("inputs", {})
    report = BuildReport()
    inputs: dict[str, dict] = {}
    todo = []
    for f in folders:
        try:
            digest = input_digest(f, spec_hash)
        except (OSError, json.JSONDecodeError) as exc:
            report.skipped[f.name] = f"unreadable manifest ({exc})"
            continue
        entry = prev.get(f.name)
        source = entry.get("source") if entry else None
        if source and source != cfg.source_of(f) and (out / entry["file"]).is_file():
            report.skipped[f.name] = (f"a session of this name from {source} is already in {out}; rename one, "
                                      "or build into another --out")
            inputs[f.name] = entry
            continue
        if entry and entry.get("digest") == digest and (out / entry["file"]).is_file():
            inputs[f.name] = entry
            report.kept.append(f.name)
            report.rows += entry["rows"]
            if on_progress:
                on_progress(f.name, "kept")
        else:
            todo.append((f, digest))

    def done(folder: Path, digest: str, result) -> None:
        sid, rel, rows, info = result
        m = json.loads((folder / "session.json").read_text())
        inputs[folder.name] = {"session_id": sid, "file": rel, "rows": rows, "digest": digest,
                               "source": cfg.source_of(folder),
                               "specimen": m["specimen"]["id"], "transect": m["specimen"].get("transect"),
                               "seed": m.get("seed"),
                               "sha256": {n: m["files"].get(n, {}).get("sha256") for n in INPUT_FILES},
                               **info}
        report.built.append(folder.name)
        report.rows += rows
        report.latency_s[folder.name] = info["latency_s"]

    errors = (SessionFormatError, ValueError, KeyError, OSError)
    task = partial(_build_one, out=str(out), spec_dict=spec.to_dict())
    digests = {str(f): (f, digest) for f, digest in todo}
    with executor_session(executor):
        for folder, outcome in map_tasks(task, digests, executor, faults=errors, progress=on_tasks, label=Path):
            f, digest = digests[folder]
            if isinstance(outcome, errors):
                report.skipped[f.name] = str(outcome)
                status = "skipped"
            elif isinstance(outcome, BaseException):
                raise outcome
            else:
                done(f, digest, outcome)
                status = "built"
            if on_progress:
                on_progress(f.name, status)
    # sessions built earlier from other folders stay in the dataset (their rows are loaded): keep them listed
    for name, entry in prev.items():
        if name not in inputs and (out / entry["file"]).is_file():
            inputs[name] = entry
    manifest = {
        "format": DATASET_FORMAT,
        "software_version": SOFTWARE_VERSION,
        "feature_spec": spec.to_dict(),
        "feature_spec_hash": spec_hash,
        "observer_columns": list(spec.feature_names),
        "observer_modalities": {"force": [c for c in spec.feature_names if c.startswith("f")],
                                "sound": [c for c in spec.feature_names if not c.startswith("f")]},
        "action_columns": ["v_f", "n", "a_p"],
        "label_column": "dT_label",
        "rows": int(sum(e["rows"] for e in inputs.values())),
        "inputs": {k: inputs[k] for k in sorted(inputs)},
        "skipped": report.skipped,
    }
    write_json_atomic(out / MANIFEST, manifest)
    return report


def load_dataset(path: Path) -> tuple[dict, pl.DataFrame]:
    """Manifest and all rows of a dataset (specimen from the partition path)."""
    path = Path(path)
    if not (path / MANIFEST).is_file():
        raise FileNotFoundError(f"{path}: no {MANIFEST} (not a dataset; build one with `features build`)")
    manifest = json.loads((path / MANIFEST).read_text())
    df = pl.scan_parquet(str(path / "**" / "*.parquet"), hive_partitioning=True).collect()
    return manifest, df.sort(["session_id", "t_ns"])
