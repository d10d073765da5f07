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

Index vs brute force (``--compare``, the default): every instance is resolved twice in the same
run, with the space/time index (``IntentIndex``: whole (t, x, y, z) boxes stacked, one
vectorised query; the same-time prefilter of segment pairs) and without it (the per-intent
box loop and the segment-box prefilter of before); the results must be identical (methods,
levels, holds) and the CPU of both is reported.

What one planner pays per intent it hears (``--intents``): the resolved intents of an instance
go on the wire (JSON bytes, as published) and are fed to one planner agent's intent handler
(``PlannerNode``'s subscriber callback and ``_on_intent``: validation, the operating-area
check, the conversion to local metres, the conflict check against its own intent), without a
bus: to the lowest-priority UAV (every other intent is above it and checked) and to the
highest (every other is below it). Three cases: each intent heard for the first time, the
same bytes heard again (a re-delivery), and a new revision of a UAV's intent that cannot
conflict (it lies outside this UAV's box). CPU per intent, p50 / mean.

Run: ``python -m benchmarks.bench_separation [--uavs 20 50] [--seeds 3] [--intents]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from typing import Any

import numpy as np

import planner_core as pc
import planner_core.separation as sep
from agents.planner.deconflict import Flight, all_clear, resolve, trajectory_of
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from planner_core.separation import (
    Kinematics,
    Minima,
    Trajectory,
    closest_approach,
    conflicts_with,
)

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


def _brute_near(self: sep.IntentIndex, a: Trajectory, minima: Minima, *,
                any_time: bool = False) -> dict[str, Trajectory]:
    """The members near ``a`` as before the index: a loop over every member's points."""
    pa = a.points
    lo = pa[:, 1:3].min(axis=0) - minima.horizontal_m
    hi = pa[:, 1:3].max(axis=0) + minima.horizontal_m
    out = {}
    for key, t in self.members.items():
        q = t.points[:, 1:3]
        if np.all(q.max(axis=0) >= lo) and np.all(q.min(axis=0) <= hi):
            out[key] = t
    return out


@contextmanager
def brute_force() -> Iterator[None]:
    """Resolve as before the index: no same-time prefilter, the per-member loop."""
    near = sep.IntentIndex.near
    sep.SAME_TIME_PREFILTER = False
    sep.IntentIndex.near = _brute_near  # type: ignore[method-assign]
    try:
        yield
    finally:
        sep.SAME_TIME_PREFILTER = True
        sep.IntentIndex.near = near  # type: ignore[method-assign]


def compare(n: int, seed: int) -> dict[str, Any]:
    """The same instance resolved with the index and by brute force: same results? CPU."""
    zones = resolve_fleet_scenario("city").zones
    ms = missions(n, seed, zones)
    out: dict[str, Any] = {"uavs": n, "seed": seed}
    results = {}
    for mode in ("brute_force", "indexed", "brute_force", "indexed"):  # twice each: the min
        done: dict[str, Any] = {}
        lat, cpu = [], []
        ctx = brute_force() if mode == "brute_force" else nullcontext()
        calls = [0]
        kernel = sep._pair_min

        def counted(*a: Any, _calls: list[int] = calls, _kernel: Any = kernel,
                    **kw: Any) -> Any:
            _calls[0] += 1
            return _kernel(*a, **kw)

        sep._pair_min = counted
        with ctx:
            c_all = time.process_time()
            for u, plan, flight in ms:
                higher = {v: done[v].trajectory for v in done}
                t, c = time.perf_counter(), time.process_time()
                done[u] = resolve(plan, flight, higher, MINIMA)
                lat.append((time.perf_counter() - t) * 1e3)
                cpu.append((time.process_time() - c) * 1e3)
            total = time.process_time() - c_all
        sep._pair_min = kernel
        results[mode] = {u: (r.method, r.alt_m, dict(r.holds)) for u, r in done.items()}
        if mode in out and out[mode]["cpu_total_s"] <= total:
            continue  # keep the faster of the two passes (less disturbed by other load)
        out[mode] = {"latency_ms": _pct(lat), "latency_cpu_ms": _pct(cpu),
                     "cpu_total_s": round(total, 3), "exact_kernel_calls": calls[0]}
    out["same_results"] = results["brute_force"] == results["indexed"]
    out["load"] = [round(x, 1) for x in os.getloadavg()]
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


def _wire_intents(n: int, seed: int) -> tuple[Any, dict[str, Any], dict[str, bytes]]:
    """The instance's resolved intents as published: (frame, resolutions, uav -> JSON bytes)."""
    from datetime import UTC, datetime

    from agents.planner.deconflict import resolve_fleet
    from fleet.contract import messages as wire
    from fleet.contract.geodesy import LocalFrame

    zones = resolve_fleet_scenario("city").zones
    frame = LocalFrame.at((11.5755, 48.1374))
    done = resolve_fleet({u: (p, f, 0) for u, p, f in missions(n, seed, zones)}, MINIMA)
    raw = {}
    for u, res in done.items():
        pts = res.trajectory.points
        t0 = float(pts[0, 0])
        verts = [(*frame.to_wgs84(float(x), float(y)), float(z), float(t) - t0)
                 for t, x, y, z in pts]
        intent = wire.Intent(fleet="bench", uav_id=u, mission_id=f"m-{u}", path_revision=1,
                             map_revision=0, t0=datetime.fromtimestamp(T0 + t0, UTC),
                             vertices=verts)
        raw[u] = wire.to_json_bytes(intent)
    return frame, done, raw


T0 = 1_800_000_000.0  # the instance's times are seconds after this (the fleet's clock)


def _listener(uav: str, frame: Any, done: dict[str, Any]) -> Any:
    """A planner agent's intent side, without a bus: its area check and separation agent,
    holding its own resolved intent."""
    from agents.planner.node import PlannerNode
    from agents.planner.separation import SeparationAgent
    from fleet.contract import messages as wire
    from fleet.contract.operating_area import AreaCheck

    node = PlannerNode(None, "bench", uav)  # type: ignore[arg-type]  # never serves
    node.area = AreaCheck(wire.OperatingArea(origin=(11.5755, 48.1374), radius_m=5000.0))
    sep_agent = SeparationAgent("bench", uav, frame, wire.SeparationMinima(),
                                wall_clock=lambda: T0)
    sep_agent.trajectory = done[uav].trajectory.shifted(T0)
    node.separation = sep_agent
    return node


def intent_cost(n: int, seed: int, profile: bool = False) -> dict[str, Any]:
    """CPU per intent heard by one planner (see the module docstring)."""
    from fleet.contract import keys

    frame, done, raw = _wire_intents(n, seed)
    far = {}  # a new revision of each intent, moved 3.7 km east of everything: cannot conflict
    for u, b in raw.items():
        msg = json.loads(b)
        msg["path_revision"] = 2
        msg["vertices"] = [[lon + 0.05, lat, z, t] for lon, lat, z, t in msg["vertices"]]
        far[u] = json.dumps(msg).encode()
    ids = sorted(raw)
    out: dict[str, Any] = {"uavs": n, "seed": seed, "vertices_mean": round(float(np.mean(
        [len(json.loads(b)["vertices"]) for b in raw.values()])), 1)}
    for who in (ids[-1], ids[0]):  # lowest priority: all above; highest: all below
        node = _listener(who, frame, done)
        hear = getattr(node, "_hear_intent", None)  # the subscriber callback (if it filters)
        got: list[tuple[str, object]] = []

        def deliver(key: str, payload: bytes, _node: Any = node, _hear: Any = hear,
                    _got: list[tuple[str, object]] = got) -> None:
            if _hear is None:
                _node._on_intent((key, payload))
                return
            _got.clear()
            _hear(key, payload, _got.append)
            for _, item in _got:
                _node._on_intent(item)

        cases = {}
        for case, src in (("new", raw), ("same bytes again", raw), ("new revision, far", far)):
            cpu = []
            for u in ids:
                if u == who:
                    continue
                key = keys.intent("bench", u)
                c = time.process_time()
                deliver(key, src[u])
                cpu.append((time.process_time() - c) * 1e6)
            cases[case] = {"cpu_us_p50": round(float(np.median(cpu)), 1),
                           "cpu_us_mean": round(float(np.mean(cpu)), 1)}
        out["lowest" if who == ids[-1] else "highest"] = cases
        out["rejected"] = node.rejections.count
    if profile:
        import cProfile
        import pstats
        node = _listener(ids[-1], frame, done)
        prof = cProfile.Profile()
        prof.enable()
        for u in ids[:-1]:
            node._on_intent((keys.intent("bench", u), raw[u]))
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(15)
    out["load"] = [round(x, 1) for x in os.getloadavg()]
    return out


def _pct(xs: list[float]) -> dict[str, float]:
    a = np.array(xs)
    return {"p50": round(float(np.percentile(a, 50)), 2),
            "p99": round(float(np.percentile(a, 99)), 2), "max": round(float(a.max()), 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--uavs", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--no-compare", action="store_true",
                    help="skip the index vs brute-force comparison")
    ap.add_argument("--intents", action="store_true",
                    help="only the CPU per intent heard by one planner (see the docstring)")
    ap.add_argument("--profile", action="store_true", help="with --intents: a cProfile")
    args = ap.parse_args()
    print(json.dumps({"machine": platform.processor() or platform.machine(),
                      "python": platform.python_version(), "load": os.getloadavg()}))
    for n in args.uavs:
        for seed in range(args.seeds):
            if args.intents:
                print(json.dumps(intent_cost(n, seed, args.profile)), flush=True)
                continue
            print(json.dumps(run(n, seed)), flush=True)
            if not args.no_compare:
                print(json.dumps(compare(n, seed)), flush=True)


if __name__ == "__main__":
    main()
