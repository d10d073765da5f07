"""The coordinator sets each UAV's separation priority (``Mission.priority``).

Rule (fleet.services.coordinator.mission_priority): the fleet mission's ``priority`` for that
UAV if it gives one, else the highest priority of the targets its mission carries, else 0;
ties go to the smaller UAV id in the planners. The core without the bus, as in
tests/test_allocation.py.
"""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from pydantic import ValidationError

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.services.allocation import SearchLimits
from fleet.services.coordinator import CoordinatorCore

DET = SearchLimits(time_limit_s=None, metaheuristic="greedy_descent")
FRAME = LocalFrame.at((11.0, 48.0))


def fleet_mission(uav_priority: dict[str, int] | None = None,
                  target_priority: dict[str, int] | None = None) -> wire.FleetMission:
    """uav a at the west, b at the east; A1, A2 near a, B1 near b."""
    to_ll = FRAME.to_wgs84
    up, tp = uav_priority or {}, target_priority or {}
    uavs = [wire.FleetUav(id=u, start=to_ll(x, 0.0), **({"priority": up[u]} if u in up else {}))
            for u, x in (("a", 0.0), ("b", 900.0))]
    targets = [wire.FleetTarget(id=t, position=to_ll(*xy), priority=tp.get(t, 0))
               for t, xy in (("A1", (0.0, 100.0)), ("A2", (0.0, 200.0)),
                             ("B1", (900.0, 100.0)))]
    return wire.FleetMission(fleet="f", mission_id="m", uavs=uavs, targets=targets,
                             issued_at=datetime(2026, 1, 1, tzinfo=UTC))


def missions(fm: wire.FleetMission, core: CoordinatorCore | None = None
             ) -> dict[str, wire.Mission]:
    core = core or CoordinatorCore("f", FRAME, limits=DET)
    assert core.submit(fm).accepted
    return {m.uav_id: m for m in core.reallocate()}


def test_without_any_priority_every_mission_has_priority_zero() -> None:
    out = missions(fleet_mission())
    assert {u: m.priority for u, m in out.items()} == {"a": 0, "b": 0}


def test_the_highest_target_priority_carried_is_the_uav_priority() -> None:
    out = missions(fleet_mission(target_priority={"A2": 7, "B1": 3}))
    assert sorted(t.id for t in out["a"].targets) == ["A1", "A2"]
    assert {u: m.priority for u, m in out.items()} == {"a": 7, "b": 3}


def test_the_mission_files_uav_priority_wins_over_the_targets() -> None:
    out = missions(fleet_mission(uav_priority={"b": 20, "a": -5},
                                 target_priority={"A2": 7}))
    assert {u: m.priority for u, m in out.items()} == {"a": -5, "b": 20}


def test_the_priorities_are_deterministic() -> None:
    fm = fleet_mission(target_priority={"A1": 2, "B1": 9})
    first = {u: (m.priority, [t.id for t in m.targets]) for u, m in missions(fm).items()}
    again = {u: (m.priority, [t.id for t in m.targets]) for u, m in missions(fm).items()}
    assert first == again == {"a": (2, first["a"][1]), "b": (9, ["B1"])}


def test_a_priority_change_alone_re_sends_the_mission_and_no_change_sends_nothing() -> None:
    core = CoordinatorCore("f", FRAME, limits=DET)
    missions(fleet_mission(), core)
    # the same mission again: nothing new to send
    assert missions(fleet_mission(), core) == {}
    # only b's priority changes: b's mission goes out again with it, a's does not
    out = missions(fleet_mission(uav_priority={"b": 4}), core)
    assert list(out) == ["b"] and out["b"].priority == 4


def test_a_priority_out_of_range_is_refused_and_its_twin_in_range_accepted() -> None:
    with pytest.raises(ValidationError, match="priority"):
        fleet_mission(uav_priority={"a": 1001})
    assert missions(fleet_mission(uav_priority={"a": 1000}))["a"].priority == 1000
