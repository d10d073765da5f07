"""Repair's shortcuts give the very same repair as the plain tests they replace.

``repair.MEET_ADDED_FIRST``: the old legs are tested against the added zones alone first
(exact); only the segments that meet one are tested against the new components. The repair
with it equals, byte for byte (order, legs, report, status, escape), the repair without it,
on hypothesis fields (touching zones, pinches, bounds, margins) and from positions.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_core import Plan, Problem, Zone, ZoneChange, plan, repair
from planner_core import repair as repair_mod
from tests.test_planner_properties import SETTINGS, problems, zone


def key(r: Plan) -> tuple[object, ...]:
    return (r.order, tuple((lg.frm, lg.to, lg.waypoints, lg.length) for lg in r.legs),
            r.report, r.status, r.escape, r.unreachable)


def both(p: Plan, change: ZoneChange, **kw: object) -> tuple[Plan, Plan]:
    try:
        repair_mod.MEET_ADDED_FIRST = False
        plain = repair(p, change, **kw)  # type: ignore[arg-type]
    finally:
        repair_mod.MEET_ADDED_FIRST = True
    return repair(p, change, **kw), plain  # type: ignore[arg-type]


@settings(SETTINGS, max_examples=100)
@given(problems(max_targets=4), zone("new"), st.data())
def test_meeting_the_added_zone_first_changes_no_repair(pb: Problem, new: Zone,
                                                        data: st.DataObject) -> None:
    p = plan(pb)
    fast, plain = both(p, ZoneChange(added=(new,)))
    assert key(fast) == key(plain)
    if p.legs:  # from a position part-way along a leg
        k = data.draw(st.integers(0, len(p.legs) - 1))
        a, b = p.legs[k].waypoints[0], p.legs[k].waypoints[1]
        t = data.draw(st.sampled_from([0.25, 0.5, 0.75]))
        pos = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
        fast, plain = both(p, ZoneChange(added=(new,)), position=pos, leg=k)
        assert key(fast) == key(plain)


@pytest.mark.parametrize(("new", "kept"), [
    (Zone.rect("N", 5.0, 1.0, 7.0, 3.0), True),   # its box is off the leg's line
    (Zone.polygon("N", [(3.0, 0.0), (6.0, 0.0), (6.0, 5.5)]), True),  # its box meets the leg
    (Zone.polygon("N", [(3.0, 0.0), (6.0, 0.0), (6.0, 6.0)]), True),  # touches it at (6, 6)
    (Zone.polygon("N", [(3.0, 0.0), (6.0, 0.0), (6.0, 6.5)]), False),  # crosses it
])
def test_a_leg_touching_the_new_zone_is_kept_and_a_crossed_one_recomputed(new: Zone,
                                                                          kept: bool) -> None:
    """Twins on the diagonal leg (0, 0) -> (8, 8): a zone whose box the leg crosses but which
    it does not meet, or only touches, keeps the leg (the exact test against the new zone
    alone decides); a zone it crosses recomputes it."""
    far = Zone.rect("A", 20.0, 0.0, 21.0, 1.0)
    pb = Problem((0.0, 0.0), (8.0, 9.0), ((8.0, 8.0),), (far,))
    p = plan(pb)
    assert p.legs[0].waypoints == ((0.0, 0.0), (8.0, 8.0))
    fast, plain = both(p, ZoneChange(added=(new,)))
    assert key(fast) == key(plain)
    assert fast.report is not None
    assert (0 in fast.report.kept) is kept
    if not kept:
        assert fast.legs[0].waypoints != p.legs[0].waypoints
