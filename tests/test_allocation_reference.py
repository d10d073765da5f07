"""The allocation's cost matrix (``obstacle_costs``) against references, entry for entry.

- On random fields drawn on a coarse integer grid (zones touching along edges and at pinch
  points, pockets sealed by touching zones, bounds flush with zones), with points on corners,
  on edges, inside zones, outside the bounds and repeated: every entry equals the brute-force
  shortest path of ``tests.planner_reference`` (shapely only), ``inf`` exactly where it is.
- On the benchmark's own instances (``benchmarks.bench_allocation.instance``): every entry
  equals the plain full-visibility-graph baseline of the benchmark (``plain_costs``), which is
  itself checked against the brute-force reference on the grid fields.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from benchmarks.bench_allocation import compare, instance, plain_costs
from fleet.services.allocation import obstacle_costs, points_of
from planner_core import Bounds, ObstacleField, Zone
from tests.planner_reference import ReferenceField

BOUNDS = Bounds(-1.0, -1.0, 13.0, 13.0)

rect = st.builds(lambda i, x, y, w, h: (f"Z{i}", x, y, x + w, y + h),
                 st.integers(0, 10**6), st.integers(0, 10), st.integers(0, 10),
                 st.integers(1, 4), st.integers(1, 4))
#: half-grid points from outside the bounds to beyond the zones, repeats allowed
points = st.lists(st.tuples(st.integers(-4, 28), st.integers(-4, 28)), min_size=2, max_size=7)

#: a pocket sealed by zones touching at a corner: (4.5, 6.5) inside it, (0, 0) outside;
#: (3, 6) lies on the pocket's rim (the case StopPaths once joined through the pinch)
POCKET = [("Z0", 2, 7, 6, 8), ("Z1", 2, 2, 6, 6), ("Z2", 6, 3, 7, 7), ("Z3", 0, 5, 3, 7),
          ("Z4", 0, 0, 1, 1)]


def zone(t: tuple[str, int, int, int, int]) -> Zone:
    return Zone.rect(t[0], float(t[1]), float(t[2]), float(t[3]), float(t[4]))


def reference_matrix(ref: ReferenceField, xy: list[tuple[float, float]]) -> np.ndarray:
    n = len(xy)
    out = np.full((n, n), math.inf)
    for a in range(n):
        for b in range(a, n):
            out[a, b] = out[b, a] = ref.shortest(xy[a], xy[b])
    return out


def assert_same(got: np.ndarray, want: np.ndarray, xy: list[tuple[float, float]]) -> None:
    assert got.shape == want.shape
    for a in range(len(xy)):
        for b in range(len(xy)):
            g, w = float(got[a, b]), float(want[a, b])
            if math.isinf(w):
                assert math.isinf(g), (xy[a], xy[b], g)
            else:
                assert g == pytest.approx(w, rel=1e-9, abs=1e-9), (xy[a], xy[b], g, w)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(rect, min_size=1, max_size=7, unique_by=lambda t: t[0]), points,
       st.booleans())
# the sealed pocket: in-pocket points join each other and nothing outside
@example(POCKET, [(0, 0), (9, 13), (6, 12), (9, 13), (8, 12)], False)
@example(POCKET, [(0, 0), (6, 12), (9, 13), (20, 20), (-4, -4)], True)
def test_cost_matrix_equals_the_brute_force_reference(
        rects: list[tuple[str, int, int, int, int]], pts: list[tuple[int, int]],
        bounded: bool) -> None:
    zones = [zone(t) for t in rects]
    bounds = BOUNDS if bounded else None
    xy = [(x / 2, y / 2) for x, y in pts]
    ref = ReferenceField(zones, bounds=bounds)
    want = reference_matrix(ref, xy)
    got = obstacle_costs(ObstacleField(zones, bounds=bounds), xy)
    assert_same(got, want, xy)
    # the benchmark's plain baseline is exact too (so comparing with it below means something)
    assert_same(plain_costs(ObstacleField(zones, bounds=bounds), xy), want, xy)


def test_the_pocket_is_sealed_and_its_inside_is_joined() -> None:
    """The negative (no path out of the pocket) and its valid twin (paths inside it, and
    between outside points around the zones), stated explicitly."""
    zones = [zone(t) for t in POCKET]
    xy = [(0.0, 0.0), (4.5, 6.5), (4.0, 6.5), (10.0, 10.0), (3.0, 3.0)]
    got = obstacle_costs(ObstacleField(zones), xy)
    assert math.isinf(got[0, 1]) and math.isinf(got[1, 3])  # in the pocket / outside
    assert got[1, 2] == pytest.approx(0.5)  # both in the pocket: straight
    assert math.isfinite(got[0, 3]) and got[0, 3] > math.dist(xy[0], xy[3])  # bends
    assert math.isinf(got[4, 4]) and math.isinf(got[0, 4])  # (3, 3) is inside Z1
    assert got[0, 0] == 0.0


@pytest.mark.parametrize("m,n", [(5, 50), (20, 50)])
def test_cost_matrix_equals_the_plain_baseline_on_the_benchmark_instances(m: int,
                                                                         n: int) -> None:
    fld, uavs, targets = instance(m, n)
    pts = points_of(uavs, targets)
    got = obstacle_costs(fld, pts)
    fld2, _, _ = instance(m, n)  # a fresh field: nothing cached shared with the first
    want = plain_costs(fld2, pts)
    cmp = compare(got, want)
    assert cmp["inf_same"], cmp
    assert cmp["max_diff_m"] <= 1e-6, cmp
    # the instance really bends paths: many entries exceed the straight distance
    xy = np.asarray(pts)
    straight = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])
    assert int((got > straight + 1e-6).sum()) > len(pts)


def test_compare_sees_a_differing_entry() -> None:
    """The comparison can fail: one entry changed by a millimetre, one made infinite."""
    a = np.array([[0.0, 5.0], [5.0, 0.0]])
    assert compare(a, a.copy()) == {"inf_same": True, "max_diff_m": 0.0, "finite": 4}
    b = a.copy()
    b[0, 1] += 1e-3
    assert compare(a, b)["max_diff_m"] == pytest.approx(1e-3)
    b[0, 1] = math.inf
    assert not compare(a, b)["inf_same"]
