"""Fixtures for tests on the real bus: a Zenoh router and map services as real processes.

Every process is started on an ephemeral loopback port with multicast scouting off, tracked by
PID and killed at teardown even when the test fails. Waits poll with deadlines; no fixed sleeps.
Each test gets its own fleet name, so tests sharing the router never see each other's keys.
"""

from __future__ import annotations

import importlib
import itertools
import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from fleet.contract.bus import BusSettings, open_session
from fleet.contract.geodesy import LocalFrame
from fleet.contract.messages import Zone
from fleet.services.map_client import MapClient, MapServiceUnreachable

REPO = Path(__file__).resolve().parent.parent
_FLEET_IDS = itertools.count()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def _cli_importable() -> bool:
    from fleet.cli import main

    try:
        for name in main.SUBCOMMAND_MODULES:
            importlib.import_module(name)
    except ImportError:
        return False
    return True


_STANDALONE = {
    "router": "fleet.operator.commands.router_cmd",
    "map-service": "fleet.operator.commands.mapservice_cmd",
    "zones": "fleet.operator.commands.zones_cmd",
}


def fleet_argv(*args: str) -> list[str]:
    """argv running ``fleet ARGS`` with this interpreter (the real CLI entry point; if a
    sibling subcommand module is not importable yet, the command's own module, same parser)."""
    if _cli_importable() or args[0] not in _STANDALONE:
        return [sys.executable, "-m", "fleet.cli.main", *args]
    return [sys.executable, "-m", _STANDALONE[args[0]], *args]


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str,
               poll_s: float = 0.02) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@dataclass
class Processes:
    """Processes started by one test or fixture; all killed (by PID) at teardown."""

    started: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def start(self, argv: list[str], log_path: Path | None = None) -> subprocess.Popen[bytes]:
        stderr = open(log_path, "wb") if log_path else subprocess.DEVNULL  # noqa: SIM115
        env = {**os.environ, "PYTHONPATH": str(REPO), "RUST_LOG": "error"}
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=stderr, env=env,
                                cwd=REPO)
        if log_path:
            stderr.close()  # type: ignore[union-attr]
        self.started.append(proc)
        return proc

    def kill_all(self) -> None:
        for proc in self.started:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
            if proc.stdout:
                proc.stdout.close()
        self.started.clear()


@pytest.fixture
def processes() -> Iterator[Processes]:
    procs = Processes()
    try:
        yield procs
    finally:
        procs.kill_all()


@dataclass(frozen=True)
class Router:
    endpoint: str
    proc: subprocess.Popen[bytes]

    def settings(self, fleet: str = "default") -> BusSettings:
        return BusSettings(mode="client", connect=(self.endpoint,), fleet=fleet)

    def bus_flags(self, fleet: str) -> list[str]:
        return ["--connect", self.endpoint, "--fleet", fleet]


def port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


@pytest.fixture(scope="session")
def router() -> Iterator[Router]:
    procs = Processes()
    try:
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        proc = procs.start(fleet_argv("router", "--listen", endpoint))
        wait_until(lambda: port_open(port) or proc.poll() is not None, 20, "the router")
        assert proc.poll() is None, "fleet router exited"
        yield Router(endpoint, proc)
    finally:
        procs.kill_all()


@pytest.fixture(scope="session")
def session(router: Router) -> Iterator[zenoh.Session]:
    with open_session(router.settings()) as opened:
        yield opened


@pytest.fixture
def fleet_name(request: pytest.FixtureRequest) -> str:
    return f"t{next(_FLEET_IDS)}-{os.getpid()}-{request.node.name[:40]}".replace("[", "-") \
        .replace("]", "").replace("/", "-")


ORIGIN = (11.0, 48.0)
AREA_RADIUS_M = 20_000.0


@dataclass
class MapServiceRunner:
    """Starts (and restarts) ``fleet map-service`` for one fleet on one database."""

    router: Router
    fleet: str
    db_path: Path
    processes: Processes
    log_dir: Path
    extra_args: tuple[str, ...] = ()
    proc: subprocess.Popen[bytes] | None = None
    starts: int = 0

    def argv(self) -> list[str]:
        return fleet_argv(
            "map-service", "--db", str(self.db_path), "--origin",
            f"{ORIGIN[0]},{ORIGIN[1]}", "--area-radius-m", str(AREA_RADIUS_M),
            *self.router.bus_flags(self.fleet), *self.extra_args,
        )

    def start(self, client: MapClient) -> subprocess.Popen[bytes]:
        self.starts += 1
        log = self.log_dir / f"map-service-{self.starts}.log"
        self.proc = self.processes.start(self.argv(), log)
        proc = self.proc

        def answering() -> bool:
            assert proc.poll() is None, f"map service exited: {log.read_text()[-2000:]}"
            try:
                client.status()
            except MapServiceUnreachable:
                return False
            return True

        wait_until(answering, 20, "the map service to answer")
        return proc

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.kill()  # SIGKILL, by PID
        self.proc.wait(timeout=10)


@pytest.fixture
def map_client(session: zenoh.Session, fleet_name: str) -> MapClient:
    return MapClient(session, fleet_name, timeout_s=5.0)


@pytest.fixture
def map_service(router: Router, fleet_name: str, tmp_path: Path, processes: Processes,
                map_client: MapClient) -> MapServiceRunner:
    runner = MapServiceRunner(router, fleet_name, tmp_path / "zones.db", processes, tmp_path)
    runner.start(map_client)
    return runner


# --- zone builders (east/north metres about ORIGIN) --------------------------------------

FRAME = LocalFrame.at(ORIGIN)


def circle_zone(zone_id: str, east_m: float = 0.0, north_m: float = 0.0,
                radius_m: float = 100.0, **fields: object) -> Zone:
    lon, lat = FRAME.to_wgs84(east_m, north_m)
    return Zone.model_validate({"id": zone_id, "name": zone_id, "geometry": {
        "type": "Circle", "center": [lon, lat], "radius_m": radius_m}, **fields})


def square_zone(zone_id: str, east_m: float = 0.0, north_m: float = 0.0,
                side_m: float = 200.0, **fields: object) -> Zone:
    half = side_m / 2
    corners = [(east_m - half, north_m - half), (east_m + half, north_m - half),
               (east_m + half, north_m + half), (east_m - half, north_m + half)]
    ring = [list(FRAME.to_wgs84(e, n)) for e, n in corners]
    ring.append(ring[0])
    return Zone.model_validate({"id": zone_id, "name": zone_id, "geometry": {
        "type": "Polygon", "coordinates": [ring]}, **fields})
