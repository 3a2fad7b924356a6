"""FK against a tiny parse of the shipped URDF; IK round trip."""

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from twin.kinematics import (
    JOINT_LIMITS_RAD,
    JOINT_VEL_LIMITS_RAD_S,
    Q_SEED,
    R_TOOL_DOWN,
    fk,
    ik_dls,
    jacobian,
    rot_to_quat,
)

URDF = Path(__file__).resolve().parents[2] / "data" / "robots" / "iiwa14.urdf"


def _rot(axis, q):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(q) * k + (1 - np.cos(q)) * k @ k


def _rpy(r, p, y):
    return _rot([0, 0, 1], y) @ _rot([0, 1, 0], p) @ _rot([1, 0, 0], r)


def urdf_fk(q):
    root = ET.parse(URDF).getroot()
    t = np.eye(4)
    i = 0
    revolute = []
    for j in root.findall("joint"):
        o = j.find("origin")
        xyz = [float(v) for v in o.get("xyz").split()]
        rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
        step = np.eye(4)
        step[:3, :3], step[:3, 3] = _rpy(*rpy), xyz
        t = t @ step
        if j.get("type") == "revolute":
            lim = j.find("limit")
            revolute.append((float(lim.get("upper")), float(lim.get("velocity"))))
            rot = np.eye(4)
            rot[:3, :3] = _rot([float(v) for v in j.find("axis").get("xyz").split()], q[i])
            t = t @ rot
            i += 1
    return t, revolute


def test_fk_matches_urdf():
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-1, 1, 7) * JOINT_LIMITS_RAD
        t, _ = urdf_fk(q)
        pos, rot = fk(q)
        np.testing.assert_allclose(pos, t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(rot, t[:3, :3], atol=1e-12)


def test_urdf_limits_and_dimensions():
    t, revolute = urdf_fk(np.zeros(7))
    np.testing.assert_allclose([u for u, _ in revolute], JOINT_LIMITS_RAD, atol=1e-5)
    np.testing.assert_allclose([v for _, v in revolute], JOINT_VEL_LIMITS_RAD_S, atol=1e-5)
    # straight up: 0.36 + 0.42 + 0.40 + 0.126 m to the flange, + 0.22 m tool
    assert abs(t[2, 3] - (0.36 + 0.42 + 0.40 + 0.126 + 0.22)) < 1e-9


def test_batched_fk_and_ik_round_trip():
    q = np.stack([Q_SEED, Q_SEED + 0.05])
    pos, rot = fk(q)
    assert pos.shape == (2, 3) and rot.shape == (2, 3, 3)
    target = np.array([0.62, 0.03, 0.25])
    sol = ik_dls(target, R_TOOL_DOWN, Q_SEED)
    p, r = fk(sol)
    np.testing.assert_allclose(p, target, atol=1e-6)
    np.testing.assert_allclose(r, R_TOOL_DOWN, atol=1e-5)
    jac, _, _ = jacobian(sol)
    dq = np.full(7, 1e-7)
    np.testing.assert_allclose(jac[:3] @ dq, fk(sol + dq)[0] - p, atol=1e-12)
    quat = rot_to_quat(rot)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=1), 1.0)
