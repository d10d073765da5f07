"""Intent conformance (planner_core.conformance): exact maxima, checked with shapely."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Point

from planner_core.conformance import clipped, conformance, off_path
from planner_core.separation import Kinematics, Trajectory, build_trajectory

K = Kinematics(10.0, 3.0)


def intent_of(route: list[tuple[float, float]], **kw: object) -> Trajectory:
    return build_trajectory(route, t0=100.0, alt_m=50.0, kin=K, **kw)  # type: ignore[arg-type]


def test_a_track_that_flies_its_intent_exactly_conforms():
    intent = intent_of([(0, 0), (500, 0), (500, 300)], hovers={1: 20.0})
    c = conformance(intent, intent)
    assert c is not None
    assert c.horizontal_m == pytest.approx(0.0, abs=1e-9)
    assert c.time_s == pytest.approx(0.0, abs=1e-9)
    assert c.at_time_m == pytest.approx(0.0, abs=1e-9) and c.vertical_m == 0.0


def test_a_track_three_seconds_late_is_on_the_path_and_three_seconds_off_the_schedule():
    intent = intent_of([(0, 0), (500, 0), (500, 300)])
    late = intent.shifted(3.0)
    c = conformance(late, intent)
    assert c is not None
    assert c.horizontal_m == pytest.approx(0.0, abs=1e-9)  # on the path
    assert c.time_s == pytest.approx(3.0, abs=1e-6)
    # 3 s behind at 10 m/s: 30 m behind its 4-D position (and 9 m low while climbing)
    assert c.at_time_m == pytest.approx(30.0, abs=1e-6)
    assert c.vertical_m == pytest.approx(9.0, abs=1e-6)


def test_a_hover_flown_longer_than_planned_errs_only_at_its_arrival():
    # intent: hover 30 s at (500, 0) from its arrival; track: arrives 5 s late, stays 10 s
    # longer, then flies on at the intent's speed (15 s late from there on)
    intent = intent_of([(0, 0), (500, 0), (800, 0)], hovers={1: 30.0})
    p = intent.points.copy()
    track = Trajectory.of([*p[:2], (p[2, 0] + 5, *p[2, 1:]), (p[3, 0] + 15, *p[3, 1:]),
                           *[(r[0] + 15, *r[1:]) for r in p[4:]]])
    c = conformance(track, intent)
    assert c is not None
    assert c.horizontal_m == pytest.approx(0.0, abs=1e-9)
    assert c.time_s == pytest.approx(15.0, abs=1e-6)  # every vertex from the hover's end on


def test_a_track_cutting_a_corner_deviates_by_the_exact_interior_maximum():
    # intent: the L (0,0) -> (100,0) -> (100,100); track: the diagonal (0,0) -> (100,100).
    # The distance to the L along the diagonal is min(s, 100 - s) at (s, s): the maximum, 50,
    # is inside the track's only segment (no vertex of either is there).
    intent = Trajectory.of([(0, 0, 0, 50), (10, 100, 0, 50), (20, 100, 100, 50)])
    track = Trajectory.of([(0, 0, 0, 50), (20, 100, 100, 50)])
    c = conformance(track, intent)
    assert c is not None
    assert c.horizontal_m == pytest.approx(50.0, abs=1e-9)
    assert c.horizontal_at_s == pytest.approx(10.0, abs=1e-9)
    assert shapely.distance(Point(50, 50), LineString([(0, 0), (100, 0), (100, 100)])) \
        == pytest.approx(c.horizontal_m)
    # the valid twin: the track along the L itself
    assert conformance(intent, intent).horizontal_m == pytest.approx(0.0)  # type: ignore[union-attr]


def test_a_detour_is_measured_and_a_track_before_the_intent_does_not_count():
    intent = intent_of([(0, 0), (1000, 0)])
    top = intent.at(intent.t_start + 5 + 50)  # over (500, 0), 50 s into the cruise
    assert top is not None
    # flies 40 m north of the path at x = 500, else on it, all in time
    p = intent.points
    track = Trajectory.of([*p[:2], (p[1, 0] + 50.0, 500.0, 40.0, 50.0), *p[2:]])
    c = conformance(track, intent)
    assert c is not None
    assert c.horizontal_m == pytest.approx(40.0, abs=1e-9)
    assert c.at_time_m == pytest.approx(40.0, abs=1e-9)
    # an earlier part of the track (under an older intent, 1 km away) is not compared
    before = Trajectory.of([(0.0, 0.0, 1000.0, 50.0), *track.points])
    c2 = conformance(before, intent)
    assert c2 is not None and c2.horizontal_m == pytest.approx(40.0, abs=1e-9)
    # a track that ended before the intent began has nothing to compare
    assert conformance(Trajectory.of([(0.0, 0, 0, 0), (50.0, 0, 0, 0)]), intent) is None


def test_clipped_keeps_exactly_the_window():
    t = Trajectory.of([(0, 0, 0, 0), (10, 100, 0, 0), (20, 100, 100, 0)])
    w = clipped(t, 5.0, 15.0)
    assert w is not None
    assert w.points.tolist() == [[5, 50, 0, 0], [10, 100, 0, 0], [15, 100, 50, 0]]
    assert clipped(t, 30.0, 40.0) is None


coord = st.integers(-3000, 3000).map(lambda v: v / 10)  # decimetres: no denormal geometry
xy = st.tuples(coord, coord)


@settings(max_examples=200, deadline=None)
@given(st.lists(xy, min_size=2, max_size=7), st.lists(xy, min_size=1, max_size=7))
@example(track_xy=[(0.0, 0.0), (0.1, 0.0)],  # a path back over itself (the oracle's buffer)
         path_xy=[(0.0, 0.0), (0.0, -0.1), (0.0, 0.1), (-0.1, 0.0), (0.0, 0.0)])
def test_off_path_is_attained_and_nothing_of_the_track_is_farther(track_xy, path_xy):
    """The maximum is reached at the reported time (shapely distance of that point), and the
    whole track lies within it: covered by the path's buffer grown by a hair more than the
    buffer polygon's chord error (the polygon is inscribed in the exact neighbourhood)."""
    track = np.array([(float(k), x, y, 50.0) for k, (x, y) in enumerate(track_xy)])
    path = np.array(path_xy, dtype=float)
    h, at = off_path(track, path)
    line = LineString(path) if len(path) >= 2 and len({tuple(p) for p in path}) > 1 \
        else Point(path[0])
    pos = Trajectory(track).at(at)
    assert pos is not None
    assert shapely.distance(Point(pos[0], pos[1]), line) == pytest.approx(h, abs=1e-6)
    grow = h * (1 + 1e-3) + 1e-6  # chord error at 64 segments/quarter: 7.5e-5 relative
    # one buffer per path segment, then their union: GEOS's buffer of a path that runs back
    # over itself (hypothesis: (0,0) -> (0,-0.1) -> (0,0.1) -> (-0.1,0) -> (0,0)) left out a
    # part of the exact neighbourhood, so the oracle failed, not off_path
    pieces = [shapely.buffer(LineString([p, q]), grow, quad_segs=64)
              for p, q in itertools.pairwise(map(tuple, path)) if p != q]
    hull = shapely.union_all(pieces) if pieces else shapely.buffer(line, grow, quad_segs=64)
    geom = LineString(track[:, 1:3]) if len({tuple(p) for p in track[:, 1:3]}) > 1 \
        else Point(track[0, 1:3])
    assert hull.covers(geom)
    for x, y in track[:, 1:3]:
        assert shapely.distance(Point(x, y), line) <= h + 1e-6
    assert math.isfinite(h)


def test_the_run_reports_each_uavs_conformance_to_its_last_intent():
    """fleet up's report (conformance_report): tracks on the monotonic clock, intents on the
    wall clock; the last intent of each UAV counts. uav1 flew its intent; uav2 flew 25 m off
    the path of its last intent (it conformed to an older one); uav3 has no intent."""
    from datetime import UTC, datetime

    from fleet.contract import messages as wire
    from fleet.operator.launch.separation_report import conformance_report
    from tests.conftest import FRAME

    offset = 1_800_000_000.0  # wall - monotonic
    plan = intent_of([(0, 0), (600, 0)])  # t from 100 (wall offset added below)

    def wire_intent(uav: str, rev: int, y: float) -> wire.Intent:
        t0 = offset + plan.t_start
        return wire.Intent(
            fleet="f", uav_id=uav, mission_id="m", path_revision=rev, map_revision=0,
            t0=datetime.fromtimestamp(t0, UTC), minima=wire.SeparationMinima(),
            vertices=[(*FRAME.to_wgs84(float(x), float(yy) + y), float(z), float(t) - plan.t_start)
                      for t, x, yy, z in plan.points])

    flown = plan  # on the monotonic clock: the intent's times minus the offset
    intents = [wire_intent("uav1", 3, 0.0), wire_intent("uav2", 4, 0.0),
               wire_intent("uav2", 7, 25.0)]  # uav2's last intent is 25 m north
    got = conformance_report(intents, {"uav1": flown, "uav2": flown, "uav3": flown}, FRAME,
                             offset, time_scale=2.0)
    assert got["uav3"] is None
    one, two = got["uav1"], got["uav2"]
    assert one is not None and two is not None
    assert one["horizontal_m"] == pytest.approx(0.0, abs=0.01) and one["time_s"] == 0.0
    assert two["path_revision"] == 7
    assert two["horizontal_m"] == pytest.approx(25.0, abs=0.01)
    assert two["at_time_m"] == pytest.approx(25.0, abs=0.01)
    assert one["flown_s"] == pytest.approx(2.0 * (plan.t_end - plan.t_start), abs=0.1)
