"""KUKA LBR through ROS 2 topics spoken directly over DDS (``cyclonedds``), without a ROS install.

ROS 2 maps a topic ``/lbr/joint_states`` to the DDS topic ``rt/lbr/joint_states`` and a message
``sensor_msgs/msg/JointState`` to the DDS type ``sensor_msgs::msg::dds_::JointState_``; the types below
are those IDL structs, so the bytes on the wire are what ``rclcpp`` sends and expects. Defaults follow
lbr_fri_ros2_stack: joint states on ``/lbr/joint_states`` and joint position commands on
``/lbr/command/joint_position`` (``lbr_fri_idl/msg/LBRJointPositionCommand``, seven doubles); the
alternative ``float64_multiarray`` publishes ``std_msgs/msg/Float64MultiArray`` as a ros2_control
forward position controller takes.

A state older than ``stale_s`` is an error the caller sees: ``read()`` and ``latest_q()`` raise
``DeviceError`` (with an event), so a recording or a closed loop never runs on a frozen robot.

The twin behind this protocol (a second participant publishing joint states) is
``acq.devices.twins.robot_node.TwinRobotNode``; this module never imports it.
"""


import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, sequence, uint32

from twin.kinematics import fk, rot_to_quat

from ..clock import Clock
from .base import DeviceError, RobotBlock, RobotState


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[float64] = field(default_factory=list)


@dataclass
class LBRJointPositionCommand(IdlStruct, typename="lbr_fri_idl::msg::dds_::LBRJointPositionCommand_"):
    joint_position: array[float64, 7] = field(default_factory=lambda: [0.0] * 7)


COMMAND_TYPES = {"lbr_joint_position": LBRJointPositionCommand, "float64_multiarray": Float64MultiArray}
JOINT_NAMES = tuple(f"A{i}" for i in range(1, 8))


def dds_topic(ros_topic: str) -> str:
    """ROS 2 topic name -> DDS topic name (``/lbr/joint_states`` -> ``rt/lbr/joint_states``)."""
    if not ros_topic.startswith("/") or "//" in ros_topic:
        raise ValueError(f"a ROS 2 topic must be absolute, got {ros_topic!r}")
    return "rt" + ros_topic


def loopback_config(interface: str = "127.0.0.1") -> str:
    """A Cyclone DDS configuration that keeps all traffic on ``interface`` (no multicast)."""
    return ("<CycloneDDS><Domain><General><Interfaces>"
            f"<NetworkInterface address=\"{interface}\"/></Interfaces><AllowMulticast>false</AllowMulticast>"
            "</General><Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30"
            f"</MaxAutoParticipantIndex><Peers><Peer address=\"{interface}\"/></Peers></Discovery>"
            "</Domain></CycloneDDS>")


_DOMAINS: dict = {}


class _Node:
    """A participant on ``domain_id`` restricted to ``interface``, with ROS 2 style QoS."""

    def __init__(self, domain_id: int, interface: str):
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import Domain, DomainParticipant

        if domain_id not in _DOMAINS:  # one configured domain per process and id
            _DOMAINS[domain_id] = Domain(domain_id, loopback_config(interface))
        self.participant = DomainParticipant(domain_id)
        self.qos_state = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(50))
        self.qos_cmd = Qos(Policy.Reliability.Reliable(max_blocking_time=0), Policy.History.KeepLast(10))

    def reader(self, ros_topic: str, cls):
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        return DataReader(self.participant, Topic(self.participant, dds_topic(ros_topic), cls), qos=self.qos_state)

    def writer(self, ros_topic: str, cls, qos=None):
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        return DataWriter(self.participant, Topic(self.participant, dds_topic(ros_topic), cls),
                          qos=qos or self.qos_cmd)


class DdsRobot(RobotState):
    """Joint states in, joint position commands out, over ROS 2's DDS (see the module docstring)."""

    def __init__(self, *, domain_id: int = 0, interface: str = "127.0.0.1",
                 joint_states_topic: str = "/lbr/joint_states", command_topic: str = "/lbr/command/joint_position",
                 command_type: str = "lbr_joint_position", rate_hz: float = 100.0, stale_s: float = 0.1,
                 model: str = "KUKA LBR iiwa 14 R820", connect_timeout_s: float = 3.0):
        super().__init__()
        if command_type not in COMMAND_TYPES:
            raise ValueError(f"command_type must be one of {', '.join(COMMAND_TYPES)}, got {command_type!r}")
        if not stale_s > 0:
            raise ValueError(f"stale_s must be positive, got {stale_s}")
        dds_topic(joint_states_topic), dds_topic(command_topic)
        self.domain_id, self.interface, self.model = int(domain_id), interface, model
        self.topics = {"joint_states": joint_states_topic, "command": command_topic}
        self.command_type, self.rate_hz, self.stale_s = command_type, float(rate_hz), float(stale_s)
        self.connect_timeout_s = float(connect_timeout_s)
        self._lock = threading.Lock()
        self._rx: list[tuple[int, np.ndarray]] = []
        self._q_last: np.ndarray | None = None
        self._t_last: int | None = None
        self._q_cmd: np.ndarray | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._node = None
        self._stale_reported = False

    @classmethod
    def from_rig_section(cls, s: dict[str, Any]) -> "DdsRobot":
        return cls(domain_id=s["domain_id"], interface=s["interface"], joint_states_topic=s["joint_states_topic"],
                   command_topic=s["command_topic"], command_type=s["command_type"], rate_hz=s["rate_hz"],
                   stale_s=s["stale_s"], model=s["model"], connect_timeout_s=s["connect_timeout_s"])

    def _where(self) -> str:
        return f"robot on DDS domain {self.domain_id} ({self.topics['joint_states']})"

    def describe(self) -> dict[str, Any]:
        return {"backend": "dds", "model": self.model, "domain_id": self.domain_id, "rate_hz": self.rate_hz,
                "topics": dict(self.topics), "command_type": self.command_type, "stale_s": self.stale_s,
                "urdf": "data/robots/iiwa14.urdf"}

    def connect(self) -> None:
        self._node = _Node(self.domain_id, self.interface)
        self._reader = self._node.reader(self.topics["joint_states"], JointState)
        self._writer = self._node.writer(self.topics["command"], COMMAND_TYPES[self.command_type])
        self._got_first = threading.Event()
        self._thread = threading.Thread(target=self._run, name="robot dds", daemon=True)
        self._thread.start()
        if not self._got_first.wait(self.connect_timeout_s):
            self.close()
            raise DeviceError(f"{self._where()}: robot.joint_states_topic: no joint state within "
                              f"{self.connect_timeout_s:g} s")

    def start(self, clock: Clock) -> None:
        mono = time.monotonic_ns()
        super().start(clock)
        with self._lock:
            self._rx.clear()  # states before the session started are not part of it
            if self._t_last is not None:  # re-base the last arrival from the monotonic clock to the session's
                self._t_last = clock.now_ns() - (mono - self._t_last)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None
        self._node = None

    def _now(self) -> int:
        clock = getattr(self, "clock", None)
        return clock.now_ns() if clock is not None else time.monotonic_ns()  # before start: for staleness only

    def _run(self) -> None:
        from cyclonedds.util import duration

        while not self._stop.is_set():
            for msg in self._reader.take_iter(timeout=duration(milliseconds=20)):
                if self._stop.is_set():
                    return
                # a publisher that leaves arrives as an InvalidSample (no data): the staleness check reports it
                if len(getattr(msg, "position", ())) < 7:
                    continue
                q = np.asarray(msg.position[:7], dtype=float)
                t = self._now()
                with self._lock:
                    self._rx.append((t, q))
                    self._q_last, self._t_last = q, t
                self._got_first.set()

    def _check_fresh(self) -> None:
        now = self._now()
        with self._lock:
            t_last = self._t_last
        if t_last is None or now - t_last > self.stale_s * 1e9:
            age = "never" if t_last is None else f"{(now - t_last) / 1e9:.3f} s ago"
            msg = (f"{self._where()}: joint state is stale (last message {age}; robot.stale_s = "
                   f"{self.stale_s:g} s)")
            if not self._stale_reported:
                self.counters.events.append(("device_lost", "error", {"stream": "robot", "message": msg}))
                self._stale_reported = True
            raise DeviceError(msg)
        self._stale_reported = False

    def read(self) -> list[RobotBlock]:
        with self._lock:
            rx, self._rx = self._rx, []
        if not rx:
            self._check_fresh()
            return []
        t = np.array([r[0] for r in rx], np.int64)
        q = np.stack([r[1] for r in rx])
        q_cmd = np.tile(self._q_cmd if self._q_cmd is not None else q[-1], (len(q), 1))
        pos, rot = fk(q)
        pos_cmd, _ = fk(q_cmd)
        return [RobotBlock(t, q, q_cmd, pos, rot_to_quat(rot), pos_cmd)]

    def latest_q(self) -> np.ndarray:
        self._check_fresh()
        with self._lock:
            return self._q_last.copy()

    def command_joints(self, q_rad: np.ndarray) -> None:
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q_rad must be 7 finite joint angles [rad], got {q!r}")
        if self._node is None:
            raise DeviceError(f"{self._where()}: command before connect()")
        if self.command_type == "lbr_joint_position":
            msg = LBRJointPositionCommand(joint_position=[float(v) for v in q])
        else:
            msg = Float64MultiArray(MultiArrayLayout([MultiArrayDimension("joints", 7, 7)], 0), [float(v) for v in q])
        self._writer.write(msg)
        self._q_cmd = q
