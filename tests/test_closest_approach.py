"""The array closest approach (``planner_core.separation.closest_approach``) against the scalar
per-piece loop it replaced (kept here, verbatim, as the reference): same minimum 3-D distance,
same time, same horizontal minimum within the vertical minimum, on random track pairs that
include the awkward cases (several vertices at one time, one-point tracks, level flight)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from planner_core.separation import _EPS_M, Approach, Trajectory, closest_approach


def reference_closest_approach(a: Trajectory, b: Trajectory,
                               vertical_m: float = 15.0) -> Approach | None:
    """The scalar loop of lead7 (0b50aef), unchanged."""
    lo, hi = max(a.t_start, b.t_start), min(a.t_end, b.t_end)
    if lo > hi:
        return None
    ts = np.unique(np.concatenate([a.points[:, 0], b.points[:, 0], [lo, hi]]))
    ts = ts[(ts >= lo) & (ts <= hi)]
    best_d, best_t = math.inf, lo
    best_h = math.inf
    v = max(vertical_m - _EPS_M, 0.0)

    def rel(t: float) -> NDArray[np.float64]:
        pa, pb = a.at(t), b.at(t)
        assert pa is not None and pb is not None
        out: NDArray[np.float64] = np.array(pa) - np.array(pb)
        return out

    for k in range(max(len(ts) - 1, 1)):
        t0 = float(ts[k])
        t1 = float(ts[k + 1]) if len(ts) > 1 else t0
        r0 = rel(t0)
        r1 = rel(t1)
        if t1 > t0:
            mid = rel(0.5 * (t0 + t1))
            vel = 2.0 * (mid - r0) / (t1 - t0)
            r1 = r0 + vel * (t1 - t0)
        dr = r1 - r0
        den = float(dr @ dr)
        w = 0.0 if den <= 0 else min(max(-float(r0 @ dr) / den, 0.0), 1.0)
        r = r0 + w * dr
        d = float(np.sqrt(r @ r))
        if d < best_d:
            best_d, best_t = d, t0 + w * (t1 - t0)
        z0, dz = float(r0[2]), float(dr[2])
        if dz == 0:
            wlo, whi = (0.0, 1.0) if abs(z0) <= v else (1.0, 0.0)
        else:
            w1, w2 = (-v - z0) / dz, (v - z0) / dz
            wlo, whi = max(min(w1, w2), 0.0), min(max(w1, w2), 1.0)
        if wlo <= whi:
            q0 = r0[:2] + wlo * dr[:2]
            dq = (whi - wlo) * dr[:2]
            den2 = float(dq @ dq)
            w2_ = 0.0 if den2 <= 0 else min(max(-float(q0 @ dq) / den2, 0.0), 1.0)
            q = q0 + w2_ * dq
            best_h = min(best_h, float(np.sqrt(q @ q)))
    at_best = rel(best_t)
    return Approach(distance_m=best_d, t_s=best_t, horizontal_m=best_h,
                    vertical_m=abs(float(at_best[2])))


def distance_at(a: Trajectory, b: Trajectory, t: float) -> float:
    pa, pb = a.at(t), b.at(t)
    assert pa is not None and pb is not None
    return math.dist(pa, pb)


def assert_same(a: Trajectory, b: Trajectory, vertical_m: float) -> None:
    got, ref = closest_approach(a, b, vertical_m), reference_closest_approach(a, b, vertical_m)
    if ref is None:
        assert got is None
        return
    assert got is not None
    assert got.distance_m == pytest.approx(ref.distance_m, rel=1e-12, abs=1e-9)
    if math.isinf(ref.horizontal_m):
        assert math.isinf(got.horizontal_m)
    else:
        assert got.horizontal_m == pytest.approx(ref.horizontal_m, rel=1e-12, abs=1e-9)
    # The same time, unless several pieces attain the minimum to the last bits (a tie): then
    # the new time must attain it as well.
    if got.t_s != pytest.approx(ref.t_s, abs=1e-9):
        assert distance_at(a, b, got.t_s) == pytest.approx(ref.distance_m, abs=1e-9)
    at_a, at_b = a.at(got.t_s), b.at(got.t_s)
    assert at_a is not None and at_b is not None
    assert got.vertical_m == pytest.approx(abs(at_a[2] - at_b[2]), abs=1e-12)


coord = st.floats(-300, 300, allow_nan=False)
alt = st.floats(0, 60)
# Time steps of 0 make several vertices at one time (a jump, as a torn track log may have).
step = st.sampled_from([0.0, 0.25, 1.0, 2.5, 10.0]) | st.floats(0, 20)


@st.composite
def tracks(draw: st.DrawFn, max_size: int = 12) -> Trajectory:
    pts = draw(st.lists(st.tuples(step, coord, coord, alt), min_size=1, max_size=max_size))
    t0 = draw(st.floats(0, 40))
    rows, t = [], t0
    for dt, x, y, z in pts:
        t += dt
        rows.append((t, x, y, z))
    if draw(st.booleans()):  # level flight: every vertical test is on the boundary cases
        rows = [(t, x, y, 50.0) for t, x, y, _ in rows]
    return Trajectory.of(rows)


@settings(max_examples=400, deadline=None)
@given(tracks(), tracks(), st.sampled_from([0.0, 15.0, 1e3]) | st.floats(0, 80))
def test_the_array_closest_approach_equals_the_scalar_loop(a, b, vertical_m):
    assert_same(a, b, vertical_m)
    assert_same(b, a, vertical_m)


def test_a_pair_that_meets_inside_one_piece_and_a_pair_that_never_overlaps():
    """Twin cases of one shape: crossing tracks meet at their midpoints (0 m at t = 5, found
    inside a piece, not at a vertex); the same tracks a minute apart are never both up."""
    a = Trajectory.of([(0.0, -50.0, 0.0, 40.0), (10.0, 50.0, 0.0, 40.0)])
    b = Trajectory.of([(0.0, 0.0, -50.0, 40.0), (10.0, 0.0, 50.0, 40.0)])
    ap = closest_approach(a, b)
    assert ap is not None
    assert ap.distance_m == pytest.approx(0.0, abs=1e-9)
    assert ap.t_s == pytest.approx(5.0, abs=1e-9)
    assert ap.horizontal_m == pytest.approx(0.0, abs=1e-9) and ap.vertical_m == 0.0
    assert_same(a, b, 15.0)
    assert closest_approach(a, b.shifted(60.0)) is None
    assert reference_closest_approach(a, b.shifted(60.0)) is None


def test_long_recorded_like_tracks_agree_piece_for_piece():
    """Two 2,000-vertex wandering tracks (a 100-UAV run's track logs are of that size)."""
    rng = np.random.default_rng(17)

    def walk(n: int, t0: float) -> Trajectory:
        t = t0 + np.cumsum(rng.choice([0.0, 0.2, 0.4], size=n))
        xy = np.cumsum(rng.normal(0.0, 3.0, size=(n, 2)), axis=0)
        z = np.clip(40.0 + np.cumsum(rng.normal(0.0, 0.5, size=n)), 0.0, None)
        return Trajectory(np.column_stack([t, xy, z]))

    a, b = walk(2000, 0.0), walk(2000, 3.0)
    assert_same(a, b, 15.0)
