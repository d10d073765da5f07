"""Fleet scenarios: several UAVs, shared targets, zones and timed zone events, for ``fleet up``.

The planner scenario format (``fleet/operator/scenarios/scenario.py``) extended with a
geographic origin, several UAV starts and timed zone events. Local metres (x east, y north)
about ``origin``::

    {
      "name": "city5",
      "origin": [lon, lat],                     required: the fleet origin (local frame centre)
      "area_radius_m": 5000,                    optional: the map service's operating area
      "altitude_m": 60, "speed_m_s": 12,        optional flight altitude (AGL) and speed
      "margin_m": 0.0, "hover_s": 2.0,          optional safety margin, default hover per target
      "separation": {"horizontal_m": 30, "vertical_m": 15, "time_s": 5},
                                                optional UAV-UAV separation minima (these defaults)
      "uavs": [{"id": "uav1", "start": [x, y], "final": [x, y]}, ...],
                                                "final" optional (default: back to "start")
      "targets": [[x, y], {"id": "T1", "xy": [x, y], "hover_s": 5}, ...],
      "zones": [ ...zones as in planner scenarios: rect / polygon / circle, floor_m, ceiling_m ],
      "events": [{"at_s": 30, "add": {zone}}, {"at_s": 60, "remove": "Z3"}, ...]
    }

``at_s`` is simulated seconds after every UAV has its first path (``fleet up`` divides by the
time scale; it waits at most 60 s of wall time for the first paths).
Unknown keys are errors; errors name the field, like planner scenarios.

Targets are shared among the UAVs by a simple rule until the coordinator exists: sort the
targets by bearing around the UAVs' mean start, starting after the widest empty sector, cut
the sorted list into as many contiguous runs as there are UAVs (sizes differing by at most
one), and give each run (largest first) to the free UAV whose start is nearest to the run's
mean point.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.operator.scenarios.scenario import (
    ScenarioError,
    _list,
    _number,
    _object,
    _pairs,
    _point,
    _string,
    _zone,
)
from planner_core import Zone

XY = tuple[float, float]
TOP_KEYS = ("name", "origin", "area_radius_m", "altitude_m", "speed_m_s", "margin_m", "hover_s",
            "separation",
            "uavs", "targets", "zones", "events")
UAV_KEYS = ("id", "start", "final")
TARGET_KEYS = ("id", "xy", "hover_s")
EVENT_KEYS = ("at_s", "add", "remove")
ROOT = "fleet_scenario"
DEFAULT_MINIMA = wire.SeparationMinima()


@dataclass(frozen=True)
class UavSpec:
    id: str
    start: XY
    final: XY


@dataclass(frozen=True)
class TargetSpec:
    id: str
    xy: XY
    hover_s: float


@dataclass(frozen=True)
class ZoneEvent:
    at_s: float
    add: Zone | None = None
    remove: str | None = None


@dataclass(frozen=True)
class FleetScenario:
    name: str
    origin: tuple[float, float]
    uavs: tuple[UavSpec, ...]
    targets: tuple[TargetSpec, ...]
    zones: tuple[Zone, ...]
    events: tuple[ZoneEvent, ...]
    altitude_m: float = 60.0
    speed_m_s: float = 12.0
    margin_m: float = 0.0
    area_radius_m: float = 5000.0
    separation: wire.SeparationMinima = DEFAULT_MINIMA

    @property
    def frame(self) -> LocalFrame:
        return LocalFrame.at(self.origin)


def parse_fleet_scenario(data: Any, default_name: str = "fleet") -> FleetScenario:
    obj = _object(data, ROOT, TOP_KEYS, required=("origin", "uavs", "targets"))
    lon, lat = (_number(v, f"{ROOT}.origin[{i}]") for i, v in enumerate(
        _list(obj["origin"], f"{ROOT}.origin")))
    if not (-180 <= lon <= 180 and -85 < lat < 85):
        raise ScenarioError(f"{ROOT}.origin", f"not a (lon, lat) in degrees: {[lon, lat]}")

    def positive(key: str, default: float) -> float:
        if key not in obj:
            return default
        value = _number(obj[key], f"{ROOT}.{key}")
        if not value > 0:
            raise ScenarioError(f"{ROOT}.{key}", f"must be > 0, got {value:g}")
        return value

    hover_default = _number(obj.get("hover_s", 2.0), f"{ROOT}.hover_s")
    if hover_default < 0:
        raise ScenarioError(f"{ROOT}.hover_s", "must be >= 0")
    uavs = _uavs(obj["uavs"])
    targets = _targets(obj["targets"], hover_default)
    used: dict[str, str] = {}
    zones = tuple(_zone(z, f"{ROOT}.zones[{i}]", f"Z{i}", used)
                  for i, z in enumerate(_list(obj.get("zones", []), f"{ROOT}.zones")))
    events = _events(obj.get("events", []), used)
    margin = _number(obj.get("margin_m", 0.0), f"{ROOT}.margin_m")
    if margin < 0:
        raise ScenarioError(f"{ROOT}.margin_m", "must be >= 0")
    name = _string(obj["name"], f"{ROOT}.name") if "name" in obj else default_name
    minima = _separation(obj.get("separation", {}))
    _check_pads(uavs, minima)
    return FleetScenario(name, (lon, lat), uavs, targets, zones, events,
                         positive("altitude_m", 60.0), positive("speed_m_s", 12.0), margin,
                         positive("area_radius_m", 5000.0), minima)


def pad_spacing_m(minima: wire.SeparationMinima) -> float:
    """How far apart ``fleet up`` puts the pads of UAVs it adds beyond the scenario's own:
    10 m more than the horizontal minimum, and never less than 40 m."""
    return max(40.0, minima.horizontal_m + 10.0)


def _check_pads(uavs: tuple[UavSpec, ...], minima: wire.SeparationMinima) -> None:
    """Two UAVs' pads (starts and finals) closer than the horizontal separation minimum would
    make every take-off or landing beside a parked UAV a loss of separation: refused."""
    pads = [(u.id, kind, xy) for u in uavs for kind, xy in (("start", u.start), ("final", u.final))]
    for i, (a, kind_a, pa) in enumerate(pads):
        for b, kind_b, pb in pads[i + 1:]:
            d = math.dist(pa, pb)
            if a != b and d < minima.horizontal_m:
                raise ScenarioError(
                    f"{ROOT}.uavs", f"{a}'s {kind_a} and {b}'s {kind_b} are {d:.1f} m apart, "
                    f"closer than the horizontal separation minimum {minima.horizontal_m:g} m: "
                    "spread the pads or lower separation.horizontal_m")


def _separation(value: Any) -> wire.SeparationMinima:
    here = f"{ROOT}.separation"
    obj = _object(value, here, ("horizontal_m", "vertical_m", "time_s"), required=())
    out: dict[str, float] = {}
    for key, raw in obj.items():
        number = _number(raw, f"{here}.{key}")
        if not (0 <= number <= (3600 if key == "time_s" else 10_000)):
            raise ScenarioError(f"{here}.{key}", f"must be >= 0 (and not absurd), got {number:g}")
        out[key] = number
    return wire.SeparationMinima(**out)


def _uavs(value: Any) -> tuple[UavSpec, ...]:
    items = _list(value, f"{ROOT}.uavs")
    if not items:
        raise ScenarioError(f"{ROOT}.uavs", "needs at least one UAV")
    out: list[UavSpec] = []
    for i, item in enumerate(items):
        here = f"{ROOT}.uavs[{i}]"
        u = _object(item, here, UAV_KEYS, required=("id", "start"))
        uid = _string(u["id"], f"{here}.id")
        if any(o.id == uid for o in out):
            raise ScenarioError(f"{here}.id", f"duplicate UAV id {uid!r}")
        start = _point(u["start"], f"{here}.start")
        final = _point(u["final"], f"{here}.final") if "final" in u else start
        out.append(UavSpec(uid, start, final))
    return tuple(out)


def _targets(value: Any, hover_default: float) -> tuple[TargetSpec, ...]:
    out: list[TargetSpec] = []
    for i, item in enumerate(_list(value, f"{ROOT}.targets")):
        here = f"{ROOT}.targets[{i}]"
        if isinstance(item, list):
            out.append(TargetSpec(f"T{i}", _point(item, here), hover_default))
            continue
        t = _object(item, here, TARGET_KEYS, required=("xy",))
        hover = _number(t.get("hover_s", hover_default), f"{here}.hover_s")
        if hover < 0:
            raise ScenarioError(f"{here}.hover_s", "must be >= 0")
        tid = _string(t["id"], f"{here}.id") if "id" in t else f"T{i}"
        if any(o.id == tid for o in out):
            raise ScenarioError(f"{here}.id", f"duplicate target id {tid!r}")
        out.append(TargetSpec(tid, _point(t["xy"], f"{here}.xy"), hover))
    return tuple(out)


def _events(value: Any, used: dict[str, str]) -> tuple[ZoneEvent, ...]:
    out: list[ZoneEvent] = []
    for i, item in enumerate(_list(value, f"{ROOT}.events")):
        here = f"{ROOT}.events[{i}]"
        e = _object(item, here, EVENT_KEYS, required=("at_s",))
        at_s = _number(e["at_s"], f"{here}.at_s")
        if at_s < 0:
            raise ScenarioError(f"{here}.at_s", "must be >= 0")
        if ("add" in e) == ("remove" in e):
            raise ScenarioError(here, "needs exactly one of add, remove")
        if "add" in e:
            out.append(ZoneEvent(at_s, add=_zone(e["add"], f"{here}.add", f"E{i}", used)))
        else:
            zid = _string(e["remove"], f"{here}.remove")
            if zid not in used:
                raise ScenarioError(f"{here}.remove", f"no zone {zid!r} in zones or events")
            out.append(ZoneEvent(at_s, remove=zid))
    return tuple(sorted(out, key=lambda ev: ev.at_s))


def load_fleet_scenario(path: str | Path) -> FleetScenario:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(str(p), f"cannot read: {exc.strerror or exc}") from None
    return parse_fleet_text(text, p.stem)


def parse_fleet_text(text: str, default_name: str) -> FleetScenario:
    try:
        data = json.loads(text, object_pairs_hook=_pairs)
    except json.JSONDecodeError as exc:
        raise ScenarioError(ROOT, f"not valid JSON ({exc.msg}, line {exc.lineno})") from None
    return parse_fleet_scenario(data, default_name)


def resolve_fleet_scenario(arg: str) -> FleetScenario:
    """A file path, or the name of a bundled fleet scenario (``fleet/scenarios/fleets/*.json``)."""
    if Path(arg).exists():
        return load_fleet_scenario(arg)
    res = resources.files("fleet").joinpath("scenarios", "fleets", f"{arg}.json")
    if not res.is_file():
        raise ScenarioError(arg, "no such file, and no bundled fleet scenario of that name")
    return parse_fleet_text(res.read_text(), arg)


# --- sharing the targets, and the wire forms --------------------------------------------


def split_targets(sc: FleetScenario) -> dict[str, list[TargetSpec]]:
    """The documented simple rule (module docstring): bearing-sorted runs, nearest start."""
    n = len(sc.uavs)
    cx = sum(u.start[0] for u in sc.uavs) / n
    cy = sum(u.start[1] for u in sc.uavs) / n
    ordered = sorted(sc.targets, key=lambda t: (math.atan2(t.xy[1] - cy, t.xy[0] - cx), t.id))
    if len(ordered) > 1:  # start the circle after its widest empty sector
        ang = [math.atan2(t.xy[1] - cy, t.xy[0] - cx) for t in ordered]
        gaps = [(ang[(i + 1) % len(ang)] - ang[i]) % (2 * math.pi) for i in range(len(ang))]
        cut = max(range(len(gaps)), key=lambda i: (gaps[i], -i)) + 1
        ordered = ordered[cut:] + ordered[:cut]
    runs: list[list[TargetSpec]] = []
    k = 0
    for i in range(n):
        size = len(ordered) // n + (1 if i < len(ordered) % n else 0)
        runs.append(ordered[k:k + size])
        k += size
    free = list(sc.uavs)
    out: dict[str, list[TargetSpec]] = {u.id: [] for u in sc.uavs}
    for run in sorted(runs, key=len, reverse=True):
        if not run:
            continue
        mx = sum(t.xy[0] for t in run) / len(run)
        my = sum(t.xy[1] for t in run) / len(run)
        u = min(free, key=lambda u: (math.dist(u.start, (mx, my)), u.id))
        free.remove(u)
        out[u.id] = run
    return out


def wire_zone(zone: Zone, frame: LocalFrame) -> wire.Zone:
    """A planner zone (local metres) as a wire zone (WGS84), AGL limits."""
    if zone.circle is not None:
        center, radius = zone.circle
        geometry: dict[str, Any] = {"type": "Circle", "center": list(frame.to_wgs84(*center)),
                                    "radius_m": radius}
    else:
        ring = [list(frame.to_wgs84(x, y)) for x, y in zone.shape.exterior.coords]
        geometry = {"type": "Polygon", "coordinates": [ring]}
    lower = zone.floor_m if math.isfinite(zone.floor_m) else 0.0
    upper = zone.ceiling_m if math.isfinite(zone.ceiling_m) else 10_000.0
    return wire.Zone.model_validate({"id": zone.id, "name": zone.id, "geometry": geometry,
                                     "lower": {"value": max(lower, 0.0)},
                                     "upper": {"value": upper}})
