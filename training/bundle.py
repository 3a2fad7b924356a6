"""Model bundles: one folder per model, written atomically, read without unpickling.

Layout: ``config.json`` (the frozen config plus ``feature_spec_hash`` and ``dataset_manifest_sha256``),
``model.safetensors`` (``safetensors.torch``), ``normalisation.json``, ``metrics.json`` and
``feature_spec.json`` (the FeatureSpec dict and its hash, as the dataset recorded them).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from training.errors import DataError, SpecMismatchError, UsageError

BUNDLE_FILES = ("config.json", "model.safetensors", "normalisation.json", "metrics.json")


def to_jsonable(obj: Any) -> Any:
    """Dataclasses, paths, tuples and numpy scalars -> plain JSON values."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "tolist") and hasattr(obj, "ndim"):
        return obj.tolist()
    return obj


def check_target(out: Path, overwrite: bool) -> None:
    """Refuse an existing ``out`` unless ``overwrite`` (raises UsageError)."""
    if out.exists() and not overwrite:
        raise UsageError(f"{out} already exists; pass --overwrite to replace it")


def write_bundle(out: str | Path, *, config: dict, state: dict[str, torch.Tensor], normalisation: dict,
                 metrics: dict, feature_spec: dict | None, overwrite: bool = False,
                 extra: Callable[[Path], None] | None = None) -> Path:
    """Write a bundle into a temporary sibling folder, then rename it to ``out``.

    ``extra(folder)`` may add files (report, plots) before the rename. An existing ``out`` is only
    replaced when ``overwrite`` is true, and only after the new bundle is complete.
    """
    out = Path(out)
    check_target(out, overwrite)
    if "feature_spec_hash" not in config:
        raise ValueError("config must carry feature_spec_hash")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        (tmp / "config.json").write_text(json.dumps(to_jsonable(config), indent=2, sort_keys=True))
        save_file({k: v.detach().cpu().clone(memory_format=torch.contiguous_format) for k, v in state.items()}, str(tmp / "model.safetensors"))
        (tmp / "normalisation.json").write_text(json.dumps(to_jsonable(normalisation), indent=2))
        (tmp / "metrics.json").write_text(json.dumps(to_jsonable(metrics), indent=2))
        (tmp / "feature_spec.json").write_text(json.dumps(
            {"feature_spec_hash": config["feature_spec_hash"], "feature_spec": feature_spec}, indent=2))
        if extra is not None:
            extra(tmp)
        if out.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
            out.rename(trash / out.name)
            tmp.rename(out)
            shutil.rmtree(trash)
        else:
            tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def bundle_sha256(path: str | Path) -> str:
    """SHA-256 of a bundle's files (``BUNDLE_FILES``, in that order): the bundle's identity, the same for
    every copy of it. Raises ``DataError`` when one is missing."""
    import hashlib

    path = Path(path)
    missing = [f for f in BUNDLE_FILES if not (path / f).is_file()]
    if missing:
        raise DataError(f"{path} is not a model bundle (missing {', '.join(missing)})")
    h = hashlib.sha256()
    for name in BUNDLE_FILES:
        data = (path / name).read_bytes()
        h.update(f"{name}:{len(data)}:".encode())
        h.update(data)
    return h.hexdigest()


@dataclasses.dataclass(frozen=True)
class BundleFiles:
    """The parsed contents of a bundle folder."""

    path: Path
    config: dict
    state: dict[str, torch.Tensor]
    normalisation: dict
    metrics: dict


def read_bundle(path: str | Path, kind: str, expected_spec_hash: str | None = None) -> BundleFiles:
    """Read a bundle of ``kind`` (``"observer"`` or ``"policy"``) and check its FeatureSpec hash.

    Raises
    ------
    DataError
        Missing files or a bundle of another kind.
    SpecMismatchError
        ``expected_spec_hash`` is given and differs from the bundle's.
    """
    path = Path(path)
    missing = [f for f in BUNDLE_FILES if not (path / f).is_file()]
    if missing:
        raise DataError(f"{path} is not a model bundle (missing {', '.join(missing)})")
    config = json.loads((path / "config.json").read_text())
    if config.get("kind") != kind:
        raise DataError(f"{path} holds a {config.get('kind')!r} bundle, expected {kind!r}")
    got = config.get("feature_spec_hash")
    if expected_spec_hash is not None and got != expected_spec_hash:
        raise SpecMismatchError(
            f"{path} was trained for FeatureSpec {got}, but the features in use have {expected_spec_hash}; "
            "retrain the model or use the matching feature spec")
    state = load_file(str(path / "model.safetensors"))
    return BundleFiles(path, config, state, json.loads((path / "normalisation.json").read_text()),
                       json.loads((path / "metrics.json").read_text()))


def module_from_state(make: Callable[[], nn.Module], state: dict[str, torch.Tensor]) -> nn.Module:
    """``make()`` built on the meta device (no initial weights drawn), then given ``state`` (strict).

    Loading a bundle thus leaves PyTorch's global random generator where it was.
    """
    with torch.device("meta"):
        net = make()
    net.load_state_dict(state, strict=True, assign=True)
    return net
