"""One parameter schema per node (:mod:`primitive_wbc.params`): the YAML files agree with
the schemas, bad values are refused with their name (at start-up: the node exits with one
line, status 2, no traceback), safety-relevant ones cannot be switched off or made negative.

The run-time side on the real nodes: test_wbc_node.py (diagnostics_period, gains, refusals),
test_sim_bridge_node.py (publication rate, read-only scene), test_mp_server_node.py.
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from motion_primitive_pkg.server_config import SCHEMA as SERVER
from primitive_wbc.params import Param, ParameterError, Schema, config_dir, flatten, load_params
from primitive_wbc.recorder_config import SCHEMA as RECORDER
from primitive_wbc.ros_env import isolated_ros_env
from sim_bridge_pkg.bridge_config import SCHEMA as BRIDGE
from wbc_controller_pkg.config import SCHEMA as CONTROLLER

SCHEMAS = {s.node: s for s in (BRIDGE, CONTROLLER, SERVER, RECORDER)}


@pytest.mark.parametrize("node", sorted(SCHEMAS))
def test_each_yaml_agrees_with_its_schema(node):
    """config/<node>.yaml names exactly the schema's parameters, with its defaults: the
    one source of defaults and the deployed file cannot disagree."""
    schema = SCHEMAS[node]
    yaml_flat = flatten(load_params(node))
    resolved = schema.resolve(yaml_flat)  # every value valid (ParameterError otherwise)
    defaults = schema.defaults()
    assert set(yaml_flat) <= set(defaults), set(yaml_flat) - set(defaults)
    missing = {n for n in defaults if n not in yaml_flat and schema.find(n).is_template is False}
    # only map-entry fields a YAML may leave to their template (a point contact's sole)
    assert not {n for n in missing if n in schema.params}, missing
    differ = {n: (resolved[n], defaults[n]) for n in defaults if resolved[n] != defaults[n]}
    assert not differ, differ


def test_every_parameter_has_a_description_and_a_unit_or_choice():
    for schema in SCHEMAS.values():
        for p in schema.params.values():
            assert len(p.description) > 10, p.name
            if p.type in ("double", "integer") and not p.read_only:
                assert p.lo is not None and p.hi is not None, p.name  # run-time: bounded


def test_the_standing_scene_is_checked_and_does_not_inherit_the_seated_posture():
    flat = BRIDGE.check_file(config_dir() / "sim_bridge_standing.yaml")
    posture = {k: v for k, v in flat.items() if k.startswith("scene.robot.posture.")}
    assert posture["scene.robot.posture.left_knee_joint"] == 0.3
    assert "scene.robot.posture.waist_pitch_joint" not in posture  # a map is one value
    assert flat["scene.seat.enabled"] is False


@pytest.mark.parametrize(
    "schema, name, value, reason",
    [
        (BRIDGE, "scene.clip_torque", False, "cannot be switched off"),
        (BRIDGE, "scene.dt", -0.001, "must be > 0"),
        (BRIDGE, "scene.dt", 0.0, "must be > 0"),
        (BRIDGE, "command_timeout", -1.0, "must be > 0"),
        (BRIDGE, "lockstep_timeout", 0.0, "must be > 0"),
        (BRIDGE, "hold.kp_max", -1.0, "must be >= 0"),
        (BRIDGE, "hold.kp_cap", 1.0, "must be <= 0.25"),  # beyond the explicit-stability cap
        (BRIDGE, "scene.robot.posture.left_knee_joint", math.nan, "finite"),
        (BRIDGE, "scene.robot.base_position", [0.0, 0.0], "3 elements"),
        (BRIDGE, "step_mode", "fast", "one of"),
        (BRIDGE, "scene.gravityy", -9.81, "unknown"),
        (CONTROLLER, "dt", 0.0, "must be > 0"),
        (CONTROLLER, "mode", "fast", "one of"),
        (CONTROLLER, "gains.joint_kp", -400.0, "must be >= 0"),
        (CONTROLLER, "contacts.right_hand_contact.force", [1.0, math.inf, 0.0], "finite"),
        (CONTROLLER, "qp.max_iter", 1.5, "integer"),
        (SERVER, "synthesis.w_g", -1.0, "must be > 0"),
        (SERVER, "synthesis.max_duration", -1.0, "must be > 0"),
        (RECORDER, "depth", 0, "must be >= 1"),
        (RECORDER, "compression", "gzip", "one of"),
    ],
)
def test_bad_values_are_refused_naming_the_parameter(schema, name, value, reason):
    with pytest.raises(ParameterError, match=reason) as err:
        schema.resolve({name: value})
    assert name in str(err.value)


def test_read_only_is_refused_at_run_time_and_run_time_ones_are_checked():
    assert "read-only" in BRIDGE.check_set("scene.gravity", -1.62)
    assert "read-only" in BRIDGE.check_set("step_mode", "realtime")
    assert BRIDGE.check_set("standard_topics_every", 5) is None
    assert "must be > 0" in BRIDGE.check_set("command_timeout", 0.0)
    assert "read-only" in CONTROLLER.check_set("dt", 0.002)
    assert CONTROLLER.check_set("contacts.right_hand_contact.force", [-5.0, 0.0, 0.0]) is None
    assert "read-only" in CONTROLLER.check_set("contacts.right_hand_contact.offset", [0.0] * 3)
    assert "read-only" in RECORDER.check_set("bag_dir", "/tmp")


def test_a_map_replaces_its_default_content_and_fills_template_fields():
    schema = Schema(
        "n",
        [Param("m.*.a", 1.0, "field a, m"), Param("m.*.b", 2.0, "field b, m")],
        maps={"m": {"x": {"a": 5.0, "b": 6.0}}},
    )
    assert schema.resolve() == {"m.x.a": 5.0, "m.x.b": 6.0}
    assert schema.resolve({"m.y.a": 3.0}) == {"m.y.a": 3.0, "m.y.b": 2.0}  # x is gone
    with pytest.raises(ValueError, match="out of its own range|must be"):
        Schema("n", [Param("p", -1.0, "a period, s", lo=0.0)])


@pytest.mark.parametrize(
    "module, arg, name",
    [
        ("sim_bridge_pkg.sim_bridge_node", "scene.clip_torque:=false", "scene.clip_torque"),
        ("sim_bridge_pkg.sim_bridge_node", "scene.dt:=-0.001", "scene.dt"),
        ("sim_bridge_pkg.sim_bridge_node", "command_timeout:=-1.0", "command_timeout"),
        ("wbc_controller_pkg.torque_controller_node", "dt:=0.0", "dt"),
        ("wbc_controller_pkg.torque_controller_node", "gains.joint_kp:=abc", "gains.joint_kp"),
        ("motion_primitive_pkg.primitive_server_node", "synthesis.w_g:=-1.0", "synthesis.w_g"),
        ("primitive_wbc.recorder_node", "depth:=0", "depth"),
    ],
)
def test_a_bad_start_up_value_stops_the_node_with_one_line_naming_it(module, arg, name):
    proc = subprocess.run(
        [sys.executable, "-m", module, "--ros-args", "-p", arg],
        env=isolated_ros_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out[-2000:]
    assert "Traceback" not in out, out[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if f"parameter {name}" in ln]
    assert len(lines) == 1, out[-2000:]


def test_the_recorder_refuses_an_existing_bag_and_leaves_it_alone(tmp_path):
    old = tmp_path / "run1"
    old.mkdir()
    (old / "run1_0.mcap").write_bytes(b"earlier run")
    proc = subprocess.run(
        [sys.executable, "-m", "primitive_wbc.recorder_node", "--ros-args"]
        + ["-p", f"bag_dir:={tmp_path}", "-p", "bag_name:=run1"],
        env=isolated_ros_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2 and "Traceback" not in out, out[-2000:]
    assert len([ln for ln in proc.stderr.splitlines() if "parameter bag_name" in ln]) == 1
    assert "exists already" in proc.stderr
    assert sorted(p.name for p in old.iterdir()) == ["run1_0.mcap"]
    assert (old / "run1_0.mcap").read_bytes() == b"earlier run"
