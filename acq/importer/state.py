"""Robot and spindle state from a ROS 2 bag or a table, as the session's device blocks."""

from __future__ import annotations

import numpy as np

from schemas.errors import DataError

from ..devices.base import RobotBlock, SpindleBlock
from .mapping import StateMap
from .rosbag import read_state_topics, robot_columns, spindle_columns
from .table import read_columns, to_ns


def _table(m: StateMap, keys: list[str], optional: tuple[str, ...]) -> dict[str, np.ndarray]:
    want = [m.columns[k] for k in keys]
    try:
        got = read_columns(m.file, want, m.dataset)
    except DataError:
        got = read_columns(m.file, [m.columns[k] for k in keys if k not in optional], m.dataset)
    cols = {k: got[m.columns[k]] for k in keys if m.columns[k] in got}
    t = to_ns(cols.pop("t"), m.time.unit)
    d = np.diff(t)
    if len(t) == 0 or (len(d) and d.min() <= 0):
        k = int(np.argmin(d)) + 1 if len(d) else 0
        raise DataError(f"{m.file}: timestamps not increasing at row {k}")
    cols["t_ns"] = t
    return cols


def state_blocks(robot: StateMap, spindle: StateMap) -> tuple[RobotBlock, SpindleBlock]:
    """``robot_block`` and ``spindle_block`` of the mapping (times shifted by each stream's declared
    offset), with one pass over a bag that holds both."""
    both = robot.reader == spindle.reader == "rosbag"
    got = read_state_topics({"robot": robot, "spindle": spindle}) if both else {}
    off = lambda m: int(round(m.time.offset_s * 1e9))  # noqa: E731
    return (robot_block(robot, off(robot), got.get("robot")),
            spindle_block(spindle, off(spindle), got.get("spindle")))


def robot_block(m: StateMap, offset_ns: int = 0, got: dict | None = None) -> RobotBlock:
    """Every robot state of the recording, times shifted by ``offset_ns`` (``got``: its bag's messages,
    if already read)."""
    if m.reader == "rosbag":
        c = robot_columns(m, got)
    else:
        q = [f"q{i}" for i in range(1, 8)]
        cmd = tuple(f"{k}_cmd" for k in q) + ("x_cmd", "y_cmd", "z_cmd")
        raw = _table(m, ["t", *q, *[f"{k}_cmd" for k in q], "x", "y", "z", "qx", "qy", "qz", "qw",
                         "x_cmd", "y_cmd", "z_cmd"], cmd)
        stack = lambda ks: np.stack([np.asarray(raw[k], dtype=np.float64) for k in ks], axis=1)  # noqa: E731
        c = {"t_ns": raw["t_ns"], "q": stack(q), "tcp_pos": stack(["x", "y", "z"]),
             "tcp_quat": stack(["qx", "qy", "qz", "qw"])}
        c["q_cmd"] = stack([f"{k}_cmd" for k in q]) if "q1_cmd" in raw else c["q"]
        c["tcp_pos_cmd"] = stack(["x_cmd", "y_cmd", "z_cmd"]) if "x_cmd" in raw else c["tcp_pos"]
    return RobotBlock(c["t_ns"] + offset_ns, c["q"], c["q_cmd"], c["tcp_pos"], c["tcp_quat"], c["tcp_pos_cmd"])


def spindle_block(m: StateMap, offset_ns: int = 0, got: dict | None = None) -> SpindleBlock:
    """Every spindle state of the recording, times shifted by ``offset_ns`` (``got``: as for
    ``robot_block``)."""
    if m.reader == "rosbag":
        c = spindle_columns(m, got)
    else:
        c = _table(m, ["t", "n_meas", "n_cmd", "fault"], ("n_cmd", "fault"))
        c.setdefault("n_cmd", c["n_meas"])
        c.setdefault("fault", np.zeros(len(c["t_ns"]), bool))
    return SpindleBlock(c["t_ns"] + offset_ns, np.asarray(c["n_cmd"], dtype=np.float64),
                        np.asarray(c["n_meas"], dtype=np.float64), np.asarray(c["fault"], dtype=bool))
