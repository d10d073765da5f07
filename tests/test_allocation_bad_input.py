"""The allocation's cost matrix on input beyond the planner's limits: refused with the
planner's reason before any work (it used to route every blocked pair one by one: 20,000
zones ran past 300 s, ``benchmarks/bench_bad_input.py``), and its valid twins computed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.bench_allocation import compare, plain_costs
from fleet.services.allocation import obstacle_costs
from planner_core import InvalidProblemError, ObstacleField, Problem, Zone, plan
from planner_core import graph as graph_mod

THREE = [Zone.rect("A", 2.0, 2.0, 4.0, 6.0), Zone.rect("B", 6.0, 0.0, 8.0, 4.0),
         Zone.rect("C", 4.0, 7.0, 6.0, 9.0)]
PTS = [(0.0, 0.0), (10.0, 10.0), (5.0, 1.0), (1.0, 8.0), (9.0, 2.0)]


def test_a_field_over_the_corner_limit_is_refused_as_the_planner_refuses_it(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Over the limit (lowered to 11 for a 12-corner field): the same reason as ``plan``.
    Fails on the old code (it routed each blocked pair with ``planner_core.route``)."""
    monkeypatch.setattr(graph_mod, "MAX_GRAPH_CORNERS", 11)
    fld = ObstacleField(THREE)
    assert len(fld.corner_xy) == 12
    with pytest.raises(InvalidProblemError, match="12 corners, more than the planner's limit "
                                                  "of 11") as costs_error:
        obstacle_costs(fld, PTS)
    with pytest.raises(InvalidProblemError) as plan_error:
        plan(Problem(PTS[0], PTS[1], tuple(PTS[2:]), tuple(THREE)))
    # the same reason (planner.py names the limit it imported, not the lowered one)
    same = "zones: their union has 12 corners, more than the planner's limit of "
    assert str(costs_error.value).startswith(same) and str(plan_error.value).startswith(same)
    # the valid twin: at the limit itself the matrix is computed, exact and bent
    monkeypatch.setattr(graph_mod, "MAX_GRAPH_CORNERS", 12)
    got = obstacle_costs(ObstacleField(THREE), PTS)
    cmp = compare(got, plain_costs(ObstacleField(THREE), PTS))
    assert cmp["inf_same"] and cmp["max_diff_m"] <= 1e-9, cmp
    assert got[0, 1] > math.dist(PTS[0], PTS[1])  # (0, 0) -> (10, 10) goes around A


def squares(count: int) -> list[Zone]:
    return [Zone.rect(f"Z{i}", float(i % 150) * 3, float(i // 150) * 3,
                      float(i % 150) * 3 + 1, float(i // 150) * 3 + 1) for i in range(count)]


def test_20000_zones_are_refused_and_200_of_them_are_computed() -> None:
    rng = np.random.default_rng(0)
    pts = [(float(x), float(y)) for x, y in rng.uniform(-10.0, 460.0, (12, 2))]
    with pytest.raises(InvalidProblemError, match="80000 corners"):
        obstacle_costs(ObstacleField(squares(20_000)), pts)
    few = squares(200)  # the first rows of the same field
    pts = [(float(x), float(y)) for x, y in rng.uniform(-5.0, 40.0, (12, 2))]
    got = obstacle_costs(ObstacleField(few), pts)
    cmp = compare(got, plain_costs(ObstacleField(few), pts))
    assert cmp["inf_same"] and cmp["max_diff_m"] <= 1e-9, cmp
    assert np.isfinite(got).sum() > len(pts)  # some points are free and joined


def test_the_coordinator_reports_a_refused_map_and_shares_again_when_the_zones_change(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Review R1: the refusal is in the status (a new revision, its reason), the re-share is
    kept and asked again on the next zone change; the twin: without the zones it shares."""
    from types import MappingProxyType

    from fleet.services.coordinator import CoordinatorCore
    from fleet.services.map_client import MapState
    from tests.conftest import FRAME, square_zone
    from tests.test_allocation import DET, _fleet_mission

    monkeypatch.setattr(graph_mod, "MAX_GRAPH_CORNERS", 11)
    zones = [square_zone(f"q{k}", e, n, 100.0)
             for k, (e, n) in enumerate([(450, 500), (450, -500), (-500, 500), (1500, 500)])]
    core = CoordinatorCore("f", FRAME, limits=DET)
    core.on_map(MapState(1, MappingProxyType({z.id: z for z in zones}),
                         frozenset(z.id for z in zones)))
    pts = [("A1", (0.0, 100.0)), ("B1", (900.0, 100.0))]
    assert core.submit(_fleet_mission(FRAME, pts)).accepted  # type: ignore[arg-type]
    assert core.reallocate() == []
    status = core.status()
    assert status.revision == 1
    assert "more than the planner's limit of 11" in status.cause, status.cause
    assert "mission submitted" in status.cause
    assert core.reallocate() == []  # nothing new: not tried again on the same zones
    # the twin: the zones removed, the same mission is shared
    core.on_map(MapState(2, MappingProxyType({}), frozenset()))
    shared = {m.uav_id: [t.id for t in m.targets] for m in core.reallocate()}
    assert shared == {"a": ["A1"], "b": ["B1"]}
    assert core.status().revision == 2 and core.status().cause == "mission submitted"
