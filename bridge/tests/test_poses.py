"""Unit tests of the pure pose conversions (no iceoryx2, no habitat)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from scope_habitat import poses

S = math.sqrt(0.5)


def close(a: object, b: object, tol: float = 1e-6) -> bool:
    return bool(np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), atol=tol))


def test_goat_xyzw_and_aeqa_wxyz_give_the_same_yaw() -> None:
    # 90° about +y in both file orders (the same rotation as scope-core's frame.rs test).
    goat = [0.0, S, 0.0, S]
    aeqa = [S, 0.0, S, 0.0]
    assert poses.xyzw_from_wxyz(aeqa) == goat
    assert poses.wxyz_from_xyzw(goat) == aeqa
    assert math.isclose(poses.yaw_of_xyzw(goat), math.pi / 2, abs_tol=1e-9)
    assert math.isclose(poses.yaw_of_wxyz(aeqa), math.pi / 2, abs_tol=1e-9)
    # A 30° heading: read in the wrong order, the A-EQA list is a half-turn about a
    # horizontal axis, whose heading is 150°, not 30°.
    c, s = math.cos(math.radians(15)), math.sin(math.radians(15))
    assert math.isclose(poses.yaw_of_xyzw([0.0, s, 0.0, c]), math.radians(30), abs_tol=1e-9)
    assert math.isclose(poses.yaw_of_wxyz([c, 0.0, s, 0.0]), math.radians(30), abs_tol=1e-9)
    assert math.isclose(poses.yaw_of_xyzw([c, 0.0, s, 0.0]), math.radians(150), abs_tol=1e-9)

@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.2, math.pi / 2, 3.0, -3.0])
def test_yaw_round_trips(yaw: float) -> None:
    q = poses.yaw_quat_xyzw(yaw)
    assert math.isclose(poses.yaw_of_xyzw(q), yaw, abs_tol=1e-9)
    # Yaw turns the −z forward axis left: +90° looks along −x.
    fwd = poses.rotate_xyzw(q, (0.0, 0.0, -1.0))
    assert close(fwd, [-math.sin(yaw), 0.0, -math.cos(yaw)])


def test_yaw_ignores_the_camera_tilt() -> None:
    cam = poses.quat_mul_xyzw(poses.yaw_quat_xyzw(0.7), poses.tilt_quat_xyzw(-math.pi / 6))
    assert math.isclose(poses.yaw_of_xyzw(cam), 0.7, abs_tol=1e-9)
    # A negative tilt looks down.
    fwd = poses.rotate_xyzw(cam, (0.0, 0.0, -1.0))
    assert math.isclose(fwd[1], -0.5, abs_tol=1e-9)


def test_camera_from_agent_and_back() -> None:
    pos = [1.0, 0.2, -3.0]
    rot = poses.yaw_quat_xyzw(2.1)
    cam_p, cam_r = poses.camera_from_agent(pos, rot, 1.5, -math.pi / 6)
    assert close(cam_p, [1.0, 1.7, -3.0])
    back_p, back_r = poses.agent_from_camera(cam_p, cam_r, 1.5, -math.pi / 6)
    assert close(back_p, pos)
    assert close(poses.normalize_xyzw(back_r), poses.normalize_xyzw(rot))


def test_agent_from_an_arbitrary_camera_is_exact() -> None:
    cam_r = poses.normalize_xyzw([0.1, 0.7, -0.2, 0.6])  # rolled and pitched
    agent_p, agent_r = poses.agent_from_camera([0.5, 1.4, 2.0], cam_r, 1.5, -0.5)
    again_p, again_r = poses.camera_from_agent(agent_p, agent_r, 1.5, -0.5)
    assert close(again_p, [0.5, 1.4, 2.0])
    assert close(again_r, cam_r)


def test_bad_quaternions_are_errors() -> None:
    with pytest.raises(poses.PoseError):
        poses.normalize_xyzw([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(poses.PoseError):
        poses.normalize_xyzw([float("nan"), 0.0, 0.0, 1.0])
    with pytest.raises(poses.PoseError):
        poses.normalize_xyzw([0.0, 1.0])


def test_rotation_to_xyzw_reads_every_habitat_form() -> None:
    # A coefficient list (what quat_to_coeffs returns and set_state takes).
    assert close(poses.rotation_to_xyzw([0.0, S, 0.0, S]), [0.0, S, 0.0, S])
    assert close(poses.rotation_to_xyzw(np.array([0.0, S, 0.0, S])), [0.0, S, 0.0, S])

    class NumpyQuaternionLike:  # numpy-quaternion's attributes
        w, x, y, z = S, 0.0, S, 0.0

    class MagnumLike:  # magnum.Quaternion's attributes
        scalar = S
        vector = (0.0, S, 0.0)

    assert close(poses.rotation_to_xyzw(NumpyQuaternionLike()), [0.0, S, 0.0, S])
    assert close(poses.rotation_to_xyzw(MagnumLike()), [0.0, S, 0.0, S])


def test_pose_to_agent_state_of_the_standin() -> None:
    """The AgentState the server builds (float32 position, coefficient list) is accepted by
    habitat's validators and `set_state` turns it into the same rotation."""
    standin = str(Path(__file__).resolve().parent / "standin")
    sys.path.insert(0, standin)
    try:
        import habitat_sim  # the stand-in

        state = habitat_sim.AgentState()
        state.position = poses.position_array([1.0, 0.0, 2.0])
        state.rotation = poses.yaw_quat_xyzw(0.4)
        assert state.position.dtype == np.float32
        agent = habitat_sim.Agent(habitat_sim.AgentConfiguration())
        agent.set_state(state)
        got = agent.get_state()
        assert close(got.position, [1.0, 0.0, 2.0])
        assert close(poses.rotation_to_xyzw(got.rotation), poses.yaw_quat_xyzw(0.4))
        bad = habitat_sim.AgentState()
        bad.rotation = [0.0, 0.0, 0.0, 2.0]  # not unit length: habitat refuses it
        with pytest.raises(ValueError):
            agent.set_state(bad)
    finally:
        sys.path.remove(standin)
