"""Map service benchmark on loopback: real router, real map service process, real SQLite.

Measures
1. edit round trip, sequential: request → acknowledged (``ack``), and request → change applied
   by a :class:`MapSubscriber` in this process (``change``); p50 / p99;
2. sustained edits per second: ``--clients`` closed-loop clients (own sessions), single adds;
   and zones per second with batches of 100;
3. snapshot latency (first query after a change, then repeated: the service caches the
   serialised snapshot per revision), the client's parse time, and the size for 1,000 zones.

Run: ``python -m benchmarks.bench_mapservice [--edits 1000] [--json]``. Numbers go in
docs/benchmarks.md (written by hand, not asserted by tests).
"""

from __future__ import annotations

import argparse
import json
import operator
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

from fleet.contract.bus import BusSettings, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.contract.messages import AddOp, EditOp, MapChange, RemoveOp, Zone
from fleet.services.map_client import MapClient, MapState, MapSubscriber

ORIGIN = (11.0, 48.0)
FRAME = LocalFrame.at(ORIGIN)
FLEET = "bench"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _wait(predicate: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.02)


@contextmanager
def running_stack(db_dir: Path) -> Iterator[str]:
    """A router and a map service as processes; yields the router endpoint."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    fleet_cli = [sys.executable, "-m", "fleet.cli.main"]
    env = {**os.environ, "RUST_LOG": "error"}
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(subprocess.Popen([*fleet_cli, "router", "--listen", endpoint], env=env,
                                      stdout=subprocess.DEVNULL))
        port = int(endpoint.rsplit(":", 1)[1])
        _wait(lambda: _port_open(port), 20, "the router")
        procs.append(subprocess.Popen(
            [*fleet_cli, "map-service", "--db", str(db_dir / "bench.db"), "--origin",
             f"{ORIGIN[0]},{ORIGIN[1]}", "--area-radius-m", "50000", "--connect", endpoint,
             "--fleet", FLEET, "--max-request-bytes", str(4 * 1024 * 1024)],
            env=env, stdout=subprocess.DEVNULL))
        yield endpoint
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def circle(zone_id: str, index: int) -> Zone:
    lon, lat = FRAME.to_wgs84(40.0 * (index % 500) - 10_000, 40.0 * (index // 500) - 10_000)
    return Zone.model_validate({"id": zone_id, "geometry": {
        "type": "Circle", "center": [lon, lat], "radius_m": 15.0}})


def polygon(zone_id: str, index: int, vertices: int = 12) -> Zone:
    import math

    east0, north0 = 40.0 * (index % 500) - 10_000, 40.0 * (index // 500) + 5_000
    ring = [list(FRAME.to_wgs84(east0 + 15 * math.cos(2 * math.pi * k / vertices),
                                north0 + 15 * math.sin(2 * math.pi * k / vertices)))
            for k in range(vertices)]
    return Zone.model_validate({"id": zone_id, "geometry": {
        "type": "Polygon", "coordinates": [[*ring, ring[0]]]}})


def _percentiles_ms(samples_s: list[float]) -> dict[str, float]:
    ordered = sorted(samples_s)

    def pick(quantile: float) -> float:
        return ordered[min(len(ordered) - 1, int(quantile * len(ordered)))] * 1000

    return {"p50_ms": round(pick(0.50), 3), "p99_ms": round(pick(0.99), 3),
            "max_ms": round(ordered[-1] * 1000, 3), "mean_ms":
            round(statistics.fmean(ordered) * 1000, 3), "n": len(ordered)}


def bench_round_trip(client: MapClient, edits: int) -> dict[str, Any]:
    received: dict[int, float] = {}
    done = threading.Condition()

    def on_update(_state: MapState, change: MapChange | None) -> None:
        if change is not None:
            with done:
                received[change.revision] = time.perf_counter()
                done.notify_all()

    ack_s: list[float] = []
    change_s: list[float] = []
    both_s: list[float] = []
    with MapSubscriber(client.session, FLEET, on_update=on_update) as subscriber:
        _wait(lambda: subscriber.state.revision >= 0, 10, "the subscriber")
        for index in range(edits):
            start = time.perf_counter()
            reply = client.add(circle(f"rt-{index}", index))
            acked = time.perf_counter()
            assert reply.accepted, reply
            with done:
                done.wait_for(partial(operator.contains, received, reply.revision), timeout=10)
            ack_s.append(acked - start)
            change_s.append(received[reply.revision] - start)
            both_s.append(max(acked, received[reply.revision]) - start)
    return {"ack": _percentiles_ms(ack_s), "change_received": _percentiles_ms(change_s),
            "ack_and_change": _percentiles_ms(both_s)}


def bench_throughput(endpoint: str, clients: int, duration_s: float) -> dict[str, Any]:
    counts = [0] * clients
    stop_at = time.monotonic() + duration_s

    def run(slot: int) -> None:
        with open_session(BusSettings(connect=(endpoint,), fleet=FLEET)) as session:
            client = MapClient(session, FLEET)
            index = 0
            while time.monotonic() < stop_at:
                assert client.add(circle(f"tp-{slot}-{index}", index)).accepted
                index += 1
            counts[slot] = index

    threads = [threading.Thread(target=run, args=(slot,)) for slot in range(clients)]
    started = time.monotonic()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    elapsed = time.monotonic() - started
    return {"clients": clients, "edits": sum(counts), "seconds": round(elapsed, 2),
            "edits_per_s": round(sum(counts) / elapsed, 1)}


def bench_batches(client: MapClient, batches: int, size: int) -> dict[str, Any]:
    started = time.perf_counter()
    for batch in range(batches):
        ops: list[EditOp] = [AddOp(zone=circle(f"bt-{batch}-{i}", i)) for i in range(size)]
        assert client.batch(ops).accepted
    elapsed = time.perf_counter() - started
    return {"batch_size": size, "batches_per_s": round(batches / elapsed, 1),
            "zones_per_s": round(batches * size / elapsed, 1)}


def bench_snapshot(client: MapClient, zones: int, repeats: int) -> dict[str, Any]:
    existing = [zone.id for zone in client.snapshot().zones]  # start from an empty map
    for first in range(0, len(existing), 1000):
        chunk = existing[first:first + 1000]
        assert client.batch([RemoveOp(zone_id=zone_id) for zone_id in chunk]).accepted
    ops: list[EditOp] = [
        AddOp(zone=circle(f"snap-{i}", i) if i % 2 else polygon(f"snap-{i}", i))
        for i in range(zones)
    ]
    assert client.batch(ops).accepted
    from fleet.contract import keys
    from fleet.contract.messages import MapSnapshot

    cold_s: list[float] = []
    warm_s: list[float] = []
    parse_s: list[float] = []
    payload = b""
    for round_index in range(repeats):
        extra = circle(f"bump-{round_index}", round_index)
        assert client.add(extra).accepted
        assert client.remove(extra.id).accepted  # a change: the next snapshot is built afresh
        start = time.perf_counter()
        payload = client._query(keys.map_snapshot(FLEET))
        cold_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        payload = client._query(keys.map_snapshot(FLEET))
        warm_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        snapshot = MapSnapshot.model_validate_json(payload)
        parse_s.append(time.perf_counter() - start)
    assert len(snapshot.zones) == zones
    return {"zones": zones, "mix": "half circles, half 12-vertex polygons",
            "bytes": len(payload), "query_after_change": _percentiles_ms(cold_s),
            "query_repeated": _percentiles_ms(warm_s), "client_parse": _percentiles_ms(parse_s)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--edits", type=int, default=1000, help="sequential round trips")
    parser.add_argument("--clients", type=int, default=4, help="concurrent clients")
    parser.add_argument("--duration-s", type=float, default=5.0)
    parser.add_argument("--snapshot-zones", type=int, default=1000)
    parser.add_argument("--json", action="store_true", help="print JSON only")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-mapservice-") as tmp, \
            running_stack(Path(tmp)) as endpoint, \
            open_session(BusSettings(connect=(endpoint,), fleet=FLEET)) as session:
        client = MapClient(session, FLEET, timeout_s=10.0)
        _wait(client.answers, 20, "the map service")
        results = {
            "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                        "platform": platform.platform()},
            "round_trip": bench_round_trip(client, args.edits),
            "throughput": bench_throughput(endpoint, args.clients, args.duration_s),
            "batches": bench_batches(client, 20, 100),
            "snapshot": bench_snapshot(client, args.snapshot_zones, 20),
        }
    print(json.dumps(results, indent=None if args.json else 2))
    return 0



if __name__ == "__main__":
    sys.exit(main())
