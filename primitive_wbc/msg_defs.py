"""Complete ``ros2msg`` message definitions and type hashes from the ament prefix.

A bag's schema must hold the *complete* definition of its type: the type's own ``.msg`` text
followed by the text of every type it uses, recursively, each preceded by the two-line
delimiter of rosbag2's ``ros2msg`` encoding::

    ================================================================================
    MSG: pkg/Type

This module builds them from the interface files installed under
``<prefix>/share/<pkg>/{msg,srv}/`` (the venv is an ament prefix), the same files rosbag2's
``LocalMessageDefinitionSource`` reads: dependencies are found from the field types of each
definition, a bare type name (``Goal``) belongs to the package of the definition that uses it,
each dependency is written once, in the order of first use.

Service event types
-------------------
Service introspection publishes ``pkg/srv/Foo_Event`` on ``<service>/_service_event``. No
``Foo_Event.msg`` is installed (only ``Foo.srv``, ``Foo.idl`` and ``Foo.json``), so, as rosidl
derives the type (``rosidl_parser.definition.Service``), the event is::

    service_msgs/ServiceEventInfo info
    Foo_Request[<=1] request
    Foo_Response[<=1] response

with ``pkg/Foo_Request`` and ``pkg/Foo_Response`` the two halves of ``Foo.srv`` (split at its
``---`` line), each written as a dependency like a message (``MSG: pkg/Foo_Request``).
``pkg/srv/Foo_Request`` and ``pkg/srv/Foo_Response`` topics get the same halves.

Readers built on rosidl_adapter's ``.msg`` parser (``mcap_ros2`` 0.6 included) refuse a type
*named* ``Foo_Event`` (its name check strips ``_Request``/``_Response`` but not ``_Event``), so
they cannot decode these channels, whatever the text; rclpy's deserializer (``Foo.Event``)
and rosbag2 itself read them. Select topics when reading a bag with ``mcap_ros2``.

Pure Python: no rclpy import.
"""

from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path

DELIMITER = "=" * 80 + "\n"

PRIMITIVE_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    }
)

# A field line starts with its type: "pkg/Type[] name", "Type name", "string<=5 name".
_FIELD_TYPE = re.compile(r"^\s*([A-Za-z][A-Za-z0-9_/]*)(?:<=\d+)?(?:\[[^\]]*\])?\s+[A-Za-z]")
_SERVICE_SUFFIXES = ("_Request", "_Response", "_Event")


def share_dirs() -> list[Path]:
    """The ``share/`` directories searched: ``$AMENT_PREFIX_PATH`` entries, then ``sys.prefix``."""
    dirs = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)]
    dirs.append(Path(sys.prefix) / "share")
    seen: list[Path] = []
    for d in dirs:
        if str(d) != "share" and d not in seen:
            seen.append(d)
    return seen


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``"pkg/msg/Type"`` or ``"pkg/Type"`` -> ``(pkg, namespace, Type)``.

    Raises
    ------
    ValueError
        If the name has neither form.
    """
    parts = type_name.split("/")
    if len(parts) == 2 and all(parts):
        return parts[0], "msg", parts[1]
    if len(parts) == 3 and all(parts):
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS 2 type name: {type_name!r} (expected 'pkg/msg/Type')")


def _find_file(package: str, namespace: str, filename: str) -> Path:
    for share in share_dirs():
        path = share / package / namespace / filename
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"no {package}/{namespace}/{filename} under any of "
        f"{[str(d) for d in share_dirs()]} (is the interface package installed?)"
    )


def _split_srv(text: str) -> tuple[str, str]:
    """The request and response halves of a ``.srv`` text (split at its ``---`` line)."""
    lines = text.splitlines(keepends=True)
    for i, line in enumerate(lines):
        if line.strip() == "---":
            return "".join(lines[:i]), "".join(lines[i + 1 :])
    raise ValueError("a .srv file without a '---' line")


@cache
def own_definition(type_name: str) -> str:
    """The ``.msg`` text of one type (no dependencies).

    ``pkg/srv/Foo_Request`` / ``_Response`` are the halves of ``Foo.srv``; ``pkg/srv/Foo_Event``
    is generated as rosidl derives it (see the module docstring).
    """
    package, namespace, name = split_type_name(type_name)
    if namespace == "msg":
        return _find_file(package, "msg", name + ".msg").read_text()
    if namespace == "srv":
        for suffix in _SERVICE_SUFFIXES:
            if name.endswith(suffix):
                service = name[: -len(suffix)]
                break
        else:
            raise ValueError(f"{type_name}: a srv type must end in one of {_SERVICE_SUFFIXES}")
        request, response = _split_srv(_find_file(package, "srv", service + ".srv").read_text())
        if suffix == "_Request":
            return request
        if suffix == "_Response":
            return response
        return (
            "service_msgs/ServiceEventInfo info\n"
            f"{service}_Request[<=1] request\n"
            f"{service}_Response[<=1] response\n"
        )
    raise ValueError(f"{type_name}: only msg and srv types are supported")


def dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a ``.msg`` text as ``pkg/Type``, in order of first use.

    Constants (``uint8 FOO = 1``) are primitive and skipped; comments are ignored.
    """
    out: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0]
        match = _FIELD_TYPE.match(line)
        if match is None:
            continue
        base = match.group(1)
        if base in PRIMITIVE_TYPES:
            continue
        dep = base if "/" in base else f"{package}/{base}"
        if dep not in out:
            out.append(dep)
    return out


def _lookup_name(dep: str, package: str) -> str:
    """Where a dependency ``pkg/Type`` of a definition in ``package`` lives (msg or srv)."""
    dep_pkg, _, dep_name = split_type_name(dep)
    parts = dep.split("/")
    if len(parts) == 3:
        return dep
    if dep_name.endswith(("_Request", "_Response")) and dep_pkg == package:
        try:
            _find_file(dep_pkg, "msg", dep_name + ".msg")
        except FileNotFoundError:
            return f"{dep_pkg}/srv/{dep_name}"
    return f"{dep_pkg}/msg/{dep_name}"


@cache
def complete_definition(type_name: str) -> str:
    """The complete ``ros2msg`` definition of ``type_name`` (``pkg/msg/Type`` or ``pkg/srv/...``).

    The type's own text, then every dependency (recursively, each once) after the rosbag2
    delimiter ``"=" * 80 + "\\nMSG: pkg/Type\\n"``.

    Raises
    ------
    FileNotFoundError
        If a definition file is not installed.
    """
    package, _, _ = split_type_name(type_name)
    seen: set[str] = set()

    def expand(text: str, pkg: str, depth: int) -> str:
        if depth > 50:
            raise RecursionError(f"definition of {type_name} nests deeper than 50")
        out = text
        for dep in dependencies(text, pkg):
            if dep in seen:
                continue
            seen.add(dep)
            lookup = _lookup_name(dep, pkg)
            dep_text = own_definition(lookup)
            if not out.endswith("\n"):
                out += "\n"
            out += DELIMITER + f"MSG: {dep}\n" + expand(dep_text, dep.split("/")[0], depth + 1)
        return out

    return expand(own_definition(type_name), package, 0)


@cache
def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type description hash rosidl installed for ``type_name``, or ``""``.

    Read from ``share/<pkg>/<msg|srv>/<Type>.json`` (a service's file lists its derived types).
    """
    package, namespace, name = split_type_name(type_name)
    stem = name
    if namespace == "srv":
        for suffix in _SERVICE_SUFFIXES:
            if name.endswith(suffix):
                stem = name[: -len(suffix)]
    full = f"{package}/{namespace}/{name}"
    try:
        doc = json.loads(_find_file(package, namespace, stem + ".json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return ""
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""
