"""The map-service side of ``fleet up --uavs N``'s start-up, alone (issue 17).

A secured router and a map service (processes, fresh credentials, as ``fleet up``) hold the
``bench_fleet`` scenario's zones (2 N, added as one batch, as the launcher does). Then 2 N
sessions (planner.uX and vehicle.uX credentials, in ``--procs`` worker processes) each do what
an agent does first: ask the status until it answers (``MapClient.wait_for_area``), then follow
the map (``MapSubscriber``: the advanced subscriber's history, then the snapshot) until it
holds the zones. Each batch of ``--batch`` UAVs starts ``--batch-gap-s`` after the last.

Reported: per session, the time to the area and to the map, the status and snapshot queries
sent and how each ended (answered, a timeout, or no reply at all); the router's and the map
service's CPU seconds and, per thread, the busiest ones.

Run: ``python -m benchmarks.bench_map_burst [--uavs 100] [--procs 10]``; prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

CLK = os.sysconf("SC_CLK_TCK")


def _threads(pid: int) -> dict[str, float]:
    """Thread name → CPU seconds (summed over threads of one name)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / CLK
    return out


def _top(before: dict[str, float], after: dict[str, float], k: int = 6) -> dict[str, float]:
    d = {n: round(after[n] - before.get(n, 0.0), 2) for n in after}
    return dict(sorted(d.items(), key=lambda kv: -kv[1])[:k])


def worker(args: argparse.Namespace) -> None:
    """One process: the given principals' sessions, each in its own thread."""
    import threading

    from fleet.contract.bus import BusSettings, open_session
    from fleet.services import map_client
    from fleet.services.map_client import MapClient, MapSubscriber

    counts: dict[str, dict[str, int]] = {}
    lock = threading.Lock()
    original = MapClient._query

    def counted(self: MapClient, key: str, payload: bytes | None = None) -> bytes:
        kind = key.rsplit("/", 1)[1]
        outcome = "ok"
        try:
            return original(self, key, payload)
        except map_client.MapServiceError as error:
            outcome = "timeout" if "Timeout" in str(error) else "error"
            raise
        except map_client.MapServiceUnreachable:
            outcome = "no_reply"
            raise
        finally:
            with lock:
                c = counts.setdefault(kind, {})
                c[outcome] = c.get(outcome, 0) + 1

    MapClient._query = counted  # type: ignore[method-assign]
    rows: list[dict[str, Any]] = []
    t_start = float(args.t0)

    def one(principal: str, config: str) -> None:
        settings = BusSettings(connect=(args.endpoint,), fleet=args.fleet,
                               config_path=Path(config))
        stop = threading.Event()
        t_open = time.time()
        with open_session(settings) as session:
            t_session = time.time()
            timeout_s = 2.0 if principal.startswith("vehicle") else 5.0
            area = MapClient(session, args.fleet, timeout_s).wait_for_area(stop)
            t_area = time.time()
            assert area is not None
            with MapSubscriber(session, args.fleet) as sub:
                ok = sub.wait_for_revision(1, args.deadline_s)
                t_map = time.time()
                resyncs = sub.resync_count
        with lock:
            rows.append({"who": principal, "open_s": t_open - t_start,
                         "session_s": t_session - t_start, "area_s": t_area - t_start,
                         "map_s": t_map - t_start if ok else None, "resyncs": resyncs})

    threads = []
    for principal, config in zip(args.principals[::2], args.principals[1::2], strict=True):
        th = threading.Thread(target=one, args=(principal, config))
        th.start()
        threads.append(th)
    for th in threads:
        th.join()
    print(json.dumps({"rows": rows, "counts": counts}))


def run(args: argparse.Namespace) -> dict[str, Any]:
    from benchmarks.bench_fleet import scenario
    from fleet.contract import messages as wire
    from fleet.contract.bus import open_session
    from fleet.contract.geodesy import LocalFrame
    from fleet.operator.scenarios.fleet_scenario import parse_fleet_scenario, wire_zone
    from fleet.security.launch import fleet_bus
    from fleet.services.map_client import MapClient

    n = args.uavs
    sc = parse_fleet_scenario(scenario(n))
    fleet = sc.name
    ids = [f"u{i}" for i in range(n)]
    py = [sys.executable, "-m", "fleet.cli.main"]
    env = {**os.environ, "RUST_LOG": "error"}
    procs: list[subprocess.Popen[bytes]] = []
    with tempfile.TemporaryDirectory(prefix="map-burst-") as tmp:
        run_dir = Path(tmp)
        bus = fleet_bus(run_dir, fleet, ids, secure=True)
        try:
            router = subprocess.Popen([*py, "router", *bus.router_args()], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(router)
            deadline = time.monotonic() + 30
            while True:
                try:
                    socket.create_connection((bus.host, bus.port), timeout=0.2).close()
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.05)
            lon, lat = sc.origin
            mapsvc = subprocess.Popen(
                [*py, "map-service", "--db", str(run_dir / "map.db"), "--origin",
                 f"{lon},{lat}", "--area-radius-m", str(sc.area_radius_m),
                 *bus.args("map-service")], env=env, stdout=subprocess.DEVNULL,
                stderr=open(run_dir / "map-service.log", "wb"))  # noqa: SIM115
            procs.append(mapsvc)
            frame = LocalFrame.at(sc.origin)
            with open_session(bus.settings("launcher")) as s:
                client = MapClient(s, fleet, operator="launcher")
                deadline = time.monotonic() + 30
                while not client.answers():
                    if time.monotonic() > deadline:
                        raise RuntimeError("the map service did not answer")
                    time.sleep(0.1)
                reply = client.batch([wire.AddOp(zone=wire_zone(z, frame)) for z in sc.zones])
                assert reply.accepted, reply
                snapshot_bytes = len(client._query(f"fleet/{fleet}/map/snapshot"))
            cpu0 = {p.pid: _threads(p.pid) for p in (router, mapsvc)}
            t0 = time.time()
            workers = []
            per_proc = max(1, -(-args.batch // max(1, args.procs // max(1, -(-n // args.batch)))))
            uav_batches = [ids[i:i + args.batch] for i in range(0, n, args.batch)]
            for b, batch in enumerate(uav_batches):
                if b:
                    time.sleep(args.batch_gap_s)
                for i in range(0, len(batch), per_proc):
                    chunk = batch[i:i + per_proc]
                    principals = [x for u in chunk for role in ("planner", "vehicle")
                                  for x in (f"{role}.{u}", str(bus.configs[f"{role}.{u}"]))]
                    workers.append(subprocess.Popen(
                        [sys.executable, "-m", "benchmarks.bench_map_burst", "--worker",
                         "--endpoint", bus.endpoint, "--fleet", fleet, "--t0", str(t0),
                         "--deadline-s", str(args.deadline_s), "--principals", *principals],
                        env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL))
            rows: list[dict[str, Any]] = []
            counts: dict[str, dict[str, int]] = {}
            for w in workers:
                out, _ = w.communicate(timeout=args.deadline_s + 120)
                doc = json.loads(out.decode().strip().splitlines()[-1])
                rows += doc["rows"]
                for kind, c in doc["counts"].items():
                    for k, v in c.items():
                        counts.setdefault(kind, {})[k] = counts.setdefault(kind, {}).get(k, 0) + v
            cpu1 = {p.pid: _threads(p.pid) for p in (router, mapsvc)}
        finally:
            for p in procs:
                p.kill()
                p.wait()
    area = sorted(r["area_s"] for r in rows)
    got = sorted(r["map_s"] for r in rows if r["map_s"] is not None)
    return {
        "uavs": n, "sessions": len(rows), "zones": len(sc.zones),
        "snapshot_bytes": snapshot_bytes, "batch": args.batch, "batch_gap_s": args.batch_gap_s,
        "area_s": {"p50": round(statistics.median(area), 2), "max": round(area[-1], 2)},
        "map_s": {"n": len(got), "p50": round(statistics.median(got), 2) if got else None,
                  "max": round(got[-1], 2) if got else None},
        "all_ready_s": round(max(area[-1], got[-1]), 2) if len(got) == len(rows) else None,
        "queries": counts, "resyncs": sum(r["resyncs"] for r in rows),
        "router_cpu_s": round(sum(cpu1[router.pid].values()) - sum(cpu0[router.pid].values()), 2),
        "router_threads": _top(cpu0[router.pid], cpu1[router.pid]),
        "map_service_cpu_s": round(sum(cpu1[mapsvc.pid].values())
                                   - sum(cpu0[mapsvc.pid].values()), 2),
        "map_service_threads": _top(cpu0[mapsvc.pid], cpu1[mapsvc.pid]),
        "load_avg": os.getloadavg(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=100)
    ap.add_argument("--procs", type=int, default=10, help="worker processes in all")
    ap.add_argument("--batch", type=int, default=20, help="UAVs per start batch (fleet up: 20)")
    ap.add_argument("--batch-gap-s", type=float, default=5.0)
    ap.add_argument("--deadline-s", type=float, default=120.0)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--fleet", help=argparse.SUPPRESS)
    ap.add_argument("--t0", help=argparse.SUPPRESS)
    ap.add_argument("--principals", nargs="*", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
    else:
        print(json.dumps(run(args), indent=1))


if __name__ == "__main__":
    main()
