"""Planner-agent benchmark: operator edit accepted → repaired path on the bus, p50/p99.

Runs a real router, a real map service and N planner agents (processes), each with a 6-target
mission in a 3 km square of 40 buildings. Each round adds a 40 m square across the middle of a
leg of one agent's current path (then removes it two rounds later), and measures, for every
agent whose path the edit cuts (or, on removal, that re-plans), the time from the edit's
accepted reply to the new path's arrival. Done for agents that repair (the default) and, in the
same run, for agents started with ``--full-replan`` (the baseline).

Run: ``python -m benchmarks.bench_planner_agent [--agents 1 20] [--rounds 40]``.

``--idle N``: instead, where an *idle* planner's CPU goes. A fleet of N simulated UAVs
(``bench_fleet``'s city, time scale 1, no edits) flies; once every UAV is en route
(``--en-route-s`` after the last first path) each planner process is sampled over
``--window-s``: CPU per thread (``/proc/PID/task/*/schedstat``: the Python main thread, the
other Python threads, Zenoh's threads by name) and its wake-ups (context switches), and a spy
session counts the messages on the fleet's keys by kind (UAV ids and Zenoh ids folded), so the
messages a planner hears per second can be read off. Run it with ``PYTHONPATH`` set to another
checkout (from a directory outside the repo) to measure that code with the same harness.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import zenoh
from shapely.geometry import LineString, box
from zenoh import ext

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import BusSettings, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.operator.launch.launcher import free_port
from fleet.operator.launch.supervisor import Supervisor
from fleet.operator.scenarios.fleet_scenario import wire_zone
from fleet.services.map_client import MapClient, MapServiceError, MapServiceUnreachable
from planner_core import Zone

ORIGIN = (11.5755, 48.1374)
FRAME = LocalFrame.at(ORIGIN)


class Paths:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.latest: dict[str, tuple[float, wire.Path]] = {}
        self.arrivals: list[tuple[float, wire.Path]] = []

    def on_sample(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        p = wire.Path.model_validate_json(sample.payload.to_bytes())
        with self.lock:
            self.latest[p.uav_id] = (now, p)
            self.arrivals.append((now, p))


def city(seed: int) -> list[Zone]:
    rnd = random.Random(seed)
    zones = []
    for i in range(40):
        x, y = rnd.uniform(0, 2900), rnd.uniform(0, 2900)
        zones.append(Zone.rect(f"B{i}", x, y, x + rnd.uniform(40, 120), y + rnd.uniform(40, 120)))
    return zones


def missions(fleet: str, uavs: list[str], zones: list[Zone], seed: int) -> list[wire.Mission]:
    rnd = random.Random(seed + 1)
    blocked = [z.shape.buffer(15) for z in zones]

    def free_point() -> tuple[float, float]:
        while True:
            p = (rnd.uniform(0, 3000), rnd.uniform(0, 3000))
            if not any(b.contains(box(*p, *p)) for b in blocked):
                return p

    out = []
    for uid in uavs:
        start = free_point()
        targets = [free_point() for _ in range(6)]
        out.append(wire.Mission(
            fleet=fleet, uav_id=uid, mission_id=f"m-{uid}", start=FRAME.to_wgs84(*start),
            final=FRAME.to_wgs84(*start), ordering="best", altitude_m=60, speed_m_s=12,
            targets=[wire.MissionTarget(id=f"T{k}", position=FRAME.to_wgs84(*t))
                     for k, t in enumerate(targets)], issued_at=datetime.now(UTC)))
    return out


def local_lines(path: wire.Path) -> list[LineString]:
    return [LineString([FRAME.to_local(*p) for p in leg.waypoints]) for leg in path.legs]


def wait(pred, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.002)
    return False


def run_phase(session: zenoh.Session, sup: Supervisor, endpoint: str, fleet: str, n: int,
              rounds: int, full: bool, zones: list[Zone], seed: int) -> dict[str, float]:
    tag = "full" if full else "rep"
    uavs = [f"{tag}{k}" for k in range(n)]
    paths = Paths()
    sub = session.declare_subscriber(f"{keys.fleet_prefix(fleet)}/uav/*/path", paths.on_sample)
    pubs = []
    for m in missions(fleet, uavs, zones, seed):
        pub = ext.declare_advanced_publisher(
            session, keys.uav(fleet, m.uav_id, "mission"), cache=ext.CacheConfig(max_samples=1),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=1.0, sporadic_heartbeat=None),
            publisher_detection=True)
        pub.put(wire.to_json_bytes(m))
        pubs.append(pub)
    for uid in uavs:
        sup.start(f"planner-{uid}", sup.python_module(
            "agents.planner", "--uav", uid, "--connect", endpoint, "--fleet", fleet,
            "--settle-s", "0", *(["--full-replan"] if full else [])))
    if not wait(lambda: len(paths.latest) == n, 120):
        raise RuntimeError(f"only {sorted(paths.latest)} of {n} agents planned; see the logs "
                           f"in {sup.log_dir}")
    client = MapClient(session, fleet)
    rnd = random.Random(seed + 7)
    lat_ms: list[float] = []
    added: list[str] = []
    for r in range(rounds):
        if added and r % 3 == 2:
            zid = added.pop(0)
            with paths.lock:
                before = {u: p.path_revision for u, (_, p) in paths.latest.items()}
            reply = client.remove(zid)
            t_acc = time.monotonic()
            wait(lambda b=before: any(p.path_revision != b[u] for u, (_, p) in
                                      paths.latest.items()), 0.5)
            continue
        uid = rnd.choice(uavs)
        with paths.lock:
            _, path = paths.latest[uid]
        lines = local_lines(path)
        leg = max(range(len(lines)), key=lambda k: lines[k].length)
        c = lines[leg].interpolate(0.5, normalized=True)
        zone = Zone.rect(f"E{r}", c.x - 20, c.y - 20, c.x + 20, c.y + 20)
        with paths.lock:
            cut = {u for u, (_, p) in paths.latest.items()
                   if any(ln.intersects(zone.shape) for ln in local_lines(p))}
            before = {u: paths.latest[u][1].path_revision for u in cut}
        try:
            reply = client.add(wire_zone(zone, FRAME))
        except (MapServiceUnreachable, MapServiceError):
            continue
        t_acc = time.monotonic()
        if not reply.accepted:
            continue
        added.append(zone.id)

        def all_repaired(cut: set[str] = cut, before: dict[str, int] = before,
                         rev: int = reply.revision) -> bool:
            with paths.lock:
                return all(paths.latest[u][1].map_revision >= rev and
                           paths.latest[u][1].path_revision != before[u] for u in cut)

        if wait(all_repaired, 10):
            with paths.lock:
                for u in cut:
                    lat_ms.append((paths.latest[u][0] - t_acc) * 1e3)
        time.sleep(0.05)
    sub.undeclare()
    for pub in pubs:
        pub.undeclare()
    for uid in uavs:
        child = sup.children[f"planner-{uid}"]
        child.restart = False
        if child.proc is not None:
            child.proc.terminate()
            child.proc.wait(timeout=10)
    lat_ms.sort()
    return {"agents": n, "mode": "full re-plan" if full else "repair", "samples": len(lat_ms),
            "p50_ms": statistics.median(lat_ms) if lat_ms else float("nan"),
            "p99_ms": lat_ms[min(len(lat_ms) - 1, int(0.99 * len(lat_ms)))] if lat_ms
            else float("nan")}


def _threads(pid: int) -> dict[int, tuple[str, int, int]]:
    """tid -> (name, ns on CPU, context switches) of every thread of ``pid``."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            ns = int((task / "schedstat").read_text().split()[0])
            status = (task / "status").read_text().splitlines()
        except OSError:
            continue
        switches = sum(int(line.split()[1]) for line in status
                       if line.startswith(("voluntary_ctxt_switches",
                                           "nonvoluntary_ctxt_switches")))
        out[int(task.name)] = (name, ns, switches)
    return out


def _thread_kind(pid: int, tid: int, name: str) -> str:
    if tid == pid:
        return "python-main"
    base = name.rstrip("0123456789").rstrip("-")
    return f"zenoh-{base}" if base in ("rx", "tx", "app", "net", "acc") else f"other-{base}"


def _fold_key(key: str) -> str:
    """A key with its UAV id and Zenoh ids folded: ``fleet/f/uav/*/telemetry``,
    ``.../@adv/pub/*`` (heartbeats and other advanced-publisher traffic)."""
    parts = key.split("/")
    if len(parts) > 3 and parts[2] == "uav":
        parts[3] = "*"
    if "@adv" in parts:
        parts = [*parts[:parts.index("@adv") + 2], "*"]
    return "/".join(parts)


def idle(n: int, window_s: float, en_route_s: float, out_dir: Path,
         secure: bool = True) -> dict[str, Any]:
    from benchmarks.bench_fleet import scenario
    from fleet.operator.launch.launcher import FleetRun
    from fleet.operator.scenarios.fleet_scenario import parse_fleet_scenario
    from fleet.operator.scenarios.scenario import _pairs

    sc = parse_fleet_scenario(json.loads(json.dumps(scenario(n)), object_pairs_hook=_pairs))
    run = FleetRun(sc, out_dir / f"idle{n}", time_scale=1.0, fleet=f"idle{n}", secure=secure)
    stop = threading.Event()
    counts: dict[str, int] = {}
    lock = threading.Lock()
    state: dict[str, object] = {}
    result: dict[str, Any] = {"uavs": n, "window_s": window_s, "secure": secure,
                                 "load_before": os.getloadavg()}

    def count(sample: zenoh.Sample, kind: str = "") -> None:
        if state.get("counting"):
            key = kind + _fold_key(str(sample.key_expr))
            with lock:
                counts[key] = counts.get(key, 0) + 1

    def tick(r: FleetRun) -> None:
        now = time.monotonic()
        if "subs" not in state and r.session is not None:
            prefix = keys.fleet_prefix(r.fleet)
            # on a secured bus the launcher's ACL lets it hear only some keys: count the
            # messages in an insecure run (--security insecure), they are the same
            state["subs"] = [*(r.session.declare_subscriber(k, count)
                               for k in (f"{prefix}/**", f"{prefix}/**/@adv/**")),
                             r.session.liveliness().declare_subscriber(
                                 f"{prefix}/**", lambda s: count(s, "liveliness "))]
        if "en_route" not in state:
            if r.views and all(v.paths for v in r.views.values()):
                state["en_route"] = now + en_route_s
            return
        if "t0" not in state and now >= float(state["en_route"]):  # type: ignore[arg-type]
            found = {k: v for k, v in r.sup.pids().items() if k.startswith("planner-")}
            state.update({"t0": now, "pids": found, "counting": True,
                          "before": {k: _threads(p) for k, p in found.items()}})
            return
        if "t0" in state and now >= float(state["t0"]) + window_s:  # type: ignore[arg-type]
            el = now - float(state["t0"])  # type: ignore[arg-type]
            state["counting"] = False
            per: dict[str, dict[str, float]] = {}
            wakes: dict[str, dict[str, float]] = {}
            pids = state["pids"]
            before = state["before"]
            assert isinstance(pids, dict) and isinstance(before, dict)
            detail = []
            for name, pid in pids.items():
                try:
                    after = _threads(pid)
                except OSError:
                    continue
                for tid, (tname, ns, sw) in after.items():
                    if name == min(pids):
                        b = before[name].get(tid, (tname, 0, 0))
                        detail.append((tid, _thread_kind(pid, tid, tname),
                                       round(100 * (ns - b[1]) / 1e9 / el, 3),
                                       round((sw - b[2]) / el, 1)))
                    kind = _thread_kind(pid, tid, tname)
                    b = before[name].get(tid, (tname, 0, 0))
                    per.setdefault(kind, {}).setdefault(name, 0.0)
                    per[kind][name] += 100 * (ns - b[1]) / 1e9 / el
                    wakes.setdefault(kind, {}).setdefault(name, 0.0)
                    wakes[kind][name] += (sw - b[2]) / el
            planners = len(pids)
            result["cpu_pct_per_planner"] = {
                k: round(sum(v.values()) / planners, 3) for k, v in sorted(per.items())}
            result["cpu_pct_per_planner_total"] = round(
                sum(sum(v.values()) for v in per.values()) / planners, 3)
            result["wakeups_per_s_per_planner"] = {
                k: round(sum(v.values()) / planners, 1) for k, v in sorted(wakes.items())}
            with lock:
                result["messages_per_s"] = {k: round(c / el, 2) for k, c in
                                            sorted(counts.items())}
            result["threads_of_one_planner"] = detail  # (tid, kind, cpu %, wake-ups / s)
            result["load_after"] = os.getloadavg()
            for sub in state["subs"]:  # type: ignore[attr-defined]
                sub.undeclare()
            stop.set()

    run.run(stop, 600, tick)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--idle", type=int, default=None, metavar="N",
                    help="measure N idle-flying UAVs' planners per thread (see above)")
    ap.add_argument("--window-s", type=float, default=30.0)
    ap.add_argument("--en-route-s", type=float, default=10.0)
    ap.add_argument("--security", choices=["secure", "insecure"], default="secure",
                    help="--idle: the fleet's bus (insecure: the spy hears every key)")
    ap.add_argument("--agents", type=int, nargs="+", default=[1, 20])
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--out", default="out/bench/planner_agent.json")
    args = ap.parse_args()
    if args.idle is not None:
        with TemporaryDirectory() as tmp:
            print(json.dumps(idle(args.idle, args.window_s, args.en_route_s, Path(tmp),
                                  args.security == "secure")), flush=True)
        return
    results = []
    with TemporaryDirectory() as tmp:
        sup = Supervisor(Path(args.out).parent / "planner_agent_run")
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        sup.start("router", sup.python_module("fleet.cli.main", "router", "--listen", endpoint))
        time.sleep(1.0)
        try:
            for n in args.agents:
                fleet = f"bench{n}"
                sup.start(f"map-{n}", sup.python_module(
                    "fleet.cli.main", "map-service", "--db", f"{tmp}/map{n}.db", "--origin",
                    f"{ORIGIN[0]},{ORIGIN[1]}", "--connect", endpoint, "--fleet", fleet))
                with open_session(BusSettings(connect=(endpoint,), fleet=fleet)) as session:
                    client = MapClient(session, fleet)
                    assert wait(client.answers, 30)
                    zones = city(n)
                    client.batch([wire.AddOp(zone=wire_zone(z, FRAME)) for z in zones])
                    for full in (False, True):
                        res = run_phase(session, sup, endpoint, fleet, n, args.rounds, full,
                                        zones, seed=n)
                        results.append(res)
                        print(json.dumps(res), flush=True)
        finally:
            sup.stop_all()
    print("\n| agents | mode | samples | p50 ms | p99 ms |\n|---|---|---|---|---|")
    for r in results:
        print(f"| {r['agents']} | {r['mode']} | {r['samples']} | {r['p50_ms']:.1f} | "
              f"{r['p99_ms']:.1f} |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))



if __name__ == "__main__":
    main()
