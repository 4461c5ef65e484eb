"""Robot configs: loading, validation, the end-effector frame, SRDF pairs."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from reranker.errors import InvalidInputError, UnknownNameError
from reranker.robots import available_robots, load_robot, load_robot_config

PANDA_HAND_TO_TCP_M = 0.1034  # panda_hand_tcp_joint origin in the URDF


def test_panda_reduced_model_and_ee_frame():
    robot = load_robot("panda")
    assert robot.nq == 7 and list(robot.model.names[1:]) == [f"panda_joint{i}" for i in range(1, 8)]
    assert robot.model.frames[robot.ee_frame_id].name == "panda_hand_tcp"
    pin.framesForwardKinematics(robot.model, robot.data, robot.q_start)
    oMhand = robot.data.oMf[robot.model.getFrameId("panda_hand")]
    oMtcp = robot.fk(robot.q_start)
    np.testing.assert_allclose(oMhand.actInv(oMtcp).translation, [0, 0, PANDA_HAND_TO_TCP_M], atol=1e-12)
    # the ready pose: TCP 30.7 cm in front of the base, 48.7 cm up, pointing down
    np.testing.assert_allclose(oMtcp.translation, [0.30687, 0.0, 0.48688], atol=1e-4)
    assert oMtcp.rotation[2, 2] == pytest.approx(-1.0, abs=1e-6)
    assert len(robot.geom_model.collisionPairs) == 44  # 91 pairs, 47 disabled by panda.srdf


def test_fingers_locked_open():
    robot = load_robot("panda")
    pin.framesForwardKinematics(robot.model, robot.data, robot.q_start)
    left = robot.data.oMf[robot.model.getFrameId("panda_leftfinger")]
    hand = robot.data.oMf[robot.model.getFrameId("panda_hand")]
    assert hand.actInv(left).translation[1] == pytest.approx(0.04, abs=1e-12)


def test_ur5_is_a_config_not_code():
    robot = load_robot("ur5")
    assert robot.nq == 6 and robot.model.frames[robot.ee_frame_id].name == "tool0"
    assert robot.v_max.shape == (6,) and len(robot.geom_model.collisionPairs) > 0
    assert robot.fk(robot.q_start).translation[2] > 0.2  # above the table


def test_unknown_robot_lists_valid_names():
    with pytest.raises(UnknownNameError, match="panda"):
        load_robot("panda9000")
    assert {"panda", "ur5"} <= set(available_robots())


def test_config_validation_names_the_problem():
    cfg = load_robot_config("panda")
    with pytest.raises(InvalidInputError, match="v_max needs one value per arm joint"):
        dataclasses.replace(cfg, v_max=(1.0, 2.0))
    with pytest.raises(InvalidInputError, match="j_max must be positive"):
        dataclasses.replace(cfg, j_max=(1.0,) * 6 + (-1.0,))
    with pytest.raises(InvalidInputError, match="set both ee_parent_frame"):
        dataclasses.replace(cfg, ee_parent_frame="panda_hand")


def test_ee_offset_frame_matches_urdf_tcp():
    cfg = dataclasses.replace(load_robot_config("panda"), ee_frame="my_tcp", ee_parent_frame="panda_hand",
                              ee_offset_xyz_rpy=(0, 0, PANDA_HAND_TO_TCP_M, 0, 0, 0))
    robot, ref = load_robot(cfg), load_robot("panda")
    q = np.random.default_rng(0).uniform(ref.q_lower, ref.q_upper)
    assert np.allclose(robot.fk(q).homogeneous, ref.fk(q).homogeneous, atol=1e-12)


def test_validate_q_shape():
    with pytest.raises(InvalidInputError, match=r"shape \(7,\)"):
        load_robot("panda").validate_q(np.zeros(6))
