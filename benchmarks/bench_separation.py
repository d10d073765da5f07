"""Separation benchmark: 20 and 50 UAVs crossing the city, deconflicted in priority order.

Each UAV flies from a point on a 750 m circle about the city centre to the opposite point
(jittered ±60 m, seeded) through the bundled ``city`` zones, at 60 m, 12 m/s, climbing at
3 m/s, taking off at a random time in ``[0, 60]`` s. Every plan is exact (``planner_core.plan``).
Then each UAV, in priority order (UAV id), resolves against the intents of all UAVs above it
(``agents.planner.deconflict.resolve`` — what each planner agent does when it publishes a new
intent), and we report:

- conflicts found (pairs of unresolved intents that conflict) and all resolved (pairs left);
- resolutions by method; the minimum separation between resolved intents (exact closest
  approach: 3-D, and horizontal while within the vertical minimum);
- extra distance and time (landing) vs the unresolved plans;
- resolution latency per new intent (p50 / p99 / max, ms) = the time of one ``resolve``
  against every higher-priority intent; the baseline in the same run is the conflict check
  alone (``conflicts_with`` of the unresolved intent against the same intents). Also the
  process CPU time of each ``resolve`` (less sensitive to other load on the machine).

Run: ``python -m benchmarks.bench_separation [--uavs 20 50] [--seeds 3]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import time
from typing import Any

import numpy as np

import planner_core as pc
from agents.planner.deconflict import Flight, all_clear, resolve, trajectory_of
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from planner_core.separation import Kinematics, Minima, closest_approach, conflicts_with

MINIMA = Minima(30.0, 15.0, 5.0)
KIN = Kinematics(12.0, 3.0)


def missions(n: int, seed: int, zones: tuple[pc.Zone, ...]) -> list[tuple[str, pc.Plan, Flight]]:
    rng = random.Random(seed)
    cx, cy, r = 540.0, 520.0, 750.0
    out = []
    for k in range(n):
        while True:
            ang = rng.uniform(0, 2 * math.pi)
            a = (cx + r * math.cos(ang) + rng.uniform(-60, 60),
                 cy + r * math.sin(ang) + rng.uniform(-60, 60))
            b = (cx - r * math.cos(ang) + rng.uniform(-60, 60),
                 cy - r * math.sin(ang) + rng.uniform(-60, 60))
            plan = pc.plan(pc.Problem(a, b, zones=zones, altitude_m=60.0))
            if plan.status is pc.PlanStatus.EXACT:
                break
        flight = Flight(t0=rng.uniform(0, 60), alt_m=60.0, kin=KIN, min_alt_m=30.0,
                        max_alt_m=120.0)
        out.append((f"uav{k:02d}", plan, flight))
    return out


def run(n: int, seed: int) -> dict[str, Any]:
    zones = resolve_fleet_scenario("city").zones
    ms = missions(n, seed, zones)
    base = {u: trajectory_of(p, f) for u, p, f in ms}
    conflicts_before = all_clear(base, MINIMA)
    done: dict[str, Any] = {}
    lat, check, lat_cpu = [], [], []
    methods: dict[str, int] = {}
    for u, plan, flight in ms:  # priority order: ids sorted
        higher = {v: done[v].trajectory for v in done}
        t = time.perf_counter()
        conflicts_with(base[u], higher, MINIMA)
        check.append((time.perf_counter() - t) * 1e3)
        t, c = time.perf_counter(), time.process_time()
        res = resolve(plan, flight, higher, MINIMA)
        lat.append((time.perf_counter() - t) * 1e3)
        lat_cpu.append((time.process_time() - c) * 1e3)
        done[u] = res
        methods[res.method] = methods.get(res.method, 0) + 1
    after = {u: r.trajectory for u, r in done.items()}
    left = all_clear(after, MINIMA)
    min_d, min_h = math.inf, math.inf
    ids = sorted(after)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ap = closest_approach(after[a], after[b], MINIMA.vertical_m)
            if ap is not None:
                min_d, min_h = min(min_d, ap.distance_m), min(min_h, ap.horizontal_m)
    extra_m = sum(after[u].length_m() - base[u].length_m() for u in ids)
    extra_s = [after[u].t_end - base[u].t_end for u in ids]
    return {
        "uavs": n, "seed": seed, "conflict_pairs_before": len(conflicts_before),
        "conflict_pairs_after": len(left), "methods": dict(sorted(methods.items())),
        "min_separation_3d_m": round(min_d, 2), "min_horizontal_within_v_m": round(min_h, 2),
        "extra_distance_m_total": round(extra_m, 1),
        "extra_time_s_mean": round(float(np.mean(extra_s)), 2),
        "extra_time_s_max": round(float(np.max(extra_s)), 2),
        "latency_ms": _pct(lat), "latency_cpu_ms": _pct(lat_cpu),
        "check_only_ms": _pct(check), "load": [round(x, 1) for x in os.getloadavg()],
    }


def _pct(xs: list[float]) -> dict[str, float]:
    a = np.array(xs)
    return {"p50": round(float(np.percentile(a, 50)), 2),
            "p99": round(float(np.percentile(a, 99)), 2), "max": round(float(a.max()), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--uavs", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    print(json.dumps({"machine": platform.processor() or platform.machine(),
                      "python": platform.python_version(), "load": os.getloadavg()}))
    for n in args.uavs:
        for seed in range(args.seeds):
            print(json.dumps(run(n, seed)), flush=True)


if __name__ == "__main__":
    main()
