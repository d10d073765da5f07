"""Driver conformance with the fake driver: the MAVSDK agent's control logic
(``fleet.vehicle.agent``) in process, flying ``fleet.vehicle.fake.FakeDriver`` behind
the ``VehicleDriver`` interface, on a real router with a real map service and planner agent.

The faults a real autopilot gives rarely and at random are switched on here: upload rejected,
upload timeout, too few mission slots (windows), link loss and reconnect (mission intact, or
lost: resync from the vehicle's current index), position stream failure. Each negative case
has its valid twin (``test_the_fake_flies_the_mission``: no fault, none of the fault's
reactions). The ``check_*`` functions are the shared assertions; tests/test_mavsdk_vehicle_e2e.py
runs them on the MAVSDK driver against the emulator where the emulator can produce the case
(link loss and resync, windows).
"""

from __future__ import annotations

import asyncio
import math
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from shapely.geometry import Point

import fleet.vehicle.agent as node_module
from fleet.contract import messages as wire
from fleet.contract.bus import open_session
from fleet.services.map_client import MapClient
from fleet.vehicle.agent import Options, VehicleAgent
from fleet.vehicle.driver import CMD_NAV_TAKEOFF, VehicleDriver
from fleet.vehicle.fake import FakeDriver, Faults
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, square_zone, wait_until
from tests.fleet_fixtures import (
    UavBus,
    local,
    mission,
    start_planner,
    uav_bus_fixture,
    zone_polygon,
)

UAV = "f1"
#: start, three targets, final (local metres)
STOPS = [(0.0, 0.0), (60.0, 40.0), (120.0, 0.0), (180.0, 40.0), (240.0, 0.0)]
TIME_SCALE = 3.0

uav_bus = uav_bus_fixture(UAV)


# --- the shared assertions (also run on the MAVSDK driver with the emulator) -------------
def check_flown_in_order(bus: UavBus, targets: list[str]) -> None:
    """Every target reached once, in order, and the mission completed."""
    assert [p.target_id for p in bus.events("target_reached")] == targets
    assert len(bus.events("mission_complete")) == 1


def check_resync(events: Callable[[str], list[dict[str, Any]]], intact: bool) -> None:
    """The link came back: the agent compared the autopilot's mission once; if it was not
    what it had uploaded, it uploaded the path again from where the vehicle is (a join
    vertex past the start, no takeoff), else it uploaded nothing."""
    resyncs = events("resync")
    assert [r["mission_intact"] for r in resyncs] == [intact]
    repairs = [r for r in events("repair") if r.get("after_resync")]
    if intact:
        assert repairs == []
    else:
        assert repairs and repairs[0]["join_vertex"] >= 1


def check_windows(events: Callable[[str], list[dict[str, Any]]], max_items: int) -> None:
    """A route longer than the autopilot takes went up in windows, each one it took."""
    assert len(events("window")) >= 1
    ups = events("upload")
    assert ups and all(u["items"] <= max_items for u in ups)


# --- the agent in process -----------------------------------------------------------------
class InProcessAgent:
    """The MAVSDK agent's node on its own asyncio loop (a thread), its driver given."""

    def __init__(self, router: Router, fleet: str, driver: VehicleDriver,
                 monkeypatch: pytest.MonkeyPatch) -> None:
        self.driver = driver
        self.lines: list[tuple[float, dict[str, Any]]] = []
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self.exit_code: int | None = None
        self.planner: subprocess.Popen[bytes] | None = None
        self.error: BaseException | None = None
        monkeypatch.setattr(node_module, "emit", self._record)
        self._thread = threading.Thread(target=self._main, args=(router, fleet), daemon=True)
        self._thread.start()
        assert self._ready.wait(30), "the agent did not get ready"

    def _record(self, event: str, **fields: Any) -> None:
        with self._lock:
            self.lines.append((time.monotonic(), {"event": event, **fields}))

    def _main(self, router: Router, fleet: str) -> None:
        try:
            with open_session(router.settings(fleet)) as session:
                asyncio.run(self._serve(session, fleet))
        except BaseException as error:  # reported by the test, not lost in the thread
            self.error = error
            self._ready.set()

    async def _serve(self, session: Any, fleet: str) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self.node = VehicleAgent(session, fleet, UAV, Options(), link=self.driver)
        self.exit_code = await self.node.serve(self._stop, ready=self._ready.set)

    def of(self, event: str) -> list[dict[str, Any]]:
        with self._lock:
            return [line for _t, line in self.lines if line["event"] == event]

    def wait(self, event: str, timeout_s: float, count: int = 1) -> dict[str, Any]:
        def enough() -> bool:
            assert self.error is None, f"the agent failed: {self.error!r}"
            return len(self.of(event)) >= count
        wait_until(enough, timeout_s, f"{count} {event!r} event(s)")
        return self.of(event)[count - 1]

    def all_lines(self) -> list[dict[str, Any]]:
        with self._lock:
            return [line for _t, line in self.lines]

    def call(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` (a fault switch) on the agent's loop, between two of its steps."""
        assert self._loop is not None
        done = threading.Event()

        def run() -> None:
            fn()
            done.set()
        self._loop.call_soon_threadsafe(run)
        assert done.wait(10)

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(20)
        assert not self._thread.is_alive(), "the agent did not stop"


def resync_view(lines: Callable[[], list[dict[str, Any]]]
                ) -> Callable[[str], list[dict[str, Any]]]:
    """An agent's events by name, with ``after_resync`` on the repairs that followed a
    resync (``lines``: every event so far, in order)."""
    def events(name: str) -> list[dict[str, Any]]:
        out, resynced = [], False
        for line in lines():
            if line["event"] == "resync":
                resynced = True
            if line["event"] == name:
                out.append({**line, "after_resync": resynced} if name == "repair" else line)
        return out
    return events


@pytest.fixture
def fly(uav_bus: UavBus, map_service: MapServiceRunner, processes: Processes, router: Router,
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch
        ) -> Iterator[Callable[[Faults], tuple[InProcessAgent, FakeDriver]]]:
    agents: list[InProcessAgent] = []

    def start(faults: Faults, time_scale: float = TIME_SCALE
              ) -> tuple[InProcessAgent, FakeDriver]:
        planner = start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
        driver = FakeDriver(FRAME.to_wgs84(*STOPS[0]), faults=faults, time_scale=time_scale)
        agent = InProcessAgent(router, uav_bus.fleet, driver, monkeypatch)
        agent.planner = planner
        agents.append(agent)
        agent.wait("connected", 10)
        uav_bus.send_mission(mission(uav_bus.fleet, UAV, STOPS, hover_s=0.0, altitude_m=10.0,
                                     speed_m_s=12.0).model_copy(update={"margin_m": 5.0}))
        return agent, driver

    try:
        yield start
    finally:
        for agent in agents:
            agent.stop()


def reached(bus: UavBus, target: str) -> bool:
    t = bus.last_telemetry()
    return t is not None and target in t.targets_done


def landed_at_the_end(bus: UavBus, agent: InProcessAgent) -> None:
    agent.wait("complete", 90)
    wait_until(lambda: (t := bus.last_telemetry()) is not None
               and t.state is wire.VehicleState.LANDED, 10, "landed telemetry")
    end = bus.last_telemetry()
    assert end is not None and Point(local(end.position)).distance(Point(STOPS[-1])) < 3.0
    assert agent.node.machine.refusals == [] and agent.of("error") == []


def test_the_fake_flies_the_mission(uav_bus: UavBus, fly: Any) -> None:
    """The valid twin of every fault below: one upload with the takeoff, no retry, no
    window, no resync, no stream restart."""
    agent, driver = fly(Faults())
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    ups = agent.of("upload")
    assert len(ups) == 1 and ups[0]["first_vertex"] == 0
    assert driver.calls[0][0] == "upload_mission"
    for event in ("retry", "window", "resync", "stream", "link"):
        assert agent.of(event) == [], event
    phases = [(p["old"], p["new"]) for p in agent.of("phase")]
    assert phases[:2] == [("idle", "taking_off"), ("taking_off", "flying")]
    assert phases[-1] == ("landing", "landed")


def test_a_route_longer_than_the_autopilot_takes_goes_up_in_windows(
        uav_bus: UavBus, fly: Any) -> None:
    agent, driver = fly(Faults(max_items=5))
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    check_windows(agent.of, 5)
    rejected = [d for name, d in driver.calls if name == "upload_mission"]
    assert len(rejected) > len(agent.of("upload"))  # the first, too long, was refused


@pytest.mark.parametrize(("faults", "kind", "says"), [
    (Faults(reject_uploads=2), "UploadRejected", "DENIED"),
    (Faults(upload_timeouts=1, upload_timeout_s=0.3), "LinkError", "no answer"),
], ids=["rejected", "timeout"])
def test_a_failed_upload_is_reported_and_retried(uav_bus: UavBus, fly: Any, faults: Faults,
                                                 kind: str, says: str) -> None:
    failures = faults.reject_uploads + faults.upload_timeouts
    agent, driver = fly(faults)
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    retries = agent.of("retry")
    assert len(retries) == failures and all(r["kind"] == kind and says in r["reason"]
                                            for r in retries)
    ups = [d for name, d in driver.calls if name == "upload_mission"]
    assert len(ups) == failures + len(agent.of("upload"))
    takeoffs = agent.of("takeoff")
    assert len(takeoffs) == 1  # one takeoff, once the upload went through


@pytest.mark.parametrize("mission_lost", [False, True], ids=["intact", "lost"])
def test_link_loss_then_reconnect_resyncs_from_the_current_index(
        uav_bus: UavBus, fly: Any, mission_lost: bool) -> None:
    """The link drops after T1 (the stream stops, commands fail; the vehicle flies on); when
    it is back the agent resyncs: an intact mission is flown on as it is, a lost one is
    uploaded again from where the vehicle is (intact is the valid twin of lost)."""
    agent, driver = fly(Faults())
    wait_until(lambda: reached(uav_bus, "T1"), 90, "T1 reached")
    agent.call(driver.lose_link)
    wait_until(lambda: any(not e["connected"] for e in agent.of("link")), 10, "link lost")
    frozen = driver.state.position_at
    time.sleep(0.5)
    assert driver.state.position_at == frozen  # the stream stopped
    agent.call(lambda: driver.restore_link(mission_lost=mission_lost))
    agent.wait("resync", 20)
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    check_resync(resync_view(agent.all_lines), intact=not mission_lost)
    if mission_lost:  # uploaded again without a takeoff: it is in the air
        assert all(item.command != CMD_NAV_TAKEOFF for item in driver.items)
    assert len(agent.of("takeoff")) == 1


def test_a_failed_position_stream_is_reported_and_the_flight_goes_on(
        uav_bus: UavBus, fly: Any) -> None:
    agent, driver = fly(Faults())
    wait_until(lambda: reached(uav_bus, "T1"), 90, "T1 reached")
    agent.call(driver.fail_stream)
    stream = agent.wait("stream", 20)
    assert stream["name"] == "position" and stream["restarts"] >= 1
    agent.call(driver.restore_stream)
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])


def test_a_zone_that_came_during_a_link_loss_is_held_before_once_the_link_is_back(
        uav_bus: UavBus, fly: Any, map_client: MapClient) -> None:
    """Link loss -> hold: with no planner to repair, a zone added across the route while the
    autopilot was not heard is held before as soon as the link is back (the valid twin: the
    reconnect with no new zone flies on, ``test_link_loss_then_reconnect...[intact]``)."""
    agent, driver = fly(Faults(), time_scale=1.0)
    agent.wait("started", 90)
    assert agent.planner is not None
    agent.planner.send_signal(signal.SIGKILL)  # no repair comes: the agent's rule must hold
    agent.planner.wait(10)
    agent.call(driver.lose_link)
    wait_until(lambda: any(not e["connected"] for e in agent.of("link")), 10, "link lost")
    revision = agent.node._map_revision
    zone = square_zone("Z1", east_m=150.0, north_m=20.0, side_m=16.0)  # across T2 -> T3
    assert map_client.add(zone).accepted
    wait_until(lambda: agent.node._map_revision > revision, 20, "the zone heard")
    assert agent.of("hold") == []  # nothing commanded while the link is down
    agent.call(driver.restore_link)
    hold = agent.wait("hold", 20)
    assert "Z1" in hold["reason"]
    wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
               and t.state is wire.VehicleState.HOLDING
               and math.hypot(t.velocity_m_s[0], t.velocity_m_s[1]) < 0.5, 30,
               "holding, stopped")
    poly = zone_polygon(zone)
    assert not poly.contains(Point(driver.xy))
    assert agent.node.machine.refusals == []
