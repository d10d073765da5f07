"""The ground router killed (SIGKILL) for 17-20 s mid-mission and restarted on the same port.

Real processes on loopback: a router, the map service (65 small circle zones, as in the
issue's run), the coordinator, and three UAVs (planner agent + sim vehicle each), all clients
of that one router. While it is down every process is
cut off from every other: the vehicles hold on their map lease, the coordinator sees every
vehicle and planner vanish. After the restart: the flying UAVs were *unreachable*, never lost
(no re-share storm: at most one allocation after the restart, none with a UAV lost), the
coordinator's memory stays bounded (VmRSS before and after), every mission completes and every
target is visited exactly once.
"""

from __future__ import annotations

import time
from pathlib import Path

import zenoh

from fleet.contract import messages as wire
from fleet.contract.bus import BusSettings, open_session
from fleet.services.map_client import MapClient
from tests.conftest import MapServiceRunner, Processes, Router, circle_zone, free_port, wait_until
from tests.fleet_fixtures import read_track
from tests.links_fleet import (
    FleetRecorder,
    allocation,
    completed,
    fleet_mission,
    start_coordinator,
    start_router,
    start_uav,
    submit,
    vm_rss_kb,
)

OUTAGE_S = 13.0  # + the restart itself (3-7 s under load): 16-20 s without a router
SCALE = 3.0
SPEED_M_S = 15.0
STARTS = {"r1": (0.0, 0.0), "r2": (0.0, 60.0), "r3": (0.0, -60.0)}
TARGETS = {f"T{i}": xy for i, xy in enumerate(
    [(900.0, 300.0), (1500.0, 600.0), (2100.0, 300.0), (900.0, -300.0), (1500.0, -600.0),
     (2100.0, -300.0), (1200.0, 0.0), (1800.0, 0.0), (2400.0, 0.0)], 1)}
#: 65 small circles (as loaded when the issue saw 5.7 GB), north of every path
CIRCLES = [(200.0 * i, 1000.0 + 150.0 * j) for i in range(13) for j in range(5)]


def test_router_killed_for_17_to_20_s_no_reshare_storm_bounded_memory_each_target_once(
        processes: Processes, tmp_path: Path) -> None:
    port = free_port()
    router = start_router(processes, port, tmp_path / "router-1.log")
    fleet = "rr"
    with open_session(BusSettings(mode="client", connect=(router.endpoint,),
                                  fleet=fleet)) as session:
        _run(session, router, port, fleet, processes, tmp_path)


def _run(session: zenoh.Session, router: Router, port: int, fleet: str,
         processes: Processes, tmp_path: Path) -> None:
    client = MapClient(session, fleet, timeout_s=5.0)
    MapServiceRunner(router, fleet, tmp_path / "zones.db", processes, tmp_path).start(client)
    for k, (east_m, north_m) in enumerate(CIRCLES):  # the map of the run, off the paths
        assert client.add(circle_zone(f"c{k}", east_m, north_m, radius_m=20.0)).accepted
    flags = router.bus_flags(fleet)
    coordinator = start_coordinator(processes, flags, tmp_path / "coordinator.log")
    for uav, xy in STARTS.items():
        start_uav(processes, uav, xy, flags, tmp_path, SCALE)
    rec = FleetRecorder(session, fleet)
    try:
        submit(session, fleet_mission(fleet, STARTS, TARGETS, speed_m_s=SPEED_M_S))

        def all_flying_one_done() -> bool:
            ts = [rec.last(u) for u in STARTS]
            return (all(t is not None and t.state is wire.VehicleState.EN_ROUTE for t in ts)
                    and len(rec.events("target_reached")) >= 1)

        wait_until(all_flying_one_done, 90, "every UAV en route, a target visited", 0.1)
        before = allocation(session, fleet)
        assert before is not None and before.targets_done < len(TARGETS), before
        assert all(u.state == "flying" for u in before.uavs), before
        rss_before_kb = vm_rss_kb(coordinator)
        router.proc.kill()  # SIGKILL, by PID
        router.proc.wait(timeout=10)
        killed_at = time.monotonic()
        time.sleep(OUTAGE_S)
        assert vm_rss_kb(coordinator) < 2 * rss_before_kb + 100_000
        start_router(processes, port, tmp_path / "router-2.log")
        restarted_at = time.monotonic()
        wait_until(lambda: completed(rec, STARTS), 150, "every mission complete", 0.2)
        after = allocation(session, fleet)
        rss_after_kb = vm_rss_kb(coordinator)
    finally:
        rec.close()
    assert after is not None
    # missions complete, every target visited, and by one UAV only
    visits = rec.visits()
    assert set(visits) == set(TARGETS), sorted(visits)
    assert all(len(by) == 1 for by in visits.values()), visits
    assert after.targets_done == len(TARGETS) and not after.unassigned, after
    # no re-share storm: no UAV was ever lost, and the allocations published after the restart
    # (status keeps the revision) are at most the one that reconciles
    assert not any(state == "lost" for _u, state in rec.states_seen), rec.states_seen
    assert after.revision - before.revision <= 1, (before.revision, after.revision,
                                                   after.cause)
    # memory bounded (it was 5.7 GB)
    assert rss_after_kb < 2 * rss_before_kb + 100_000, (rss_before_kb, rss_after_kb)
    # the vehicles held in the outage (their map lease ran out), and the lease is fresh again
    for uav in STARTS:
        t = rec.last(uav)
        assert t is not None and t.map_lease == "fresh"
        track = read_track(tmp_path / f"{uav}.track.jsonl")
        assert any(p["state"] == "holding" and killed_at <= float(p["t"]) <= restarted_at  # type: ignore[arg-type]
                   for p in track), f"{uav} did not hold while the router was down"
    print(f"coordinator VmRSS {rss_before_kb} kB -> {rss_after_kb} kB; outage "
          f"{restarted_at - killed_at:.1f} s; allocations {before.revision}->{after.revision}")
