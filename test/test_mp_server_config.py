"""primitive_server's parameters and request limits (motion_primitive_pkg.server_config)."""

import math

import pytest

from motion_primitive_pkg.server_config import (
    MAX_WEIGHT,
    ServerConfig,
    check_parameter,
    request_weight,
)
from primitive_wbc.params import flatten, load_params


def defaults() -> dict:
    return flatten(load_params("primitive_server"))


def test_the_yaml_builds_a_config():
    cfg = ServerConfig.from_params(defaults())
    assert cfg.w_g == 1e7 and cfg.goal_tolerance > 0 and cfg.max_samples >= 1000
    assert cfg.approach.speed == defaults()["approach.speed"]  # one source: the YAML


@pytest.mark.parametrize(
    "name, value",
    [
        ("synthesis.w_g", -1.0),
        ("synthesis.w_g", 0.0),
        ("synthesis.w_d", math.inf),
        ("synthesis.max_duration", -1.0),
        ("synthesis.max_duration", math.nan),
        ("synthesis.max_iterations", 0),
        ("synthesis.goal_tolerance", 0.0),
        ("recognition.max_samples", 1),
        ("ik.tolerance", -0.01),
        ("approach.speed", 0.0),
    ],
)
def test_bad_values_are_refused_with_the_name(name, value):
    reason = check_parameter(name, value)
    assert reason is not None and name in reason
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        ServerConfig.from_params({**defaults(), name: value})


def test_read_only_at_run_time_only():
    assert check_parameter("library", "x.npz") is not None
    assert check_parameter("library", "x.npz", at_startup=True) is None
    assert check_parameter("synthesis.w_g", 1e5) is None


def test_request_weights():
    assert request_weight("w_g", 0.0, 5.0) == 5.0  # <= 0: the default
    assert request_weight("w_g", -3.0, 5.0) == 5.0
    assert request_weight("w_d", 1e4, 5.0) == 1e4
    with pytest.raises(ValueError, match="w_d"):
        request_weight("w_d", 1e300, 5.0)
    with pytest.raises(ValueError, match="w_g must be finite"):
        request_weight("w_g", math.nan, 5.0)
    assert request_weight("w_g", MAX_WEIGHT, 1.0) == MAX_WEIGHT
