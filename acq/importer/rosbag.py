"""ROS 2 bags (sqlite3 ``.db3`` and ``mcap`` storage) through ``rosbags``: ``sensor_msgs/JointState`` ->
robot joints, ``geometry_msgs/PoseStamped`` -> tool tip, ``std_msgs/Float64`` (or a declared type and
field) -> spindle speed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from schemas.errors import DataError

from .mapping import StateMap


def read_topics(path: Path, topics: dict[str, str], stamp: str,
                labels: dict[str, str] | None = None) -> dict[str, list[tuple[int, object]]]:
    """``key -> [(t_ns, message)]`` for each ``key: topic``; ``stamp`` "header" or "bag" (receive time).
    ``labels``: the mapping key to fix for each ``key``, for the error a missing topic gets."""
    try:
        reader = AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises its own error types per storage plugin
        raise DataError(f"{path}: not a readable ROS 2 bag ({exc})") from None
    try:
        have = {c.topic for c in reader.connections}
        for key, topic in topics.items():
            if topic not in have:
                label = (labels or {}).get(key, f"[topics] {key}")
                raise DataError(f"{path}: no topic {topic!r} (the bag has: {', '.join(sorted(have))}); "
                                f"fix {label} in the mapping")
        by_topic: dict[str, list[str]] = {}  # a topic named under several keys is read once for all of them
        for key, topic in topics.items():
            by_topic.setdefault(topic, []).append(key)
        out: dict[str, list] = {k: [] for k in topics}
        conns = [c for c in reader.connections if c.topic in by_topic]
        last: dict[int, tuple[bytes, object]] = {}  # per connection: its last message's bytes, decoded
        for conn, t_bag, raw in reader.messages(connections=conns):
            prev = last.get(conn.id)
            if prev is not None and prev[0] == raw:  # a repeated value (a constant command): decoded once
                msg = prev[1]
            else:
                msg = reader.deserialize(raw, conn.msgtype)
                last[conn.id] = (raw, msg)
            hdr = getattr(msg, "header", None)
            t = t_bag if stamp == "bag" or hdr is None else hdr.stamp.sec * 1_000_000_000 + hdr.stamp.nanosec
            for key in by_topic[conn.topic]:
                out[key].append((int(t), msg))
        return out
    finally:
        reader.close()


def read_state_topics(maps: dict[str, StateMap]) -> dict[str, dict[str, list[tuple[int, object]]]]:
    """``read_topics`` of each map (keyed by its mapping section, ``robot`` or ``spindle``), with one pass
    over each bag: both streams' topics usually come from the same bag, and deserialising its messages is
    what reading the robot's state costs."""
    passes: dict[tuple[str, str], dict[str, str]] = {}
    for sec, m in maps.items():
        topics = passes.setdefault((str(Path(m.file).resolve()), m.time.kind), {})
        topics.update({f"{sec}:{k}": t for k, t in m.topics.items()})
    got: dict[str, list] = {}
    for (file, kind), topics in passes.items():
        labels = {key: "[{}.topics] {}".format(*key.split(":", 1)) for key in topics}
        got.update(read_topics(Path(file), topics, kind, labels))
    return {sec: {k: got[f"{sec}:{k}"] for k in m.topics} for sec, m in maps.items()}


def _times(rows: list, what: str) -> np.ndarray:
    t = np.array([r[0] for r in rows], dtype=np.int64)
    if len(t) == 0:
        raise DataError(f"{what}: no messages")
    d = np.diff(t)
    if len(d) and d.min() <= 0:
        k = int(np.argmin(d))
        raise DataError(f"{what}: timestamps not increasing at message {k + 1}")
    return t


def nearest(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rows of ``values`` (at ``t_src``, sorted) nearest in time to each ``t``."""
    i = np.clip(np.searchsorted(t_src, t), 1, max(1, len(t_src) - 1))
    left = np.clip(i - 1, 0, len(t_src) - 1)
    right = np.clip(i, 0, len(t_src) - 1)
    pick = np.where(np.abs(t - t_src[left]) <= np.abs(t_src[right] - t), left, right)
    return values[pick]


def robot_columns(m: StateMap, got: dict | None = None) -> dict[str, np.ndarray]:
    """Robot state at the measured joint states' times: q, q_cmd, tcp_pos, tcp_quat, tcp_pos_cmd.
    ``got``: the messages of ``m.topics`` if already read (``read_state_topics``)."""
    got = read_topics(m.file, m.topics, m.time.kind) if got is None else got
    t = _times(got["joints"], f"{m.file}: {m.topics['joints']}")
    q = np.array([r[1].position for r in got["joints"]], dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 7:
        raise DataError(f"{m.file}: {m.topics['joints']}: joint states have {q.shape[-1]} positions, expected 7")
    cols = {"t_ns": t, "q": q, "q_cmd": q}
    if "joints_cmd" in got:
        tc = _times(got["joints_cmd"], f"{m.file}: {m.topics['joints_cmd']}")
        cols["q_cmd"] = nearest(tc, np.array([r[1].position for r in got["joints_cmd"]], dtype=np.float64), t)
    if "pose" not in got:
        raise DataError(f"{m.file}: the mapping names no pose topic; set [robot.topics] pose")
    for key, pos, quat in (("pose", "tcp_pos", "tcp_quat"), ("pose_cmd", "tcp_pos_cmd", None)):
        if key not in got:
            continue
        tp = _times(got[key], f"{m.file}: {m.topics[key]}")
        poses = np.array([_pose(r[1]) for r in got[key]], dtype=np.float64)
        at = nearest(tp, poses, t)
        cols[pos] = at[:, :3]
        if quat:
            cols[quat] = at[:, 3:]
    cols.setdefault("tcp_pos_cmd", cols["tcp_pos"])
    return cols


def _pose(msg) -> tuple[float, ...]:
    p, o = msg.pose.position, msg.pose.orientation
    return (p.x, p.y, p.z, o.x, o.y, o.z, o.w)


def spindle_columns(m: StateMap, got: dict | None = None) -> dict[str, np.ndarray]:
    """Spindle state at the measured speed's times: n_meas, n_cmd [rpm] (n_cmd = n_meas without a topic).
    ``got``: as for ``robot_columns``."""
    got = read_topics(m.file, m.topics, m.time.kind) if got is None else got
    t = _times(got["n_meas"], f"{m.file}: {m.topics['n_meas']}")
    meas = np.array([_field(r[1], m.msg_field, m) for r in got["n_meas"]], dtype=np.float64)
    cmd = meas
    if "n_cmd" in got:
        tc = _times(got["n_cmd"], f"{m.file}: {m.topics['n_cmd']}")
        cmd = nearest(tc, np.array([_field(r[1], m.msg_field, m) for r in got["n_cmd"]], dtype=np.float64), t)
    return {"t_ns": t, "n_meas": meas, "n_cmd": cmd, "fault": np.zeros(len(t), bool)}


def _field(msg, path: str, m: StateMap) -> float:
    value = msg
    for part in path.split("."):
        if not hasattr(value, part):
            raise DataError(f"{m.file}: message {type(msg).__name__} has no field {path!r}; set [spindle] field")
        value = getattr(value, part)
    return float(value)
