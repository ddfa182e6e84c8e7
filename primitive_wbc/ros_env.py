"""Environment for ROS processes the project starts itself (tests, bring-up, benchmarks).

Two network modes, chosen by ``PRIMITIVE_WBC_NETWORK`` (or the ``network`` argument):

``local`` (the default)
    Nothing leaves the machine, and nothing from outside reaches the graph: every Fast DDS
    participant uses the profile of :func:`loopback_profile` (UDPv4 on 127.0.0.1 only, plus
    shared memory; unicast discovery to 127.0.0.1, no multicast), with
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` so that rmw_fastrtps takes the profile as
    it is. (``LOCALHOST`` alone is not enough: rmw_fastrtps then replaces the transports with
    its own, whose sockets are bound to 0.0.0.0 and to the host's external addresses, so
    another host that names this one as a peer is answered. Measured with Jazzy's Fast DDS
    2.14.) Plain ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` participants on the same domain,
    such as a ``ros2`` CLI or ``primitive_wbc_goal``, still discover the graph.
``hosts``
    The graph spans machines: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (multicast discovery,
    every interface) on the given domain, and no profile of ours. Every host of the graph
    runs with the same ``ROS_DOMAIN_ID``.

Another RMW than rmw_fastrtps_cpp gets ``LOCALHOST`` in the ``local`` mode (the profile is
Fast DDS's).

Pure Python: no rclpy import.
"""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import tempfile
from pathlib import Path

#: Environment variable that selects the network mode: ``local`` (default) or ``hosts``.
NETWORK_ENV = "PRIMITIVE_WBC_NETWORK"
NETWORK_MODES = ("local", "hosts")
#: Fast DDS 2.x reads the first, 3.x the second; both are set to the same file.
PROFILE_ENVS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
_FASTDDS_RMW = ("rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")
_PROFILE_PREFIX = "primitive_wbc_fastdds_loopback_"

#: Participants one host's discovery reaches through 127.0.0.1 (Fast DDS tries the
#: well-known ports of participant ids 0..n-1; its default 4 is too few for the graph plus
#: tools and tests, rmw_fastrtps's LOCALHOST mode uses 32).
MAX_LOCAL_PARTICIPANTS = 32

#: User data between this machine's participants goes through shared memory (Fast DDS
#: prefers it to UDP for a reader on the same host). Until the profile stopped naming a
#: UDP-only ``defaultUnicastLocatorList`` it went through UDP on 127.0.0.1: each 1 kHz
#: message cost its writer 13 us of CPU in the publishing thread and a UDP receive thread
#: on the reader's side, against 5 us with shared memory (2.7 kB, one reader in another
#: process; ``dds.shm.<port>`` receive threads appear only now).
#: Shared-memory segment of each participant, bytes (Fast DDS's default 512 kB is less than
#: one 900-point /reference_trajectory of all 29 joints: ~630 kB of positions, velocities
#: and accelerations; the demo's touch sends the moving joints only, ~100 kB).
SHM_SEGMENT_BYTES = 4 * 1024 * 1024
#: Heartbeat period of every reliable writer, ns: a lost fragment is asked for again after
#: the next heartbeat (Fast DDS's default 3 s: a trajectory whose fragment was lost on a
#: loaded machine came 3.0-3.1 s after its publication, past its stamped start).
HEARTBEAT_PERIOD_NS = 100_000_000

LOOPBACK_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- primitive_wbc (primitive_wbc/ros_env.py): DDS on this machine only. UDPv4 bound to
     127.0.0.1 and shared memory; discovery by unicast to 127.0.0.1, no multicast. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>primitive_wbc_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
      <maxInitialPeersRange>{MAX_LOCAL_PARTICIPANTS}</maxInitialPeersRange>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>primitive_wbc_shm</transport_id>
      <type>SHM</type>
      <segment_size>{SHM_SEGMENT_BYTES}</segment_size>
    </transport_descriptor>
  </transport_descriptors>
  <data_writer profile_name="primitive_wbc_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>{HEARTBEAT_PERIOD_NS}</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
  <participant profile_name="primitive_wbc_loopback" is_default_profile="true">
    <rtps>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <!-- no defaultUnicastLocatorList: each user transport offers its own (UDPv4 on the
           white-listed 127.0.0.1, and shared memory); a list of the UDP locator alone
           made every message between our processes go through UDP -->
      <userTransports>
        <transport_id>primitive_wbc_udp_loopback</transport_id>
        <transport_id>primitive_wbc_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "primitive_wbc"


def loopback_profile(directory: Path | None = None) -> Path:
    """The Fast DDS XML profile of the ``local`` mode, written once (atomically).

    The file is named by a hash of its content, so a changed profile never reuses an old
    file and concurrent writers write the same bytes. Default directory:
    ``$XDG_CACHE_HOME/primitive_wbc`` (``~/.cache/primitive_wbc``), or the temporary
    directory where that is not writable.

    Raises
    ------
    OSError
        If neither directory can be written.
    """
    digest = hashlib.sha256(LOOPBACK_PROFILE.encode()).hexdigest()[:12]
    name = f"{_PROFILE_PREFIX}{digest}.xml"
    candidates = [directory] if directory is not None else [_cache_dir(), _tmp_dir()]
    error: OSError | None = None
    for folder in candidates:
        path = Path(folder) / name
        if path.is_file() and path.read_text() == LOOPBACK_PROFILE:
            return path
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".profile_", suffix=".xml")
            with os.fdopen(fd, "w") as out:
                out.write(LOOPBACK_PROFILE)
            os.replace(tmp, path)
            return path
        except OSError as err:
            error = err
    raise OSError(f"cannot write the DDS profile {name} into {candidates}: {error}")


def _tmp_dir() -> Path:
    return Path(tempfile.gettempdir()) / f"primitive_wbc-{os.getuid()}"


def network_mode(env: dict[str, str] | None = None) -> str:
    """``PRIMITIVE_WBC_NETWORK`` of ``env`` (default ``os.environ``): ``local`` or ``hosts``.

    Raises
    ------
    ValueError
        For any other value.
    """
    value = (os.environ if env is None else env).get(NETWORK_ENV, "") or "local"
    if value not in NETWORK_MODES:
        raise ValueError(f"{NETWORK_ENV} must be one of {NETWORK_MODES}, got {value!r}")
    return value


_claimed: dict[int, object] = {}


def claim_domain(first: int | None = None, new: bool = False) -> int:
    """A ``ROS_DOMAIN_ID`` (1..101) no other process on this machine has claimed.

    Tries the domains from ``first`` (default: one from the pid) upwards, taking an exclusive
    ``flock`` on ``<tmp>/primitive_wbc-domain-<id>.lock`` for each until one is free; the lock
    is held until this process exits (the kernel drops it, even on kill -9). Two test runs
    or graphs started at once on one machine therefore never share a domain, where a domain
    from the pid alone collided (pids 100 apart).

    ``new``: one this process has not claimed before (a test's graph of its own); else the
    first this process holds, if any.

    Raises
    ------
    RuntimeError
        When all 101 domains are claimed.
    """
    import fcntl  # POSIX only, as the rest of the graph

    start = (os.getpid() % 100) if first is None else first - 1
    for k in range(101):
        domain = (start + k) % 101 + 1
        if domain in _claimed:
            if new:
                continue
            return domain
        f = open(Path(tempfile.gettempdir()) / f"primitive_wbc-domain-{domain}.lock", "a")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _claimed[domain] = f  # kept open: the lock lives as long as this process
        return domain
    raise RuntimeError("all ROS domains 1..101 are claimed by other processes on this machine")


def isolated_ros_env(
    domain_id: int | None = None,
    base: dict[str, str] | None = None,
    network: str | None = None,
) -> dict:
    """A copy of the environment on its own DDS domain, this machine only by default.

    Parameters
    ----------
    domain_id
        ``ROS_DOMAIN_ID`` (0..101); default: the environment's, else :func:`claim_domain`.
        Two runs on one machine with different domain ids never see each other's topics.
    base
        The environment to copy (default ``os.environ``).
    network
        ``local`` (loopback only) or ``hosts`` (discovery across the subnet); default:
        ``PRIMITIVE_WBC_NETWORK`` of ``base``, else ``local``. See the module docstring.

    Raises
    ------
    ValueError
        For a domain id out of range or an unknown network mode.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None:
        domain_id = int(env.get("ROS_DOMAIN_ID", "0")) or claim_domain()
    if not 0 <= domain_id <= 101:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..101, got {domain_id}")
    if network is None:
        network = network_mode(env)
    elif network not in NETWORK_MODES:
        raise ValueError(f"network must be one of {NETWORK_MODES}, got {network!r}")
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env[NETWORK_ENV] = network  # the processes it starts keep the mode
    for var in PROFILE_ENVS:  # a profile of ours inherited from a parent: this mode decides
        if Path(env.get(var, "")).name.startswith(_PROFILE_PREFIX):
            del env[var]
    if network == "hosts":
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    elif env["RMW_IMPLEMENTATION"] in _FASTDDS_RMW:
        profile = str(loopback_profile())
        for var in PROFILE_ENVS:
            env[var] = profile
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    else:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def use_isolated_ros_env(domain_id: int | None = None, network: str | None = None) -> dict:
    """Make ``os.environ`` the :func:`isolated_ros_env` (for this process's own nodes).

    Call it before this process creates its first rclpy context: the RMW reads the
    environment then. Returns the environment.
    """
    env = isolated_ros_env(domain_id, network=network)
    for name in set(os.environ) - set(env):
        del os.environ[name]
    os.environ.update(env)
    return env


def stop_process(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    """Stop a node process as Ctrl-C would (SIGINT), killing it after ``timeout`` s.

    Returns its exit status.
    """
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode
