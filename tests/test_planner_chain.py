"""chain_legs: a stop without a route is reported unreachable, never a crash."""

from __future__ import annotations

from planner_core import Zone
from planner_core.field import ObstacleField
from planner_core.planner import _Stops, chain_legs

RING = [Zone.rect("s", 0, 0, 6, 1), Zone.rect("n", 0, 5, 6, 6), Zone.rect("w", 0, 1, 1, 5),
        Zone.rect("e", 5, 1, 6, 5)]


def test_a_sealed_stop_in_the_chain_is_skipped_and_reported() -> None:
    fld = ObstacleField(RING)
    # targets: 0 outside the ring, 1 sealed inside it, 2 outside; start and final outside
    stops = _Stops(fld, (-5.0, 0.0), ((10.0, 0.0), (3.0, 3.0), (10.0, 10.0)), (-5.0, 10.0))
    lost: list[int] = []
    legs, order, final_ok = chain_legs(stops, [3, 0, 1, 2, 4], lost)
    assert lost == [1] and order == [0, 2] and final_ok
    assert [(lg.frm, lg.to) for lg in legs] == [(None, 0), (0, 2), (2, None)]
    assert legs[1].waypoints[0] == (10.0, 0.0) and legs[1].waypoints[-1] == (10.0, 10.0)


def test_an_unreachable_final_point_ends_the_chain_at_the_last_target() -> None:
    fld = ObstacleField(RING)
    stops = _Stops(fld, (-5.0, 0.0), ((10.0, 0.0),), (3.0, 3.0))
    lost: list[int] = []
    legs, order, final_ok = chain_legs(stops, [1, 0, 2], lost)
    assert not final_ok and order == [0] and lost == [] and len(legs) == 1
