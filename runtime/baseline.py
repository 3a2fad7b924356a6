"""The paper's constant baseline taken from learned trials: the policy's own temporal mean action.

The paper (sec. V-A) benchmarks the learned policy against "a constant policy derived from its own
temporal mean actions, which preserves equivalent average operating conditions". A policy bundle
stores the mean of its actions over its training dataset (``Policy.constant_action``); in closed loop
the policy visits other states, and its mean operating point differs (on the demo twin 4.1-4.3 mm/s in
the trials against 3.7-3.8 mm/s over the dataset). :func:`temporal_mean_action` reads that operating
point from the learned trials themselves.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from schemas import open_session

from .summary import load_summaries


class BaselineError(RuntimeError):
    """No learned trial to take the mean from, or one without actions; the message names the folder."""


def learned_trials(trials_dir: str | Path, specimen: str, protocol: str) -> list[Path]:
    """Learned trial folders of ``specimen`` and ``protocol`` directly under ``trials_dir``, by repeat."""
    root = Path(trials_dir)
    if not root.is_dir():
        raise BaselineError(f"{root} is not a folder of trials")
    found = [(int(s.get("repeat", 0)), Path(s["_folder"])) for s in load_summaries(root)
             if s.get("policy") == "learned" and s.get("specimen") == specimen and s.get("protocol") == protocol]
    return [f for _, f in sorted(found)]


def temporal_mean_action(trials_dir: str | Path, specimen: str, protocol: str) -> tuple[tuple[float, float, float],
                                                                                    list[str]]:
    """Mean (v_f mm/s, n rpm, a_p mm) over every decision tick of the learned trials of ``specimen`` and
    ``protocol`` in ``trials_dir`` (ticks come at one fixed rate, so this is the time average), and the
    session ids it came from.

    Raises
    ------
    BaselineError
        When there is no such learned trial, or one holds no policy action.
    """
    folders = learned_trials(trials_dir, specimen, protocol)
    if not folders:
        raise BaselineError(f"no learned {protocol} trial of {specimen} in {trials_dir} "
                            "(run them first, without --constant)")
    rows = []
    for f in folders:
        s = open_session(f)
        ev = s.events.filter(s.events["kind"] == "action")
        acts = [d for d in (json.loads(x) for x in ev["detail"]) if d.get("source") == "learned"]
        if not acts:
            raise BaselineError(f"{f}: the learned trial holds no policy action")
        rows += [(d["v_f"], d["n"], d["a_p"]) for d in acts]
    m = np.mean(np.asarray(rows, dtype=float), axis=0)
    return (float(m[0]), float(m[1]), float(m[2])), [f.name for f in folders]


__all__ = ["BaselineError", "learned_trials", "temporal_mean_action"]
