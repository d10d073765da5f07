"""A UAV host cut off long enough for its targets to be re-shared, then healed.

Ground (the test's side of the veth): a router, the map service, the coordinator (lost after
2 s of silence, unreachable at most 4 s: a short test), and UAV ``g2`` (planner + sim vehicle,
clients of the ground router). UAV host (its own namespace): a router meshed to the ground
router over the veth, ``n1``'s planner and sim vehicle. ``n1`` is cut off en route to its
first target: it holds on its map lease; the coordinator sees it unreachable, then lost, and
gives its targets to ``g2``. The link heals once ``g2`` has visited one of them; ``n1`` is back
(the coordinator shares what is left again, from where each UAV is): **every target is visited
exactly once** (from both UAVs' progress and telemetry), none that ``g2`` took is flown by
``n1``, and the coordinator's allocation agrees. The twin with ``n1``'s planner on the ground
host (it answers all through the cut): ``n1`` is unreachable, never lost, nothing re-shared.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from fleet.contract import messages as wire
from fleet.contract.bus import open_session
from fleet.services.map_client import MapClient
from tests.conftest import MapServiceRunner, Processes, Router, wait_until
from tests.fleet_fixtures import local
from tests.links_fleet import (
    UAV_ROUTER,
    FleetRecorder,
    allocation,
    completed,
    fleet_mission,
    ground_router,
    start_coordinator,
    start_uav,
    start_uav_router,
    submit,
)
from tests.netns import UavHost, netns_or_skip

SCALE = 3.0
SPEED_M_S = 15.0
STARTS = {"n1": (0.0, 0.0), "g2": (0.0, 800.0)}
#: n1's targets (A) and g2's (B): the makespan split is plain
TARGETS = {"A1": (900.0, 0.0), "A2": (1500.0, 0.0), "B1": (900.0, 800.0),
           "B2": (1500.0, 800.0)}


@pytest.fixture
def uav_host(processes: Processes) -> Iterator[UavHost]:
    yield from netns_or_skip(processes, "r")


@pytest.fixture
def ground(uav_host: UavHost, processes: Processes, tmp_path: Path) -> tuple[Router, int]:
    return ground_router(uav_host, processes, tmp_path / "ground-router.log")


def _fleet(session: zenoh.Session, uav_host: UavHost, ground: tuple[Router, int], fleet: str,
           processes: Processes, tmp_path: Path, coordinator_args: list[str], *,
           planner_on_ground: bool = False) -> None:
    """Map service and coordinator on the ground, ``g2`` on the ground, ``n1``'s vehicle (and
    its planner unless ``planner_on_ground``) on the UAV host behind its own router."""
    router, veth_port = ground
    client = MapClient(session, fleet, timeout_s=5.0)
    MapServiceRunner(router, fleet, tmp_path / "zones.db", processes, tmp_path).start(client)
    flags = router.bus_flags(fleet)
    start_coordinator(processes, flags, tmp_path / "coordinator.log", *coordinator_args)
    start_uav_router(uav_host, processes, veth_port, tmp_path / "uav-router.log")
    start_uav(processes, "n1", STARTS["n1"], ["--connect", UAV_ROUTER, "--fleet", fleet],
              tmp_path, SCALE, wrap=uav_host.argv([]),
              planner_bus=([], flags) if planner_on_ground else None)
    start_uav(processes, "g2", STARTS["g2"], flags, tmp_path, SCALE)


def _n1_en_route(rec: FleetRecorder) -> bool:
    t = rec.last("n1")
    return (t is not None and t.state is wire.VehicleState.EN_ROUTE
            and local(t.position)[0] >= 100.0)


def test_a_uav_cut_off_past_its_limit_is_re_shared_and_after_the_heal_each_target_once(
        uav_host: UavHost, ground: tuple[Router, int], processes: Processes,
        tmp_path: Path) -> None:
    fleet = "reshare"
    with open_session(ground[0].settings(fleet)) as session:
        _fleet(session, uav_host, ground, fleet, processes, tmp_path,
               ["--lost-after-s", "2", "--unreachable-max-s", "4"])
        _run(session, uav_host, fleet, tmp_path)


def _run(session: zenoh.Session, uav_host: UavHost, fleet: str, tmp_path: Path) -> None:
    rec = FleetRecorder(session, fleet)
    states: set[str] = set()
    try:
        submit(session, fleet_mission(fleet, STARTS, TARGETS, speed_m_s=SPEED_M_S))
        first = allocation(session, fleet)
        assert first is not None
        assert {u.uav_id: sorted(u.targets) for u in first.uavs} == {
            "n1": ["A1", "A2"], "g2": ["B1", "B2"]}

        wait_until(lambda: _n1_en_route(rec), 60, "n1 en route to A1", 0.05)
        uav_host.partition()
        cut_at = time.monotonic()

        def n1_state(wanted: str) -> bool:
            st = allocation(session, fleet)
            now = {u.uav_id: u.state for u in st.uavs} if st is not None else {}
            states.add(now.get("n1", ""))
            return now.get("n1") == wanted

        wait_until(lambda: n1_state("lost"), 60, "n1 lost", 0.3)
        lost_after_s = time.monotonic() - cut_at
        shared = allocation(session, fleet)
        assert shared is not None
        g2 = next(u for u in shared.uavs if u.uav_id == "g2")
        assert {"A1", "A2"} <= set(g2.targets) | set(g2.done), shared  # re-shared to g2

        def g2_took_one() -> bool:
            return any(rec.visits().get(t) == {"g2"} for t in ("A1", "A2"))

        wait_until(g2_took_one, 120, "g2 visiting one of n1's targets", 0.2)
        taken = sorted(t for t in ("A1", "A2") if rec.visits().get(t) == {"g2"})
        uav_host.heal()
        wait_until(lambda: n1_state("flying") or n1_state("landed"), 60, "n1 back", 0.3)
        wait_until(lambda: completed(rec, STARTS), 150, "both missions complete", 0.2)
        final = allocation(session, fleet)
    finally:
        rec.close()
    assert "unreachable" in states, states  # before it was lost, it was unreachable
    assert final is not None
    visits = rec.visits()
    assert set(visits) == set(TARGETS), sorted(visits)
    assert all(len(by) == 1 for by in visits.values()), visits  # each exactly once
    assert all(visits[t] == {"g2"} for t in taken), visits  # n1 never flew them again
    # the coordinator reconciled: everything done, by the UAV that flew it, n1 not lost
    assert final.targets_done == len(TARGETS) and not final.unassigned, final
    done_by = {t: u.uav_id for u in final.uavs for t in u.done}
    assert done_by == {t: next(iter(by)) for t, by in visits.items()}, final
    assert {u.uav_id: u.state for u in final.uavs}["n1"] != "lost", final
    print(f"n1 lost {lost_after_s:.1f} s after the cut; g2 took {taken}; visits {visits}")


def test_with_its_planner_on_the_ground_a_cut_off_uav_is_unreachable_not_lost(
        uav_host: UavHost, ground: tuple[Router, int], processes: Processes,
        tmp_path: Path) -> None:
    """The issue's case: ``n1``'s planner runs on the ground host, so it answers all through
    the cut. ``n1`` is cut off for 20 s, past the Zenoh link lease (10 s) and the coordinator's
    grace (2 s): the old rule (planner alive = the vehicle died) made it lost and re-shared
    its targets; now it is unreachable (default bound 120 s), keeps them, and after the heal
    flies them itself: no re-share, every target exactly once."""
    fleet = "gplanner"
    with open_session(ground[0].settings(fleet)) as session:
        _fleet(session, uav_host, ground, fleet, processes, tmp_path, ["--lost-after-s", "2"],
               planner_on_ground=True)
        rec = FleetRecorder(session, fleet)
        states: set[str] = set()
        try:
            submit(session, fleet_mission(fleet, STARTS, TARGETS, speed_m_s=SPEED_M_S))
            first = allocation(session, fleet)
            assert first is not None
            wait_until(lambda: _n1_en_route(rec), 60, "n1 en route to A1", 0.05)
            uav_host.partition()
            cut_at = time.monotonic()
            while time.monotonic() < cut_at + 20.0:
                st = allocation(session, fleet)
                if st is not None:
                    states |= {u.state for u in st.uavs if u.uav_id == "n1"}
                time.sleep(0.3)
            during = allocation(session, fleet)
            uav_host.heal()
            wait_until(lambda: completed(rec, STARTS), 150, "both missions complete", 0.2)
            final = allocation(session, fleet)
        finally:
            rec.close()
    assert "unreachable" in states and "lost" not in states, states
    assert during is not None and during.revision == first.revision  # nothing re-shared
    visits = rec.visits()
    assert visits == {"A1": {"n1"}, "A2": {"n1"}, "B1": {"g2"}, "B2": {"g2"}}, visits
    assert final is not None and final.targets_done == len(TARGETS), final
