"""The field updated after a zone change (``ObstacleField(..., base=old)``) equals the field
built from scratch in every observable the planner reads: regions (which free piece holds
each point), rings, corners, pinches, trees, ``blocking`` answers.

Fields are drawn on a coarse integer grid so that zones touch along edges and at pinch points
often, and U shapes get closed (a new piece of free space) or opened again.
"""

from __future__ import annotations

import copy

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import planner_core.field as field_mod
from planner_core import Bounds, ObstacleField, Zone

BOUNDS = Bounds(-1.0, -1.0, 13.0, 13.0)

rect = st.builds(lambda i, x, y, w, h: (f"Z{i}", x, y, x + w, y + h),
                 st.integers(0, 10**6), st.integers(0, 10), st.integers(0, 10),
                 st.integers(1, 4), st.integers(1, 4))

def _tri(i: int, a: tuple[int, int], b: tuple[int, int], c: tuple[int, int]):
    return (f"T{i}", (a, b, c))


#: triangles on the grid: tips touching tips and edges make pinch corners (free wedges of
#: 180 degrees or more), which rectangles never do
tri = st.builds(_tri, st.integers(0, 10**6),
                *[st.tuples(st.integers(0, 12), st.integers(0, 12)) for _ in range(3)]).filter(
    lambda t: (t[1][1][0] - t[1][0][0]) * (t[1][2][1] - t[1][0][1])
    != (t[1][1][1] - t[1][0][1]) * (t[1][2][0] - t[1][0][0]))
shape = st.one_of(rect, tri)

#: every integer and half-integer point of the grid, a little beyond the bounds
POINTS = [(x / 2, y / 2) for x in range(-3, 30, 1) for y in range(-3, 30, 1)]


def zone(t) -> Zone:  # type: ignore[no-untyped-def]
    if len(t) == 2:
        return Zone.polygon(t[0], [(float(x), float(y)) for x, y in t[1]])
    return Zone.rect(t[0], float(t[1]), float(t[2]), float(t[3]), float(t[4]))


def same_union(new: ObstacleField, fresh: ObstacleField) -> bool:
    """The very same components (in any order). Not always: where zones that are not
    axis-aligned overlap, the union recomputed near a change may round a vertex that the
    union of all zones keeps (both are the union as GEOS computes it)."""
    return sorted(c.wkb for c in new.components) == sorted(c.wkb for c in fresh.components)


def assert_same_regions(new: ObstacleField, fresh: ObstacleField) -> None:
    """Every point's pieces as the pieces built on the same components (exactly: the same
    numbers), and, when the union is the very same, as a fresh build's: as many pieces,
    shared with the same points (a single piece is piece 0 in both)."""
    ref = copy.copy(new)  # the same field, its pieces built: no shortcut
    ref._one_piece, ref._regions, ref._region_memo = False, None, {}
    got = new.regions_of_many(POINTS)
    assert got == ref.regions_of_many(POINTS)
    if not same_union(new, fresh):
        return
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
            zones.pop(sorted(zones)[hash(t[0]) % len(zones)])
        else:
            z = zone(t)
            zones[z.id] = z
        new = ObstacleField(tuple(zones.values()), bounds=bounds, base=old)
        fresh = ObstacleField(tuple(zones.values()), bounds=bounds)
        yield new, fresh
        old = new


U = [("U1", 2, 2, 3, 8), ("U2", 3, 2, 7, 3), ("U3", 7, 2, 8, 8)]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(shape, min_size=0, max_size=8, unique_by=lambda t: t[0]),
       st.lists(st.tuples(st.booleans(), shape), min_size=1, max_size=5),
       st.booleans())
@example([("T0", ((0, 5), (0, 8), (2, 6))), ("T1", ((0, 2), (0, 11), (1, 5)))],
         [(False, ("Z0", 0, 6, 1, 7))], False)  # the union rounded unlike a fresh one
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



RING_ARRAYS = ("edge_a", "edge_b", "edge_lo", "edge_hi", "edge_comp", "comp_edge_start",
               "comp_edge_count", "corner_xy", "corner_prev", "corner_next", "corner_comp",
               "corner_edges", "comp_bounds")


def assert_rings_as_read_afresh(new: ObstacleField) -> None:
    """The rings spliced from the base equal every ring read again (same components, same
    order), array for array; and the corners, pinches and a segment test equal a field built
    from scratch (whose components may come in another order)."""
    again = copy.copy(new)
    again._build_rings()  # every ring read, as a fresh build does
    for name in RING_ARRAYS:
        a, b = getattr(new, name), getattr(again, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    assert [c.tolist() for c in new.comp_corners] == [c.tolist() for c in again.comp_corners]
    assert new.pinch_neighbours == again.pinch_neighbours
    assert new.pinch_set == again.pinch_set and new.scale == again.scale
    assert [None if g is None else g.wkb for g in new.comp_pinches] == [
        None if g is None else g.wkb for g in again.comp_pinches]
    assert (new.pinches is None) == (again.pinches is None)
    if new.pinches is not None:
        assert new.pinches.wkb == again.pinches.wkb


def assert_segments_as_fresh(new: ObstacleField, fresh: ObstacleField) -> None:
    if not same_union(new, fresh):
        return
    pts = np.array(POINTS[::5], dtype=np.float64)
    i, j = np.triu_indices(len(pts), k=1)
    assert np.array_equal(new.clear(pts[i], pts[j]), fresh.clear(pts[i], pts[j]))
    keys = sorted(map(tuple, np.column_stack([new.corner_xy, new.corner_prev,
                                              new.corner_next]).tolist()))
    assert keys == sorted(map(tuple, np.column_stack([fresh.corner_xy, fresh.corner_prev,
                                                      fresh.corner_next]).tolist()))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(shape, min_size=0, max_size=8, unique_by=lambda t: t[0]),
       st.lists(st.tuples(st.booleans(), shape), min_size=1, max_size=5),
       st.booleans())
@example(U, [(False, ("LID", 3, 7, 7, 8)), (True, ("x", 3, 0, 0, 0))], True)
@example([("A", 2, 2, 4, 4), ("B", 4, 4, 6, 6), ("C", 8, 8, 9, 9)],
         [(False, ("D", 0, 4, 2, 6)), (False, ("E", 9, 9, 10, 10))], False)
@example([("A", 0, 0, 2, 2), ("B", 2, 2, 3, 3)], [(False, ("F", 11, 11, 14, 14))], True)
@example([("T1", ((0, 0), (4, 0), (2, 2))), ("T2", ((2, 2), (0, 4), (4, 4))), ("C", 8, 8, 9, 9)],
         [(False, ("T3", ((2, 2), (5, 1), (5, 3)))), (False, ("D", 10, 0, 11, 1))], False)
def test_updated_rings_equal_rings_read_afresh(start, steps, bounded: bool) -> None:
    saved = field_mod.SPLICE_MIN_VERTICES
    field_mod.SPLICE_MIN_VERTICES = 0  # splice whatever the size (these fields are small)
    try:
        for new, fresh in step_fields(start, steps, BOUNDS if bounded else None):
            assert_rings_as_read_afresh(new)
            assert_segments_as_fresh(new, fresh)
    finally:
        field_mod.SPLICE_MIN_VERTICES = saved


def test_rings_are_spliced_only_from_a_base_big_enough() -> None:
    """Twins: from a base of ``SPLICE_MIN_VERTICES`` ring vertices the kept components' rings
    are spliced (only the changed ones read); below it, or without a base, every ring is read;
    the same arrays either way."""
    zs = tuple(zone((f"B{i}", 3 * (i % 4), 3 * (i // 4), 3 * (i % 4) + 1, 3 * (i // 4) + 1))
               for i in range(16))
    base = ObstacleField(zs)
    assert base._vertices is not None and len(base._vertices.pts) == 64
    read: list[int] = []
    real = field_mod._ring_vertices

    def counting(comps, bounds):  # type: ignore[no-untyped-def]
        read.append(len(comps))
        return real(comps, bounds)

    saved = field_mod.SPLICE_MIN_VERTICES
    field_mod._ring_vertices = counting
    try:
        field_mod.SPLICE_MIN_VERTICES = 64
        spliced = ObstacleField((*zs, zone(("N", 0, 15, 1, 16))), base=base)
        field_mod.SPLICE_MIN_VERTICES = 65
        whole = ObstacleField((*zs, zone(("N", 0, 15, 1, 16))), base=base)
    finally:
        field_mod._ring_vertices = real
        field_mod.SPLICE_MIN_VERTICES = saved
    assert read == [1, 17]  # the new square alone, then all 17 components
    assert spliced._n_kept == whole._n_kept == 16
    for name in RING_ARRAYS:
        assert np.array_equal(getattr(spliced, name), getattr(whole, name)), name
    assert_rings_as_read_afresh(spliced)
    assert_segments_as_fresh(spliced, ObstacleField(spliced.zones))
