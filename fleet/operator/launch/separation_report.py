"""The separation part of a run report: conflicts found and resolved, separation flown.

From the planners' intents: every (UAV, higher-priority UAV) conflict a planner found, and how
the intent resolved it (``level`` / ``delay`` / ``reroute`` / ``ground_wait`` / ``hold``, or
``unresolved``). From the sim vehicles' exact track logs: per pair, the minimum separation
actually flown (exact closest approach between the piecewise-linear tracks,
``planner_core.separation.closest_approach``): the smallest 3-D distance and the smallest
horizontal distance while vertically closer than the vertical minimum; a pair that came closer
than the horizontal minimum there lost separation.

Intent conformance (:func:`conformance_report`): per UAV, its track vs its **last** intent
(``planner_core.conformance``: off the path in metres, off the schedule in seconds, off the 4-D
position), over the part of the track flown since that intent began.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from planner_core.conformance import conformance
from planner_core.separation import Trajectory, closest_approach


def read_track_log(path: Path) -> Trajectory | None:
    """A sim vehicle's track log (``{"t", "xy", "alt_m"}`` lines) as a 4-D trajectory over
    the time it was airborne. Points logged with one timestamp (the vertices passed during a
    step, then the position) get times spread by distance over that step, so that the track
    is a function of time."""
    rows = []
    for line in path.read_text().splitlines():
        try:
            p = json.loads(line)
            rows.append((float(p["t"]), float(p["xy"][0]), float(p["xy"][1]),
                         float(p["alt_m"])))
        except (ValueError, KeyError, TypeError, IndexError):
            continue  # a torn last line of a killed vehicle
    rows = [r for r in rows if all(math.isfinite(c) for c in r)]
    air = [k for k, r in enumerate(rows) if r[3] > 0]
    if not air:
        return None
    rows = rows[max(air[0] - 1, 0): air[-1] + 2]
    return Trajectory.of(_spread_times(rows))


def _spread_times(rows: list[tuple[float, float, float, float]]
                  ) -> list[tuple[float, float, float, float]]:
    out: list[tuple[float, float, float, float]] = []
    k = 0
    while k < len(rows):
        j = k
        while j + 1 < len(rows) and rows[j + 1][0] <= rows[k][0]:
            j += 1
        group = rows[k:j + 1]
        t1 = group[0][0]
        if out and len(group) > 1:
            t0 = out[-1][0]
            prev = out[-1][1:]
            cum = [0.0]
            for p in group:
                cum.append(cum[-1] + math.dist(prev, p[1:]))
                prev = p[1:]
            total = cum[-1]
            for p, c in zip(group, cum[1:], strict=True):
                w = c / total if total > 0 else 1.0
                out.append((t0 + w * (t1 - t0), *p[1:]))
        else:
            out.append((max(t1, out[-1][0]) if out else t1, *group[-1][1:]))
        k = j + 1
    return out


def separation_report(intents: Sequence[wire.Intent], tracks: Mapping[str, Trajectory | None],
                      minima: wire.SeparationMinima) -> dict[str, Any]:
    found: dict[str, set[str]] = {}
    methods: dict[str, int] = {}
    latest: dict[str, wire.Intent] = {}
    latency: list[float] = []
    for intent in intents:
        r = intent.resolution
        held = latest.get(intent.uav_id)
        if held is None or intent.path_revision > held.path_revision:
            latest[intent.uav_id] = intent
        latency.append(r.compute_ms)
        if r.against:
            found.setdefault(intent.uav_id, set()).update(r.against)
            methods[r.method] = methods.get(r.method, 0) + 1
    pairs = sorted({tuple(sorted((u, o))) for u, others in found.items() for o in others})
    remaining = sorted({tuple(sorted((u, o))) for u, i in latest.items()
                        for o in i.resolution.remaining})
    flown: dict[str, dict[str, float | None]] = {}
    losses = []
    ids = sorted(u for u, t in tracks.items() if t is not None)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            ta, tb = tracks[a], tracks[b]
            assert ta is not None and tb is not None
            ap = closest_approach(ta, tb, minima.vertical_m)
            if ap is None:
                continue
            h = None if math.isinf(ap.horizontal_m) else round(ap.horizontal_m, 2)
            flown[f"{a}/{b}"] = {"distance_m": round(ap.distance_m, 2), "horizontal_m": h}
            if ap.horizontal_m < minima.horizontal_m:
                losses.append(f"{a}/{b}")
    latency.sort()
    return {
        "minima": minima.model_dump(),
        "conflicts_found": len(pairs),
        "conflict_pairs": [f"{a}/{b}" for a, b in pairs],
        "resolutions": dict(sorted(methods.items())),
        "unresolved": [f"{a}/{b}" for a, b in remaining],
        "intents": len(intents),
        "resolution_ms": {"n": len(latency),
                          "p50": round(latency[len(latency) // 2], 2) if latency else None,
                          "max": round(latency[-1], 2) if latency else None},
        "min_separation_flown": flown,
        "losses_of_separation": losses,
    }


def intent_trajectory(intent: wire.Intent, frame: LocalFrame) -> Trajectory:
    """An intent's 4-D trajectory in the local frame, times in Unix seconds."""
    t0 = intent.t0.timestamp()
    return Trajectory.of([(t0 + dt, *frame.to_local(lon, lat), alt)
                          for lon, lat, alt, dt in intent.vertices])


def conformance_report(intents: Sequence[wire.Intent], tracks: Mapping[str, Trajectory | None],
                       frame: LocalFrame, wall_minus_mono: float, time_scale: float = 1.0,
                       ) -> dict[str, dict[str, float | int] | None]:
    """Per UAV with a track: its conformance to its last intent (None: no intent, or no
    track from that intent on). The track logs are on the monotonic clock, intents on the
    wall clock (``wall_minus_mono``: their difference, one host); times are reported in
    simulated seconds (wall seconds x ``time_scale``)."""
    last: dict[str, wire.Intent] = {}
    for i in intents:
        if i.uav_id not in last or i.path_revision > last[i.uav_id].path_revision:
            last[i.uav_id] = i
    out: dict[str, dict[str, float | int] | None] = {}
    for uav, track in sorted(tracks.items()):
        intent = last.get(uav)
        if track is None or intent is None:
            out[uav] = None
            continue
        got = conformance(track.shifted(wall_minus_mono), intent_trajectory(intent, frame))
        out[uav] = None if got is None else {
            "path_revision": intent.path_revision,
            "horizontal_m": round(got.horizontal_m, 2),
            "time_s": round(got.time_s * time_scale, 2),
            "at_time_m": round(got.at_time_m, 2), "vertical_m": round(got.vertical_m, 2),
            "flown_s": round(got.flown_s * time_scale, 1)}
    return out
