"""Bad input at the planner's size limits: refused with a reason, nothing changed; the valid
twin at the limit itself is accepted (``planner.MAX_ZONES``, ``planner.MAX_ZONE_VERTICES``).

``tests/test_planner_graph.py`` refuses a fresh plan of 20,000 zones and of a 50,000-vertex
polygon; here the limits are checked at their edge (off by one) and on the other way in: a
repair whose change would bring the field over a limit. The time and peak memory of these
inputs are measured in ``benchmarks/bench_bad_input.py``, not here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner_core import InvalidProblemError, Plan, Problem, Zone, ZoneChange, plan, repair
from planner_core.planner import MAX_ZONE_VERTICES, MAX_ZONES
from tests.planner_reference import check_plan


def squares(count: int, prefix: str = "Z") -> tuple[Zone, ...]:
    """1 m squares on a 3 m grid, 150 columns (the field of tests/test_planner_graph.py)."""
    return tuple(Zone.rect(f"{prefix}{i}", float(i % 150) * 3, float(i // 150) * 3,
                           float(i % 150) * 3 + 1, float(i // 150) * 3 + 1)
                 for i in range(count))


def disc(vertices: int, zid: str = "disc") -> Zone:
    ang = np.linspace(0, 2 * math.pi, vertices, endpoint=False)
    return Zone.polygon(zid, np.column_stack([50 + 40 * np.cos(ang),
                                              50 + 40 * np.sin(ang)]).tolist())


def test_one_zone_over_the_limit_is_refused_and_the_limit_itself_is_accepted() -> None:
    zs = squares(MAX_ZONES + 1)
    with pytest.raises(InvalidProblemError, match=f"{MAX_ZONES + 1} zones"):
        Problem((-5.0, -5.0), (500.0, 500.0), ((-2.0, 1.0),), zs)
    pb = Problem((-5.0, -5.0), (500.0, 500.0), ((-2.0, 1.0),), zs[:MAX_ZONES])
    assert len(pb.zones) == MAX_ZONES


def test_one_vertex_over_the_limit_is_refused_and_the_limit_itself_is_accepted() -> None:
    with pytest.raises(InvalidProblemError, match=f"{MAX_ZONE_VERTICES + 1} vertices"):
        Problem((0.0, 0.0), (100.0, 100.0), ((0.0, 100.0),), (disc(MAX_ZONE_VERTICES + 1),))
    pb = Problem((0.0, 0.0), (100.0, 100.0), ((0.0, 100.0),), (disc(MAX_ZONE_VERTICES),))
    assert len(pb.zones) == 1


def caches(p: Plan) -> tuple[object, ...]:
    """The mutable state a repair could touch: the plan's field and what is cached on it."""
    f = p.field_cache
    assert f is not None
    return (f, f.visibility, f.cull, f.occluders, f.parent, len(f.zones))


def small_plan() -> Plan:
    zs = (Zone.rect("A", 600.0, -10.0, 620.0, 10.0), Zone.rect("B", 700.0, 20.0, 720.0, 40.0))
    return plan(Problem((500.0, 0.0), (800.0, 0.0), ((650.0, 30.0), (760.0, -5.0)), zs))


def test_a_repair_that_adds_20000_zones_is_refused_and_changes_nothing() -> None:
    p = small_plan()
    before = (p.problem, p.legs, p.order, p.status, p.field_cache)
    cached = caches(p)
    with pytest.raises(InvalidProblemError, match="20002 zones"):
        repair(p, ZoneChange(added=squares(20_000)))
    assert (p.problem, p.legs, p.order, p.status, p.field_cache) == before
    assert all(a is b for a, b in zip(caches(p), cached, strict=True))  # nothing built on it
    # the valid twin: a few of the same zones (in the way of the first leg) repair exactly
    r = repair(p, ZoneChange(added=(Zone.rect("N", 560.0, -20.0, 570.0, 40.0),)))
    check_plan(r)
    assert r.status.name == "EXACT"
    assert any(not leg.straight for leg in r.legs)


def test_a_repair_that_adds_a_50000_vertex_polygon_is_refused_and_changes_nothing() -> None:
    p = small_plan()
    before = (p.problem, p.legs)
    cached = caches(p)
    with pytest.raises(InvalidProblemError, match="50000 vertices"):
        repair(p, ZoneChange(added=(disc(50_000, "huge"),)))
    assert (p.problem, p.legs) == before
    assert all(a is b for a, b in zip(caches(p), cached, strict=True))
    # the valid twin: the same disc, 400 vertices, in the way of the first leg
    ang = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    ring = np.column_stack([550 + 20 * np.cos(ang), 10 * np.sin(ang)]).tolist()
    r = repair(p, ZoneChange(added=(Zone.polygon("ring", ring),)))
    check_plan(r)
    assert r.status.name == "EXACT"
    assert any(not leg.straight for leg in r.legs)
