"""Planner benchmark: plan time, repair vs re-plan, tour quality. Numbers go in docs/benchmarks.md.

Run: ``make bench`` (or ``python -m benchmarks.bench_planner [--quick]``). Seeded, so the
instances are the same on every machine; times are wall-clock medians on this machine.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.families import maze, random_field
from planner_core import Plan, Problem, Zone, ZoneChange, plan, repair
from planner_core.ordering import LazyCosts, best_order, path_cost
from planner_core.planner import default_kicks


def _ms(fn, *args, **kw):  # type: ignore[no-untyped-def]
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, (time.perf_counter() - t) * 1e3


def cutting_zone(p: Plan, k: int, size_m: float = 6.0) -> Zone:
    """A small square across the middle of leg ``k``'s longest segment."""
    wps = p.legs[k].waypoints
    i = max(range(len(wps) - 1), key=lambda j: math.dist(wps[j], wps[j + 1]))
    (x0, y0), (x1, y1) = wps[i], wps[i + 1]
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return Zone.rect("NEW", cx - size_m / 2, cy - size_m / 2, cx + size_m / 2, cy + size_m / 2)


def bench_instance(name: str, problem: Problem) -> dict[str, float]:
    best, t_best = _ms(plan, problem)
    paper, t_paper = _ms(plan, replace(problem, ordering="paper"))
    k = len(best.legs) // 2
    zone = cutting_zone(best, k)
    change = ZoneChange(added=(zone,))
    fixed, t_repair = _ms(repair, best, change)
    new_problem = replace(problem, zones=(*problem.zones, zone))
    _, t_full = _ms(plan, new_problem)
    _, t_fixed = _ms(plan, replace(new_problem, ordering="fixed",
                                   targets=tuple(problem.targets[i] for i in best.order)))
    assert fixed.report is not None
    return {
        "plan_best_ms": t_best, "plan_paper_ms": t_paper,
        "length_best": best.length, "length_paper": paper.length,
        "repair_ms": t_repair, "replan_full_ms": t_full, "replan_same_order_ms": t_fixed,
        "legs": len(best.legs), "recomputed": len(fixed.report.recomputed),
    }


def tour_gap(n: int, seed: int, kicks_best_known: int) -> tuple[float, float]:
    """Default ordering vs the best of long runs, on a zone-free instance (true = Euclidean)."""
    rng = np.random.default_rng(seed)
    xy = np.vstack([rng.uniform(0, 1000, (n, 2)), [[0, 0], [1000, 1000]]])
    costs = LazyCosts(xy, lambda i, j: float(np.hypot(*(xy[i] - xy[j]))))
    default = path_cost([n, *best_order(costs, n, n, n + 1, default_kicks(n), seed), n + 1],
                        costs)
    known = min(path_cost([n, *best_order(costs, n, n, n + 1, kicks_best_known, s), n + 1],
                          costs) for s in range(4))
    return default, known


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer seeds, skip the large family")
    ap.add_argument("--out", default="out/bench/planner.json")
    args = ap.parse_args()
    seeds = [1, 2] if args.quick else [1, 2, 3]
    families = [("small", s) for s in seeds] + [("medium", s) for s in seeds]
    if not args.quick:
        families += [("large", 1), ("large", 2)]
    results: dict[str, list[dict[str, float]]] = {}
    for fam, seed in families:
        results.setdefault(fam, []).append(bench_instance(fam, random_field(fam, seed)))
        print(fam, seed, {k: round(v, 1) for k, v in results[fam][-1].items()}, flush=True)
    for seed in seeds:
        results.setdefault("maze", []).append(bench_instance("maze", maze(seed)))
        print("maze", seed, {k: round(v, 1) for k, v in results["maze"][-1].items()}, flush=True)
    gaps = []
    for n in (10, 20, 50, 100):
        for seed in range(1, 6):
            d, k = tour_gap(n, seed, 1000)
            gaps.append({"targets": n, "seed": seed, "default": d, "best_known": k,
                         "gap_pct": 100 * (d / k - 1)})
            print("gap", gaps[-1], flush=True)
    print()
    print("| family | plan (best) ms | plan (paper) ms | best/paper length | repair ms |"
          " full re-plan ms | same-order re-plan ms | speed-up vs full | vs same order |")
    print("|---|---|---|---|---|---|---|---|---|")
    for fam, rows in results.items():
        med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        ratio = statistics.median(r["length_best"] / r["length_paper"] for r in rows)
        print(f"| {fam} ({len(rows)} seeds) | {med['plan_best_ms']:.1f} | "
              f"{med['plan_paper_ms']:.1f} | {ratio:.3f} | {med['repair_ms']:.2f} | "
              f"{med['replan_full_ms']:.1f} | {med['replan_same_order_ms']:.1f} | "
              f"{med['replan_full_ms'] / med['repair_ms']:.0f}x | "
              f"{med['replan_same_order_ms'] / med['repair_ms']:.0f}x |")
    print()
    print("| targets | worst gap % | mean gap % |")
    print("|---|---|---|")
    for n in (10, 20, 50, 100):
        g = [r["gap_pct"] for r in gaps if r["targets"] == n]
        print(f"| {n} | {max(g):.2f} | {statistics.mean(g):.2f} |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "results": results,
                               "gaps": gaps}, indent=1))


if __name__ == "__main__":
    main()
