"""Issue 3's closed loop on the graph: sim_bridge and torque_controller in the bring-up's
default layout (composed: two nodes of one process, :mod:`primitive_wbc.composed`) or as
separate processes (lock-step, real rclpy, the bring-up's Graph), every run recorded and read
back from its bag with the independent ``mcap`` reader.

- The seated G1 holds its posture for 10 s of sim time in each mode.
- The scripted reach of :func:`wbc_controller_pkg.scenarios.wall_reach` (published on
  ``/reference_trajectory``, as a primitive's motion would be) with the 10 N desired hand
  force: the consistent controller holds it; with the torso 3 kg heavier in the simulation
  only, still within 0.5 %.
- Every run's bag shows, read independently (:mod:`primitive_wbc.loop_check`), that each
  step applied the controller's answer to the state before it: delay 0 everywhere.
- Same inputs, same run: the scripted reach quiet and with every CPU busy gives
  bit-identical ``/robot_state`` series; so does it composed and in separate processes.

Under load (the check the README's testing section describes): run this module while two
``python -c 'while True: pass'`` processes keep both cores busy; it must pass the same.

The same scenarios run in-process in test_wbc_closed_loop.py and bench_wall_contact.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from primitive_wbc.graph_runs import busy_load, reach_trajectory, run_scripted, scripted_graph
from primitive_wbc.loop_check import check_bag, compare_states, state_series

pytest.importorskip("pybullet")

HOLD_S = 10.0  # s of sim time, posture hold
REACH_S = 7.5  # s of sim time, the scripted reach and press (as scenarios.run_wall_contact)
SAME_RUN_S = 2.0  # s of sim time, the same-inputs-same-run check (the reach is under way)


def _graph(tmp_path, name: str, mode: str, extra_mass: float = 0.0, layout: str = "composed"):
    return scripted_graph(
        tmp_path / "bags", name, mode, extra_mass, layout, log_dir=tmp_path / f"logs_{name}"
    )


def _run(graph, sim_s: float, trajectory=None) -> None:
    run_scripted(graph, sim_s, trajectory)


def _assert_lockstep(bag) -> None:
    """From the bag alone: every step applied the controller's answer to the state before
    it (delay 0), its torque is that recorded command's, no step is missing."""
    r = check_bag(bag)
    assert r.ok and r.max_delay_steps == 0 and r.steps_without_command == 0, r
    assert r.steps_with_command == r.steps


def _robot_states(bag) -> tuple[np.ndarray, np.ndarray]:
    """(t (K,), q (K, 36)) of every step in the bag, from :func:`primitive_wbc.report.read_run`."""
    from primitive_wbc.report import read_run

    trace = read_run(bag)
    keep = np.r_[True, np.diff(trace.t) > 0]  # the idle re-publications repeat a state
    return trace.t[keep], trace.q[keep]


def _diagnostics_fallbacks(bag) -> int:
    from primitive_wbc.report import last_diagnostics

    last = last_diagnostics(bag)
    return 0 if last is None else int(last.fallbacks)


@pytest.mark.parametrize("mode", ["consistent", "paper", "pd"])
def test_seated_posture_held_10_s_across_processes(tmp_path, mode):
    from wbc_controller_pkg.scenarios import _tilt

    graph = _graph(tmp_path, f"hold_{mode}", mode)
    with graph:
        _run(graph, HOLD_S)
    t, q = _robot_states(graph.bag_path)
    assert t[-1] >= HOLD_S - 0.01
    assert np.allclose(np.diff(t), 1e-3)  # every 1 ms step recorded
    q0, qe = q[0], q[-1]
    assert np.linalg.norm(qe[:3] - q0[:3]) < 0.02  # m, base drift
    assert _tilt(q0, qe) < 0.1  # rad
    # rad, over the whole run, as in-process (issue 11: 0.05 in the QP modes)
    assert np.abs(q[:, 7:] - q0[7:]).max() < {"consistent": 0.05, "paper": 0.05, "pd": 0.1}[mode]
    assert _diagnostics_fallbacks(graph.bag_path) == 0
    _assert_lockstep(graph.bag_path)


_REACH = None


def _reach_trajectory():
    """The scripted reach (the same message for every run of the module)."""
    global _REACH
    if _REACH is None:
        _REACH = reach_trajectory()
    return _REACH


@pytest.mark.parametrize("extra_mass", [0.0, 3.0])
def test_consistent_holds_10_N_on_the_wall_across_processes(tmp_path, extra_mass):
    from primitive_wbc.contact_stats import contact_statistics
    from primitive_wbc.report import read_run

    name = f"reach_{extra_mass:g}kg"
    graph = _graph(tmp_path, name, "consistent", extra_mass)
    with graph:
        _run(graph, REACH_S, _reach_trajectory())
    trace = read_run(graph.bag_path)
    stats = contact_statistics(trace.t, trace.force_wall, 10.0)
    print(name, {k: stats[k] for k in stats if k.startswith(("force", "first"))})  # pytest -s
    assert stats["contact"], "the hand never touched the wall"
    # the bag carries the wall's share of the hand force (the force plate): the scripted
    # reach meets nothing but the wall, so it is all of it
    assert trace.wall_share is not None
    assert np.abs(trace.wall_share[:, 0]).max() > 5.0  # N
    np.testing.assert_allclose(trace.wall_share, trace.force_wall, atol=1e-9)
    assert _diagnostics_fallbacks(graph.bag_path) == 0
    _assert_lockstep(graph.bag_path)
    if extra_mass == 0.0:
        assert stats["force_mean_error_pct"] < 0.1, stats
        assert stats["force_std_pct"] < 1.0, stats
        assert stats["first_contact_peak_ratio"] < 2.0, stats
    else:  # the model is 3 kg wrong: the closed force loop holds it
        assert stats["force_mean_error_pct"] < 0.5, stats


def test_same_inputs_same_run_quiet_and_under_load(tmp_path):
    """Two lock-step runs of the scripted reach, one as the machine is and one with every CPU
    kept busy by other processes: the recorded /robot_state series are bit-identical (the
    stamped lock-step makes a run a function of its inputs, not of the machine's timing)."""
    series = {}
    for name in ("quiet", "loaded"):
        graph = _graph(tmp_path, name, "consistent")
        with graph:
            if name == "quiet":
                _run(graph, SAME_RUN_S, _reach_trajectory())
            else:
                with busy_load():
                    _run(graph, SAME_RUN_S, _reach_trajectory())
        _assert_lockstep(graph.bag_path)
        series[name] = state_series(graph.bag_path)
    same = compare_states(series["quiet"], series["loaded"])
    assert same["states_compared"] >= SAME_RUN_S * 1000, same
    assert same["identical"], same


def test_composed_and_separate_layouts_same_run(tmp_path):
    """The scripted reach with sim_bridge and torque_controller in one process (the direct
    handoff) and in two (DDS messages): the same stamped lock-step, so the bags show delay 0
    on every step and bit-identical /robot_state series."""
    series = {}
    for layout in ("composed", "separate"):
        graph = _graph(tmp_path, layout, "consistent", layout=layout)
        with graph:
            names = [p.spec.name for p in graph.procs]
            _run(graph, SAME_RUN_S, _reach_trajectory())
        # composed: the recorder is a node of the loop's process
        expected = (
            ["loop"] if layout == "composed" else ["recorder", "sim_bridge", "torque_controller"]
        )
        assert names == expected
        _assert_lockstep(graph.bag_path)
        series[layout] = state_series(graph.bag_path)
    same = compare_states(series["composed"], series["separate"])
    assert same["states_compared"] >= SAME_RUN_S * 1000, same
    assert same["identical"], same
