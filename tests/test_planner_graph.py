"""The field's visibility graph: incremental == from scratch, costs == the brute-force reference.

Fields are drawn on a coarse integer grid so that zones touch along edges and at pinch points
often; every comparison is exact (edge sets) or against ``tests.planner_reference``.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from planner_core import (
    Bounds,
    InvalidProblemError,
    ObstacleField,
    Problem,
    StopPaths,
    VisibilityGraph,
    Zone,
    ZoneChange,
    graph_of,
    plan,
    repair,
)
from planner_core.graph import corner_keys, updated
from tests.planner_reference import ReferenceField, check_plan

BOUNDS = Bounds(-1.0, -1.0, 13.0, 13.0)

rect = st.builds(lambda i, x, y, w, h: (f"Z{i}", x, y, x + w, y + h),
                 st.integers(0, 10**6), st.integers(0, 10), st.integers(0, 10),
                 st.integers(1, 4), st.integers(1, 4))


def zone(t: tuple[str, int, int, int, int]) -> Zone:
    return Zone.rect(t[0], float(t[1]), float(t[2]), float(t[3]), float(t[4]))


def boxes(zs: list[Zone]) -> tuple[tuple[float, float, float, float], ...]:
    return tuple(z.inflated(0.0).bounds for z in zs)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=0, max_size=8, unique_by=lambda t: t[0]),
       st.lists(st.tuples(st.booleans(), rect), min_size=1, max_size=4),
       st.booleans())
def test_incremental_graph_equals_graph_from_scratch(start: list[tuple[str, int, int, int, int]],
                                                     steps: list[tuple[bool, tuple[str, int,
                                                                                   int, int,
                                                                                   int]]],
                                                     bounded: bool) -> None:
    bounds = BOUNDS if bounded else None
    zones = {t[0]: zone(t) for t in start}
    fld = ObstacleField(tuple(zones.values()), bounds=bounds)
    g = VisibilityGraph.build(fld)
    for remove, t in steps:
        if remove and zones:
            zid = sorted(zones)[t[1] % len(zones)]
            changed = [zones.pop(zid)]
            added_only = False
        else:
            z = zone(t)
            added_only = z.id not in zones  # else a replacement: removed and added
            changed = [z] + ([zones[z.id]] if z.id in zones else [])
            zones[z.id] = z
        # the field updated from the previous one (its union recomputed only near the
        # change) equals the field built from scratch: corners, pinches, the union itself
        new = ObstacleField(tuple(zones.values()), bounds=bounds, base=g.field)
        fresh = ObstacleField(tuple(zones.values()), bounds=bounds)
        assert sorted(map(tuple, corner_keys(new).tolist())) == sorted(
            map(tuple, corner_keys(fresh).tolist()))
        assert new.pinch_set == fresh.pinch_set
        assert len(new.components) == len(fresh.components)
        assert shapely.equals(shapely.union_all(new.components),
                              shapely.union_all(fresh.components))
        if added_only:  # the general update agrees too
            assert updated(g, new, boxes(changed)).edge_set() == VisibilityGraph.build(
                fresh).edge_set()
        inc = updated(g, new, boxes(changed), added_only=added_only)
        scratch = VisibilityGraph.build(fresh)
        assert inc.edge_set() == scratch.edge_set()
        assert np.allclose(inc.weights, np.hypot(*(new.corner_xy[inc.edges[:, 0]]
                                                   - new.corner_xy[inc.edges[:, 1]]).T))
        g = inc


def test_incremental_update_tests_only_near_the_change() -> None:
    """A small zone far from most of the field: far fewer exact tests than a fresh build."""
    zs = [Zone.rect(f"B{i}{j}", 10.0 * i, 10.0 * j, 10.0 * i + 4, 10.0 * j + 4)
          for i in range(8) for j in range(8)]
    fld = ObstacleField(zs)
    g = VisibilityGraph.build(fld)
    new_zone = Zone.rect("N", 1.0, -3.0, 2.0, -2.0)
    new = ObstacleField([*zs, new_zone])
    inc = updated(g, new, boxes([new_zone]))
    scratch = VisibilityGraph.build(new)
    assert inc.edge_set() == scratch.edge_set()
    assert inc.tested < scratch.tested / 4, (inc.tested, scratch.tested)


def test_repair_derives_the_new_graph_from_the_old_one() -> None:
    zs = (Zone.rect("A", 2, 2, 4, 6), Zone.rect("B", 6, 0, 8, 4), Zone.rect("C", 4, 6, 6, 8))
    pb = Problem((0.0, 0.0), (10.0, 10.0), ((5.0, 5.0), (9.0, 1.0), (1.0, 9.0), (7.0, 7.0)),
                 zs)
    p = plan(pb)
    assert p.field_cache is not None
    old = graph_of(p.field_cache)  # built now if the plan did not need it (few blocked pairs)
    assert p.field_cache.visibility is old
    r = repair(p, ZoneChange(added=(Zone.rect("D", 8, 6, 9, 9),), removed=("B",)))
    fld = r.obstacle_field()
    assert fld.parent is not None
    inc = graph_of(fld)
    assert fld.parent is None and fld.visibility is inc
    assert inc.edge_set() == VisibilityGraph.build(ObstacleField(r.problem.zones)).edge_set()


points = st.lists(st.tuples(st.integers(-2, 26), st.integers(-2, 26)), min_size=2, max_size=6)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=1, max_size=7, unique_by=lambda t: t[0]), points,
       st.booleans())
# found by this test: a pocket closed by a point pinch (Z0 and Z2 touch at (6, 7)); the graph
# joined (0, 0) to (3, 6) through the pinch; (3, 6) to (4.5, 6.5), in the pocket, is the twin
@example([("Z0", 2, 7, 6, 8), ("Z1", 2, 2, 6, 6), ("Z2", 6, 3, 7, 7), ("Z3", 0, 5, 3, 7),
          ("Z4", 0, 0, 1, 1)], [(0, 0), (6, 12), (9, 13)], False)
def test_cost_matrix_equals_the_reference(rects: list[tuple[str, int, int, int, int]],
                                          pts: list[tuple[int, int]], bounded: bool) -> None:
    """Touching zones and pinches (integer grid), points on corners and edges (half grid)."""
    zones = [zone(t) for t in rects]
    bounds = BOUNDS if bounded else None
    fld = ObstacleField(zones, bounds=bounds)
    ref = ReferenceField(zones, bounds=bounds)
    xy = [(x / 2, y / 2) for x, y in pts]
    paths = StopPaths(graph_of(fld), xy)
    for a in range(len(xy)):
        for b in range(len(xy)):
            if not (ref.free_point(xy[a]) and ref.free_point(xy[b])):
                continue  # the planner never asks (it reports such stops unreachable)
            want = ref.shortest(xy[a], xy[b])
            got = float(paths.dist[a, b])
            if math.isinf(want):
                assert math.isinf(got), (a, b, got)
                assert paths.path(a, b) is None
                continue
            assert got == pytest.approx(want, rel=1e-9, abs=1e-9), (xy[a], xy[b], got, want)
            wps = paths.path(a, b)
            assert wps is not None and wps[0] == xy[a] and wps[-1] == xy[b]
            assert ref.leg_clear(wps), wps
            assert math.fsum(math.dist(wps[i], wps[i + 1]) for i in range(len(wps) - 1)) == \
                pytest.approx(want, rel=1e-9, abs=1e-9)


def small_city(seed: int, n_zones: int = 40, side: float = 100.0, gap: float = 0.5
               ) -> Problem:
    """A small dense city: disjoint buildings 3-12 m, at least ``gap`` apart, 6 targets."""
    rng = np.random.default_rng(seed)
    placed: list[tuple[float, float, float, float]] = []
    while len(placed) < n_zones:
        w, h = rng.uniform(3, 12, 2)
        x, y = rng.uniform(0, side - w), rng.uniform(0, side - h)
        b = (x, y, x + w, y + h)
        if any(b[0] < o[2] + gap and b[2] > o[0] - gap and b[1] < o[3] + gap
               and b[3] > o[1] - gap for o in placed):
            continue
        if (b[0] < gap and b[1] < gap) or (b[2] > side - gap and b[3] > side - gap):
            continue
        placed.append(b)
    targets: list[tuple[float, float]] = []
    while len(targets) < 6:
        x, y = (float(v) for v in rng.uniform(0, side, 2))
        if not any(o[0] - gap < x < o[2] + gap and o[1] - gap < y < o[3] + gap
                   for o in placed):
            targets.append((x, y))
    zones = tuple(Zone.rect(f"B{i}", *b) for i, b in enumerate(placed))
    return Problem((0.0, 0.0), (side, side), tuple(targets), zones,
                   bounds=Bounds(-10.0, -10.0, side + 10, side + 10), seed=seed)


@pytest.mark.parametrize("seed", [1, 2])
def test_dense_city_plan_is_exact_against_the_reference(seed: int) -> None:
    pb = small_city(seed)
    p = plan(pb)
    check_plan(p)  # every leg clear and the exact shortest path, statuses right
    assert p.status.name == "EXACT"
    assert any(not leg.straight for leg in p.legs)  # the city is in the way


def test_many_zones_are_refused_with_a_reason_not_a_hang() -> None:
    zs = tuple(Zone.rect(f"Z{i}", float(i % 150) * 3, float(i // 150) * 3,
                         float(i % 150) * 3 + 1, float(i // 150) * 3 + 1) for i in range(20_000))
    # refused up front with its reason (it returns: no hang, nothing built)
    with pytest.raises(InvalidProblemError, match="20000 zones"):
        plan(Problem((-5.0, -5.0), (500.0, 500.0), ((-2.0, 1.0),), zs))
    # its valid twin: the same kind of field within the limit plans
    few = zs[:200]
    p = plan(Problem((-5.0, -5.0), (500.0, 500.0), ((-2.0, 1.0),), few))
    assert p.status.name == "EXACT"


def test_huge_polygon_is_refused_with_a_reason() -> None:
    n = 50_000
    ang = np.linspace(0, 2 * math.pi, n, endpoint=False)
    pts = np.column_stack([50 + 40 * np.cos(ang), 50 + 40 * np.sin(ang)])
    huge = Zone.polygon("huge", pts.tolist())
    with pytest.raises(InvalidProblemError, match="50000 vertices"):
        Problem((0.0, 0.0), (100.0, 100.0), ((0.0, 100.0),), (huge,))
    # its valid twin: the same disc with fewer vertices plans around it exactly
    ang = np.linspace(0, 2 * math.pi, 400, endpoint=False)
    disc = Zone.polygon("disc", np.column_stack([50 + 40 * np.cos(ang),
                                                 50 + 40 * np.sin(ang)]).tolist())
    p = plan(Problem((0.0, 0.0), (100.0, 100.0), ((0.0, 100.0),), (disc,)))
    check_plan(p)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_ordering_on_a_complete_matrix_equals_the_lazy_ordering(seed: int) -> None:
    """The local search reading a complete cost matrix makes the same moves as the lazy one
    (obstacle-like costs: Euclidean times a symmetric factor >= 1, some unreachable pairs)."""
    from planner_core.ordering import LazyCosts, best_order

    rng = np.random.default_rng(seed)
    n = 40
    xy = rng.uniform(0, 1000, (n + 2, 2))
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    f = rng.uniform(1.0, 1.6, d.shape)
    cost = d * np.maximum(f, f.T)
    for free in (None, n + 1):  # free: the final point costs nothing (unreachable final)
        def true(i: int, j: int, free: int | None = free) -> float:
            return 0.0 if free in (i, j) else float(cost[i, j])

        lazy = LazyCosts(xy, true, free_node=free)
        full = LazyCosts(xy, true, free_node=free, matrix=cost)
        assert full.complete and not lazy.complete
        assert best_order(full, n, n, n + 1, 30, seed) == best_order(lazy, n, n, n + 1, 30, seed)


def test_horizon_count_is_a_lower_bound_on_blocked_pairs() -> None:
    from planner_core.graph import proved_blocked_pairs

    pb = small_city(1)
    fld = pb.field()
    xy = np.array([*pb.targets, pb.start, pb.final], dtype=np.float64)
    iu, ju = np.triu_indices(len(xy), k=1)
    blocked = int((~fld.clear(xy[iu], xy[ju])).sum())
    proved = proved_blocked_pairs(fld, xy)
    assert 0 < proved <= blocked
    # its twin: no zone in the way, nothing proved blocked
    assert proved_blocked_pairs(ObstacleField([]), xy) == 0


def test_vectorised_inside_test_equals_the_point_test() -> None:
    pb = small_city(2)
    fld = pb.field()
    rng = np.random.default_rng(0)
    pts = np.vstack([rng.uniform(-20, 220, (300, 2)), fld.corner_xy[:20]])
    got = fld.inside_any(pts)
    want = np.array([fld.containing((float(x), float(y))) is not None for x, y in pts])
    assert (got == want).all() and got.any() and not got.all()


def _reference_candidates(fld: ObstacleField) -> set[tuple[int, int]]:
    """Every corner pair i < j through the exact decisive tests one after the other, no
    pre-filter: not proved blocked by a horizon at either end, distinct, tangent at both."""
    from planner_core.graph import _surely_not_tangent, cull_of
    from planner_core.horizon import proved_blocked

    cull = cull_of(fld)
    xy = fld.corner_xy
    i, j = np.triu_indices(len(xy), k=1)
    i, j = i.astype(np.intp), j.astype(np.intp)
    a, b = xy[i], xy[j]
    keep = ~proved_blocked(cull.h, a, b, i) & ~proved_blocked(cull.h, b, a, j)
    keep &= ~np.all(a == b, axis=1)
    keep &= ~_surely_not_tangent(fld, i, a, b) & ~_surely_not_tangent(fld, j, b, a)
    return set(zip(i[keep].tolist(), j[keep].tolist(), strict=True))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=1, max_size=8, unique_by=lambda t: t[0]), st.booleans())
def test_block_tangency_prefilter_drops_only_what_the_exact_tests_drop(
        rects: list[tuple[str, int, int, int, int]], bounded: bool) -> None:
    """Integer rectangles: touching edges, pinches, many exactly collinear corners (the
    near-degenerate cases a single-precision pre-filter could get wrong)."""
    from planner_core.graph import _candidate_pairs, cull_of

    fld = ObstacleField([zone(t) for t in rects], bounds=BOUNDS if bounded else None)
    n = len(fld.corner_xy)
    i, j = _candidate_pairs(cull_of(fld), np.arange(n, dtype=np.intp))
    got = set(zip(i.tolist(), j.tolist(), strict=True))
    assert len(got) == len(i)  # each pair once
    assert got == _reference_candidates(fld)
    # unordered rows and a column mask: the same pairs, both ways round, restricted
    rows = np.arange(0, n, 2, dtype=np.intp)
    cols = np.zeros(n, dtype=bool)
    cols[1::3] = True
    i2, j2 = _candidate_pairs(cull_of(fld), rows, cols, ordered=False)
    want = {(a, b) for a, b in got | {(b, a) for a, b in got} if a % 2 == 0 and cols[b]}
    assert set(zip(i2.tolist(), j2.tolist(), strict=True)) == want


def test_block_tangency_prefilter_on_a_dense_city_and_polygons() -> None:
    """The same on a small dense city (open views: every row goes through the block
    pre-filter) and on non-rectangular zones (slanted edges, a concave one)."""
    from planner_core.graph import _candidate_pairs, cull_of

    tri = Zone.polygon("T", [(20.0, 20.0), (35.0, 22.0), (24.0, 37.0)])
    ell = Zone.polygon("L", [(50.0, 50.0), (70.0, 50.0), (70.0, 55.0), (56.0, 55.0),
                             (56.0, 70.0), (50.0, 70.0)])
    for fld in (small_city(3).field(), ObstacleField([tri, ell, zone(("R", 40, 10, 44, 30))])):
        n = len(fld.corner_xy)
        i, j = _candidate_pairs(cull_of(fld), np.arange(n, dtype=np.intp))
        got = set(zip(i.tolist(), j.tolist(), strict=True))
        assert got and got == _reference_candidates(fld)


def _reference_horizons(occ: object, pts: np.ndarray) -> np.ndarray:
    """``horizons`` written plainly, one point and one zone at a time (the same formulas)."""
    from planner_core.horizon import ANGLE_MARGIN, BIN_WIDTH, BINS, NEAREST_ZONES, Occluders

    assert isinstance(occ, Occluders)
    out = np.full((len(pts), BINS), math.inf)
    if occ.count == 0:
        return out
    k = min(NEAREST_ZONES, occ.count)
    assert occ.tree is not None
    _, near = occ.tree.query(pts, k=k)
    near = np.asarray(near, dtype=np.intp).reshape(len(pts), k)
    for r, (x, y) in enumerate(pts.tolist()):
        pad = 1e-9 * (1.0 + max(abs(x), abs(y)))
        for z in near[r].tolist():
            b = occ.boxes[z]
            slack = 1e-9 * (1.0 + float(np.abs(b).max()))
            if b[0] - slack <= x <= b[2] + slack and b[1] - slack <= y <= b[3] + slack:
                continue
            ref = float(np.arctan2((b[1] + b[3]) / 2 - y, (b[0] + b[2]) / 2 - x))
            v = occ.verts[z] - np.array([x, y])
            ang = np.arctan2(v[:, 1], v[:, 0]) - ref
            ang = np.where(ang > math.pi, ang - 2 * math.pi,
                           np.where(ang < -math.pi, ang + 2 * math.pi, ang))
            lo = float(ang.min()) + ref + ANGLE_MARGIN
            hi = float(ang.max()) + ref - ANGLE_MARGIN
            far = math.sqrt(float((v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]).max()))
            far = far * (1 + 1e-9) + pad
            first = math.ceil((lo + math.pi) / BIN_WIDTH)
            last = math.floor((hi + math.pi) / BIN_WIDTH) - 1
            if last < first or hi - lo >= math.pi:
                continue
            for c in range(first, last + 1):
                out[r, c % BINS] = min(out[r, c % BINS], far)
    return out


def _polygon_zones(seed: int, count: int) -> list[Zone]:
    """Convex polygons of 3 to 9 vertices (different widths in one field), and a concave one."""
    rng = np.random.default_rng(seed)
    zones = []
    for i in range(count):
        cx, cy = rng.uniform(0, 300, 2)
        r = rng.uniform(5, 25)
        ang = np.sort(rng.uniform(0, 2 * math.pi, int(rng.integers(3, 10))))
        pts = [(cx + r * math.cos(a), cy + r * math.sin(a)) for a in ang]
        zones.append(Zone.polygon(f"P{i}", pts))
    zones.append(Zone.polygon("C", [(100.0, 100.0), (130.0, 100.0), (130.0, 130.0),
                                    (115.0, 110.0), (100.0, 130.0)]))
    return zones


@pytest.mark.parametrize(("seed", "margin"), [(1, 0.0), (2, 1.5), (3, 0.0)])
def test_horizons_equal_a_zone_by_zone_reference(seed: int, margin: float) -> None:
    """The vectorised horizons (blocks of points x zones x vertices, row gathers by ``take``)
    equal, bit for bit, the same formulas applied one point and one zone at a time; also on
    fields whose convex zones have different vertex counts (padded vertex arrays)."""
    from planner_core.graph import occluders_of
    from planner_core.horizon import Occluders, horizons

    rng = np.random.default_rng(seed)
    for fld in (ObstacleField(_polygon_zones(seed, 30), margin), small_city(seed).field()):
        occ = occluders_of(fld)
        assert isinstance(occ, Occluders) and occ.count > 0
        pts = np.vstack([fld.corner_xy, rng.uniform(-20, 320, (60, 2))])
        got = horizons(occ, pts)
        assert np.isfinite(got).any()  # the twin of "no proof": some bins are proved
        assert np.array_equal(got, _reference_horizons(occ, pts))
    assert np.isinf(horizons(occluders_of(ObstacleField([])), pts)).all()


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_box_scan_finds_the_pairs_the_tree_finds(seed: int) -> None:
    """``blocking``'s two ways to list (segment, component) pairs whose boxes overlap (every
    box against every segment, or a grid of the components' boxes walked along each segment
    for many pairs) give the pairs the components' STRtree gives (then the same line-box
    test), hence the same blocked segments, on fields with touching zones and pinches."""
    import planner_core.field as field_mod

    rng = np.random.default_rng(seed)
    rects = [(f"R{k}", *(int(v) for v in rng.integers(0, 10, 2)),
              *(int(v) for v in rng.integers(1, 4, 2))) for k in range(12)]
    zs = [Zone.rect(t[0], t[1], t[2], t[1] + t[3], t[2] + t[4]) for t in rects]
    for fld in (ObstacleField(zs, bounds=BOUNDS), small_city(seed).field(),
                ObstacleField(_polygon_zones(seed, 20))):
        lo, hi = fld.comp_bounds[:, :2].min(axis=0), fld.comp_bounds[:, 2:].max(axis=0)
        xy = np.vstack([fld.corner_xy, rng.uniform(lo, hi, (20, 2))])
        i, j = np.triu_indices(len(xy), k=1)
        p, q = xy[i], xy[j]
        got: dict[str, tuple[set[tuple[int, int]], np.ndarray]] = {}
        saved = field_mod.BOX_SCAN_MAX_PAIRS
        try:
            for way, limit in (("tree", 0), ("scan", 10**12)):
                field_mod.BOX_SCAN_MAX_PAIRS = limit
                si, ci = fld._candidate_pairs(p, q, None)
                got[way] = (set(zip(si.tolist(), ci.tolist(), strict=True)), fld.clear(p, q))
        finally:
            field_mod.BOX_SCAN_MAX_PAIRS = saved
        tp = fld.tree.query(shapely.linestrings(np.stack([p, q], axis=1)))
        si, ci = fld._line_meets_box(p, q, tp[0].astype(np.intp), tp[1].astype(np.intp))
        assert got["tree"][0] == set(zip(si.tolist(), ci.tolist(), strict=True))
        assert got["scan"][0] == got["tree"][0] and got["tree"][0]
        assert np.array_equal(got["scan"][1], got["tree"][1])
        assert got["tree"][1].any() and not got["tree"][1].all()  # clear and blocked both


@pytest.mark.parametrize("seed", [1, 2])
def test_wide_horizons_give_the_same_graph_with_fewer_tests(seed: int,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """A field whose graph needs many exact tests widens its corners' horizons
    (``Cull.widen``, more zones each): the same edges, the same plan, no more tests, and
    every pair a horizon from that many zones proves blocked is blocked by the exact test.
    Its twin (a threshold the field stays below) keeps the narrow horizons."""
    import planner_core.graph as graph_mod
    from planner_core.horizon import horizons, proved_blocked

    rng = np.random.default_rng(seed)
    xy, wh = rng.uniform(0, 1000, (60, 2)), rng.uniform(20, 80, (60, 2))
    zs = tuple(Zone.rect(f"Z{k}", *xy[k], *(xy[k] + wh[k])) for k in range(60))
    targets = ((5.0, 990.0), (990.0, 5.0), (500.0, 1010.0), (1010.0, 500.0))
    pb = Problem((-20.0, -20.0), (1020.0, 1020.0), targets, zs)
    monkeypatch.setattr(graph_mod, "NEAREST_ZONES_WIDE", 59)  # more than the default 48
    got = {}
    for way, limit in (("narrow", math.inf), ("wide", 0.0)):
        monkeypatch.setattr(graph_mod, "WIDE_HORIZON_MIN_TESTS", limit)
        fld = pb.field()
        g = graph_of(fld)
        assert g.cull.wide is (way == "wide")
        got[way] = (g, plan(pb))
    narrow, wide = got["narrow"][0], got["wide"][0]
    assert wide.edge_set() == narrow.edge_set() and len(wide.edges)
    assert wide.tested <= narrow.tested  # the nearest 59 zones include the nearest 48
    assert got["wide"][1].legs == got["narrow"][1].legs
    fld = wide.field
    c = fld.corner_xy
    i, j = np.triu_indices(len(c), k=1)
    i, j = i.astype(np.intp), j.astype(np.intp)
    # the horizons themselves (the corners' add "not tangent" wedges, not blocked ones)
    hw = horizons(wide.cull.occ, c, 59)
    proved = proved_blocked(hw, c[i], c[j], i) | proved_blocked(hw, c[j], c[i], j)
    assert proved.any() and not fld.clear(c[i][proved], c[j][proved], i[proved],
                                          j[proved]).any()


def test_graph_far_above_its_estimate_falls_back_to_the_lazy_router(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """When a build's actual candidate count exceeds the sampled estimate's bound
    (``GRAPH_FALLBACK_FACTOR``; forced here with a zero bound), ``best`` routes lazily and
    builds no graph: the same tour length, every leg exact against the reference. Its twin,
    the default bound, plans the same city on the graph."""
    import planner_core.graph as graph_mod

    pb = small_city(1)
    on_graph = plan(pb)
    assert on_graph.field_cache is not None
    assert isinstance(on_graph.field_cache.visibility, VisibilityGraph)
    check_plan(on_graph)
    monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_FACTOR", 0.0)
    monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_MIN_TESTS", 0)
    lazy = plan(pb)
    assert lazy.field_cache is not None and lazy.field_cache.visibility is None
    check_plan(lazy)
    assert lazy.length == pytest.approx(on_graph.length, rel=1e-9)


def test_the_count_stops_as_soon_as_it_passes_the_bound(monkeypatch: pytest.MonkeyPatch
                                                        ) -> None:
    """``graph_if_within`` counts the candidate pairs block by block and gives up as soon
    as the running total passes the bound (review #30: memory bounded by the bound and one
    block, not by the actual count). Its twin: a bound at the actual count returns every
    pair, in the order of ``_candidate_pairs``."""
    import planner_core.graph as graph_mod
    from planner_core.graph import _candidate_pairs, _candidate_pairs_within, cull_of

    fld = small_city(2).field()
    cull = cull_of(fld)
    rows = np.arange(len(fld.corner_xy), dtype=np.intp)
    monkeypatch.setattr(graph_mod, "CHUNK_PAIRS", 500)  # many blocks
    i, j = _candidate_pairs(cull, rows)
    assert len(i) > 500
    blocks: list[int] = []
    real = graph_mod._filtered

    def counting(*args: object, **kw: object):  # type: ignore[no-untyped-def]
        for got in real(*args, **kw):  # type: ignore[arg-type]
            blocks.append(len(got[0]))
            yield got

    monkeypatch.setattr(graph_mod, "_filtered", counting)
    assert _candidate_pairs_within(cull, rows, len(i) // 10) is None
    assert len(i) // 10 < sum(blocks) < len(i) // 2  # stopped early
    blocks.clear()
    within = _candidate_pairs_within(cull, rows, len(i))
    assert within is not None and sum(blocks) == len(i)
    assert np.array_equal(within[0], i) and np.array_equal(within[1], j)


def test_a_fallback_is_remembered_for_the_same_map(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fresh build given up once (forced: a zero bound) is not counted again when the same
    map is planned again, even with the field and zones built anew (review #31): no count,
    no estimate, the same lazy plan. Its twins: another map (one building moved) is counted,
    and with the default bound the map plans on its graph."""
    import planner_core.graph as graph_mod

    monkeypatch.setattr(graph_mod, "_GAVE_UP", {})
    counts: list[int] = []
    real = graph_mod._candidate_pairs_within

    def counting(*args: object, **kw: object):  # type: ignore[no-untyped-def]
        counts.append(1)
        return real(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(graph_mod, "_candidate_pairs_within", counting)
    monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_FACTOR", 0.0)
    monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_MIN_TESTS", 0)
    first = plan(small_city(1))
    assert counts == [1] and first.field_cache is not None
    assert first.field_cache.visibility is None
    again = plan(small_city(1))  # new Zone objects, a new field: the same geometry
    assert counts == [1] and again.field_cache is not None
    assert again.field_cache.visibility is None and again.field_cache.cull is None
    assert again.legs == first.legs
    check_plan(again)
    pb = small_city(1)
    z0 = pb.zones[0]
    x0, y0, x1, y1 = z0.shape.bounds
    moved = Zone.rect(z0.id, x0, y0, x1 - 0.25, y1)
    other = plan(Problem(pb.start, pb.final, pb.targets, (moved, *pb.zones[1:]),
                         bounds=pb.bounds, seed=pb.seed))
    assert counts == [1, 1]  # a different map: counted
    check_plan(other)
    monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_FACTOR", 4.0)
    monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_MIN_TESTS", 20_000)
    on_graph = plan(small_city(1))
    assert on_graph.field_cache is not None
    assert isinstance(on_graph.field_cache.visibility, VisibilityGraph)
    assert on_graph.length == pytest.approx(first.length, rel=1e-9)


def test_a_replan_after_an_added_zone_computes_only_the_new_corners_horizons(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A re-ordering repair after a zone is added derives the graph from the old one: the
    only corner horizons computed are the new corners' (no fresh, maybe widened, horizons
    of every corner that the update would throw away: review #28), and the plan equals a
    fresh plan of the new problem. Its twin, the fresh plan, computes every corner's."""
    import planner_core.graph as graph_mod

    monkeypatch.setattr(graph_mod, "WIDE_HORIZON_MIN_TESTS", 0.0)  # widening would happen
    monkeypatch.setattr(graph_mod, "NEAREST_ZONES_WIDE", 30)
    pb = small_city(3)
    old = plan(pb)
    assert old.field_cache is not None
    assert isinstance(old.field_cache.visibility, VisibilityGraph)
    calls: list[tuple[bool, int]] = []
    real = graph_mod.corner_horizons

    def recording(occ, fld, idx=None, nearest=48):  # type: ignore[no-untyped-def]
        calls.append((idx is None, nearest))
        return real(occ, fld, idx, nearest)

    monkeypatch.setattr(graph_mod, "corner_horizons", recording)
    k = max(range(len(old.legs)), key=lambda m: len(old.legs[m].waypoints))
    (ax, ay), (bx, by) = old.legs[k].waypoints[:2]
    cx, cy = (ax + bx) / 2, (ay + by) / 2
    new = Zone.rect("NEW", cx - 0.2, cy - 0.2, cx + 0.2, cy + 0.2)
    fixed = repair(old, ZoneChange(added=(new,)), reorder=True)
    assert calls and all(not whole for whole, _ in calls), calls
    calls.clear()
    fresh = plan(Problem(pb.start, pb.final, pb.targets, (*pb.zones, new), bounds=pb.bounds,
                         seed=pb.seed))
    assert any(whole for whole, _ in calls)
    check_plan(fixed)
    assert fixed.length == pytest.approx(fresh.length, rel=1e-9)
    assert fixed.order == fresh.order


def test_paper_and_fixed_orderings_reach_the_graph_through_the_fallback(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """``paper`` and ``fixed`` legs on the graph (forced here: any lazy work counts as
    big) go through the same bound as ``best`` (review #32): above it (forced: zero) they
    are routed lazily, nothing built, the same legs' lengths, exact. Its twin, the default
    bound, builds the graph."""
    import planner_core.graph as graph_mod
    import planner_core.planner as planner_mod

    monkeypatch.setattr(graph_mod, "_GAVE_UP", {})
    monkeypatch.setattr(planner_mod, "REPAIR_GRAPH_MIN_WORK", -1)
    for ordering in ("paper", "fixed"):
        pb = replace(small_city(2), ordering=ordering)
        graph_plan = plan(pb)
        assert graph_plan.field_cache is not None
        assert isinstance(graph_plan.field_cache.visibility, VisibilityGraph)
        monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_FACTOR", 0.0)
        monkeypatch.setattr(graph_mod, "GRAPH_FALLBACK_MIN_TESTS", 0)
        lazy = plan(pb)
        monkeypatch.undo()
        monkeypatch.setattr(graph_mod, "_GAVE_UP", {})
        monkeypatch.setattr(planner_mod, "REPAIR_GRAPH_MIN_WORK", -1)
        assert lazy.field_cache is not None and lazy.field_cache.visibility is None
        check_plan(lazy)
        assert lazy.order == graph_plan.order
        assert [lg.length for lg in lazy.legs] == pytest.approx(
            [lg.length for lg in graph_plan.legs], rel=1e-9)


@pytest.mark.parametrize("seed", [1, 2])
def test_widening_adds_the_farther_zones_to_the_narrow_horizons_bit_for_bit(
        seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """``Cull.widen`` computes only the zones beyond the nearest ``NEAREST_ZONES`` and takes
    the minimum with the narrow horizons: bit-equal to the corners' horizons from all the
    ``NEAREST_ZONES_WIDE`` nearest at once. Its twin: the wide horizons do differ from the
    narrow ones (they prove more)."""
    import planner_core.graph as graph_mod
    from planner_core.graph import Cull
    from planner_core.horizon import corner_horizons

    monkeypatch.setattr(graph_mod, "NEAREST_ZONES_WIDE", 70)
    rng = np.random.default_rng(seed)
    xy, wh = rng.uniform(0, 1000, (90, 2)), rng.uniform(20, 80, (90, 2))
    zs = [Zone.rect(f"Z{k}", *xy[k], *(xy[k] + wh[k])) for k in range(90)]
    fld = ObstacleField(zs, bounds=Bounds(-100.0, -100.0, 1200.0, 1200.0))
    cull = Cull(fld)
    narrow = cull.h.copy()
    cull.widen()
    assert cull.wide
    assert np.array_equal(cull.h, corner_horizons(cull.occ, fld, nearest=70))
    assert not np.array_equal(cull.h, narrow) and (cull.h <= narrow).all()
