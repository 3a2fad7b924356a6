"""Training leaves the process as it found it: thread count, determinism mode, random generator, plotting."""

import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
import torch

from training.errors import DataError
from training.observer.train import run as run_observer
from training.policy.train import PolicyConfig
from training.policy.train import run as run_policy
from training.scoped import deterministic_torch, torch_threads

ROOT = Path(__file__).resolve().parents[2]


def _process_state():
    return torch.get_num_threads(), torch.are_deterministic_algorithms_enabled(), torch.random.get_rng_state()


def _assert_unchanged(before, after):
    assert after[:2] == before[:2]
    assert torch.equal(after[2], before[2])


def _inside(log):
    return lambda ev: log.append((torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()))


def test_observer_training_scopes_threads_determinism_and_seed(synth_dataset, tiny_observer_config, tmp_path):
    seen = []
    with torch_threads(1), deterministic_torch(False):
        before = _process_state()
        run_observer(tiny_observer_config(synth_dataset, tmp_path / "o", epochs=2, history=4, patience=5,
                                          threads=2), progress=_inside(seen))
        after = _process_state()
    assert before[:2] == (1, False)
    assert seen == [(2, True), (2, True)]  # the config's settings held while it trained
    _assert_unchanged(before, after)


def test_policy_training_scopes_threads_and_seed(trained_observer, synth_dataset, tmp_path):
    seen = []
    cfg = dict(dataset=str(synth_dataset), observer=str(trained_observer[0]), steps=20, hidden=(8, 8),
               batch_size=32, classifier_epochs=2, log_every=10, write_report=False)
    with torch_threads(1):
        before = _process_state()
        run_policy(PolicyConfig(out=str(tmp_path / "p"), threads=2, **cfg), progress=_inside(seen))
        after = _process_state()
    assert [threads for threads, _ in seen] == [2, 2]
    _assert_unchanged(before, after)
    # threads=None trains with the process's count
    seen.clear()
    with torch_threads(1):
        run_policy(PolicyConfig(out=str(tmp_path / "p1"), **cfg), progress=_inside(seen))
    assert [threads for threads, _ in seen] == [1, 1]


def test_a_failed_run_restores_the_process_too(trained_observer, synth_dataset, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(synth_dataset, bad)
    part = next(bad.glob("**/*.parquet"))
    pl.read_parquet(part).with_columns(s_ent=pl.lit(float("nan"))).write_parquet(part)
    with torch_threads(1):
        before = _process_state()
        with pytest.raises(DataError, match="NaN"):
            run_policy(PolicyConfig(dataset=str(bad), observer=str(trained_observer[0]), out=str(tmp_path / "p"),
                                    steps=5, threads=2))
        after = _process_state()
    _assert_unchanged(before, after)


def test_reports_select_no_matplotlib_backend(tmp_path):
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from training import report\n"
        "m = {'modality': 'both', 'test': None, 'holdout': None, 'epochs_run': 2, 'best_val_loss': 0.5}\n"
        "report.observer_report(Path(sys.argv[1]), m, {'epoch': [1, 2], 'train_loss': [1.0, 0.5],\n"
        "                       'val_loss': [1.1, 0.6]}, None, None, None, None, None, hop_s=0.05)\n"
        "print('matplotlib.pyplot' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
    assert (tmp_path / "loss_curves.png").stat().st_size > 1000
