"""4-D trajectories and their exact closest approach (planner_core.separation).

References are closed-form: two straight constant-speed tracks have their closest approach
where the relative position is perpendicular to the relative velocity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from planner_core.separation import (
    Kinematics,
    Minima,
    Trajectory,
    build_trajectory,
    closest_approach,
    first_conflict,
    timed_trajectory,
)

K = Kinematics(10.0, 5.0)


def line(p, q, t0, t1, z=50.0):
    return Trajectory.of([(t0, *p, z), (t1, *q, z)])


def test_crossing_at_the_same_time_is_a_conflict_and_a_level_apart_is_not():
    a = line((-500, 0), (500, 0), 0, 100)
    b = line((0, -500), (0, 500), 0, 100)
    c = first_conflict(a, b, Minima())
    assert c is not None and c.horizontal_m == pytest.approx(0.0, abs=1e-9)
    assert c.t_s == pytest.approx(50.0)
    up = line((0, -500), (0, 500), 0, 100, z=65.0)  # exactly V apart: separated
    assert first_conflict(a, up, Minima()) is None
    just = line((0, -500), (0, 500), 0, 100, z=64.9)  # a hair less: conflict
    assert first_conflict(a, just, Minima()) is not None


def test_closest_approach_of_crossing_tracks_matches_the_closed_form():
    # a: x = -500 + 10 t; b: y = -500 + 10 (t - d). min |r| = 10 * |d| / sqrt(2)
    for d in (0.0, 3.0, 7.5, 20.0):
        a = line((-500, 0), (500, 0), 0, 100)
        b = line((0, -500), (0, 500), d, 100 + d)
        ap = closest_approach(a, b)
        assert ap is not None
        assert ap.distance_m == pytest.approx(10 * d / math.sqrt(2), abs=1e-9)
        assert ap.horizontal_m == pytest.approx(10 * d / math.sqrt(2), abs=1e-9)


def test_time_buffer_counts_positions_within_t_seconds():
    # b crosses the same point d seconds later. With the buffer T, a at time t meets b at
    # any s in [t - T, t + T]: closest horizontal = 10 * max(d - T, 0) / sqrt(2).
    a = line((-500, 0), (500, 0), 0, 100)
    for d, conflict in ((6.0, True), (9.0, True), (9.5, False)):  # 10*(d-5)/sqrt2 < 30
        b = line((0, -500), (0, 500), d, 100 + d)
        got = first_conflict(a, b, Minima(30.0, 15.0, 5.0))
        assert (got is not None) is conflict, d
        if got is not None:
            assert got.horizontal_m == pytest.approx(10 * (d - 5) / math.sqrt(2), abs=1e-6)
    # the valid twin without buffer: 6 s apart is 42 m > 30 m
    b6 = line((0, -500), (0, 500), 6.0, 106.0)
    assert first_conflict(a, b6, Minima(30.0, 15.0, 0.0)) is None


def test_head_on_on_one_line_and_disjoint_in_time():
    a = line((0, 0), (1000, 0), 0, 100)
    b = line((1000, 0), (0, 0), 0, 100)
    c = first_conflict(a, b, Minima())
    assert c is not None and c.horizontal_m == pytest.approx(0.0, abs=1e-9)
    assert abs(c.t_s - 50.0) <= 5.0 + 1e-9  # a meets b within the time buffer
    later = line((1000, 0), (0, 0), 120, 220)  # b flies after a has landed
    assert first_conflict(a, later, Minima()) is None
    assert closest_approach(a, later) is None


def test_build_trajectory_times_climb_cruise_hover_hold_and_land():
    traj, arrivals = timed_trajectory([(0, 0), (100, 0), (100, 100)], t0=10.0, alt_m=50.0,
                                      kin=K, hovers={1: 4.0}, holds={0: 7.0})
    # ground hold 7 s, climb 10 s, 10 s to vertex 1, hover 4 s, 10 s to vertex 2, land 10 s
    assert traj.t_start == pytest.approx(17.0)
    assert arrivals == pytest.approx([17.0, 37.0, 51.0])
    assert traj.t_end == pytest.approx(61.0)
    assert traj.at(30.0) == pytest.approx((30.0, 0.0, 50.0))
    assert traj.at(16.0) is None  # still on the ground
    flying = build_trajectory([(0, 0), (100, 0)], t0=0.0, alt_m=50.0, kin=K, start_alt_m=50.0,
                              holds={0: 5.0}, lands=False)
    assert flying.t_start == 0.0 and flying.at(4.0) == pytest.approx((0.0, 0.0, 50.0))


def test_accelerating_trajectory_is_the_vehicles_trapezoid_known_answer():
    """v 10 m/s, a 2 m/s^2: 5 s and 25 m to reach cruise, as many to brake; a run shorter than
    v^2/a = 50 m is a triangle. It stops only at the start, hovers, holds and the end."""
    kin = Kinematics(10.0, 5.0, 2.0)
    route = [(0.0, 0.0), (100.0, 0.0), (100.0, 100.0)]
    traj, arrivals = timed_trajectory(route, t0=10.0, alt_m=50.0, kin=kin, hovers={1: 4.0},
                                      holds={0: 7.0})
    # ground hold 7, climb 10 (to 27), run 100 m: 5 + 5 + 5 = 15 s (42), hover 4 (46),
    # run 100 m: 15 s (61), land 10 s (71)
    assert arrivals == pytest.approx([17.0, 42.0, 61.0])
    assert traj.t_end == pytest.approx(71.0)
    assert traj.at(32.0) == pytest.approx((25.0, 0.0, 50.0))  # end of the acceleration
    assert traj.at(37.0) == pytest.approx((75.0, 0.0, 50.0))  # start of the braking
    # the acceleration is split in ceil(5 * sqrt(2 / (8 * 0.5))) = 4 pieces of 1.25 s, each
    # vertex exactly on the parabola s = t^2 (chord error <= a dt^2 / 8 = 0.39 m <= 0.5 m)
    for k in range(5):
        assert traj.at(27.0 + 1.25 * k) == pytest.approx((1.25 ** 2 * k * k, 0.0, 50.0))
    accel = traj.points[(traj.points[:, 0] >= 27.0 - 1e-9) & (traj.points[:, 0] <= 32.0 + 1e-9)]
    assert len(accel) == 5 and np.diff(accel[:, 0]) == pytest.approx([1.25] * 4)
    # without the hover the UAV turns at vertex 1 at cruise speed: one 200 m run
    _, arr = timed_trajectory(route, t0=0.0, alt_m=50.0, kin=kin, start_alt_m=50.0,
                                    lands=False)
    assert arr == pytest.approx([0.0, 12.5, 25.0])  # 5 s + 75 m at 10 m/s; + 5 s + 75 m + 5 s
    # in the air at cruise speed already: no acceleration, only the braking
    cruising = build_trajectory(route[:2], t0=0.0, alt_m=50.0, kin=kin, start_alt_m=50.0,
                                lands=False, start_speed_m_s=10.0)
    assert cruising.t_end == pytest.approx(12.5) and cruising.at(7.5) == pytest.approx(
        (75.0, 0.0, 50.0))
    # a 30 m run never reaches cruise: a triangle, 2 * sqrt(30 / 2) s, peak at 15 m
    short = build_trajectory([(0.0, 0.0), (30.0, 0.0)], t0=0.0, alt_m=50.0, kin=kin,
                             start_alt_m=50.0, lands=False)
    assert short.t_end == pytest.approx(2.0 * math.sqrt(15.0))
    assert short.at(math.sqrt(15.0)) == pytest.approx((15.0, 0.0, 50.0))
    # a hold in the air at vertex 1 is a standstill too: two 15 s runs and the 6 s hold
    held = build_trajectory(route, t0=0.0, alt_m=50.0, kin=kin, start_alt_m=50.0,
                            lands=False, holds={1: 6.0})
    assert held.t_end == pytest.approx(36.0)
    # the valid twin: the default (infinite acceleration) is the constant-speed model
    const = build_trajectory(route, t0=0.0, alt_m=50.0, kin=Kinematics(10.0, 5.0),
                             start_alt_m=50.0, lands=False)
    assert const.t_end == pytest.approx(20.0) and len(const.points) == 3


def test_accelerating_trajectory_times_equal_the_simulated_vehicles():
    """Cross-check against the vehicle's own exact kinematics (``time_to``), at every vertex."""
    from sim_agents.vehicle.kinematics import time_to

    kin = Kinematics(12.0, 3.0, 4.0)
    route = [(0.0, 0.0), (7.0, 0.0), (7.0, 40.0), (300.0, 40.0), (300.0, 41.0), (0.0, 500.0)]
    traj, arrivals = timed_trajectory(route, t0=0.0, alt_m=60.0, kin=kin, start_alt_m=60.0,
                                      lands=False)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(np.array(route), axis=0).T))])
    for s, t in zip(cum, arrivals, strict=True):
        assert t == pytest.approx(time_to(0.0, float(cum[-1]), float(s), 12.0, 4.0), abs=1e-9)
    for t, x, y, _ in traj.points:  # every vertex (also those inside the phases) is on time
        s = next(float(c0 + math.hypot(x - route[k][0], y - route[k][1]))
                 for k, c0 in enumerate(cum[:-1])
                 if math.hypot(x - route[k][0], y - route[k][1]) <= cum[k + 1] - c0 + 1e-9
                 and abs(math.hypot(x - route[k][0], y - route[k][1])
                         + math.hypot(x - route[k + 1][0], y - route[k + 1][1])
                         - (cum[k + 1] - c0)) < 1e-6)
        assert t == pytest.approx(time_to(0.0, float(cum[-1]), s, 12.0, 4.0), abs=1e-9)


def test_bad_trajectories_are_refused_and_a_valid_twin_is_accepted():
    with pytest.raises(ValueError, match="decrease"):
        Trajectory.of([(1, 0, 0, 0), (0, 1, 1, 1)])
    with pytest.raises(ValueError, match="finite"):
        Trajectory.of([(0, 0, 0, math.nan)])
    with pytest.raises(ValueError, match="minima"):
        Minima(horizontal_m=-1.0)
    assert Trajectory.of([(0, 0, 0, 0), (1, 1, 1, 1)]).t_end == 1.0


coord = st.floats(-300, 300, allow_nan=False)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(coord, coord, st.floats(0, 60)), min_size=2, max_size=5),
       st.lists(st.tuples(coord, coord, st.floats(0, 60)), min_size=2, max_size=5),
       st.floats(0, 30))
# a subnormal shift: the relative height changes by ~1e-309 over a piece, and dividing by it
# overflowed (an exact +-inf, clipped to the piece) with a RuntimeWarning, an error here
@example(pa=[(0.0, 0.0, 0.0), (0.0, 0.0, 1.0)], pb=[(0.0, 0.0, 0.0), (0.0, 0.0, 1.0)],
         shift=2.225073858507203e-309)
def test_closest_approach_is_a_lower_bound_attained_at_its_time(pa, pb, shift):
    """Exact: the minimum is attained (at t_s) and no vertex-time of either track is closer;
    on each interval the distance is convex, so the per-interval optimum is the minimum."""
    a = Trajectory.of([(10.0 * i, x, y, z) for i, (x, y, z) in enumerate(pa)])
    b = Trajectory.of([(10.0 * i + shift, x, y, z) for i, (x, y, z) in enumerate(pb)])
    ap = closest_approach(a, b)
    lo, hi = max(a.t_start, b.t_start), min(a.t_end, b.t_end)
    if lo > hi:
        assert ap is None
        return
    assert ap is not None
    pa_t, pb_t = a.at(ap.t_s), b.at(ap.t_s)
    assert pa_t is not None and pb_t is not None
    assert math.dist(pa_t, pb_t) == pytest.approx(ap.distance_m, abs=1e-6)
    times = np.unique(np.concatenate([a.points[:, 0], b.points[:, 0], [lo, hi]]))
    for t in times[(times >= lo) & (times <= hi)]:
        qa, qb = a.at(float(t)), b.at(float(t))
        assert qa is not None and qb is not None
        assert math.dist(qa, qb) >= ap.distance_m - 1e-6
    # per interval, the first-order optimality of a convex quadratic: the derivative of
    # |r(t)|^2 at t_s is zero, or t_s is an interval end
    if not np.any(np.isclose(times, ap.t_s, atol=1e-9)):
        eps = 1e-4
        tm, tp = max(ap.t_s - eps, lo), min(ap.t_s + eps, hi)  # within the common time
        qm = math.dist(a.at(tm), b.at(tm))  # type: ignore[arg-type]
        qp = math.dist(a.at(tp), b.at(tp))  # type: ignore[arg-type]
        assert qm >= ap.distance_m - 1e-6 and qp >= ap.distance_m - 1e-6


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=2, max_size=4),
       st.lists(st.tuples(coord, coord), min_size=2, max_size=4), st.floats(0, 20))
def test_without_time_buffer_conflict_iff_the_closest_approach_is_inside_the_minima(pa, pb,
                                                                                   shift):
    """At one flight level and T = 0, the conflict test and the closest approach agree."""
    a = Trajectory.of([(10.0 * i, x, y, 50.0) for i, (x, y) in enumerate(pa)])
    b = Trajectory.of([(10.0 * i + shift, x, y, 50.0) for i, (x, y) in enumerate(pb)])
    m = Minima(30.0, 15.0, 0.0)
    ap = closest_approach(a, b)
    got = first_conflict(a, b, m)
    if ap is None:
        assert got is None
    elif ap.horizontal_m < 30.0 - 1e-5:
        assert got is not None
        assert got.horizontal_m == pytest.approx(ap.horizontal_m, abs=1e-5) or \
            got.horizontal_m < 30.0
    elif ap.horizontal_m > 30.0 + 1e-5:
        assert got is None


@settings(max_examples=100, deadline=None)
@given(st.lists(st.lists(st.tuples(coord, coord, st.floats(0, 60)), min_size=2, max_size=4),
                min_size=1, max_size=4),
       st.lists(st.tuples(coord, coord, st.floats(0, 60)), min_size=2, max_size=4))
def test_the_stacked_set_finds_exactly_the_pairwise_conflicts(others, own):
    from planner_core.separation import TrajectorySet, conflicts_with
    members = {f"u{k}": Trajectory.of([(10.0 * i + k, x, y, z) for i, (x, y, z) in
                                       enumerate(pts)]) for k, pts in enumerate(others)}
    a = Trajectory.of([(10.0 * i, x, y, z) for i, (x, y, z) in enumerate(own)])
    m = Minima()
    want = conflicts_with(a, members, m)
    got = TrajectorySet(members).conflicts(a, m)
    assert set(got) == set(want)
    for k in want:
        assert got[k].segment == want[k].segment
        assert got[k].horizontal_m == pytest.approx(want[k].horizontal_m, abs=1e-6)
    assert bool(TrajectorySet(members).conflicts(a, m, stop_at_any=True)) == bool(want)


def _brute_force(a: Trajectory, members: dict[str, Trajectory], m: Minima) -> dict[str, tuple]:
    """Every segment pair through the exact kernel, no prefilter at all: per member, the
    earliest segment of ``a`` in conflict and the least horizontal distance on it."""
    from planner_core.separation import _EPS_M, _as_segments, _pair_min
    h2 = (m.horizontal_m - _EPS_M) ** 2
    pa = _as_segments(a.points)
    out = {}
    for key, b in members.items():
        pb = _as_segments(b.points)
        for i in range(len(pa) - 1):
            got = [g for j in range(len(pb) - 1)
                   if (g := _pair_min(pa[i], pa[i + 1], pb[j], pb[j + 1], m)) is not None
                   and g[0] < h2]
            if got:
                out[key] = (i, math.sqrt(min(g[0] for g in got)))
                break
    return out


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(st.tuples(coord, coord, st.floats(0, 60)), min_size=2, max_size=5),
                min_size=1, max_size=6),
       st.lists(st.tuples(coord, coord, st.floats(0, 60)), min_size=2, max_size=5),
       st.lists(st.floats(0, 40), min_size=6, max_size=6), st.floats(0, 20))
def test_the_index_and_the_same_time_prefilter_find_exactly_the_brute_force_conflicts(
        others, own, starts, buffer_s):
    """indexed == brute force: the intents kept by the index (whole (t, x, y, z) boxes) and the
    segment pairs kept by the same-time prefilter give exactly the conflicts of checking every
    segment pair of every intent in the exact kernel — and the same as with the prefilter off."""
    import planner_core.separation as sep
    from planner_core.separation import IntentIndex, TrajectorySet, conflicts_with
    members = {f"u{k}": Trajectory.of([(starts[k] + 25.0 * i, x, y, z) for i, (x, y, z) in
                                       enumerate(pts)]) for k, pts in enumerate(others)}
    a = Trajectory.of([(25.0 * i, x, y, z) for i, (x, y, z) in enumerate(own)])
    m = Minima(30.0, 15.0, buffer_s)
    want = _brute_force(a, members, m)
    near = IntentIndex(members).near(a, m)
    assert set(want) <= set(near)  # the index never drops an intent in conflict
    for got in (TrajectorySet(near).conflicts(a, m), conflicts_with(a, members, m)):
        assert set(got) == set(want)
        for k, (seg, dist) in want.items():
            assert got[k].segment == seg
            assert got[k].horizontal_m == pytest.approx(dist, abs=1e-6)
    sep.SAME_TIME_PREFILTER = False
    try:
        assert set(TrajectorySet(members).conflicts(a, m)) == set(want)
    finally:
        sep.SAME_TIME_PREFILTER = True


def test_the_same_time_prefilter_drops_crossings_at_different_times_and_keeps_the_twin():
    """Two long legs over the same crossing point, 100 s apart: their time spans overlap
    (100-120 s) and their boxes do (both through the centre), but while both fly they are
    350 m or more apart: dropped before the exact kernel; the twin at the same time is kept."""
    from planner_core.separation import _same_time_near
    a = np.array([[0.0, -600.0, 0.0, 50.0]]), np.array([[120.0, 600.0, 0.0, 50.0]])
    late = np.array([[100.0, 0.0, -600.0, 50.0]]), np.array([[220.0, 0.0, 600.0, 50.0]])
    same = np.array([[0.0, 0.0, -600.0, 50.0]]), np.array([[120.0, 0.0, 600.0, 50.0]])
    m = Minima(30.0, 15.0, 5.0)
    assert not _same_time_near(*a, *late, m)[0]
    assert _same_time_near(*a, *same, m)[0]
    assert first_conflict(line((-600, 0), (600, 0), 0, 120), line((0, -600), (0, 600), 100, 220),
                          m) is None
    assert first_conflict(line((-600, 0), (600, 0), 0, 120), line((0, -600), (0, 600), 0, 120),
                          m) is not None
