"""``primitive_wbc_goal``: send a new goal to the primitive server, as ``ros2 service call`` would.

Examples
--------
Touch the wall at a point (m, world frame) with the right hand::

    primitive_wbc_goal touch 0.63 -0.20 0.62

A goal posture on some joints (rad) at the last frame::

    primitive_wbc_goal posture right_shoulder_pitch_joint=-1.2 right_elbow_joint=1.0

Any request written as for ``ros2 service call`` (YAML file or inline)::

    primitive_wbc_goal --request request.yaml
    primitive_wbc_goal --request "{primitive: touch_right_hand, duration: 3.0}"

The answer is printed; with ``execute`` (the default) the command then follows the
controller's diagnostics until the motion has been executed, showing its progress.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import yaml

from primitive_wbc import topics
from primitive_wbc.msg_yaml import message_to_dict, set_message_fields

DEFAULT_PRIMITIVE = "touch_right_hand"


def build_request_dict(args: argparse.Namespace) -> dict:
    """The Synthesize request of the command line, as the YAML mapping ros2 service call takes."""
    if args.request is not None:
        text = args.request
        path = Path(text)
        if len(text) < 4096 and path.is_file():
            text = path.read_text()
        request = yaml.safe_load(text)
        if not isinstance(request, dict):
            raise ValueError(f"--request must be a YAML mapping, got {request!r}")
        return request
    request: dict = {"primitive": args.primitive, "execute": not args.no_execute}
    if args.duration is not None:
        request["duration"] = args.duration
    if args.command == "touch":
        x, y, z = args.point
        request["goals"] = [
            {"frame": args.frame, "link": args.link, "point": {"x": x, "y": y, "z": z}}
        ]
    elif args.command == "posture":
        names, positions = [], []
        for item in args.joints:
            name, sep, value = item.partition("=")
            if not sep:
                raise ValueError(f"posture goals are joint=angle (rad), got '{item}'")
            names.append(name)
            positions.append(float(value))
        request["goals"] = [{"frame": args.frame, "joint_names": names, "positions": positions}]
    return request


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="primitive_wbc_goal", description=__doc__.split("\n")[0])
    p.add_argument("--request", help="a Synthesize request: YAML file or inline YAML")
    p.add_argument("--primitive", default=DEFAULT_PRIMITIVE)
    p.add_argument("--duration", type=float, help="s (default: the primitive's own)")
    p.add_argument("--frame", type=int, default=-1, help="goal frame (default: last)")
    p.add_argument("--link", default="right_hand_contact", help="link placed by a touch goal")
    p.add_argument("--no-execute", action="store_true", help="synthesize only")
    p.add_argument("--timeout", type=float, default=60.0, help="s to wait for the server")
    sub = p.add_subparsers(dest="command")
    t = sub.add_parser("touch", help="touch a point (x y z, m, world) with the hand")
    t.add_argument("point", nargs=3, type=float)
    q = sub.add_parser("posture", help="goal posture: joint=angle (rad) ...")
    q.add_argument("joints", nargs="+")
    sub.add_parser("list", help="list the server's primitives")
    return p


def call_service(node, srv_type, name: str, request, timeout: float):
    """Call a service from ``node`` and return its response.

    Raises
    ------
    TimeoutError
        When the service does not appear, or does not answer, within ``timeout`` s.
    """
    import rclpy

    client = node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"no service {name} after {timeout} s")
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
        if not future.done():
            raise TimeoutError(f"{name}: no answer after {timeout} s")
        return future.result()
    finally:
        node.destroy_client(client)


def _seconds(t) -> float:
    """A builtin_interfaces Time or Duration, s."""
    return t.sec + 1e-9 * t.nanosec


def trajectory_duration_s(trajectory) -> float:
    """Duration of a JointTrajectory, s (time_from_start of its last point)."""
    if not trajectory.points:
        return 0.0
    return _seconds(trajectory.points[-1].time_from_start)


def trajectory_start_s(trajectory) -> float | None:
    """The stamped start of a JointTrajectory, s (None: unstamped, "from now")."""
    s = trajectory.header.stamp
    return _seconds(s) if (s.sec or s.nanosec) else None


def follow_execution(
    node,
    until_s: float,
    timeout: float,
    progress=print,
    hand_link: str = "right_hand_contact",
    start_s: float | None = None,
) -> bool:
    """Follow the controller's diagnostics until its trajectory time reaches ``until_s``.

    ``start_s``: the trajectory's stamped start (s of sim time, its ``header.stamp``). A
    report then counts as this trajectory's when its time into the trajectory is its stamp
    minus ``start_s``, so a subscription matched late (the motion already past ``until_s``
    at the first report) still sees it done. Without it, the motion must be seen under way.

    Reports progress (every 0.25 s of trajectory time) through ``progress``. Returns False
    when no diagnostics arrive for ``timeout`` s of wall time, when the motion has not
    started ``timeout`` s after the first of them (the controller refused it: one delivered
    when it was already under way and far from the robot is held, not joined), or when the
    controller drops the motion (its reference re-anchored at the measured posture after
    failed solves).
    """
    import rclpy

    from primitive_wbc_interfaces.msg import ControllerDiagnostics

    last: dict = {}

    def diagnostics_callback(msg) -> None:
        last["msg"] = msg
        last["wall"] = time.monotonic()

    sub = node.create_subscription(
        ControllerDiagnostics, topics.CONTROLLER_DIAGNOSTICS, diagnostics_callback, 10
    )
    try:
        last["wall"] = time.monotonic()
        first_wall = None
        shown = -1.0
        started = False
        reanchors = None
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
            if time.monotonic() - last["wall"] > timeout:
                progress(f"no controller diagnostics for {timeout} s")
                return False
            msg = last.get("msg")
            if msg is None:
                continue
            first_wall = first_wall or last["wall"]
            if not started and time.monotonic() - first_wall > timeout:
                progress(f"the controller did not start the motion within {timeout} s")
                return False
            if reanchors is None:
                reanchors = msg.reanchors
            elif msg.reanchors > reanchors:
                progress(
                    f"the controller dropped the motion: {msg.fallbacks} failed solves, "
                    "reference re-anchored at the measured posture"
                )
                return False
            t = msg.trajectory_time_s
            if start_s is None:
                started = started or 0.0 <= t < until_s
            else:
                stamp = _seconds(msg.header.stamp)
                started = started or (t >= 0.0 and abs(stamp - start_s - t) < 1e-3)
            if t - shown >= 0.25 or (started and t >= until_s):
                shown = t
                hand = next((c for c in msg.contacts if c.name == hand_link), None)
                force = ""
                if hand is not None:
                    force = f", hand |F| {_norm(hand.measured.force):6.2f} N"
                pct = 100.0 * max(0.0, min(t, until_s)) / until_s if until_s > 0 else 100.0
                progress(
                    f"  executing: {pct:5.1f} % (t = {t:5.2f} / {until_s:.2f} s{force}, "
                    f"QP fallbacks {msg.fallbacks})"
                )
            if started and t >= until_s:
                return True
        return False
    finally:
        node.destroy_subscription(sub)


def wait_for_sim_time(node, t_s: float, timeout: float) -> bool:
    """Spin ``node`` until ``/clock`` reaches ``t_s`` (s); False after ``timeout`` s (wall)."""
    import rclpy
    from rosgraph_msgs.msg import Clock

    now = {"t": -1.0}

    def clock_callback(msg) -> None:
        now["t"] = _seconds(msg.clock)

    sub = node.create_subscription(Clock, topics.CLOCK, clock_callback, 10)
    try:
        deadline = time.monotonic() + timeout
        while rclpy.ok() and now["t"] < t_s:
            if time.monotonic() > deadline:
                return False
            rclpy.spin_once(node, timeout_sec=0.05)
        return now["t"] >= t_s
    finally:
        node.destroy_subscription(sub)


def _norm(v) -> float:
    return (v.x * v.x + v.y * v.y + v.z * v.z) ** 0.5


def main(args=None) -> int:
    ns = _parser().parse_args(args)
    try:
        request_dict = {} if ns.command == "list" else build_request_dict(ns)
    except (ValueError, OSError, yaml.YAMLError) as exc:
        print(f"primitive_wbc_goal: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException

    from primitive_wbc_interfaces.srv import ListPrimitives, Synthesize

    try:
        if ns.command == "list":
            srv_type, name, request = (
                ListPrimitives,
                topics.LIST_PRIMITIVES,
                ListPrimitives.Request(),
            )
        else:
            srv_type, name = Synthesize, topics.SYNTHESIZE
            request = set_message_fields(Synthesize.Request(), request_dict)
    except ValueError as exc:
        print(f"primitive_wbc_goal: bad request: {exc}", file=sys.stderr)
        return 2

    rclpy.init()
    node = rclpy.create_node("primitive_wbc_goal")
    try:
        response = call_service(node, srv_type, name, request, ns.timeout)
        answer = message_to_dict(response)
        if ns.command != "list":
            trajectory = answer.pop("trajectory")
            answer["trajectory"] = {
                "joint_names": len(trajectory["joint_names"]),
                "points": len(trajectory["points"]),
                "duration_s": trajectory_duration_s(response.trajectory),
            }
        print(yaml.safe_dump(answer, sort_keys=False), end="", flush=True)
        if ns.command == "list":
            return 0
        if not response.success:
            return 1
        if not request.execute or not response.trajectory.points:
            return 0
        duration_s = trajectory_duration_s(response.trajectory)
        done = follow_execution(
            node,
            duration_s,
            ns.timeout,
            lambda s: print(s, flush=True),
            start_s=trajectory_start_s(response.trajectory),
        )
        return 0 if done else 1
    except TimeoutError as exc:
        print(f"primitive_wbc_goal: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
