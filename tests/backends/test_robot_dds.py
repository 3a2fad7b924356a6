"""The DDS robot backend against a second cyclonedds participant acting as the twin robot (loopback)."""

import struct
import time

import numpy as np
import pytest

from acq.clock import WallClock  # noqa: E402
from acq.devices.base import DeviceError  # noqa: E402
from acq.devices.robot_dds import (  # noqa: E402
    DdsRobot,
    Float64MultiArray,
    Header,
    JointState,
    LBRJointPositionCommand,
    Time,
    dds_topic,
)
from acq.devices.twins.robot_node import TwinRobotNode  # noqa: E402

pytestmark = pytest.mark.xdist_group("dds")  # fixed DDS domains: one worker

DOMAIN = 171  # test-specific DDS domain; all traffic on 127.0.0.1


def test_ros2_names_and_raw_cdr_of_joint_state():
    assert dds_topic("/lbr/joint_states") == "rt/lbr/joint_states"
    assert JointState.__idl_typename__ == "sensor_msgs::msg::dds_::JointState_"
    assert LBRJointPositionCommand.__idl_typename__ == "lbr_fri_idl::msg::dds_::LBRJointPositionCommand_"
    assert Float64MultiArray.__idl_typename__ == "std_msgs::msg::dds_::Float64MultiArray_"
    msg = JointState(Header(Time(5, 7), "b"), ["A1"], [1.5], [], [])
    # XCDR1 little endian, as rclcpp writes it: encapsulation, stamp, frame_id, name[], position[] (8-aligned)
    body = struct.pack("<iII2s", 5, 7, 2, b"b\0") + b"\0\0" + struct.pack("<II3s", 1, 3, b"A1\0") + b"\0"
    body += struct.pack("<I", 1) + struct.pack("<d", 1.5) + struct.pack("<II", 0, 0)  # the double sits at 32
    raw = b"\x00\x01\x00\x00" + body
    assert msg.serialize() == raw
    assert JointState.deserialize(raw) == msg


def test_states_in_commands_out_and_stale_state_is_an_error():
    with TwinRobotNode(domain_id=DOMAIN, lifetime_s=10) as robot:
        dev = DdsRobot(domain_id=DOMAIN, stale_s=0.1, connect_timeout_s=3)
        dev.connect()
        dev.start(WallClock())
        time.sleep(0.25)
        (blk,) = dev.read()
        assert 15 <= len(blk.t_ns) <= 35 and blk.q.shape[1] == 7 and blk.tcp_quat.shape[1] == 4
        assert np.all(np.diff(blk.t_ns) > 0)
        q0 = dev.latest_q()
        dev.command_joints(q0 + 0.05)
        time.sleep(0.3)
        assert robot.commands and np.allclose(robot.commands[-1], q0 + 0.05)
        assert np.allclose(dev.latest_q(), q0 + 0.05, atol=2e-3)  # the twin tracked the command
        with pytest.raises(ValueError, match="q_rad"):
            dev.command_joints(np.full(7, np.nan))
        robot.stop()
        time.sleep(0.25)
        dev.read()  # what arrived before the robot went away
        with pytest.raises(DeviceError, match=r"joint state is stale .*robot.stale_s"):
            dev.read()
        with pytest.raises(DeviceError, match="stale"):
            dev.latest_q()
        assert dev.counters.events[-1][0] == "device_lost"
        dev.close()


def test_float64_multiarray_commands():
    with TwinRobotNode(domain_id=DOMAIN + 1, command_type="float64_multiarray",
                       command_topic="/lbr/forward_position_controller/commands", lifetime_s=10) as robot:
        dev = DdsRobot(domain_id=DOMAIN + 1, command_type="float64_multiarray",
                       command_topic="/lbr/forward_position_controller/commands")
        dev.connect()
        dev.command_joints(np.arange(7) * 0.1)
        time.sleep(0.2)
        assert robot.commands and np.allclose(robot.commands[-1], np.arange(7) * 0.1)
        dev.close()


def test_no_robot_fails_fast_naming_the_topic():
    dev = DdsRobot(domain_id=DOMAIN + 2, connect_timeout_s=0.5)
    t0 = time.monotonic()
    with pytest.raises(DeviceError, match="robot.joint_states_topic"):
        dev.connect()
    assert time.monotonic() - t0 < 2
