"""Writing the suite's figures selects no matplotlib backend and imports no pyplot (object-oriented API)."""

import json
import subprocess
import sys

_SCRIPT = r"""
import json, sys
from pathlib import Path
from types import SimpleNamespace

import matplotlib
import numpy as np
import polars as pl

matplotlib.use("svg")  # the caller's choice, which the figures must leave alone
out = Path(sys.argv[1])
import runtime.figures as figures

t = np.linspace(0.0, 5.0, 50)
traces = {"t_belief": t, "f_rms": 20 + np.sin(t), "dT_hat": 10 + t, "t_action": t, "v_f": 2 + 0 * t,
          "n": 2e4 + 0 * t, "a_p": 1 + 0.1 * np.sin(t), "t_truth": t, "hard": t > 2.5, "dT_true": 9 + t,
          "tcp_mm": np.stack([t, 0 * t, -t / 10], axis=1)}
figures.trial_traces = lambda folder: traces
figures.open_session = lambda folder: SimpleNamespace(robot=pl.DataFrame({"t_ns": (t * 1e9).astype(np.int64)}),
                                                      manifest=SimpleNamespace(start_ns=0))
figures.plot_pair(out, out, out / "pair.png", reward_fn=lambda v, a, f, d: v * a)
figures.plot_path(out, out / "path.png")

from acq.twin_report import twin_report

rows = twin_report(out / "grid.png")
print(json.dumps({"backend": matplotlib.get_backend(), "pyplot": "matplotlib.pyplot" in sys.modules,
                  "over": sum(r["over_force_cortical"] for r in rows)}))
"""


def test_figures_and_the_twin_report_leave_the_backend_alone(tmp_path):
    res = subprocess.run([sys.executable, "-c", _SCRIPT, str(tmp_path)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["backend"] == "svg" and not got["pyplot"], got
    for name in ("pair.png", "path.png", "grid.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert 0 < got["over"] < 60  # flagged against the suite's force limit: some settings, not all
