"""Node parameters: one ROS 2 parameter YAML per node under ``config/``.

The files use the ROS 2 format (``<node>: {ros__parameters: {...}}``) so that
``ros2 run primitive_wbc <node> --ros-args --params-file config/<node>.yaml`` works on a
full ROS install. Nested mappings are ROS parameters with dotted names
(``scene.wall.x``). Cores never read ROS parameters: nodes (and tests, benchmarks)
turn these mappings into the frozen dataclasses the cores take.

Pure Python: no rclpy import.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml


def config_dir() -> Path:
    """The ``config/`` directory: the checkout's, or ``share/primitive_wbc/config`` if installed."""
    env = os.environ.get("PRIMITIVE_WBC_CONFIG")
    if env:
        return Path(env)
    here = Path(__file__).resolve().parent.parent / "config"
    if here.is_dir():
        return here
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("primitive_wbc")) / "config"


def load_params(node_name: str, path: Path | str | None = None) -> dict[str, Any]:
    """Return the nested ``ros__parameters`` mapping of ``node_name`` from its YAML file."""
    path = Path(path) if path is not None else config_dir() / f"{node_name}.yaml"
    with open(path) as f:
        doc = yaml.safe_load(f) or {}
    for key in (node_name, f"/{node_name}", "/**"):
        if key in doc:
            return dict(doc[key].get("ros__parameters", {}))
    raise KeyError(f"{path}: no '{node_name}: ros__parameters:' section")


def flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> ``{"a.b.c": value}`` as ROS 2 names nested parameters."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """``{"a.b.c": value}`` -> nested mapping (the inverse of :func:`flatten`)."""
    out: dict[str, Any] = {}
    for name, value in flat.items():
        node = out
        *parents, leaf = name.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out
