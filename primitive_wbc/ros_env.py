"""Environment for ROS processes the project starts itself (tests, bring-up, benchmarks).

Pure Python: no rclpy import.
"""

from __future__ import annotations

import os
import signal
import subprocess


def isolated_ros_env(domain_id: int | None = None, base: dict[str, str] | None = None) -> dict:
    """A copy of the environment on its own DDS domain with localhost-only discovery.

    Two runs on one machine with different domain ids never see each other's topics.
    """
    env = dict(os.environ if base is None else base)
    if domain_id is None:
        domain_id = int(env.get("ROS_DOMAIN_ID", "0")) or (os.getpid() % 100) + 1
    if not 0 <= domain_id <= 101:
        raise ValueError(f"ROS_DOMAIN_ID must be in 0..101, got {domain_id}")
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("PYTHONUNBUFFERED", "1")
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
