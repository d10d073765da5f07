"""CPU of the run report's flown separation (issue 17): the exact closest approach of every
pair of recorded sim-vehicle tracks, as ``separation_report`` computes it.

Run: ``python -m benchmarks.bench_flown_separation RUN/vehicles [--pairs N] [--out F.json]``.
Prints the tracks, their vertices, the pairs timed and the CPU on stderr; ``--out`` writes
every pair's rounded distance, horizontal minimum and time, to compare two versions (run the
baseline with ``PYTHONPATH`` pointing at its copy).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

from fleet.operator.launch.separation_report import read_track_log
from planner_core.separation import closest_approach


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("vehicles", type=Path, help="a run's vehicles/ directory (*.track.jsonl)")
    ap.add_argument("--pairs", type=int, default=0, help="time only the first N pairs")
    ap.add_argument("--vertical-m", type=float, default=15.0)
    ap.add_argument("--out", type=Path, help="write the per-pair results (JSON)")
    args = ap.parse_args(argv)
    tracks = {p.name.split(".")[0]: read_track_log(p)
              for p in sorted(args.vehicles.glob("*.track.jsonl"))}
    ids = sorted(u for u, t in tracks.items() if t is not None)
    pairs = list(itertools.combinations(ids, 2))
    if args.pairs > 0:
        pairs = pairs[:args.pairs]
    out: dict[str, list[float | None]] = {}
    cpu0 = time.process_time()
    for a, b in pairs:
        ta, tb = tracks[a], tracks[b]
        assert ta is not None and tb is not None
        got = closest_approach(ta, tb, args.vertical_m)
        if got is not None:
            out[f"{a}/{b}"] = [round(got.distance_m, 2),
                               None if math.isinf(got.horizontal_m) else round(got.horizontal_m, 2),
                               round(got.t_s, 3)]
    cpu = time.process_time() - cpu0
    vertices = sum(len(t.points) for t in tracks.values() if t is not None)
    print(json.dumps({"tracks": len(ids), "vertices": vertices, "pairs": len(pairs),
                      "cpu_s": round(cpu, 2),
                      "cpu_ms_per_pair": round(1e3 * cpu / max(len(pairs), 1), 2)}),
          file=sys.stderr)
    if args.out:
        args.out.write_text(json.dumps(out, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
