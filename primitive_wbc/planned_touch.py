"""The demo's touch in-process: primitive_server's plan tracked by a controller (no ROS).

What ``make demo`` runs on the whole graph, as pure cores in one process, for checking the
chain before the graph: the seated G1 settles under the controller
(:func:`wbc_controller_pkg.scenarios.run_closed_loop`'s loop), the planner
(:class:`motion_primitive_pkg.plan.Planner`, config/primitive_server.yaml) plans the touch
of a demo target (:func:`primitive_wbc.demo.wall_targets`: transfer from the measured
posture, the synthesized motion of Eq. 27, the guarded approach) from the measured posture
and pelvis pose, and the controller tracks it as the server's message gives it (positions,
velocities and accelerations at the frames, :func:`motion_primitive_pkg.synthesis.
trajectory_derivatives`), from ``lead`` s after the request, as the server's
``trajectory_lead``. The statistics are the demo's
(:func:`primitive_wbc.contact_stats.contact_statistics`), plus the QP fallbacks and every
contact of the robot that is not a seated support, per (link, body), with its largest force.

Times s of sim time, forces N, angles rad. Pure Python: no rclpy import.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

#: Settling of the seated robot before the request, s (the demo's ``settle_s``).
SETTLE_S = 0.5
#: From the request to the trajectory's start, s (primitive_server ``trajectory_lead``).
LEAD_S = 1.0
#: Ticks between two samples of the robot's contacts (PyBullet contact points).
CONTACT_EVERY = 5


@dataclass
class PlannedTouch:
    """Outcome of :func:`run_planned_touch`."""

    target: str
    mode: str
    clearance: bool
    plan_cpu_s: float  # CPU time of the plan
    n_transfer: int  # frames
    n_frames: int
    n_approach: int
    transfer_peak_speed: float  # rad/s, largest joint speed of the transfer (frame to frame)
    plan_clearance_m: float  # the plan's smallest clearance (ClearanceModel), m
    trajectory_start_s: float
    fallbacks: int
    first_fallback_s: float  # from the trajectory's start (nan: none)
    stats: dict  # contact_statistics of the hand force (times from the run's start)
    contacts: dict = field(default_factory=dict)  # "link/body" -> largest normal force, N
    #: per tick: "t" (K,) s, "hand_force" (K, 3) N world, "hand_position" (K, 3) m world,
    #: "q" and "q_ref" (K, nq) measured and referenced configuration, "contact_forces"
    #: (K, n_links, 3) N world of every contact link ("contact_links"), "plan" the Plan
    trace: dict = field(default_factory=dict, repr=False)

    def summary(self) -> dict[str, Any]:
        """JSON-friendly summary."""
        keys = (
            "pre_touch_max_force_n",
            "other_contact_max_force_n",
            "first_contact_peak_ratio",
            "first_contact_s",
            "approach_speed_mps",
            "time_to_hold_s",
            "force_mean_error_pct",
            "force_std_pct",
            "contact_time_s",
        )
        return {
            "target": self.target,
            "mode": self.mode,
            "clearance": self.clearance,
            "plan_cpu_s": self.plan_cpu_s,
            "frames": {
                "transfer": self.n_transfer,
                "motion": self.n_frames,
                "approach": self.n_approach,
            },
            "transfer_peak_speed_rad_s": self.transfer_peak_speed,
            "plan_clearance_m": self.plan_clearance_m,
            "fallbacks": self.fallbacks,
            "first_fallback_s": self.first_fallback_s,
            **{k: self.stats[k] for k in keys},
            "contacts_max_n": self.contacts,
        }


def default_planner():
    """The planner of primitive_server with the embedded default library."""
    from motion_primitive_pkg.goals import ReachIK
    from motion_primitive_pkg.library import default_library
    from motion_primitive_pkg.plan import Planner, primitives_from_library

    lib = default_library()
    prims = primitives_from_library(lib)
    return Planner(prims, ReachIK(), np.random.default_rng(0))


def run_planned_touch(
    target: str = "low",
    mode: str = "consistent",
    clearance: bool | None = None,
    hold_s: float = 3.0,
    until_s: float | None = None,
    planner=None,
    duration_s: float = 3.0,
    press_depth: float = 0.01,
    window=None,
) -> PlannedTouch:
    """Plan the demo's touch of ``target`` ("low", "high") from the settled seated posture
    and track it with the controller in ``mode`` (see module doc).

    Parameters
    ----------
    clearance : bool, optional
        primitive_server's ``clearance.enabled`` (None: its configured value).
    hold_s : float
        s of sim time after the trajectory's end.
    until_s : float, optional
        Stop this many s after the trajectory's start instead (e.g. before the touch).
    planner : motion_primitive_pkg.plan.Planner, optional
        Reused across runs (its clearance model takes seconds to build).
    press_depth : float
        m the target's sphere centre lies past the wall plane (:func:`primitive_wbc.demo.
        wall_targets`; the demo's 0.01, its ``paper_conditions`` preset's ``press_depth``).
    window : primitive_wbc.contact_stats.ContactWindow, optional
        How the statistics are taken (None: the demo's default).
    """
    import pybullet as pb

    from motion_primitive_pkg import synthesis
    from motion_primitive_pkg.plan import PlanRequest, RequestGoal
    from motion_primitive_pkg.server_config import ServerConfig
    from motion_primitive_pkg.transfer import peak_speed
    from primitive_wbc.contact_stats import ContactWindow, contact_statistics, wall_frame
    from primitive_wbc.demo import WALL_NORMAL, wall_targets
    from primitive_wbc.params import flatten, load_params
    from primitive_wbc.robot import HAND_CONTACT_LINK
    from wbc_controller_pkg.config import load_controller_config
    from wbc_controller_pkg.controller import WholeBodyController
    from wbc_controller_pkg.reference import QuinticTrajectory
    from wbc_controller_pkg.scenarios import make_world

    planner = planner if planner is not None else default_planner()
    cfg = ServerConfig.from_params(flatten(load_params("primitive_server")))
    if clearance is not None:
        cfg = replace(cfg, clearance=replace(cfg.clearance, enabled=bool(clearance)))
    point = {t.name: t for t in wall_targets(press_depth)}[target].point
    goal = RequestGoal(frame=-1, link=HAND_CONTACT_LINK, point=point, normal=WALL_NORMAL)
    request = PlanRequest(primitive="touch_right_hand", duration=duration_s, goals=(goal,))
    ccfg = replace(load_controller_config(), mode=mode)
    hand = ccfg.hand
    seated = {c.link for c in ccfg.contacts if c.link != hand}
    world = make_world()
    try:
        world.reset()
        ctrl = WholeBodyController(ccfg)
        q = np.zeros(world.nq)
        v = np.zeros(world.nv)
        cid = {"physicsClientId": world._client}
        bodies = {b: n for n, b in world.object_ids.items()}
        links = {i: n for n, i in world.link_index.items()}
        model = ctrl.dyn.model
        data = model.createData()
        fid = model.getFrameId(hand)
        t_log, f_log, s_log, p_log, q_log, r_log, w_log = [], [], [], [], [], [], []
        contacts: dict[str, float] = {}
        fallback_at = [float("nan")]

        def step(k: int, trajectory=None, start=None) -> None:
            import pinocchio as pin

            world.read_state(q, v)
            t = world.time
            if trajectory is not None and k == 0:
                ctrl.set_trajectory(trajectory, start)
            wrenches = world.contact_wrenches()
            before = ctrl.stats.fallbacks
            tau = ctrl.update(t, q, v, wrenches)
            if ctrl.stats.fallbacks > before and np.isnan(fallback_at[0]):
                fallback_at[0] = t
            world.step(tau)
            pin.framesForwardKinematics(model, data, q)
            t_log.append(t)
            f_log.append(wrenches[hand].force_world.copy())
            s_log.append(wrenches[hand].plate_force_world.copy())
            p_log.append(data.oMf[fid].translation.copy())
            q_log.append(q.copy())
            r_log.append(ctrl._q_ref.copy())
            w_log.append([w.force_world for w in wrenches.values()])
            if k % CONTACT_EVERY == 0:
                here: dict[str, float] = {}
                for cp in pb.getContactPoints(bodyA=world.body, **cid):
                    link, body = links.get(cp[3], str(cp[3])), bodies.get(cp[2], str(cp[2]))
                    if link in seated and body in ("seat", "ground"):
                        continue  # the seated supports
                    key = f"{link}/{body}"
                    here[key] = here.get(key, 0.0) + cp[9]
                for key, f in here.items():
                    contacts[key] = max(contacts.get(key, 0.0), f)

        for k in range(int(round(SETTLE_S / world.dt))):
            step(k + 1)
        world.read_state(q, v)
        current = dict(zip(world.joint_names, q[7:], strict=True))
        c0 = time.process_time()
        plan = planner.plan(request, cfg, current=current, base=q[:7].copy())
        plan_cpu = time.process_time() - c0
        vel, acc = synthesis.trajectory_derivatives(plan.z, plan.frame_rate)
        times = np.arange(len(plan.z)) / plan.frame_rate
        traj = QuinticTrajectory(times, plan.z, vel, acc, names=list(plan.joint_names))
        start = world.time + LEAD_S
        run = (times[-1] + hold_s) if until_s is None else until_s
        for k in range(int(round((LEAD_S + run) / world.dt))):
            step(k, traj if k == 0 else None, start)
        clear = planner.plan_clearance(
            plan, replace(cfg, clearance=replace(cfg.clearance, enabled=True))
        )
    finally:
        world.close()
    normal = np.asarray(ccfg.contact(hand).normal)
    desired = float(normal @ np.asarray(ccfg.contact(hand).wrench[:3]))
    R = wall_frame(normal)
    stats = contact_statistics(
        np.asarray(t_log),
        np.asarray(f_log) @ R.T,
        desired,
        ContactWindow() if window is None else window,
        hand_position_wall=np.asarray(p_log) @ R.T,
        wall_share=np.asarray(s_log) @ R.T,
    )
    nt = plan.n_transfer
    return PlannedTouch(
        target=target,
        mode=mode,
        clearance=cfg.clearance.enabled,
        plan_cpu_s=plan_cpu,
        n_transfer=nt,
        n_frames=plan.n_frames,
        n_approach=plan.n_approach,
        transfer_peak_speed=peak_speed(plan.z[: nt + 1], plan.frame_rate) if nt else 0.0,
        plan_clearance_m=clear.distance_m,
        trajectory_start_s=start,
        fallbacks=ctrl.stats.fallbacks,
        first_fallback_s=fallback_at[0] - start,
        stats=stats,
        contacts=contacts,
        trace={
            "t": np.asarray(t_log),
            "hand_force": np.asarray(f_log),
            "hand_position": np.asarray(p_log),
            "q": np.asarray(q_log),
            "q_ref": np.asarray(r_log),
            "contact_links": list(world.contact_links),
            "contact_forces": np.asarray(w_log),
            "plan": plan,
        },
    )
