"""Seeded problem families for the planner benchmarks (deterministic for a given seed)."""

from __future__ import annotations

import random

import numpy as np

from planner_core import Bounds, Problem, Zone

FAMILIES = {
    # name: (targets, zones, field side in metres, zone side range in metres)
    "small": (5, 10, 500.0, (20.0, 80.0)),
    "medium": (20, 100, 1000.0, (20.0, 80.0)),
    "large": (100, 1000, 5000.0, (20.0, 80.0)),
}


def random_field(name: str, seed: int, ordering: str = "best") -> Problem:
    """Random axis-aligned zones (overlaps allowed) and random targets outside them."""
    n_targets, n_zones, side, (zmin, zmax) = FAMILIES[name]
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, side, (n_zones, 2))
    wh = rng.uniform(zmin, zmax, (n_zones, 2))
    zones = tuple(Zone.rect(f"Z{i}", *xy[i], *(xy[i] + wh[i])) for i in range(n_zones))
    targets: list[tuple[float, float]] = []
    while len(targets) < n_targets:
        x, y = rng.uniform(0, side, 2)
        if not any(z.xmin < x < z.xmax and z.ymin < y < z.ymax for z in _boxes(zones)):
            targets.append((float(x), float(y)))
    return Problem((0.0, 0.0), (side, side), tuple(targets), zones,
                   bounds=Bounds(-side * 0.1, -side * 0.1, side * 1.1, side * 1.1),
                   ordering=ordering, seed=seed)


#: The dense city: (targets, buildings, field side m, building side range m, minimum gap m).
DENSE = {
    "dense-medium": (20, 100, 1000.0, (5.0, 30.0), 0.5),
    "dense": (100, 1000, 1000.0, (5.0, 30.0), 0.5),
}


def dense_city(name: str, seed: int, ordering: str = "best") -> Problem:
    """Disjoint axis-aligned buildings with a minimum gap; targets at >= the gap from them.

    Buildings are drawn one by one (uniform position and sides) and rejected if they come
    closer than the gap to an earlier one, to the start or to the final point; targets are
    drawn uniformly and rejected if closer than the gap to any building.
    """
    n_targets, n_zones, side, (zmin, zmax), gap = DENSE[name]
    rng = np.random.default_rng(seed)
    boxes = np.zeros((0, 4))
    ends = np.array([[0.0, 0.0], [side, side]])
    while len(boxes) < n_zones:
        w, h = rng.uniform(zmin, zmax, 2)
        x, y = rng.uniform(0, side - w), rng.uniform(0, side - h)
        b = np.array([x, y, x + w, y + h])
        if len(boxes) and np.any((boxes[:, 0] < b[2] + gap) & (boxes[:, 2] > b[0] - gap)
                                 & (boxes[:, 1] < b[3] + gap) & (boxes[:, 3] > b[1] - gap)):
            continue
        if np.any((ends[:, 0] > b[0] - gap) & (ends[:, 0] < b[2] + gap)
                  & (ends[:, 1] > b[1] - gap) & (ends[:, 1] < b[3] + gap)):
            continue
        boxes = np.vstack([boxes, b])
    zones = tuple(Zone.rect(f"B{i}", *map(float, boxes[i])) for i in range(n_zones))
    targets: list[tuple[float, float]] = []
    while len(targets) < n_targets:
        x, y = rng.uniform(0, side, 2)
        if not np.any((boxes[:, 0] - gap < x) & (x < boxes[:, 2] + gap)
                      & (boxes[:, 1] - gap < y) & (y < boxes[:, 3] + gap)):
            targets.append((float(x), float(y)))
    return Problem((0.0, 0.0), (side, side), tuple(targets), zones,
                   bounds=Bounds(-side * 0.1, -side * 0.1, side * 1.1, side * 1.1),
                   ordering=ordering, seed=seed)


class _Box:
    def __init__(self, z: Zone) -> None:
        self.xmin, self.ymin, self.xmax, self.ymax = z.shape.bounds


def _boxes(zones: tuple[Zone, ...]) -> list[_Box]:
    return [_Box(z) for z in zones]


def maze(seed: int, cells: int = 10, cell_m: float = 50.0, wall_m: float = 4.0,
         n_targets: int = 10, ordering: str = "best") -> Problem:
    """A perfect maze (randomised depth-first search) with walls as touching rectangles."""
    rnd = random.Random(seed)
    # walls[(x, y, 'E')] / (x, y, 'N'): wall on the east / north side of cell (x, y)
    walls = {(x, y, d) for x in range(cells) for y in range(cells) for d in "EN"}
    seen = {(0, 0)}
    stack = [(0, 0)]
    while stack:
        x, y = stack[-1]
        nbrs = [(x + dx, y + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= x + dx < cells and 0 <= y + dy < cells and (x + dx, y + dy) not in seen]
        if not nbrs:
            stack.pop()
            continue
        nx, ny = rnd.choice(nbrs)
        if nx != x:
            walls.discard((min(x, nx), y, "E"))
        else:
            walls.discard((x, min(y, ny), "N"))
        seen.add((nx, ny))
        stack.append((nx, ny))
    h = wall_m / 2
    zones = []
    for i, (x, y, d) in enumerate(sorted(walls)):
        if d == "E" and x < cells - 1:
            zones.append(Zone.rect(f"W{i}", (x + 1) * cell_m - h, y * cell_m - h,
                                   (x + 1) * cell_m + h, (y + 1) * cell_m + h))
        elif d == "N" and y < cells - 1:
            zones.append(Zone.rect(f"W{i}", x * cell_m - h, (y + 1) * cell_m - h,
                                   (x + 1) * cell_m + h, (y + 1) * cell_m + h))
    side = cells * cell_m
    cells_xy = rnd.sample([(x, y) for x in range(cells) for y in range(cells)], n_targets)
    targets = tuple(((x + 0.5) * cell_m, (y + 0.5) * cell_m) for x, y in cells_xy)
    return Problem((cell_m / 2, cell_m / 2), (side - cell_m / 2, side - cell_m / 2), targets,
                   tuple(zones), bounds=Bounds(0.0, 0.0, side, side), ordering=ordering,
                   seed=seed)
