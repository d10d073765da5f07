"""Driver conformance: the one vehicle agent (``fleet.vehicle.agent.VehicleAgent``) in
process, flying a driver behind the ``VehicleDriver`` interface, on a real router with a real
map service and planner agent. The conformance cases run for every in-process driver
(``DRIVERS``), with the same assertions:

- ``fake``: ``fleet.vehicle.fake.FakeDriver``, an autopilot with fault switches;
- ``kinematic``: ``sim_agents.vehicle.driver.KinematicDriver``, the sim's own kinematics.

Every driver: the mission flown in order (the valid twin of every fault: none of the fault's
reactions), windows when it declares fewer mission slots than the route needs, resync after a
link gap with the mission intact, a zone that came during the gap held before once the link
is back, then the repaired path joined and flown to the end without entering the zone (exact,
on the agent's track log).

A link gap on the kinematic driver is the test's, not the driver's (it has no fault
switches): ``LinkGap`` cuts the agent off from it (a frozen state stream, not connected;
every command fails with ``LinkError``) while the vehicle flies on. What the kinematic driver
cannot have is skipped for it: a mission lost over the gap (its vehicle never reboots), upload
rejections and timeouts, a failed position stream (the fake's fault switches, fake-only
cases). tests/test_mavsdk_vehicle_e2e.py runs the same ``check_*`` on the MAVSDK driver
against the emulator where the emulator can produce the case (link loss and resync, windows).
"""

from __future__ import annotations

import asyncio
import copy
import math
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from shapely.geometry import Point

import fleet.vehicle.agent as node_module
from fleet.contract import messages as wire
from fleet.contract.bus import open_session
from fleet.services.map_client import MapClient
from fleet.vehicle import waits
from fleet.vehicle.agent import Options, VehicleAgent
from fleet.vehicle.driver import CMD_NAV_TAKEOFF, LinkError, RouteItem, VehicleDriver
from fleet.vehicle.fake import FakeDriver, Faults
from sim_agents.vehicle.driver import KinematicDriver
from tests.conftest import FRAME, MapServiceRunner, Processes, Router, square_zone, wait_until
from tests.fleet_fixtures import (
    UavBus,
    local,
    mission,
    never_enters,
    read_track,
    start_planner,
    uav_bus_fixture,
    zone_polygon,
)

UAV = "f1"
#: start, three targets, final (local metres)
STOPS = [(0.0, 0.0), (60.0, 40.0), (120.0, 0.0), (180.0, 40.0), (240.0, 0.0)]
TIME_SCALE = 3.0
DRIVERS = ["fake", "kinematic"]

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


# --- the drivers ---------------------------------------------------------------------------
class LinkGap:
    """A driver behind a link the test can cut (for a driver without a link-loss switch of
    its own): while cut, the agent hears a frozen copy of the last state, not connected, no
    position samples, and every command fails with ``LinkError``; the vehicle flies on."""

    def __init__(self, inner: KinematicDriver) -> None:
        self.inner = inner
        self.on_position: Callable[[], None] | None = None
        self._frozen: Any = None
        inner.on_position = self._sample

    @property
    def state(self) -> Any:
        return self._frozen if self._frozen is not None else self.inner.state

    def __getattr__(self, name: str) -> Any:  # what the tests read: calls, items, xy
        return getattr(self.inner, name)

    def lose_link(self) -> None:
        self._frozen = copy.deepcopy(self.inner.state)
        self._frozen.connected = False

    def restore_link(self, mission_lost: bool = False) -> None:
        assert not mission_lost, "the kinematic vehicle never loses its mission"
        self._frozen = None

    def _sample(self) -> None:
        if self._frozen is None and self.on_position is not None:
            self.on_position()

    def _up(self, name: str) -> None:
        if self._frozen is not None:
            self.inner.calls.append((name, "link down"))
            raise LinkError(f"{name}: the link is down")

    async def open(self, timeout_s: float) -> float:
        return await self.inner.open(timeout_s)

    async def close(self) -> None:
        await self.inner.close()

    async def upload_mission(self, specs: Sequence[RouteItem], current: int = 0
                             ) -> tuple[float, float]:
        self._up("upload_mission")
        return await self.inner.upload_mission(specs, current)

    async def mission_matches(self, specs: Sequence[RouteItem]) -> bool:
        self._up("mission_matches")
        return await self.inner.mission_matches(specs)

    async def upload_fence(self, specs: Sequence[RouteItem]) -> int:
        self._up("upload_fence")
        return await self.inner.upload_fence(specs)

    async def wait_current(self, seq: int, total: int, timeout_s: float,
                           after: int | None = None) -> bool:
        return await waits.wait_current(self.state, seq, total, timeout_s, after)

    async def set_current(self, seq: int, total: int) -> None:
        self._up("set_current")
        await self.inner.set_current(seq, total)

    async def start_mission(self) -> None:
        self._up("start_mission")
        await self.inner.start_mission()

    async def arm(self) -> None:
        self._up("arm")
        await self.inner.arm()

    async def goto(self, lat_deg: float, lon_deg: float, abs_alt_m: float) -> None:
        self._up("goto")
        await self.inner.goto(lat_deg, lon_deg, abs_alt_m)

    async def land(self) -> None:
        self._up("land")
        await self.inner.land()


def make_driver(kind: str, faults: Faults | None, max_items: int | None,
                time_scale: float) -> Any:
    """A driver of ``kind`` at the mission's start, on the ground; ``max_items``: the mission
    slots it declares (None: any number); ``faults``: the fake's switches (fake only)."""
    home = FRAME.to_wgs84(*STOPS[0])
    if kind == "fake":
        faults = faults or Faults()
        if max_items is not None:
            faults.max_items = max_items
        return FakeDriver(home, faults=faults, time_scale=time_scale)
    assert kind == "kinematic" and faults is None, "the kinematic driver has no fault switches"
    return LinkGap(KinematicDriver(home, max_items=max_items, time_scale=time_scale))


# --- the agent in process -----------------------------------------------------------------
class InProcessAgent:
    """The MAVSDK agent's node on its own asyncio loop (a thread), its driver given."""

    def __init__(self, router: Router, fleet: str, driver: VehicleDriver,
                 monkeypatch: pytest.MonkeyPatch, track_file: Path | None = None) -> None:
        self.driver = driver
        self.track_file = track_file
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
        self.node = VehicleAgent(session, fleet, UAV, Options(track_file=self.track_file),
                                 link=self.driver)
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
        ) -> Iterator[Callable[..., tuple[InProcessAgent, Any]]]:
    agents: list[InProcessAgent] = []

    def start(kind: str = "fake", faults: Faults | None = None, max_items: int | None = None,
              time_scale: float = TIME_SCALE) -> tuple[InProcessAgent, Any]:
        planner = start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner.log")
        driver = make_driver(kind, faults, max_items, time_scale)
        agent = InProcessAgent(router, uav_bus.fleet, driver, monkeypatch,
                               tmp_path / "track.jsonl")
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


@pytest.mark.parametrize("kind", DRIVERS)
def test_the_driver_flies_the_mission(uav_bus: UavBus, fly: Any, kind: str) -> None:
    """The valid twin of every fault below: one upload with the takeoff, no retry, no
    window, no resync, no stream restart."""
    agent, driver = fly(kind)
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


@pytest.mark.parametrize("kind", DRIVERS)
def test_a_route_longer_than_the_autopilot_takes_goes_up_in_windows(
        uav_bus: UavBus, fly: Any, kind: str) -> None:
    """Every driver here declares 5 mission slots (the fake by its switch, the kinematic
    vehicle by its ``max_items``)."""
    agent, driver = fly(kind, max_items=5)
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
    agent, driver = fly("fake", faults)
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    retries = agent.of("retry")
    assert len(retries) == failures and all(r["kind"] == kind and says in r["reason"]
                                            for r in retries)
    ups = [d for name, d in driver.calls if name == "upload_mission"]
    assert len(ups) == failures + len(agent.of("upload"))
    takeoffs = agent.of("takeoff")
    assert len(takeoffs) == 1  # one takeoff, once the upload went through


@pytest.mark.parametrize(("kind", "mission_lost"), [
    ("fake", False), ("fake", True), ("kinematic", False),
], ids=["fake-intact", "fake-lost", "kinematic-intact"])
def test_link_loss_then_reconnect_resyncs_from_the_current_index(
        uav_bus: UavBus, fly: Any, kind: str, mission_lost: bool) -> None:
    """The link drops after T1 (the stream stops, commands fail; the vehicle flies on); when
    it is back the agent resyncs: an intact mission is flown on as it is, a lost one is
    uploaded again from where the vehicle is (intact is the valid twin of lost). No
    ``kinematic-lost``: the kinematic vehicle never loses its mission (it never reboots)."""
    agent, driver = fly(kind)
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
    agent, driver = fly("fake")
    wait_until(lambda: reached(uav_bus, "T1"), 90, "T1 reached")
    agent.call(driver.fail_stream)
    stream = agent.wait("stream", 20)
    assert stream["name"] == "position" and stream["restarts"] >= 1
    agent.call(driver.restore_stream)
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])


@pytest.mark.parametrize("kind", DRIVERS)
def test_a_zone_that_came_during_a_link_loss_is_held_before_then_the_repair_is_joined(
        uav_bus: UavBus, fly: Any, map_client: MapClient, processes: Processes,
        router: Router, tmp_path: Path, kind: str) -> None:
    """Link loss -> hold: with no planner to repair, a zone added across the route while the
    autopilot was not heard is held before as soon as the link is back (the valid twin: the
    reconnect with no new zone flies on, ``test_link_loss_then_reconnect...[*-intact]``);
    then, with a planner again, the repaired path is joined and flown to the end, the
    agent's exact track never inside the zone."""
    agent, driver = fly(kind, time_scale=1.0)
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
    # join the repaired path: a planner again
    start_planner(processes, router, uav_bus.fleet, UAV, tmp_path / "planner-2.log")
    agent.wait("resumed", 60)
    repair = [r for r in agent.of("repair") if r["was_holding"]]
    assert repair and repair[0]["join_vertex"] >= 0
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    track = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
             for p in read_track(tmp_path / "track.jsonl")]
    assert len(track) > 10
    never_enters(track, poly)


@pytest.mark.parametrize("passed_in_gap", [True, False], ids=["passed-in-gap", "before-gap"])
def test_a_target_passed_during_a_link_gap_is_reported_once(
        uav_bus: UavBus, fly: Any, passed_in_gap: bool) -> None:
    """The link drops before T1 and the autopilot loses its mission over the gap: when the
    link is back the agent uploads the path again from where the vehicle is, joined ahead of
    T1 and T2, which it passed meanwhile: each is reported reached once, in order (they were
    only "taken as visited" before). The valid twin: T1 reached before the gap is reported
    once too (by the progress it saw), not again on the join."""
    agent, driver = fly("fake")
    agent.wait("started", 60)
    if not passed_in_gap:
        wait_until(lambda: reached(uav_bus, "T1"), 90, "T1 reached")
    agent.call(driver.lose_link)
    wait_until(lambda: any(not e["connected"] for e in agent.of("link")), 10, "link lost")
    # the fake's items: takeoff, speed, the start, T1, T2, ...: past T2 = current item above 4
    # (then the join is ahead: far from the path's start, to the vertex ahead of the vehicle)
    wait_until(lambda: driver.current > 4, 60, "T1 and T2 passed by the autopilot")
    agent.call(lambda: driver.restore_link(mission_lost=True))
    agent.wait("resync", 20)
    landed_at_the_end(uav_bus, agent)
    check_flown_in_order(uav_bus, ["T1", "T2", "T3"])
    assert next(r["join_vertex"] for r in agent.of("repair")) > 1  # joined ahead
