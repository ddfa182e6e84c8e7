"""``primitive_wbc_loop_check``: the lock-step pairing of a recorded run, step by step.

From a bag alone (the ``mcap`` package's reader and ROS 2 decoder, independent of the nodes'
own CDR code), for every physics step: which ``/joint_commands`` message was applied in it
and how late it was. The step that ends at state k + 1 (stamp (k + 1) dt) applied the command
whose header stamp ``/robot_state``'s ``loop.command_stamp`` names; its delay is

    delay = (stamp of state k + 1 - dt - command stamp) / dt   (steps; 0 in lock-step)

and the check does not take the bridge's word for it: the applied torque (the state's
``joint_state.effort``) must equal, joint by joint, the effort of a recorded command with
that stamp (clipped to the URDF effort limits, as the bridge clips), and the bridge's own
``loop.delay_steps`` must agree. A state whose step applied no command (the bridge's safe
torque, ``delay_steps`` -1) is counted apart.

Also reported: the commands recorded that were never applied (the bridge's ignored ones:
duplicates, stray publishers, late ones) and, for two bags, whether their ``/robot_state``
series are the same (:func:`compare_states`).

Pure Python: no rclpy import.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from primitive_wbc import robot, topics

_NS = 1_000_000_000


def _ns(stamp) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def _mcap_file(bag: Path | str) -> Path:
    bag = Path(bag)
    files = sorted(bag.glob("*.mcap")) if bag.is_dir() else [bag]
    if not files or not files[0].is_file():
        raise FileNotFoundError(f"no .mcap file in {bag}")
    return files[0]


def decoded_messages(path: Path | str, wanted: list[str], log_time_order: bool = True):
    """(topic, decoded message or None) of the ``wanted`` topics of an MCAP file, decoded by
    the ``mcap`` ROS 2 decoder one by one: a recorded message that is no valid message of its
    type (a peer's garbage, recorded as received) gives None instead of ending the read."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    factory, decoders = DecoderFactory(), {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(
            topics=wanted, log_time_order=log_time_order
        ):
            if channel.id not in decoders:
                decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            try:
                msg = decoders[channel.id](message.data)
            except Exception:  # noqa: BLE001 (any decoding error: the message is garbage)
                msg = None
            yield channel.topic, msg


@dataclass
class LoopReport:
    """The pairing of one recorded run (see the module docstring)."""

    bag: str
    steps: int  # states recorded after the first (each is the result of one step)
    steps_with_command: int  # steps that applied a recorded command
    steps_without_command: int  # steps that applied the bridge's safe torque
    max_delay_steps: int  # largest reconstructed delay (-1: no step applied a command)
    delay_histogram: dict[int, int]  # delay (steps) -> number of steps
    torque_mismatches: int  # steps whose applied torque is no recorded command's
    unmatched_stamps: int  # steps whose command stamp no recorded command carries
    bridge_disagrees: int  # steps whose loop.delay_steps differs from the reconstruction
    missing_steps: int  # gaps in the recorded state stamps (a step not recorded)
    commands_recorded: int
    commands_not_applied: int  # recorded commands whose stamp no step applied, or copies
    ignored_commands: int  # the bridge's count at the last state
    rejected_commands: int
    undecodable_messages: int = 0  # recorded states / commands that are no valid message

    @property
    def ok(self) -> bool:
        """Every step is accounted for, its torque is a recorded command's, and none is late
        (lock-step: all delays 0)."""
        return (
            self.torque_mismatches == 0
            and self.unmatched_stamps == 0
            and self.bridge_disagrees == 0
            and self.missing_steps == 0
            and self.max_delay_steps <= 0
        )


def check_bag(bag: Path | str, dt: float = 1e-3, atol: float = 1e-9) -> LoopReport:
    """Reconstruct the per-step delay of a recorded run and check it (module docstring).

    Raises
    ------
    FileNotFoundError
        No ``.mcap`` in ``bag``.
    ValueError
        The bag has no ``/robot_state``.
    """
    path = _mcap_file(bag)
    dt_ns = int(round(dt * _NS))
    limits = None
    states: dict[int, tuple] = {}  # stamp -> (command stamp, bridge delay, effort by name)
    commands: dict[int, list[dict[str, float]]] = {}  # stamp -> efforts by name
    n_commands = 0
    ignored = rejected = undecodable = 0
    for topic, msg in decoded_messages(path, [topics.ROBOT_STATE, topics.JOINT_COMMAND]):
        if msg is None:
            undecodable += 1
            continue
        if topic == topics.JOINT_COMMAND:
            n_commands += 1
            commands.setdefault(_ns(msg.header.stamp), []).append(
                dict(zip(msg.name, msg.effort, strict=False))
            )
            continue
        stamp = _ns(msg.header.stamp)
        ignored, rejected = int(msg.loop.ignored_commands), int(msg.loop.rejected_commands)
        if stamp in states:  # an idle re-publication of the same state
            continue
        if limits is None:
            model = robot.load_pinocchio_model()
            limits = dict(zip(robot.joint_names(model), robot.joint_limits(model)[2], strict=True))
        effort = dict(zip(msg.joint_state.name, msg.joint_state.effort, strict=True))
        states[stamp] = (_ns(msg.loop.command_stamp), int(msg.loop.delay_steps), effort)
    if not states:
        raise ValueError(f"{path}: no {topics.ROBOT_STATE} messages")
    stamps = sorted(states)
    histogram: dict[int, int] = {}
    with_cmd = without = mismatches = unmatched = disagree = 0
    applied: set[int] = set()
    for stamp in stamps[1:]:
        command_stamp, bridge_delay, effort = states[stamp]
        if bridge_delay < 0:
            without += 1
            histogram[-1] = histogram.get(-1, 0) + 1
            continue
        with_cmd += 1
        delay = (stamp - dt_ns - command_stamp) // dt_ns
        histogram[delay] = histogram.get(delay, 0) + 1
        disagree += delay != bridge_delay
        candidates = commands.get(command_stamp)
        if not candidates:
            unmatched += 1
            continue
        applied.add(command_stamp)
        if not any(_same_torque(effort, c, limits, atol) for c in candidates):
            mismatches += 1
    missing = int(np.sum(np.diff(stamps) // dt_ns - 1))
    not_applied = sum(len(v) for k, v in commands.items() if k not in applied) + sum(
        len(commands[k]) - 1 for k in applied
    )
    delays = [d for d in histogram if d >= 0]
    return LoopReport(
        bag=str(path),
        steps=len(stamps) - 1,
        steps_with_command=with_cmd,
        steps_without_command=without,
        max_delay_steps=max(delays) if delays else -1,
        delay_histogram=dict(sorted(histogram.items())),
        torque_mismatches=mismatches,
        unmatched_stamps=unmatched,
        bridge_disagrees=disagree,
        missing_steps=missing,
        commands_recorded=n_commands,
        commands_not_applied=not_applied,
        ignored_commands=ignored,
        rejected_commands=rejected,
        undecodable_messages=undecodable,
    )


def _same_torque(applied: dict, command: dict, limits: dict, atol: float) -> bool:
    if set(command) != set(applied):
        return False
    return all(
        abs(applied[n] - min(max(command[n], -limits[n]), limits[n])) <= atol for n in applied
    )


def state_series(bag: Path | str) -> dict[int, np.ndarray]:
    """stamp (ns) -> the physical content of that ``/robot_state``: joint positions,
    velocities and efforts by the message's order, base pose and twist, every contact
    wrench, as one float64 vector (the first message of each stamp)."""
    out: dict[int, np.ndarray] = {}
    for _, msg in decoded_messages(_mcap_file(bag), [topics.ROBOT_STATE]):
        if msg is None:
            continue
        stamp = _ns(msg.header.stamp)
        if stamp in out:
            continue
        js, b = msg.joint_state, msg.base
        p, o = b.pose.pose.position, b.pose.pose.orientation
        lin, ang = b.twist.twist.linear, b.twist.twist.angular
        wr = [
            x
            for w in msg.contacts.wrenches
            for x in (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z)
        ]
        out[stamp] = np.array(
            [*js.position, *js.velocity, *js.effort, p.x, p.y, p.z, o.x, o.y, o.z, o.w]
            + [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z, *wr]
        )
    return out


def compare_states(a: dict[int, np.ndarray], b: dict[int, np.ndarray]) -> dict:
    """Two runs' :func:`state_series` over the stamps both recorded: the number compared,
    whether they are bit-identical, the largest absolute difference and the first stamp
    (s) at which they differ (None if none)."""
    common = sorted(set(a) & set(b))
    first = None
    worst = 0.0
    for stamp in common:
        diff = (
            float(np.max(np.abs(a[stamp] - b[stamp]))) if len(a[stamp]) == len(b[stamp]) else np.inf
        )
        if diff > 0.0 and first is None:
            first = stamp / _NS
        worst = max(worst, diff)
    return {
        "states_compared": len(common),
        "identical": first is None and bool(common),
        "max_abs_diff": worst,
        "first_difference_s": first,
    }


def main(argv: list[str] | None = None) -> int:
    """Console script: the pairing report of each bag (exit 1 if a bag fails the check)."""
    p = argparse.ArgumentParser(prog="primitive_wbc_loop_check", description=__doc__.split("\n")[0])
    p.add_argument("bags", nargs="+", type=Path, help="bag directories (or .mcap files)")
    p.add_argument("--json", action="store_true", help="print the reports as JSON")
    ns = p.parse_args(argv)
    status = 0
    for bag in ns.bags:
        try:
            r = check_bag(bag)
        except (FileNotFoundError, ValueError) as e:
            print(f"primitive_wbc_loop_check: {e}", file=sys.stderr)
            status = 2
            continue
        except Exception as e:  # noqa: BLE001 (a damaged file: one line, see bag_info)
            print(
                f"primitive_wbc_loop_check: {bag}: unreadable ({type(e).__name__}: {e}); "
                "primitive_wbc_bag_info shows where it is damaged",
                file=sys.stderr,
            )
            status = 2
            continue
        if ns.json:
            print(json.dumps(asdict(r) | {"ok": r.ok}))
        else:
            print(
                f"{r.bag}: {r.steps} steps, {r.steps_with_command} with a recorded command, "
                f"{r.steps_without_command} with the safe torque; delay (steps) "
                f"{r.delay_histogram}, max {r.max_delay_steps}; torque mismatches "
                f"{r.torque_mismatches}, unmatched stamps {r.unmatched_stamps}, bridge "
                f"disagrees {r.bridge_disagrees}, missing steps {r.missing_steps}; commands "
                f"recorded {r.commands_recorded}, not applied {r.commands_not_applied} "
                f"(bridge: {r.ignored_commands} ignored, {r.rejected_commands} invalid), "
                f"undecodable messages {r.undecodable_messages}: " + ("OK" if r.ok else "FAILED")
            )
        status = max(status, 0 if r.ok else 1)
    return status


if __name__ == "__main__":
    sys.exit(main())
