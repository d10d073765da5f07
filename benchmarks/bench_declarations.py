"""Zenoh declarations per role for a fleet of N UAVs (issue 17: the fewest declarations).

Runs a real router and a real map service (processes); the roles that listen to many UAVs run
in this process on a session wrapped by :class:`Counted`, which counts every ``declare_*``
call at run time (subscribers, publishers, queryables, queriers, liveliness tokens and
subscribers, and ``zenoh.ext`` advanced publishers and subscribers, which are counted and
unwrapped): the coordinator (given an N-UAV mission, so that it publishes every mission), the
console's live feed, the launcher's recorder and one planner agent (with deconfliction: the
intent subscription). A role whose count grows with N declares something per UAV.

Run: ``python -m benchmarks.bench_declarations [--uavs 10 50 100]``.
"""

from __future__ import annotations

import argparse
import collections
import json
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import zenoh
from zenoh import ext

from agents.planner.node import PlannerNode
from benchmarks.bench_mapservice import _port_open
from fleet.console.live import LiveFeed
from fleet.console.state import ConsoleState
from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import BusSettings, json_encoding, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.operator.launch.launcher import free_port
from fleet.operator.launch.recorder import Recorder, UavView
from fleet.operator.launch.supervisor import Supervisor
from fleet.services.allocation import SearchLimits
from fleet.services.coordinator_node import CoordinatorNode
from fleet.services.map_client import MapClient

ORIGIN = (11.5755, 48.1374)
FRAME = LocalFrame.at(ORIGIN)
Counts = collections.Counter[str]


class _CountedLiveliness:
    def __init__(self, inner: Any, counts: Counts) -> None:
        self._inner, self._counts = inner, counts

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._inner, name)
        if name.startswith("declare_"):
            return _counting(attr, self._counts, f"liveliness {name[len('declare_'):]}")
        return attr


class Counted:
    """A session that counts its declarations (everything else goes to the real one)."""

    def __init__(self, inner: zenoh.Session) -> None:
        self._inner = inner
        self.counts: Counts = collections.Counter()

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._inner, name)
        if name.startswith("declare_"):
            return _counting(attr, self.counts, name[len("declare_"):])
        if name == "liveliness":
            return lambda: _CountedLiveliness(self._inner.liveliness(), self.counts)
        return attr


def _counting(fn: Callable[..., Any], counts: Counts, what: str) -> Callable[..., Any]:
    def call(*args: Any, **kwargs: Any) -> Any:
        counts[what] += 1
        return fn(*args, **kwargs)

    return call


def _patch_ext() -> None:
    """``zenoh.ext``'s declarations take the real session: count, then unwrap."""
    for name in ("declare_advanced_subscriber", "declare_advanced_publisher"):
        real = getattr(ext, name)

        def call(session: Any, *args: Any, _real: Any = real, _name: str = name,
                 **kwargs: Any) -> Any:
            if isinstance(session, Counted):
                session.counts[_name[len("declare_"):]] += 1
                session = session._inner
            return _real(session, *args, **kwargs)

        setattr(ext, name, call)


def _wait(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.05)


def _serve(node: Any) -> tuple[threading.Event, threading.Thread, threading.Event]:
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=node.serve, args=(stop, ready.set), daemon=True)
    thread.start()
    _wait(ready.is_set, 30, f"{type(node).__name__} ready")
    return stop, thread, ready


def _mission(fleet: str, n: int) -> wire.FleetMission:
    to_ll = FRAME.to_wgs84
    return wire.FleetMission(
        fleet=fleet, mission_id="decl",
        uavs=[wire.FleetUav(id=f"u{k}", start=to_ll(40.0 * k, 0.0)) for k in range(n)],
        targets=[wire.FleetTarget(id=f"t{k}", position=to_ll(40.0 * k, 300.0))
                 for k in range(n)],
        issued_at=datetime.now(UTC))


def measure(session: zenoh.Session, fleet: str, n: int) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    # the coordinator, with an N-UAV mission: every UAV gets a mission (its publisher)
    counted = Counted(session)
    node = CoordinatorNode(counted, fleet, limits=SearchLimits(time_limit_s=0.2))  # type: ignore[arg-type]
    stop, thread, _ = _serve(node)
    try:
        replies = list(session.get(keys.coordinator_submit(fleet),
                                   payload=wire.to_json_bytes(_mission(fleet, n)),
                                   encoding=json_encoding("fleet_mission"), timeout=30))
        assert replies and replies[0].ok is not None, "no reply to the mission"
        _wait(lambda: len(node._mission_pubs) == n, 60, "every mission")
        out["coordinator"] = dict(counted.counts)
    finally:
        stop.set()
        thread.join(10)
    # the console's live feed
    counted = Counted(session)
    feed = LiveFeed(counted, fleet, ConsoleState())  # type: ignore[arg-type]
    feed.start()
    time.sleep(0.5)
    out["fleet console (live feed)"] = dict(counted.counts)
    feed.close()
    # the launcher's recorder
    counted = Counted(session)
    recorder = Recorder(FRAME, {f"u{k}": UavView(f"u{k}", []) for k in range(n)})
    subs = recorder.subscribe(counted, fleet)  # type: ignore[arg-type]
    out["fleet up recorder"] = dict(counted.counts)
    for s in subs:
        s.undeclare()  # type: ignore[no-untyped-call]
    # one planner agent, deconfliction on (the intents of every UAV)
    counted = Counted(session)
    planner = PlannerNode(counted, fleet, "u0")  # type: ignore[arg-type]
    stop, thread, _ = _serve(planner)
    out["planner agent"] = dict(counted.counts)
    stop.set()
    thread.join(10)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--uavs", type=int, nargs="+", default=[10, 50, 100])
    ap.add_argument("--out", default="out/bench/declarations.json")
    args = ap.parse_args()
    _patch_ext()
    results: dict[int, dict[str, dict[str, int]]] = {}
    with TemporaryDirectory() as tmp:
        sup = Supervisor(Path(args.out).parent / "declarations_run")
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        sup.start("router", sup.python_module("fleet.cli.main", "router", "--listen", endpoint))
        _wait(lambda: _port_open(port), 30, "the router")
        try:
            for n in args.uavs:
                fleet = f"decl{n}"
                sup.start(f"map-{n}", sup.python_module(
                    "fleet.cli.main", "map-service", "--db", f"{tmp}/map{n}.db", "--origin",
                    f"{ORIGIN[0]},{ORIGIN[1]}", "--connect", endpoint, "--fleet", fleet))
                with open_session(BusSettings(connect=(endpoint,), fleet=fleet)) as session:
                    _wait(MapClient(session, fleet).answers, 30, "the map service")
                    results[n] = measure(session, fleet, n)
                print(json.dumps({n: results[n]}), flush=True)
        finally:
            sup.stop_all()
    roles = list(next(iter(results.values())))
    print("\n| role | " + " | ".join(f"N = {n}" for n in results) + " |")
    print("|---|" + "---|" * len(results))
    for role in roles:
        cells = []
        for n in results:
            c = results[n][role]
            kinds = ", ".join(f"{v} {k}" for k, v in sorted(c.items()))
            cells.append(f"{sum(c.values())} ({kinds})")
        print(f"| {role} | " + " | ".join(cells) + " |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
