"""Helpers for end-to-end tests with real planner and vehicle processes (see conftest.py).

:class:`UavBus` is the test's side of one UAV's topics: it publishes the mission (an advanced
publisher with a cache, as a coordinator does) and records every path, telemetry sample and
progress event with its arrival time (monotonic).
"""

from __future__ import annotations

import json
import select
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

import pytest
import shapely
import zenoh
from shapely.geometry import LineString, Point, Polygon

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import declare_topic_publisher
from tests.conftest import FRAME, Processes, Router

T = TypeVar("T")


@dataclass(frozen=True)
class Stamped:
    at: float  # time.monotonic() on arrival
    message: wire.WireModel
    wall: float = 0.0  # time.time() on arrival


class UavBus:
    def __init__(self, session: zenoh.Session, fleet: str, uav: str) -> None:
        self.session, self.fleet, self.uav = session, fleet, uav
        self._lock = threading.Lock()
        self.paths: list[Stamped] = []
        self.telemetry: list[Stamped] = []
        self.progress: list[Stamped] = []
        # as the coordinator does
        self.mission_pub = declare_topic_publisher(session, keys.MISSION, fleet, uav)
        self._subs = [
            session.declare_subscriber(keys.uav(fleet, uav, topic), self._recorder(store, cls))
            for topic, store, cls in (("path", self.paths, wire.Path),
                                      ("telemetry", self.telemetry, wire.Telemetry),
                                      ("progress", self.progress, wire.Progress))]

    def _recorder(self, store: list[Stamped], cls: type[wire.WireModel]):  # type: ignore[no-untyped-def]
        def record(sample: zenoh.Sample) -> None:
            message = cls.model_validate_json(sample.payload.to_bytes())
            with self._lock:
                store.append(Stamped(time.monotonic(), message, time.time()))
        return record

    def send_mission(self, mission: wire.Mission) -> None:
        self.mission_pub.put(wire.to_json_bytes(mission))

    def snapshot(self, what: str) -> list[Stamped]:
        with self._lock:
            return list(getattr(self, what))

    def last_telemetry(self) -> wire.Telemetry | None:
        with self._lock:
            if not self.telemetry:
                return None
            t = self.telemetry[-1].message
        assert isinstance(t, wire.Telemetry)
        return t

    def events(self, name: str | None = None) -> list[wire.Progress]:
        out = [s.message for s in self.snapshot("progress")]
        return [p for p in out if isinstance(p, wire.Progress)
                and (name is None or p.event == name)]

    def en_route_past(self, east_m: float) -> bool:
        """The latest telemetry is en route, east of ``east_m`` (local metres)."""
        t = self.last_telemetry()
        return (t is not None and t.state is wire.VehicleState.EN_ROUTE
                and local(t.position)[0] >= east_m)

    def status(self) -> wire.Telemetry | None:
        for reply in self.session.get(keys.uav(self.fleet, self.uav, "vehicle_status"),
                                      timeout=2.0):
            if reply.ok is not None:
                return wire.Telemetry.model_validate_json(reply.ok.payload.to_bytes())
        return None

    def close(self) -> None:
        for declared in (*self._subs, self.mission_pub):
            declared.undeclare()  # type: ignore[no-untyped-call]


def mission(fleet: str, uav: str, stops: list[tuple[float, float]], *,
            hover_s: float = 3.0, mission_id: str = "m1", speed_m_s: float = 15.0,
            altitude_m: float = 40.0) -> wire.Mission:
    """A mission through ``stops`` (local metres: start, targets..., final), in order."""
    ll = [FRAME.to_wgs84(*p) for p in stops]
    return wire.Mission(
        fleet=fleet, uav_id=uav, mission_id=mission_id, start=ll[0], final=ll[-1],
        ordered=True, ordering="fixed", altitude_m=altitude_m, speed_m_s=speed_m_s,
        targets=[wire.MissionTarget(id=f"T{i}", position=p,
                                    task=wire.Task(type="hover", duration_s=hover_s))
                 for i, p in enumerate(ll[1:-1], 1)],
        issued_at=wire.utc_now())


def start_planner(processes: Processes, router: Router, fleet: str, uav: str,
                  log: Path) -> subprocess.Popen[bytes]:
    return processes.start([sys.executable, "-m", "agents.planner", "--uav", uav,
                            *router.bus_flags(fleet), "--log-level", "INFO"], log)


def vehicle_argv(router: Router, fleet: str, uav: str, *extra: str) -> list[str]:
    """A sim vehicle's command line (the one agent flying the kinematic driver)."""
    return [sys.executable, "-m", "sim_agents.vehicle", "--uav", uav, *router.bus_flags(fleet),
            "--log-level", "INFO", *extra]


def read_until(proc: subprocess.Popen[bytes], stream: IO[bytes], timeout_s: float,
               found: Callable[[bytes], T | None]) -> T | None:
    """Read ``stream`` (the process's stdout or stderr) until ``found(what was read so far)``
    is not None, and return that; None when ``timeout_s`` passes or the stream ends first."""
    deadline = time.monotonic() + timeout_s
    buf = b""
    while time.monotonic() < deadline:
        ready, _, _ = select.select([stream], [], [], 0.1)
        if ready:
            chunk = stream.read1(4096)  # type: ignore[attr-defined]
            if not chunk:
                break
            buf += chunk
            got = found(buf)
            if got is not None:
                return got
        elif proc.poll() is not None:
            break
    return None


def first_line(buf: bytes) -> bytes | None:
    """The first line of ``buf``, once it is complete (a ``found`` for :func:`read_until`)."""
    return buf.split(b"\n", 1)[0] if b"\n" in buf else None


def start_vehicle_at(processes: Processes, router: Router, fleet: str, uav: str,
                     start_xy: tuple[float, float], log: Path, *extra: str,
                     ready_s: float = 20.0) -> subprocess.Popen[bytes]:
    """A sim vehicle for ``uav`` on its pad ``start_xy`` (local metres), with ``extra`` flags;
    returned once its ready line is read."""
    lon, lat = FRAME.to_wgs84(*start_xy)
    proc = processes.start(vehicle_argv(router, fleet, uav, "--start", f"{lon},{lat}", *extra),
                           log)
    wait_ready_line(proc, ready_s)
    return proc


def ready_line(buf: bytes) -> bytes | None:
    """The first complete stdout line that is the ready event (the kinematic entry prints
    its agent's events, ``connected`` first)."""
    for line in buf.split(b"\n")[:-1]:
        if b'"event": "ready"' in line or b'"event":"ready"' in line:
            return line
    return None


def wait_ready_line(proc: subprocess.Popen[bytes], timeout_s: float) -> dict[str, object]:
    """The vehicle's first ready line on stdout, parsed; then its stdout is drained (its agent
    goes on printing events: read, so it never blocks on a full pipe)."""
    assert proc.stdout is not None
    line = read_until(proc, proc.stdout, timeout_s, ready_line)
    if line is None:
        raise AssertionError(f"no ready line within {timeout_s} s (exit {proc.poll()})")
    ready = json.loads(line)
    assert ready["event"] == "ready"
    out = proc.stdout
    threading.Thread(target=lambda: [None for _ in iter(out.readline, b"")],
                     daemon=True).start()
    return dict(ready)


def local(lon_lat: tuple[float, float]) -> tuple[float, float]:
    return FRAME.to_local(*lon_lat)


def zone_polygon(zone: wire.Zone) -> Polygon:
    assert isinstance(zone.geometry, wire.PolygonGeometry)
    return Polygon(FRAME.ring_to_local([(p[0], p[1]) for p in zone.geometry.coordinates[0]]))


def enters(geometry: LineString, poly: Polygon) -> bool:
    return bool(shapely.relate_pattern(geometry, poly, "T********"))


#: Paths the planner routes *along* a zone edge come back from the WGS84 round trip within
#: ~1e-9 m of it, and points interpolated on them sit ~1e-15 m on either side: "never enters"
#: is checked exactly against the zone shrunk by this (the vehicle's own ``CORE_TOL_M``).
NUMERIC_TOL_M = 1e-6


def never_enters(track: list[tuple[float, float]], poly: Polygon) -> None:
    """Assert exactly that the polyline ``track`` meets no interior point of ``poly`` deeper
    than ``NUMERIC_TOL_M`` (and that no vertex of it is deeper)."""
    core = poly.buffer(-NUMERIC_TOL_M, join_style="mitre")
    assert not enters(LineString(track), core), "the track enters the zone"
    depth = max((poly.exterior.distance(Point(p)) for p in track if poly.contains(Point(p))),
                default=0.0)
    assert depth < NUMERIC_TOL_M, f"a track point is {depth} m inside the zone"


def read_track(path: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def uav_bus_fixture(uav: str) -> Any:
    """A pytest fixture ``uav_bus``: a :class:`UavBus` of ``uav`` on the test's session, closed
    afterwards (``uav_bus = uav_bus_fixture(UAV)`` in a test module)."""

    @pytest.fixture
    def uav_bus(session: zenoh.Session, fleet_name: str) -> Iterator[UavBus]:
        bus = UavBus(session, fleet_name, uav)
        try:
            yield bus
        finally:
            bus.close()

    return uav_bus
