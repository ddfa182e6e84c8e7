"""The graph's DDS stays on this machine unless asked (issue 10): ``primitive_wbc.ros_env``.

- The environment: a loopback-only Fast DDS profile by default, multi-host on
  ``PRIMITIVE_WBC_NETWORK=hosts``.
- A real node (sim_bridge) started with it has no UDP socket bound to anything but loopback
  (from ``/proc/<pid>/net/udp{,6}`` and the socket inodes of ``/proc/<pid>/fd``). Before, with
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` alone, rmw_fastrtps bound 0.0.0.0 and the
  host's external address.
- Two "hosts" (network namespaces joined by a veth pair): a node on one, in the default
  mode, is not seen from the other even when the other names it as a static peer; with
  ``hosts`` on both sides its topic crosses. Skipped where network namespaces cannot be made.
"""

from __future__ import annotations

import ipaddress
import os
import shutil
import socket
import struct
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
import rclpy
import rclpy.executors
from rosgraph_msgs.msg import Clock

from primitive_wbc import topics
from primitive_wbc.ros_env import (
    NETWORK_ENV,
    PROFILE_ENVS,
    isolated_ros_env,
    loopback_profile,
    network_mode,
    stop_process,
)

PY = sys.executable


# ---- the environment ----------------------------------------------------------------------
def test_default_is_the_loopback_profile_on_its_own_domain():
    env = isolated_ros_env(42, base={})
    assert env["ROS_DOMAIN_ID"] == "42"
    assert env[NETWORK_ENV] == "local"
    # SYSTEM_DEFAULT: rmw_fastrtps takes the profile as it is (LOCALHOST replaces its transports)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    for var in PROFILE_ENVS:
        assert env[var] == str(loopback_profile())
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID"):
        isolated_ros_env(500, base={})


def test_two_processes_never_claim_the_same_domain():
    """The domain a test run or graph takes is locked for its lifetime: a second process
    asking for the same first choice gets another one, and gets it back once the first ends."""
    code = "import sys, time; from primitive_wbc.ros_env import claim_domain; "
    hold = subprocess.Popen(
        [PY, "-c", code + "print(claim_domain(77), flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        held = int(hold.stdout.readline())
        other = subprocess.run(
            [PY, "-c", code + f"print(claim_domain({held}))"], capture_output=True, text=True
        )
        assert int(other.stdout) != held, other.stderr
    finally:
        hold.kill()
        hold.wait()
    again = subprocess.run(
        [PY, "-c", code + f"print(claim_domain({held}))"], capture_output=True, text=True
    )
    assert int(again.stdout) == held, again.stderr


def test_profile_allows_loopback_only():
    root = ET.parse(loopback_profile()).getroot()
    ns = {"p": root.tag[1:].split("}")[0]}
    kinds = {
        t.findtext("p:transport_id", "", ns): t
        for t in root.iterfind("p:transport_descriptors/p:transport_descriptor", ns)
    }
    rtps = root.find("p:participant/p:rtps", ns)
    assert rtps.findtext("p:useBuiltinTransports", "", ns) == "false"
    used = [kinds[t.text] for t in rtps.iterfind("p:userTransports/p:transport_id", ns)]
    # UDPv4 on 127.0.0.1 and shared memory (no socket), nothing else
    assert sorted(t.findtext("p:type", "", ns) for t in used) == ["SHM", "UDPv4"]
    (udp,) = [t for t in used if t.findtext("p:type", "", ns) == "UDPv4"]
    allowed = [a.text for a in udp.iterfind("p:interfaceWhiteList/p:address", ns)]
    assert allowed == ["127.0.0.1"]
    addresses = [a.text for a in rtps.iterfind(".//p:locator/p:udpv4/p:address", ns)]
    assert addresses and set(addresses) == {"127.0.0.1"}
    assert rtps.find("p:builtin/p:metatrafficMulticastLocatorList", ns) is None


def test_hosts_mode_is_subnet_discovery_without_our_profile():
    local = isolated_ros_env(7, base={})
    env = isolated_ros_env(base={**local, NETWORK_ENV: "hosts"})
    assert env["ROS_DOMAIN_ID"] == "7"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert not any(var in env for var in PROFILE_ENVS)
    # the argument wins over the variable; a user's own profile is kept in hosts mode
    own = {PROFILE_ENVS[0]: "/etc/my_fastdds.xml", NETWORK_ENV: "local"}
    env = isolated_ros_env(7, base=own, network="hosts")
    assert env[PROFILE_ENVS[0]] == "/etc/my_fastdds.xml"
    assert env[NETWORK_ENV] == "hosts"


def test_unknown_network_mode_is_a_clear_error():
    with pytest.raises(ValueError, match=f"{NETWORK_ENV} must be one of"):
        isolated_ros_env(base={NETWORK_ENV: "internet"})
    with pytest.raises(ValueError, match="network must be one of"):
        isolated_ros_env(base={}, network="lan")
    assert network_mode({}) == "local"


def test_other_rmw_gets_localhost_discovery():
    env = isolated_ros_env(3, base={"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert not any(var in env for var in PROFILE_ENVS)


def test_profile_is_written_once(tmp_path):
    first = loopback_profile(tmp_path)
    mtime = first.stat().st_mtime_ns
    assert loopback_profile(tmp_path) == first
    assert first.stat().st_mtime_ns == mtime
    assert [p.name for p in tmp_path.iterdir()] == [first.name]  # no temporary left over


# ---- a real node's sockets ----------------------------------------------------------------
def udp_sockets(pid: int) -> list[tuple[str, int]]:
    """(local address, port) of every UDP socket (IPv4 and IPv6) process ``pid`` holds."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue  # closed meanwhile
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    found = []
    for table, family in (("udp", socket.AF_INET), ("udp6", socket.AF_INET6)):
        with open(f"/proc/{pid}/net/{table}") as f:
            rows = f.read().splitlines()[1:]
        for row in rows:
            fields = row.split()
            if fields[9] not in inodes:
                continue
            hex_addr, hex_port = fields[1].split(":")
            # the kernel prints each 32-bit word of the address in host (little-endian) order
            words = [int(hex_addr[i : i + 8], 16) for i in range(0, len(hex_addr), 8)]
            packed = b"".join(struct.pack("<I", w) for w in words)
            found.append((socket.inet_ntop(family, packed), int(hex_port, 16)))
    return found


def test_real_node_binds_loopback_only(tmp_path):
    log = tmp_path / "sim_bridge.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [PY, "-m", "sim_bridge_pkg.sim_bridge_node"],
            env=isolated_ros_env(),
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("socket_test", context=context)
        clocks = []
        node.create_subscription(Clock, topics.CLOCK, clocks.append, 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 60.0
        while not clocks and time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        assert clocks, f"no /clock from sim_bridge\n{log.read_text()[-3000:]}"
        sockets = udp_sockets(proc.pid)
        threads = [
            Path(f"/proc/{proc.pid}/task/{t}/comm").read_text().strip()
            for t in os.listdir(f"/proc/{proc.pid}/task")
        ]
    finally:
        rclpy.try_shutdown(context=context)
        status = stop_process(proc)
    assert status == 0, log.read_text()[-3000:]
    assert len(sockets) >= 2, sockets  # discovery and user traffic at least
    exposed = [(a, p) for a, p in sockets if not ipaddress.ip_address(a).is_loopback]
    assert not exposed, f"sim_bridge has UDP sockets on {exposed} (all: {sockets})"
    # and it receives user data through shared memory: Fast DDS's receive thread of a
    # shared-memory port is dds.shm.<port> (dds.shm.wdog alone: the segments are made, and
    # every message goes through UDP)
    assert any(t.startswith("dds.shm.") and t != "dds.shm.wdog" for t in threads), threads


# ---- two hosts: network namespaces joined by a veth pair ----------------------------------
TALKER = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("net_talker")
    pub = node.create_publisher(String, "/net_test/chatter", 10)
    end = time.monotonic() + float(sys.argv[1])
    try:
        while time.monotonic() < end:
            pub.publish(String(data="hello"))
            rclpy.spin_once(node, timeout_sec=0.05)
    except KeyboardInterrupt:
        pass
    """
)

# Prints how many messages arrived within argv[1] s (it stops at 3).
LISTENER = textwrap.dedent(
    """
    import sys, time
    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("net_listener")
    got = []
    node.create_subscription(String, "/net_test/chatter", got.append, 10)
    end = time.monotonic() + float(sys.argv[1])
    while time.monotonic() < end and len(got) < 3:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(len(got), flush=True)
    """
)

GRAPH_ADDR, OTHER_ADDR = "198.18.0.1", "198.18.0.2"  # the test's own hosts (benchmark range)


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture
def two_hosts():
    """Namespaces ``graph`` and ``other``, a veth pair between them (198.18.0.1 / .2), lo up
    and multicast routed onto the veth in each; removed afterwards."""
    if shutil.which("ip") is None:
        pytest.skip("no ip(8) here")
    tag = f"pw{os.getpid() % 100000}"
    graph, other = f"{tag}g", f"{tag}o"
    made = []
    try:
        for ns in (graph, other):
            res = _ip("netns", "add", ns)
            if res.returncode:
                pytest.skip(f"network namespaces not permitted: {res.stderr.strip()}")
            made.append(ns)
        ends = {graph: (f"{tag}vg", GRAPH_ADDR), other: (f"{tag}vo", OTHER_ADDR)}
        steps = [
            ("link", "add", ends[graph][0], "netns", graph, "type", "veth")
            + ("peer", "name", ends[other][0], "netns", other)
        ]
        for ns, (dev, addr) in ends.items():
            steps += [
                ("-n", ns, "addr", "add", f"{addr}/24", "dev", dev),
                ("-n", ns, "link", "set", "lo", "up"),
                ("-n", ns, "link", "set", dev, "up"),
                ("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev),
            ]
        for step in steps:
            res = _ip(*step)
            if res.returncode:
                pytest.skip(f"cannot set up the veth pair (ip {' '.join(step)}): {res.stderr}")
        yield graph, other
    finally:
        for ns in made:  # deleting a namespace deletes its end of the veth pair
            _ip("netns", "del", ns)


def _in_namespace(ns: str, script, env: dict, *args: str, **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        ["ip", "netns", "exec", ns, PY, str(script), *args], env=env, text=True, **kwargs
    )


def _received(ns: str, script, env: dict, seconds: float) -> int:
    proc = _in_namespace(ns, script, env, str(seconds), stdout=subprocess.PIPE)
    out, _ = proc.communicate(timeout=seconds + 60)
    assert proc.returncode == 0, out
    return int(out.strip().splitlines()[-1])


def test_second_host_sees_the_graph_only_in_hosts_mode(two_hosts, tmp_path):
    graph, other = two_hosts
    talker, listener = tmp_path / "talker.py", tmp_path / "listener.py"
    talker.write_text(TALKER)
    listener.write_text(LISTENER)
    domain = int(os.environ["ROS_DOMAIN_ID"])
    local = isolated_ros_env(domain, network="local")
    hosts = isolated_ros_env(domain, network="hosts")
    # the other host tries hardest: multicast discovery and the graph host as a static peer
    prying = {**hosts, "ROS_STATIC_PEERS": GRAPH_ADDR}

    # default: the graph host's own nodes get the topic, the other host gets nothing
    proc = _in_namespace(graph, talker, local, "60")
    try:
        assert _received(graph, listener, local, 20.0) == 3  # the talker is up and serving
        assert _received(other, listener, prying, 8.0) == 0
    finally:
        stop_process(proc)

    # PRIMITIVE_WBC_NETWORK=hosts on both: the topic crosses the veth pair
    proc = _in_namespace(graph, talker, hosts, "60")
    try:
        assert _received(other, listener, hosts, 20.0) == 3
    finally:
        stop_process(proc)
