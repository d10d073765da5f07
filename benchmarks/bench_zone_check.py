"""What the minimum-width sliver test costs the map service's zone check (in process).

``fleet.services.zone_validation.check_zone`` on polygon zones (an 8-vertex square-ish ring,
a 64-vertex circle-like ring, a 256-vertex ring), with the minimum-width test
(``fleet.contract.zone_geometry.thin_part``: a morphological opening) and without it (the
baseline: the same check with ``thin_part`` switched off), alternating, in the same run.

Run: ``python -m benchmarks.bench_zone_check [--zones 500] [--rounds 3] [--json]``. Numbers go
in docs/benchmarks.md (written by hand, not asserted by tests), with the machine load.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from fleet.contract import zone_geometry
from fleet.contract.geodesy import LocalFrame
from fleet.contract.messages import OperatingArea, Zone
from fleet.services.zone_validation import check_zone

ORIGIN = (11.0, 48.0)
AREA = OperatingArea(origin=ORIGIN, radius_m=20_000.0)
FRAME = LocalFrame.at(ORIGIN)


def ring_zone(zone_id: str, vertices: int, east: float, north: float, radius: float) -> Zone:
    points = [list(FRAME.to_wgs84(east + radius * math.cos(2 * math.pi * i / vertices),
                                  north + radius * math.sin(2 * math.pi * i / vertices)))
              for i in range(vertices)]
    return Zone.model_validate({"id": zone_id, "geometry": {
        "type": "Polygon", "coordinates": [[*points, points[0]]]}})


def zones(count: int, vertices: int) -> list[Zone]:
    return [ring_zone(f"z{i}", vertices, (i % 50) * 300.0 - 7500.0, (i // 50) * 300.0 - 7500.0,
                      100.0) for i in range(count)]


@contextmanager
def without_min_width() -> Iterator[None]:
    saved = zone_geometry.thin_part
    zone_geometry.thin_part = lambda _polygon: None  # type: ignore[assignment]
    try:
        yield
    finally:
        zone_geometry.thin_part = saved  # type: ignore[assignment]


def per_zone_ms(batch: list[Zone]) -> float:
    t0 = time.perf_counter()
    for zone in batch:
        assert check_zone(zone, AREA) is None
    return (time.perf_counter() - t0) / len(batch) * 1e3


def measure(batch: list[Zone], rounds: int) -> dict[str, float]:
    new: list[float] = []
    base: list[float] = []
    run: Callable[[list[Zone]], float] = per_zone_ms
    for _ in range(rounds):  # alternating, so both see the same load
        new.append(run(batch))
        with without_min_width():
            base.append(run(batch))
    return {"with_min_width_ms": statistics.median(new),
            "baseline_ms": statistics.median(base)}


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_zone_check")
    parser.add_argument("--zones", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    results: dict[str, Any] = {"load_before": os.getloadavg()[0]}
    for vertices in (8, 64, 256):
        results[f"{vertices}_vertices"] = measure(zones(args.zones, vertices), args.rounds)
    results["load_after"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(results))
        return
    print(f"load average (1 min): {results['load_before']:.1f} -> {results['load_after']:.1f}")
    for vertices in (8, 64, 256):
        r = results[f"{vertices}_vertices"]
        print(f"{vertices:4d} vertices: {r['with_min_width_ms']:.3f} ms per zone "
              f"(baseline without the minimum-width test {r['baseline_ms']:.3f} ms)")


if __name__ == "__main__":
    main()
