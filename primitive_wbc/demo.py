"""``primitive_wbc_demo`` (``make demo``): the paper's experiment on the whole graph.

1. The embedded default primitive library (built from the bundled real mocap on first use).
2. Fig. 4 on our data: the right-hand touch primitive with no goal, a low and a high touch
   target; leave-one-out recognition over the library's demonstrations.
3. For each target (low, high) and controller (``paper``, ``consistent``, ``pd``): bring up
   sim_bridge and torque_controller (composed in one process, ``--layout separate``: each in
   its own), primitive_server and the recorder (lock-step at 1 kHz in sim time), ask the
   server for the touch ("touch the wall here"), let the controller execute it and hold the
   contact, stop the graph (the bag is closed), and read the bag back with the independent
   mcap reader.
4. For each target, a ``paper_conditions`` run: the preset of
   ``config/presets/paper_conditions.yaml`` (:mod:`primitive_wbc.paper_conditions`: the
   paper's controller under the conditions of its Table 1 as far as they are known); the
   runs of step 3 are "same conditions as ours".
5. The report: ``results/paper_experiment.json``, ``results/paper_experiment.md`` with the
   paper's Table 1 beside ours, Fig. 4 and Fig. 6 (hand force over time) as PNGs.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from primitive_wbc import report, topics
from primitive_wbc.bringup import Graph, default_specs, with_params
from primitive_wbc.paper_conditions import (
    FACTOR,
    PAPER_FORCE_QP,
    PaperConditions,
    load_paper_conditions,
    within_factor,
)
from primitive_wbc.params import load_params
from primitive_wbc.ros_env import use_isolated_ros_env

log = logging.getLogger("primitive_wbc.demo")

MODES = ("paper", "consistent", "pd")
#: The run under the paper's conditions (config/presets/paper_conditions.yaml), after the MODES.
PAPER_CONDITIONS = "paper_conditions"
RUNS = (*MODES, PAPER_CONDITIONS)
#: Outward normal of the wall (towards the robot), world: touches end in a guarded approach.
WALL_NORMAL = (-1.0, 0.0, 0.0)
MODE_LABELS = {
    "paper": "force (QP, paper)",
    "consistent": "force (QP, consistent)",
    "pd": "PD",
    PAPER_CONDITIONS: "force (QP, paper), paper's conditions",
}


@dataclass(frozen=True)
class Target:
    """A touch target on the wall: the point the hand's contact sphere centre is sent to."""

    name: str
    point: tuple[float, float, float]  # m, world


def wall_targets(press_depth: float = 0.01) -> list[Target]:
    """The low and high touch targets on the wall of ``config/sim_bridge.yaml``.

    Heights are those of our Fig. 4 (``motion_primitive_pkg.figures``), at the lateral
    position where the touch primitive's demonstrations end. The sphere centre is sent
    ``press_depth`` m into the wall, the same reference for every controller (so that the
    position controller presses as the paper's does); the server's guarded approach brings
    it there along the wall normal.
    """
    from motion_primitive_pkg import figures
    from motion_primitive_pkg.goals import ReachIK
    from motion_primitive_pkg.library import default_library
    from primitive_wbc.robot import HAND_CONTACT_RADIUS

    wall_x = float(load_params("sim_bridge")["scene"]["wall"]["x"])
    final_mean = default_library().primitives[figures.TOUCH].hmm.means_[-1]
    y = float(ReachIK().frame_position(final_mean)[1])
    x = wall_x - HAND_CONTACT_RADIUS + press_depth
    return [Target("low", (x, y, figures.LOW_Z)), Target("high", (x, y, figures.HIGH_Z))]


def experiment_specs(
    bag_dir: Path,
    bag_name: str,
    mode: str,
    extra_mass: float = 0.0,
    layout: str = "composed",
    overrides: dict[str, dict] | None = None,
    clearance: bool = True,
):
    """The graph of one run: :func:`bringup.default_specs` (``layout``) with the controller
    in ``mode``, primitive_server's clearance term on if ``clearance`` (off if not, whatever
    config/primitive_server.yaml says), if ``extra_mass`` (kg)
    the robot's torso that much heavier in the simulation only, and ``overrides`` (node ->
    parameter name -> value) on top."""
    specs = default_specs(bag_dir, bag_name, layout=layout)
    specs = with_params(specs, "torque_controller", mode=mode)
    # the arms' links kept clear of the seat, the body and the wall (Eq. 27)
    enabled = "true" if clearance else "false"
    specs = with_params(specs, "primitive_server", **{"clearance.enabled": enabled})
    if extra_mass:
        specs = with_params(specs, "sim_bridge", **{"scene.extra_mass.torso_link": extra_mass})
    for node, params in (overrides or {}).items():
        specs = with_params(specs, node, **params)
    return specs


def _pause(node, client, pause: bool, timeout: float) -> None:
    """Hold (True) or release the lock-step world through ``client`` (``/sim_bridge/pause``,
    std_srvs/SetBool, already discovered: the call is one round trip)."""
    import rclpy
    from std_srvs.srv import SetBool

    future = client.call_async(SetBool.Request(data=pause))
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    if not future.done() or not future.result().success:
        raise RuntimeError(f"{topics.SIM_PAUSE} {pause} failed")


def _controller_log_watch(node, prefix: str) -> dict:
    """Watch ``/rosout`` for torque_controller's log line starting with ``prefix`` (its
    receipt of a trajectory): ``{"seen": bool, "sub": subscription}``."""
    from rcl_interfaces.msg import Log

    watch = {"seen": False}

    def rosout_callback(msg: Log) -> None:
        if msg.name == "torque_controller" and msg.msg.startswith(prefix):
            watch["seen"] = True

    watch["sub"] = node.create_subscription(Log, "/rosout", rosout_callback, 100)
    return watch


def run_touch(
    target: Target,
    mode: str,
    bag_dir: Path,
    log_dir: Path,
    settle_s: float = 0.5,
    hold_s: float = 3.0,
    duration_s: float = 3.0,
    extra_mass: float = 0.0,
    timeout: float = 120.0,
    layout: str = "composed",
    overrides: dict[str, dict] | None = None,
    label: str | None = None,
    guarded: bool = True,
    clearance: bool = True,
    synthesis_timeout: float = 600.0,
) -> dict:
    """One run of the experiment on the whole graph; returns what the server answered and
    the bag's path."""
    import rclpy

    from primitive_wbc.goal_cli import (
        call_service,
        follow_execution,
        trajectory_duration_s,
        wait_for_sim_time,
    )
    from primitive_wbc.msg_yaml import set_message_fields
    from primitive_wbc_interfaces.srv import Synthesize

    stamp = time.strftime("%Y%m%d_%H%M%S", time.gmtime())
    bag_name = f"{target.name}_{label or mode}_{stamp}"
    specs = experiment_specs(bag_dir, bag_name, mode, extra_mass, layout, overrides, clearance)
    # held after the bring-up (release=False): released below once this node has found the
    # pause service, so that the settling starts at t = 0 and the world is held at settle_s
    graph = Graph(
        specs=specs,
        bag_dir=bag_dir,
        bag_name=bag_name,
        log_dir=log_dir / bag_name,
        release=False,
    )
    wall0 = time.monotonic()
    with graph:
        use_isolated_ros_env(graph.domain_id)  # this process's client: as the graph's
        rclpy.init()
        node = rclpy.create_node("primitive_wbc_demo")
        try:
            # the pause service found, then the world released: it is held again at settle_s
            # (released at the bring-up, it ran on while this node started and found the
            # services: held at 0.5-13 s of sim time)
            from std_srvs.srv import SetBool

            pause = node.create_client(SetBool, topics.SIM_PAUSE)
            if not pause.wait_for_service(timeout_sec=timeout):
                raise RuntimeError(f"no service {topics.SIM_PAUSE} within {timeout} s")
            received = _controller_log_watch(node, "reference trajectory:")
            graph.release_world()
            # let the seated robot settle under the controller before the goal
            if not wait_for_sim_time(node, settle_s, timeout):
                raise RuntimeError(f"no /clock reaching {settle_s} s within {timeout} s")
            x, y, z = target.point
            request = set_message_fields(
                Synthesize.Request(),
                {
                    "primitive": "touch_right_hand",
                    "duration": duration_s,
                    "goals": [
                        {
                            "link": "right_hand_contact",
                            "point": {"x": x, "y": y, "z": z},
                            # zero: a plain final-frame goal, no guarded approach
                            "normal": dict(
                                zip("xyz", WALL_NORMAL if guarded else (0.0,) * 3, strict=True)
                            ),
                        }
                    ],
                    "execute": True,
                },
            )
            # The world is held while the touch is planned and delivered: the server stamps the
            # motion's start at its /clock + trajectory_lead (1 s), and the controller refuses
            # to join a motion already under way far from the robot. Free-running, a plan of
            # seconds (the clearance term: minutes on a busy machine) started it seconds late,
            # and 2 of 8 demo runs got the ~100 kB trajectory 3.1 s after its publication
            # (a lost fragment resent at DDS's heartbeat, 3 s), 0.6 s past its start.
            _pause(node, pause, True, timeout)
            response = call_service(node, Synthesize, topics.SYNTHESIZE, request, synthesis_timeout)
            if not response.success:
                raise RuntimeError(f"synthesis failed: {response.message}")
            deadline = time.monotonic() + timeout
            while not received["seen"]:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the controller got no trajectory within {timeout} s")
                rclpy.spin_once(node, timeout_sec=0.05)
            node.destroy_subscription(received["sub"])
            _pause(node, pause, False, timeout)
            until = trajectory_duration_s(response.trajectory) + hold_s
            log.info(
                "%s / %s: synthesized %d frames, ln P/frame %.2f, goal error %.4f rad",
                target.name,
                mode,
                len(response.trajectory.points),
                response.log_likelihood_per_frame,
                response.goal_error_rad,
            )
            if not follow_execution(node, until, timeout, progress=log.info):
                raise RuntimeError(f"{target.name}/{mode}: the controller did not execute")
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return {
        "bag": str(graph.bag_path),
        "wall_time_s": time.monotonic() - wall0,
        "synthesis": {
            "iterations": int(response.iterations),
            "psi": float(response.psi),
            "log_likelihood_per_frame": float(response.log_likelihood_per_frame),
            "goal_error_rad": float(response.goal_error_rad),
        },
    }


def paper_conditions_summary(runs: dict, preset: PaperConditions) -> dict:
    """The top-level ``paper_conditions`` entry of the report: the preset, and per target
    our mean error and sigma beside the paper's, with the factor-of-2 check."""
    out: dict = {
        "conditions": preset.summary(),
        "factor": FACTOR,
        "same_conditions_as_ours": "runs.<target>.paper",
        "targets": {},
    }
    for target, by_mode in runs.items():
        r = by_mode.get(PAPER_CONDITIONS)
        if r is None:
            continue
        paper = PAPER_FORCE_QP[target]
        entry = {k: r[k] for k in ("contact", "force_mean_error_pct", "force_std_pct")}
        entry["paper"] = dict(paper)
        entry["within_factor"] = {
            k: within_factor(r[k], paper[k]) for k in ("force_mean_error_pct", "force_std_pct")
        }
        if "paper" in by_mode:
            entry["same_conditions_as_ours"] = {
                k: by_mode["paper"][k] for k in ("contact", "force_mean_error_pct", "force_std_pct")
            }
        out["targets"][target] = entry
    return out


def _fmt(v: float, digits: int = 2) -> str:
    return "—" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def write_markdown(results: dict, path: Path) -> Path:
    """The report: Table 1 of the paper beside ours, and the figures."""
    lines = [
        "# The paper's experiment on primitive_wbc",
        "",
        "Takano & Nakamura 2017, section 4: the seated G1 touches a wall with its right hand,",
        "desired normal force 10 N, feet and hips carrying a quarter of the weight each.",
        "Motions are synthesized by primitive_server from the embedded default library",
        "(real human reach demonstrations retargeted to G1), executed by torque_controller",
        "in lock-step with sim_bridge (PyBullet, 1 kHz), and recorded to MCAP.",
        "",
        "## Table 1",
        "",
        "Hand reaction force during contact. Ours: N, in the wall's frame (normal out of the",
        "wall first, so pressing is positive), over the hold (from "
        f"{results['window']['settle_s']} s after first contact to the end). The paper: as",
        "printed (kN; world-x components, so its pushes are negative).",
        "",
        "| target | controller | F̄n | F̄t1 | F̄t2 | σn | σt1 | σt2 | err % | σ % | peak | pre N |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for target in results["runs"]:
        for label in ("PD position", "force (QP)"):
            mean, std = report.PAPER_TABLE_1[(target, label)]
            lines.append(
                f"| {target} | paper: {label} | "
                + " | ".join(_fmt(v) for v in mean + std)
                + " | | | | |"
            )
        for mode, r in results["runs"][target].items():
            lines.append(
                f"| {target} | ours: {MODE_LABELS[mode]} | "
                + " | ".join(_fmt(v) for v in r["mean"] + r["std"])
                + f" | {_fmt(r['force_mean_error_pct'])} | {_fmt(r['force_std_pct'])}"
                + f" | {_fmt(r['first_contact_peak_ratio'])}"
                + f" | {_fmt(r['pre_touch_max_force_n'])} |"
            )
    lines += [
        "",
        "Peak: the largest normal force from the first wall contact (bounces before the",
        "lasting one included) to the end of the transition, over the desired. Pre N: the",
        "largest force on the hand from anything but the wall (the simulator's force plate",
        "tells them apart) before the touch onset, the first contact lasting 0.2 s.",
        "",
        "Goals (consistent controller): mean normal-force error < 1 %, standard deviation",
        "< 5 % of the desired force, first-contact peak < 2x; pre N <= 1 N for every run.",
        "The paper: error 7 %, standard deviation 141 %, an uncontrolled spike at first",
        "contact.",
        "",
    ]
    pc = results.get(PAPER_CONDITIONS)
    if pc:
        c = pc["conditions"]
        lines += [
            "## The paper's conditions",
            "",
            "The paper's controller (mode `paper`) under the conditions of its Table 1 as far as",
            "they are known (`config/presets/paper_conditions.yaml`): the touch reference ends "
            f"{1000 * c['press_depth_m']:.1f} mm past the wall plane (ours: 10 mm), overrides "
            + ", ".join(
                f"{node}: " + ", ".join(f"`{k}` = {v}" for k, v in o.items())
                for node, o in c["overrides"].items()
            )
            + "; statistics from "
            + f"{c['window'].get('settle_s', results['window']['settle_s'])} s after the touch "
            + "onset; "
            + (
                "the server's guarded approach."
                if c["guarded_approach"]
                else "no guarded approach."
            )
            + " The runs above are the same conditions as ours.",
            "",
            c["description"],
            "",
            "| target | run | err % | σ % | paper err % | paper σ % | within "
            f"{pc['factor']:g}x (err, σ) |",
            "|---|---|---|---|---|---|---|",
        ]
        for target, e in pc["targets"].items():
            p = e["paper"]
            w = e["within_factor"]
            lines.append(
                f"| {target} | paper's conditions | {_fmt(e['force_mean_error_pct'])} | "
                f"{_fmt(e['force_std_pct'])} | {_fmt(p['force_mean_error_pct'])} | "
                f"{_fmt(p['force_std_pct'])} | {w['force_mean_error_pct']}, "
                f"{w['force_std_pct']} |"
            )
            same = e.get("same_conditions_as_ours")
            if same:
                lines.append(
                    f"| {target} | same conditions as ours | "
                    f"{_fmt(same['force_mean_error_pct'])} | {_fmt(same['force_std_pct'])} | "
                    f"{_fmt(p['force_mean_error_pct'])} | {_fmt(p['force_std_pct'])} | |"
                )
        lines += [""]
    lines += [
        "## Fig. 4: shoulder angles of the synthesized touches",
        "",
        f"![Fig. 4]({Path(results['figures']['fig4']).name})"
        if results["figures"].get("fig4")
        else "(not produced)",
        "",
        "## Fig. 6: hand force over time",
        "",
        f"![Fig. 6]({Path(results['figures']['fig6']).name})",
        "",
        "## Bags",
        "",
    ]
    for target, runs in results["runs"].items():
        for mode, r in runs.items():
            lines.append(f"- {target} / {mode}: `{r['bag']}`")
    path.write_text("\n".join(lines) + "\n")
    return path


def main(args=None) -> int:
    p = argparse.ArgumentParser(prog="primitive_wbc_demo", description=__doc__.split("\n")[0])
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--bags", type=Path, default=Path("bags"))
    p.add_argument("--modes", nargs="+", default=list(RUNS), choices=RUNS)
    p.add_argument("--targets", nargs="+", default=["low", "high"], choices=["low", "high"])
    p.add_argument(
        "--paper-conditions",
        type=Path,
        default=None,
        help="the preset of the paper_conditions run "
        "(default config/presets/paper_conditions.yaml)",
    )
    p.add_argument("--hold", type=float, default=3.0, help="s of contact after the motion")
    p.add_argument("--skip-fig4", action="store_true")
    p.add_argument(
        "--clearance",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="primitive_server's clearance term (on by default; --no-clearance: the plans "
        "without it, ~0.1 s instead of ~10-20 s of CPU each, see README)",
    )
    p.add_argument(
        "--layout",
        choices=("composed", "separate"),
        default="composed",
        help="sim_bridge and torque_controller in one process (default) or in two",
    )
    ns = p.parse_args(args)
    logging.basicConfig(level=logging.INFO, format="[demo] %(message)s", stream=sys.stdout)
    ns.results.mkdir(parents=True, exist_ok=True)
    window = report.ContactWindow()
    results: dict = {
        "window": asdict(window),
        "runs": {},
        "figures": {},
    }

    if not ns.skip_fig4:
        from motion_primitive_pkg import figures

        log.info("Fig. 4 and recognition on the default library ...")
        results["primitives"] = figures.main(["--out", str(ns.results)])
        results["figures"]["fig4"] = results["primitives"]["figure"]

    desired = 10.0
    traces = {}
    targets = {t.name: t for t in wall_targets()}
    preset = load_paper_conditions(ns.paper_conditions) if PAPER_CONDITIONS in ns.modes else None
    for name in ns.targets:
        results["runs"][name] = {}
        for mode in ns.modes:
            target, ctrl_mode, overrides, extra = targets[name], mode, None, {}
            guarded, win, hold = True, window, ns.hold
            if mode == PAPER_CONDITIONS:
                target = {t.name: t for t in wall_targets(preset.press_depth)}[name]
                overrides = {n: dict(o) for n, o in preset.overrides.items()}
                ctrl_mode = overrides.get("torque_controller", {}).pop("mode", "paper")
                extra = {"conditions": preset.summary()}
                guarded, win = preset.guarded_approach, replace(window, **preset.window)
                hold = preset.hold_s if preset.hold_s is not None else ns.hold
            log.info("run %s target %s: %s", name, target.point, MODE_LABELS[mode])
            run = run_touch(
                target,
                ctrl_mode,
                ns.bags,
                ns.results / "logs",
                hold_s=hold,
                layout=ns.layout,
                overrides=overrides,
                label=mode,
                guarded=guarded,
                clearance=ns.clearance,
            )
            trace = report.read_run(run["bag"])
            stats = report.contact_statistics(
                trace.t, trace.force_wall, desired, win, trace.hand_wall, trace.wall_share
            )
            results["runs"][name][mode] = stats | run | extra
            traces[f"{name} target, {MODE_LABELS[mode]}"] = trace
            log.info(
                "  normal force %.2f ± %.2f N (error %.2f %%, σ %.2f %%, peak %.2fx), bag %s",
                stats["mean"][0],
                stats["std"][0],
                stats["force_mean_error_pct"],
                stats["force_std_pct"],
                stats["first_contact_peak_ratio"],
                run["bag"],
            )
    if preset is not None:
        results[PAPER_CONDITIONS] = paper_conditions_summary(results["runs"], preset)
    fig6 = report.plot_hand_force(traces, desired, ns.results / "fig6_hand_force.png")
    results["figures"]["fig6"] = str(fig6)
    (ns.results / "paper_experiment.json").write_text(json.dumps(results, indent=2))
    md = write_markdown(results, ns.results / "paper_experiment.md")
    log.info("report: %s, %s", md, ns.results / "paper_experiment.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
