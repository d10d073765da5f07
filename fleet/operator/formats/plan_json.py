"""Plan files: a :class:`planner_core.Plan` as JSON (written by ``fleet plan`` / ``replan``).

Format (coordinates in the scenario's local metric frame; indices 0-based into ``targets``)::

    {
      "scenario": "fig7a",
      "status": "exact" | "partial" | "final_unreachable",
      "ordering": "paper",
      "order": [2, 0, 1],                      targets in visiting order
      "legs": [                                one per consecutive pair of start, order..., final
        {"from": null, "to": 2, "waypoints": [[x, y], ...], "length": L},   ends included
        ...
        {"from": 1, "to": null, ...}           null = start (from) / final (to)
      ],
      "length": total,                         sum of the legs' lengths, plus the escape
      "unreachable": [3],                      targets that cannot be reached
      "escape": null | [[x, y], [x, y]],       start inside a zone: the straight way out; the
                                               first leg then begins at its exit point
      "plan_ms": t,                            wall time of plan() alone
      "target_ids": ["T1", ...],               only when the scenario gave target ids
      "repair": {                              only after ``fleet replan``
        "kept": [leg indices], "recomputed": [leg indices], "reoptimised": [leg indices],
        "repair_ms": t                         wall time of repair() alone
      }
    }

Floats are written with full precision (they round-trip exactly), so a reader can re-check
every segment against the zones with exact predicates.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fleet.operator.scenarios.scenario import Scenario
from planner_core import Plan


def _xy(p: tuple[float, float]) -> list[float]:
    return [float(p[0]), float(p[1])]


def plan_to_dict(plan: Plan, scenario: Scenario, plan_ms: float,
                 repair_ms: float | None = None) -> dict[str, Any]:
    """The JSON object of ``plan`` (with a ``repair`` section iff ``repair_ms`` is given)."""
    out: dict[str, Any] = {
        "scenario": scenario.name,
        "status": plan.status.value,
        "ordering": plan.problem.ordering,
        "order": list(plan.order),
        "legs": [{"from": leg.frm, "to": leg.to,
                  "waypoints": [_xy(w) for w in leg.waypoints],
                  "length": leg.length} for leg in plan.legs],
        "length": plan.length,
        "unreachable": list(plan.unreachable),
        "escape": [_xy(p) for p in plan.escape] if plan.escape is not None else None,
        "plan_ms": round(plan_ms, 3),
    }
    if scenario.target_ids is not None:
        out["target_ids"] = list(scenario.target_ids)
    if repair_ms is not None:
        rep = plan.report
        out["repair"] = {
            "kept": list(rep.kept) if rep else [],
            "recomputed": list(rep.recomputed) if rep else [],
            "reoptimised": list(rep.reoptimised) if rep else [],
            "repair_ms": round(repair_ms, 3),
        }
    return out


def dumps(obj: dict[str, Any]) -> str:
    """Compact but readable JSON: one line per top-level key, one line per leg."""
    def enc(v: Any) -> str:
        return json.dumps(v, allow_nan=False)

    lines = []
    for k, v in obj.items():
        if k == "legs" and isinstance(v, list) and v:
            body = ",\n".join(f"  {enc(leg)}" for leg in v)
            lines.append(f" {enc(k)}: [\n{body}\n ]")
        else:
            lines.append(f" {enc(k)}: {enc(v)}")
    return "{\n" + ",\n".join(lines) + "\n}\n"


def write_plan(path: str | Path, obj: dict[str, Any]) -> None:
    """Write a plan file, creating missing parent directories."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(dumps(obj), encoding="utf-8")
