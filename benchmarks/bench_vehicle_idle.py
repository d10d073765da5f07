"""One idle-flying vehicle process: CPU (% of one core), per driver and code.

A real router and map service (empty map), one ``python -m sim_agents.vehicle`` process at a
time, flying one long straight path (published by this bench, no planner) at time scale 1; once
it is en route, its CPU (``/proc/<pid>/stat`` user + system, all threads) is measured over
``--window-s`` seconds, with the telemetry samples it published in that window. ``--state
holding`` (session 10): a zone is added across the route 300 m ahead first, and the CPU is
measured once the vehicle stands at its hold point before it (what most vehicles of a 50-UAV
bench_fleet run do after the edits: hold, inside or before a zone, waiting for a repair).
Runs alternate over ``--runs``: for each round, every (code, driver) pair in ``--cases``,
where a code is ``new`` (this tree) or a directory put first on ``PYTHONPATH`` (e.g. a ``git
archive`` of the baseline, run with the same interpreter).

Run: ``python -m benchmarks.bench_vehicle_idle --baseline /tmp/base [--runs 2]
[--window-s 30] [--state holding]`` (under ``flock /work/briefs/bench.lock`` on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import zenoh

from benchmarks.bench_fleet import proc_sample
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import BusSettings, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.operator.launch.launcher import free_port
from fleet.services.map_client import MapClient

ORIGIN = (11.5755, 48.1374)
FRAME = LocalFrame.at(ORIGIN)
LENGTH_M = 4000.0  # 12 m/s: 5.5 min of straight flight


def _wait(pred, timeout_s: float) -> bool:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _listens(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
    except OSError:
        return False
    return True


def mission_and_path(fleet: str, uav: str) -> tuple[wire.Mission, wire.Path]:
    a, b = FRAME.to_wgs84(0.0, 0.0), FRAME.to_wgs84(LENGTH_M, 0.0)
    target = wire.MissionTarget(id="T1", position=b, task=wire.Task(type="pass"))
    m = wire.Mission(fleet=fleet, uav_id=uav, mission_id="m1", start=a, final=b, ordered=True,
                     ordering="fixed", altitude_m=10.0, speed_m_s=12.0, targets=[target],
                     issued_at=wire.utc_now())
    p = wire.Path(fleet=fleet, uav_id=uav, mission_id="m1", mission_revision=m.revision,
                  path_revision=1, map_revision=0, altitude_m=10.0, speed_m_s=12.0,
                  legs=[wire.PathLeg(from_target=None, to_target="T1", waypoints=[a, b],
                                     length_m=LENGTH_M)],
                  targets=[target], length_m=LENGTH_M, final_reachable=False,
                  repair=wire.RepairInfo(full_plan=True, compute_ms=0.0),
                  planned_at=wire.utc_now())
    return m, p


def zone_ahead(zone_id: str, east_m: float, side_m: float = 40.0) -> wire.Zone:
    """A square zone across the bench's route (the x axis), centred ``east_m`` along it."""
    h = side_m / 2
    ring = [list(FRAME.to_wgs84(e, n)) for e, n in
            ((east_m - h, -h), (east_m + h, -h), (east_m + h, h), (east_m - h, h))]
    ring.append(ring[0])
    return wire.Zone.model_validate({"id": zone_id, "name": zone_id, "geometry": {
        "type": "Polygon", "coordinates": [ring]}})


def one_run(session: zenoh.Session, endpoint: str, fleet: str, uav: str, driver: str,
            code: str, window_s: float, log_dir: Path, state: str = "en-route"
            ) -> dict[str, object]:
    env = dict(os.environ)
    if code != "new":
        env["PYTHONPATH"] = code
    lon, lat = FRAME.to_wgs84(0.0, 0.0)
    argv = [sys.executable, "-m", "sim_agents.vehicle", "--uav", uav, "--driver", driver,
            "--start", f"{lon},{lat}", "--connect", endpoint, "--fleet", fleet,
            "--log-level", "WARNING"]
    samples: list[tuple[float, wire.Telemetry]] = []
    lock = threading.Lock()

    def on_telemetry(sample: zenoh.Sample) -> None:
        t = wire.Telemetry.model_validate_json(sample.payload.to_bytes())
        with lock:
            samples.append((time.monotonic(), t))

    sub = session.declare_subscriber(keys.uav(fleet, uav, "telemetry"), on_telemetry)
    with (log_dir / f"{uav}.log").open("wb") as log:
        proc = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT,
                                cwd=code if code != "new" else None)
        try:
            if not _wait(lambda: bool(samples), 40):
                raise RuntimeError(f"{uav}: no telemetry (see {log_dir / f'{uav}.log'})")
            m, p = mission_and_path(fleet, uav)
            session.put(keys.uav(fleet, uav, "mission"), wire.to_json_bytes(m))
            time.sleep(0.5)
            session.put(keys.uav(fleet, uav, "path"), wire.to_json_bytes(p))

            def en_route() -> bool:
                with lock:
                    return bool(samples) and samples[-1][1].state is wire.VehicleState.EN_ROUTE \
                        and samples[-1][1].alt_m > 9.0
            if not _wait(en_route, 60):
                raise RuntimeError(f"{uav}: never en route")
            if state == "holding":
                with lock:
                    x = FRAME.to_local(*samples[-1][1].position)[0]
                if not MapClient(session, fleet).add(zone_ahead(f"Z-{uav}", x + 300.0)).accepted:
                    raise RuntimeError(f"{uav}: the zone ahead was not accepted")

                def holding() -> bool:
                    with lock:
                        return samples[-1][1].state is wire.VehicleState.HOLDING
                if not _wait(holding, 60):
                    raise RuntimeError(f"{uav}: never holding")
            time.sleep(3.0)  # settled at cruise (or standing)
            cpu0, _mem = proc_sample(proc.pid)
            t0 = time.monotonic()
            time.sleep(window_s)
            cpu1, mem = proc_sample(proc.pid)
            t1 = time.monotonic()
            with lock:
                n = sum(1 for at, _t in samples if t0 <= at <= t1)
                state = samples[-1][1].state.value
            return {"driver": driver, "code": "new" if code == "new" else "baseline",
                    "measured": state,
                    "cpu_pct": round(100.0 * (cpu1 - cpu0) / (t1 - t0), 3),
                    "telemetry_hz": round(n / (t1 - t0), 2), "rss_mb": round(mem["rss_mb"], 1),
                    "state": state, "window_s": round(t1 - t0, 1)}
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
            sub.undeclare()  # type: ignore[no-untyped-call]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--baseline", default=None, help="a tree of the baseline code")
    ap.add_argument("--cases", nargs="+", default=None,
                    help="CODE:DRIVER pairs (CODE new or baseline); default: node on "
                         "baseline (if given: a tree that still has the sim node, e.g. "
                         "lead9), kinematic on new (this tree has no other driver)")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--window-s", type=float, default=30.0)
    ap.add_argument("--state", choices=["en-route", "holding"], default="en-route",
                    help="measure it flying (default) or standing at a hold before a zone")
    ap.add_argument("--out", default="out/bench/vehicle_idle.json")
    args = ap.parse_args()
    cases = [tuple(c.split(":", 1)) for c in args.cases] if args.cases else (
        ([("baseline", "node")] if args.baseline else []) + [("new", "kinematic")])
    results: list[dict[str, object]] = []
    with TemporaryDirectory() as tmp:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        fleet = "benchidle"
        router = subprocess.Popen([sys.executable, "-m", "fleet.cli.main", "router",
                                   "--listen", endpoint], stdout=subprocess.DEVNULL)
        mapsvc = None
        try:
            port = int(endpoint.rsplit(":", 1)[1])
            if not _wait(lambda: _listens(port), 60):  # a loaded machine starts it slowly
                raise RuntimeError("the router does not listen")
            mapsvc = subprocess.Popen([sys.executable, "-m", "fleet.cli.main", "map-service",
                                       "--db", f"{tmp}/map.db", "--origin",
                                       f"{ORIGIN[0]},{ORIGIN[1]}", "--connect", endpoint,
                                       "--fleet", fleet], stdout=subprocess.DEVNULL)
            with open_session(BusSettings(connect=(endpoint,), fleet=fleet)) as session:
                if not _wait(MapClient(session, fleet).answers, 30):
                    raise RuntimeError("no map service")
                k = 0
                for r in range(args.runs):
                    for code, driver in cases:
                        k += 1
                        tree = args.baseline if code == "baseline" else "new"
                        load0 = os.getloadavg()[0]
                        res = one_run(session, endpoint, fleet, f"v{k}", driver, tree,
                                      args.window_s, Path(tmp), args.state)
                        res.update(run=r + 1, load_start=round(load0, 2),
                                   load_end=round(os.getloadavg()[0], 2))
                        results.append(res)
                        print(json.dumps(res), flush=True)
        finally:
            for proc in (mapsvc, router):
                if proc is not None:
                    proc.terminate()
                    proc.wait(10)
    print("\n| run | code | driver | load start / end | CPU | telemetry | RSS |\n"
          "|---|---|---|---|---|---|---|")
    for x in results:
        print(f"| {x['run']} | {x['code']} | {x['driver']} | {x['load_start']} / "
              f"{x['load_end']} | {x['cpu_pct']} % | {x['telemetry_hz']} Hz | "
              f"{x['rss_mb']} MB |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))
    assert all(math.isfinite(float(str(x["cpu_pct"]))) for x in results)


if __name__ == "__main__":
    main()
