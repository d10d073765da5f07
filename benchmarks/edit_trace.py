"""Where one zone edit's latency goes: the stages of every (edit, affected UAV), from a fleet
run's recordings and its INFO logs (``bench_fleet --trace``).

For every edit the launcher sent (``sent``) and the map service accepted (``accepted``, the
reply received), and every UAV it was made to affect, the stages, each a monotonic stamp on the
one host (the vehicles' log lines are wall-clock, put on the monotonic clock with the launcher's
``wall_minus_mono``):

- ``heard``: the planner's map subscriber handed the new revision to the worker's inbox
  (``agents.planner.trace`` line, ``heard R@t``);
- ``taken``: the worker took the batch holding it; ``start``: it began the map's handling,
  after the batch's telemetry (drained from the ring) and its other inputs (intents, missions:
  head-of-line blocking); ``repaired``: the repair returned; ``published``: the path was
  deconflicted and put;
- ``recorded``: the launcher's recorder received that path (a subscriber beside the vehicle);
- ``flying``: the vehicle adopted the path: the sim node's ``flying path P`` log line, or,
  for the shared vehicle agent (``fleet.vehicle.agent``, which logs no such line), its
  ``{"event": "repair", "path_revision": P, "continue_ms": c}`` stdout line: the recorder's
  receipt of P plus ``c`` (the agent's own time from hearing P to flying it; the recorder
  and the vehicle hear the same publication, so this is an estimate of the same instant);
- ``telemetry``: its first telemetry sample showing a path of that map revision (what
  ``fly_repaired_ms`` measures from ``accepted``).

Parsed after the run; nothing here runs during it. A sample that lacks a stage is counted
(``missing``), not silently dropped.
"""

from __future__ import annotations

import calendar
import json
import re
import statistics
import time
from pathlib import Path
from typing import Any

from fleet.contract import messages as wire

TRACE = re.compile(
    r"map (?P<rev>\d+) trace: heard (?P<heard>[^;]*); taken (?P<taken>[\d.]+) "
    r"start (?P<start>[\d.]+) repaired (?P<repaired>[\d.]+) published (?P<published>[\d.]+); "
    r"batch: (?P<tel>\d+) telemetry, (?P<intents>\d+) intents, (?P<missions>\d+) missions, "
    r"(?P<other>\d+) other, (?P<maps>\d+) maps; repair (?P<repair_cpu>[\d.]+) ms CPU, "
    r"deconfliction\+put (?P<dec_cpu>[\d.]+) ms CPU; path (?P<path>[-\d]+)")
FLYING = re.compile(r"^(?P<stamp>\S+)Z INFO \S+: flying path (?P<path>\d+) \(map (?P<map>\d+)\)")
STAGES = ("heard", "taken", "start", "repaired", "published", "recorded", "flying", "telemetry")


def read_traces(log: Path) -> list[dict[str, Any]]:
    """The planner's trace lines, in order."""
    out: list[dict[str, Any]] = []
    if not log.exists():
        return out
    for line in log.read_text(errors="replace").splitlines():
        m = TRACE.search(line)
        if m is None:
            continue
        heard = {}
        for item in m["heard"].split(","):
            if "@" in item:
                r, t = item.split("@")
                heard[int(r)] = float(t)
        row: dict[str, Any] = {k: float(m[k]) for k in ("taken", "start", "repaired",
                                                       "published", "repair_cpu", "dec_cpu")}
        row.update({k: int(m[k]) for k in ("rev", "tel", "intents", "missions", "other",
                                           "maps")})
        row["heard"] = heard
        row["path"] = None if m["path"] == "-" else int(m["path"])
        out.append(row)
    return out


def read_flying(log: Path, wall_minus_mono: float,
                recorded: dict[int, float] | None = None) -> list[tuple[float, int, int]]:
    """(monotonic time, path revision, map revision) of the vehicle's path adoptions: the sim
    node's ``flying path`` lines, and the shared agent's ``repair`` events (put on the clock
    with ``recorded``: path revision -> the recorder's receipt, see the module docstring; map
    revision -1 when unknown)."""
    out: list[tuple[float, int, int]] = []
    if not log.exists():
        return out
    for line in log.read_text(errors="replace").splitlines():
        m = FLYING.match(line)
        if m is not None:
            whole, _, ms = m["stamp"].partition(".")
            wall = calendar.timegm(time.strptime(whole, "%Y-%m-%dT%H:%M:%S")) + int(ms) / 1e3
            out.append((wall - wall_minus_mono, int(m["path"]), int(m["map"])))
            continue
        if recorded is None or not line.startswith('{"event": "repair"'):
            continue
        try:
            event = json.loads(line)
            at = recorded[int(event["path_revision"])] + float(event["continue_ms"]) / 1e3
        except (ValueError, KeyError, TypeError):
            continue
        out.append((at, int(event["path_revision"]), int(event.get("map_revision", -1))))
    out.sort()
    return out


def _pcts(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = sorted(values)
    return {"n": len(v), "p50": round(statistics.median(v), 1),
            "p99": round(v[min(len(v) - 1, int(0.99 * len(v)))], 1), "max": round(v[-1], 1)}


def edit_stages(run_dir: Path, edits: list[tuple[float, int, set[str], float]],
                paths: list[tuple[float, wire.Path]], wall_minus_mono: float) -> dict[str, Any]:
    """Per stage, p50/p99 (ms) of the step from the stage before, and of the time from the
    edit's acceptance; the batches' contents and the repairs' CPU time."""
    tele: dict[str, list[tuple[float, int, int]]] = {}
    path_map = {(p.uav_id, p.path_revision): p.map_revision for _, p in paths}
    for line in (run_dir / "telemetry.jsonl").read_text().splitlines():
        row = json.loads(line)
        uid = row["msg"]["uav_id"]
        rev = row["msg"]["path_revision"]
        tele.setdefault(uid, []).append((row["t"], rev, path_map.get((uid, rev), -1)))
    logs = run_dir / "logs"
    traces: dict[str, list[dict[str, Any]]] = {}
    flying: dict[str, list[tuple[float, int, int]]] = {}
    steps: dict[str, list[float]] = {s: [] for s in ("accepted", *STAGES)}
    since_accepted: dict[str, list[float]] = {s: [] for s in STAGES}
    batch: dict[str, list[float]] = {k: [] for k in ("tel", "intents", "missions", "other",
                                                     "maps", "repair_cpu", "dec_cpu")}
    no_path = missing = 0
    lacking = dict.fromkeys(STAGES, 0)  # samples without that stage
    for t_acc, rev, uavs, t_sent in edits:
        for uid in sorted(uavs):
            if uid not in traces:
                traces[uid] = read_traces(logs / f"planner-{uid}.log")
                got = {p.path_revision: t for t, p in paths if p.uav_id == uid}
                flying[uid] = read_flying(logs / f"vehicle-{uid}.log", wall_minus_mono, got)
            tr = next((t for t in traces[uid] if t["rev"] >= rev and t["start"] >= t_sent),
                      None)
            if tr is None:
                missing += 1
                continue
            if tr["path"] is None:  # the planner found nothing to repair: nothing to fly
                no_path += 1
                continue
            heard = tr["heard"].get(rev, min(tr["heard"].values(), default=tr["taken"]))
            stamps: dict[str, float | None] = {
                "heard": heard, "taken": tr["taken"], "start": tr["start"],
                "repaired": tr["repaired"], "published": tr["published"]}
            stamps["recorded"] = next((t for t, p in paths if p.uav_id == uid
                                       and p.path_revision >= tr["path"] and t >= t_sent), None)
            stamps["flying"] = next((t for t, p, _m in flying[uid]
                                     if p >= tr["path"] and t >= t_sent - 0.002), None)
            stamps["telemetry"] = next((t for t, _p, m in tele.get(uid, [])
                                        if m >= rev and t >= t_acc), None)
            steps["accepted"].append(1e3 * (t_acc - t_sent))
            before = t_sent
            for stage in STAGES:
                at = stamps[stage]
                if at is None:
                    lacking[stage] += 1
                    continue
                # the recorder and the vehicle hear the path in parallel: both from published
                base = stamps["published"] if stage == "flying" else before
                assert base is not None
                steps[stage].append(1e3 * (at - base))
                since_accepted[stage].append(1e3 * (at - t_acc))
                if stage != "recorded":
                    before = at
            for k in batch:
                batch[k].append(float(tr[k]))
    return {"samples_ms_step": {k: _pcts(v) for k, v in steps.items()},
            "since_accepted_ms": {k: _pcts(v) for k, v in since_accepted.items()},
            "batch": {k: _pcts(v) for k, v in batch.items()},
            "no_path": no_path, "no_trace": missing, "missing": lacking}
