"""Bad input at the planner's edges: time and peak memory of a refusal or a plan.

The issue's "Bad input" paragraph: a field of 20,000 zones or a 50,000-vertex polygon plans
or is refused with a reason, within bounded time and memory. Each case runs in its own
process (``--case NAME``; the parent times it out after ``--timeout-s``), so the peak
resident memory (``ru_maxrss``) is the case's own; one JSON line per case:
``outcome`` (``refused`` with its reason, ``planned`` with its status, ``costs`` with the
finite entries), ``wall_s``/``cpu_s`` of the case's work (the imports and the input's
construction outside), ``peak_mb`` of the whole process, and the machine's load.

The fields are those of ``tests/test_planner_graph.py``: 1 m squares on a 3 m grid (20,000:
150 columns, 134 rows) and a disc of 50,000 vertices (radius 40 m); the twins at the
limits: 10,000 squares (``planner.MAX_ZONES``) and a 20,000-vertex disc
(``MAX_ZONE_VERTICES``; one target, and eight targets around it). ``costs_*``: the
allocation's cost matrix (``fleet.services.allocation.obstacle_costs``, which the
coordinator calls on the map's zones) for 60 points around and inside the field.

Run: ``python -m benchmarks.bench_bad_input [--timeout-s 300] [--only NAME,...]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

CASES = ("plan_20000_zones", "plan_10000_zones", "polygon_50000_vertices",
         "plan_20000_vertex_polygon", "plan_20000_vertex_polygon_8_targets",
         "field_20000_zones", "costs_20000_zones", "costs_10000_zones",
         "costs_50000_vertex_polygon", "costs_20000_vertex_polygon")


def squares(count: int) -> tuple[Any, ...]:
    from planner_core import Zone
    return tuple(Zone.rect(f"Z{i}", float(i % 150) * 3, float(i // 150) * 3,
                           float(i % 150) * 3 + 1, float(i // 150) * 3 + 1)
                 for i in range(count))


def disc(vertices: int) -> Any:
    from planner_core import Zone
    ang = np.linspace(0, 2 * math.pi, vertices, endpoint=False)
    return Zone.polygon(f"disc{vertices}", np.column_stack([50 + 40 * np.cos(ang),
                                                           50 + 40 * np.sin(ang)]).tolist())


def points(side: float, count: int = 60) -> list[tuple[float, float]]:
    """``count`` points on a ring around and a grid over a ``side``-metre field."""
    rng = np.random.default_rng(0)
    xy = rng.uniform(-10.0, side + 10.0, (count, 2))
    return [(float(x), float(y)) for x, y in xy]


def run_case(name: str) -> dict[str, Any]:
    from fleet.services.allocation import obstacle_costs
    from planner_core import InvalidProblemError, ObstacleField, Problem, plan

    work: Callable[[], dict[str, Any]]
    if name.startswith("plan_") and name.endswith("zones"):
        zs = squares(int(name.split("_")[1]))

        def work() -> dict[str, Any]:
            p = plan(Problem((-5.0, -5.0), (500.0, 500.0), ((-2.0, 1.0), (451.0, 200.0)), zs))
            return {"outcome": "planned", "status": p.status.name}
    elif name.startswith(("polygon_50000_vertices", "plan_20000_vertex_polygon")):
        z = disc(50_000 if name.startswith("polygon") else 20_000)
        ring = [(float(50 + 45 * math.cos(a)), float(50 + 45 * math.sin(a)))
                for a in np.linspace(0.3, 2 * math.pi, 8, endpoint=False)]
        targets = tuple(ring) if name.endswith("8_targets") else ((0.0, 100.0),)

        def work() -> dict[str, Any]:
            p = plan(Problem((0.0, 0.0), (100.0, 100.0), targets, (z,)))
            return {"outcome": "planned", "status": p.status.name}
    elif name == "field_20000_zones":
        zs = squares(20_000)

        def work() -> dict[str, Any]:
            fld = ObstacleField(zs)
            return {"outcome": "built", "corners": len(fld.corner_xy)}
    elif name.startswith("costs_") and name.endswith("zones"):
        zs = squares(int(name.split("_")[1]))
        pts = points(450.0)

        def work() -> dict[str, Any]:
            c = obstacle_costs(ObstacleField(zs), pts)
            return {"outcome": "costs", "finite": int(np.isfinite(c).sum())}
    else:
        z = disc(50_000 if "50000" in name else 20_000)
        pts = points(100.0)

        def work() -> dict[str, Any]:
            c = obstacle_costs(ObstacleField((z,)), pts)
            return {"outcome": "costs", "finite": int(np.isfinite(c).sum())}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        row = work()
    except InvalidProblemError as error:
        row = {"outcome": "refused", "reason": str(error)}
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    row["cpu_s"] = round(time.process_time() - c0, 3)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=CASES, help="run one case here (the parent's child)")
    ap.add_argument("--only", default="", help="comma-separated case names (default all)")
    ap.add_argument("--timeout-s", type=float, default=300.0)
    args = ap.parse_args()
    if args.case:
        row = run_case(args.case)
        row["peak_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
        print(json.dumps(row), flush=True)
        return
    names = [n for n in CASES if not args.only or n in args.only.split(",")]
    for name in names:
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        try:
            out = subprocess.run([sys.executable, "-m", "benchmarks.bench_bad_input",
                                  "--case", name], capture_output=True, text=True,
                                 timeout=args.timeout_s, check=False)
            lines = out.stdout.strip().splitlines()
            row = json.loads(lines[-1]) if out.returncode == 0 and lines else {
                "outcome": "crashed", "returncode": out.returncode,
                "stderr": out.stderr.strip()[-400:]}
        except subprocess.TimeoutExpired:
            row = {"outcome": "timeout", "timeout_s": args.timeout_s}
        print(json.dumps({"case": name, **row,
                          "process_s": round(time.perf_counter() - t0, 2),
                          "load_before": round(load, 2),
                          "load_after": round(os.getloadavg()[0], 2)}), flush=True)


if __name__ == "__main__":
    main()
