"""Fleet benchmark: N simulated UAVs on this machine, in real time (time scale 1).

For N UAVs (default 20, 50 and 100) it runs ``FleetRun`` (router, map service, N planner agents, N
sim vehicles, each its own process) over a generated city, adds a zone across a leg of every
fifth UAV every few seconds, and measures: CPU (% of one core) and RSS of every process (from
/proc), the telemetry rate received (expected 5 Hz per UAV: a lower rate means the vehicles'
loops fall behind real time), and zone change → every affected UAV *flying* the repaired path
(its telemetry reports the new path revision), p50/p99; the start-up time (launch → every UAV
has its first path), the machine's load average at the end, and the run's incursion count.

Run: ``python -m benchmarks.bench_fleet [--uavs 20 50] [--duration-s 60]
[--security secure|insecure|both] [--trace] [--edit-target any|moving]`` (default secure,
as ``fleet up``; ``both`` runs each N insecure then secure, side by side: the cost of mutual
TLS + the ACL + the digest chain).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import sys
import threading
import time
from collections.abc import Iterable
from datetime import datetime
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import zenoh
from shapely.geometry import LineString

from benchmarks.edit_trace import edit_stages
from fleet.contract import messages as wire
from fleet.contract.bus import open_session
from fleet.operator.launch.launcher import FleetRun
from fleet.operator.scenarios.fleet_scenario import parse_fleet_scenario, wire_zone
from fleet.operator.scenarios.scenario import _pairs
from planner_core import Zone

CLK = os.sysconf("SC_CLK_TCK")
#: ``--edit-target moving``: a leg shorter than this gets no edit (the 30 m square would cover
#: its end, a target or the pad, not cut across it)
MOVING_LEG_M = 100.0
#: The window after each edit whose CPU is measured per role (the edit's burst)
BURST_S = 1.5


def scenario(n: int, seed: int = 1) -> dict[str, Any]:
    rnd = random.Random(seed)
    side = 400.0 * max(n, 4) ** 0.5 * 2
    zones = []
    for i in range(int(n * 2)):
        x, y = rnd.uniform(0, side), rnd.uniform(200, side)
        w, h = rnd.uniform(30, 80), rnd.uniform(30, 80)
        zones.append({"id": f"B{i}", "rect": [x, y, x + w, y + h]})
    targets = [{"id": f"T{i}", "xy": [rnd.uniform(0, side), rnd.uniform(250, side)], "hover_s": 2}
               for i in range(n * 3)]
    # pads 40 m apart (more than the 30 m separation minimum: closer pads are refused), rows
    # of ten south of the field (until Dec 2026 they were 12 m apart in one row)
    uavs = [{"id": f"u{i}", "start": [side / 2 + 40 * (i % 10 - 4.5), 20 - 40 * (i // 10)]}
            for i in range(n)]
    return {"name": f"bench{n}", "origin": [11.5755, 48.1374], "area_radius_m": 50_000,
            "altitude_m": 60, "speed_m_s": 12, "uavs": uavs, "targets": targets, "zones": zones}


def proc_sample(pid: int) -> tuple[float, dict[str, float]]:
    """(cpu seconds, memory MB) of a process: RSS (counts shared libraries in full), PSS
    (shared pages split among the processes sharing them) and USS (private pages only)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLK
    kb: dict[str, int] = {}
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            parts = line.split()
            if parts and parts[0].rstrip(":") in ("Rss", "Pss", "Private_Clean",
                                                  "Private_Dirty"):
                kb[parts[0].rstrip(":")] = int(parts[1])
    return cpu, {"rss_mb": kb["Rss"] / 1024, "pss_mb": kb["Pss"] / 1024,
                 "uss_mb": (kb["Private_Clean"] + kb["Private_Dirty"]) / 1024}


def run(n: int, duration_s: float, out_dir: Path, secure: bool = True,
        deconfliction: bool = True, fork_agents: bool = True,
        trace: bool = False, edit_target: str = "any", agent_nice: int | None = None,
        router_tx_threads: int | None = None) -> dict[str, Any]:
    data = json.loads(json.dumps(scenario(n)), object_pairs_hook=_pairs)
    sc = parse_fleet_scenario(data)
    name = (f"run{n}-{'secure' if secure else 'insecure'}{'' if deconfliction else '-nosep'}"
            f"{'' if fork_agents else '-fresh'}")
    extra: dict[str, Any] = {} if fork_agents else {"fork_agents": False}  # runs on older code
    info = ("--log-level", "INFO") if trace else ()  # the edit traces: planner and vehicle logs
    if trace:
        extra["vehicle_args"] = info
    if agent_nice is not None:  # None: FleetRun's default (and runs on older code)
        extra["agent_nice"] = agent_nice
    if router_tx_threads is not None:
        extra["router_tx_threads"] = router_tx_threads
    fleet = FleetRun(sc, out_dir / name, time_scale=1.0, fleet=f"bench{n}", secure=secure,
                     planner_args=(() if deconfliction else ("--no-separation",)) + info,
                     **extra)
    stop = threading.Event()
    result: dict[str, Any] = {}
    t_launch = time.monotonic()
    #: (accepted at, revision, affected uavs, sent at)
    edits: list[tuple[float, int, set[str], float]] = []
    state: dict[str, Any] = {"t_start": 0.0, "cpu0": {}, "k": 0, "sampled": False,
                             "edit_target": edit_target, "bursts": {}, "last_tick": 0.0,
                             "tick_gap_max_s": 0.0}

    first_path: dict[str, float] = {}  # uav -> launch -> its first path (s)

    def tick(r: FleetRun) -> None:
        now = time.monotonic()
        if not state["t_start"]:
            for v in r.views.values():
                if v.paths and v.id not in first_path:
                    first_path[v.id] = now - t_launch
            if not all(v.paths for v in r.views.values()):
                return
            state["t_start"] = now
            result["startup_s"] = now - t_launch  # launch -> every UAV has its first path
            # the start-up's parts: launch -> each milestone of the launcher (s)
            marks = getattr(r, "marks", {})
            result["startup_marks_s"] = {k: round(t - t_launch, 2) for k, t in marks.items()}
            fp = sorted(first_path.values())
            result["first_path_s"] = {"first": round(fp[0], 2), "p50": round(
                statistics.median(fp), 2), "last": round(fp[-1], 2)}
            # at once (stderr): the run's summary after the fleet stops takes minutes at 100
            print(json.dumps({"uavs": n, "startup_s": result["startup_s"],
                              "startup_marks_s": result["startup_marks_s"],
                              "first_path_s": result["first_path_s"],
                              "load_avg": os.getloadavg()}), file=sys.stderr, flush=True)
            state["last_tick"] = now
            editor = threading.Thread(target=_editor, name="bench-edits", daemon=True,
                                      args=(r, state, edits, now + 5,
                                            now + duration_s - 5, stop))
            editor.start()
            state["editor"] = editor
            # each process's CPU with the moment it was read: at 100 UAVs reading 200+
            # processes takes seconds, so one window for all put CPU read after its end into
            # it (lead10 at 100 UAVs: 263 % of the 2 cores)
            state["cpu0"] = {name: (proc_sample(pid)[0], time.monotonic())
                             for name, pid in r.sup.pids().items()}
            state["tel0"] = _count(r)
            me = os.times()
            state["me0"] = me.user + me.system
            return
        state["tick_gap_max_s"] = max(state["tick_gap_max_s"], now - state["last_tick"])
        state["last_tick"] = now
        if now >= state["t_start"] + duration_s and not state["sampled"]:
            state["sampled"] = True
            el = now - state["t_start"]
            per = {}
            for name, pid in r.sup.pids().items():
                try:
                    cpu, mem = proc_sample(pid)
                except OSError:
                    continue
                cpu0, t0 = state["cpu0"].get(name, (0.0, state["t_start"]))
                per[name] = {"cpu_pct": 100 * (cpu - cpu0) / (time.monotonic() - t0), **mem}
            result["per_process"] = per
            result["telemetry_received_hz_per_uav"] = (_count(r) - state["tel0"]) / el / n
            result["window"] = (state["t_start"], now)
            me = os.times()
            result["launcher_cpu_pct"] = 100 * (me.user + me.system - state["me0"]) / el
            print(json.dumps({"uavs": n, "window_s": el, "per_process": per,
                              "telemetry_received_hz_per_uav":
                                  result["telemetry_received_hz_per_uav"],
                              "load_avg": os.getloadavg()}), file=sys.stderr, flush=True)
            stop.set()

    try:
        summary = fleet.run(stop, duration_s + 360, tick)  # start-up of 100 UAVs under load
        if state.get("editor") is not None:
            state["editor"].join(timeout=30)
    finally:
        edit_session = state.get("edit_session")
        if isinstance(edit_session, zenoh.Session):
            edit_session.close()  # type: ignore[no-untyped-call]
    lat = _fly_latencies(fleet, edits)
    stages = edit_stages(fleet.run_dir, edits, fleet.paths, fleet.wall_minus_mono) \
        if trace else None
    per = result.get("per_process", {})

    def group(prefix: str) -> dict[str, float]:
        rows = [v for k, v in per.items() if k.startswith(prefix)]
        if not rows:
            return {}
        out = {"n": len(rows), "cpu_pct_mean": statistics.mean(r["cpu_pct"] for r in rows)}
        for key in ("rss_mb", "pss_mb", "uss_mb"):
            out[f"{key}_mean"] = statistics.mean(r[key] for r in rows)
            out[f"{key}_max"] = max(r[key] for r in rows)
        return out

    found = fleet.incursions()
    sep = summary.get("separation", {})
    return {"uavs": n, "secure": secure, "deconfliction": deconfliction,
            "duration_s": duration_s,
            "separation": {k: sep.get(k) for k in ("conflicts_found", "resolutions",
                                                   "unresolved", "losses_of_separation")},
            "min_separation_flown_m": min(
                (v["horizontal_m"] for v in sep.get("min_separation_flown", {}).values()
                 if v.get("horizontal_m") is not None), default=None),
            "intent_conformance_max": {  # over the UAVs: each track vs its last intent
                k: max((c[k] for c in (sep.get("conformance") or {}).values() if c),
                       default=None) for k in ("horizontal_m", "time_s", "at_time_m")},
            "fork_agents": fork_agents, "agent_nice": agent_nice,
            "router_tx_threads": router_tx_threads, "startup_s": result.get("startup_s"),
            "startup_marks_s": result.get("startup_marks_s"),
            "first_path_s": result.get("first_path_s"), "incursions": summary.get("incursions"),
            "incursion_list": [(i.uav_id, i.zone_id, round(i.t, 3), i.at) for i in found[:20]],
            "load_avg": os.getloadavg(),
            "telemetry_published_hz_per_uav": _published_rate(fleet, result.get("window")),
            "telemetry_received_hz_per_uav": result.get("telemetry_received_hz_per_uav"),
            "launcher_cpu_pct": result.get("launcher_cpu_pct"),
            "planner": group("planner-"), "vehicle": group("vehicle-"),
            "map_service": group("map-service"), "router": group("router"),
            "coordinator": group("coordinator"),
            "total_cpu_pct": sum(v["cpu_pct"] for v in per.values()),
            # the longest the launcher's loop went without a tick (its run loop starved)
            "tick_gap_max_s": round(state["tick_gap_max_s"], 2),
            "edits": len(edits), "edit_errors": state.get("edit_errors", 0),
            "edit_reply_ms": _reply_ms(edits), "fly_repaired_ms": lat, "edit_stages": stages,
            # CPU ms per second of each role over the BURST_S after each edit is sent (the
            # window's mean rate: the roles' cpu_pct above x 10)
            "edit_burst_cpu_ms_per_s": {k: round(statistics.mean(v), 1)
                                        for k, v in state["bursts"].items()}}


def _editor(r: FleetRun, state: dict[str, Any],
            edits: list[tuple[float, int, set[str], float]], first: float, end: float,
            stop: threading.Event) -> None:
    """An edit every 4 s from ``first`` until ``end`` (monotonic), each followed by its burst's
    CPU (:data:`BURST_S`), on a thread of its own: until Dec 2026 the launcher's tick sent them,
    and at 100 UAVs its loop went 20 s without a tick (no edit at all in a 30 s run)."""
    at = first
    while not stop.wait(max(at - time.monotonic(), 0.0)) and time.monotonic() < end:
        t0 = time.monotonic()
        before = _cpu_by_role(r)
        _edit(r, state, edits)
        if stop.wait(max(t0 + BURST_S - time.monotonic(), 0.0)):
            return
        after = _cpu_by_role(r)
        el = time.monotonic() - t0
        for role, cpu in after.items():
            state["bursts"].setdefault(role, []).append(
                (cpu - before.get(role, 0.0)) / el * 1e3)  # CPU ms per second
        at += 4.0
        while at < time.monotonic():  # an edit that took longer than 4 s: the next on time
            at += 4.0


def _cpu_by_role(r: FleetRun) -> dict[str, float]:
    """CPU seconds so far of every process, summed by role (planner, vehicle, router, ...),
    the launcher included."""
    out: dict[str, float] = {}
    for name, pid in r.sup.pids().items():
        try:
            with open(f"/proc/{pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        cpu = (int(fields[11]) + int(fields[12])) / CLK
        role = name.split("-u")[0] if name.startswith(("planner-", "vehicle-")) else name
        out[role] = out.get(role, 0.0) + cpu
    me = os.times()
    out["launcher"] = me.user + me.system
    return out


def _published_rate(r: FleetRun, window: tuple[float, float] | None) -> float | None:
    """Telemetry the vehicles *published* per second over the window (:func:`published_rate`
    of the recording): below the configured 5 Hz means their loops fall behind real time."""
    if window is None:
        return None
    return published_rate((r.run_dir / "telemetry.jsonl").read_text().splitlines(), window)


def published_rate(lines: Iterable[str], window: tuple[float, float]) -> float | None:
    """The mean over the UAVs of (last seq - first seq) / (last - first sample's ``time``) of
    the telemetry recorded (``{"t": receipt, "msg": telemetry}`` lines) with its receipt in
    ``window``. Both ends are the vehicle's own: its sequence number and its send time. (Until
    Dec 2026 the receipt times divided the sequence numbers: a recorder that fell behind and
    took a burst of one UAV's samples within milliseconds made that UAV 1,000s of Hz, the
    100-UAV run's 1,596 Hz.)"""
    first: dict[str, tuple[float, int]] = {}
    last: dict[str, tuple[float, int]] = {}
    for line in lines:
        row = json.loads(line)
        if not window[0] <= row["t"] <= window[1]:
            continue
        msg = row["msg"]
        sent = datetime.fromisoformat(msg["time"].replace("Z", "+00:00")).timestamp()
        uid, seq = msg["uav_id"], msg["seq"]
        if uid not in first or sent < first[uid][0]:
            first[uid] = (sent, seq)
        if uid not in last or sent > last[uid][0]:
            last[uid] = (sent, seq)
    rates = [(last[u][1] - first[u][1]) / (last[u][0] - first[u][0]) for u in first
             if last[u][0] > first[u][0]]
    return statistics.mean(rates) if rates else None


def _count(r: FleetRun) -> int:
    return sum(len(t) for t in r.recorder.tracks.values())


def _edit(r: FleetRun, state: dict[str, Any],
          edits: list[tuple[float, int, set[str], float]]) -> None:
    """A 30 m square across the current leg ahead of every fifth UAV (``edit_target``
    "moving": of every fifth UAV whose leg there is longer than :data:`MOVING_LEG_M`; "any":
    of every fifth UAV, even one parked on its pad with no target, whose one leg is its pad:
    the square then lands on the UAV, which escapes, and its final point is unreachable)."""
    from fleet.contract.errors import NoAnswerError
    from fleet.services.map_client import MapClient, MapServiceError

    k = state["k"]
    state["k"] += 1
    with r.recorder.lock:
        latest = {}
        for _, p in r.paths:
            latest[p.uav_id] = p
    ops, affected = [], set()
    candidates = sorted(latest.items())
    if state.get("edit_target") == "moving":
        candidates = [(u, p) for u, p in candidates if p.legs
                      and p.legs[min(1, len(p.legs) - 1)].length_m > MOVING_LEG_M]
    for i, (uid, path) in enumerate(candidates):
        if (i + k) % 5 or not path.legs:
            continue
        leg = path.legs[min(1, len(path.legs) - 1)]
        line = LineString([r.frame.to_local(*p) for p in leg.waypoints])
        c = line.interpolate(0.5, normalized=True)
        zone = Zone.rect(f"X{k}-{uid}", c.x - 15, c.y - 15, c.x + 15, c.y + 15)
        ops.append(wire.AddOp(zone=wire_zone(zone, r.frame)))
        affected.add(uid)
    if not ops:
        return
    client = MapClient(_edit_session(r, state), r.fleet,
                       operator="launcher" if r.secure else "")
    sent = time.monotonic()
    try:
        reply = client.batch(ops)
    except (MapServiceError, NoAnswerError) as error:  # an overloaded map service: skip it
        state["edit_errors"] = state.get("edit_errors", 0) + 1
        print(f"edit {k} not answered: {error}", file=sys.stderr)
        return
    if reply.accepted:
        edits.append((time.monotonic(), reply.revision, affected, sent))


def _reply_ms(edits: list[tuple[float, int, set[str], float]]) -> dict[str, Any]:
    """Edit sent → its (accepted) reply received, p50 / p99 / max (ms)."""
    out = sorted((t_acc - sent) * 1e3 for t_acc, _, _, sent in edits)
    if not out:
        return {"n": 0}
    return {"n": len(out), "p50": statistics.median(out),
            "p99": out[min(len(out) - 1, int(0.99 * len(out)))], "max": out[-1]}


def _edit_session(r: FleetRun, state: dict[str, Any]) -> zenoh.Session:
    """The session the edits go on: the launcher's credential, but a session (a link to the
    router) of its own, as an operator's ``fleet zones`` has. (Until Dec 2026 the edits went on
    the recorder's session: at 100 UAVs their replies queued behind the fleet's telemetry on
    that one link, which the starved recorder read at a tenth of its rate.)"""
    if state.get("edit_session") is None:
        assert r.bus is not None
        state["edit_session"] = open_session(r.bus.settings("launcher"))
    session: zenoh.Session = state["edit_session"]
    return session


def _fly_latencies(r: FleetRun,
                   edits: list[tuple[float, int, set[str], float]]) -> dict[str, Any]:
    """Edit accepted → the affected UAV's telemetry shows it flying a path of that revision."""
    tele = [json.loads(x) for x in (r.run_dir / "telemetry.jsonl").read_text().splitlines()]
    path_rev_map = {}
    for _, p in r.paths:
        path_rev_map[(p.uav_id, p.path_revision)] = p.map_revision
    out: list[float] = []
    for t_acc, rev, uavs, _sent in edits:
        for uid in uavs:
            first = next((row["t"] for row in tele if row["t"] >= t_acc
                          and row["msg"]["uav_id"] == uid
                          and path_rev_map.get((uid, row["msg"]["path_revision"]), -1) >= rev),
                         None)
            if first is not None:
                out.append((first - t_acc) * 1e3)
    out.sort()
    if not out:
        return {"n": 0}
    return {"n": len(out), "p50": statistics.median(out),
            "p99": out[min(len(out) - 1, int(0.99 * len(out)))]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uavs", type=int, nargs="+", default=[20, 50, 100])
    ap.add_argument("--duration-s", type=float, default=60.0)
    ap.add_argument("--out", default="out/bench/fleet.json")
    ap.add_argument("--security", choices=["secure", "insecure", "both"], default="secure")
    ap.add_argument("--deconfliction", choices=["on", "off", "both"], default="on",
                    help="off: planners publish no intent (--no-separation), the baseline of "
                    "what deconfliction costs")
    ap.add_argument("--fork-agents", choices=["on", "off", "both"], default="on",
                    help="off: every agent process a fresh interpreter (FleetRun's "
                    "fork_agents=False), the baseline of what the fork templates save")
    ap.add_argument("--keep", default=None, metavar="DIR",
                    help="keep the run directories (logs, tracks, recordings) under DIR")
    ap.add_argument("--trace", action="store_true",
                    help="planners and vehicles log at INFO, and each edit's latency is split "
                    "into its stages (benchmarks/edit_trace.py: edit_stages in the result)")
    ap.add_argument("--edit-target", choices=["any", "moving"], default="any",
                    help="which UAVs the edits cut: every fifth of all (any, as before Dec "
                    "2026's session 9), or every fifth of those with a leg ahead longer than "
                    "100 m (moving: no square dropped on a UAV parked on its pad)")
    ap.add_argument("--agent-nice", type=int, default=None, metavar="K",
                    help="the agents' niceness increment (FleetRun's agent_nice; default "
                    "FleetRun's)")
    ap.add_argument("--router-tx-threads", type=int, default=None, metavar="N",
                    help="the router's Zenoh transmit threads (fleet router --tx-threads; "
                    "default Zenoh's, 1)")
    args = ap.parse_args()
    modes = {"secure": [True], "insecure": [False], "both": [False, True]}[args.security]
    results = []
    with TemporaryDirectory() as tmp:
        for n in args.uavs:
            for secure in modes:
                for sep in {"on": [True], "off": [False], "both": [False, True]}[
                        args.deconfliction]:
                    for fork in {"on": [True], "off": [False], "both": [False, True]}[
                            args.fork_agents]:
                        res = run(n, args.duration_s, Path(args.keep or tmp), secure, sep,
                                  fork, args.trace, args.edit_target, args.agent_nice,
                                  args.router_tx_threads)
                        results.append(res)
                        print(json.dumps(res), flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
