"""The coordinator's re-share, in process (issue 17): time per re-share, targets moved and
missions re-sent, for the bounded re-share and, in the same run, the previous behaviour.

A fleet of N UAVs (pads 40 m apart, rows of ten), 3 targets per UAV over a 3 km square of
random buildings; each round adds a zone (a new map revision), then a UAV is lost (its
vehicle gone past the grace, on the ground) and re-shared, then it comes back and is
re-shared again. ``baseline`` is the code before issue 17's coordinator step: a new field
(and visibility graph) per re-share, the search from a fresh balanced seed with the whole
time limit. ``bounded`` is the coordinator as it is: one field per zone revision, derived from
the previous one, the search warm-started from the current allocation, its time budget
proportional to the targets moved.

Run: ``python -m benchmarks.bench_reshare [--uavs 50] [--rounds 10] [--solve-time-s 1]``.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType
from typing import Any

import planner_core as pc
from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.operator.scenarios.fleet_scenario import wire_zone
from fleet.services import coordinator as coord
from fleet.services.allocation import SearchLimits
from fleet.services.map_client import MapState

FRAME = LocalFrame.at((11.5755, 48.1374))
T0 = datetime(2026, 1, 1, tzinfo=UTC)


def _zones(rng: random.Random, n: int, taken: list[tuple[float, float]]) -> list[wire.Zone]:
    out: list[wire.Zone] = []
    while len(out) < n:
        x, y = rng.uniform(-1500, 1500), rng.uniform(300, 3000)
        w, h = rng.uniform(20, 80), rng.uniform(20, 80)
        if any(x - 30 <= px <= x + w + 30 and y - 30 <= py <= y + h + 30 for px, py in taken):
            continue
        out.append(wire_zone(pc.Zone.rect(f"z{len(out)}-{rng.random():.6f}", x, y, x + w,
                                          y + h), FRAME))
    return out


def _state(revision: int, zones: list[wire.Zone]) -> MapState:
    return MapState(revision, MappingProxyType({z.id: z for z in zones}),
                    frozenset(z.id for z in zones))


@contextmanager
def _baseline() -> Iterator[None]:
    """The coordinator before the bounded re-share: a new field per re-share, no warm start."""
    real_allocate, real_field = getattr(coord, "allocate"), coord.CoordinatorCore.field  # noqa: B009

    def allocate(*args: Any, current: Any = None, **kwargs: Any) -> Any:
        return real_allocate(*args, **kwargs)

    def field(self: coord.CoordinatorCore, fm: wire.FleetMission) -> pc.ObstacleField:
        return pc.ObstacleField(self.zones, fm.margin_m, fm.altitude_m)

    setattr(coord, "allocate", allocate)  # noqa: B010
    coord.CoordinatorCore.field = field  # type: ignore[method-assign]
    try:
        yield
    finally:
        setattr(coord, "allocate", real_allocate)  # noqa: B010
        coord.CoordinatorCore.field = real_field  # type: ignore[method-assign]


def run(code: str, n: int, rounds: int, solve_time_s: float, seed: int) -> dict[str, Any]:
    rng = random.Random(seed)
    pads = [(40.0 * (k % 10) - 180.0, 40.0 * (k // 10)) for k in range(n)]
    targets: list[tuple[float, float]] = []
    while len(targets) < 3 * n:
        targets.append((rng.uniform(-1500, 1500), rng.uniform(300, 3000)))
    zones = _zones(rng, 100, targets)
    extra = _zones(rng, rounds, targets)
    core = coord.CoordinatorCore("bench", FRAME, limits=SearchLimits(time_limit_s=solve_time_s),
                                 wall=lambda: T0)
    revision = 1
    core.on_map(_state(revision, zones))
    uavs = [f"u{k}" for k in range(n)]
    for u in uavs:
        core.on_alive(u, True, 0.0)
    core.submit(wire.FleetMission(
        fleet="bench", mission_id="m",
        uavs=[wire.FleetUav(id=u, start=FRAME.to_wgs84(*xy)) for u, xy in zip(uavs, pads,
                                                                               strict=True)],
        targets=[wire.FleetTarget(id=f"t{k}", position=FRAME.to_wgs84(*xy))
                 for k, xy in enumerate(targets)], issued_at=T0))
    t = time.perf_counter()
    core.reallocate()
    first_s = time.perf_counter() - t
    times: list[float] = []
    resent: list[int] = []
    moved: list[int] = []
    now = 10.0
    for r in range(rounds):
        revision += 1
        core.on_map(_state(revision, zones + extra[: r + 1]))
        victim = uavs[rng.randrange(n)]
        for event in ("lost", "back"):
            now += 10.0
            core.on_alive(victim, event == "back", now)
            core.check_lost(now + coord.DEFAULT_LOST_AFTER_S, coord.DEFAULT_LOST_AFTER_S)
            t = time.perf_counter()
            missions = core.reallocate()
            times.append(time.perf_counter() - t)
            resent.append(len(missions))
            moved.append(getattr(core, "moved", 0))  # 0: code before the bounded re-share
    return {"code": code, "uavs": n, "targets": 3 * n, "first_s": round(first_s, 3),
            "reshare_p50_s": round(statistics.median(times), 3),
            "reshare_max_s": round(max(times), 3),
            "missions_resent_mean": round(statistics.mean(resent), 1),
            "moved_mean": round(statistics.mean(moved), 1), "reshares": len(times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uavs", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--solve-time-s", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--codes", nargs="+", default=["baseline", "bounded"],
                    help="baseline: the previous re-share emulated on this code; bounded (or "
                    "any other label): this code as it is, e.g. run from a checkout of main")
    ap.add_argument("--out", default="out/bench/reshare.json")
    args = ap.parse_args()
    results = []
    runs: list[tuple[str, Callable[[], Any]]] = [
        (code, _baseline if code == "baseline" else _none) for code in args.codes]
    for code, context in runs:
        with context():
            res = run(code, args.uavs, args.rounds, args.solve_time_s, args.seed)
        results.append(res)
        print(json.dumps(res), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))


@contextmanager
def _none() -> Iterator[None]:
    yield


if __name__ == "__main__":
    main()
