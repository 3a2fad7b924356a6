"""The twin robot on DDS: a second participant that publishes joint states of a joint-position-tracking
robot (first-order lag) and follows the commands it receives (tests of ``acq.devices.robot_dds``)."""

from __future__ import annotations

import threading
import time

import numpy as np

from twin.kinematics import Q_SEED

from ..robot_dds import COMMAND_TYPES, JOINT_NAMES, Header, JointState, Time, _Node


class TwinRobotNode:
    """The twin robot on DDS: publishes ``JointState`` at ``rate_hz`` with joint positions that track the
    last received command with a first-order lag ``lag_s``; stops by itself after ``lifetime_s``."""

    def __init__(self, *, domain_id: int, interface: str = "127.0.0.1", rate_hz: float = 100.0, lag_s: float = 0.03,
                 joint_states_topic: str = "/lbr/joint_states", command_topic: str = "/lbr/command/joint_position",
                 command_type: str = "lbr_joint_position", lifetime_s: float = 20.0, q0: np.ndarray | None = None):
        self.node = _Node(domain_id, interface)
        from cyclonedds.core import Policy, Qos

        self.writer = self.node.writer(joint_states_topic, JointState,
                                       Qos(Policy.Reliability.Reliable(max_blocking_time=0),
                                           Policy.History.KeepLast(10)))
        self.command_type = command_type
        self.cmd_reader = self.node.reader(command_topic, COMMAND_TYPES[command_type])
        self.rate_hz, self.lag_s, self.lifetime_s = float(rate_hz), float(lag_s), float(lifetime_s)
        self.q = np.array(Q_SEED if q0 is None else q0, dtype=float)
        self.q_cmd = self.q.copy()
        self.commands: list[np.ndarray] = []
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="twin robot", daemon=True)

    def start(self) -> "TwinRobotNode":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _run(self) -> None:
        dt = 1.0 / self.rate_hz
        t_end = time.monotonic() + self.lifetime_s  # the twin robot's own controller clock
        t_next = time.monotonic()
        while not self._stop.is_set() and time.monotonic() < t_end:
            for msg in self.cmd_reader.take(N=32):
                vals = msg.joint_position if self.command_type == "lbr_joint_position" else msg.data
                if len(vals) == 7:
                    self.q_cmd = np.asarray(vals, dtype=float)
                    self.commands.append(self.q_cmd.copy())
            self.q += (self.q_cmd - self.q) * (1.0 - np.exp(-dt / self.lag_s))
            ns = time.time_ns()
            self.writer.write(JointState(Header(Time(ns // 10**9, ns % 10**9), "lbr_link_0"), list(JOINT_NAMES),
                                         self.q.tolist(), [0.0] * 7, [0.0] * 7))
            self.published += 1
            t_next += dt
            self._stop.wait(max(0.0, t_next - time.monotonic()))

    def __enter__(self) -> "TwinRobotNode":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
