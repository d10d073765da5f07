"""Hold first (``VehicleAgent._hold_first``, issue 11): a zone added across the leg being
flown holds the vehicle at once, at the hold rule's point just before the zone (a reposition
there), not where it is; on its way there the telemetry says ``en-route``, ``holding`` (with
its ``hold_reason``) once it stands. A second zone across the rest of the way moves the hold
point back before it; the valid twin: a zone off the way changes nothing. In process,
``FakeDriver`` on a long straight path, a real router and map service, no planner (no repair
comes); exact on the agent's track log.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import zenoh
from shapely.geometry import Point

from fleet.contract import messages as wire
from fleet.services.map_client import MapClient
from fleet.vehicle import agent as agent_module
from fleet.vehicle.rules import HOLD_BUFFER_M
from tests.conftest import MapServiceRunner, Router, square_zone, wait_until
from tests.fleet_fixtures import (
    UavBus,
    never_enters,
    read_track,
    uav_bus_fixture,
    zone_polygon,
)
from tests.test_vehicle_driver import UAV
from tests.test_vehicle_idle import flying_straight

uav_bus = uav_bus_fixture(UAV)


def test_hold_first_holds_just_before_the_zone_and_a_nearer_zone_moves_it_back(
        session: zenoh.Session, uav_bus: UavBus, map_service: MapServiceRunner,
        map_client: MapClient, router: Router, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    driver, agent = flying_straight(session, uav_bus, router, tmp_path, monkeypatch)
    try:
        far = square_zone("Z1", east_m=driver.xy[0] + 400.0, north_m=0.0, side_m=40.0)
        far_poly = zone_polygon(far)
        assert map_client.add(far).accepted
        hold = agent.wait("hold", 10)  # at once: the hold point is ~380 m ahead
        assert "Z1" in hold["reason"] and "hold first" in hold["reason"]
        assert driver.mode == "HOLD" and driver.hold_xy is not None
        assert Point(driver.hold_xy).distance(far_poly) == pytest.approx(HOLD_BUFFER_M, abs=1e-3)
        # on its way to the hold point it is en route (a holding with a speed would be a lie)
        n = len(uav_bus.snapshot("telemetry"))
        wait_until(lambda: len(uav_bus.snapshot("telemetry")) > n, 5, "a sample after it")
        on_way = uav_bus.last_telemetry()
        assert on_way is not None and on_way.state is wire.VehicleState.EN_ROUTE
        assert on_way.velocity_m_s[0] > 0.5 and on_way.hold_reason == ""
        # the valid twin: a zone off the way (300 m north) moves nothing
        revision = agent.node._map_revision
        aside = square_zone("Z3", east_m=driver.xy[0] + 150.0, north_m=300.0, side_m=40.0)
        assert map_client.add(aside).accepted
        wait_until(lambda: agent.node._map_revision > revision, 10, "Z3 heard")
        wait_until(lambda: agent.node._zones_checked == agent.node._zones_version, 5,
                   "Z3 checked")
        assert len(agent.of("hold")) == 1
        assert Point(driver.hold_xy).distance(far_poly) == pytest.approx(HOLD_BUFFER_M, abs=1e-3)
        # a zone across the rest of the way: the hold point moves back before it
        near = square_zone("Z2", east_m=driver.xy[0] + 150.0, north_m=0.0, side_m=40.0)
        near_poly = zone_polygon(near)
        assert driver.hold_xy[0] > near_poly.bounds[2]  # it was beyond Z2
        assert map_client.add(near).accepted
        wait_until(lambda: len(agent.of("hold")) == 2, 10, "the second hold")
        assert "Z2" in agent.of("hold")[1]["reason"]
        assert Point(driver.hold_xy).distance(near_poly) == pytest.approx(HOLD_BUFFER_M,
                                                                         abs=1e-3)
        wait_until(lambda: driver.velocity == (0.0, 0.0, 0.0), 30, "standing")
        wait_until(lambda: (t := uav_bus.last_telemetry()) is not None
                   and t.state is wire.VehicleState.HOLDING, 5, "holding")
        held = uav_bus.last_telemetry()
        assert held is not None and "Z2" in held.hold_reason
        assert Point(driver.xy).distance(near_poly) == pytest.approx(HOLD_BUFFER_M, abs=1e-3)
    finally:
        agent.stop()
    track = [(float(p["xy"][0]), float(p["xy"][1]))  # type: ignore[index]
             for p in read_track(tmp_path / "track.jsonl")]
    never_enters(track, near_poly)
    never_enters(track, far_poly)


def test_telemetry_is_published_at_its_rate_on_a_deadline() -> None:
    """review9 k9: the telemetry loop sleeps to its next deadline (``next_due``), not a full
    period after each sample's work (which published ~1.4 % below the rate). On a simulated
    clock (review9 k10: no wall-clock count in a test): with 40 ms of work per sample at
    10 Hz, 1.2 s give 12 samples on their deadlines; a period after the work would give 9;
    the twin: a loop late by more than a period starts again from now, no burst."""
    period, work = 0.1, 0.04
    due, now, sent = 0.0, 0.0, []
    while due < 1.2 - 1e-9:
        now = max(now, due)  # the loop sleeps until its deadline
        sent.append(now)
        now += work  # one sample's work
        due = agent_module.next_due(due, period, now)
    assert sent == pytest.approx([0.1 * k for k in range(12)])
    assert agent_module.next_due(10.0, 0.2, 10.1) == pytest.approx(10.2)
    assert agent_module.next_due(10.0, 0.2, 10.5) == pytest.approx(10.7)  # late: from now
