"""``primitive_wbc_bringup``: the whole graph, up and down cleanly.

Layouts of the lock-step pair (``--layout``, :func:`default_specs`):

- ``composed`` (default): ``primitive_wbc_loop`` (sim_bridge, torque_controller and the
  recorder as three nodes of one process, the handoff a direct call, the loop's own topics
  written straight into the bag: :mod:`primitive_wbc.composed`) and ``primitive_server``.
  The loop starts with its world paused (``start_paused``) and is released once every
  process is ready. ``recorder="process"`` runs the recorder as a process of its own.
- ``separate``: the recorder, ``sim_bridge``, ``primitive_server`` and
  ``torque_controller`` as four processes (as ``ros2 run`` starts them; same protocol and
  topics).

Each process gets ``--ros-args --params-file config/<node>.yaml`` for each node it runs
(when the file exists) and ``-p use_sim_time:=true`` for primitive_server (the controller
takes its time from the state it answers, see :mod:`primitive_wbc.topics`),
all on one isolated DDS environment (:func:`primitive_wbc.ros_env.isolated_ros_env`: own
domain, localhost discovery). After each start it waits until the node is ready — its topics
have publishers, its services exist, and the recorder has recorded a message of each of its
topics (so its subscriptions are matched) — so nothing a node publishes is missed by the
recorder once the next node (ultimately the controller, which drives the lock-step world)
starts. The lock-step world is held paused (``/sim_bridge/pause``) from sim_bridge's
readiness until the last node is ready, so it starts moving only when every node runs and
the recorder hears all of them (the controller's answers to the idle re-publications while
held are recorded, though they step nothing). The recorder also subscribes up front to the
topics of nodes started later (:data:`GRAPH_PRESET`). Only sim_bridge's idle
re-publications of its initial state before the recorder matched it can be missing.

CPU placement (``NodeSpec.cpus``, on by default with 2 or more cores): the lock-step pair,
sim_bridge and torque_controller (or the composed process), runs on CPU 0 (the two never
compute at the same time: each waits for the other), the recorder and primitive_server on
the other CPUs.
Their wake-ups (one per received message) then never preempt the loop nor evict its
caches: measured, the whole graph's real-time factor rose from 0.85 to 0.98. The affinity
is set on the child's only thread right after it is spawned, so every thread it creates
later (rclpy's, DDS's) inherits it. ``--no-pin`` (or ``pin=False``) leaves the scheduler
free; with ``ros2 run``, ``taskset -c 0 ros2 run ...`` does the same.

Stopping (Ctrl-C / SIGTERM, or :meth:`Graph.stop`): one node at a time in reverse start
order (the controller first, so the world stops stepping), SIGINT, wait, SIGTERM, wait,
SIGUSR1 if the process catches it (our nodes then write every thread's stack to their log:
where a stuck node was stuck), SIGKILL; the recorder last, so it drains its queues and
closes the bag (valid MCAP + ``metadata.yaml``) after every publisher is gone. Children run
in their own session (a terminal Ctrl-C reaches only the bring-up, which orders the stop)
and get SIGTERM if the bring-up dies (``PR_SET_PDEATHSIG``, through util-linux ``setpriv``
when installed; note that it fires when the *thread* that started the graph ends).

Python API (for the demo, tests and benchmarks)::

    with Graph(bag_name="run1") as graph:      # start() + wait_ready()
        ...                                     # graph.env / graph.domain_id for own nodes
    # stopped; graph.bag_path is closed and valid

Readiness is checked by a small rclpy probe process on the graph's environment
(``python -m primitive_wbc.bringup --probe JSON``), so the caller's own rclpy context is
never touched.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from primitive_wbc import topics
from primitive_wbc.params import config_dir as default_config_dir
from primitive_wbc.ros_env import isolated_ros_env

_log = logging.getLogger(__name__)

RECORDER = "recorder"

#: Topics the recorder subscribes to before their publishers start (recorder ``preset``), so
#: that the controller's first commands are recorded: DDS matches the recorder with the new
#: publisher during the same discovery as sim_bridge's subscription.
GRAPH_PRESET = ",".join(
    [
        f"{topics.JOINT_COMMAND}=sensor_msgs/msg/JointState",
        f"{topics.REFERENCE_TRAJECTORY}=trajectory_msgs/msg/JointTrajectory@transient_local",
        f"{topics.CONTROLLER_DIAGNOSTICS}=primitive_wbc_interfaces/msg/ControllerDiagnostics",
        # primitive_server's service events (introspection), kept by their writer (transient
        # local): a request that came right after the bring-up, before the recorder had
        # matched the event writer, was missing from the bag (its response, seconds of
        # planning later, was there: test_graph_e2e beside two busy loops)
        *(
            f"{service}/_service_event=primitive_wbc_interfaces/srv/{kind}_Event@transient_local"
            for service, kind in (
                (topics.SYNTHESIZE, "Synthesize"),
                (topics.RECOGNIZE, "Recognize"),
                (topics.LIST_PRIMITIVES, "ListPrimitives"),
            )
        ),
    ]
)


@dataclass(frozen=True)
class NodeSpec:
    """One process of the graph and what "ready" means for it.

    Attributes
    ----------
    name
        Label of the process (and, for the recorder, its ROS node name).
    command
        argv of the process.
    publishers
        Topics that must have a publisher.
    services
        Services that must exist.
    nodes
        ROS node names that must exist (``/ns/name`` or ``name``).
    recorded
        Topics of which the recorder must have recorded a message before the next process
        starts (asked through its ``/recorder/counts`` service).
    stop_timeout
        s to wait after SIGINT before SIGTERM (None: the graph's ``stop_timeout``; 3x that
        for the recorder).
    cpus
        CPUs the process may run on (None: any).
    hosts
        The ROS nodes the process runs (empty: one, named ``name``); :func:`with_params`
        qualifies a parameter by the node's name when a process hosts several.
    starts_paused
        The process starts its lock-step world paused (sim_bridge's ``start_paused``): the
        graph holds it from then on and releases it like a held world (:meth:`Graph.start`).
    """

    name: str
    command: tuple[str, ...]
    publishers: tuple[str, ...] = ()
    services: tuple[str, ...] = ()
    nodes: tuple[str, ...] = ()
    recorded: tuple[str, ...] = ()
    stop_timeout: float | None = None
    cpus: tuple[int, ...] | None = None
    hosts: tuple[str, ...] = ()
    starts_paused: bool = False


#: The bring-up's layouts of the lock-step pair: one process (``primitive_wbc_loop``,
#: :mod:`primitive_wbc.composed`) or sim_bridge and torque_controller each in their own.
LAYOUTS = ("composed", "separate")
#: The composed process's name in a graph.
LOOP = "loop"
#: Where the composed layout's recorder runs (:func:`default_specs`).
RECORDER_PLACES = ("in_loop", "process")


def records(spec: NodeSpec) -> bool:
    """Whether the process runs the recorder (as its only node or among several)."""
    return spec.name == RECORDER or RECORDER in spec.hosts


def with_params(specs: Sequence[NodeSpec], node: str, **params) -> list[NodeSpec]:
    """``specs`` with ROS parameters ``params`` (name -> value, as ``-p name:=value``) set
    on the node ``node``, whichever process hosts it (node-qualified in a composed one)."""
    from dataclasses import replace

    out = []
    for s in specs:
        if node in (s.hosts or (s.name,)):
            prefix = f"{node}:" if s.hosts else ""
            extra = [x for k, v in params.items() for x in ("-p", f"{prefix}{k}:={v}")]
            s = replace(s, command=(*s.command, *extra))
        out.append(s)
    return out


def executable(name: str) -> str:
    """Path of a console script: the venv's ``bin/`` first, then ``PATH``."""
    local = Path(sys.executable).parent / name
    if local.is_file():
        return str(local)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"console script {name!r} not found (is the project installed?)")
    return found


def ros_args(node: str, config: Path | None, sim_time: bool, extra: Sequence[str] = ()) -> list:
    """``--ros-args [--params-file config/<node>.yaml] [-p use_sim_time:=true] extra...``."""
    out = ["--ros-args"]
    if config is not None and (config / f"{node}.yaml").is_file():
        out += ["--params-file", str(config / f"{node}.yaml")]
    if sim_time:
        out += ["-p", "use_sim_time:=true"]
    return out + list(extra)


def default_specs(
    bag_dir: Path | str = "bags",
    bag_name: str | None = None,
    config: Path | None = None,
    record: bool = True,
    pin: bool = True,
    layout: str = "composed",
    recorder: str = "in_loop",
) -> list[NodeSpec]:
    """The graph of issue 5: recorder, sim_bridge, primitive_server, torque_controller.

    ``layout`` ``"composed"`` (default): the recorder, ``primitive_wbc_loop`` (sim_bridge
    and torque_controller in one process, started paused and released once the graph is
    up) and primitive_server; ``"separate"``: the four processes of issue 5.

    Parameters
    ----------
    bag_dir, bag_name
        Where the recorder writes (``bag_name`` None: ``run_<UTC date_time>``).
    config
        The ``config/`` directory (default :func:`primitive_wbc.params.config_dir`).
    record
        False leaves the recorder out.
    pin
        Place the processes on CPUs (see the module docstring); needs 2 or more.
    recorder
        Composed layout: ``"in_loop"`` (default) runs the recorder in the loop's process,
        which writes its own topics straight into the bag (``primitive_wbc_loop
        --record``); ``"process"`` runs it as a process of its own, as in the separate
        layout.
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    if recorder not in RECORDER_PLACES:
        raise ValueError(f"recorder must be one of {RECORDER_PLACES}, got {recorder!r}")
    in_loop = record and layout == "composed" and recorder == "in_loop"
    config = default_config_dir() if config is None else Path(config)
    loop_cpus, other_cpus = _cpu_placement() if pin else (None, None)
    sim_topics = (topics.CLOCK, topics.ROBOT_STATE, topics.JOINT_STATES, topics.BASE_STATE)
    specs = []
    if record:
        name = bag_name or time.strftime("run_%Y%m%d_%H%M%S", time.gmtime())
        rec_params = {"bag_dir": Path(bag_dir).resolve(), "bag_name": name, "preset": GRAPH_PRESET}
        params = [x for k, v in rec_params.items() for x in ("-p", f"{k}:={v}")]
    if record and not in_loop:
        specs.append(
            NodeSpec(
                RECORDER,
                (executable("primitive_wbc_record"), *ros_args(RECORDER, config, False, params)),
                nodes=(RECORDER,),
                cpus=other_cpus,
            )
        )
    rec = record
    server = NodeSpec(
        "primitive_server",
        (executable("primitive_server"), *ros_args("primitive_server", config, True)),
        services=(topics.SYNTHESIZE, topics.LIST_PRIMITIVES),
        cpus=other_cpus,
    )
    if layout == "composed":
        loop_topics = (*sim_topics, topics.JOINT_COMMAND)
        hosts = ("sim_bridge", "torque_controller") + ((RECORDER,) if in_loop else ())
        files = []
        for node in hosts:
            if (config / f"{node}.yaml").is_file():
                files += ["--params-file", str(config / f"{node}.yaml")]
        extra = ["-p", "sim_bridge:start_paused:=true"]
        if in_loop:
            extra += [x for k, v in rec_params.items() for x in ("-p", f"{RECORDER}:{k}:={v}")]
        command = (
            executable("primitive_wbc_loop"),
            *(("--record",) if in_loop else ()),
            "--ros-args",
            *files,
            *extra,
        )
        loop = NodeSpec(
            LOOP,
            command,
            publishers=loop_topics,
            services=(topics.SIM_RESET, topics.SIM_PAUSE),
            nodes=(RECORDER,) if in_loop else (),
            recorded=loop_topics if rec else (),
            cpus=loop_cpus,
            hosts=hosts,
            starts_paused=True,
        )
        return [*specs, loop, server]
    specs += [
        NodeSpec(
            "sim_bridge",
            (executable("sim_bridge"), *ros_args("sim_bridge", config, False)),
            publishers=sim_topics,
            services=(topics.SIM_RESET, topics.SIM_PAUSE),
            recorded=sim_topics if rec else (),
            cpus=loop_cpus,
        ),
        server,
        NodeSpec(
            "torque_controller",
            (executable("torque_controller"), *ros_args("torque_controller", config, False)),
            publishers=(topics.JOINT_COMMAND,),
            recorded=(topics.JOINT_COMMAND,) if rec else (),
            cpus=loop_cpus,
        ),
    ]
    return specs


def _cpu_placement() -> tuple[tuple[int, ...] | None, tuple[int, ...] | None]:
    """(CPUs of the lock-step pair, CPUs of the rest) among the CPUs this process may use;
    (None, None) with fewer than 2."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return None, None
    if len(cpus) < 2:
        return None, None
    return (cpus[0],), tuple(cpus[1:])


def _set_pdeathsig() -> None:  # runs in the child between fork and exec
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


@dataclass
class _Proc:
    spec: NodeSpec
    popen: subprocess.Popen
    log: IO | None = None
    log_path: Path | None = None


@dataclass
class Graph:
    """The node processes of one run: :meth:`start`, :meth:`wait_ready`, :meth:`stop`.

    Parameters
    ----------
    specs
        The processes, in start order (default :func:`default_specs` with ``bag_dir`` /
        ``bag_name``). The one named ``"recorder"`` is stopped last.
    domain_id
        DDS domain of the graph (default: from the environment, see ``isolated_ros_env``).
    log_dir
        If given, each process's stdout+stderr go to ``<log_dir>/<name>.log``; otherwise they
        are inherited (printed to the console).
    ready_timeout
        s each process may take to become ready.
    stop_timeout
        s between SIGINT and SIGTERM for each node (3x for the recorder).
    hold
        Pause the lock-step world during the start-up (see :meth:`start`).
    release
        With ``hold``: release the world at the end of :meth:`start` (default). False keeps
        it held until :meth:`release_world`: a caller that must deliver something before sim time
        starts (a trajectory with an absolute start time, for runs that are a function of
        their inputs) does so, then releases.

    Attributes
    ----------
    env : dict
        The graph's environment: give it to your own ROS subprocesses.
    domain_id : int
        For an rclpy context in the caller's process: ``rclpy.init(domain_id=graph.domain_id)``
        with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` in ``os.environ`` (as the graph's).
    """

    specs: list[NodeSpec] | None = None
    bag_dir: Path | str = "bags"
    bag_name: str | None = None
    domain_id: int | None = None
    log_dir: Path | str | None = None
    ready_timeout: float = 60.0
    stop_timeout: float = 10.0
    hold: bool = True
    release: bool = True
    env: dict = field(default_factory=dict, init=False)
    procs: list[_Proc] = field(default_factory=list, init=False)
    _held: bool = field(default=False, init=False, repr=False)
    _restarts: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.bag_name is None:
            self.bag_name = time.strftime("run_%Y%m%d_%H%M%S", time.gmtime())
        if self.specs is None:
            self.specs = default_specs(self.bag_dir, self.bag_name)
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"process names must be unique: {names}")
        self.env = isolated_ros_env(self.domain_id)
        self.domain_id = int(self.env["ROS_DOMAIN_ID"])

    @property
    def bag_path(self) -> Path:
        """The recorder's bag directory (``<bag_dir>/<bag_name>``)."""
        return Path(self.bag_dir).resolve() / str(self.bag_name)

    def __enter__(self) -> Graph:
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self, wait: bool = True, stop_requested: Callable[[], bool] | None = None) -> Graph:
        """Start every process in order; with ``wait``, each must be ready before the next.

        With ``hold``, the lock-step world is paused (``/sim_bridge/pause``) from the moment
        the process serving it is ready until the last one is, so that the world starts
        moving only once every node runs and the recorder receives all their topics.
        ``stop_requested`` is polled between processes (a Ctrl-C during the start-up).
        """
        if self.procs:
            raise RuntimeError("graph started already")
        held = False
        for i, spec in enumerate(self.specs):
            if stop_requested is not None and stop_requested():
                break
            self._launch(spec)
            if not wait:
                continue
            self._wait(self.procs[-1:], self.ready_timeout)
            _log.info("%s ready", spec.name)
            if spec.starts_paused:
                held = True  # paused from its start
            elif self.hold and topics.SIM_PAUSE in spec.services and i < len(self.specs) - 1:
                self._set_pause(True)
                held = True
        self._held = held
        release = self.release or not self.hold
        if held and release and not (stop_requested is not None and stop_requested()):
            self.release_world()
        return self

    def release_world(self) -> None:
        """Let the lock-step world move (if :meth:`start` held it and it is still held)."""
        if self._held:
            self._set_pause(False)
            self._held = False

    def _set_pause(self, pause: bool) -> None:
        """Call ``/sim_bridge/pause`` (std_srvs/SetBool) from a probe process."""
        res = subprocess.run(
            [sys.executable, "-m", "primitive_wbc.bringup", "--pause", str(pause).lower()],
            env=self.env,
            capture_output=True,
            text=True,
            timeout=60,
        )
        if res.returncode != 0:
            raise RuntimeError(f"{topics.SIM_PAUSE} {pause} failed: {res.stderr[-2000:]}")
        _log.info("world %s", "held (paused)" if pause else "released")

    def _launch(self, spec: NodeSpec, log_name: str | None = None) -> None:
        log, log_path = None, None
        if self.log_dir is not None:
            log_path = Path(self.log_dir) / f"{log_name or spec.name}.log"
            log_path.parent.mkdir(parents=True, exist_ok=True)
            log = open(log_path, "w")  # noqa: SIM115 (closed in stop)
        command, extra = list(spec.command), {}
        setpriv = shutil.which("setpriv")
        if setpriv is not None:  # exec-safe, unlike a preexec_fn in a threaded parent
            command = [setpriv, "--pdeathsig", "TERM", "--", *command]
        else:
            extra["preexec_fn"] = _set_pdeathsig
        popen = subprocess.Popen(
            command,
            env=self.env,
            stdout=log,
            stderr=subprocess.STDOUT if log else None,
            start_new_session=True,
            **extra,
        )
        if spec.cpus is not None:
            try:  # the child has one thread yet: all its later threads inherit this
                os.sched_setaffinity(popen.pid, spec.cpus)
            except OSError as err:
                _log.warning("%s: CPU affinity %s not set: %s", spec.name, spec.cpus, err)
        _log.info("started %s (pid %d): %s", spec.name, popen.pid, " ".join(spec.command))
        self.procs.append(_Proc(spec, popen, log, log_path))

    def wait_ready(self, timeout: float | None = None) -> None:
        """Wait until every started process is ready.

        Raises
        ------
        RuntimeError
            If a process exited, or is not ready within ``timeout`` s (what is missing is named).
        """
        self._wait(self.procs, self.ready_timeout if timeout is None else timeout)

    def _wait(self, procs: list[_Proc], timeout: float) -> None:
        want = {"publishers": [], "services": [], "nodes": [], "recorded": []}
        for p in procs:
            for key in want:
                want[key] += list(getattr(p.spec, key))
        if not any(want.values()):
            self.check_alive()
            return
        probe = subprocess.Popen(
            [sys.executable, "-m", "primitive_wbc.bringup", "--probe", json.dumps(want)]
            + ["--timeout", str(timeout)],
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            while probe.poll() is None:
                try:
                    self.check_alive()
                except RuntimeError:
                    probe.kill()
                    raise
                time.sleep(0.05)
            out, err = probe.communicate()
        finally:
            if probe.poll() is None:
                probe.kill()
                probe.wait()
        try:
            result = json.loads(out.strip().splitlines()[-1])
        except (ValueError, IndexError) as exc:
            raise RuntimeError(f"readiness probe failed: {err[-2000:]}") from exc
        if not result["ready"]:
            names = ", ".join(p.spec.name for p in procs)
            raise RuntimeError(
                f"not ready within {timeout:.0f} s ({names}): missing {result['missing']}"
            )

    def kill(self, name: str, sig: int = signal.SIGKILL, timeout: float = 10.0) -> int:
        """Send ``sig`` (default SIGKILL: a crash) to process ``name``, wait until it exited,
        return its exit status. It stays in :attr:`procs`, exited, until :meth:`restart`
        (:meth:`check_alive` reports it meanwhile)."""
        p = self._proc(name)
        p.popen.send_signal(sig)
        return p.popen.wait(timeout)

    def restart(self, name: str, wait: bool = True) -> None:
        """Start the exited process ``name`` again with its spec (its log goes to
        ``<name>.<n>.log``, the n-th restart); with ``wait``, until it is ready."""
        p = self._proc(name)
        if p.popen.poll() is None:
            raise RuntimeError(f"{name} is still running")
        if p.log is not None:
            p.log.close()
        self.procs.remove(p)
        self._restarts[name] = self._restarts.get(name, 0) + 1
        self._launch(p.spec, log_name=f"{name}.{self._restarts[name]}")
        if wait:
            self._wait(self.procs[-1:], self.ready_timeout)

    def _proc(self, name: str) -> _Proc:
        for p in self.procs:
            if p.spec.name == name:
                return p
        raise KeyError(f"no process {name!r} in the graph")

    def check_alive(self) -> None:
        """Raise ``RuntimeError`` (with the log's tail) if a process has exited."""
        for p in self.procs:
            code = p.popen.poll()
            if code is not None:
                tail = ""
                if p.log_path is not None and p.log is not None:
                    p.log.flush()
                    tail = "\n" + p.log_path.read_text()[-3000:]
                raise RuntimeError(f"{p.spec.name} exited with status {code}{tail}")

    def stop(self) -> dict[str, int | None]:
        """Stop the processes (SIGINT, SIGTERM, SIGKILL); return their exit statuses.

        One at a time in reverse start order (the controller first: the lock-step world stops
        with it, and sim_bridge is not killed in the middle of publishing a step), the
        recorder last.
        """
        nodes = [p for p in self.procs if p.spec.name != RECORDER]
        last = [p for p in self.procs if p.spec.name == RECORDER]
        codes: dict[str, int | None] = {}
        for group in [[p] for p in nodes[::-1]] + [last]:
            for sig in (signal.SIGINT, signal.SIGTERM, None):
                alive = [p for p in group if p.popen.poll() is None]
                if not alive:
                    break
                t_sent = time.monotonic()
                if sig is None:
                    _dump_stacks(alive)
                for p in alive:
                    if sig is None:
                        _log.warning("killing %s", p.spec.name)
                        p.popen.kill()
                    else:
                        p.popen.send_signal(sig)
                for p in alive:
                    grace = (
                        self.stop_timeout if p.spec.stop_timeout is None else p.spec.stop_timeout
                    )
                    if records(p.spec) and p.spec.stop_timeout is None:
                        grace *= 3  # it drains its queues and writes the summary
                    wait_s = grace if sig == signal.SIGINT else 5.0
                    try:
                        p.popen.wait(max(0.0, t_sent + wait_s - time.monotonic()))
                    except subprocess.TimeoutExpired:
                        pass
            for p in group:
                codes[p.spec.name] = p.popen.poll()
                if p.log is not None:
                    p.log.close()
        self.procs = []
        return codes


#: s a process that catches SIGUSR1 is given to write its stacks before SIGKILL
STACK_DUMP_WAIT_S = 1.0


def catches_signal(pid: int, sig: int) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (``SigCgt`` of /proc/<pid>/status)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    except (OSError, ValueError):
        pass
    return False


def _dump_stacks(procs: list[_Proc]) -> None:
    """SIGUSR1 to each process of ``procs`` that catches it (our nodes: faulthandler writes
    every thread's stack to their log), then wait ``STACK_DUMP_WAIT_S``: a process about to be
    killed for ignoring SIGINT and SIGTERM tells where it was stuck. A process with no
    handler is left alone (SIGUSR1 would end it, as SIGKILL is about to)."""
    dumped = [p for p in procs if catches_signal(p.popen.pid, signal.SIGUSR1)]
    for p in dumped:
        _log.warning(
            "%s ignored SIGINT and SIGTERM: its stacks (SIGUSR1) go to its log", p.spec.name
        )
        p.popen.send_signal(signal.SIGUSR1)
    if dumped:
        time.sleep(STACK_DUMP_WAIT_S)


def load_specs(path: Path | str) -> list[NodeSpec]:
    """Node specs from a JSON file: a list of objects with :class:`NodeSpec`'s fields."""
    doc = json.loads(Path(path).read_text())
    if not isinstance(doc, list):
        raise ValueError(f"{path}: expected a JSON list of node specs")
    scalar = ("name", "stop_timeout", "starts_paused")
    return [
        NodeSpec(**{k: v if k in scalar or v is None else tuple(v) for k, v in d.items()})
        for d in doc
    ]


def probe(want: dict, timeout: float) -> dict:
    """Wait (rclpy, this process) until the graph has what ``want`` lists; report what is missing.

    ``want`` keys: ``publishers`` (topics), ``services``, ``nodes``, ``recorded`` (topics of
    which the recorder has recorded at least one message).
    """
    import rclpy
    from std_srvs.srv import Trigger

    from primitive_wbc.recorder_node import COUNTS_SERVICE

    rclpy.init()
    node = rclpy.create_node("bringup_probe")
    client = node.create_client(Trigger, COUNTS_SERVICE)
    try:
        deadline = time.monotonic() + timeout
        while True:
            rclpy.spin_once(node, timeout_sec=0.05)
            missing = []
            missing += [t for t in want.get("publishers", []) if not node.count_publishers(t)]
            services = {name for name, _ in node.get_service_names_and_types()}
            missing += [s for s in want.get("services", []) if s not in services]
            names = {
                f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()
            } | set(node.get_node_names())
            missing += [n for n in want.get("nodes", []) if n not in names and "/" + n not in names]
            if want.get("recorded"):
                counts = _recorder_counts(node, client)
                missing += [f"{t} (recorder)" for t in want["recorded"] if not counts.get(t)]
            if not missing or time.monotonic() > deadline:
                return {"ready": not missing, "missing": missing}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def call_pause(pause: bool, timeout: float) -> int:
    """Call ``/sim_bridge/pause`` with ``pause`` (this process); 0 on success."""
    import rclpy
    from std_srvs.srv import SetBool

    rclpy.init()
    node = rclpy.create_node("bringup_pause")
    try:
        client = node.create_client(SetBool, topics.SIM_PAUSE)
        if not client.wait_for_service(timeout_sec=timeout):
            print(f"{topics.SIM_PAUSE} not available", file=sys.stderr)
            return 1
        future = client.call_async(SetBool.Request(data=pause))
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
        result = future.result()
        if result is None or not result.success:
            print(f"{topics.SIM_PAUSE} failed: {result}", file=sys.stderr)
            return 1
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _recorder_counts(node, client) -> dict[str, int]:
    """The recorder's counts per topic ({} if it does not answer within 1 s)."""
    import rclpy
    from std_srvs.srv import Trigger

    if not client.service_is_ready():
        return {}
    future = client.call_async(Trigger.Request())
    rclpy.spin_until_future_complete(node, future, timeout_sec=1.0)
    if not future.done() or future.result() is None:
        return {}
    return json.loads(future.result().message)


def main(args: list[str] | None = None) -> int:
    """Bring the graph up; stop it cleanly on Ctrl-C / SIGTERM or when a node dies."""
    parser = argparse.ArgumentParser(prog="primitive_wbc_bringup", description=__doc__)
    parser.add_argument("--bag-dir", default="bags", help="where bags go (default bags/)")
    parser.add_argument("--bag-name", default=None, help="bag name (default run_<date_time>)")
    parser.add_argument("--no-record", action="store_true", help="do not start the recorder")
    parser.add_argument(
        "--no-pin", action="store_true", help="do not place the nodes on CPUs (see above)"
    )
    parser.add_argument(
        "--layout",
        choices=LAYOUTS,
        default="composed",
        help="composed (default): sim_bridge and torque_controller in one process "
        "(primitive_wbc_loop); separate: each in its own",
    )
    parser.add_argument(
        "--recorder",
        choices=RECORDER_PLACES,
        default="in_loop",
        help="composed layout: the recorder in the loop's process (in_loop, default: the "
        "loop's topics straight into the bag) or a process of its own",
    )
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the graph")
    parser.add_argument("--log-dir", default=None, help="node logs to files here")
    parser.add_argument("--timeout", type=float, default=60.0, help="s for each node to be ready")
    parser.add_argument(
        "--specs",
        type=Path,
        default=None,
        help="JSON file: a list of NodeSpec fields (name, command, publishers, services, "
        "nodes, recorded) to start instead of the default graph",
    )
    parser.add_argument("--probe", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--pause", choices=("true", "false"), default=None, help=argparse.SUPPRESS)
    opts = parser.parse_args(args)
    if opts.probe is not None:
        print(json.dumps(probe(json.loads(opts.probe), opts.timeout)), flush=True)
        return 0
    if opts.pause is not None:
        return call_pause(opts.pause == "true", opts.timeout)
    logging.basicConfig(level=logging.INFO, format="[bringup] %(message)s")
    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda s, f: stop.append(s))
    signal.signal(signal.SIGTERM, lambda s, f: stop.append(s))
    bag_name = opts.bag_name or time.strftime("run_%Y%m%d_%H%M%S", time.gmtime())
    if opts.specs is not None:
        specs = load_specs(opts.specs)
    else:
        specs = default_specs(
            opts.bag_dir,
            bag_name,
            record=not opts.no_record,
            pin=not opts.no_pin,
            layout=opts.layout,
            recorder=opts.recorder,
        )
    graph = Graph(
        specs=specs,
        bag_dir=opts.bag_dir,
        bag_name=bag_name,
        domain_id=opts.domain_id,
        log_dir=opts.log_dir,
        ready_timeout=opts.timeout,
    )
    status = 0
    try:
        graph.start(stop_requested=lambda: bool(stop))
        if not stop:
            recording = any(records(s) for s in specs)
            where = f", recording to {graph.bag_path}" if recording else ""
            _log.info("graph up on ROS_DOMAIN_ID=%d%s; Ctrl-C to stop", graph.domain_id, where)
        while not stop:
            graph.check_alive()
            time.sleep(0.1)
    except RuntimeError as err:
        _log.error("%s", err)
        status = 1
    finally:
        codes = graph.stop()
        _log.info("stopped: %s", codes)
    return status


if __name__ == "__main__":
    sys.exit(main())
