"""Shared pieces: robot model, parameter files, message <-> YAML, goal command parsing."""

import numpy as np
import pinocchio as pin
import pytest
import yaml

from primitive_wbc import goal_cli, params, robot
from primitive_wbc.msg_yaml import message_to_dict, set_message_fields


def test_g1_model_has_hand_contact_and_29_joints():
    files = robot.g1_files()
    model = robot.load_pinocchio_model(files.urdf)
    assert (model.nq, model.nv) == (36, 35)
    names = robot.joint_names(model)
    assert len(names) == 29 and len(set(names)) == 29
    # 33.34 kg of G1 plus the 1 g fingertip link
    assert pin.computeTotalMass(model) == pytest.approx(33.342 + robot.HAND_CONTACT_MASS, abs=1e-3)
    fid = model.getFrameId(robot.HAND_CONTACT_LINK)
    assert fid < len(model.frames)
    data = model.createData()
    q = pin.neutral(model)
    pin.framesForwardKinematics(model, data, q)
    hand = data.oMf[model.getFrameId("right_rubber_hand")]
    tip = data.oMf[fid]
    np.testing.assert_allclose(hand.actInv(tip.translation), robot.HAND_CONTACT_OFFSET, atol=1e-9)
    # regenerating gives the same cached file
    assert robot.g1_files().urdf == files.urdf


def test_posture_vector_maps_by_name_and_rejects_unknown_joints():
    names = robot.joint_names(robot.load_pinocchio_model())
    q = robot.posture_vector(names, robot.SEATED_POSTURE)
    assert q[names.index("left_knee_joint")] == pytest.approx(1.2721)
    assert q[names.index("left_wrist_yaw_joint")] == 0.0
    with pytest.raises(ValueError, match="unknown joints"):
        robot.posture_vector(names, {"tail_joint": 1.0})


def test_params_files_load_and_flatten_round_trip(tmp_path):
    path = tmp_path / "node.yaml"
    path.write_text(yaml.safe_dump({"node": {"ros__parameters": {"a": 1, "b": {"c": 2.0}}}}))
    nested = params.load_params("node", path)
    assert nested == {"a": 1, "b": {"c": 2.0}}
    flat = params.flatten(nested)
    assert flat == {"a": 1, "b.c": 2.0}
    assert params.unflatten(flat) == nested
    with pytest.raises(KeyError, match="other"):
        params.load_params("other", path)


def test_every_node_config_is_a_ros2_parameter_file():
    for path in sorted(params.config_dir().glob("*.yaml")):
        doc = yaml.safe_load(path.read_text())
        assert len(doc) == 1, path
        ((node, body),) = doc.items()
        assert "ros__parameters" in body, path


def test_request_yaml_fills_a_synthesize_request_and_names_bad_fields():
    from primitive_wbc_interfaces.srv import Synthesize

    text = """
    primitive: touch_right_hand
    duration: 3
    goals:
      - {frame: -1, link: right_hand_contact, point: {x: 0.63, y: -0.2, z: 0.62}}
      - {frame: 10, joint_names: [right_elbow_joint], positions: [1]}
    """
    request = set_message_fields(Synthesize.Request(), yaml.safe_load(text))
    assert request.duration == 3.0
    assert request.goals[0].point.y == pytest.approx(-0.2)
    assert list(request.goals[1].positions) == [1.0]
    assert message_to_dict(request)["goals"][1]["frame"] == 10
    with pytest.raises(ValueError, match="no field 'goal'"):
        set_message_fields(Synthesize.Request(), {"goal": []})
    with pytest.raises(ValueError, match="Goal has no field 'pos'"):
        set_message_fields(Synthesize.Request(), {"goals": [{"pos": [1]}]})


def test_goal_command_line_builds_touch_and_posture_requests():
    p = goal_cli._parser()
    touch = goal_cli.build_request_dict(p.parse_args(["--duration", "2.5", "touch", "1", "2", "3"]))
    assert touch["goals"][0]["point"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert touch["duration"] == 2.5 and touch["execute"] is True
    posture = goal_cli.build_request_dict(p.parse_args(["posture", "a_joint=0.5", "b_joint=-1"]))
    assert posture["goals"][0]["joint_names"] == ["a_joint", "b_joint"]
    assert posture["goals"][0]["positions"] == [0.5, -1.0]
    with pytest.raises(ValueError, match="joint=angle"):
        goal_cli.build_request_dict(p.parse_args(["posture", "a_joint"]))
