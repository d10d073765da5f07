"""Planner-agent benchmark: operator edit accepted → repaired path on the bus, p50/p99.

Runs a real router, a real map service and N planner agents (processes), each with a 6-target
mission in a 3 km square of 40 buildings. Each round adds a 40 m square across the middle of a
leg of one agent's current path (then removes it two rounds later), and measures, for every
agent whose path the edit cuts (or, on removal, that re-plans), the time from the edit's
accepted reply to the new path's arrival. Done for agents that repair (the default) and, in the
same run, for agents started with ``--full-replan`` (the baseline).

Run: ``python -m benchmarks.bench_planner_agent [--agents 1 20] [--rounds 40]``.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from tempfile import TemporaryDirectory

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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--agents", type=int, nargs="+", default=[1, 20])
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument("--out", default="out/bench/planner_agent.json")
    args = ap.parse_args()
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
