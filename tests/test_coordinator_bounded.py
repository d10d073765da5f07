"""A bounded re-share (issue 17), in process: the search starts from the current allocation
with a time budget proportional to the change, the cost matrix reads one field (and graph)
per zone revision, events are coalesced, and the coordinator's state stays flat over
thousands of events. Every "nothing moves / nothing grows" check has a valid twin that shows
the re-share still moves the targets."""

from __future__ import annotations

import gc
import json
import tracemalloc
from datetime import UTC, datetime
from types import MappingProxyType

import numpy as np
import pytest

from fleet.contract import messages as wire
from fleet.services.allocation import (
    SearchLimits,
    TargetInput,
    UavInput,
    allocate,
    obstacle_costs,
    points_of,
)
from fleet.services.coordinator import MAX_CAUSES, CoordinatorCore
from fleet.services.map_client import MapState
from planner_core import ObstacleField, VisibilityGraph
from tests.conftest import FRAME, square_zone

#: Deterministic: greedy descent ends by itself, long before this time limit.
LIMITS = SearchLimits(time_limit_s=1.0, metaheuristic="greedy_descent",
                      time_per_moved_s=0.02, min_time_s=0.05)
T0 = datetime(2026, 1, 1, tzinfo=UTC)
#: Three UAVs far apart, two targets near each: the best allocation gives each its own pair.
HOMES = {"a": (0.0, 0.0), "b": (2000.0, 0.0), "c": (1000.0, 2000.0)}
PTS = {"A1": (0.0, 100.0), "A2": (100.0, 150.0), "B1": (2000.0, 100.0),
       "B2": (1900.0, 150.0), "C1": (1000.0, 2100.0), "C2": (1100.0, 2150.0)}


def _uavs() -> list[UavInput]:
    return [UavInput(u, xy, xy, 10.0) for u, xy in HOMES.items()]


def _targets() -> list[TargetInput]:
    return [TargetInput(t, xy) for t, xy in PTS.items()]


def _costs(fld: ObstacleField | None = None) -> np.ndarray:
    return obstacle_costs(fld or ObstacleField([]), points_of(_uavs(), _targets()))


def _owners(alloc_routes: dict[str, tuple[str, ...]]) -> dict[str, str]:
    return {t: u for u, ts in alloc_routes.items() for t in ts}


def test_a_reshare_keeps_the_current_allocation_and_gets_the_smallest_budget() -> None:
    costs = _costs()
    first = allocate(_uavs(), _targets(), costs, "makespan", LIMITS)
    assert first.budget_s == 1.0 and first.moved == 0  # not a re-share: the whole limit
    current = {u: r.targets for u, r in first.routes.items()}
    assert {u: sorted(ts) for u, ts in current.items()} == {
        "a": ["A1", "A2"], "b": ["B1", "B2"], "c": ["C1", "C2"]}
    again = allocate(_uavs(), _targets(), costs, "makespan", LIMITS, current=current)
    assert {u: r.targets for u, r in again.routes.items()} == current
    assert again.moved == 0 and again.budget_s == LIMITS.min_time_s


def test_the_valid_twin_a_worse_current_allocation_is_not_kept() -> None:
    """Moving targets is cheaper here: c's pair was given to a, far away."""
    costs = _costs()
    current = {"a": ("A1", "A2", "C1", "C2"), "b": ("B1", "B2"), "c": ()}
    alloc = allocate(_uavs(), _targets(), costs, "makespan", LIMITS, current=current)
    owners = _owners({u: r.targets for u, r in alloc.routes.items()})
    assert owners["C1"] == owners["C2"] == "c"
    assert alloc.moved >= 2 and alloc.budget_s == pytest.approx(
        LIMITS.budget_s(alloc.moved))


def test_the_budget_is_proportional_to_the_targets_moved_and_capped() -> None:
    assert LIMITS.budget_s(0) == 0.05 and LIMITS.budget_s(10) == pytest.approx(0.2)
    assert LIMITS.budget_s(10_000) == 1.0
    assert SearchLimits(time_limit_s=None).budget_s(10) is None  # tests: no time limit
    # a lost UAV: only its targets move, the others stay where they are
    lost_b = [u for u in _uavs() if u.id != "b"]
    alloc = allocate(lost_b, _targets(), obstacle_costs(ObstacleField([]), points_of(
        lost_b, _targets())), "makespan", LIMITS,
        current={"a": ("A1", "A2"), "c": ("C1", "C2")})
    owners = _owners({u: r.targets for u, r in alloc.routes.items()})
    assert owners["A1"] == owners["A2"] == "a" and owners["C1"] == owners["C2"] == "c"
    assert {owners["B1"], owners["B2"]} <= {"a", "c"}
    assert alloc.moved == 2 and alloc.budget_s == pytest.approx(0.05)


# --- the coordinator ------------------------------------------------------------------------


def _state(revision: int, *zones: wire.Zone) -> MapState:
    return MapState(revision, MappingProxyType({z.id: z for z in zones}),
                    frozenset(z.id for z in zones))


def _core() -> CoordinatorCore:
    core = CoordinatorCore("f", FRAME, limits=LIMITS, wall=lambda: T0)
    core.on_map(_state(1))
    for u in HOMES:
        core.on_alive(u, True, 0.0)
    fm = wire.FleetMission(
        fleet="f", mission_id="m",
        uavs=[wire.FleetUav(id=u, start=FRAME.to_wgs84(*xy)) for u, xy in HOMES.items()],
        targets=[wire.FleetTarget(id=t, position=FRAME.to_wgs84(*xy)) for t, xy in PTS.items()],
        issued_at=T0)
    assert core.submit(fm).accepted
    missions = {m.uav_id: sorted(t.id for t in m.targets) for m in core.reallocate()}
    assert missions == {"a": ["A1", "A2"], "b": ["B1", "B2"], "c": ["C1", "C2"]}
    return core


def _targets_of(core: CoordinatorCore) -> dict[str, list[str]]:
    return {u.uav_id: sorted(u.targets) for u in core.status().uavs}


def _flap(core: CoordinatorCore, t: float, lost: bool) -> None:
    """``c``'s vehicle (on the ground) gone for longer than the grace, or back."""
    if lost:
        core.on_alive("c", False, t)
        core.check_lost(t + 5.0, 5.0)
    else:
        core.on_alive("c", True, t)


def test_one_field_and_one_graph_per_zone_revision() -> None:
    core = _core()
    assert core.mission is not None
    fld = core.field(core.mission)
    graph = fld.visibility
    assert isinstance(graph, VisibilityGraph)
    _flap(core, 10.0, lost=True)
    assert core.reallocate()  # a re-share on the same map: the same field and graph
    assert core.field(core.mission) is fld and fld.visibility is graph
    # a zone between b and its targets: a new revision, a new field, its graph derived
    wall = square_zone("w", 2000.0, 50.0, 40.0)
    core.on_map(_state(2, wall))
    _flap(core, 20.0, lost=False)
    assert core.reallocate()
    new = core.field(core.mission)
    assert new is not fld and isinstance(new.visibility, VisibilityGraph)
    assert new.parent is None  # derived, then let go: no chain of fields
    points = [FRAME.to_local(*t.position) for t in core.mission.targets]
    exact = ObstacleField(new.zones, core.mission.margin_m, core.mission.altitude_m)
    assert np.array_equal(obstacle_costs(new, points), obstacle_costs(exact, points))


def test_events_of_one_turn_are_one_reshare_with_a_capped_cause() -> None:
    core = _core()
    for k in range(1000):  # 1,000 lost/back flaps before the node's turn ends
        _flap(core, 10.0 + k, lost=k % 2 == 0)
        core.pending.add(f"event {k}")
    assert len(core.pending.kept) == MAX_CAUSES and len(core.pending) > 1000
    revision = core.revision
    core.reallocate()
    assert core.revision == revision + 1 and not core.pending  # one re-share
    assert core.cause.endswith("more") and len(core.cause) < 512
    assert core.reallocate() == [] and core.revision == revision + 1


def _state_size(core: CoordinatorCore) -> int:
    return len(json.dumps(core.to_state()))


def test_memory_is_flat_over_1000_map_revisions_and_lost_back_flaps() -> None:
    """100 turns of the node, each with 10 map revisions and 10 lost-back flaps of ``c``
    (every other turn ending with ``c`` lost): one re-share per turn, nothing that grows."""
    core = _core()
    zones = [square_zone(f"z{k}", 500.0 + 30.0 * k, 1000.0, 10.0) for k in range(10)]
    size: list[int] = []
    objects: list[int] = []
    memory: list[int] = []
    t, revision = 10.0, 1
    try:
        for turn in range(100):
            for _ in range(10):
                revision += 1
                core.on_map(_state(revision, *zones[: revision % 10]))
                for lost in (True, False):
                    t += 10.0
                    _flap(core, t, lost)
            if turn % 2:
                t += 10.0
                _flap(core, t, lost=True)
            before = core.revision
            core.reallocate()
            assert core.revision == before + 1  # the turn's events: one re-share
            # the valid twin: every re-share really moves c's targets away and back
            assert _targets_of(core)["c"] == ([] if turn % 2 else ["C1", "C2"]), turn
            if turn == 90:
                tracemalloc.start()
            if turn in (9, 90, 99):
                gc.collect()
                size.append(_state_size(core))
                objects.append(len(gc.get_objects()))
                memory.append(tracemalloc.get_traced_memory()[0])
        fields = sum(isinstance(o, ObstacleField) for o in gc.get_objects())
    finally:
        tracemalloc.stop()
    assert core.revision == 1 + 100 and core.map_revision == 1001
    assert size[2] <= size[0] + 64  # a few digits more, nothing per event
    assert objects[2] <= objects[0] + 200, objects
    assert memory[2] - memory[1] < 256 * 1024, memory
    assert fields <= 2
    assert len(core.forbidden) == 0 and len(core.last_missions) == 3


def test_a_repeated_point_costs_what_its_first_copy_costs() -> None:
    """The cost matrix routes each distinct point once (a UAV on the ground starts and ends
    on its pad); the twin: the matrix of the distinct points alone, entry by entry."""
    from tests.test_allocation import random_field

    fld, pts = random_field(5)
    alone = obstacle_costs(fld, pts)
    twice = obstacle_costs(fld, [*pts, *pts[:5]])
    n = len(pts)
    assert np.array_equal(twice[:n, :n], alone)
    assert np.array_equal(twice[n:, :n], alone[:5]) and np.array_equal(twice[:n, n:],
                                                                        alone[:, :5])
    assert np.all(twice[np.arange(5), n + np.arange(5)] == 0.0)
    assert np.isfinite(alone).sum() > n  # the field leaves most pairs connected


def test_a_reshare_among_the_same_points_reads_the_last_matrix(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Same field, points all known (a UAV on its pad lost or back): the kept matrix, exact;
    the twin: a new point or a new field routes again."""
    import fleet.services.coordinator as coordinator
    from tests.test_allocation import random_field

    fld, pts = random_field(6)
    calls: list[int] = []

    def counted(field: ObstacleField, points: list[tuple[float, float]]) -> np.ndarray:
        calls.append(len(points))
        return obstacle_costs(field, points)

    monkeypatch.setattr(coordinator, "obstacle_costs", counted)
    core = CoordinatorCore("f", FRAME, limits=LIMITS)
    full = core.costs(fld, pts)
    some = [pts[7], pts[2], pts[2], pts[30]]
    assert np.array_equal(core.costs(fld, some), obstacle_costs(fld, some))
    assert calls == [len(pts)]  # read, not routed
    assert np.array_equal(full, obstacle_costs(fld, pts))
    core.costs(fld, [*some, (1.5, 2.5)])  # a point it has not seen
    core.costs(ObstacleField(fld.zones), some)  # another field
    assert calls == [len(pts), 5, 4]


def test_the_first_allocation_gets_the_whole_time_limit_a_reshare_its_budget() -> None:
    core = _core()
    assert core.budget_s == LIMITS.time_limit_s and core.moved == 0  # nothing held yet
    _flap(core, 10.0, lost=True)
    core.reallocate()
    assert core.moved == 2 and core.budget_s == pytest.approx(LIMITS.budget_s(2))


def test_a_seed_the_solver_refuses_gets_the_whole_time_limit() -> None:
    """The warm start is checked in metres, the solver counts decimetres: five targets whose
    round trip is exactly the UAV's range in metres but 38 dm > 36 dm for the solver. The
    refused seed must not leave the search with the re-share's tiny budget (where a large
    fleet finds no solution at all and every mission would be emptied)."""
    uav = [UavInput("a", (0.0, 0.0), (0.0, 0.0), 10.0, range_m=3.6)]
    targets = [TargetInput(f"T{j}", (0.36 * j, 0.0)) for j in range(1, 6)]
    costs = obstacle_costs(ObstacleField([]), points_of(uav, targets))
    alloc = allocate(uav, targets, costs, "makespan", LIMITS,
                     current={"a": [t.id for t in targets]})
    assert alloc.status == "ok" and alloc.routes["a"].targets  # a solution, not emptied
    assert alloc.budget_s == LIMITS.time_limit_s
    # the valid twin: with room to spare the same seed is taken, at the smallest budget
    roomy = [UavInput("a", (0.0, 0.0), (0.0, 0.0), 10.0, range_m=10.0)]
    twin = allocate(roomy, targets, costs, "makespan", LIMITS,
                    current={"a": [t.id for t in targets]})
    assert twin.status == "ok" and twin.moved == 0
    assert sorted(twin.routes["a"].targets) == [t.id for t in targets]  # each once
    assert twin.budget_s == LIMITS.min_time_s


def test_a_target_the_seed_places_nowhere_counts_as_moved() -> None:
    """X (a lost UAV's, say) fits a's range alone but not after a's kept A1: the insertion
    leaves it out, and the search must still be told a target is to be placed."""
    targets = [TargetInput("A1", (0.0, 100.0)), TargetInput("X", (0.0, -100.0))]
    tight = [UavInput("a", (0.0, 0.0), (0.0, 0.0), 10.0, range_m=250.0)]
    costs = obstacle_costs(ObstacleField([]), points_of(tight, targets))
    alloc = allocate(tight, targets, costs, "makespan", LIMITS, current={"a": ["A1"]})
    assert alloc.moved == 1
    # the valid twin: both already a's and within its range, nothing to move
    roomy = [UavInput("a", (0.0, 0.0), (0.0, 0.0), 10.0, range_m=500.0)]
    twin = allocate(roomy, targets, costs, "makespan", LIMITS, current={"a": ["A1", "X"]})
    assert twin.moved == 0 and set(twin.routes["a"].targets) == {"A1", "X"}


def test_the_field_follows_the_zones_not_the_revision_number() -> None:
    """A map service restarted on an emptied database counts its revisions again: revision
    2 with other zones must give another field (and costs), the same zones the same field."""
    core = _core()
    assert core.mission is not None
    wall = square_zone("w", 2000.0, 50.0, 40.0)
    core.on_map(_state(2, wall))
    walled = core.field(core.mission)
    core.on_map(_state(2, wall))  # the same zones again: the same field
    assert core.field(core.mission) is walled
    other = square_zone("v", 0.0, 50.0, 40.0)
    core.on_map(_state(2, other))  # the same revision number, other zones
    fld = core.field(core.mission)
    assert fld is not walled and {z.id for z in fld.zones} == {"v"}
