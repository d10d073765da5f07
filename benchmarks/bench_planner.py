"""Planner benchmark: plan time, repair vs re-plan, tour quality. Numbers go in docs/benchmarks.md.

Run: ``make bench`` (or ``python -m benchmarks.bench_planner [--quick] [--families ...]``).
Seeded, so the instances are the same on every machine; times are wall-clock medians on this
machine. Every plan is timed beside a plain exact **baseline** in the same run (``baseline``
below: the full reduced visibility graph, Dijkstra from every stop, the same ordering);
``--memory FAMILY`` reports the peak memory of one plan in a fresh process instead.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.families import DENSE, dense_city, maze, random_field
from planner_core import Plan, Problem, Zone, ZoneChange, plan, repair
from planner_core.ordering import LazyCosts, best_order, path_cost
from planner_core.planner import default_kicks, escape_point
from planner_core.router import _tangent_ok, polyline_length

#: CPU time (ms) of the last ``_ms`` call: on a shared, loaded machine wall time mostly
#: measures the other processes; the process's CPU time is the steadier figure.
LAST_CPU_MS = [0.0]


#: How many times ``_ms`` runs each call (``--repeat``): the medians are reported.
REPEAT = [1]


def _ms(fn, *args, **kw):  # type: ignore[no-untyped-def]
    walls, cpus = [], []
    for _ in range(REPEAT[0]):
        t = time.perf_counter()
        c = time.process_time()
        out = fn(*args, **kw)
        cpus.append((time.process_time() - c) * 1e3)
        walls.append((time.perf_counter() - t) * 1e3)
    LAST_CPU_MS[0] = statistics.median(cpus)
    return out, statistics.median(walls)


def cutting_zone(p: Plan, k: int, size_m: float = 6.0) -> Zone:
    """A small square across the middle of leg ``k``'s longest segment."""
    wps = p.legs[k].waypoints
    i = max(range(len(wps) - 1), key=lambda j: math.dist(wps[j], wps[j + 1]))
    (x0, y0), (x1, y1) = wps[i], wps[i + 1]
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    return Zone.rect("NEW", cx - size_m / 2, cy - size_m / 2, cx + size_m / 2, cy + size_m / 2)


def baseline(problem: Problem) -> tuple[float, list[tuple[tuple[float, float], ...]]]:
    """The obvious exact method, written plainly: every corner pair tangent at both ends and
    clear is an edge (``ObstacleField.clear``), every stop joins the corners it sees, scipy's
    Dijkstra from every stop gives the cost matrix, then the same ``best`` ordering and the
    legs from the predecessors. Returns (tour length, legs); assumes every stop is free and
    reachable (true of the benchmark families)."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    fld = problem.field()
    assert escape_point(fld, problem.start) is None
    c = fld.corner_xy
    nc = len(c)
    stops = np.array([*problem.targets, problem.start, problem.final], dtype=np.float64)
    s = len(stops)
    # nodes: corners, then stops
    nodes = np.vstack([c, stops])
    node_corner = np.concatenate([np.arange(nc), np.full(s, -1)]).astype(np.intp)
    us: list[np.ndarray] = []
    vs: list[np.ndarray] = []
    m = nc + s
    for i0 in range(0, m, max(1, 100_000 // m)):
        iu = np.repeat(np.arange(i0, min(m, i0 + max(1, 100_000 // m))), m)
        ju = np.tile(np.arange(m), len(iu) // m)
        keep = iu < ju
        iu, ju = iu[keep], ju[keep]
        keep = np.any(nodes[iu] != nodes[ju], axis=1)
        iu, ju = iu[keep], ju[keep]
        p, q, pc, qc = nodes[iu], nodes[ju], node_corner[iu], node_corner[ju]
        ok = _tangent_ok(fld, pc, p, q) & _tangent_ok(fld, qc, q, p)
        iu, ju = iu[ok], ju[ok]
        for k in range(0, len(iu), 20_000):
            a, b = iu[k:k + 20_000], ju[k:k + 20_000]
            clear = fld.clear(nodes[a], nodes[b], node_corner[a], node_corner[b])
            us.append(a[clear])
            vs.append(b[clear])
    u, v = np.concatenate(us), np.concatenate(vs)
    w = np.hypot(*(nodes[u] - nodes[v]).T)
    g = csr_matrix((w, (u, v)), shape=(m, m))
    # undirected: a path through another stop is a clear polyline too, never shorter
    d, pr = dijkstra(g, directed=False, indices=np.arange(nc, m), return_predecessors=True)
    dist = d[:, nc:]
    preds = list(pr)
    n = len(problem.targets)
    costs = LazyCosts(stops, lambda i, j: float(dist[i, j]), matrix=dist)
    kicks = problem.kicks if problem.kicks is not None else default_kicks(n)
    order = best_order(costs, n, n, n + 1, kicks, problem.seed)
    seq = [n, *order, n + 1]
    legs = []
    for a, b in itertools.pairwise(seq):
        node, way = nc + b, [nc + b]
        while node != nc + a:
            node = int(preds[a][node])
            way.append(node)
        legs.append(tuple((float(x), float(y)) for x, y in nodes[way[::-1]]))
    return sum(polyline_length(leg) for leg in legs), legs


def bench_instance(name: str, problem: Problem, extras: bool = True,
                   with_baseline: bool = True) -> dict[str, float]:
    best, t_best = _ms(plan, problem)
    row: dict[str, float] = {"plan_best_ms": t_best, "plan_best_cpu_ms": LAST_CPU_MS[0],
                             "length_best": best.length, "legs": len(best.legs)}
    if with_baseline:
        (base_len, _), t_base = _ms(baseline, problem)
        row |= {"baseline_ms": t_base, "baseline_cpu_ms": LAST_CPU_MS[0],
                "length_baseline": base_len}
    if not extras:
        return row
    paper, t_paper = _ms(plan, replace(problem, ordering="paper"))
    k = len(best.legs) // 2
    zone = cutting_zone(best, k)
    change = ZoneChange(added=(zone,))
    fixed, t_repair = _ms(repair, best, change)
    row["repair_cpu_ms"] = LAST_CPU_MS[0]
    new_problem = replace(problem, zones=(*problem.zones, zone))
    _, t_full = _ms(plan, new_problem)
    row["replan_full_cpu_ms"] = LAST_CPU_MS[0]
    _, t_fixed = _ms(plan, replace(new_problem, ordering="fixed",
                                   targets=tuple(problem.targets[i] for i in best.order)))
    assert fixed.report is not None
    return row | {
        "plan_paper_ms": t_paper, "length_paper": paper.length,
        "repair_ms": t_repair, "replan_full_ms": t_full, "replan_same_order_ms": t_fixed,
        "recomputed": len(fixed.report.recomputed),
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


def problem_of(fam: str, seed: int) -> Problem:
    if fam == "maze":
        return maze(seed)
    if fam in DENSE:
        return dense_city(fam, seed)
    return random_field(fam, seed)


#: family -> seeds (``--quick``: the first of each, no large/dense)
SEEDS = {"small": [1, 2, 3], "medium": [1, 2, 3], "large": [1, 2], "maze": [1, 2, 3],
         "dense-medium": [1, 2, 3], "dense": [1, 2]}


def memory(fam: str) -> None:
    """Peak memory of one ``plan`` in this fresh process: the peak resident set (ru_maxrss)
    above what the imports and the problem took, and the peak of Python/numpy allocations
    (tracemalloc; GEOS's own allocations are not traced)."""
    import resource
    import tracemalloc

    problem = problem_of(fam, SEEDS[fam][0])
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    plan(problem)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    tracemalloc.start()
    plan(problem)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(json.dumps({"family": fam, "rss_before_mb": round(before, 1),
                      "rss_peak_mb": round(after, 1), "rss_plan_mb": round(after - before, 1),
                      "traced_peak_mb": round(peak / 2**20, 1)}))


#: The phases ``--phases`` times: (module, attribute, label). Nested phases are included in
#: their callers (the estimate includes the corners' horizons and the widening).
PHASES = (
    ("planner_core.field", "ObstacleField.__init__", "field"),
    ("planner_core.graph", "estimated_tests", "estimate (incl. corner horizons, widening)"),
    ("planner_core.graph", "Cull.__init__", "corner horizons (Cull)"),
    ("planner_core.graph", "Cull.widen", "widening"),
    ("planner_core.graph", "_candidate_pairs_within", "candidates"),
    ("planner_core.graph", "_tangent_block", "tangency block pre-filter"),
    ("planner_core.graph", "VisibilityGraph._from_candidates", "exact tests of the graph"),
    ("planner_core.graph", "StopPaths.__init__", "StopPaths"),
    ("planner_core.graph", "dijkstra", "Dijkstra"),
    ("planner_core.planner", "best_order", "ILS (best_order)"),
)


#: The phases ``--repair-phases`` times, as ``PHASES`` (nested ones included in their callers:
#: the field update includes the union and the rings; ``blocking`` is counted wherever it is
#: called, the old legs' test included).
REPAIR_PHASES = (
    ("planner_core.field", "ObstacleField.__init__", "field update"),
    ("planner_core.field", "ObstacleField._components_from", "union near the change"),
    ("planner_core.field", "ObstacleField._build_rings", "rings"),
    ("planner_core.field", "ObstacleField.regions_of_many", "regions"),
    ("planner_core.repair", "_still_clear", "old legs' test"),
    ("planner_core.field", "ObstacleField.blocking", "blocking (every call)"),
    ("planner_core.planner", "_Stops.use_graph_on", "graph update + paths"),
    ("planner_core.planner", "_Stops.prefetch", "lazy reroutes"),
)


def phases(fam: str, seed: int, plans: int, what: str = "plan") -> list[dict[str, float]]:
    """CPU seconds of every phase of ``plans`` plans of one instance in this process, by
    process-time wrappers around the functions in ``PHASES`` (unprofiled: a few microseconds
    per call; the first plan of a process is the slowest). ``what="repair"``: of ``plans``
    repairs of one plan after the benchmark's cutting zone, the phases ``REPAIR_PHASES``."""
    import functools
    import importlib

    spent: dict[str, float] = {}

    def wrap(fn: Callable[..., Any], label: str) -> Callable[..., Any]:
        @functools.wraps(fn)
        def timed(*a: Any, **k: Any) -> Any:
            t = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                spent[label] = spent.get(label, 0.0) + time.process_time() - t
        return timed

    saved = []
    for mod_name, attr, label in (REPAIR_PHASES if what == "repair" else PHASES):
        owner = importlib.import_module(mod_name)
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part)
        fn = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
        saved.append((owner, name, fn))
        setattr(owner, name, classmethod(wrap(fn.__func__, label))
                if isinstance(fn, classmethod) else wrap(fn, label))
    rows = []
    if what == "repair":
        best = plan(problem_of(fam, seed))
        change = ZoneChange(added=(cutting_zone(best, len(best.legs) // 2),))
    try:
        for _ in range(plans if what == "repair" else 0):
            spent.clear()
            t = time.process_time()
            repair(best, change)
            rows.append({"repair": time.process_time() - t} | dict(spent))
        for _ in range(plans if what == "plan" else 0):
            spent.clear()
            problem = problem_of(fam, seed)
            t = time.process_time()
            plan(problem)
            rows.append({"plan": time.process_time() - t} | dict(spent))
    finally:
        for owner, name, fn in saved:
            setattr(owner, name, fn)
    return rows


def tiny_sweep(zone_counts: tuple[int, ...] = (5, 10, 15, 20, 25, 30),
               target_counts: tuple[int, ...] = (5, 10), seeds: tuple[int, ...] = (1, 2, 3)
               ) -> list[dict[str, float]]:
    """Where the tiny-field path (``planner_core.tiny``) pays: ``best`` plans on random fields
    of the small family's kind (500 m side, zones 20-80 m) with the tiny path allowed
    (``TINY_MAX_PAIRS`` unbounded; the repair bound in ``planner._tiny`` still applies) and
    forbidden, CPU ms medians of ``--repeat`` calls, the same answer checked."""
    from planner_core import tiny as tiny_mod
    from planner_core.planner import _tiny

    rows = []
    saved = tiny_mod.TINY_MAX_PAIRS
    try:
        for nz, nt, seed in itertools.product(zone_counts, target_counts, seeds):
            base = random_field("small", seed)
            rng = np.random.default_rng(1000 * nz + seed)
            xy = rng.uniform(0, 500, (nz, 2))
            wh = rng.uniform(20, 80, (nz, 2))
            zones = tuple(Zone.rect(f"Z{i}", *xy[i], *(xy[i] + wh[i])) for i in range(nz))
            pb = replace(base, zones=zones, targets=base.targets[:0])
            fld = pb.field()
            targets = []
            while len(targets) < nt:
                t = (float(rng.uniform(0, 500)), float(rng.uniform(0, 500)))
                if fld.containing(t) is None:
                    targets.append(t)
            pb = replace(pb, targets=tuple(targets))
            fld = pb.field()
            row: dict[str, float] = {"zones": nz, "targets": nt, "seed": seed,
                                     "corners": len(fld.corner_xy),
                                     "pairs": tiny_mod.node_pairs(fld, nt + 2)}
            plans = []
            for label, bound in (("tiny", 10**9), ("general", -1)):
                tiny_mod.TINY_MAX_PAIRS = bound
                if label == "tiny":
                    row["taken"] = float(_tiny(pb.field(), nt + 2))
                got, _ = _ms(plan, pb)
                plans.append((got.order, got.legs, got.status))
                row[f"{label}_cpu_ms"] = LAST_CPU_MS[0]
            assert plans[0] == plans[1], (nz, nt, seed)
            rows.append(row)
            print("tiny", {k: round(v, 3) for k, v in row.items()}, flush=True)
    finally:
        tiny_mod.TINY_MAX_PAIRS = saved
    print()
    print("| zones | targets | corners (median) | node pairs (median) | tiny taken | "
          "plan CPU ms, tiny | plan CPU ms, general | general / tiny |")
    print("|---|---|---|---|---|---|---|---|")
    for nz, nt in itertools.product(zone_counts, target_counts):
        rs = [r for r in rows if r["zones"] == nz and r["targets"] == nt]
        med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
        print(f"| {nz} | {nt} | {med['corners']:.0f} | {med['pairs']:.0f} | "
              f"{sum(int(r['taken']) for r in rs)}/{len(rs)} | {med['tiny_cpu_ms']:.2f} | "
              f"{med['general_cpu_ms']:.2f} | "
              f"{med['general_cpu_ms'] / med['tiny_cpu_ms']:.2f}x |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="one seed each, skip large and dense")
    ap.add_argument("--families", nargs="*", default=list(SEEDS), choices=list(SEEDS))
    ap.add_argument("--plan-only", action="store_true",
                    help="only plan and baseline (no paper ordering, repair, re-plans)")
    ap.add_argument("--no-gaps", action="store_true", help="skip the zone-free tour-gap study")
    ap.add_argument("--no-baseline", action="store_true", help="skip the plain baseline")
    ap.add_argument("--seeds", nargs="*", type=int,
                    help="only these seeds of each family (default: the family's own)")
    ap.add_argument("--memory", choices=list(SEEDS), help="peak memory of one plan, then exit")
    ap.add_argument("--phases", choices=list(SEEDS),
                    help="CPU time of each phase of --repeat plans (first seed, or --seeds)")
    ap.add_argument("--repair-phases", choices=list(SEEDS),
                    help="CPU time of each phase of --repeat single-zone repairs (first seed, "
                         "or --seeds)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time every call this many times, report the medians")
    ap.add_argument("--tiny-sweep", action="store_true",
                    help="where the tiny-field path pays (random fields of 5-30 zones), then exit")
    ap.add_argument("--out", default="out/bench/planner.json")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat: must be at least 1")
    REPEAT[0] = args.repeat
    if args.tiny_sweep:
        tiny_sweep()
        return
    if args.memory:
        memory(args.memory)
        return
    for what, fam in (("plan", args.phases), ("repair", args.repair_phases)):
        if fam:
            seed = (args.seeds or SEEDS[fam])[0]
            for row in phases(fam, seed, args.repeat, what):
                print(json.dumps({"family": fam, "seed": seed, "load": os.getloadavg()[0]}
                                 | {k: round(v, 5) for k, v in row.items()}), flush=True)
    if args.phases or args.repair_phases:
        return
    families = [(f, s) for f in args.families for s in (args.seeds or SEEDS[f])
                if not args.quick or (s == (args.seeds or SEEDS[f])[0]
                                      and f not in ("large", "dense"))]
    results: dict[str, list[dict[str, float]]] = {}
    for fam, seed in families:
        row = bench_instance(fam, problem_of(fam, seed), extras=not args.plan_only,
                             with_baseline=not args.no_baseline)
        results.setdefault(fam, []).append(row)
        print(fam, seed, {k: round(v, 3) for k, v in row.items()}, flush=True)
    gaps = []
    for n in () if args.no_gaps else (10, 20, 50, 100):
        for seed in range(1, 6):
            d, k = tour_gap(n, seed, 1000)
            gaps.append({"targets": n, "seed": seed, "default": d, "best_known": k,
                         "gap_pct": 100 * (d / k - 1)})
            print("gap", gaps[-1], flush=True)
    print()
    print("| family | plan (best) ms | baseline ms | plan / baseline | plan / baseline, CPU |"
          " tour / baseline tour | repair ms | full re-plan ms | repair vs full |"
          " repair vs full, CPU |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for fam, rows in results.items():
        med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        if "baseline_ms" not in med:
            med["baseline_ms"] = math.nan
        ratio = statistics.median(r["plan_best_ms"] / r.get("baseline_ms", math.nan)
                                  for r in rows)
        tour = statistics.median(r["length_best"] / r.get("length_baseline", math.nan)
                                 for r in rows)
        cpu = statistics.median(r["plan_best_cpu_ms"] / r.get("baseline_cpu_ms", math.nan)
                                for r in rows)
        rep = (f"{med['repair_ms']:.2f} | {med['replan_full_ms']:.1f} | "
               f"{med['replan_full_ms'] / med['repair_ms']:.1f}x | "
               f"{med['replan_full_cpu_ms'] / med['repair_cpu_ms']:.1f}x" if "repair_ms" in med
               else "- | - | - | -")
        print(f"| {fam} ({len(rows)} seeds) | {med['plan_best_ms']:.1f} | "
              f"{med['baseline_ms']:.1f} | {ratio:.2f} | {cpu:.2f} | {tour:.4f} | {rep} |")
    if gaps:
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
