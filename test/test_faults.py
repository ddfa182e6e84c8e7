"""The quick cases of the fault suite (issue 10, :mod:`primitive_wbc.faults`) on the real
graph: each case must meet every goal (no node death, safe, recovered within 100 ms of sim
time, nothing lost, no traceback, a bad input refused), measured from the recorded bag by
the mcap reader. The long cases (kill -9 and restart of each node, the recorder's signals)
run in ``bench/bench_faults.py``.

A case that needs work not on this branch is xfail(strict=True) with what it waits for: it
must start passing when that work is merged (then the mark goes).
"""

from __future__ import annotations

import pytest

from primitive_wbc import faults

SESSION = [c for c in faults.session_cases() if c.quick]
PROCESS = [c for c in faults.process_cases() if c.quick]


def _param(case: faults.Case):
    marks = [pytest.mark.xfail(strict=True, reason=case.missing)] if case.missing else []
    return pytest.param(case.name, marks=marks, id=case.name)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """One graph, every quick session case injected in turn, then the Ctrl-C stop."""
    work = tmp_path_factory.mktemp("faults")
    results = faults.run_session(SESSION, work)
    return {r.name: r for r in results}, work


def _explain(r: faults.Result) -> str:
    return (
        f"{r.name}: {r.happened}; refused {r.refused}, deaths {r.node_deaths}, unsafe "
        f"{r.unsafe} (tilt {r.max_tilt_deg:.2f} deg, rate {r.max_joint_rate:.2f} rad/s, "
        f"effort {r.max_effort_ratio:.2f} x limit), recovery {r.recovery_ms_sim} ms, lost "
        f"{r.messages_lost}, tracebacks {r.tracebacks}, states {r.states}"
    )


@pytest.mark.parametrize("name", [_param(c) for c in SESSION])
def test_session_case_meets_the_goals(session, name):
    results, _ = session
    r = results[name]
    assert r.states > 50, f"the case's window holds no run: {_explain(r)}"
    assert r.ok, _explain(r)


def test_ctrl_c_of_every_node_is_clean_and_loses_nothing(session):
    results, _ = session
    r = results["ctrl_c_every_node"]
    assert r.ok, _explain(r) + f" {r.extra}"


def test_seated_robot_stays_seated_without_commands(tmp_path):
    """sim_bridge in real time and no controller: 3 s on the bridge's safe hold alone (its
    former damping-only torque: tilt 59 deg, a joint at 10.3 rad/s)."""
    r = faults.run_without_controller(tmp_path)
    # real time at 1 kHz: a loaded machine's recorder falls behind and loses the end of the
    # 3 s (DDS history; 0.98 s recorded with two benchmarks beside the test run): what it
    # recorded must still cover half a second of the hold
    assert r.states > 100 and r.extra["sim_span_s"] > 0.5, _explain(r) + f" {r.extra}"
    assert r.ok, _explain(r)


def test_measures_can_fail():
    """The measures see what they must: a tilted base, a fast joint, a lost step, a
    fallback that never ends."""
    w = faults.Window()
    s = 1_000_000
    w.states = [(k * s, 0.0, 0.0, 0.1, True, (k - 1) * s) for k in range(1, 5)]
    w.diags = [(2 * s, 10, 0, 0, 0.01)]
    ok = faults.measure(w, None, {k * s for k in range(5)})
    assert not ok["unsafe"] and ok["messages_lost"] == 0 and ok["recovery_ms_sim"] == 0.0
    w.states[2] = (3 * s, 6.0, 0.0, 0.1, True, 2 * s)  # 6 deg
    assert faults.measure(w, None, {k * s for k in range(5)})["unsafe"]
    w.states[2] = (3 * s, 0.0, 11.0, 0.1, True, 2 * s)  # 11 rad/s
    assert faults.measure(w, None, {k * s for k in range(5)})["unsafe"]
    w.states[2] = (3 * s, 0.0, 0.0, 1.01, True, 2 * s)  # beyond the effort limit
    assert faults.measure(w, None, {k * s for k in range(5)})["unsafe"]
    w.states[2] = (3 * s, 0.0, 0.0, 0.1, True, 2 * s)
    del w.states[1]  # a step missing, and its command
    assert faults.measure(w, None, {k * s for k in range(5)})["messages_lost"] == 1
    assert faults.measure(w, None, {0, s, 3 * s})["messages_lost"] == 2
    w.diags = [(2 * s, 10, 1, 0, 0.01), (52 * s, 60, 2, 0, 0.01), (102 * s, 110, 2, 0, 0.01)]
    rec = faults.measure(w, (0, 5, 0, 0, 0.01), {k * s for k in range(5)})["recovery_ms_sim"]
    assert rec == pytest.approx(101.0)
    rec = faults.measure(w, (0, 5, 0, 0, 0.01), set(), t_fault_ns=51 * s)["recovery_ms_sim"]
    assert rec == pytest.approx(51.0)  # from the injection's sim time when it is known
    w.diags = [(2 * s, 10, 1, 0, 0.01), (52 * s, 60, 2, 0, 0.01)]
    assert faults.measure(w, (0, 5, 0, 0, 0.01), set())["recovery_ms_sim"] is None
    assert faults.tilt_deg(0.0, 0.0, 0.0, 1.0) == 0.0
    assert faults.tilt_deg(*[0.0, (0.5**0.5), 0.0, 0.5**0.5]) == pytest.approx(90.0)


@pytest.mark.parametrize("name", [_param(c) for c in PROCESS])
def test_process_case_refuses_with_one_clear_line(session, name):
    _, work = session
    bag = work / "bags" / "faults_session"
    case = next(c for c in faults.process_cases(bag) if c.name == name)
    r = faults.run_process_case(case, work)
    assert r.refused is True and r.tracebacks == 0, _explain(r)


def test_loop_check_reads_past_a_garbage_message(tmp_path):
    """A peer's garbage on a recorded topic (the state_garbage case records four) is skipped
    as None by ``loop_check.decoded_messages``; the mcap reader's own decoder raised on it and
    ended ``primitive_wbc_loop_check`` with a traceback."""
    from mcap.writer import Writer
    from mcap_ros2.writer import Writer as Ros2Writer

    from primitive_wbc.loop_check import decoded_messages

    path = tmp_path / "garbage.mcap"
    with open(path, "wb") as f:
        ros2 = Ros2Writer(f)
        schema = ros2.register_msgdef("std_msgs/msg/String", "string data")
        ros2.write_message("/robot_state", schema, {"data": "before"}, log_time=1)
        raw: Writer = ros2._writer
        channel = next(iter(ros2._channel_ids.values()))
        raw.add_message(channel, log_time=2, data=b"\x00\x01", publish_time=2)
        ros2.write_message("/robot_state", schema, {"data": "after"}, log_time=3)
        ros2.finish()
    got = [None if m is None else m.data for _, m in decoded_messages(path, ["/robot_state"])]
    assert got == ["before", None, "after"]
