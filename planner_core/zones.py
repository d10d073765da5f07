"""No-fly zones as exact planar polygons.

A :class:`Zone` is a valid, simple, non-empty shapely polygon in the local metric frame (x east,
y north, metres) plus an optional altitude band. Circles are stored as the regular polygon that
*contains* the true circle, with the largest gap between the two (the chord error) at most
``chord_error_m``; a safety margin grows a zone into a polygon that contains its true
Minkowski sum with a disc of that radius. Both approximations err on the safe side only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import shapely
from shapely.geometry import Polygon
from shapely.validation import explain_validity

from planner_core.errors import InvalidZoneError

XY = tuple[float, float]

DEFAULT_CHORD_ERROR_M = 0.25
MIN_CIRCLE_SIDES = 8
#: Mitre joins keep inflated corners sharp (a superset of the round Minkowski sum); past this
#: ratio the corner is bevelled, still at >= the margin from the original corner.
MITRE_LIMIT = 2.0


def _finite(values: Iterable[float], what: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise InvalidZoneError(f"{what}: coordinate {v!r} is not a finite number")


def circle_sides(radius_m: float, chord_error_m: float) -> int:
    """Sides of the smallest regular polygon around a circle whose chord error is bounded.

    The circumscribed n-gon has circumradius ``r / cos(pi / n)``; its largest distance to the
    circle is ``r / cos(pi / n) - r``, which is <= ``chord_error_m`` for the returned n.
    """
    if not chord_error_m > 0:
        raise InvalidZoneError(f"chord error must be > 0, got {chord_error_m!r}")
    n = math.ceil(math.pi / math.acos(radius_m / (radius_m + chord_error_m)))
    return max(MIN_CIRCLE_SIDES, n)


def circle_polygon(center: XY, radius_m: float, chord_error_m: float) -> Polygon:
    """The regular polygon that contains the circle, its chord error <= ``chord_error_m``."""
    _finite((*center, radius_m), "circle")
    if not radius_m > 0:
        raise InvalidZoneError(f"circle radius must be > 0, got {radius_m!r}")
    n = circle_sides(radius_m, chord_error_m)
    circum = radius_m / math.cos(math.pi / n)
    cx, cy = center
    pts = [
        (cx + circum * math.cos(2 * math.pi * k / n), cy + circum * math.sin(2 * math.pi * k / n))
        for k in range(n)
    ]
    return Polygon(pts)


@dataclass(frozen=True, eq=False)
class Zone:
    """A no-fly zone: an exact polygon (interior forbidden, boundary allowed) and a band.

    Invariants: ``shape`` is a valid, simple polygon with positive area; ``floor_m <=
    ceiling_m``. The zone applies at altitude ``h`` iff ``floor_m <= h <= ceiling_m``.
    ``circle`` keeps the true centre and radius of circular zones, so that a margin can be added
    to the radius exactly.
    """

    id: str
    shape: Polygon = field(compare=False)
    floor_m: float = -math.inf
    ceiling_m: float = math.inf
    circle: tuple[XY, float] | None = None
    chord_error_m: float = DEFAULT_CHORD_ERROR_M
    wkb: bytes = field(default=b"", repr=False)

    def __post_init__(self) -> None:
        shape = self.shape
        if not isinstance(shape, Polygon):
            raise InvalidZoneError(f"zone {self.id}: geometry must be a polygon")
        coords = list(shape.exterior.coords)
        _finite((c for xy in coords for c in xy), f"zone {self.id}")
        why = "" if shape.is_valid else explain_validity(shape)
        if "Self-intersection" in why:
            raise InvalidZoneError(f"zone {self.id}: self-intersecting polygon ({why})")
        if shape.is_empty or shape.area <= 0:
            raise InvalidZoneError(f"zone {self.id}: polygon has no area")
        if why:
            raise InvalidZoneError(f"zone {self.id}: invalid polygon ({why})")
        if math.isnan(self.floor_m) or math.isnan(self.ceiling_m):
            raise InvalidZoneError(f"zone {self.id}: altitude limit is NaN")
        if self.floor_m > self.ceiling_m:
            raise InvalidZoneError(
                f"zone {self.id}: floor {self.floor_m} m is above ceiling {self.ceiling_m} m"
            )
        # Exact identity of the geometry, used for equality and change detection.
        object.__setattr__(self, "wkb", shapely.to_wkb(shape))

    # -- constructors -----------------------------------------------------------------------
    @classmethod
    def rect(cls, id: str, xmin: float, ymin: float, xmax: float, ymax: float,
             floor_m: float = -math.inf, ceiling_m: float = math.inf) -> Zone:
        """An axis-aligned rectangle ``[xmin, ymin, xmax, ymax]`` (the paper's obstacles)."""
        _finite((xmin, ymin, xmax, ymax), f"zone {id}")
        if not (xmin < xmax and ymin < ymax):
            raise InvalidZoneError(f"zone {id}: rect needs xmin < xmax and ymin < ymax")
        return cls(id, shapely.box(xmin, ymin, xmax, ymax), floor_m, ceiling_m)

    @classmethod
    def polygon(cls, id: str, points: Sequence[Sequence[float]], floor_m: float = -math.inf,
                ceiling_m: float = math.inf) -> Zone:
        """A simple polygon (convex or not) from its vertices; the ring may be open or closed."""
        pts = [tuple(float(c) for c in p) for p in points]
        if any(len(p) != 2 for p in pts):
            raise InvalidZoneError(f"zone {id}: every vertex needs exactly two coordinates")
        _finite((c for p in pts for c in p), f"zone {id}")
        if len(pts) > 1 and pts[0] == pts[-1]:
            pts = pts[:-1]
        if len(set(pts)) < 3:
            raise InvalidZoneError(f"zone {id}: a polygon needs at least 3 distinct vertices")
        return cls(id, Polygon(pts), floor_m, ceiling_m)

    @classmethod
    def disc(cls, id: str, center: Sequence[float], radius_m: float,
             chord_error_m: float = DEFAULT_CHORD_ERROR_M, floor_m: float = -math.inf,
             ceiling_m: float = math.inf) -> Zone:
        """A circle, stored as the containing polygon with chord error <= ``chord_error_m``."""
        c = (float(center[0]), float(center[1]))
        return cls(id, circle_polygon(c, float(radius_m), chord_error_m), floor_m, ceiling_m,
                   circle=(c, float(radius_m)), chord_error_m=chord_error_m)

    # -- queries ----------------------------------------------------------------------------
    def applies_at(self, altitude_m: float | None) -> bool:
        """True iff the zone restricts flight at ``altitude_m`` (None: every zone applies)."""
        return altitude_m is None or self.floor_m <= altitude_m <= self.ceiling_m

    def inflated(self, margin_m: float) -> Polygon:
        """The zone grown by ``margin_m``: a polygon containing its Minkowski sum with a disc."""
        if margin_m == 0:
            return self.shape
        if margin_m < 0 or not math.isfinite(margin_m):
            raise InvalidZoneError(f"margin must be finite and >= 0, got {margin_m!r}")
        if self.circle is not None:
            center, radius = self.circle
            return circle_polygon(center, radius + margin_m, self.chord_error_m)
        grown = self.shape.buffer(margin_m, join_style="mitre", mitre_limit=MITRE_LIMIT)
        assert isinstance(grown, Polygon)
        return grown

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Zone):
            return NotImplemented
        return (self.id, self.wkb, self.floor_m, self.ceiling_m) == (
            other.id, other.wkb, other.floor_m, other.ceiling_m)

    def __hash__(self) -> int:
        return hash((self.id, self.wkb))
