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


def main(args=None) -> int:
    ns = _parser().parse_args(args)
    try:
        request_dict = {} if ns.command == "list" else build_request_dict(ns)
    except (ValueError, OSError, yaml.YAMLError) as exc:
        print(f"primitive_wbc_goal: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, QoSProfile

    from primitive_wbc_interfaces.msg import ControllerDiagnostics
    from primitive_wbc_interfaces.srv import ListPrimitives, Synthesize

    rclpy.init()
    node = rclpy.create_node("primitive_wbc_goal")
    try:
        if ns.command == "list":
            client = node.create_client(ListPrimitives, topics.LIST_PRIMITIVES)
            request = ListPrimitives.Request()
        else:
            client = node.create_client(Synthesize, topics.SYNTHESIZE)
            try:
                request = set_message_fields(Synthesize.Request(), request_dict)
            except ValueError as exc:
                print(f"primitive_wbc_goal: bad request: {exc}", file=sys.stderr)
                return 2
        if not client.wait_for_service(timeout_sec=ns.timeout):
            print(
                f"primitive_wbc_goal: no service {client.srv_name} after {ns.timeout} s",
                file=sys.stderr,
            )
            return 1
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=ns.timeout)
        if not future.done():
            print("primitive_wbc_goal: no answer", file=sys.stderr)
            return 1
        response = future.result()
        answer = message_to_dict(response)
        if ns.command != "list":
            trajectory = answer.pop("trajectory")
            answer["trajectory"] = {
                "joint_names": len(trajectory["joint_names"]),
                "points": len(trajectory["points"]),
            }
        print(yaml.safe_dump(answer, sort_keys=False), end="")
        if ns.command == "list":
            return 0
        if not response.success:
            return 1
        if not request.execute or not response.trajectory.points:
            return 0
        duration = response.trajectory.points[-1].time_from_start
        duration_s = duration.sec + 1e-9 * duration.nanosec
        return _follow_execution(
            node, duration_s, ns.timeout, ControllerDiagnostics, QoSProfile, DurabilityPolicy
        )
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _follow_execution(node, duration_s, timeout, diag_type, qos_type, durability) -> int:
    """Print the controller's progress along the trajectory until it has been executed."""
    import rclpy

    last: dict = {}

    def diagnostics_callback(msg) -> None:
        last["msg"] = msg

    node.create_subscription(
        diag_type, topics.CONTROLLER_DIAGNOSTICS, diagnostics_callback, qos_type(depth=10)
    )
    wall_start = time.monotonic()
    shown = -1.0
    started = False
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.1)
        msg = last.get("msg")
        if msg is None:
            if time.monotonic() - wall_start > timeout:
                print("primitive_wbc_goal: no controller diagnostics", file=sys.stderr)
                return 1
            continue
        t = msg.trajectory_time_s
        started = started or 0.0 <= t < duration_s
        if t - shown >= 0.25 or t >= duration_s:
            shown = t
            hand = next((c for c in msg.contacts if c.name == "right_hand_contact"), None)
            force = f", hand force {hand.measured.force.x:+.2f} N" if hand is not None else ""
            pct = 100.0 * max(0.0, min(t, duration_s)) / duration_s if duration_s else 100.0
            print(
                f"  executing: {pct:5.1f} % (t = {t:5.2f} / {duration_s:.2f} s{force}, "
                f"fallbacks {msg.fallbacks})",
                flush=True,
            )
        if started and t >= duration_s:
            return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
