"""Allocation benchmark: the coordinator's allocator against simple baselines.

For 5/20/50 UAVs and 50/200/500 targets among 100 rectangular zones (10 km x 10 km, seeded):
makespan (longest mission, s) and total distance (km) of

- ``ortools``: ``fleet.services.allocation.allocate`` (makespan objective, guided local search
  with a time limit ``--time-s``), and ``insertion``: its starting solution alone (the
  balanced cheapest insertion it seeds the solver with);
- ``round-robin``: target *i* to UAV *i mod m*, then the best ordering per UAV;
- ``k-means``: k-means (k = m) clusters of the targets, each cluster to the free UAV whose
  start is nearest its centre, then the best ordering per UAV.

"Best ordering" is a single-vehicle OR-Tools route on the same exact cost matrix (greedy
descent from path-cheapest-arc: a 2-opt/or-opt local optimum). Every leg length is the exact
obstacle-aware length (``obstacle_costs``), also timed (``costs_s``). UAVs fly 10 m/s, no
service time, no range limit (so the baselines are feasible), start = final.

``--costs-only`` times the cost matrix alone (wall and CPU, ``--repeat`` runs, the machine's
load beside each row); ``--baseline`` adds, in the same run, :func:`plain_costs` (the plain
exact method: every point-point, point-corner and corner-corner segment tested, Dijkstra on
that full visibility graph; the original ``obstacle_costs``) and compares the two matrices
entry for entry (``max_diff_m``, ``inf_same``).

Run: ``python -m benchmarks.bench_allocation [--quick] [--time-s S]``,
``python -m benchmarks.bench_allocation --costs-only [--repeat 3] [--baseline]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from fleet.services.allocation import (
    SearchLimits,
    TargetInput,
    UavInput,
    _balanced_seed,
    allocate,
    obstacle_costs,
    points_of,
)
from planner_core import ObstacleField, Zone

SIDE_M = 10_000.0
SPEED = 10.0
GD = SearchLimits(time_limit_s=None, metaheuristic="greedy_descent")


def instance(n_uavs: int, n_targets: int, seed: int = 0
             ) -> tuple[ObstacleField, list[UavInput], list[TargetInput]]:
    rng = random.Random(seed)
    zones = []
    for i in range(100):
        w, h = rng.uniform(100, 600), rng.uniform(100, 600)
        x, y = rng.uniform(0, SIDE_M - w), rng.uniform(0, SIDE_M - h)
        zones.append(Zone.rect(f"z{i}", x, y, x + w, y + h))
    fld = ObstacleField(zones)

    def free(lo: float, hi: float) -> tuple[float, float]:
        while True:
            p = (rng.uniform(lo, hi), rng.uniform(lo, hi))
            if fld.containing(p) is None:
                return p

    c = SIDE_M / 2
    uavs = [UavInput(f"u{k}", s, s, SPEED) for k in range(n_uavs)
            for s in [free(c - 1000, c + 1000)]]
    targets = [TargetInput(f"t{i}", free(0, SIDE_M)) for i in range(n_targets)]
    return fld, uavs, targets


def plain_costs(fld: ObstacleField, points: list[tuple[float, float]],
                chunk: int = 200_000) -> np.ndarray:
    """The exact cost matrix the plain way (the baseline): the full visibility graph of the
    usable points and every corner (every pair tested with ``ObstacleField.clear``, no
    horizon, no tangency cull), then Dijkstra from every point; stops that share no piece of
    free space (a pinch between them) are never joined, as in ``obstacle_costs``."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(pts)
    usable = np.array([fld.in_bounds((float(x), float(y)))
                       and fld.containing((float(x), float(y))) is None for x, y in pts])
    use = np.flatnonzero(usable)
    corners = fld.corner_xy
    nc = len(corners)
    xy = np.vstack([corners, pts[use]])  # nodes: corners, then the usable points
    ids = np.concatenate([np.arange(nc), np.full(len(use), -1)]).astype(np.intp)
    iu, ju = np.triu_indices(len(xy), k=1)
    keep = np.any(xy[iu] != xy[ju], axis=1)  # equal points: joined below (length 0)
    iu, ju = iu[keep], ju[keep]
    ok = np.zeros(len(iu), dtype=bool)
    for k in range(0, len(iu), chunk):
        sl = slice(k, k + chunk)
        ok[sl] = fld.clear(xy[iu[sl]], xy[ju[sl]], ids[iu[sl]], ids[ju[sl]])
    iu, ju = iu[ok], ju[ok]
    w = np.hypot(*(xy[iu] - xy[ju]).T)
    m = len(xy)
    # the graph's edges, and a stop to itself: corners reach points only through edges
    mat = csr_matrix((np.concatenate([w, w]), (np.concatenate([iu, ju]),
                                               np.concatenate([ju, iu]))), shape=(m, m))
    d = dijkstra(mat, directed=True, indices=np.arange(nc, m))[:, nc:]
    same = np.all(pts[use][:, None, :] == pts[use][None, :, :], axis=2)
    d[same] = 0.0
    regs = fld.regions_of_many([(float(x), float(y)) for x, y in pts[use]])
    for a in range(len(use)):
        for b in range(len(use)):
            if not (regs[a] & regs[b]):
                d[a, b] = math.inf
    out = np.full((n, n), math.inf)
    out[np.ix_(use, use)] = d
    np.fill_diagonal(out, np.where(usable, 0.0, math.inf))
    return out


def compare(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Entry for entry: the same infinite entries, and the largest difference of the others."""
    fa, fb = np.isfinite(a), np.isfinite(b)
    same = bool(np.array_equal(fa, fb))
    both = fa & fb
    diff = float(np.abs(a[both] - b[both]).max(initial=0.0))
    return {"inf_same": same, "max_diff_m": diff, "finite": int(both.sum())}


def load1() -> float:
    return os.getloadavg()[0]


def sub_costs(costs: np.ndarray, n: int, m: int, k: int, idx: list[int]) -> np.ndarray:
    """The cost matrix of UAV ``k`` alone with targets ``idx`` (same point layout)."""
    keep = [*idx, n + k, n + m + k]
    return costs[np.ix_(keep, keep)]


def ordered(uavs: list[UavInput], targets: list[TargetInput], costs: np.ndarray,
            groups: list[list[int]]) -> tuple[float, float]:
    """Best ordering of each UAV's group; (makespan s, total m)."""
    n, m = len(targets), len(uavs)
    times, total = [], 0.0
    for k, idx in enumerate(groups):
        if not idx:
            times.append(costs[n + k, n + m + k] / SPEED)
            continue
        sub = sub_costs(costs, n, m, k, idx)
        a = allocate([uavs[k]], [targets[i] for i in idx], sub, "distance", GD)
        r = a.routes[uavs[k].id]
        times.append(r.time_s)
        total += r.length_m
    return max(times), total


def kmeans(xy: np.ndarray, k: int, seed: int = 0, iters: int = 50) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = xy[rng.choice(len(xy), size=k, replace=False)]
    label = np.zeros(len(xy), dtype=int)
    for _ in range(iters):
        d = np.linalg.norm(xy[:, None, :] - centres[None, :, :], axis=2)
        label = np.argmin(d, axis=1)
        new = np.array([xy[label == j].mean(axis=0) if np.any(label == j) else centres[j]
                        for j in range(k)])
        if np.allclose(new, centres):
            break
        centres = new
    return label


def case(n_uavs: int, n_targets: int, time_s: float) -> dict[str, Any]:
    fld, uavs, targets = instance(n_uavs, n_targets)
    n, m = n_targets, n_uavs
    t0 = time.perf_counter()
    costs = obstacle_costs(fld, points_of(uavs, targets))
    costs_s = time.perf_counter() - t0
    row: dict[str, Any] = {"uavs": m, "targets": n, "zones": 100, "corners": len(fld.corner_xy),
                           "costs_s": round(costs_s, 2)}
    a = allocate(uavs, targets, costs, "makespan", SearchLimits(time_limit_s=time_s))
    assert not a.unassigned
    row["ortools"] = {"makespan_s": round(a.makespan_s, 1), "total_km": round(a.total_m / 1e3, 2),
                      "solve_s": round(a.solve_s, 2)}
    t0 = time.perf_counter()
    seed = _balanced_seed(uavs, targets, costs, {i: list(range(m)) for i in range(n)})
    lens = [sum(costs[s[j], s[j + 1]] for j in range(len(s) - 1))
            for k, r in enumerate(seed) for s in [[n + k, *r, n + m + k]]]
    row["insertion"] = {"makespan_s": round(max(lens) / SPEED, 1),
                        "total_km": round(sum(lens) / 1e3, 2),
                        "solve_s": round(time.perf_counter() - t0, 2)}
    rr = [[i for i in range(n) if i % m == k] for k in range(m)]
    t0 = time.perf_counter()
    mk, tot = ordered(uavs, targets, costs, rr)
    row["round-robin"] = {"makespan_s": round(mk, 1), "total_km": round(tot / 1e3, 2),
                          "solve_s": round(time.perf_counter() - t0, 2)}
    t0 = time.perf_counter()
    xy = np.array([t.xy for t in targets])
    label = kmeans(xy, m)
    free = list(range(m))
    groups: list[list[int]] = [[] for _ in range(m)]
    for j in sorted(range(m), key=lambda j: -int(np.sum(label == j))):
        members = [i for i in range(n) if label[i] == j]
        if not members:
            continue
        centre = xy[members].mean(axis=0)
        k = min(free, key=lambda k: float(np.hypot(*(np.array(uavs[k].start) - centre))))
        free.remove(k)
        groups[k] = members
    mk, tot = ordered(uavs, targets, costs, groups)
    row["k-means"] = {"makespan_s": round(mk, 1), "total_km": round(tot / 1e3, 2),
                      "solve_s": round(time.perf_counter() - t0, 2)}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="only 5 and 20 UAVs, 50 and 200 targets")
    ap.add_argument("--time-s", type=float, default=10.0,
                    help="guided local search time limit per case (default 10)")
    ap.add_argument("--costs-only", action="store_true",
                    help="only time the exact cost matrix of each case (no solving)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="--costs-only: time each matrix this many times (default 1)")
    ap.add_argument("--baseline", action="store_true",
                    help="--costs-only: also the plain exact baseline, compared entry for entry")
    ap.add_argument("--cases", default="",
                    help="--costs-only: only these cases, e.g. 50x500,20x500")
    ap.add_argument("--out", default="out/bench/allocation.json")
    args = ap.parse_args()
    sizes = [(m, n) for m in (5, 20, 50) for n in (50, 200, 500)]
    if args.quick:
        sizes = [(m, n) for m, n in sizes if m <= 20 and n <= 200]
    if args.cases:
        want = {tuple(int(v) for v in c.split("x")) for c in args.cases.split(",")}
        sizes = [mn for mn in sizes if mn in want]
    if args.costs_only:
        for m, n in sizes:
            walls, cpus = [], []
            load = load1()
            for _ in range(max(1, args.repeat)):
                fld, uavs, targets = instance(m, n)  # a fresh field: its graph built again
                pts = points_of(uavs, targets)
                t0, c0 = time.perf_counter(), time.process_time()
                costs = obstacle_costs(fld, pts)
                walls.append(time.perf_counter() - t0)
                # CPU time of this process: steadier on a loaded machine
                cpus.append(time.process_time() - c0)
            row: dict[str, Any] = {
                "uavs": m, "targets": n, "points": len(costs), "corners": len(fld.corner_xy),
                "pinches": len(fld.pinch_set),
                "costs_s": round(min(walls), 3), "costs_cpu_s": round(min(cpus), 3),
                "costs_s_all": [round(v, 3) for v in walls],
                "finite_sum_km": round(float(costs[np.isfinite(costs)].sum()) / 1e3, 3),
                "load_before": round(load, 2), "load_after": round(load1(), 2)}
            if args.baseline:
                fld, uavs, targets = instance(m, n)
                t0, c0 = time.perf_counter(), time.process_time()
                ref = plain_costs(fld, points_of(uavs, targets))
                row["baseline_s"] = round(time.perf_counter() - t0, 3)
                row["baseline_cpu_s"] = round(time.process_time() - c0, 3)
                row.update(compare(costs, ref))
                row["load_after_baseline"] = round(load1(), 2)
            print(json.dumps(row), flush=True)
        return
    rows = []
    for m, n in sizes:
        row = case(m, n, args.time_s)
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.platform(), "time_s": args.time_s,
                               "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
