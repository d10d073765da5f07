"""The planner agent tracks the map lease too: its status says ``map_lease`` "fresh" while it
hears the map service's heartbeats of the map it applied, "expired" (with the reason) when
they stop — here the map service is frozen with SIGSTOP, the loopback twin of a cut link — and
"fresh" again once they resume. It keeps answering throughout (the valid twin of the expiry
is the fresh lease before and after)."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import zenoh

from fleet.contract import keys
from fleet.contract import messages as wire
from tests.conftest import MapServiceRunner, Processes, Router, wait_until
from tests.fleet_fixtures import start_planner

UAV = "pl1"


def _status(session: zenoh.Session, fleet: str) -> wire.PlannerStatus | None:
    for reply in session.get(keys.uav(fleet, UAV, "planner_status"), timeout=2.0):
        if reply.ok is not None:
            return wire.PlannerStatus.model_validate_json(reply.ok.payload.to_bytes())
    return None


def _lease_is(session: zenoh.Session, fleet: str, wanted: str) -> bool:
    st = _status(session, fleet)
    return st is not None and st.map_lease == wanted


def test_the_planner_reports_its_map_lease_fresh_expired_and_fresh_again(
        session: zenoh.Session, fleet_name: str, map_service: MapServiceRunner,
        processes: Processes, router: Router, tmp_path: Path) -> None:
    start_planner(processes, router, fleet_name, UAV, tmp_path / "planner.log")
    wait_until(lambda: _lease_is(session, fleet_name, "fresh"), 30, "a fresh lease", 0.2)
    fresh = _status(session, fleet_name)
    assert fresh is not None and fresh.map_lease_reason == ""
    assert map_service.proc is not None
    os.kill(map_service.proc.pid, signal.SIGSTOP)
    try:
        wait_until(lambda: _lease_is(session, fleet_name, "expired"), 10, "an expired lease",
                   0.2)
        expired = _status(session, fleet_name)
        assert expired is not None and "no map heartbeat" in expired.map_lease_reason
    finally:
        os.kill(map_service.proc.pid, signal.SIGCONT)
    wait_until(lambda: _lease_is(session, fleet_name, "fresh"), 10, "fresh again", 0.2)
