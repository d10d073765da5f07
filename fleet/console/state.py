"""What the console's page shows, built from contract messages only (live or replayed).

:class:`ConsoleState` is fed the fleet's own messages (:class:`~fleet.contract.messages.Telemetry`,
``Path``, ``Progress``, ``CoordinatorStatus`` and the map service's zone set as a
:class:`~fleet.services.map_client.MapState`) and keeps, per UAV, the latest of each. It is
thread-safe (Zenoh callbacks feed it from their threads) and *batches*: :meth:`take_update`
returns everything that changed since the last call as one JSON-ready dict (or None), which the
server pushes to every page at a fixed rate; :meth:`full` is the whole picture for a new page.

The page's JSON is plain data in WGS84 (lon, lat), like the bus: zones are the wire ``Zone``
dicts themselves; a UAV is ``{"id", "telemetry": {...}, "path": {...}, "targets": {...},
"repairs", "events", "inside"}`` (see :meth:`ConsoleState._uav_json`). An alert is
``{"at", "level", "text", "uav", "kind"}``; ``kind`` names what raised it (``incursion``,
``lease``, ``holding``, ``escaping``, ``unreachable``, ``complete``, ``lost``, ``unassigned``,
``separation``, or ``""`` for the console's own notes).

**Intents** (``uav/<id>/intent``, docs/separation.md): per UAV the latest (by
``path_revision``) as ``{"path_revision", "priority", "t0", "vertices": [[lon, lat, alt_m,
t_s]], "holds": [[lon, lat, wait_s]], "resolution": {...}}``: the page draws it as a dashed
line and shows how its conflicts were resolved. A new intent with conflicts left
(``remaining``) raises a ``separation`` error; one resolved by ``hold`` a warning.

**Incursion check**: once the operating area is known (it fixes the local frame), every
telemetry sample's position is tested exactly (shapely) against the interiors of the zones
active at the sample's time whose band holds its altitude; ``inside`` lists them and entering
one raises an ``incursion`` alert. **Map lease**: a sample whose ``map_lease`` turns
``expired`` raises a ``lease`` alert (and ``fresh`` again an info one); ``map_lease`` and
``hold_reason`` are in the UAV's telemetry.
"""

from __future__ import annotations

import itertools
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import shapely
from shapely.geometry import Point

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.to_planner import planner_zone
from fleet.contract.zone_timing import active_by_own_clock
from fleet.services.map_client import MapState
from planner_core import InvalidZoneError

#: Alerts kept for a new page (the newest).
MAX_ALERTS = 50
#: Repair latencies (compute_ms) kept per UAV for its panel.
MAX_REPAIRS_SHOWN = 10
#: A zone's interior for the incursion alert begins this far inside its boundary (the vehicles'
#: ``CORE_TOL_M`` and ``fleet.operator.launch.incursions.TOLERANCE_M``): a UAV flying along a zone's
#: edge comes back from the WGS84 round trip within ~1e-9 m of it, on either side.
INTERIOR_TOL_M = 1e-6


@dataclass(frozen=True)
class ZoneCore:
    """A restrictive zone as the incursion check sees it: its interior (local metres, prepared)
    and its band (metres above ground, as the planner and the vehicles take it)."""

    id: str
    core: Any
    floor_m: float
    ceiling_m: float


@dataclass
class UavRecord:
    id: str
    telemetry: dict[str, Any] | None = None
    path: dict[str, Any] | None = None
    targets: dict[str, list[float]] = field(default_factory=dict)  # every target seen: lon, lat
    done: set[str] = field(default_factory=set)
    repairs: int = 0
    repair_ms: list[float] = field(default_factory=list)
    allocation: dict[str, Any] | None = None
    last_event: str = ""
    inside: list[str] = field(default_factory=list)  # active zones its last position is inside
    intent: dict[str, Any] | None = None


def heading_deg(velocity_m_s: tuple[float, float, float]) -> float | None:
    """Compass heading (0 north, 90 east) of a velocity (east, north, up); None at rest."""
    east, north, _up = velocity_m_s
    if math.hypot(east, north) < 1e-6:
        return None
    return math.degrees(math.atan2(east, north)) % 360.0


def telemetry_json(t: wire.Telemetry) -> dict[str, Any]:
    return {"seq": t.seq, "time": t.time.timestamp(), "position": list(t.position),
            "alt_m": t.alt_m, "heading_deg": heading_deg(t.velocity_m_s),
            "speed_m_s": math.hypot(t.velocity_m_s[0], t.velocity_m_s[1]),
            "state": t.state.value, "mission_id": t.mission_id,
            "path_revision": t.path_revision, "leg_index": t.leg_index,
            "next_target": t.next_target, "map_lease": t.map_lease,
            "hold_reason": t.hold_reason,
            "waiting_for_separation": t.waiting_for_separation}


def path_json(p: wire.Path, received_at: float) -> dict[str, Any]:
    return {"path_revision": p.path_revision, "map_revision": p.map_revision,
            "mission_id": p.mission_id, "mission_revision": p.mission_revision,
            "legs": [[list(w) for w in leg.waypoints] for leg in p.legs],
            "escape": [list(w) for w in p.escape] if p.escape else None,
            "full_plan": p.repair.full_plan, "kept": list(p.repair.kept),
            "recomputed": list(p.repair.recomputed), "reoptimised": list(p.repair.reoptimised),
            "compute_ms": p.repair.compute_ms, "cause": p.repair.cause,
            "length_m": p.length_m, "unreachable": list(p.unreachable),
            "final_reachable": p.final_reachable, "planned_at": p.planned_at.timestamp(),
            "received_at": received_at}


def intent_json(i: wire.Intent, received_at: float) -> dict[str, Any]:
    """An intent for the page; ``holds``: where it hovers in place, and how long (a vertex
    at the previous one's position, later: a hold, a hover at a target, or a climb)."""
    holds = []
    v = i.vertices
    for a, b in itertools.pairwise(v):
        if (a[0], a[1]) == (b[0], b[1]) and b[3] > a[3] and a[2] == b[2] and a[2] > 0:
            holds.append([b[0], b[1], b[3] - a[3]])
    r = i.resolution
    return {"path_revision": i.path_revision, "priority": i.priority,
            "t0": i.t0.timestamp(), "vertices": [list(x) for x in v], "holds": holds,
            "resolution": {"method": r.method, "against": list(r.against),
                           "remaining": list(r.remaining), "delay_s": r.delay_s,
                           "extra_s": r.extra_s},
            "received_at": received_at}


class ConsoleState:
    """The console's model of the fleet (see the module docstring). ``clock``: wall seconds."""

    def __init__(self, clock: Callable[[], float] = time.time) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self.area: dict[str, Any] | None = None
        self.map_revision = -1
        self.zones: list[dict[str, Any]] = []
        self.active_zone_ids: list[str] = []
        self._frame: LocalFrame | None = None
        self._wire_zones: dict[str, wire.Zone] = {}
        self._cores: list[ZoneCore] = []
        self._core_tree: shapely.STRtree | None = None
        self.uavs: dict[str, UavRecord] = {}
        self.alerts: deque[dict[str, Any]] = deque(maxlen=MAX_ALERTS)
        self._dirty_uavs: set[str] = set()
        self._dirty_zones = False
        self._dirty_area = False
        self._new_alerts: list[dict[str, Any]] = []
        self._alert_seq = 0  #: the last alert's ``seq``

    # --- feeding ------------------------------------------------------------------------

    def _uav(self, uav_id: str) -> UavRecord:
        record = self.uavs.get(uav_id)
        if record is None:
            record = self.uavs[uav_id] = UavRecord(uav_id)
        self._dirty_uavs.add(uav_id)
        return record

    def _alert(self, level: str, text: str, uav_id: str | None = None,
               at: float | None = None, kind: str = "") -> None:
        self._alert_seq += 1
        # ``seq``: a page that got this alert in its full state (taken while the alert was
        # still to be sent as an update) drops it from the next update (console.js)
        alert = {"at": self._clock() if at is None else at, "level": level, "text": text,
                 "uav": uav_id, "kind": kind, "seq": self._alert_seq}
        self.alerts.append(alert)
        self._new_alerts.append(alert)

    def set_area(self, area: wire.OperatingArea) -> None:
        with self._lock:
            self.area = {"origin": list(area.origin), "radius_m": area.radius_m}
            self._dirty_area = True
            self._frame = LocalFrame.at(area.origin)
            self._build_cores()

    def on_map(self, state: MapState) -> None:
        with self._lock:
            self.map_revision = state.revision
            self.zones = [z.model_dump(mode="json") for z in
                          sorted(state.zones.values(), key=lambda z: z.id)]
            self.active_zone_ids = sorted(state.active_zone_ids)
            self._dirty_zones = True
            self._wire_zones = dict(state.zones)
            self._build_cores()

    def _build_cores(self) -> None:
        """The restrictive zones' interiors in the fleet's frame (needs the operating area)."""
        self._cores, self._core_tree = [], None
        if self._frame is None:
            return
        for zone in sorted(self._wire_zones.values(), key=lambda z: z.id):
            if zone.restriction is wire.Restriction.NO_RESTRICTION:
                continue
            try:
                local = planner_zone(zone, self._frame)
            except InvalidZoneError:  # the map service validates zones: should not happen
                continue
            shrunk = local.shape.buffer(-INTERIOR_TOL_M, join_style="mitre")
            core = local.shape if shrunk.is_empty else shrunk
            shapely.prepare(core)
            self._cores.append(ZoneCore(zone.id, core, local.floor_m, local.ceiling_m))
        if self._cores:
            self._core_tree = shapely.STRtree([c.core for c in self._cores])

    def zones_containing(self, t: wire.Telemetry) -> list[str]:
        """The ids of the zones active at ``t.time`` whose interior holds the UAV's reported
        position and whose band holds its altitude (exact; [] before the area is known).

        Active: the map service's active set, or a validity window open at the sample's time
        (as the vehicles judge it, with no lead margin)."""
        if self._frame is None or self._core_tree is None:
            return []
        point = Point(self._frame.to_local(*t.position))
        near = {self._cores[i].id: self._cores[i]
                for i in self._core_tree.query(point).tolist()}  # boxes that hold the point
        if not near:
            return []
        active = active_by_own_clock({z: self._wire_zones[z] for z in near},
                                     set(self.active_zone_ids) & near.keys(), t.time,
                                     margin_s=0.0)
        return sorted(z for z, c in near.items() if z in active
                      and c.floor_m <= t.alt_m <= c.ceiling_m and c.core.contains(point))

    def on_telemetry(self, t: wire.Telemetry) -> None:
        with self._lock:
            record = self._uav(t.uav_id)
            previous = record.telemetry
            if previous is not None and previous["time"] > t.time.timestamp():
                return  # late sample: keep the newest
            record.telemetry = telemetry_json(t)
            record.done |= set(t.targets_done)
            at = t.time.timestamp()
            if previous is not None and previous["state"] != "holding" \
                    and t.state is wire.VehicleState.HOLDING:
                reason = f": {t.hold_reason}" if t.hold_reason else ""
                self._alert("warning", f"{t.uav_id} is holding{reason}", t.uav_id, at,
                            "holding")
            was_expired = previous is not None and previous.get("map_lease") == "expired"
            if t.map_lease == "expired" and not was_expired:
                self._alert("error", f"{t.uav_id}: map lease expired (it no longer knows the "
                            "latest zones)", t.uav_id, at, "lease")
            elif t.map_lease == "fresh" and was_expired:
                self._alert("info", f"{t.uav_id}: map lease fresh again", t.uav_id, at,
                            "lease")
            inside = self.zones_containing(t)
            entered = sorted(set(inside) - set(record.inside))
            if entered:
                self._alert("error", f"{t.uav_id} inside active zone {', '.join(entered)} "
                            f"at {t.alt_m:.0f} m", t.uav_id, at, "incursion")
            record.inside = inside

    def on_path(self, p: wire.Path, received_at: float | None = None) -> None:
        with self._lock:
            record = self._uav(p.uav_id)
            if record.path is not None and record.path["path_revision"] >= p.path_revision:
                return
            record.path = path_json(p, self._clock() if received_at is None else received_at)
            for target in p.targets:
                record.targets[target.id] = list(target.position)
            record.done |= set(p.done_targets)
            if not p.repair.full_plan:
                record.repairs += 1
                record.repair_ms = [*record.repair_ms, p.repair.compute_ms][-MAX_REPAIRS_SHOWN:]
            if p.unreachable:
                self._alert("error", f"{p.uav_id}: unreachable target(s) "
                            f"{', '.join(p.unreachable)}", p.uav_id,
                            p.planned_at.timestamp(), "unreachable")
            if not p.final_reachable:
                self._alert("error", f"{p.uav_id}: final point unreachable", p.uav_id,
                            p.planned_at.timestamp(), "unreachable")

    def on_intent(self, i: wire.Intent, received_at: float | None = None) -> None:
        with self._lock:
            record = self._uav(i.uav_id)
            if record.intent is not None and record.intent["path_revision"] >= i.path_revision:
                return
            at = self._clock() if received_at is None else received_at
            record.intent = intent_json(i, at)
            r = i.resolution
            if r.remaining:
                self._alert("error", f"{i.uav_id}: separation from {', '.join(r.remaining)} "
                            "unresolved (holding where it is)", i.uav_id, at, "separation")
            elif r.method == "hold":
                self._alert("warning", f"{i.uav_id} holds {r.delay_s:.0f} s for separation "
                            f"from {', '.join(r.against)}", i.uav_id, at, "separation")

    def on_progress(self, p: wire.Progress) -> None:
        with self._lock:
            record = self._uav(p.uav_id)
            record.last_event = p.event
            if p.event == "target_reached" and p.target_id:
                record.done.add(p.target_id)
            if p.event in ("holding", "escaping"):
                detail = f": {p.detail}" if p.detail else ""
                self._alert("warning", f"{p.uav_id} {p.event}{detail}", p.uav_id,
                            p.time.timestamp(), p.event)
            elif p.event == "mission_complete":
                self._alert("info", f"{p.uav_id} completed its mission", p.uav_id,
                            p.time.timestamp(), "complete")

    def on_allocation(self, s: wire.CoordinatorStatus) -> None:
        with self._lock:
            for allocation in s.uavs:
                record = self._uav(allocation.uav_id)
                record.allocation = allocation.model_dump(mode="json")
                if allocation.state == "lost":
                    self._alert("error", f"{allocation.uav_id} lost (coordinator)",
                                allocation.uav_id, s.updated_at.timestamp(), "lost")
            for target in s.unassigned:
                self._alert("warning", f"target {target.id} unassigned: {target.reason}",
                            None, s.updated_at.timestamp(), "unassigned")

    def note(self, level: str, text: str) -> None:
        """An alert of the console itself (e.g. the map service is unreachable)."""
        with self._lock:
            self._alert(level, text)

    # --- reading ------------------------------------------------------------------------

    @staticmethod
    def _uav_json(record: UavRecord) -> dict[str, Any]:
        return {"id": record.id, "telemetry": record.telemetry, "path": record.path,
                "targets": {tid: {"position": pos, "done": tid in record.done}
                            for tid, pos in sorted(record.targets.items())},
                "done": sorted(record.done), "repairs": record.repairs,
                "repair_ms": record.repair_ms, "allocation": record.allocation,
                "last_event": record.last_event, "inside": record.inside,
                "intent": record.intent}

    def _zones_json(self) -> dict[str, Any]:
        return {"revision": self.map_revision, "zones": self.zones,
                "active": self.active_zone_ids}

    def full(self) -> dict[str, Any]:
        with self._lock:
            return {"type": "state", "now": self._clock(), "area": self.area,
                    "zones": self._zones_json(),
                    "uavs": {u: self._uav_json(r) for u, r in sorted(self.uavs.items())},
                    "alerts": list(self.alerts)}

    def take_update(self) -> dict[str, Any] | None:
        """Everything changed since the last call (one batch for the page), or None."""
        with self._lock:
            if not (self._dirty_uavs or self._dirty_zones or self._new_alerts
                    or self._dirty_area):
                return None
            update: dict[str, Any] = {
                "type": "update", "now": self._clock(),
                "uavs": {u: self._uav_json(self.uavs[u]) for u in sorted(self._dirty_uavs)},
                "alerts": self._new_alerts}
            if self._dirty_zones:
                update["zones"] = self._zones_json()
            if self._dirty_area:
                update["area"] = self.area
            self._dirty_uavs = set()
            self._dirty_zones = self._dirty_area = False
            self._new_alerts = []
            return update
