"""Node parameters: one ROS 2 parameter YAML per node under ``config/``.

The files use the ROS 2 format (``<node>: {ros__parameters: {...}}``) so that
``ros2 run primitive_wbc <node> --ros-args --params-file config/<node>.yaml`` works on a
full ROS install. Nested mappings are ROS parameters with dotted names
(``scene.wall.x``). Cores never read ROS parameters: nodes (and tests, benchmarks)
turn these mappings into the frozen dataclasses the cores take.

Each node's parameters are declared once, in a :class:`Schema` of :class:`Param` (type,
default, description with units, range, read-only), next to the frozen config it builds:
the node declares its ``ParameterDescriptor`` s from it
(:func:`primitive_wbc.node_utils.declare_schema`), checks start-up values and run-time
changes with it, and its config reads its defaults from it. The YAML files must agree with
their schemas (``test/test_params.py``).

Pure Python: no rclpy import.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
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


# --------------------------------------------------------------------------------------
# Parameter schemas: one declaration per parameter (the ros2_controllers way)
# --------------------------------------------------------------------------------------

#: Parameter types, as ROS 2 names them (rcl_interfaces/ParameterType).
TYPES = ("bool", "integer", "double", "string", "double_array", "string_array")


class ParameterError(ValueError):
    """A parameter value that is refused; the message names the parameter and the reason."""


def _type_of(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "double"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        if value and all(isinstance(x, str) for x in value):
            return "string_array"
        return "double_array"
    raise TypeError(f"no parameter type for {value!r}")


@dataclass(frozen=True)
class Param:
    """One parameter: name, default, description (with units), range, read-only.

    Attributes
    ----------
    name : str
        Dotted name (``scene.wall.x``). One ``*`` segment makes it the template of the
        entries of a map (``scene.robot.posture.*``: one entry per joint name); see
        :class:`Schema`.
    default
        The default (a map entry's, for a template); its Python type is the parameter's
        type (``float`` -> double, ``int`` -> integer, a list of float -> double_array).
    description : str
        What it does, with its unit.
    lo, hi : float or None
        Range of a number (each element of an array), inclusive; None: unbounded.
    lo_open : bool
        The lower bound is exclusive (``> lo``: a period, a gain that must not be zero).
    choices : tuple or None
        The only values allowed (a string's options; ``(True,)``: a safety switch that
        cannot be turned off).
    length : int or None
        An array's required number of elements.
    read_only : bool
        Applied at start-up only: a run-time change is refused (``ros2 param set``).
    """

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple | None = None
    length: int | None = None
    read_only: bool = True

    @property
    def type(self) -> str:
        """The ROS 2 parameter type name (see :data:`TYPES`)."""
        if isinstance(self.default, list | tuple) and not self.default:
            return "string_array" if self.name.endswith(("links", "names")) else "double_array"
        return _type_of(self.default)

    @property
    def is_template(self) -> bool:
        return "*" in self.name.split(".")

    def constraints(self) -> str:
        """The range and choices in words (the descriptor's ``additional_constraints``)."""
        parts = []
        if self.choices is not None:
            parts.append("one of " + ", ".join(repr(c) for c in self.choices))
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            parts.append(f"<= {self.hi:g}")
        if self.length is not None:
            parts.append(f"{self.length} elements")
        parts.append("start-up only" if self.read_only else "applied at run time")
        return "; ".join(parts)

    def check(self, value: Any, name: str | None = None) -> Any:
        """``value`` converted to this parameter's type; :class:`ParameterError` names the
        parameter (``name``, e.g. a map entry's) and the reason otherwise."""
        name = name or self.name
        kind = self.type

        def fail(reason: str):
            raise ParameterError(f"parameter {name} = {value!r}: {reason}")

        if kind == "bool":
            if not isinstance(value, bool):
                fail("must be true or false")
        elif kind in ("integer", "double"):
            if isinstance(value, bool) or not isinstance(value, int | float):
                fail(f"must be a number ({kind})")
            if kind == "integer":
                if isinstance(value, float):
                    if not value.is_integer():
                        fail("must be an integer")
                    value = int(value)
            else:
                value = float(value)
            self._check_number(value, fail)
        elif kind == "string":
            if not isinstance(value, str):
                fail("must be a string")
        else:
            if isinstance(value, str | bytes) or not isinstance(value, list | tuple | Sequence):
                fail(f"must be a list ({kind})")
            value = list(value)
            if self.length is not None and len(value) != self.length:
                fail(f"must have {self.length} elements, not {len(value)}")
            if kind == "string_array":
                if not all(isinstance(x, str) for x in value):
                    fail("must be a list of strings")
            else:
                if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
                    fail("must be a list of numbers")
                value = [float(x) for x in value]
                for x in value:
                    self._check_number(x, fail)
        if self.choices == (True,) and value is not True:
            fail("a safety switch: cannot be switched off")
        if self.choices is not None and value not in self.choices:
            fail(f"must be one of {', '.join(repr(c) for c in self.choices)}")
        return value

    def _check_number(self, x: float, fail) -> None:
        if not math.isfinite(x):
            fail("must be finite")
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            fail(f"must be {'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None and x > self.hi:
            fail(f"must be <= {self.hi:g}")


class Schema:
    """Every parameter of one node: declared from it, checked by it, defaults from it.

    A map (parameters named ``<prefix>.<key>[.<field>]`` for keys that are not known in
    advance: joint names, contact names) is declared by templates whose name has ``*`` for
    the key, and has a default content (``maps``: prefix -> {key: value} or
    {key: {field: value}}). A map is one value: if the overrides name any entry of it, they
    replace its default content entirely (a standing posture does not inherit the seated
    one's joints); a map entry's fields the overrides leave out take the template's default.

    Parameters
    ----------
    node : str
        The node's name (the YAML's top-level key).
    params : sequence of Param
    maps : dict, optional
        Default content of each map, by the templates' prefix.
    """

    def __init__(
        self, node: str, params: Sequence[Param], maps: dict[str, dict[str, Any]] | None = None
    ) -> None:
        self.node = node
        self.params: dict[str, Param] = {}
        for p in params:
            if p.name in self.params:
                raise ValueError(f"{node}: parameter {p.name} declared twice")
            p.check(p.default)  # a schema whose default is out of its own range is a bug
            self.params[p.name] = p
        self.maps = dict(maps or {})
        self._templates = [p for p in self.params.values() if p.is_template]
        for prefix in self.maps:
            if not any(t.name.startswith(prefix + ".*") for t in self._templates):
                raise ValueError(f"{node}: map {prefix} has no template")

    def __getitem__(self, name: str) -> Param:
        return self.params[name]

    def default(self, name: str) -> Any:
        """The default of a (fixed-name) parameter."""
        return self.params[name].default

    def find(self, name: str) -> Param | None:
        """The declaration of ``name``: its own, or the template of the map entry it is."""
        if name in self.params:
            return self.params[name]
        parts = name.split(".")
        for t in self._templates:
            tparts = t.name.split(".")
            if len(tparts) == len(parts) and all(
                a in ("*", b) for a, b in zip(tparts, parts, strict=True)
            ):
                return t
        return None

    def _map_of(self, name: str) -> str | None:
        for prefix in self.maps:
            if name.startswith(prefix + ".") and name not in self.params:
                return prefix
        return None

    def defaults(self) -> dict[str, Any]:
        """Flat ``{name: default}`` of every fixed parameter and of the maps' default content."""
        out = {n: p.default for n, p in self.params.items() if not p.is_template}
        for prefix, content in self.maps.items():
            out.update(self._map_entries(prefix, flatten(content, prefix + ".")))
        return out

    def _map_entries(self, prefix: str, given: dict[str, Any]) -> dict[str, Any]:
        """Map entries ``given`` (flat) completed with their templates' field defaults."""
        out = dict(given)
        keys = {n[len(prefix) + 1 :].split(".")[0] for n in given}
        for t in self._templates:
            if t.name.startswith(prefix + ".*."):
                field = t.name[len(prefix) + 3 :]
                for k in keys:
                    out.setdefault(f"{prefix}.{k}.{field}", t.default)
        return out

    def resolve(self, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """The flat parameters of a start: defaults, then ``overrides`` (flat names), every
        value checked and converted. :class:`ParameterError` names an unknown parameter or
        a refused value."""
        overrides = dict(overrides or {})
        out = {n: p.default for n, p in self.params.items() if not p.is_template}
        by_map: dict[str, dict[str, Any]] = {m: {} for m in self.maps}
        for name, value in overrides.items():
            if name == "use_sim_time":
                continue
            spec = self.find(name)
            if spec is None:
                raise ParameterError(f"parameter {name}: unknown to {self.node}")
            value = spec.check(value, name)
            prefix = self._map_of(name)
            if prefix is not None:
                by_map[prefix][name] = value
            else:
                out[name] = value
        for prefix, given in by_map.items():
            if not given:
                given = flatten(self.maps[prefix], prefix + ".")
            out.update(self._map_entries(prefix, given))
        return out

    def check_set(self, name: str, value: Any) -> str | None:
        """Why a run-time change of ``name`` to ``value`` is refused (None: accepted)."""
        spec = self.find(name)
        if spec is None:
            return f"parameter {name}: unknown to {self.node}"
        if spec.read_only:
            return f"parameter {name} is read-only: applied at start-up only"
        try:
            spec.check(value, name)
        except ParameterError as e:
            return str(e)
        return None

    def check_file(self, path: Path | str) -> dict[str, Any]:
        """Check a ROS 2 parameter file of this node; its resolved flat parameters."""
        return self.resolve(flatten(load_params(self.node, path)))
