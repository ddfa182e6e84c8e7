"""primitive_server's configuration: validated parameters and request limits (pure core).

The node (:mod:`motion_primitive_pkg.primitive_server_node`) declares the parameters of
``config/primitive_server.yaml`` and freezes them into a :class:`ServerConfig`, at start-up
(:meth:`ServerConfig.from_params` raises ``ValueError`` naming the parameter) and on every
run-time change (``ros2 param set``: :func:`check_parameter` gives the reason a value is
refused; a valid change applies to the next request). Parameters in :data:`READ_ONLY` take
effect at start-up only.

Units: weights rad^-2 (Eq. 27 of Takano & Nakamura 2017), angles rad, lengths m, times s,
speeds m/s.

Pure Python: no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from motion_primitive_pkg.approach import ApproachConfig
from motion_primitive_pkg.synthesis import WEIGHT_PRESETS, Weights
from motion_primitive_pkg.transfer import TransferConfig

#: Largest goal or jerk weight (rad^-2) a parameter or a request may set. The node
#: precisions of a primitive are <= 1 / min_covar (1e3 rad^-2 for the default library);
#: beyond ~1e12 the Eq. 27 system loses them in double precision (a request with
#: w_d = 1e300 froze the motion and missed its goal by 1.53 rad, issue 10).
MAX_WEIGHT = 1.0e12
#: Most EM iterations a parameter or a request may ask for.
MAX_ITERATIONS_LIMIT = 10000

#: Parameters applied at start-up only (a run-time change is refused).
READ_ONLY = (
    "library",
    "synthesis.random_seed",
    "ik.base_position",
    "ik.base_quaternion",
    "introspection",
    "start_from_current",
)

# name -> (kind, lower, lower_inclusive, upper): the run-time-changeable numbers.
_RANGES: dict[str, tuple[str, float, bool, float]] = {
    "synthesis.w_g": ("float", 0.0, False, MAX_WEIGHT),
    "synthesis.w_d": ("float", 0.0, False, MAX_WEIGHT),
    "synthesis.goal_pull": ("float", 0.0, False, 0.999999),
    "synthesis.spread": ("float", 0.0, False, 10.0),
    "synthesis.max_iterations": ("int", 1, True, MAX_ITERATIONS_LIMIT),
    "synthesis.rtol": ("float", 0.0, True, 1.0),
    "synthesis.max_duration": ("float", 0.0, False, 3600.0),
    "synthesis.goal_tolerance": ("float", 0.0, False, math.pi),
    "synthesis.still_joint_tolerance": ("float", 0.0, True, math.pi),
    "synthesis.max_goals": ("int", 1, True, 100000),
    "recognition.max_samples": ("int", 2, True, 10_000_000),
    "ik.tolerance": ("float", 0.0, False, 1.0),
    "approach.distance": ("float", 0.0, False, 1.0),
    "approach.speed": ("float", 0.0, False, 1.0),
    "approach.ramp": ("float", 0.0, True, 60.0),
    "approach.settle": ("float", 0.0, True, 60.0),
    "approach.clearance_tolerance": ("float", 0.0, True, 1.0),
    "approach.clearance_margin": ("float", 0.0, True, 1.0),
    "approach.clearance_passes": ("int", 0, True, 100),
    "transfer.max_speed": ("float", 0.0, False, 50.0),
    "transfer.min_duration": ("float", 0.0, True, 60.0),
}


def check_parameter(name: str, value: Any, at_startup: bool = False) -> str | None:
    """Why ``value`` is refused for parameter ``name`` (None: accepted).

    Numbers must be finite and in their range (:data:`_RANGES`); :data:`READ_ONLY`
    parameters are refused at run time (``at_startup=False``).
    """
    if name in READ_ONLY:
        return None if at_startup else f"{name} applies at start-up only (read-only at run time)"
    if name == "synthesis.weights":
        if value not in WEIGHT_PRESETS:
            return f"{name} must be one of {', '.join(WEIGHT_PRESETS)}, got {value!r}"
        return None
    spec = _RANGES.get(name)
    if spec is None:
        return None
    kind, lo, lo_inclusive, hi = spec
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{name} must be a number, got {value!r}"
    if kind == "int" and not isinstance(value, int):
        return f"{name} must be an integer, got {value!r}"
    v = float(value)
    if not math.isfinite(v):
        return f"{name} must be finite, got {value!r}"
    low_ok = v >= lo if lo_inclusive else v > lo
    if not low_ok or v > hi:
        bracket = "[" if lo_inclusive else "("
        return f"{name} = {value!r} outside {bracket}{lo:g}, {hi:g}]"
    return None


@dataclass(frozen=True)
class ServerConfig:
    """Validated parameters of primitive_server (see ``config/primitive_server.yaml``).

    Attributes
    ----------
    w_g, w_d : float
        Default goal and jerk weights of Psi (Eq. 27), rad^-2 (``weights.w_g``, ``.w_d``).
    weights : synthesis.Weights
        How a request without weights of its own gets them: the ``precision`` preset
        (goal pull ``synthesis.goal_pull`` at the goal frame, deformation spread
        ``synthesis.spread`` s), ``paper`` (100 / 100) or ``fixed`` (w_g, w_d).
    max_iterations : int
        Default maximum of EM iterations.
    rtol : float
        Stop when Psi gains less than ``rtol * |Psi|`` in an iteration.
    max_duration : float
        Longest motion a request may ask for, s.
    goal_tolerance : float
        Largest error of a goal posture entry after synthesis, rad.
    still_joint_tolerance : float
        Joints the synthesized motion moves less than this (peak to peak, rad) are left out
        of the trajectory message: the controller holds them.
    max_goals : int
        Most goals one Synthesize request may carry.
    max_samples : int
        Most trajectory points a Recognize request may carry (also the most frames it
        may have once resampled to a primitive's frame rate).
    ik_tolerance : float
        Largest distance of a task-space goal's link from its point (IK and result), m.
    approach : ApproachConfig
        Guarded approach of a touch with a surface normal.
    transfer : TransferConfig
        Transfer from the current posture to a motion's start (``start_from_current``).
    """

    w_g: float
    w_d: float
    weights: Weights
    max_iterations: int
    rtol: float
    max_duration: float
    goal_tolerance: float
    still_joint_tolerance: float
    max_goals: int
    max_samples: int
    ik_tolerance: float
    approach: ApproachConfig
    transfer: TransferConfig

    @classmethod
    def from_params(cls, flat: Mapping[str, Any]) -> ServerConfig:
        """Build from flat (dotted) parameter names; ``ValueError`` names a bad one."""
        for name, value in flat.items():
            reason = check_parameter(name, value, at_startup=True)
            if reason is not None:
                raise ValueError(f"parameter {reason}")
        missing = [n for n in (*_RANGES, "synthesis.weights") if n not in flat]
        if missing:
            raise ValueError(f"parameters missing: {', '.join(missing)}")
        return cls(
            w_g=float(flat["synthesis.w_g"]),
            w_d=float(flat["synthesis.w_d"]),
            weights=Weights(
                preset=str(flat["synthesis.weights"]),
                w_g=float(flat["synthesis.w_g"]),
                w_d=float(flat["synthesis.w_d"]),
                pull=float(flat["synthesis.goal_pull"]),
                spread_s=float(flat["synthesis.spread"]),
            ),
            max_iterations=int(flat["synthesis.max_iterations"]),
            rtol=float(flat["synthesis.rtol"]),
            max_duration=float(flat["synthesis.max_duration"]),
            goal_tolerance=float(flat["synthesis.goal_tolerance"]),
            still_joint_tolerance=float(flat["synthesis.still_joint_tolerance"]),
            max_goals=int(flat["synthesis.max_goals"]),
            max_samples=int(flat["recognition.max_samples"]),
            ik_tolerance=float(flat["ik.tolerance"]),
            approach=ApproachConfig(
                distance=float(flat["approach.distance"]),
                speed=float(flat["approach.speed"]),
                ramp_s=float(flat["approach.ramp"]),
                settle_s=float(flat["approach.settle"]),
                clearance_tolerance=float(flat["approach.clearance_tolerance"]),
                clearance_margin=float(flat["approach.clearance_margin"]),
                clearance_passes=int(flat["approach.clearance_passes"]),
            ),
            transfer=TransferConfig(
                max_speed=float(flat["transfer.max_speed"]),
                min_duration=float(flat["transfer.min_duration"]),
            ),
        )


def request_weight(field: str, value: float, default: float) -> float:
    """The weight (rad^-2) a request's ``w_g`` / ``w_d`` field asks for.

    ``<= 0`` means the server's default; otherwise it must be finite and at most
    :data:`MAX_WEIGHT`. ``ValueError`` names the field.
    """
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{field} must be finite, got {v}")
    if v <= 0.0:
        return float(default)
    if v > MAX_WEIGHT:
        raise ValueError(
            f"{field} = {v:g} rad^-2 exceeds {MAX_WEIGHT:g} (<= 0 for the server's default)"
        )
    return v
