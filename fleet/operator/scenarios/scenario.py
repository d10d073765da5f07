"""Scenario files: one UAV's mission and its no-fly zones, as JSON, for ``fleet plan``/``replan``.

Format
------

A scenario is one JSON object in the local metric frame (x east, y north, metres)::

    {
      "name": "fig7a",                                   optional, default: the file's stem
      "bounds": [xmin, ymin, xmax, ymax],                optional operating area (edge allowed)
      "start": [x, y],                                   required
      "final": [x, y],                                   required
      "targets": [[x, y], ...],                          required (may be empty), or
                 [{"id": "T1", "xy": [x, y]}, ...],      with ids (the two forms may be mixed)
      "zones": [                                         optional, default []
        {"id": "Z1", "rect": [xmin, ymin, xmax, ymax]},
        {"id": "Z2", "polygon": [[x, y], [x, y], [x, y], ...]},
        {"id": "Z3", "circle": {"center": [x, y], "radius": r}},
        ...
      ],
      "new_zones": [ ...same shapes... ],                optional: zones appearing after the
                                                         first plan (used by ``fleet replan``)
      "margin": 0.0,                                     optional safety margin (m), >= 0
      "ordering": "paper" | "best" | "fixed",            optional, default "best"
      "altitude_m": 50.0                                 optional flight altitude (m)
    }

Rules:

- Unknown keys are errors, at every level (a typo must not pass silently).
- Every number must be a finite JSON number (no NaN, no Infinity, no booleans); coordinates
  within 1e9 m of the origin.
- ``rect`` is ``[xmin, ymin, xmax, ymax]`` with ``xmin < xmax`` and ``ymin < ymax``.
- ``polygon`` is a simple ring of at least 3 distinct vertices, open or closed, convex or not;
  a self-intersecting ring is an error.
- ``circle`` needs ``0 < radius <= 500 km``. The planner stores it as the regular polygon
  *containing* the circle (chord error <= 0.25 m), so paths keep clear of the true circle.
- A zone may carry an altitude band: ``"floor_m"``/``"ceiling_m"`` (default: unbounded,
  ``floor_m <= ceiling_m``). With ``altitude_m`` set, only zones whose band contains that
  altitude are obstacles; without it every zone is.
- Zone ids are optional. The default id is the index with a prefix: ``"Z0"``, ``"Z1"``... for
  ``zones`` and ``"N0"``, ``"N1"``... for ``new_zones``. All ids (given or default) must be
  unique over ``zones`` and ``new_zones`` together.
- Target ids are optional too (default label ``"T0"``, ``"T1"``...: the 0-based index used in
  plan files) and must be unique.
- ``start`` and ``final`` must lie within ``bounds``. A target inside a zone, outside the
  bounds or sealed off is not an error: the plan lists it as unreachable.
- Touching a zone's boundary is allowed, and so is the bounds' edge: a zone that ends exactly
  on the bounds' edge leaves a zero-width gap a path may slide through. To seal a passage,
  let the zone extend past the bounds (as the walls of ``maze.json`` do).

Errors name the offending field, e.g. ``scenario.zones[2].rect: xmin must be < xmax``.

Bundled scenarios (``fleet/scenarios/*.json``: fig7a, fig7b, fig7c, maze, city) are loaded with
:func:`load_bundled`; they work from any current directory.

Commands
--------

::

    fleet plan SCENARIO --out PLAN.json [--ordering paper|best|fixed] [--plot FIG.png]
    fleet replan SCENARIO --out PLAN.json [--ordering paper|best|fixed] [--plot FIG.png]
    fleet demo --out-dir DIR [--json]

- ``SCENARIO`` is a scenario file, or the name of a bundled scenario (``fig7a``) when no such
  file exists. ``--out -`` writes the plan JSON to stdout (the summary then goes to stderr).
  ``--ordering`` overrides the scenario's ``ordering``.
- ``plan`` plans with ``zones``. ``replan`` plans with ``zones``, then applies ``new_zones`` as
  one ``ZoneChange(added=...)`` and repairs the plan: still-clear legs are kept, the others
  recomputed; the file holds the repaired plan.
- ``demo`` plans and replans the bundled ``fig7a``, writes ``DIR/plan.json``,
  ``DIR/replan.json`` and ``DIR/fig7a.png`` and prints a short summary (``--json``: as JSON).
  ``make demo`` runs ``fleet demo --out-dir out/demo``.
- Exit codes: 0 planned (unreachable targets are reported on stderr, not failures); 1 an
  output file could not be written; 2 bad usage, a bad scenario file (missing, not JSON, a bad
  field) or a problem the planner rejects, with one line on stderr, ``error: <field>: <why>``,
  never a traceback.

Plan files
----------

Indices are 0-based into ``targets``; coordinates as in the scenario, at full precision::

    {
      "scenario": "fig7a", "status": "exact" | "partial" | "final_unreachable",
      "ordering": "paper",
      "order": [1, 4, 0, 2, 3],                    targets in visiting order
      "legs": [{"from": null, "to": 1, "waypoints": [[x, y], ...], "length": L}, ...],
      "length": total, "unreachable": [target indices], "escape": null | [[x, y], [x, y]],
      "plan_ms": t,
      "target_ids": ["T1", ...],                   only if the scenario gave target ids
      "repair": {"kept": [leg indices], "recomputed": [leg indices],
                 "reoptimised": [leg indices], "repair_ms": t}        only after replan
    }

- One leg per consecutive pair of start, the ordered targets and final; each leg's waypoints
  include both ends; ``from``/``to`` are target indices, ``null`` for the start / the final.
- ``length`` is the sum of the legs' lengths plus the escape's.
- ``status``: ``exact`` (every target reached), ``partial`` (some ``unreachable``: inside a
  zone, outside the bounds, or sealed off), ``final_unreachable`` (the plan ends at the last
  reachable target).
- ``escape``: when the start is inside a zone, ``[start, exit]``, the shortest way out; the
  first leg then begins at ``exit``.
- ``plan_ms``/``repair_ms``: wall time (``time.perf_counter``) of ``plan()``/``repair()`` only.
- ``repair`` leg indices refer to the repaired plan's legs; ``kept`` + ``recomputed`` are all of
  them; ``reoptimised`` (a subset of ``recomputed``) are legs a removed zone may have shortened.

Figures
-------

``--plot FIG.png`` draws a figure like the paper's Fig. 7: grey zones (hatched outlines for
zones not at the flight altitude, dotted safety margins), new zones in yellow, cyan targets
labelled ``id (#visit)``, a red start, a blue final, green corner waypoints, the black path,
repaired (recomputed) legs in blue, an escape in orange dashes, unreachable targets crossed in
red, and, for a replan, the original path thin, dashed and grey.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from shapely.geometry import MultiPoint, Polygon
from shapely.validation import explain_validity

from planner_core import Bounds, PlannerError, Problem, Zone
from planner_core.planner import ORDERINGS

XY = tuple[float, float]

ROOT = "scenario"
BUNDLED_PACKAGE, BUNDLED_DIR = "fleet", "scenarios"  #: package data, not a package
TOP_KEYS = ("name", "bounds", "start", "final", "targets", "zones", "new_zones", "margin",
            "ordering", "altitude_m")
ZONE_KEYS = ("id", "rect", "polygon", "circle", "floor_m", "ceiling_m")
SHAPE_KEYS = ("rect", "polygon", "circle")
CIRCLE_KEYS = ("center", "radius")
TARGET_KEYS = ("id", "xy")
#: Coordinates are local metres; beyond this they are surely a mistake (and the planner's
#: unbounded free space ends at 1e12 m).
MAX_COORD_M = 1e9
#: Larger circles would become polygons of many thousands of sides (chord error 0.25 m).
MAX_RADIUS_M = 500_000.0


class _Obj(dict[str, Any]):
    """A decoded JSON object that remembers keys given more than once."""

    duplicates: tuple[str, ...] = ()


def _pairs(pairs: list[tuple[str, Any]]) -> _Obj:
    obj = _Obj(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        dup: list[str] = []
        for k, _ in pairs:
            if k in seen:
                dup.append(k)
            seen.add(k)
        obj.duplicates = tuple(dup)
    return obj


class ScenarioError(ValueError):
    """A scenario that cannot be used; ``str()`` is one line naming the field."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario (see the module docstring for the file format)."""

    name: str
    start: XY
    final: XY
    targets: tuple[XY, ...]
    zones: tuple[Zone, ...] = ()
    new_zones: tuple[Zone, ...] = ()
    bounds: Bounds | None = None
    margin: float = 0.0
    ordering: str = "best"
    altitude_m: float | None = None
    target_ids: tuple[str, ...] | None = None  #: None when no target was given an id

    def target_label(self, i: int) -> str:
        """The target's id if the file gave ids, else ``T<index>``."""
        return self.target_ids[i] if self.target_ids is not None else f"T{i}"

    def problem(self, ordering: str | None = None, *, with_new_zones: bool = False) -> Problem:
        """The planner problem (the first plan's zones; ``with_new_zones``: all zones)."""
        zones = self.zones + self.new_zones if with_new_zones else self.zones
        return Problem(start=self.start, final=self.final, targets=self.targets, zones=zones,
                       bounds=self.bounds, margin_m=self.margin, altitude_m=self.altitude_m,
                       ordering=ordering or self.ordering)


# -- loading ------------------------------------------------------------------------------------
def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises :class:`ScenarioError` (one-line message)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError("", f"scenario file not found: {str(p)!r}") from None
    except IsADirectoryError:
        raise ScenarioError("", f"scenario path is a directory: {str(p)!r}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError("", f"cannot read scenario file {str(p)!r}: {exc}") from None
    return parse_scenario_text(text, default_name=p.stem, source=str(p))


def bundled_names() -> list[str]:
    """Names of the scenarios shipped in ``fleet/scenarios``."""
    files = resources.files(BUNDLED_PACKAGE).joinpath(BUNDLED_DIR)
    return sorted(f.name[:-5] for f in files.iterdir() if f.name.endswith(".json"))


def load_bundled(name: str) -> Scenario:
    """A bundled scenario by name (``fig7a``...), independent of the current directory."""
    names = bundled_names()
    if name not in names:
        raise ScenarioError("", f"no bundled scenario {name!r} (have: {', '.join(names)})")
    res = resources.files(BUNDLED_PACKAGE).joinpath(BUNDLED_DIR, f"{name}.json")
    return parse_scenario_text(res.read_text(encoding="utf-8"), default_name=name,
                               source=f"bundled:{name}")


def resolve_scenario(arg: str) -> Scenario:
    """A scenario from a CLI argument: a file path, or a bundled name if no such file exists."""
    p = Path(arg)
    if not p.exists() and p.suffix == "" and len(p.parts) == 1 and arg in bundled_names():
        return load_bundled(arg)
    return load_scenario(p)


def parse_scenario_text(text: str, default_name: str = "scenario",
                        source: str = "scenario") -> Scenario:
    """Parse JSON text (NaN and Infinity literals are rejected by validation, with a path)."""
    try:
        data = json.loads(text, object_pairs_hook=_pairs)
    except json.JSONDecodeError as exc:
        raise ScenarioError("", f"{source}: not valid JSON: {exc.msg} at line {exc.lineno} "
                                f"column {exc.colno}") from None
    except RecursionError:
        raise ScenarioError("", f"{source}: not valid JSON: nested too deeply") from None
    return parse_scenario(data, default_name=default_name)


def parse_scenario(data: Any, default_name: str = "scenario") -> Scenario:
    """Validate a decoded JSON value; raises :class:`ScenarioError` naming the bad field."""
    obj = _object(data, ROOT, TOP_KEYS, required=("start", "final", "targets"))
    name = default_name
    if "name" in obj:
        name = _string(obj["name"], f"{ROOT}.name")
    bounds = None
    if "bounds" in obj and obj["bounds"] is not None:
        xmin, ymin, xmax, ymax = _box(obj["bounds"], f"{ROOT}.bounds")
        bounds = Bounds(xmin, ymin, xmax, ymax)
    start = _point(obj["start"], f"{ROOT}.start")
    final = _point(obj["final"], f"{ROOT}.final")
    if bounds is not None:
        for key, xy in (("start", start), ("final", final)):
            if not bounds.covers(xy):
                raise ScenarioError(f"{ROOT}.{key}", f"{_fmt(xy)} is outside the bounds "
                                    f"{_fmt((bounds.xmin, bounds.ymin, bounds.xmax, bounds.ymax))}")
    targets, target_ids = _targets(obj["targets"], f"{ROOT}.targets")
    used: dict[str, str] = {}
    zones = _zones(obj.get("zones", []), f"{ROOT}.zones", "Z", used)
    new_zones = _zones(obj.get("new_zones", []), f"{ROOT}.new_zones", "N", used)
    margin = 0.0
    if "margin" in obj:
        margin = _number(obj["margin"], f"{ROOT}.margin")
        if not 0 <= margin <= MAX_RADIUS_M:
            raise ScenarioError(f"{ROOT}.margin", f"must be >= 0 and <= {MAX_RADIUS_M:g} m, "
                                f"got {margin:g}")
    ordering = "best"
    if "ordering" in obj:
        ordering = _string(obj["ordering"], f"{ROOT}.ordering")
        if ordering not in ORDERINGS:
            raise ScenarioError(f"{ROOT}.ordering", f"expected one of {', '.join(ORDERINGS)}, "
                                f"got {ordering!r}")
    altitude = None
    if "altitude_m" in obj and obj["altitude_m"] is not None:
        altitude = _number(obj["altitude_m"], f"{ROOT}.altitude_m")
    scenario = Scenario(name=name, start=start, final=final, targets=targets, zones=zones,
                        new_zones=new_zones, bounds=bounds, margin=margin, ordering=ordering,
                        altitude_m=altitude, target_ids=target_ids)
    try:  # the planner's own checks, reported in the same one-line form
        scenario.problem()
        scenario.problem(with_new_zones=True)
    except PlannerError as exc:
        raise ScenarioError(ROOT, str(exc)) from None
    return scenario


# -- pieces -------------------------------------------------------------------------------------
def _fmt(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:g}" for v in values) + "]"


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__  # pragma: no cover - json.loads makes only the above


def _object(value: Any, path: str, keys: Sequence[str],
            required: Sequence[str] = ()) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(path, f"expected an object, got {_kind(value)}")
    dup = getattr(value, "duplicates", ())
    if dup:
        raise ScenarioError(f"{path}.{dup[0]}", "key given more than once")
    unknown = [k for k in value if k not in keys]
    if unknown:
        raise ScenarioError(f"{path}.{unknown[0]}", f"unknown key (allowed: {', '.join(keys)})")
    for k in required:
        if k not in value:
            raise ScenarioError(f"{path}.{k}", "missing required field")
    return value


def _list(value: Any, path: str) -> list[Any]:
    if not isinstance(value, list):
        raise ScenarioError(path, f"expected a list, got {_kind(value)}")
    return value


def _string(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise ScenarioError(path, f"expected a string, got {_kind(value)}")
    if not value.strip():
        raise ScenarioError(path, "must not be empty")
    return value


def _number(value: Any, path: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(path, f"expected a number, got {_kind(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ScenarioError(path, f"must be a finite number, got {value!r}")
    return x


def _coord(value: Any, path: str) -> float:
    x = _number(value, path)
    if abs(x) > MAX_COORD_M:
        raise ScenarioError(path, f"must be within +-{MAX_COORD_M:g} m of the origin, got {x:g}")
    return x


def _point(value: Any, path: str) -> XY:
    items = _list(value, path)
    if len(items) != 2:
        raise ScenarioError(path, f"expected [x, y], got a list of {len(items)}")
    return (_coord(items[0], f"{path}[0]"), _coord(items[1], f"{path}[1]"))


def _box(value: Any, path: str) -> tuple[float, float, float, float]:
    items = _list(value, path)
    if len(items) != 4:
        raise ScenarioError(path, f"expected [xmin, ymin, xmax, ymax], got a list of {len(items)}")
    xmin, ymin, xmax, ymax = (_coord(v, f"{path}[{i}]") for i, v in enumerate(items))
    if not xmin < xmax:
        raise ScenarioError(path, f"xmin must be < xmax (got {xmin:g} and {xmax:g})")
    if not ymin < ymax:
        raise ScenarioError(path, f"ymin must be < ymax (got {ymin:g} and {ymax:g})")
    return xmin, ymin, xmax, ymax


def _targets(value: Any, path: str) -> tuple[tuple[XY, ...], tuple[str, ...] | None]:
    items = _list(value, path)
    xys: list[XY] = []
    ids: list[str | None] = []
    for i, item in enumerate(items):
        here = f"{path}[{i}]"
        if isinstance(item, dict):
            obj = _object(item, here, TARGET_KEYS, required=("xy",))
            xys.append(_point(obj["xy"], f"{here}.xy"))
            ids.append(_string(obj["id"], f"{here}.id") if "id" in obj else None)
        elif isinstance(item, list):
            xys.append(_point(item, here))
            ids.append(None)
        else:
            raise ScenarioError(here, f"expected [x, y] or {{\"id\": ..., \"xy\": [x, y]}}, "
                                f"got {_kind(item)}")
    if all(t is None for t in ids):
        return tuple(xys), None
    labels = [t if t is not None else f"T{i}" for i, t in enumerate(ids)]
    seen: dict[str, int] = {}
    for i, label in enumerate(labels):
        if label in seen:
            raise ScenarioError(f"{path}[{i}].id", f"duplicate target id {label!r} "
                                f"(also {path}[{seen[label]}])")
        seen[label] = i
    return tuple(xys), tuple(labels)


def _zones(value: Any, path: str, prefix: str, used: dict[str, str]) -> tuple[Zone, ...]:
    items = _list(value, path)
    return tuple(_zone(item, f"{path}[{i}]", f"{prefix}{i}", used)
                 for i, item in enumerate(items))


def _zone(value: Any, path: str, default_id: str, used: dict[str, str]) -> Zone:
    obj = _object(value, path, ZONE_KEYS)
    shapes = [k for k in SHAPE_KEYS if k in obj]
    if len(shapes) != 1:
        got = f"got {' and '.join(shapes)}" if shapes else "got none"
        raise ScenarioError(path, f"needs exactly one of rect, polygon, circle ({got})")
    zid = _string(obj["id"], f"{path}.id") if "id" in obj else default_id
    where = f"{path}.id" if "id" in obj else path
    if zid in used:
        hint = "" if "id" in obj else " (a default id: give this zone an explicit id)"
        raise ScenarioError(where, f"zone id {zid!r} is already used by {used[zid]}{hint}")
    used[zid] = path
    floor = _number(obj["floor_m"], f"{path}.floor_m") if "floor_m" in obj else -math.inf
    ceiling = _number(obj["ceiling_m"], f"{path}.ceiling_m") if "ceiling_m" in obj else math.inf
    if floor > ceiling:
        raise ScenarioError(f"{path}.floor_m", f"floor {floor:g} m is above ceiling {ceiling:g} m")
    kind = shapes[0]
    here = f"{path}.{kind}"
    try:
        if kind == "rect":
            xmin, ymin, xmax, ymax = _box(obj["rect"], here)
            return Zone.rect(zid, xmin, ymin, xmax, ymax, floor_m=floor, ceiling_m=ceiling)
        if kind == "polygon":
            pts = [_point(p, f"{here}[{i}]") for i, p in enumerate(_list(obj["polygon"], here))]
            ring = pts[:-1] if len(pts) > 1 and pts[0] == pts[-1] else pts
            if len(set(ring)) < 3:
                raise ScenarioError(here, "a polygon needs at least 3 distinct vertices")
            if MultiPoint(ring).convex_hull.area <= 0:
                raise ScenarioError(here, "polygon has no area (its vertices are collinear)")
            poly = Polygon(ring)
            if not poly.is_valid:
                why = explain_validity(poly)
                what = "self-intersecting polygon" if "Self-intersection" in why else \
                    "invalid polygon"
                raise ScenarioError(here, f"{what} ({why})")
            if poly.area <= 0:
                raise ScenarioError(here, "polygon has no area")
            return Zone.polygon(zid, ring, floor_m=floor, ceiling_m=ceiling)
        circle = _object(obj["circle"], here, CIRCLE_KEYS, required=CIRCLE_KEYS)
        center = _point(circle["center"], f"{here}.center")
        radius = _number(circle["radius"], f"{here}.radius")
        if not radius > 0:
            raise ScenarioError(f"{here}.radius", f"must be > 0, got {radius:g}")
        if radius > MAX_RADIUS_M:
            raise ScenarioError(f"{here}.radius", f"must be <= {MAX_RADIUS_M:g} m, got {radius:g}")
        return Zone.disc(zid, center, radius, floor_m=floor, ceiling_m=ceiling)
    except PlannerError as exc:  # anything the planner still objects to
        raise ScenarioError(here, str(exc)) from None
