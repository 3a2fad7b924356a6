"""MCAP topics of a session (format version 1) and the project's own protobuf messages.

Foxglove's well-known schemas are used where one fits, so a session opens in Foxglove as it is:
IR as ``foxglove.RawImage`` (mono16), audio as ``foxglove.RawAudio`` (pcm-s16), joint states as
``foxglove.JointStates``, tool poses as ``foxglove.PoseInFrame``, events as ``foxglove.Log``.
The multichannel force block, the spindle state and the twin's truth have no Foxglove schema; they use
the messages below, built from a descriptor at import (no generated code to keep in step).
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2

TOPIC_FORCE = "/daq/force"
TOPIC_AUDIO = "/daq/audio"
TOPIC_IR = "/thermal/raw"
TOPIC_JOINTS = "/robot/joint_states"
TOPIC_JOINTS_CMD = "/robot/joint_commands"
TOPIC_TCP = "/robot/tcp_pose"
TOPIC_TCP_CMD = "/robot/tcp_pose_cmd"
TOPIC_SPINDLE = "/spindle/state"
TOPIC_EVENTS = "/events"
TOPIC_TRUTH = "/twin/truth"
TOPIC_TRUTH_IR = "/twin/ir_truth"

SCHEMA_NAMES: dict[str, str] = {
    TOPIC_FORCE: "rlmacro.AnalogBlock",
    TOPIC_AUDIO: "foxglove.RawAudio",
    TOPIC_IR: "foxglove.RawImage",
    TOPIC_JOINTS: "foxglove.JointStates",
    TOPIC_JOINTS_CMD: "foxglove.JointStates",
    TOPIC_TCP: "foxglove.PoseInFrame",
    TOPIC_TCP_CMD: "foxglove.PoseInFrame",
    TOPIC_SPINDLE: "rlmacro.SpindleState",
    TOPIC_EVENTS: "foxglove.Log",
    TOPIC_TRUTH: "rlmacro.TwinTruth",
    TOPIC_TRUTH_IR: "rlmacro.TwinFrameTruth",
}

_T = descriptor_pb2.FieldDescriptorProto


def _build_pool() -> descriptor_pool.DescriptorPool:
    pool = descriptor_pool.Default()  # shares google.protobuf.Timestamp with timestamp_pb2
    f = descriptor_pb2.FileDescriptorProto(
        name="rlmacro/session_v1.proto", package="rlmacro", syntax="proto3",
        dependency=["google/protobuf/timestamp.proto"],
    )

    def msg(name, fields):
        m = f.message_type.add(name=name)
        for number, (fname, ftype, label, type_name) in enumerate(fields, start=1):
            fd = m.field.add(name=fname, number=number, type=ftype, label=label)
            if type_name:
                fd.type_name = type_name

    opt, rep = _T.LABEL_OPTIONAL, _T.LABEL_REPEATED
    msg("AnalogBlock", [
        ("timestamp", _T.TYPE_MESSAGE, opt, ".google.protobuf.Timestamp"),  # first sample, hardware time
        ("first_index", _T.TYPE_UINT64, opt, None),  # DAQ sample counter of the first sample
        ("sample_rate", _T.TYPE_DOUBLE, opt, None),  # Hz
        ("channels", _T.TYPE_STRING, rep, None),
        ("units", _T.TYPE_STRING, rep, None),
        ("scale", _T.TYPE_DOUBLE, rep, None),  # physical unit per ADC code, per channel
        ("data", _T.TYPE_BYTES, opt, None),  # int16 little-endian codes, interleaved (sample-major)
    ])
    msg("SpindleState", [
        ("timestamp", _T.TYPE_MESSAGE, opt, ".google.protobuf.Timestamp"),
        ("n_cmd", _T.TYPE_DOUBLE, opt, None),  # rpm
        ("n_meas", _T.TYPE_DOUBLE, opt, None),  # rpm
        ("fault", _T.TYPE_BOOL, opt, None),
    ])
    msg("TwinTruth", [
        ("timestamp", _T.TYPE_MESSAGE, opt, ".google.protobuf.Timestamp"),
        ("dT", _T.TYPE_DOUBLE, opt, None),  # K
        ("layer", _T.TYPE_STRING, opt, None),
        ("hardness", _T.TYPE_DOUBLE, opt, None),
        ("depth_mm", _T.TYPE_DOUBLE, opt, None),
        ("cutting", _T.TYPE_BOOL, opt, None),
    ])
    msg("TwinFrameTruth", [
        ("timestamp", _T.TYPE_MESSAGE, opt, ".google.protobuf.Timestamp"),  # the frame's recorded time
        ("exposure", _T.TYPE_MESSAGE, opt, ".google.protobuf.Timestamp"),  # its true exposure time
        ("occluded", _T.TYPE_BOOL, opt, None),
    ])
    pool.Add(f)
    return pool


_POOL = _build_pool()
AnalogBlock = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("rlmacro.AnalogBlock"))
SpindleState = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("rlmacro.SpindleState"))
TwinTruth = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("rlmacro.TwinTruth"))
TwinFrameTruth = message_factory.GetMessageClass(_POOL.FindMessageTypeByName("rlmacro.TwinFrameTruth"))


def stamp(t_ns: int) -> timestamp_pb2.Timestamp:
    """A protobuf ``Timestamp`` for a session time [ns]."""
    return timestamp_pb2.Timestamp(seconds=int(t_ns) // 1_000_000_000, nanos=int(t_ns) % 1_000_000_000)


def stamp_ns(ts) -> int:
    """Session time [ns] of a protobuf ``Timestamp``."""
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)
