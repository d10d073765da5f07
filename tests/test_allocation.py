"""The allocator (fleet.services.allocation): exact costs, range limits, one UAV per target."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from fleet.services.allocation import (
    SearchLimits,
    TargetInput,
    UavInput,
    allocate,
    allocate_in_field,
    obstacle_costs,
    points_of,
)
from planner_core import ObstacleField, Zone, route

#: Deterministic: a fixed strategy and no wall-clock limit (greedy descent ends by itself).
DET = SearchLimits(time_limit_s=None, metaheuristic="greedy_descent")


def random_field(seed: int, n_zones: int = 25) -> tuple[ObstacleField, list[tuple[float, float]]]:
    rng = random.Random(seed)
    zones = []
    for i in range(n_zones):
        x, y = rng.uniform(0, 900), rng.uniform(0, 900)
        zones.append(Zone.rect(f"z{i}", x, y, x + rng.uniform(20, 120), y + rng.uniform(20, 120)))
    fld = ObstacleField(zones)
    pts: list[tuple[float, float]] = []
    while len(pts) < 40:
        p = (rng.uniform(0, 1000), rng.uniform(0, 1000))
        if fld.containing(p) is None:
            pts.append(p)
    return fld, pts


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cost_matrix_is_the_exact_leg_length_of_the_router(seed: int) -> None:
    fld, pts = random_field(seed)
    costs = obstacle_costs(fld, pts)
    assert np.allclose(costs, costs.T)
    blocked = 0
    for i in range(len(pts)):
        for j in range(i + 1, len(pts), 3):
            r = route(fld, pts[i], pts[j])
            expected = math.inf if r is None else r.length
            assert costs[i, j] == pytest.approx(expected, abs=1e-6), (i, j)
            blocked += r is not None and not r.straight
    assert blocked > 10  # the field really bends legs


def test_points_inside_a_zone_or_sealed_off_cost_infinity() -> None:
    ring = [Zone.rect("n", 400, 600, 600, 620), Zone.rect("s", 400, 380, 600, 400),
            Zone.rect("w", 380, 380, 400, 620), Zone.rect("e", 600, 380, 620, 620)]
    fld = ObstacleField([*ring, Zone.rect("solid", 0, 0, 100, 100)])
    costs = obstacle_costs(fld, [(800, 800), (500, 500), (50, 50), (900, 100)])
    assert math.isfinite(costs[0, 3])
    assert math.isinf(costs[0, 1]) and math.isinf(costs[0, 2]) and math.isinf(costs[3, 1])


def uavs3(range_m: float | None = None) -> list[UavInput]:
    return [UavInput("a", (0, 0), (0, 0), 10.0, range_m), UavInput("b", (1000, 0), (1000, 0),
            10.0, range_m), UavInput("c", (500, 1000), (500, 1000), 10.0, range_m)]


@pytest.mark.parametrize("objective", ["makespan", "distance"])
def test_every_reachable_target_goes_to_exactly_one_uav(objective: str) -> None:
    fld, pts = random_field(3)
    targets = [TargetInput(f"t{i}", p, service_s=2.0) for i, p in enumerate(pts)]
    # one target sealed in a box, one inside a zone
    box = [Zone.rect("bn", 1200, 1200, 1300, 1210), Zone.rect("bs", 1200, 1100, 1300, 1110),
           Zone.rect("bw", 1190, 1100, 1200, 1210), Zone.rect("be", 1300, 1100, 1310, 1210)]
    fld = ObstacleField([*fld.zones, *box])
    targets += [TargetInput("sealed", (1250, 1150)), TargetInput("inside", (1205, 1205))]
    alloc = allocate_in_field(uavs3(), targets, fld, objective, DET)
    got = [t for r in alloc.routes.values() for t in r.targets]
    assert sorted(got) == sorted(f"t{i}" for i in range(len(pts)))  # each once
    assert alloc.unassigned == {"sealed": "unreachable", "inside": "unreachable"}
    if objective == "makespan":  # the longest mission is shortest with all three flying
        assert sum(1 for r in alloc.routes.values() if r.targets) == 3
    costs = obstacle_costs(fld, points_of(uavs3(), targets))
    index = {t.id: i for i, t in enumerate(targets)}
    for k, u in enumerate(uavs3()):
        seq = [len(targets) + k, *(index[t] for t in alloc.routes[u.id].targets),
               len(targets) + 3 + k]
        length = sum(costs[seq[j], seq[j + 1]] for j in range(len(seq) - 1))
        assert alloc.routes[u.id].length_m == pytest.approx(length)
        hover = 2.0 * len(alloc.routes[u.id].targets)
        assert alloc.routes[u.id].time_s == pytest.approx(length / 10.0 + hover)


def test_ranges_are_respected_and_what_does_not_fit_is_reported() -> None:
    targets = [TargetInput(f"t{i}", (100.0 + 40 * i, 300.0)) for i in range(20)]
    targets.append(TargetInput("far", (5000.0, 5000.0)))
    alloc = allocate(uavs3(1500.0), targets, obstacle_costs(ObstacleField([]), points_of(
        uavs3(), targets)), "makespan", DET)
    for r in alloc.routes.values():
        assert r.length_m <= 1500.0 + 0.1
    assert alloc.unassigned["far"] == "out_of_range"
    assigned = alloc.assigned()
    for t in targets:
        assert (t.id in assigned) != (t.id in alloc.unassigned)
    # Together the ranges cannot cover all: the solver drops some, high priority kept.
    spread = [TargetInput(f"s{i}", (50.0 * i, 500.0), priority=5 if i == 9 else 0)
              for i in range(10)]
    tight = [UavInput("a", (0, 0), (0, 0), 10.0, 1500.0)]
    alloc = allocate(tight, spread, obstacle_costs(ObstacleField([]), points_of(tight, spread)),
                     "distance", DET)
    assert alloc.routes["a"].length_m <= 1500.0 + 0.1
    assert "s9" in alloc.routes["a"].targets
    assert alloc.unassigned and set(alloc.unassigned.values()) == {"no_capacity"}
    assert len(alloc.unassigned) + len(alloc.routes["a"].targets) == 10


def test_costs_are_obstacle_aware_not_straight_lines() -> None:
    # A long wall: the target is 60 m from A in a straight line, but A must fly around it.
    wall = ObstacleField([Zone.rect("wall", -1000, 100, 1000, 120)])
    uavs = [UavInput("A", (0, 50), (0, 50), 10.0), UavInput("B", (0, 600), (0, 600), 10.0)]
    targets = [TargetInput("T", (0, 160))]
    alloc = allocate_in_field(uavs, targets, wall, "distance", DET)
    assert alloc.routes["B"].targets == ("T",)


def test_forbidden_pairs_and_determinism() -> None:
    fld, pts = random_field(4)
    targets = [TargetInput(f"t{i}", p) for i, p in enumerate(pts[:15])]
    first = allocate_in_field(uavs3(), targets, fld, "makespan", DET)
    again = allocate_in_field(uavs3(), targets, fld, "makespan", DET)
    assert first.routes == again.routes
    owner = first.assigned()["t0"]
    forbidden = frozenset({(owner, "t0")})
    other = allocate_in_field(uavs3(), targets, fld, "makespan", DET, forbidden)
    assert other.assigned()["t0"] != owner
    everyone = frozenset((u.id, "t0") for u in uavs3())
    assert allocate_in_field(uavs3(), targets, fld, "makespan", DET,
                             everyone).unassigned == {"t0": "unreachable"}


# --- the coordinator's decisions, without the bus ---------------------------------------


def _fleet_mission(frame: object, targets: list[tuple[str, tuple[float, float]]]) -> object:
    from datetime import UTC, datetime

    from fleet.contract import messages as wire

    to_ll = frame.to_wgs84  # type: ignore[attr-defined]
    return wire.FleetMission(
        fleet="f", mission_id="m",
        uavs=[wire.FleetUav(id=u, start=to_ll(x, 0.0)) for u, x in (("a", 0.0), ("b", 900.0))],
        targets=[wire.FleetTarget(id=t, position=to_ll(*xy)) for t, xy in targets],
        issued_at=datetime(2026, 1, 1, tzinfo=UTC))


def test_core_reshares_a_lost_uavs_unvisited_targets_and_keeps_visited_ones() -> None:
    from datetime import UTC, datetime

    from fleet.contract import messages as wire
    from fleet.contract.geodesy import LocalFrame
    from fleet.services.coordinator import CoordinatorCore

    frame = LocalFrame.at((11.0, 48.0))
    core = CoordinatorCore("f", frame, limits=DET)
    core.on_alive("a", True, 0.0)  # alive before the mission is submitted
    core.on_alive("b", True, 0.0)
    pts = [("A1", (0.0, 100.0)), ("A2", (0.0, 200.0)), ("B1", (900.0, 100.0)),
           ("B2", (900.0, 200.0))]
    assert core.submit(_fleet_mission(frame, pts)).accepted  # type: ignore[arg-type]
    first = {m.uav_id: [t.id for t in m.targets] for m in core.reallocate()}
    assert sorted(first["a"]) == ["A1", "A2"] and sorted(first["b"]) == ["B1", "B2"]
    owner_a = first["a"][0]
    core.on_telemetry(wire.Telemetry(
        fleet="f", uav_id="a", seq=1, time=datetime(2026, 1, 1, tzinfo=UTC),
        position=frame.to_wgs84(*dict(pts)[owner_a]), alt_m=50.0,
        velocity_m_s=(0.0, 0.0, 0.0), state=wire.VehicleState.EN_ROUTE,
        mission_id="m-a", targets_done=[owner_a]))
    core.on_alive("a", False, 10.0)
    core.check_lost(12.0, 5.0, unreachable_max_s=0.0)  # flying, no time allowed unreachable
    assert core.reallocate() == []  # within the grace: nothing re-shared
    core.check_lost(15.0, 5.0, unreachable_max_s=0.0)
    again = {m.uav_id: [t.id for t in m.targets] for m in core.reallocate()}
    rest = [t for t in ("A1", "A2") if t != owner_a]
    assert again["a"] == [owner_a]  # the lost UAV keeps only what it visited
    assert sorted(again["b"]) == sorted(["B1", "B2", *rest])
    status = core.status()
    assert status.cause.startswith("a lost") and status.revision == 2
    assert {u.uav_id: u.state for u in status.uavs} == {"a": "lost", "b": "available"}


def test_core_shares_new_targets_and_forbids_a_target_a_planner_cannot_reach() -> None:
    from datetime import UTC, datetime

    from fleet.contract import messages as wire
    from fleet.contract.geodesy import LocalFrame
    from fleet.services.coordinator import CoordinatorCore

    frame = LocalFrame.at((11.0, 48.0))
    core = CoordinatorCore("f", frame, limits=DET)
    pts = [("A1", (0.0, 100.0)), ("B1", (900.0, 100.0))]
    core.submit(_fleet_mission(frame, pts))  # type: ignore[arg-type]
    first = {m.uav_id: m for m in core.reallocate()}
    assert [t.id for t in first["a"].targets] == ["A1"]
    # A new target arrives (same mission id): shared, nothing recalled.
    more = [*pts, ("A2", (0.0, 300.0))]
    assert core.submit(_fleet_mission(frame, more)).accepted  # type: ignore[arg-type]
    second = {m.uav_id: m for m in core.reallocate()}
    assert sorted(t.id for t in second["a"].targets) == ["A1", "A2"]
    assert "b" not in second  # b's mission did not change: not re-sent
    assert second["a"].revision == 2 and second["a"].mission_id == first["a"].mission_id
    # a's planner finds A2 unreachable: it goes to b.
    path = wire.Path(
        fleet="f", uav_id="a", mission_id="m-a", mission_revision=2, path_revision=5,
        map_revision=0, altitude_m=50.0, speed_m_s=10.0, legs=[], targets=[],
        unreachable=["A2"], length_m=0.0,
        repair=wire.RepairInfo(full_plan=True, compute_ms=1.0, cause="mission"),
        planned_at=datetime(2026, 1, 1, tzinfo=UTC))
    core.on_path(path)
    third = {m.uav_id: [t.id for t in m.targets] for m in core.reallocate()}
    assert "A2" in third["b"] and "A2" not in third.get("a", [])
    owners = [t for u in core.status().uavs for t in u.targets]
    assert sorted(owners) == ["A1", "A2", "B1"]  # each once
    assert "unreachable for a" in core.status().cause
