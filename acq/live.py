"""The live view: a Foxglove WebSocket server (foxglove-sdk) that shows a run while it records.

``acq record``, ``runtime run`` and ``runtime eval`` take ``--live [HOST:]PORT``. The session pipeline
(:class:`acq.session.SessionRun`) hands the view what it routed and every event it logged; the view
decimates on the loop thread (a few comparisons per call) and keeps what passes; in the loop's slack
after its ticks (``SessionRun.pump`` -> :meth:`LiveView.slack`) that goes onto a bounded queue, and a
publisher thread drains the queue, encodes and logs to the server, so the publisher is woken outside the
ticks. When the queue is full the item is dropped and counted (:attr:`LiveView.drops`); the SDK itself
drops the oldest messages of a client that reads too slowly, so neither a slow nor a vanished client can
block the loop.

Topics (``docs/live.md``): those the MCAP file has carry the same name, schema and bytes
(``/thermal/raw``, ``/robot/joint_states``, ``/robot/tcp_pose``, ``/events``); the live view adds
``/live/force`` (tared force at 200 Hz, block means), ``/live/f_rms`` (F_rms of 0.1 s windows every
0.05 s), ``/runtime/belief`` and ``/runtime/action`` (JSON, from the session's ``belief``, ``filter`` and
``action`` events), ``/tf`` (the tool tip as ``foxglove.FrameTransforms``) and ``/live/path`` (planned and
executed path as ``foxglove.SceneUpdate`` lines).

Lifecycle::

    view = open_live(parse_live("8765"))   # binds now: a busy port is a UsageError, before any device moves
    with view:
        session = SessionRun(..., live=view)   # SessionRun.open attaches, finish detaches
        ...
"""

from __future__ import annotations

import ipaddress
import json
import os
import queue
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import click
import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from mcap_protobuf.schema import build_file_descriptor_set

from schemas import topics as T
from schemas.errors import UsageError
from schemas.rig import DT_MAX_C, F_MAX_N

from .realtime import time_share
from .writer import ir_message, joints_message, log_message, pose_message

DEFAULT_HOST = "127.0.0.1"
FORCE_HZ = 200.0  # display rate of the raw force
IR_HZ = 5.0
ROBOT_HZ = 50.0
PATH_HZ = 1.0  # how often the executed path is re-sent
PATH_POINT_HZ, PATH_POINTS, PLAN_POINTS = 10.0, 600, 400  # the path's points: rate, most kept, most planned
SLACK_WAIT_S = 0.005  # at most this long in the loop's slack for the publisher (LiveView.slack)
VIEW_NICE = 10  # the server's threads yield the CPU to the loop (Linux); never a thread that takes the GIL
WINDOW_S, HOP_S = 0.1, 0.05  # F_rms windows, as the features take them (features.FeatureSpec)
TOPIC_FORCE, TOPIC_F_RMS = "/live/force", "/live/f_rms"
TOPIC_BELIEF, TOPIC_ACTION = "/runtime/belief", "/runtime/action"
TOPIC_TF, TOPIC_PATH = "/tf", "/live/path"
TIP_FRAME, BASE_FRAME = "tool_tip", "iiwa_link_0"
PROTO_TOPICS = {T.TOPIC_IR: RawImage, T.TOPIC_JOINTS: JointStates, T.TOPIC_TCP: PoseInFrame, T.TOPIC_EVENTS: Log,
                TOPIC_TF: FrameTransforms, TOPIC_PATH: SceneUpdate}
_NUM = {"type": ["number", "null"]}
_ACTION = {"type": "object", "properties": {"v_f": _NUM, "n": _NUM, "a_p": _NUM}}
JSON_TOPICS = {
    TOPIC_FORCE: {"fx": _NUM, "fy": _NUM, "fz": _NUM, "f": _NUM, "f_max": _NUM},
    TOPIC_F_RMS: {"f_rms": _NUM, "f_max": _NUM},
    TOPIC_BELIEF: {"dT_hat": _NUM, "dT_hi": _NUM, "dT_bound": _NUM, "dT_groove": _NUM, "dT_safe": _NUM, "dT_max": _NUM,
                   "f_rms": _NUM, "s_ent": _NUM, "ood": _NUM, "ir_bias": _NUM,
                   "p": {"type": "array", "items": {"type": "number"}}},
    TOPIC_ACTION: {"policy": _ACTION, "sent": _ACTION, "source": {"type": "string"}},
}


@dataclass(frozen=True)
class LiveAddress:
    """Where the live view listens: ``host`` and ``port`` (0: any free port)."""

    host: str
    port: int


def is_local(host: str) -> bool:
    """True for ``localhost`` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def parse_live(text: str, allow_remote: bool = False) -> LiveAddress:
    """``[HOST:]PORT`` -> :class:`LiveAddress` (host 127.0.0.1 by default).

    Raises ``UsageError`` for a malformed value or, without ``allow_remote``, a host that is not local.

    >>> parse_live("8765"), parse_live("localhost:9000").host
    (LiveAddress(host='127.0.0.1', port=8765), 'localhost')
    """
    host, _, port = text.rpartition(":")
    host = host or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise UsageError(f"--live {text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= number <= 65535:
        raise UsageError(f"--live {text!r}: port {number} is outside 0..65535")
    if not allow_remote and not is_local(host):
        raise UsageError(f"--live {text!r}: host {host} is not local; add --live-allow-remote to serve it "
                         "to the network")
    return LiveAddress(host.strip("[]"), number)


def open_live(address: LiveAddress | None, name: str = "rl-macro", queue_items: int = 512) -> "LiveView | None":
    """Start the live view at ``address`` (None: no live view, returns None). The port is bound here, so a
    port in use is a ``UsageError`` before any device starts."""
    if address is None:
        return None
    return LiveView(address, name=name, queue_items=queue_items).start()


@contextmanager
def live_view(address: LiveAddress | None) -> Iterator["LiveView | None"]:
    """:func:`open_live` as a context manager: the view (or None) for the block, closed after it."""
    view = open_live(address)
    try:
        yield view
    finally:
        if view is not None:
            view.close()


def live_options(command: Callable) -> Callable:
    """The ``--live [HOST:]PORT`` and ``--live-allow-remote`` options of every command that runs a session."""
    command = click.option("--live-allow-remote", is_flag=True,
                           help="Allow --live on a host that is not local (the view is unauthenticated).")(command)
    return click.option("--live", default=None, metavar="[HOST:]PORT",
                        help="Serve a live Foxglove view of the run (WebSocket; host 127.0.0.1 by default; "
                             "docs/live.md).")(command)


def _thread_ids() -> set[int]:
    """This process's threads (Linux ``/proc``; empty elsewhere)."""
    try:
        return {int(t) for t in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def _schema(msg_type) -> Any:
    import foxglove

    return foxglove.Schema(name=msg_type.DESCRIPTOR.full_name, encoding="protobuf",
                           data=build_file_descriptor_set(msg_type).SerializeToString())


class _Decimator:
    """Keeps a stream's items at most ``hz`` per second of session time."""

    def __init__(self, hz: float) -> None:
        self.period_ns = int(round(1e9 / hz))
        self.next_ns: int | None = None

    def due(self, t_ns: int) -> bool:
        if self.next_ns is not None and t_ns < self.next_ns:
            return False
        self.next_ns = t_ns + self.period_ns
        return True


class _ForceStream:
    """Tared force [N] -> 200 Hz block means and F_rms of 0.1 s windows every 0.05 s (publisher thread)."""

    def __init__(self, fs_hz: float, t_first_ns: int) -> None:
        self.fs, self.t_first_ns = float(fs_hz), int(t_first_ns)
        self.step = max(1, int(round(fs_hz / FORCE_HZ)))
        self.hop = max(1, int(round(fs_hz * HOP_S)))
        self.rest = np.zeros((0, 3))
        self.hop_sum, self.hop_n, self.prev_sum, self.prev_n, self.next_hop = 0.0, 0, 0.0, 0, self.hop

    def add(self, first_index: int, force: np.ndarray) -> tuple[list[tuple[int, dict]], list[tuple[int, dict]]]:
        """Feed one block; returns the ``/live/force`` and ``/live/f_rms`` messages it completes."""
        f = np.vstack([self.rest, force[:, :3]]) if len(self.rest) else force[:, :3]
        start = first_index - len(self.rest)
        n = (len(f) // self.step) * self.step
        means = f[:n].reshape(-1, self.step, 3).mean(axis=1) if n else np.zeros((0, 3))
        out = []
        for k, m in enumerate(means):
            i_last = start + (k + 1) * self.step - 1
            fx, fy, fz = (float(v) for v in m)
            out.append((self._t(i_last), {"fx": fx, "fy": fy, "fz": fz, "f": float(np.sqrt(fx * fx + fy * fy + fz * fz)),
                                          "f_max": F_MAX_N}))
        self.rest = f[n:]
        return out, self._rms(first_index, np.einsum("ij,ij->i", force[:, :3], force[:, :3]))

    def _rms(self, first_index: int, sq: np.ndarray) -> list[tuple[int, dict]]:
        out, i = [], 0
        while i < len(sq):
            take = min(len(sq) - i, self.next_hop - (first_index + i))
            if take <= 0:
                take = len(sq) - i
            self.hop_sum += float(sq[i:i + take].sum())
            self.hop_n += take
            i += take
            if first_index + i >= self.next_hop:
                n = self.hop_n + self.prev_n
                out.append((self._t(self.next_hop - 1),
                            {"f_rms": float(np.sqrt((self.hop_sum + self.prev_sum) / n)), "f_max": F_MAX_N}))
                self.prev_sum, self.prev_n, self.hop_sum, self.hop_n = self.hop_sum, self.hop_n, 0.0, 0
                self.next_hop += self.hop
        return out

    def _t(self, index: int) -> int:
        return self.t_first_ns + round(index * 1e9 / self.fs)


def _action(values) -> dict:
    v_f, n, a_p = (float(x) for x in values)
    return {"v_f": v_f, "n": n, "a_p": a_p}


class LiveView:
    """The live Foxglove server of one process (module docstring). Open it with :func:`open_live`.

    Parameters
    ----------
    address : LiveAddress
        Host and port to listen on.
    queue_items : int
        Size of the queue between the loop and the publisher thread; a full queue drops (counted).
    """

    def __init__(self, address: LiveAddress, *, name: str = "rl-macro", queue_items: int = 512) -> None:
        self.address, self.name = address, name
        self._queue: queue.Queue = queue.Queue(maxsize=queue_items)
        self._pending: list[tuple] = []  # kept on the loop thread until its slack (flush)
        self._idle = threading.Event()  # the publisher found the queue empty
        self.drops = 0  # items refused by the full queue, over the view's life
        self.published = 0
        self._server = None
        self._thread: threading.Thread | None = None
        self._session = None
        self._ir, self._robot = _Decimator(IR_HZ), _Decimator(ROBOT_HZ)
        self._drops_at_attach = 0

    # ---- lifecycle (caller's thread) -------------------------------------------------------------
    def start(self) -> "LiveView":
        import foxglove

        self._context = foxglove.Context()  # our own context: nothing is logged to the SDK's global one
        before = _thread_ids()
        try:
            self._server = foxglove.start_server(name=self.name, host=self.address.host, port=self.address.port,
                                                 context=self._context)
        except RuntimeError as exc:
            raise UsageError(f"--live {self.address.host}:{self.address.port}: cannot serve there: "
                             f"{str(exc).removeprefix('FoxgloveError: ')}") from None
        # the server's threads yield the CPU to the loop (the publisher holds the GIL: not it), and leave a
        # real-time policy they inherited (acq.realtime) to the threads that take the interpreter's lock
        time_share(_thread_ids() - before, VIEW_NICE)
        self._channels = {t: foxglove.Channel(t, schema=_schema(m), message_encoding="protobuf", context=self._context)
                          for t, m in PROTO_TOPICS.items()}
        self._channels.update({t: foxglove.Channel(t, schema={"type": "object", "properties": p}, context=self._context)
                               for t, p in JSON_TOPICS.items()})
        self._thread = threading.Thread(target=self._run, name="live-publisher", daemon=True)
        self._thread.start()
        return self

    @property
    def port(self) -> int:
        """The port the server listens on (the chosen one when the address asked for 0)."""
        return self._server.port

    def wait_published(self, timeout_s: float = 5.0) -> bool:
        """Wait (at most ``timeout_s``) until the publisher thread has taken everything queued."""
        t_end = time.monotonic() + timeout_s
        while not self._queue.empty() and time.monotonic() < t_end:
            time.sleep(0.01)
        return self._queue.empty()

    def close(self) -> None:
        """Stop the publisher thread and the server (what is still queued is published first)."""
        self.flush()
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- from the session (loop thread): decimate, enqueue, never block ------------------------
    def attach(self, layout, fs_hz: float, t_first_ns: int) -> None:
        """A session starts: its DAQ layout (force columns, scales), rate and first sample time."""
        self._ir, self._robot = _Decimator(IR_HZ), _Decimator(ROBOT_HZ)
        self._drops_at_attach = self.drops
        self._offer(("attach", layout, float(fs_hz), int(t_first_ns)))

    def detach(self) -> int:
        """The session ends: what it left is queued; returns the drops since :meth:`attach`."""
        self.flush()
        return self.drops - self._drops_at_attach

    def delivered(self, got, tare_offsets: np.ndarray | None) -> None:
        """What one routing delivered (``acq.session.Delivered``): force blocks, frames, robot states."""
        for _, blk in got.daq:
            if len(blk.codes):
                self._offer(("force", blk.first_index, blk.codes, tare_offsets))
        for fr in got.frames:
            if self._ir.due(fr.t_ns):
                self._offer(("ir", fr))
        for rb in got.robot:
            for i, t in enumerate(rb.t_ns.tolist()):
                if self._robot.due(t):
                    self._offer(("robot", t, rb.q[i], rb.tcp_pos[i], rb.tcp_quat[i]))

    def event(self, t_ns: int, kind: str, detail: dict | None, level: str) -> None:
        """One session event (``/events``; belief, filter and action events also feed their JSON topics)."""
        self._offer(("event", int(t_ns), kind, level, detail or {}))

    def plan(self, t_ns: int, pos_m: np.ndarray) -> None:
        """The planned path [m] in the robot base frame (a runtime re-plan)."""
        self._offer(("plan", int(t_ns), np.asarray(pos_m, dtype=float)))

    def slack(self, wait_s: float = SLACK_WAIT_S) -> None:
        """The loop's slack after its ticks (``SessionRun.pump``): queue what the ticks left and let the
        publisher thread work now, waiting at most ``wait_s`` for it to empty the queue, so that it does
        its work here and not beside the next tick. Publishing never waits on a client, so neither does
        this; with nothing pending it returns at once."""
        if not self._pending:
            return
        self._idle.clear()
        self.flush()
        self._idle.wait(wait_s)

    def flush(self) -> None:
        """Queue what is pending, without blocking; each item the full queue refuses is a drop."""
        for item in self._pending:
            try:
                self._queue.put_nowait(item)
            except queue.Full:
                self.drops += 1
        self._pending.clear()

    def _offer(self, item: tuple) -> None:
        if len(self._pending) >= self._queue.maxsize:
            self.drops += 1
        else:
            self._pending.append(item)

    # ---- the publisher thread ------------------------------------------------------------------
    def _run(self) -> None:
        state = _PublisherState()
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                for topic, t_ns, msg in getattr(state, f"on_{item[0]}")(*item[1:]):
                    ch = self._channels[topic]
                    ch.log(msg if isinstance(msg, dict) else msg.SerializeToString(), log_time=t_ns)
                    self.published += 1
            except Exception:  # noqa: BLE001 - the view must never take the run down; the item is lost
                self.drops += 1
            if self._queue.empty():
                self._idle.set()
            time.sleep(0)  # one item at a time: the loop thread never waits long for the interpreter


class _PublisherState:
    """What the publisher thread keeps between items: the force streams, the path, the last policy action."""

    def __init__(self) -> None:
        self.force: _ForceStream | None = None
        self.layout = None
        self.path: list[Point3] = []
        self.path_point = _Decimator(PATH_POINT_HZ)
        self.plan_m: list[Point3] = []
        self.path_due = _Decimator(PATH_HZ)
        self.policy: dict[int, list] = {}
        self.safety_seen: set = set()

    def on_attach(self, layout, fs_hz: float, t_first_ns: int) -> list:
        self.__init__()
        self.layout, self.force = layout, _ForceStream(fs_hz, t_first_ns)
        return []

    def on_force(self, first_index: int, codes: np.ndarray, offsets) -> list:
        lay = self.layout
        force = codes[:, lay.force_idx] * lay.scale[lay.force_idx]
        if offsets is not None:
            force = force - offsets
        means, rms = self.force.add(first_index, force)
        return [(TOPIC_FORCE, t, m) for t, m in means] + [(TOPIC_F_RMS, t, m) for t, m in rms]

    def on_ir(self, fr) -> list:
        return [(T.TOPIC_IR, fr.t_ns, ir_message(fr))]

    def on_robot(self, t_ns: int, q, pos, quat) -> list:
        x, y, z = (float(v) for v in pos)
        qx, qy, qz, qw = (float(v) for v in quat)
        tf = FrameTransforms(transforms=[FrameTransform(
            timestamp=T.stamp(t_ns), parent_frame_id=BASE_FRAME, child_frame_id=TIP_FRAME,
            translation=Vector3(x=x, y=y, z=z), rotation=Quaternion(x=qx, y=qy, z=qz, w=qw))])
        out = [(T.TOPIC_JOINTS, t_ns, joints_message(t_ns, q)), (T.TOPIC_TCP, t_ns, pose_message(t_ns, pos, quat)),
               (TOPIC_TF, t_ns, tf)]
        if self.path_point.due(t_ns):
            self.path.append(Point3(x=x, y=y, z=z))
            del self.path[:-PATH_POINTS]
        if self.path_due.due(t_ns):
            out.append((TOPIC_PATH, t_ns, self._scene(t_ns)))
        return out

    def on_plan(self, t_ns: int, pos_m: np.ndarray) -> list:
        pts = pos_m[:: max(1, -(-len(pos_m) // PLAN_POINTS))]
        self.plan_m = [Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in pts]
        return [(TOPIC_PATH, t_ns, self._scene(t_ns))]

    def _scene(self, t_ns: int) -> SceneUpdate:
        entity = SceneEntity(timestamp=T.stamp(t_ns), frame_id=BASE_FRAME, id="path")
        for pts, color in ((self.plan_m, Color(r=0.2, g=0.5, b=1.0, a=0.8)),
                           (self.path, Color(r=1.0, g=0.4, b=0.1, a=1.0))):
            if len(pts) > 1:
                entity.lines.append(LinePrimitive(type=LinePrimitive.LINE_STRIP, thickness=2.0, scale_invariant=True,
                                                  points=pts, color=color))
        return SceneUpdate(entities=[entity])

    def on_event(self, t_ns: int, kind: str, level: str, detail: dict) -> list:
        text = json.dumps(detail, sort_keys=True)
        if kind == "safety":  # the runtime shows them as they happen and logs them again at the trial's end
            if (t_ns, text) in self.safety_seen:
                return []
            self.safety_seen.add((t_ns, text))
        out = [(T.TOPIC_EVENTS, t_ns, log_message(t_ns, kind, level, text))]
        if kind == "belief":
            out.append((TOPIC_BELIEF, t_ns, {**{k: detail.get(k) for k in JSON_TOPICS[TOPIC_BELIEF]},
                                             "dT_max": DT_MAX_C}))
        elif kind == "filter" and not detail.get("reflex"):
            self.policy = {t_ns: detail.get("policy")}
        elif kind == "action" and {"v_f", "n", "a_p"} <= set(detail):
            sent = _action((detail["v_f"], detail["n"], detail["a_p"]))
            policy = self.policy.get(t_ns)
            out.append((TOPIC_ACTION, t_ns, {"policy": sent if policy is None else _action(policy), "sent": sent,
                                             "source": str(detail.get("source", ""))}))
        return out
