"""FeatureSpec: derived sizes, validation, stable hash and JSON round trip."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from features import DEFAULT_DESCRIPTORS, FeatureSpec

REPO = Path(__file__).resolve().parents[2]


def test_defaults_and_derived_sizes():
    spec = FeatureSpec()
    assert (spec.window_samples, spec.hop_samples, spec.fs_daq, spec.flutes) == (5120, 2560, 51_200, 2)
    assert spec.descriptor_names == DEFAULT_DESCRIPTORS
    assert spec.feature_names[:2] == ("f_rms", "s_ent")
    assert spec.columns == ("window_end_index", "f_rms", "s_ent", *DEFAULT_DESCRIPTORS)
    assert [spec.n_windows(n) for n in (5119, 5120, 7679, 7680)] == [0, 1, 1, 2]
    assert spec.window_end_index(3) == 5120 + 3 * 2560


def test_equal_specs_hash_equal_and_every_field_change_changes_the_hash():
    base = FeatureSpec()
    assert FeatureSpec().hash() == base.hash() and len(base.hash()) == 16
    assert FeatureSpec(descriptors=list(DEFAULT_DESCRIPTORS)).hash() == base.hash()
    changes = {
        "window_s": 0.2, "hop_s": 0.025, "fs_daq": 25_600, "descriptors": ("p_rms",), "flutes": 3,
        "entropy_window": "hann", "band_halfwidth_hz": 30.0, "version": 2,
    }
    assert set(changes) == {f.name for f in dataclasses.fields(FeatureSpec)}
    hashes = {base.hash()}
    for name, value in changes.items():
        changed = dataclasses.replace(base, **{name: value})
        assert changed.hash() != base.hash(), name
        hashes.add(changed.hash())
    assert len(hashes) == len(changes) + 1
    # descriptor order is part of the spec (it is the column order)
    assert FeatureSpec(descriptors=("p_rms", "f_peak")).hash() != FeatureSpec(descriptors=("f_peak", "p_rms")).hash()


def test_hash_is_pinned_and_independent_of_the_python_hash_seed():
    assert FeatureSpec().hash() == "4a130362169259ff"  # change only together with `version`
    code = "import features; print(features.FeatureSpec().hash())"
    for seed in ("1", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": seed, "PYTHONPATH": str(REPO)}
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == FeatureSpec().hash()


def test_dict_and_file_round_trip(tmp_path):
    spec = FeatureSpec(window_s=0.2, descriptors=("e_tooth", "p_rms"), flutes=4, entropy_window="hann")
    d = spec.to_dict()
    assert json.loads(json.dumps(d)) == d and d["descriptors"] == ["e_tooth", "p_rms"]
    assert FeatureSpec.from_dict(d) == spec
    path = tmp_path / "spec.json"
    spec.save(path)
    assert FeatureSpec.load(path) == spec
    payload = json.loads(path.read_text())
    payload["feature_spec"]["flutes"] = 3
    path.write_text(json.dumps(payload))
    with pytest.raises(ValueError, match="hash"):
        FeatureSpec.load(path)


def test_from_dict_rejects_unknown_keys():
    with pytest.raises(ValueError, match="unknown keys.*'hop_ms'"):
        FeatureSpec.from_dict({**FeatureSpec().to_dict(), "hop_ms": 50})


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"window_s": 0.10001}, "window_s"),
        ({"window_s": 0.0001}, "window_s"),
        ({"hop_s": 0.0}, "hop_s"),
        ({"fs_daq": 0}, "fs_daq"),
        ({"descriptors": ("f_rms_x",)}, "descriptors"),
        ({"descriptors": ("p_rms", "p_rms")}, "descriptors"),
        ({"descriptors": "p_rms"}, "descriptors"),
        ({"flutes": 0}, "flutes"),
        ({"entropy_window": "hamming"}, "entropy_window"),
        ({"band_halfwidth_hz": 4.0}, "band_halfwidth_hz"),
    ],
)
def test_invalid_fields_raise_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        FeatureSpec(**kwargs)


def test_spec_is_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        FeatureSpec().flutes = 3
