"""``--device auto|cpu|cuda``: auto is the CPU here and bit-identical to it; CUDA asked for without a GPU
is refused before anything is written; on a machine with a GPU, CUDA training agrees with the CPU's."""

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from safetensors.numpy import load_file

from training.cli import main
from training.device import resolve_device
from training.observer.train import run as run_observer
from training.policy.train import PolicyConfig
from training.policy.train import run as run_policy

HAS_CUDA = torch.cuda.is_available()


def _policy(ds, obs, out, device):
    return PolicyConfig(dataset=str(ds), observer=str(obs), out=str(out), steps=60, hidden=(16, 16), batch_size=64,
                        classifier_epochs=5, log_every=30, write_report=False, device=device)


def test_resolve_device():
    assert resolve_device("cpu") == "cpu"
    assert resolve_device("auto") == ("cuda" if HAS_CUDA else "cpu")
    for bad in ("gpu", "cuda:x", "cpu:0", ""):
        with pytest.raises(ValueError, match="device must be one of"):
            resolve_device(bad)


@pytest.mark.skipif(HAS_CUDA, reason="this machine has a GPU")
def test_cuda_without_a_gpu_is_refused_before_anything_is_written(synth_dataset, trained_observer, tmp_path):
    r = CliRunner().invoke(main, ["observer", str(synth_dataset), "--out", str(tmp_path / "o"), "--device", "cuda"])
    assert r.exit_code == 2 and "no CUDA device" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
    r = CliRunner().invoke(main, ["policy", str(synth_dataset), "--observer", str(trained_observer[0]),
                                  "--out", str(tmp_path / "p"), "--device", "cuda"])
    assert r.exit_code == 2 and "no CUDA device" in r.output and not (tmp_path / "p").exists()


@pytest.mark.skipif(HAS_CUDA, reason="auto is CUDA on this machine")
def test_auto_is_the_cpu_bit_for_bit(synth_dataset, tiny_observer_config, trained_observer, tmp_path):
    obs_path, _ = trained_observer
    run_observer(tiny_observer_config(synth_dataset, tmp_path / "cpu", holdout_specimen="rib-03", device="cpu"))
    assert (tmp_path / "cpu" / "model.safetensors").read_bytes() == (obs_path / "model.safetensors").read_bytes()
    assert json.loads((obs_path / "metrics.json").read_text())["device"] == "cpu"
    m = [run_policy(_policy(synth_dataset, obs_path, tmp_path / f"policy-{d}", d)) for d in ("auto", "cpu")]
    assert m[0]["device"] == "cpu"
    assert ((tmp_path / "policy-auto" / "model.safetensors").read_bytes()
            == (tmp_path / "policy-cpu" / "model.safetensors").read_bytes())


@pytest.mark.skipif(not HAS_CUDA, reason="no GPU on this machine")
def test_cuda_training_agrees_with_the_cpu(synth_dataset, tiny_observer_config, trained_observer, tmp_path):
    """The tolerance docs/scale.md states: the same start, the same minibatches, other summation orders."""
    obs_path, cpu_metrics = trained_observer
    gpu = run_observer(tiny_observer_config(synth_dataset, tmp_path / "obs", holdout_specimen="rib-03",
                                            write_report=True, device="cuda"))
    assert gpu["device"].startswith("cuda")
    assert abs(gpu["test"]["mae"] - cpu_metrics["test"]["mae"]) < 0.05 * cpu_metrics["test"]["mae"] + 0.05
    runs = {d: run_policy(_policy(synth_dataset, obs_path, tmp_path / d, d)) for d in ("cpu", "cuda")}
    w = {d: load_file(str(tmp_path / d / "model.safetensors")) for d in runs}
    for k in w["cpu"]:
        np.testing.assert_allclose(w["cuda"][k], w["cpu"][k], rtol=1e-3, atol=1e-4, err_msg=k)
