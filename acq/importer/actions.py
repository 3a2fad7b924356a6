"""The actions a mapping declares (constant, a schedule, or a column), as session events."""

from __future__ import annotations

import numpy as np

from schemas.errors import DataError

from .mapping import Mapping
from .table import read_columns, to_ns


def action_events(m: Mapping, t0: int) -> list[tuple[int, dict]]:
    """``(t_ns, detail)`` of each action in force: constant, schedule steps, or the changes of a column."""
    if m.actions.kind != "column":
        return [(t0 + int(round(t_s * 1e9)), {"v_f": v, "n": n, "a_p": a, "source": "import"})
                for t_s, v, n, a in m.actions.steps]
    c = m.actions.columns
    got = read_columns(m.actions.file, [c["t"], c["v_f"], c["n"], c["a_p"]])
    t = to_ns(got[c["t"]], "ns")
    vals = np.stack([np.asarray(got[c[k]], dtype=np.float64) for k in ("v_f", "n", "a_p")], axis=1)
    keep = np.r_[True, np.any(np.diff(vals, axis=0) != 0, axis=1)] if len(vals) else np.zeros(0, bool)
    if not keep.any():
        raise DataError(f"{m.actions.file}: no action rows")
    return [(int(t[i]), {"v_f": vals[i, 0], "n": vals[i, 1], "a_p": vals[i, 2], "source": "import"})
            for i in np.flatnonzero(keep)]
