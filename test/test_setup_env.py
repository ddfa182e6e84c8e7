"""``make setup``'s venv as an ament prefix: ``. .venv/bin/activate`` exports
AMENT_PREFIX_PATH with the venv (what a stock ``ros2 run`` needs), ``deactivate`` restores it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PATCH = ROOT / "scripts" / "activate_ament.py"
VENV = Path(sys.prefix)  # the venv these tests run in (make setup's .venv)

# after activation (twice): the path, and the prefix ament_index finds for the package (as
# ros2 run does); then the path after deactivate
SHELL = """
. "$1/bin/activate"
echo "active=$AMENT_PREFIX_PATH"
. "$1/bin/activate"
echo "again=$AMENT_PREFIX_PATH"
python -c 'from ament_index_python.packages import get_package_prefix as p
print("prefix=" + p("primitive_wbc"))' 2>/dev/null
deactivate
echo "after=${AMENT_PREFIX_PATH-<unset>}"
"""


def _source(venv: Path, ament: str | None) -> dict[str, str]:
    """Run SHELL with ``venv``, AMENT_PREFIX_PATH ``ament`` (None: unset) before; its lines."""
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "VIRTUAL_ENV")}
    if ament is not None:
        env["AMENT_PREFIX_PATH"] = ament
    res = subprocess.run(
        ["bash", "-c", SHELL, "bash", str(venv)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    return dict(line.split("=", 1) for line in res.stdout.splitlines())


@pytest.mark.parametrize("before", [None, "/opt/ros/jazzy"])
def test_activate_puts_the_venv_on_the_ament_prefix_path(before):
    got = _source(VENV, before)
    expected = str(VENV) if before is None else f"{VENV}:{before}"
    assert got["active"] == expected
    assert got["again"] == expected  # once, however often activated
    # what `ros2 run primitive_wbc sim_bridge` looks up: the package's prefix, then
    # lib/primitive_wbc/sim_bridge in it
    assert got["prefix"] == str(VENV)
    assert os.access(VENV / "lib" / "primitive_wbc" / "sim_bridge", os.X_OK)
    assert got["after"] == (before or "<unset>")


def test_patch_is_idempotent_and_applies_to_an_existing_venv(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    activate = venv / "bin" / "activate"
    original = activate.read_text()
    first = subprocess.run(
        [sys.executable, str(PATCH), str(activate)], capture_output=True, text=True
    )
    assert first.returncode == 0 and "exports AMENT_PREFIX_PATH" in first.stdout
    patched = activate.read_text()
    assert patched != original and patched.count("activate_ament.py") == 2
    second = subprocess.run(
        [sys.executable, str(PATCH), str(activate)], capture_output=True, text=True
    )
    assert second.returncode == 0 and second.stdout == ""
    assert activate.read_text() == patched  # unchanged: setup.sh may run it every time
    got = _source(venv, "/opt/ros/jazzy")
    assert got["active"] == got["again"] == f"{venv}:/opt/ros/jazzy"
    assert got["after"] == "/opt/ros/jazzy"


def test_patch_refuses_a_file_that_is_not_an_activate_script(tmp_path):
    other = tmp_path / "activate"
    other.write_text("echo hello\n")
    res = subprocess.run([sys.executable, str(PATCH), str(other)], capture_output=True, text=True)
    assert res.returncode == 1
    assert (
        res.stderr == f"[setup] {other}: no deactivate function (not a venv's activate script?)\n"
    )
    assert other.read_text() == "echo hello\n"
