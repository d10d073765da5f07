"""The exact cuts of the large-field graph build (session 9, issue 16): each gives the very
answer of the code it shortcuts, compared on seeded fields with touching zones and pinches."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import planner_core.field as field_mod
from planner_core import Bounds, ObstacleField, Problem, Zone, plan
from planner_core.graph import VisibilityGraph
from tests.test_planner_graph import _polygon_zones, small_city

rect = st.builds(lambda i, x, y, w, h: (f"Z{i}", x, y, x + w, y + h),
                 st.integers(0, 10**6), st.integers(0, 10), st.integers(0, 10),
                 st.integers(1, 4), st.integers(1, 4))


def _zone(t: tuple[str, int, int, int, int]) -> Zone:
    return Zone.rect(t[0], float(t[1]), float(t[2]), float(t[3]), float(t[4]))


def _segments(fld: ObstacleField, rng: np.random.Generator, extra: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every corner pair (both ways round), corners to free and blocked points (integer
    points too: collinear with edges, on boundaries), and point pairs."""
    xy = fld.corner_xy
    n = len(xy)
    lo = np.minimum(xy.min(axis=0, initial=0.0), 0.0) - 2 if n else np.zeros(2) - 2
    hi = xy.max(axis=0, initial=12.0) + 2 if n else np.full(2, 14.0)
    pts = np.vstack([rng.uniform(lo, hi, (extra, 2)),
                     np.round(rng.uniform(lo, hi, (extra, 2)))])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    keep = (i != j).ravel()
    ci, cj = i.ravel()[keep].astype(np.intp), j.ravel()[keep].astype(np.intp)
    k = rng.integers(0, max(n, 1), len(pts)).astype(np.intp)
    none = np.full(len(pts), -1, dtype=np.intp)
    p = np.vstack([xy[ci], xy[k] if n else pts, pts, pts])
    q = np.vstack([xy[cj], pts, xy[k] if n else pts, pts[::-1]])
    pc = np.concatenate([ci, k if n else none, none, none])
    qc = np.concatenate([cj, none, k if n else none, none])
    return p, q, pc.astype(np.intp), qc.astype(np.intp)


Pairs = tuple[np.ndarray, np.ndarray]


def _both_ways(fld: ObstacleField, p: np.ndarray, q: np.ndarray, pc: np.ndarray,
               qc: np.ndarray) -> tuple[Pairs, Pairs, int]:
    """``blocking`` with the convex-cone cut and without it (every pair through the edge
    tests), and how many pairs the cut decided."""
    got = fld.blocking(p, q, pc, qc)
    seg_i, comp_i = fld._candidate_pairs(p, q, None)
    cc = fld.corner_comp
    own_p = (pc.take(seg_i) >= 0) & (cc.take(np.maximum(pc.take(seg_i), 0)) == comp_i)
    own_q = (qc.take(seg_i) >= 0) & (cc.take(np.maximum(qc.take(seg_i), 0)) == comp_i)
    cut = int((fld.convex_alone().take(comp_i) & (own_p != own_q)).sum()) if len(cc) else 0
    with pytest.MonkeyPatch.context() as m:
        m.setattr(field_mod, "CONVEX_CONE_CUT", False)
        want = fld.blocking(p, q, pc, qc)
    return got, want, cut


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=1, max_size=8, unique_by=lambda t: t[0]), st.booleans(),
       st.integers(0, 2**32 - 1))
@example([("A", 0, 0, 2, 2), ("B", 2, 2, 4, 4), ("C", 6, 0, 8, 3)], True, 0)  # a pinch
@example([("A", 0, 0, 3, 3), ("B", 1, 1, 5, 2), ("C", 7, 7, 9, 9)], False, 1)  # overlap
def test_convex_cone_cut_gives_the_edge_tests_answer(
        rects: list[tuple[str, int, int, int, int]], bounded: bool, seed: int) -> None:
    """Integer rectangles (touching edges, pinches, overlaps, exactly collinear corners) and
    the bounds' frame: ``blocking`` returns the same (segment, component) pairs, in the same
    order, with and without the cut."""
    fld = ObstacleField([_zone(t) for t in rects],
                        bounds=Bounds(-1.0, -1.0, 13.0, 13.0) if bounded else None)
    p, q, pc, qc = _segments(fld, np.random.default_rng(seed), 30)
    (gs, gc), (ws, wc), _ = _both_ways(fld, p, q, pc, qc)
    assert np.array_equal(gs, ws) and np.array_equal(gc, wc)


@pytest.mark.parametrize("margin", [0.0, 1.5])
def test_convex_cone_cut_on_polygons_and_a_dense_city(margin: float) -> None:
    """Slanted convex polygons (rounded by a margin: many nearly straight corners), a concave
    zone, a small dense city: the same pairs; and the cut did decide pairs, some blocked and
    some clear (its twin: a concave or pinched component is never cut)."""
    rng = np.random.default_rng(7)
    for fld in (ObstacleField(_polygon_zones(3, 25), margin), small_city(2).field()):
        p, q, pc, qc = _segments(fld, rng, 200)
        (gs, gc), (ws, wc), cut = _both_ways(fld, p, q, pc, qc)
        assert np.array_equal(gs, ws) and np.array_equal(gc, wc)
        assert cut > 100 and len(gs) > 100
    concave = ObstacleField([Zone.polygon("C", [(0.0, 0.0), (30.0, 0.0), (30.0, 30.0),
                                                (15.0, 10.0), (0.0, 30.0)])])
    pinched = ObstacleField([Zone.rect("A", 0.0, 0.0, 2.0, 2.0),
                             Zone.rect("B", 2.0, 2.0, 4.0, 4.0)])
    single = ObstacleField([Zone.rect("A", 0.0, 0.0, 2.0, 2.0)])
    assert not concave.convex_alone().any()
    assert not pinched.convex_alone().any()
    assert single.convex_alone().all()


@pytest.mark.parametrize("seed", [1, 2])
def test_graph_and_plan_unchanged_by_the_convex_cone_cut(seed: int,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """A sparse field of overlapping and isolated rectangles: the graph's edge array and the
    plan (order, every leg's waypoints) are the same with and without the cut."""
    rng = np.random.default_rng(seed)
    xy, wh = rng.uniform(0, 600, (120, 2)), rng.uniform(10, 60, (120, 2))
    zs = [Zone.rect(f"Z{k}", *xy[k], *(xy[k] + wh[k])) for k in range(120)]
    shapes = [z.inflated(0.0) for z in zs]
    free = [(float(x), float(y)) for x, y in rng.uniform(0, 660, (60, 2))
            if not any(g.covers(shapely.Point(x, y)) for g in shapes)][:12]
    problem = Problem(start=(-5.0, -5.0), final=(680.0, 680.0), targets=tuple(free),
                      zones=tuple(zs))
    got_g = VisibilityGraph.build(ObstacleField(zs))
    got = plan(problem)
    with monkeypatch.context() as m:
        m.setattr(field_mod, "CONVEX_CONE_CUT", False)
        want_g = VisibilityGraph.build(ObstacleField(zs))
        want = plan(problem)
    assert len(got_g.edges) > 100
    assert np.array_equal(got_g.edges, want_g.edges)
    assert got.order == want.order and math.isclose(got.length, want.length, rel_tol=0.0)
    assert [lg.waypoints for lg in got.legs] == [lg.waypoints for lg in want.legs]


def test_reverse_direction_bin_by_a_shift() -> None:
    """``bins_and_lengths``: the reverse segment's bin is the forward bin shifted by half
    the bins (``proved_blocked_by(reverse=True)``), the same as its own arctan2 bin on random
    segments; on exactly axis-aligned and diagonal integer segments (directions on bin
    boundaries) at most the adjacent bin, and ``proved_blocked_by`` then agrees with
    ``proved_blocked`` on a small dense city's corner pairs."""
    from planner_core.graph import cull_of
    from planner_core.horizon import (
        BINS,
        bins_and_lengths,
        proved_blocked,
        proved_blocked_by,
    )

    rng = np.random.default_rng(3)
    a, b = rng.uniform(-500, 500, (20_000, 2)), rng.uniform(-500, 500, (20_000, 2))
    fwd, length = bins_and_lengths(a, b)
    back, length_back = bins_and_lengths(b, a)
    assert np.array_equal((fwd + BINS // 2) & (BINS - 1), back)
    assert np.array_equal(length, length_back)
    steps = np.array([(1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (3, -3), (-2, -2)],
                     dtype=np.float64)
    a = rng.integers(-50, 50, (len(steps) * 50, 2)).astype(np.float64)
    b = a + np.repeat(steps, 50, axis=0) * rng.integers(1, 9, (len(a), 1))
    fwd, _ = bins_and_lengths(a, b)
    back, _ = bins_and_lengths(b, a)
    off = (((fwd + BINS // 2) & (BINS - 1)) - back + 1) % BINS - 1
    assert set(off.tolist()) <= {-1, 0, 1}
    fld = small_city(4).field()
    cull = cull_of(fld)
    xy = fld.corner_xy
    i, j = np.triu_indices(len(xy), k=1)
    i, j = i.astype(np.intp), j.astype(np.intp)
    p, q = xy[i], xy[j]
    bins, length = bins_and_lengths(p, q)
    got = proved_blocked_by(cull.h, j, bins, length, reverse=True)
    want = proved_blocked(cull.h, q, p, j)
    assert got.any() and not got.all()
    assert np.array_equal(got, want)
    assert np.array_equal(proved_blocked_by(cull.h, i, bins, length),
                          proved_blocked(cull.h, p, q, i))


def test_convex_cone_cut_sends_near_edge_segments_to_the_exact_test() -> None:
    """A segment leaving a square's corner a hair's breadth into it (the cone cannot decide:
    GEOS finds it through the interior) is blocked; its twin, a hair's breadth outside along
    the same edge, is clear; a segment along the edge itself is clear (boundary only). The
    same with and without the cut."""
    fld = ObstacleField([Zone.rect("S", 0.0, 0.0, 10.0, 10.0)])
    k = int(np.flatnonzero(np.all(fld.corner_xy == (0.0, 0.0), axis=1))[0])
    p = np.zeros((3, 2))
    q = np.array([(20.0, 2e-12), (20.0, -2e-12), (20.0, 0.0)])
    pc = np.full(3, k, dtype=np.intp)
    qc = np.full(3, -1, dtype=np.intp)
    (gs, _), (ws, _), cut = _both_ways(fld, p, q, pc, qc)
    assert cut == 3
    assert gs.tolist() == ws.tolist() == [0]


def _horizons_both_paths(fld: ObstacleField, pts: np.ndarray, nearest: int, skip: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """The horizons by the box path (``Occluders.all_boxes``) and by the vertex path."""
    from planner_core.graph import occluders_of
    from planner_core.horizon import horizons

    occ = occluders_of(fld)
    assert occ.all_boxes
    fast = horizons(occ, pts, nearest, skip)
    occ.all_boxes = False
    try:
        slow = horizons(occ, pts, nearest, skip)
    finally:
        occ.all_boxes = True
    return fast, slow


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=1, max_size=12, unique_by=lambda t: t[0]),
       st.integers(0, 2**32 - 1))
@example([("A", 0, 0, 2, 2), ("B", 2, 2, 4, 4), ("C", 6, 0, 8, 3)], 0)  # a pinch
@example([("A", 0, 0, 3, 3), ("B", 1, 1, 5, 2), ("C", 3, 0, 5, 1)], 1)  # overlap, touching
def test_box_horizons_equal_the_vertex_path(zones: list[tuple[str, int, int, int, int]],
                                            seed: int) -> None:
    """The box path of ``horizons`` gives the vertex path's horizons bit for bit: from the
    corners, from integer points (on the boxes' edges and their lines, inside boxes) and from
    random ones; all zones, and the far part only (``skip``, as the widening asks)."""
    fld = ObstacleField([_zone(t) for t in zones])
    rng = np.random.default_rng(seed)
    pts = np.vstack([fld.corner_xy, np.round(rng.uniform(-3, 17, (40, 2))),
                     rng.uniform(-3, 17, (40, 2))])
    for nearest, skip in ((48, 0), (256, 2), (3, 1)):
        fast, slow = _horizons_both_paths(fld, pts, nearest, skip)
        assert np.array_equal(fast, slow)
    assert np.isfinite(fast).any() or len(zones) <= 1  # some bins proved (not a vacuous test)


def test_box_horizons_on_the_benchmark_fields_and_which_fields_take_them() -> None:
    """The box path equals the vertex path on a sparse field (without and with a margin:
    boxes stay boxes), and a small dense city; fields with a non-rectangular convex zone (a
    diamond, polygons) take the vertex path, their box-only twins the box path."""
    from planner_core.graph import occluders_of

    boxes = [Zone.rect(f"R{i}", 37.0 * i % 300, 53.0 * i % 300, 37.0 * i % 300 + 20.0 + i % 7,
                       53.0 * i % 300 + 25.0 + i % 5) for i in range(60)]
    for fld in (ObstacleField(boxes), ObstacleField(boxes, 1.5), small_city(2).field()):
        fast, slow = _horizons_both_paths(fld, fld.corner_xy, 256, 0)
        assert np.array_equal(fast, slow) and np.isfinite(fast).sum() > len(fast)
        assert occluders_of(fld).all_boxes
    diamond = Zone.polygon("D", [(400.0, 390.0), (410.0, 400.0), (400.0, 410.0),
                                 (390.0, 400.0)])
    assert not occluders_of(ObstacleField([*boxes, diamond])).all_boxes
    assert occluders_of(ObstacleField(boxes)).all_boxes
    assert not occluders_of(ObstacleField(_polygon_zones(1, 10))).all_boxes


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_grouped_nearest_zones_equal_the_tree_query(seed: int) -> None:
    """The widening's nearest zones found per grid cell of points (``_grouped_nearest``) are
    the tree query's, rank ``skip`` to ``k - 1``, row by row (random points: no distance
    ties), on uniform and on clustered points (cells of very different radii), and the
    widened horizons are bit for bit the tree's."""
    import planner_core.horizon as hz
    from planner_core.graph import occluders_of

    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 2000, (400, 2))
    wh = rng.uniform(5, 60, (400, 2))
    fld = ObstacleField([Zone.rect(f"Z{i}", *xy[i], *(xy[i] + wh[i])) for i in range(400)])
    occ = occluders_of(fld)
    clustered = np.vstack([rng.normal(c, s, (150, 2)) for c, s in
                           (((300.0, 300.0), 5.0), ((1500.0, 900.0), 200.0))])
    for pts in (fld.corner_xy, clustered, rng.uniform(-500, 2500, (700, 2))):
        for k, skip in ((256, 48), (150, 0), (400, 399)):
            got = hz._grouped_nearest(occ, pts, k, skip)
            _, near = occ.tree.query(pts, k=k)  # type: ignore[union-attr]
            assert got.shape == (len(pts), k - skip)
            assert (np.sort(got, axis=1) == np.sort(near[:, skip:], axis=1)).all()
    pts = fld.corner_xy
    assert len(pts) >= hz.GROUPED_MIN_POINTS
    wide = hz.horizons(occ, pts, 256, skip=48)
    old = hz.GROUPED_MIN_ZONES
    hz.GROUPED_MIN_ZONES = 10**9  # the tree query for every point
    try:
        assert np.array_equal(wide, hz.horizons(occ, pts, 256, skip=48))
    finally:
        hz.GROUPED_MIN_ZONES = old
    assert np.isfinite(wide).any()


def test_widened_graph_and_plan_unchanged_by_the_box_path_and_grouped_query(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A sparse field of 300 rectangles (overlapping, touching one another), widened: the
    graph's edge array, its tested count and the plan (order, every leg) are the same with
    the box path and the grouped nearest-zone query as with the vertex path and the tree."""
    import planner_core.graph as graph_mod
    import planner_core.horizon as hz

    rng = np.random.default_rng(7)
    xy, wh = rng.uniform(0, 1500, (300, 2)), rng.uniform(10, 60, (300, 2))
    xy[1] = xy[0] + wh[0]  # a pinch: corner to corner
    xy[3] = (xy[2][0] + wh[2][0], xy[2][1])  # edge to edge
    zs = [Zone.rect(f"Z{k}", *xy[k], *(xy[k] + wh[k])) for k in range(300)]
    shapes = [z.inflated(0.0) for z in zs]
    free = [(float(x), float(y)) for x, y in rng.uniform(0, 1560, (60, 2))
            if not any(g.covers(shapely.Point(x, y)) for g in shapes)][:10]
    problem = Problem(start=(-5.0, -5.0), final=(1580.0, 1580.0), targets=tuple(free),
                      zones=tuple(zs))
    monkeypatch.setattr(graph_mod, "WIDE_HORIZON_MIN_TESTS", 0)
    out = []
    for new in (True, False):
        with monkeypatch.context() as m:
            if not new:
                m.setattr(hz, "_all_boxes", lambda verts, boxes: False)
                m.setattr(hz, "GROUPED_MIN_ZONES", 10**9)
            fld = problem.field()
            g = graph_mod.graph_of(fld)
            assert g.cull.wide and g.cull.occ.all_boxes is new
            assert len(fld.corner_xy) >= hz.GROUPED_MIN_POINTS
            out.append((g, plan(problem)))
    (got_g, got), (want_g, want) = out
    assert len(got_g.edges) > 1000
    assert np.array_equal(got_g.edges, want_g.edges) and got_g.tested == want_g.tested
    assert got.order == want.order and math.isclose(got.length, want.length, rel_tol=0.0)
    assert [lg.waypoints for lg in got.legs] == [lg.waypoints for lg in want.legs]


def test_stop_paths_unchanged_by_widened_stop_horizons(monkeypatch: pytest.MonkeyPatch
                                                       ) -> None:
    """On a widened graph the stops' horizons are widened too (fewer stop-corner exact
    tests): every distance and every path between the stops equal those with the stops'
    narrow horizons (the twin: the same graph marked not widened)."""
    import planner_core.graph as graph_mod

    rng = np.random.default_rng(11)
    xy, wh = rng.uniform(0, 1500, (300, 2)), rng.uniform(10, 60, (300, 2))
    xy[1] = xy[0] + wh[0]  # a pinch
    zs = [Zone.rect(f"Z{k}", *xy[k], *(xy[k] + wh[k])) for k in range(300)]
    fld = ObstacleField(zs)
    monkeypatch.setattr(graph_mod, "WIDE_HORIZON_MIN_TESTS", 0)
    g = graph_mod.graph_of(fld)
    assert g.cull.wide
    stops = [(float(x), float(y)) for x, y in rng.uniform(-10, 1560, (60, 2))
             if fld.regions_of((float(x), float(y)))][:16]
    stops.append((float(xy[0][0] + wh[0][0]), float(xy[0][1] + wh[0][1])))  # at the pinch
    wide = graph_mod.StopPaths(g, stops)
    g.cull.wide = False
    try:
        narrow = graph_mod.StopPaths(g, stops)
    finally:
        g.cull.wide = True
    assert np.isfinite(wide.dist).sum() > len(stops)
    assert np.array_equal(wide.dist, narrow.dist)
    assert np.array_equal(wide.straight, narrow.straight)
    s = len(stops)
    assert [wide.path(a, b) for a in range(s) for b in range(s)] == [
        narrow.path(a, b) for a in range(s) for b in range(s)]


def _frame_both_ways(fld: ObstacleField, p: np.ndarray, q: np.ndarray, pc: np.ndarray,
                     qc: np.ndarray) -> tuple[Pairs, Pairs]:
    """``blocking`` with the frame cut (``FRAME_CUT``) and without it."""
    got = fld.blocking(p, q, pc, qc)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(field_mod, "FRAME_CUT", False)
        want = fld.blocking(p, q, pc, qc)
    return got, want


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=1, max_size=8, unique_by=lambda t: t[0]),
       st.sampled_from([(-1.0, -1.0, 13.0, 13.0), (0.0, 0.0, 12.0, 12.0),
                        (-3.0, -2.0, 20.0, 21.0)]),
       st.integers(0, 2**32 - 1))
@example([("A", 0, 0, 2, 2), ("B", 2, 2, 4, 4), ("C", 6, 0, 8, 3)], (-1.0, -1.0, 13.0, 13.0),
         0)  # a pinch between zones, the frame alone
@example([("A", 0, 0, 2, 2), ("C", 6, 6, 8, 8)], (2.0, 2.0, 12.0, 12.0), 1)  # pinch at frame
@example([("A", 0, 0, 2, 2), ("C", 6, 6, 8, 8)], (-1.0, -1.0, 13.0, 13.0), 2)  # its twin
def test_frame_cut_gives_the_same_blocking(rects: list[tuple[str, int, int, int, int]],
                                           box: tuple[float, float, float, float],
                                           seed: int) -> None:
    """Integer rectangles inside, across and touching the bounds (the frame alone, merged
    with a zone, or pinched at a corner), segments between corners, integer points (on the
    bounds' edges and their lines) and random points inside and outside the bounds:
    ``blocking`` returns the same (segment, component) pairs with and without the frame cut."""
    fld = ObstacleField([_zone(t) for t in rects], bounds=Bounds(*box))
    p, q, pc, qc = _segments(fld, np.random.default_rng(seed), 30)
    b = fld.bounds
    assert b is not None
    # segments along the bounds' edges and from a corner of the bounds
    edge = np.array([[b.xmin, b.ymin], [b.xmax, b.ymin], [b.xmax, b.ymax], [b.xmin, b.ymax]])
    none = np.full(4, -1, dtype=np.intp)
    p, q = np.vstack([p, edge]), np.vstack([q, np.roll(edge, 1, axis=0)])
    pc, qc = np.concatenate([pc, none]), np.concatenate([qc, none])
    (gs, gc), (ws, wc) = _frame_both_ways(fld, p, q, pc, qc)
    assert np.array_equal(gs, ws) and np.array_equal(gc, wc)


def test_frame_alone_only_when_no_zone_touches_it() -> None:
    """The frame is alone (the cut applies) for zones strictly inside the bounds (or wholly
    outside them); a zone touching the bounds' edge, one crossing it and one meeting it at a
    vertex (a pinch) merge with or pinch the frame (no cut); without bounds, no frame."""
    inside = [Zone.rect("A", 1.0, 1.0, 3.0, 3.0)]
    bounds = Bounds(0.0, 0.0, 10.0, 10.0)
    alone = ObstacleField(inside, bounds=bounds)
    f = alone.frame_alone()
    assert f >= 0 and alone.comp_pinches[f] is None
    for z in (Zone.rect("E", 0.0, 4.0, 2.0, 6.0), Zone.rect("X", 8.0, 8.0, 12.0, 9.0),
              Zone.polygon("P", [(5.0, 0.0), (6.0, 1.0), (5.0, 2.0), (4.0, 1.0)])):
        assert ObstacleField([*inside, z], bounds=bounds).frame_alone() == -1
    # a zone wholly outside the bounds lies inside the frame: the frame is still alone
    outside = Zone.rect("O", -2.0, -2.0, 0.0, 0.0)
    assert ObstacleField([*inside, outside], bounds=bounds).frame_alone() >= 0
    assert ObstacleField(inside).frame_alone() == -1
    # a segment inside the bounds is clear of the frame, one leaving them is blocked by it
    p = np.array([[0.0, 5.0], [5.0, 5.0]])
    q = np.array([[0.0, 9.0], [11.0, 5.0]])
    none = np.full(2, -1, dtype=np.intp)
    assert alone.clear(p, q, none, none).tolist() == [True, False]
    # the pinch between the frame and a diamond's vertex on the bounds' edge: the segments
    # along the edge through it, and beside it, give the same pairs with and without the cut
    diamond = Zone.polygon("P", [(5.0, 0.0), (6.0, 1.0), (5.0, 2.0), (4.0, 1.0)])
    pinched = ObstacleField([*inside, diamond], bounds=bounds)
    p = np.array([[0.0, 0.0], [5.0, 0.0], [3.0, 0.0], [7.0, 0.0]])
    q = np.array([[10.0, 0.0], [5.0, 5.0], [5.0, 0.0], [10.0, 0.0]])
    none = np.full(4, -1, dtype=np.intp)
    (gs, gc), (ws, wc) = _frame_both_ways(pinched, p, q, none, none)
    assert np.array_equal(gs, ws) and np.array_equal(gc, wc)
    assert pinched.clear(p, q, none, none).tolist() == [False, False, True, True]
