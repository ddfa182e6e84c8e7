"""Messages from and to plain YAML mappings, as ``ros2 service call`` / ``ros2 topic echo`` do.

PyPI has no ``rosidl_runtime_py``; these two functions do the part of it the project's CLIs
need, so that a request written by hand for ``ros2 service call`` works with
``primitive_wbc_goal --request`` too. They use only the message classes' generated
introspection (``get_fields_and_field_types``), not rclpy.
"""

from __future__ import annotations

import importlib
import math
from typing import Any


def _message_class(type_name: str):
    """``pkg/Type`` or ``pkg/msg/Type`` -> class."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    module = importlib.import_module(f"{parts[0]}.{parts[1]}")
    return getattr(module, parts[2])


def _element_type(field_type: str) -> tuple[str, bool]:
    """Strip sequence/array decorations: ``sequence<pkg/Foo, 3>`` -> (``pkg/Foo``, True)."""
    if field_type.startswith("sequence<"):
        inner = field_type[len("sequence<") : -1].split(",")[0].strip()
        return inner, True
    if field_type.endswith("]"):
        return field_type[: field_type.index("[")], True
    return field_type, False


def _is_message_type(t: str) -> bool:
    return "/" in t


def set_message_fields(msg: Any, values: dict[str, Any]) -> Any:
    """Fill ``msg`` from a mapping (nested mappings for nested messages, lists for sequences).

    Raises
    ------
    ValueError
        On an unknown field name or a value of the wrong kind, naming the field.
    """
    if values is None:
        return msg
    if not isinstance(values, dict):
        raise ValueError(f"{type(msg).__name__}: expected a mapping, got {values!r}")
    fields = msg.get_fields_and_field_types()
    for name, value in values.items():
        if name not in fields:
            raise ValueError(
                f"{type(msg).__name__} has no field '{name}' (fields: {', '.join(fields)})"
            )
        elem, is_seq = _element_type(fields[name])
        try:
            if _is_message_type(elem):
                cls = _message_class(elem)
                if is_seq:
                    setattr(msg, name, [set_message_fields(cls(), v) for v in value])
                else:
                    set_message_fields(getattr(msg, name), value)
            elif is_seq and elem in ("double", "float"):
                setattr(msg, name, [float(v) for v in value])
            elif elem in ("double", "float"):
                setattr(msg, name, float(value))
            else:
                setattr(msg, name, value)
        except (TypeError, AssertionError, AttributeError) as exc:
            raise ValueError(f"{type(msg).__name__}.{name}: cannot set {value!r}: {exc}") from exc
    return msg


def message_to_dict(msg: Any) -> Any:
    """A message as plain Python data (mappings, lists, numbers, strings)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {
            name: message_to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()
        }
    if isinstance(msg, list | tuple) or type(msg).__name__ == "array" or hasattr(msg, "tolist"):
        return [message_to_dict(v) for v in (msg.tolist() if hasattr(msg, "tolist") else msg)]
    if isinstance(msg, float) and not math.isfinite(msg):
        return str(msg)
    return msg
