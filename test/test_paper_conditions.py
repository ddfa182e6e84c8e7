"""Issue 11, the paper's conditions: the paper's controller (mode ``paper``) on the rubber
fingertip, in-process (sim core + controller core, no ROS), and the demo's
``paper_conditions`` preset (config/presets/paper_conditions.yaml) loaded and wired.

The table of conditions tried is bench/bench_paper_conditions.py's.
"""

from dataclasses import replace

import numpy as np
import pytest

from motion_primitive_pkg.server_config import SCHEMA as SERVER
from primitive_wbc import demo
from primitive_wbc.contact_stats import wall_frame
from primitive_wbc.paper_conditions import (
    PAPER_FORCE_QP,
    load_paper_conditions,
    within_factor,
)
from primitive_wbc.params import ParameterError, flatten, load_params
from sim_bridge_pkg.bridge_config import SCHEMA as BRIDGE
from wbc_controller_pkg.config import SCHEMA as CONTROLLER
from wbc_controller_pkg.config import load_controller_config
from wbc_controller_pkg.scenarios import run_wall_contact


def test_paper_mode_makes_lasting_contact_with_the_rubber_tip():
    """The scripted reach in mode paper, the scene's compliant fingertip (2e4 N/m): the hand
    stays on the wall from the touch to the end, without a force blow, and the robot stays
    seated. (Before the hand's force was pinned to s F_d, the QP leaned on the wall, the hand
    slipped off at the end of the force ramp and the robot was thrown off the seat: no
    lasting contact, 6 kN on the hand.)"""
    pytest.importorskip("pybullet")
    cfg = load_controller_config()
    assert cfg.hand_paper_pinned  # the default under test
    r = run_wall_contact("paper", config=cfg)
    lg = r.log
    fn = lg.hand_force @ wall_frame(cfg.contact(cfg.hand).normal)[0]  # N, pressing > 0
    s = r.summary()
    assert np.isfinite(r.contact_time), s
    after = lg.t >= r.contact_time
    # in contact (above 1 N) for all but a few ms from the onset to the end of the run
    assert np.mean(fn[after] > 1.0) > 0.99, s
    assert fn.max() < 60.0, fn.max()  # N: no blow (a kN spike before)
    assert np.all(lg.hand_blend[lg.t > r.contact_time + 0.2] == 1.0)  # never switched off
    drift = np.linalg.norm(lg.q[-1, :3] - lg.q[0, :3])
    assert drift < 0.02, drift  # m: the robot is still on the seat
    assert r.fallbacks == 0, s


def test_paper_conditions_preset_loads_and_differs_from_our_conditions():
    p = load_paper_conditions()
    assert p.description
    # every override names a parameter of its node with a value its schema accepts
    schemas = {"sim_bridge": BRIDGE, "torque_controller": CONTROLLER, "primitive_server": SERVER}
    assert set(p.overrides) <= set(schemas)
    changed = {}
    for node, params in p.overrides.items():
        ours = schemas[node].resolve(flatten(load_params(node)))
        theirs = schemas[node].resolve(flatten(load_params(node)) | params)
        changed.update({f"{node}:{k}": (ours[k], v) for k, v in theirs.items() if ours[k] != v})
    assert p.overrides["torque_controller"]["mode"] == "paper"
    differs = changed or not p.guarded_approach or p.window or p.press_depth != 0.01
    assert differs, "the preset is our own conditions"
    assert p.summary()["press_depth_m"] == p.press_depth


def test_paper_conditions_reach_the_graph_and_the_report(tmp_path):
    p = load_paper_conditions()
    overrides = {n: dict(o) for n, o in p.overrides.items()}
    mode = overrides["torque_controller"].pop("mode")
    specs = demo.experiment_specs(tmp_path, "bag", mode, overrides=overrides)
    commands = {s.name: " ".join(s.command) for s in specs}
    everything = " ".join(commands.values())
    assert "mode:=paper" in everything
    for params in overrides.values():
        for k, v in params.items():
            assert f"{k}:={v}" in everything, (k, commands)
    # the report's entry: the paper's figures beside ours, and the factor-of-2 check
    runs = {
        "low": {
            "paper": {"contact": True, "force_mean_error_pct": 120.0, "force_std_pct": 2.0},
            "paper_conditions": {
                "contact": True,
                "force_mean_error_pct": 9.0,
                "force_std_pct": 3.0,
            },
        }
    }
    entry = demo.paper_conditions_summary(runs, p)["targets"]["low"]
    assert entry["paper"] == PAPER_FORCE_QP["low"]
    assert entry["within_factor"] == {"force_mean_error_pct": True, "force_std_pct": False}
    assert entry["same_conditions_as_ours"]["force_mean_error_pct"] == 120.0
    md = demo.write_markdown(
        {
            "window": {"settle_s": 0.5},
            "runs": {},
            "figures": {"fig6": "f.png"},
            "paper_conditions": demo.paper_conditions_summary(runs, p),
        },
        tmp_path / "r.md",
    ).read_text()
    assert "## The paper's conditions" in md and "same conditions as ours" in md


def test_a_bad_preset_is_refused(tmp_path):
    bad = tmp_path / "p.yaml"
    bad.write_text("paper_conditions:\n  overrides:\n    torque_controller:\n      gains.nope: 1\n")
    with pytest.raises(ParameterError, match="nope"):
        load_paper_conditions(bad)
    bad.write_text("paper_conditions:\n  window:\n    settle: 0.0\n")
    with pytest.raises(ParameterError, match="settle"):
        load_paper_conditions(bad)
    bad.write_text("paper_conditions:\n  hold_s: -1.0\n")
    with pytest.raises(ParameterError, match="hold_s"):
        load_paper_conditions(bad)


def test_within_factor():
    assert within_factor(14.0, 7.0) and within_factor(3.5, 7.0)
    assert not within_factor(14.1, 7.0) and not within_factor(3.4, 7.0)
    assert not within_factor(float("nan"), 7.0)


def _paper_hand_force_in_qp(pinned: bool) -> np.ndarray:
    """The paper QP's hand force (N, world) after 0.2 s of ticks at rest in the reach
    posture with the hand measured pressing 10 N (the contact on, the ramp done)."""
    from primitive_wbc import robot
    from wbc_controller_pkg.controller import WholeBodyController

    cfg = replace(load_controller_config(), mode="paper", hand_paper_pinned=pinned)
    c = WholeBodyController(cfg)
    qj = robot.posture_vector(c.joint_names, robot.SEATED_POSTURE)
    qj[c.dyn.joint_index(list(robot.REACH_POSTURE))] = list(robot.REACH_POSTURE.values())
    q, v = c.dyn.neutral_q(qj, (0.0, 0.0, 0.47)), np.zeros(c.nv)
    measured = np.zeros((len(cfg.contacts), 6))
    measured[c.hand, :3] = cfg.contact(cfg.hand).wrench[:3]  # the wall pushes back 10 N
    for k in range(200):
        c.update(k * cfg.dt, q, v, measured)
    assert c.stats.hand_blend == 1.0 and c.stats.fallbacks == 0
    return c.F_qp[c.hand_slice].copy(), np.asarray(cfg.contact(cfg.hand).wrench[:3])


def test_paper_qp_pins_the_hand_to_its_desired_force():
    """Pinned (the default): the QP's hand force is F_d, the supports balance the base.
    Unpinned (Eq. 29's w_F(d) on the hand): the QP leans on the wall, its hand force is off
    F_d by newtons (the slip and lift-off of the issue)."""
    F, F_d = _paper_hand_force_in_qp(True)
    # within 0.01 N: the supports' tangential weight (weights.support_tangential) pulls a little
    assert np.allclose(F, F_d, atol=1e-2), F
    F, F_d = _paper_hand_force_in_qp(False)
    assert np.linalg.norm(F - F_d) > 0.5, F
