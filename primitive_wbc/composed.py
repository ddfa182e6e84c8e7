"""``primitive_wbc_loop``: sim_bridge and torque_controller as two nodes in one process.

The composed 1 kHz loop (issue 12), as ros2_control's controller manager runs a hardware
interface and its controllers: the two nodes of :mod:`sim_bridge_pkg.sim_bridge_node` and
:mod:`wbc_controller_pkg.torque_controller_node`, unchanged, on one executor, and the
lock-step handoff between them a direct call instead of two DDS messages:

1. the bridge publishes a new state (``/robot_state`` with its ``loop`` status, ``/clock``
   and the standard topics at their rates, exactly as on its own);
2. the controller's :meth:`~TorqueControllerNode.control_step` takes that state's arrays
   (the bridge's own ``q``, ``v`` and wrench rows: the message it built is not read back)
   and publishes ``/joint_commands`` stamped with the state's stamp;
3. the bridge takes the same torques by :meth:`~SimBridge.command_direct`, under the same
   pairing rules as a ``/joint_commands`` message (the first valid answer to the current
   state steps the world; pause holds it), and steps: back to 1.

Every :data:`EXECUTOR_PERIOD_STEPS` steps (every step with ``--foreign-commands``, and
while the recorder receives) the executor runs once without waiting (services, parameters,
``/reference_trajectory``, foreign ``/joint_commands``), so every topic, service and
parameter of the two nodes works as with separate processes, and bags, replay and
``primitive_wbc_loop_check`` see the same stamps: the command answering a state carries its
stamp, and the step that applies it reports delay 0. ``/robot_state`` and ``/joint_commands``
go out only while a reader in another process matches them
(:class:`~primitive_wbc.node_utils.LazyPublisher`, its count re-read at each executor pass):
their consumers here take them by direct call, and handing a message nobody reads to DDS cost
the loop ~5 us each per step.

Foreign commands: by default the bridge does not subscribe to ``/joint_commands`` (its
commands are the in-process controller's; a peer publishing there can never step the world,
nor is it counted). ``--foreign-commands`` subscribes as the separate bridge does: a foreign
command is counted in ``loop.ignored_commands`` and ignored (the in-process controller always
answers first), and the DDS copies of our own commands are recognised by their bytes and not
counted. It costs a wake-up and a callback per step (measured: ~15 % more CPU per step).

A state the bridge re-publishes while it waits (paused, or idle) is answered as the separate
controller does: counted, and the last command re-sent after 50 ms.

``--record``: the recorder (:class:`~primitive_wbc.recorder_node.RecorderNode`, its
parameters ``recorder:<name>``) is a third node of the process, what rosbag2's composable
recorder is to a component container. The two nodes' own topics (``/robot_state``,
``/clock``, ``/joint_states``, ``/base_state``, ``/joint_commands``,
``/controller_diagnostics``) are written into the bag as they are published, from the
serialized bytes and at their stamps (:meth:`RecorderNode.write_direct`): no DDS transport to
a recorder process, which cost the loop more CPU per step than the physics (measured in
``bench/bench_graph.py``: ``composed`` against ``composed_recorder_process``). Every other
topic (the server's trajectories, services' events, ``/rosout``) is subscribed through DDS
as by the recorder process. A publisher of one of the loop's topics in another process is
then not recorded (the recorder warns); with ``--foreign-commands`` the bridge hands the
foreign ``/joint_commands`` it hears to the recorder as well (stamped at the sim time they
arrive, as the recorder process stamps them): one DDS delivery per command, where a second
subscription in this process would double the events the executor must take per step (it
takes one per step). On a stop the recorder closes last: the two nodes are done, what other
processes sent is drained, the bag is closed.

The loop's thread keeps its CPU to itself: when the process is placed on some CPUs (the
bring-up puts it on one) and others exist, every other thread of the process (DDS's receive,
event and discovery threads, rclpy's) is moved to the others as the loop starts
(:func:`~primitive_wbc.node_utils.isolate_calling_thread`): the lock-step never waits for
them, and their wake-ups would only preempt a step.

``step_mode: realtime``: the bridge steps every ``dt`` of wall time, and the controller
answers each new state at once; the command for state k is applied in the step after it,
scheduled ``dt`` after the step that produced state k. ``--timing PATH`` writes, per step,
when the step was scheduled and started, when its state was published and when the command
answering it was ready (``perf_counter`` s; a ``.npz``), for ``bench/bench_graph.py``.

Parameters: each node's own, node-qualified on the command line when they are not in a
params file keyed by the node's name (``-p torque_controller:mode:=paper``), e.g.::

    primitive_wbc_loop --ros-args --params-file config/sim_bridge.yaml \\
        --params-file config/torque_controller.yaml -p torque_controller:mode:=paper
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import rclpy

from primitive_wbc import topics
from primitive_wbc.node_utils import LazyPublisher, isolate_calling_thread
from primitive_wbc.recorder_node import RecorderNode, format_counts
from sim_bridge_pkg.sim_bridge_node import SimBridge
from wbc_controller_pkg.torque_controller_node import TorqueControllerNode

#: steps of timing the realtime loop keeps for ``--timing`` (120 s at 1 kHz)
TIMING_CAPACITY = 120_000

#: lock-step: the executor runs once every this many steps (services, parameters,
#: trajectories and the recorder's subscriptions wait at most as many ms of sim time), and
#: at every step while the recorder keeps receiving. An idle ``spin_once`` costs ~30 us of
#: CPU, a third of it in the kernel (measured in the loop: sys 20-30 us per step with it,
#: 0 without); with ``--foreign-commands`` it runs every step (an event each step).
EXECUTOR_PERIOD_STEPS = 5


class StepTiming:
    """Preallocated per-step wall times (``perf_counter``, s) of the composed loop.

    Row k: ``scheduled`` (the step's planned start), ``stepped`` (its actual start),
    ``published`` (its state out), ``answered`` (the command answering that state ready).
    """

    def __init__(self, capacity: int = TIMING_CAPACITY) -> None:
        self.times = np.full((capacity, 4), np.nan)
        self.n = 0

    def save(self, path: Path | str) -> None:
        np.savez(path, times=self.times[: self.n])


class ComposedLoop:
    """The bridge and the controller of one process and the handoff between them.

    Parameters
    ----------
    bridge : SimBridge
    controller : TorqueControllerNode
    timing : StepTiming, optional
        Filled by the realtime loop.
    """

    def __init__(
        self,
        bridge: SimBridge,
        controller: TorqueControllerNode,
        timing: StepTiming | None = None,
        timing_path: Path | str | None = None,
        recorder: RecorderNode | None = None,
    ) -> None:
        self.bridge = bridge
        self.controller = controller
        self.recorder = recorder
        self.nodes = [bridge, controller] + ([recorder] if recorder is not None else [])
        self.timing = timing
        self.timing_path = timing_path
        self._executor = None
        if recorder is not None:  # the loop's own topics straight into the bag
            for node in (bridge, controller):
                for topic, pub in node.recorded_publishers():
                    # foreign commands: the bridge, which hears them, hands them over too
                    others = topic == topics.JOINT_COMMAND and bridge.subscribes_commands
                    recorder.record_direct(topic, pub, node.get_name(), others)
                node.record = recorder.write_direct
            # the bridge's first state went out before the recorder was attached: again (an
            # idle re-publication, as while it waits), so the bag starts with it
            bridge.publish_state()
        # the 1 kHz topics whose consumers here take them by direct call: published only
        # while a reader in another process (or a foreign-command subscription) matches
        bridge._pub_state = LazyPublisher(bridge._pub_state)
        controller.pub_cmd = LazyPublisher(controller.pub_cmd)
        self._lazy = (bridge._pub_state, controller.pub_cmd)
        world = bridge.world
        controller.attach_state_source(world.joint_names, world.contact_links)
        bridge.attach_controller(controller.joint_names)
        if bridge.subscribes_commands:  # its DDS copies of our commands are not foreign
            controller.on_publish = bridge.own_command_published
        self._dt_ns = int(round(world.dt * 1e9))
        self._state_serial = -1  # the bridge's last state answered
        self._publish_serial = -1
        views = bridge.state_views  # the state just published, by reference
        self._pose, self._twist = views["pose"], views["twist"]
        self._positions, self._velocities = views["position"], views["velocity"]
        self._wrenches = views["wrenches"]
        self._delay = views["loop.delay_steps"]
        self._ignored = views["loop.ignored_commands"]
        self._rejected = views["loop.rejected_commands"]

    def answer(self) -> bool:
        """Answer the bridge's newest state if not answered yet; True if there was one.

        A re-publication of the state answered last (the world waits) is handled as the
        separate controller does (:meth:`TorqueControllerNode.state_repeated`).
        """
        b = self.bridge
        if b.publish_serial == self._publish_serial:
            return False
        self._publish_serial = b.publish_serial
        ctrl = self.controller
        if b.state_serial == self._state_serial:
            ctrl.state_repeated()
            return False
        self._state_serial = b.state_serial
        key = divmod(b.world.steps * self._dt_ns, 1_000_000_000)
        if key == ctrl._last_key:  # a new state with the stamp answered last (reset at 0)
            ctrl.state_repeated()
            b.command_direct(*key, ctrl.cmd.views["effort"])
            return True
        effort = ctrl.control_step(
            key,
            self._pose,
            self._twist,
            self._positions,
            self._velocities,
            self._wrenches,
            self._delay[0],
            self._ignored[0],
            self._rejected[0],
        )
        b.command_direct(*key, effort)
        return True

    def run(self, executor) -> None:
        """Spin until shutdown (lock-step or real time, the bridge's ``step_mode``)."""
        self._executor = getattr(executor, "_executor", executor)  # for the recorder's drain
        mine, others, moved = isolate_calling_thread()
        if moved:
            self.bridge.get_logger().info(
                f"the loop's thread alone on CPU {sorted(mine)}: {moved} other threads "
                f"(DDS, rclpy) moved to {sorted(others)}"
            )
        if self.bridge.step_mode == "lockstep":
            self._run_lockstep(executor)
        else:
            self._run_realtime(executor)

    def _events_seen(self) -> int:
        """Messages the recorder took from DDS so far (0 without one)."""
        return self.recorder.received if self.recorder is not None else 0

    def _run_lockstep(self, executor) -> None:
        b = self.bridge
        # with foreign commands, every step brings an event (our own command's DDS copy)
        period = 1 if b.subscribes_commands else EXECUTOR_PERIOD_STEPS
        due = 0
        while rclpy.ok():
            if self.answer():  # stepped (unless paused): the next state is out
                due += 1
                if due >= period:
                    due = 0
                    seen = self._events_seen()
                    executor.spin_once(timeout_sec=0.0)
                    self.refresh_publishers()
                    if self._events_seen() != seen:  # recording: more may wait, next step
                        due = period
                continue
            executor.spin_once(timeout_sec=b.idle_publish_period)
            self.refresh_publishers()
            b.publish_if_idle()

    def refresh_publishers(self) -> None:
        """Re-read the lazy publishers' reader counts (after an executor pass: discovery)."""
        for pub in self._lazy:
            pub.refresh()

    def _run_realtime(self, executor) -> None:
        b, timing = self.bridge, self.timing
        dt = b.world.dt
        next_tick = time.perf_counter()
        while rclpy.ok():
            self.answer()  # the first state, and re-publications while paused
            now = time.perf_counter()
            if now < next_tick:
                executor.spin_once(timeout_sec=next_tick - now)
                self.refresh_publishers()
                continue
            if b.paused:  # the state re-published as in lock-step (the recorder hears it)
                next_tick = now + dt
                executor.spin_once(timeout_sec=dt)
                self.refresh_publishers()
                b.publish_if_idle()
                continue
            executor.spin_once(timeout_sec=0.0)
            self.refresh_publishers()
            stepped = time.perf_counter()
            b.tick()
            published = time.perf_counter()
            self.answer()
            if timing is not None and timing.n < len(timing.times):
                timing.times[timing.n] = (next_tick, stepped, published, time.perf_counter())
                timing.n += 1
            next_tick += dt
            if now - next_tick > 0.05:  # more than 50 ms behind: drop the backlog
                b.get_logger().warning(
                    "real-time mode cannot keep 1 kHz: skipping ahead", throttle_duration_sec=5.0
                )
                next_tick = now

    def close(self) -> None:
        """Both nodes' stop (the controller's last commands acknowledged first)."""
        try:
            self.controller.close()
        finally:
            try:
                self.bridge.close()
            finally:
                if self.timing is not None and self.timing_path is not None:
                    self.timing.save(self.timing_path)
                if self.recorder is not None:
                    self._close_recorder()

    def _close_recorder(self) -> None:
        """The recorder last: every publisher of this process is done; what other processes
        sent is drained, then the bag is closed and its counts printed."""
        rec = self.recorder
        for node in (self.bridge, self.controller):
            node.record = None
        try:
            if self._executor is not None and rclpy.ok():
                for node in (self.bridge, self.controller):  # closed: no more callbacks
                    self._executor.remove_node(node)
                rec.drain(self._executor)
        finally:
            summary = rec.close()
            print(format_counts(summary), flush=True)


def main(args=None) -> None:
    """Console script ``primitive_wbc_loop``."""
    from rclpy.experimental import EventsExecutor
    from rclpy.utilities import remove_ros_args

    from primitive_wbc.node_utils import SHUTDOWN_TIMEOUT_S, spin_node

    parser = argparse.ArgumentParser(prog="primitive_wbc_loop", description=__doc__)
    parser.add_argument(
        "--timing", type=Path, default=None, help="realtime: per-step wall times to this .npz"
    )
    parser.add_argument(
        "--record",
        action="store_true",
        help="run the recorder in this process too (its parameters: recorder:<name>); the "
        "loop's own topics go straight into the bag",
    )
    parser.add_argument(
        "--foreign-commands",
        action="store_true",
        help="subscribe to /joint_commands: count (and ignore) other publishers' commands",
    )
    opts = parser.parse_args(remove_ros_args(args)[1:])

    def make() -> ComposedLoop:
        made = []
        try:
            recorder = RecorderNode() if opts.record else None
            if recorder is not None:
                made.append(recorder)
            bridge = SimBridge(subscribe_commands=opts.foreign_commands)
            made.append(bridge)
            controller = TorqueControllerNode(subscribe_state=False)
        except BaseException:
            for node in reversed(made):
                node.close()
                node.destroy_node()
            raise
        timing = StepTiming() if opts.timing else None
        return ComposedLoop(bridge, controller, timing, opts.timing, recorder)

    # with the recorder, the stop drains and closes the bag: the bring-up's recorder grace
    timeout = 3.0 * SHUTDOWN_TIMEOUT_S if opts.record else SHUTDOWN_TIMEOUT_S
    spin_node(make, args, executor_factory=EventsExecutor, shutdown_timeout=timeout)


if __name__ == "__main__":
    main()
