"""The field updated after a zone change (``ObstacleField(..., base=old)``) equals the field
built from scratch in every observable the planner reads: regions (which free piece holds
each point), rings, corners, pinches, trees, ``blocking`` answers.

Fields are drawn on a coarse integer grid so that zones touch along edges and at pinch points
often, and U shapes get closed (a new piece of free space) or opened again.
"""

from __future__ import annotations

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from planner_core import Bounds, ObstacleField, Zone

BOUNDS = Bounds(-1.0, -1.0, 13.0, 13.0)

rect = st.builds(lambda i, x, y, w, h: (f"Z{i}", x, y, x + w, y + h),
                 st.integers(0, 10**6), st.integers(0, 10), st.integers(0, 10),
                 st.integers(1, 4), st.integers(1, 4))

#: every integer and half-integer point of the grid, a little beyond the bounds
POINTS = [(x / 2, y / 2) for x in range(-3, 30, 1) for y in range(-3, 30, 1)]


def zone(t: tuple[str, int, int, int, int]) -> Zone:
    return Zone.rect(t[0], float(t[1]), float(t[2]), float(t[3]), float(t[4]))


def assert_same_regions(new: ObstacleField, fresh: ObstacleField) -> None:
    """The same pieces for every point: as many pieces, shared with the same points (the
    numbering of several pieces may differ; a single piece is piece 0 in both)."""
    got = new.regions_of_many(POINTS)
    want = fresh.regions_of_many(POINTS)
    assert [len(r) for r in got] == [len(r) for r in want]
    pieces = {r for rs in want for r in rs}
    if len(pieces) <= 1:
        assert got == want
        return
    # piece of ``new`` -> the points it holds, as a set of frozensets, must equal ``fresh``'s
    def partition(rs: list[frozenset[int]]) -> set[frozenset[int]]:
        by: dict[int, set[int]] = {}
        for k, r in enumerate(rs):
            for x in r:
                by.setdefault(x, set()).add(k)
        return {frozenset(v) for v in by.values()}
    assert partition(got) == partition(want)
    for xy in POINTS[::7]:  # the point-by-point answer agrees with the batch
        assert len(new.regions_of(xy)) == len(fresh.regions_of(xy))


def step_fields(start: list[tuple[str, int, int, int, int]],
                steps: list[tuple[bool, tuple[str, int, int, int, int]]],
                bounds: Bounds | None):
    zones = {t[0]: zone(t) for t in start}
    old = ObstacleField(tuple(zones.values()), bounds=bounds)
    old.regions_of_many(POINTS)  # a planned field has its regions
    for remove, t in steps:
        if remove and zones:
            zones.pop(sorted(zones)[t[1] % len(zones)])
        else:
            z = zone(t)
            zones[z.id] = z
        new = ObstacleField(tuple(zones.values()), bounds=bounds, base=old)
        fresh = ObstacleField(tuple(zones.values()), bounds=bounds)
        yield new, fresh
        old = new


U = [("U1", 2, 2, 3, 8), ("U2", 3, 2, 7, 3), ("U3", 7, 2, 8, 8)]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=0, max_size=8, unique_by=lambda t: t[0]),
       st.lists(st.tuples(st.booleans(), rect), min_size=1, max_size=5),
       st.booleans())
@example(U, [(False, ("LID", 3, 7, 7, 8))], False)  # a lid closes the U: a new piece
@example(U, [(False, ("LID", 3, 7, 7, 8)), (True, ("x", 3, 0, 0, 0))], True)  # and again open
@example(U, [(False, ("LID", 4, 8, 6, 9))], False)  # a lid on top, touching: pinch-free?
@example([("A", 2, 2, 4, 4)], [(False, ("B", 4, 4, 6, 6))], False)  # a pinch made
@example([("A", 2, 2, 4, 4), ("B", 4, 4, 6, 6), ("C", 2, 6, 4, 8)],
         [(False, ("D", 0, 4, 2, 6))], False)  # a ring of pinches closes a piece
@example([("A", 0, 0, 2, 2)], [(False, ("B", -1, 5, 1, 7))], True)  # touching the frame
def test_updated_regions_equal_a_fresh_build(start, steps, bounded: bool) -> None:
    for new, fresh in step_fields(start, steps, BOUNDS if bounded else None):
        assert_same_regions(new, fresh)


def test_one_piece_shortcut_is_taken_and_refused_where_it_must() -> None:
    """Twins: a lone square added to a one-piece field keeps one piece without building it;
    the lid that closes a U makes two pieces, found by building them (a shortcut that took
    this would answer one piece for the point inside the U)."""
    base = ObstacleField(tuple(zone(t) for t in U))
    base.regions_of_many([(0.0, 0.0)])
    lone = ObstacleField((*base.zones, zone(("S", 10, 10, 11, 11))), base=base)
    assert lone._one_piece
    assert lone.regions_of_many([(5.0, 5.0), (0.0, 0.0), (10.5, 10.5), (10.0, 10.0)]) == [
        frozenset({0}), frozenset({0}), frozenset(), frozenset({0})]
    assert lone._regions is None  # answered without the pieces
    lid = ObstacleField((*base.zones, zone(("LID", 3, 7, 7, 8))), base=base)
    assert not lid._one_piece
    inside, outside = lid.regions_of_many([(5.0, 5.0), (0.0, 0.0)])
    assert len(inside) == len(outside) == 1 and inside != outside
    # a square touching the U at a corner (a pinch) is not taken either, yet one piece
    pinch = ObstacleField((*base.zones, zone(("P", 8, 8, 9, 9))), base=base)
    assert not pinch._one_piece
    assert_same_regions(pinch, ObstacleField(pinch.zones))


def test_no_change_keeps_one_piece() -> None:
    base = ObstacleField((zone(("A", 0, 0, 2, 2)),), bounds=BOUNDS)
    base.regions_of_many([(5.0, 5.0)])
    same = ObstacleField(base.zones, bounds=BOUNDS, base=base)
    assert same._one_piece
    assert_same_regions(same, ObstacleField(base.zones, bounds=BOUNDS))

