"""primitive_server's configuration: validated parameters and request limits (pure core).

:data:`SCHEMA` declares every parameter of primitive_server once (type, default, unit, range,
read-only; ``config/primitive_server.yaml`` agrees with it). The node
(:mod:`motion_primitive_pkg.primitive_server_node`) declares its parameters from it and
freezes them into a :class:`ServerConfig`, at start-up (:meth:`ServerConfig.from_params`
raises ``ValueError`` naming the parameter) and on every run-time change (``ros2 param
set``: :func:`check_parameter` gives the reason a value is refused; a valid change applies
to the next request). Parameters in :data:`READ_ONLY` take effect at start-up only.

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
from motion_primitive_pkg.clearance import ClearanceConfig, SceneBoxes
from motion_primitive_pkg.synthesis import WEIGHT_PRESETS, Weights
from motion_primitive_pkg.transfer import TransferConfig
from primitive_wbc.params import Param, ParameterError, Schema

#: Largest goal or jerk weight (rad^-2) a parameter or a request may set. The node
#: precisions of a primitive are <= 1 / min_covar (1e3 rad^-2 for the default library);
#: beyond ~1e12 the Eq. 27 system loses them in double precision (a request with
#: w_d = 1e300 froze the motion and missed its goal by 1.53 rad, issue 10).
MAX_WEIGHT = 1.0e12
#: Most EM iterations a parameter or a request may ask for.
MAX_ITERATIONS_LIMIT = 10000

_RT = dict(read_only=False)  # applied at run time (to the next request)
_S = dict(lo=0.0, hi=60.0, **_RT)  # a duration, s

#: Every parameter of primitive_server (config/primitive_server.yaml agrees with it).
SCHEMA = Schema(
    "primitive_server",
    [
        Param("library", "", "primitive library file; empty = the embedded default library"),
        Param(
            "synthesis.weights",
            "precision",
            "how a request without its own w_g / w_d gets them: precision (w_g from the "
            "primitive's precision for goal_pull at the goal frame, a deformation term over "
            "spread s), paper (w_g = w_d = 100) or fixed (w_g, w_d)",
            choices=tuple(WEIGHT_PRESETS),
            **_RT,
        ),
        Param(
            "synthesis.goal_pull",
            0.999,
            "precision: fraction of the way to a goal at its frame, w_g / (w_g + K)",
            lo=0.0,
            lo_open=True,
            hi=0.999999,
            **_RT,
        ),
        Param(
            "synthesis.spread",
            0.2,
            "s, precision: how far before a goal frame the motion bends",
            lo=0.0,
            lo_open=True,
            hi=10.0,
            **_RT,
        ),
        Param(
            "synthesis.w_g",
            1.0e7,
            "rad^-2, goal weight of Psi (Eq. 27) of the fixed preset",
            lo=0.0,
            lo_open=True,
            hi=MAX_WEIGHT,
            **_RT,
        ),
        Param(
            "synthesis.w_d",
            1.0e6,
            "rad^-2, default jerk weight of Psi (Eq. 27)",
            lo=0.0,
            lo_open=True,
            hi=MAX_WEIGHT,
            **_RT,
        ),
        Param(
            "synthesis.max_iterations",
            50,
            "default maximum of EM iterations",
            lo=1,
            hi=MAX_ITERATIONS_LIMIT,
            **_RT,
        ),
        Param(
            "synthesis.rtol",
            1.0e-3,
            "stop when Psi gains less than rtol * |Psi| in an iteration",
            lo=0.0,
            hi=1.0,
            **_RT,
        ),
        Param(
            "synthesis.max_duration",
            30.0,
            "s, longest motion a request may ask for",
            lo=0.0,
            lo_open=True,
            hi=3600.0,
            **_RT,
        ),
        Param(
            "synthesis.goal_tolerance",
            0.01,
            "rad, largest goal error after synthesis (else success: false)",
            lo=0.0,
            lo_open=True,
            hi=math.pi,
            **_RT,
        ),
        Param(
            "synthesis.still_joint_tolerance",
            1.0e-4,
            "rad, peak to peak: joints the motion moves less are left out (the controller "
            "holds them)",
            lo=0.0,
            hi=math.pi,
            **_RT,
        ),
        Param("synthesis.max_goals", 100, "most goals in one request", lo=1, hi=100000, **_RT),
        Param("synthesis.random_seed", 0, "seed of init random", lo=0),
        Param(
            "recognition.max_samples",
            10000,
            "most points (and resampled frames) of a Recognize request",
            lo=2,
            hi=10_000_000,
            **_RT,
        ),
        Param(
            "ik.tolerance",
            0.02,
            "m, largest miss of a task-space goal (IK and result)",
            lo=0.0,
            lo_open=True,
            hi=1.0,
            **_RT,
        ),
        Param(
            "ik.base_position",
            [0.0, 0.0, 0.4708],
            "m, pelvis in the world until /base_state gives the measured one",
            length=3,
        ),
        Param(
            "ik.base_quaternion",
            [0.0, 0.0, 0.0, 1.0],
            "pelvis orientation (x, y, z, w) until /base_state gives the measured one",
            length=4,
        ),
        Param(
            "approach.distance",
            0.03,
            "m, guarded approach: pre-contact stand-off along the normal",
            lo=0.0,
            lo_open=True,
            hi=1.0,
            **_RT,
        ),
        Param(
            "approach.speed",
            0.03,
            "m/s, guarded approach: speed into the surface (a brisk touch; the rubber "
            "fingertip bounds the first contact)",
            lo=0.0,
            lo_open=True,
            hi=1.0,
            **_RT,
        ),
        Param("approach.ramp", 0.3, "s, smooth start and stop of the creep", **_S),
        Param("approach.settle", 1.0, "s at rest at the pre-contact posture", **_S),
        Param(
            "approach.clearance_tolerance",
            0.002,
            "m a frame before the creep may be inside the stand-off plane",
            lo=0.0,
            hi=1.0,
            **_RT,
        ),
        Param(
            "approach.clearance_margin",
            0.01,
            "m behind the stand-off plane a pulled-back frame is put",
            lo=0.0,
            hi=1.0,
            **_RT,
        ),
        Param(
            "approach.clearance_passes",
            0,
            "extra syntheses at most to keep clear (0: off; see the README)",
            lo=0,
            hi=100,
            **_RT,
        ),
        Param(
            "clearance.enabled",
            True,
            "keep both arms clear of the seat, the wall and the body (a clearance term in "
            "the Eq. 27 iteration; the transfer and the approach corrected likewise). Costs "
            "~10-20 s of CPU per touch request (README); false: well under 1 s",
            **_RT,
        ),
        Param(
            "clearance.margin",
            0.02,
            "m, least distance of an arm link from the seat, the wall and the body (convex "
            "hulls of G1's collision meshes)",
            lo=0.0,
            hi=0.2,
            **_RT,
        ),
        Param(
            "clearance.weight",
            1.0e9,
            "m^-2, w_c of the clearance term -(w_c / 2) sum max(0, margin - d)^2",
            lo=0.0,
            lo_open=True,
            hi=MAX_WEIGHT,
            **_RT,
        ),
        Param(
            "clearance.tolerance",
            0.005,
            "m a plan's clearance may fall short of the margin (tests, report)",
            lo=0.0,
            hi=0.2,
            **_RT,
        ),
        Param(
            "clearance.touch_frames",
            25,
            "last frames of a guarded touch's motion (and its approach) in which the touching "
            "hand's pairs with the wall are left out (the stand-off plane governs them)",
            lo=0,
            hi=100000,
            **_RT,
        ),
        Param(
            "clearance.seat_box",
            [-0.25, 0.26, -0.225, 0.225, 0.0, 0.3175],
            "m, the seat: x_min, x_max, y_min, y_max, z_min, z_max (config/sim_bridge.yaml "
            "scene.seat)",
            length=6,
        ),
        Param(
            "clearance.wall_box",
            [0.63, 0.73, -0.75, 0.75, 0.0, 1.5],
            "m, the wall: x_min, x_max, y_min, y_max, z_min, z_max (config/sim_bridge.yaml "
            "scene.wall)",
            length=6,
        ),
        Param(
            "start_from_current",
            True,
            "start every motion at rest at the current posture (/joint_states): a transfer "
            "to the motion's first frame",
        ),
        Param(
            "transfer.max_speed",
            1.5,
            "rad/s, peak joint speed of the transfer",
            lo=0.0,
            lo_open=True,
            hi=50.0,
            **_RT,
        ),
        Param("transfer.min_duration", 0.3, "s, shortest transfer", **_S),
        Param(
            "transfer.max_acceleration",
            15.0,
            "rad/s^2, peak joint acceleration of a transfer bent by the clearance correction "
            "(re-timed until it keeps this and max_speed; 15: what the plain minimum-jerk "
            "transfer reaches at its shortest, 0.24 rad in 0.3 s)",
            lo=0.0,
            lo_open=True,
            hi=1000.0,
            **_RT,
        ),
        Param(
            "current_state_timeout",
            10.0,
            "s of wall time an executed request waits for a first /joint_states before it is "
            "refused (start_from_current: the motion starts from the measured posture; planned "
            "from the primitive's own start, the controller dropped it after failed solves)",
            lo=0.0,
            hi=120.0,
            **_RT,
        ),
        Param(
            "trajectory_lead",
            1.0,
            "s of sim time between the newest /clock at publication and the start stamped on "
            "/reference_trajectory (the controller must receive it before then: 0.25 s was "
            "short for a 900-point trajectory with every CPU busy, it came 0.26 rad late and "
            "was refused)",
            lo=0.0,
            hi=10.0,
            **_RT,
        ),
        Param("introspection", True, "publish service events (CONTENTS) for the recorder"),
    ],
)

#: Parameters applied at start-up only (a run-time change is refused).
READ_ONLY = tuple(n for n, p in SCHEMA.params.items() if p.read_only)


def check_parameter(name: str, value: Any, at_startup: bool = False) -> str | None:
    """Why ``value`` is refused for parameter ``name`` (None: accepted): :data:`SCHEMA`'s
    type, range, finite numbers; :data:`READ_ONLY` ones are refused at run time."""
    if at_startup:
        spec = SCHEMA.find(name)
        if spec is None:
            return f"parameter {name}: unknown to primitive_server"
        try:
            spec.check(value, name)
        except ParameterError as e:
            return str(e)
        return None
    return SCHEMA.check_set(name, value)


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
    clearance : ClearanceConfig
        Clearance of the arms from the seat, the wall and the body (``clearance.*``).
    trajectory_lead : float
        s of sim time from publication to the start stamped on a published trajectory.
    current_state_timeout : float
        s of wall time an executed request waits for a first ``/joint_states``.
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
    trajectory_lead: float
    clearance: ClearanceConfig = ClearanceConfig()
    current_state_timeout: float = 10.0

    @classmethod
    def from_params(cls, flat: Mapping[str, Any] | None = None) -> ServerConfig:
        """Build from flat (dotted) parameter names; what they leave out takes the schema's
        default (:data:`SCHEMA`, the one source); :class:`ParameterError` (a ValueError)
        names a bad one."""
        flat = SCHEMA.resolve(dict(flat or {}))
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
                max_acceleration=float(flat["transfer.max_acceleration"]),
            ),
            trajectory_lead=float(flat["trajectory_lead"]),
            current_state_timeout=float(flat["current_state_timeout"]),
            clearance=ClearanceConfig(
                enabled=bool(flat["clearance.enabled"]),
                margin=float(flat["clearance.margin"]),
                weight=float(flat["clearance.weight"]),
                tolerance=float(flat["clearance.tolerance"]),
                touch_frames=int(flat["clearance.touch_frames"]),
                scene=SceneBoxes(
                    seat=tuple(float(x) for x in flat["clearance.seat_box"]),
                    wall=tuple(float(x) for x in flat["clearance.wall_box"]),
                ),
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
