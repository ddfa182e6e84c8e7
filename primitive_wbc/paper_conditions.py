"""The ``paper_conditions`` preset of the demo (issue 11): the paper's experiment run under
the conditions of its Table 1 as far as they are known, beside the runs under ours.

The preset lives in ``config/presets/paper_conditions.yaml``: where the touch reference ends
relative to the wall (``press_depth``, m) and parameter overrides per node (dotted names, as
``-p name:=value``), each checked against that node's schema when loaded. What differs from
our own conditions, and why, is said in the file; the measurements that chose it are
``bench/bench_paper_conditions.py``'s.

Pure Python: no rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from primitive_wbc.params import ParameterError, config_dir, flatten

#: The paper's Table 1 for its force (QP) controller, as % of the desired 10 (kN printed, N
#: meant: PAPER.md section 4): mean normal-force error |10.7 - 10| / 10 and sigma 14.1 / 10
#: (low target; the high one: 11.2, 14.1).
PAPER_FORCE_QP = {
    "low": {"force_mean_error_pct": 7.0, "force_std_pct": 141.0},
    "high": {"force_mean_error_pct": 12.0, "force_std_pct": 141.0},
}
#: How close counts as "reproduced": within this factor of the paper's figure, either way.
FACTOR = 2.0


@dataclass(frozen=True)
class PaperConditions:
    """The preset: the reference's end relative to the wall and per-node overrides."""

    press_depth: float  # m the touch reference's sphere centre ends past the wall plane
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)  # node -> name -> value
    #: the touch request's goal carries the wall's normal (the server's guarded approach);
    #: False: a plain final-frame goal (Eq. 27), reached at the primitive's own pace
    guarded_approach: bool = True
    #: fields of :class:`primitive_wbc.contact_stats.ContactWindow` the statistics take
    window: dict[str, float] = field(default_factory=dict)
    #: s of contact after the motion (None: the demo's ``--hold``)
    hold_s: float | None = None
    description: str = ""

    def summary(self) -> dict[str, Any]:
        """JSON-friendly form (what the report states as the run's conditions)."""
        return {
            "press_depth_m": self.press_depth,
            "overrides": {n: dict(o) for n, o in self.overrides.items()},
            "guarded_approach": self.guarded_approach,
            "window": dict(self.window),
            "hold_s": self.hold_s,
            "description": self.description,
        }


def _schemas() -> dict:
    from motion_primitive_pkg.server_config import SCHEMA as SERVER
    from sim_bridge_pkg.bridge_config import SCHEMA as BRIDGE
    from wbc_controller_pkg.config import SCHEMA as CONTROLLER

    return {s.node: s for s in (BRIDGE, CONTROLLER, SERVER)}


def load_paper_conditions(path: Path | str | None = None) -> PaperConditions:
    """Load and check ``config/presets/paper_conditions.yaml`` (or ``path``).

    Raises
    ------
    ParameterError
        An override names a node without a schema here, a parameter unknown to its node,
        or a value its schema refuses.
    """
    path = Path(path) if path is not None else config_dir() / "presets" / "paper_conditions.yaml"
    with open(path) as f:
        doc = (yaml.safe_load(f) or {}).get("paper_conditions")
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: no 'paper_conditions:' mapping")
    schemas = _schemas()
    overrides: dict[str, dict[str, Any]] = {}
    for node, params in (doc.get("overrides") or {}).items():
        if node not in schemas:
            raise ParameterError(f"{path}: overrides for {node!r}: no such node schema")
        flat = flatten(dict(params or {}))
        schemas[node].resolve(flat)  # every name known, every value valid
        overrides[node] = flat
    depth = float(doc.get("press_depth", 0.0))
    if not -0.05 <= depth <= 0.05:
        raise ParameterError(f"{path}: press_depth {depth} m is outside [-0.05, 0.05]")
    guarded = doc.get("guarded_approach", True)
    if not isinstance(guarded, bool):
        raise ParameterError(f"{path}: guarded_approach must be true or false")
    from primitive_wbc.contact_stats import ContactWindow

    known = set(ContactWindow.__dataclass_fields__)
    window = {k: float(v) for k, v in (doc.get("window") or {}).items()}
    if set(window) - known:
        raise ParameterError(f"{path}: window: unknown fields {sorted(set(window) - known)}")
    ContactWindow(**window)
    hold = doc.get("hold_s")
    if hold is not None and not 0.0 < float(hold) <= 60.0:
        raise ParameterError(f"{path}: hold_s {hold} s is outside (0, 60]")
    return PaperConditions(
        depth,
        overrides,
        guarded,
        window,
        None if hold is None else float(hold),
        " ".join(str(doc.get("description", "")).split()),
    )


def within_factor(ours: float, paper: float, factor: float = FACTOR) -> bool:
    """True when ``ours`` is within ``factor`` of ``paper`` either way (both > 0)."""
    return paper > 0 and ours > 0 and paper / factor <= ours <= paper * factor
