"""The grid of boxes walked along segments (``planner_core.box_grid``): a superset, exactly.

Every box a segment meets (closed: touching counts, checked with shapely's exact
``intersects``) must be listed for it; the twin: the listing is not every box (the walk does
drop boxes the segment's line passes far from), and each pair comes once, sorted.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner_core.box_grid import BoxGrid


def _met(boxes: np.ndarray, p: np.ndarray, q: np.ndarray) -> set[tuple[int, int]]:
    """(segment, box) pairs that meet, by GEOS (a zero-length segment is its point)."""
    geoms = [shapely.Point(a) if np.array_equal(a, b) else shapely.LineString([a, b])
             for a, b in zip(p, q, strict=True)]
    shapes = shapely.box(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3])
    out = set()
    for s, g in enumerate(geoms):
        hit = np.flatnonzero(shapely.intersects(g, shapes))
        out |= {(s, int(b)) for b in hit}
    return out


def _check(grid: BoxGrid, boxes: np.ndarray, p: np.ndarray, q: np.ndarray) -> set[tuple[int, int]]:
    si, bi = grid.pairs(p, q)
    got = list(zip(si.tolist(), bi.tolist(), strict=True))
    assert got == sorted(set(got))  # each pair once, in order
    met = _met(boxes, p, q)
    assert met <= set(got)
    return set(got)


coord = st.integers(0, 40)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(coord, coord, st.integers(0, 6), st.integers(0, 6)), min_size=1,
                max_size=25),
       st.lists(st.tuples(coord, coord, coord, coord), min_size=1, max_size=25),
       st.sampled_from([0.5, 1.0, 3.0, None]), st.sampled_from([0.0, 1e6, -3.7e4]))
def test_every_box_a_segment_meets_is_listed(rects: list[tuple[int, int, int, int]],
                                             segs: list[tuple[int, int, int, int]],
                                             cell: float | None, offset: float) -> None:
    """On an integer lattice (segments through box corners, along box edges, axis-parallel,
    zero-length, outside the grid), also far from the origin, and with any cell size."""
    boxes = np.array([(x, y, x + w, y + h) for x, y, w, h in rects], dtype=np.float64) + offset
    s = np.array(segs, dtype=np.float64) + offset
    p, q = s[:, :2], s[:, 2:]
    _check(BoxGrid(boxes, cell_m=cell), boxes, p, q)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_walk_lists_the_boxes_along_the_line_not_the_bounding_box(seed: int) -> None:
    """Long diagonal segments over a field of small boxes and a frame far larger than the
    grid: every box met is listed, the frame for every segment; and most boxes in a
    segment's bounding box that its line misses are not (the reason for the walk)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 1000, (300, 2))
    wh = rng.uniform(5, 30, (300, 2))
    boxes = np.vstack([np.hstack([xy, xy + wh]), [[-3000.0, -3000.0, 4000.0, 4000.0]]])
    pts = rng.uniform(-50, 1050, (120, 2))
    p, q = pts[:60], pts[60:]
    grid = BoxGrid(boxes)
    assert list(grid.big) == [300]
    got = _check(grid, boxes, p, q)
    assert {(s, 300) for s in range(60)} <= got
    lo, hi = np.minimum(p, q), np.maximum(p, q)
    in_box = {(s, b) for s in range(60) for b in range(300)
              if lo[s, 0] <= boxes[b, 2] and hi[s, 0] >= boxes[b, 0]
              and lo[s, 1] <= boxes[b, 3] and hi[s, 1] >= boxes[b, 1]}
    met = _met(boxes, p, q)
    assert met  # the twin: segments do meet boxes
    assert len(got & in_box) < 0.6 * len(in_box)


def test_an_empty_grid_lists_only_the_big_boxes() -> None:
    p, q = np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[5.0, 5.0], [1.0, 1.0]])
    si, bi = BoxGrid(np.zeros((0, 4))).pairs(p, q)
    assert len(si) == len(bi) == 0
    frame = np.array([[-1e4, -1e4, 1e4, 1e4]])
    si, bi = BoxGrid(frame, cell_m=1.0).pairs(p, q)
    assert si.tolist() == [0, 1] and bi.tolist() == [0, 0]


def test_segments_far_larger_than_the_boxes_still_list_the_boxes_they_meet() -> None:
    """Segments with coordinates up to 1e12 m through the corners of boxes of a few metres
    (the walk's widening follows the segments' magnitude too: review8 #8). Its twin: the
    same lines cut to 100 m list every box they meet, not every box."""
    rng = np.random.default_rng(5)
    boxes = np.array([(x, y, x + 2.0, y + 3.0) for x, y in rng.integers(0, 10, (12, 2))],
                     dtype=np.float64)
    p_list, q_list = [], []
    for b in boxes:
        for cx, cy in ((b[0], b[1]), (b[2], b[3]), (b[0], b[3])):
            for far in (1e9, 1e12):
                ang = rng.uniform(0, 2 * np.pi)
                dx, dy = np.cos(ang) * far, np.sin(ang) * far
                p_list.append((cx - dx, cy - dy))
                q_list.append((cx + dx, cy + dy))
    p, q = np.array(p_list), np.array(q_list)
    _check(BoxGrid(boxes), boxes, p, q)
    mid = (p + q) / 2
    unit = (q - p) / np.linalg.norm(q - p, axis=1)[:, None]
    got = _check(BoxGrid(boxes), boxes, mid - 50 * unit, mid + 50 * unit)
    assert len(got) < len(p) * len(boxes)
