"""Every message on the fleet bus: pydantic v2 models, ``extra="forbid"``, a ``kind`` field.

Invariants every model keeps:

- unknown fields are rejected (``extra="forbid"``), NaN and infinities are rejected
  (``allow_inf_nan=False``), so a parsed message is always finite and exactly what was sent;
- every top-level message carries ``kind`` (the discriminator) and ``schema_version``;
- positions are WGS84 in GeoJSON order ``(lon, lat)``; altitudes carry their reference and unit;
- times are timezone-aware UTC datetimes (ISO 8601 with ``Z`` or an offset on the wire).

Parse any message with :func:`parse_message`; serialise with :func:`to_json_bytes`.
"""

from __future__ import annotations

import functools
from datetime import UTC, datetime, time, timedelta, tzinfo
from enum import StrEnum
from typing import Annotated, Literal

from pydantic import (
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
)

SCHEMA_VERSION = 1
FEET_TO_M = 0.3048

#: A zone, fleet or UAV identifier: safe inside a Zenoh key expression and a file name.
ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,127}$"
ZoneId = Annotated[str, Field(pattern=ID_PATTERN)]

LonLat = tuple[float, float]


class WireModel(BaseModel):
    """Base of every wire model: strict about unknown fields and non-finite numbers."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, defer_build=True)


# --- zones -------------------------------------------------------------------------------


class Restriction(StrEnum):
    """ED-269 restriction of a zone (what a UAV may do inside)."""

    PROHIBITED = "PROHIBITED"
    REQ_AUTHORISATION = "REQ_AUTHORISATION"
    CONDITIONAL = "CONDITIONAL"
    NO_RESTRICTION = "NO_RESTRICTION"


class AltitudeReference(StrEnum):
    AGL = "AGL"  # above ground level
    AMSL = "AMSL"  # above mean sea level


class AltitudeUnit(StrEnum):
    M = "m"
    FT = "ft"


class AltitudeLimit(WireModel):
    """One vertical limit of a zone: a value with its reference and unit."""

    value: float
    reference: AltitudeReference = AltitudeReference.AGL
    unit: AltitudeUnit = AltitudeUnit.M

    @property
    def value_m(self) -> float:
        return self.value * FEET_TO_M if self.unit is AltitudeUnit.FT else self.value


class PolygonGeometry(WireModel):
    """A GeoJSON Polygon: an exterior ring then optional holes, each ring of (lon, lat)."""

    type: Literal["Polygon"] = "Polygon"
    coordinates: list[list[LonLat]] = Field(min_length=1)


class CircleGeometry(WireModel):
    """A circle (ED-269 style): a centre (lon, lat) and a radius in metres."""

    type: Literal["Circle"] = "Circle"
    center: LonLat
    radius_m: float


ZoneGeometry = Annotated[PolygonGeometry | CircleGeometry, Field(discriminator="type")]


class Weekday(StrEnum):
    """ED-269 ``WeekDateType``: a day of the week, or ``ANY``."""

    MON = "MON"
    TUE = "TUE"
    WED = "WED"
    THU = "THU"
    FRI = "FRI"
    SAT = "SAT"
    SUN = "SUN"
    ANY = "ANY"


_WEEKDAYS = (Weekday.MON, Weekday.TUE, Weekday.WED, Weekday.THU, Weekday.FRI, Weekday.SAT,
             Weekday.SUN)
MAX_SCHEDULE_PERIODS = 64


class DailyPeriod(WireModel):
    """ED-269 ``DailyPeriod``: from ``start_time`` to ``end_time`` on each of ``days``.

    Times carry their UTC offset (``08:00:00+01:00``; without one they are UTC) and the day is
    the day *in that offset*. An ``end_time`` not after ``start_time`` runs past midnight into
    the next day (``22:00`` → ``06:00``); equal times mean the whole day.
    """

    days: list[Weekday] = Field(min_length=1, max_length=8)
    start_time: time
    end_time: time

    def _tz(self) -> tzinfo:
        return self.start_time.tzinfo or UTC

    def _spans(self, day_start: datetime) -> list[tuple[datetime, datetime]]:
        """The period's [start, end) on the local day beginning at ``day_start`` (if any)."""
        wanted = Weekday.ANY in self.days or _WEEKDAYS[day_start.weekday()] in self.days
        if not wanted:
            return []
        start = datetime.combine(day_start.date(), self.start_time.replace(tzinfo=None),
                                 self._tz())
        end = datetime.combine(day_start.date(), self.end_time.replace(tzinfo=None),
                               self.end_time.tzinfo or self._tz())
        if end <= start:
            end += timedelta(days=1)
        return [(start, end)]

    def spans_near(self, now: datetime) -> list[tuple[datetime, datetime]]:
        """Every [start, end) of this period that begins from yesterday to a week ahead."""
        local = now.astimezone(self._tz())
        day0 = datetime.combine(local.date(), time(0), self._tz())
        out: list[tuple[datetime, datetime]] = []
        for offset in range(-1, 9):
            out += self._spans(day0 + timedelta(days=offset))
        return out


class ValidityWindow(WireModel):
    """When a zone applies: from ``start`` (inclusive) to ``end`` (exclusive), either open,
    and, with a ``schedule`` (ED-269 weekly periods), only during one of its periods."""

    start: AwareDatetime | None = None
    end: AwareDatetime | None = None
    schedule: list[DailyPeriod] | None = Field(default=None, min_length=1,
                                               max_length=MAX_SCHEDULE_PERIODS)

    def _in_range(self, now: datetime) -> bool:
        after_start = self.start is None or self.start <= now
        before_end = self.end is None or now < self.end
        return after_start and before_end

    def is_active(self, now: datetime) -> bool:
        if not self._in_range(now):
            return False
        if not self.schedule:
            return True
        return any(a <= now < b for period in self.schedule for a, b in period.spans_near(now))

    def next_transition_after(self, now: datetime) -> datetime | None:
        """The first moment after ``now`` at which :meth:`is_active` may change (or None).

        With a schedule, only the coming week is looked at: the map service asks again at every
        transition, so a weekly schedule is renewed for as long as the window lasts.
        """
        moments = [m for m in (self.start, self.end) if m is not None and m > now]
        for period in self.schedule or ():
            for a, b in period.spans_near(now):
                moments += [m for m in (a, b) if m > now and self._in_range(m)]
        return min(moments, default=None)


class ZoneAuthority(WireModel):
    """ED-269 ``UASZoneAuthority``: who is responsible for a zone and how to reach them."""

    name: str | None = Field(default=None, max_length=200)
    service: str | None = Field(default=None, max_length=200)
    email: str | None = Field(default=None, max_length=320)
    contact_name: str | None = Field(default=None, max_length=200)
    site_url: str | None = Field(default=None, max_length=2000)
    phone: str | None = Field(default=None, max_length=200)
    purpose: Literal["AUTHORIZATION", "NOTIFICATION", "INFORMATION"] | None = None
    interval_before: str | None = Field(default=None, max_length=64)


class ZoneInfo(WireModel):
    """What ED-269 says about a zone besides its shape and times (kept, shown, exported)."""

    country: str | None = Field(default=None, max_length=3)
    zone_type: str | None = Field(default=None, max_length=64)  # ED-269 ``type``
    reason: list[str] = Field(default_factory=list, max_length=9)
    other_reason_info: str | None = Field(default=None, max_length=200)
    message: str | None = Field(default=None, max_length=1000)
    restriction_conditions: list[str] = Field(default_factory=list, max_length=32)
    authority: list[ZoneAuthority] = Field(default_factory=list, max_length=16)
    source: str | None = Field(default=None, max_length=256)  # e.g. the file it came from


class Zone(WireModel):
    """A no-fly (or restricted) zone as it travels on the bus.

    ``revision`` is assigned by the map service: the map revision of the last accepted edit of
    this zone. Whatever value an editor sends is ignored and overwritten.
    """

    id: ZoneId
    name: str = Field(default="", max_length=256)
    restriction: Restriction = Restriction.PROHIBITED
    geometry: ZoneGeometry
    lower: AltitudeLimit = AltitudeLimit(value=0.0)
    upper: AltitudeLimit = AltitudeLimit(value=10_000.0)
    validity: ValidityWindow | None = None
    info: ZoneInfo | None = None
    revision: int = Field(default=0, ge=0)

    def is_active(self, now: datetime) -> bool:
        return self.validity is None or self.validity.is_active(now)


# --- edits (request / reply on the map service's edit queryable) ---------------------------


class AddOp(WireModel):
    op: Literal["add"] = "add"
    zone: Zone


class ReplaceOp(WireModel):
    op: Literal["replace"] = "replace"
    zone: Zone


class RemoveOp(WireModel):
    op: Literal["remove"] = "remove"
    zone_id: ZoneId


EditOp = Annotated[AddOp | ReplaceOp | RemoveOp, Field(discriminator="op")]

#: Most operations one edit request may carry (a batch is applied atomically, one revision).
MAX_OPS_PER_REQUEST = 1000


class EditRequest(WireModel):
    """One or more edits applied atomically: all accepted under one new revision, or none.

    ``request_id`` makes retries safe: the service answers a request whose id it already
    accepted with the original reply (same revision) instead of applying it again.
    """

    kind: Literal["edit_request"] = "edit_request"
    schema_version: int = SCHEMA_VERSION
    request_id: str = Field(default="", max_length=128)
    ops: list[EditOp] = Field(min_length=1, max_length=MAX_OPS_PER_REQUEST)


class RejectionCode(StrEnum):
    MALFORMED = "malformed"  # not JSON, not a known message, schema violation
    WRONG_KIND = "wrong_kind"  # a valid message of another kind
    UNSUPPORTED_SCHEMA = "unsupported_schema"
    TOO_LARGE = "too_large"  # payload over the documented size limit
    NON_FINITE = "non_finite"  # NaN or infinite number
    INVALID_GEOMETRY = "invalid_geometry"  # ring too short, unclosed, out of range lon/lat
    SELF_INTERSECTING = "self_intersecting"
    BAD_RADIUS = "bad_radius"  # radius_m <= 0
    FLOOR_ABOVE_CEILING = "floor_above_ceiling"
    BAD_VALIDITY = "bad_validity"  # end not after start
    UNKNOWN_ID = "unknown_id"  # remove/replace of a zone that does not exist
    DUPLICATE_ID = "duplicate_id"  # add of an existing id, or an id twice in one batch
    OUTSIDE_AREA = "outside_area"  # does not meet the fleet's operating area
    CONFLICT = "conflict"  # a request id already accepted with other operations
    INTERNAL = "internal"  # the service failed to commit; nothing changed


class Rejection(WireModel):
    code: RejectionCode
    message: str
    op_index: int | None = None
    zone_id: str | None = None


class EditReply(WireModel):
    """``accepted`` with the new map revision, or a precise rejection (and nothing changed)."""

    kind: Literal["edit_reply"] = "edit_reply"
    schema_version: int = SCHEMA_VERSION
    request_id: str = ""
    accepted: bool
    revision: int = Field(ge=0, description="new revision if accepted, else the current one")
    rejection: Rejection | None = None


# --- map changes, snapshot, status ------------------------------------------------------


class ChangeCause(StrEnum):
    EDIT = "edit"
    VALIDITY = "validity"  # a zone's validity window opened or closed


class MapChange(WireModel):
    """One committed change of the zone set, published in revision order.

    Apply in order: ``upserted`` (replace by id), then ``removed``, then ``deactivated`` and
    ``activated``. ``revision == previous_revision + 1`` always; a subscriber that sees any other
    ``previous_revision`` than its own revision has missed a change and must re-read the snapshot.
    """

    kind: Literal["map_change"] = "map_change"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    revision: int = Field(ge=1)
    previous_revision: int = Field(ge=0)
    committed_at: AwareDatetime
    cause: ChangeCause
    request_id: str = ""  # the edit request behind it (cause == "edit"), if it had one
    upserted: list[Zone] = Field(default_factory=list)
    removed: list[ZoneId] = Field(default_factory=list)
    activated: list[ZoneId] = Field(default_factory=list)
    deactivated: list[ZoneId] = Field(default_factory=list)
    #: digest chain (``fleet.contract.map_digest``): sha256 of the previous digest + this change
    digest: str = Field(default="", max_length=64)


class MapSnapshot(WireModel):
    """The full zone set at one revision, and which zones are active (validity) at it."""

    kind: Literal["map_snapshot"] = "map_snapshot"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    revision: int = Field(ge=0)
    zones: list[Zone]
    active_zone_ids: list[ZoneId]
    digest: str = Field(default="", max_length=64)  # the digest chain at ``revision``


class MapHeartbeat(WireModel):
    """The map service's periodic "the map is at ``revision`` (``digest``)", on
    ``map/heartbeat`` every ``period_s``: holders renew their map lease with it
    (:mod:`fleet.contract.lease`). ``lease_s``: the fleet's lease, which holders adopt unless
    configured otherwise. ``time`` is the sender's clock (informative: holders time the lease
    by their own clock of reception)."""

    kind: Literal["map_heartbeat"] = "map_heartbeat"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    revision: int = Field(ge=0)
    digest: str = Field(default="", max_length=64)
    time: AwareDatetime
    seq: int = Field(ge=0)
    period_s: float = Field(gt=0, le=60)
    lease_s: float = Field(gt=0, le=3600)


class OperatingArea(WireModel):
    """The fleet's origin (local frame centre) and the disc zones must meet."""

    origin: LonLat
    radius_m: float = Field(gt=0)


class MapStatus(WireModel):
    kind: Literal["map_status"] = "map_status"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    revision: int = Field(ge=0)
    zone_count: int = Field(ge=0)
    active_zone_count: int = Field(ge=0)
    uptime_s: float = Field(ge=0)
    started_at: AwareDatetime
    area: OperatingArea
    max_request_bytes: int
    rejected_inputs: int = Field(default=0, ge=0)  # inputs dropped (invalid, out of area)
    last_rejection: str = Field(default="", max_length=512)  # "<what> from <key>: <why>"
    digest: str = Field(default="", max_length=64)  # the digest chain at ``revision``


# --- missions, paths, telemetry (planner and vehicle agents) ------------------------------

UavId = Annotated[str, Field(pattern=ID_PATTERN)]
MAX_TARGETS_PER_MISSION = 1000
MAX_WAYPOINTS_PER_LEG = 10_000


class Task(WireModel):
    """What a UAV does at a target: ``hover`` for ``duration_s``, or ``pass`` (fly through)."""

    type: Literal["hover", "pass"] = "hover"
    duration_s: float = Field(default=0.0, ge=0, le=3600)


class MissionTarget(WireModel):
    id: ZoneId
    position: LonLat
    task: Task = Task()


class Mission(WireModel):
    """One UAV's mission: visit every target from ``start`` and end at ``final``.

    A mission with a higher ``revision`` (same ``uav_id``) replaces the current one, also in
    flight. ``ordered``: visit the targets in the given order (else the planner orders them with
    ``ordering``). ``altitude_m`` is the flight altitude above ground (AGL).
    """

    kind: Literal["mission"] = "mission"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    uav_id: UavId
    mission_id: str = Field(min_length=1, max_length=128)
    revision: int = Field(default=0, ge=0)
    start: LonLat
    final: LonLat
    targets: list[MissionTarget] = Field(default_factory=list,
                                         max_length=MAX_TARGETS_PER_MISSION)
    ordered: bool = False
    ordering: Literal["best", "paper", "fixed"] = "best"
    altitude_m: float = Field(default=50.0, gt=0, le=10_000)
    speed_m_s: float = Field(default=10.0, gt=0, le=150)
    margin_m: float = Field(default=0.0, ge=0, le=10_000)
    priority: int = Field(default=0, ge=-1000, le=1000)  # separation: higher goes first
    issued_at: AwareDatetime


class PathLeg(WireModel):
    """One leg of a path, waypoints (lon, lat) at the path's altitude, both ends included."""

    from_target: str | None
    to_target: str | None
    waypoints: list[LonLat] = Field(min_length=2, max_length=MAX_WAYPOINTS_PER_LEG)
    length_m: float = Field(ge=0)


class RepairInfo(WireModel):
    """How a path came to be: a full plan, or a repair that kept some legs."""

    full_plan: bool
    kept: list[int] = Field(default_factory=list)
    recomputed: list[int] = Field(default_factory=list)
    reoptimised: list[int] = Field(default_factory=list)
    compute_ms: float = Field(ge=0)
    cause: Literal["mission", "map", "escape", "resync", "separation"] = "map"


class PathHold(WireModel):
    """Wait at the start of leg ``leg`` until ``until`` (strategic deconfliction: a delay).

    On leg 0 of a UAV still on the ground this is a later take-off."""

    leg: int = Field(ge=0)
    wait_s: float = Field(ge=0, le=3600)
    until: AwareDatetime
    reason: Literal["separation"] = "separation"


class Path(WireModel):
    """The path a UAV should fly, valid for map revision ``map_revision``.

    ``path_revision`` strictly increases per UAV, across planner restarts (it is the planning
    time in milliseconds since the Unix epoch, bumped to stay increasing). A vehicle flies the
    highest ``path_revision`` it has for its current mission. ``legs[0]`` starts where the UAV
    was when the path was made (a repair) or at the mission's start (a first plan);
    ``escape`` (if any) comes first: the straight way out of a zone the UAV is inside.
    """

    kind: Literal["path"] = "path"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    uav_id: UavId
    mission_id: str
    mission_revision: int = Field(ge=0)
    path_revision: int = Field(ge=1)
    map_revision: int = Field(ge=0)
    altitude_m: float = Field(gt=0, le=10_000)  # the bounds of Mission's: a vehicle flies it
    speed_m_s: float = Field(gt=0, le=150)
    legs: list[PathLeg]
    targets: list[MissionTarget]  # the targets still to visit, in visiting order
    done_targets: list[str] = Field(default_factory=list)
    unreachable: list[str] = Field(default_factory=list)
    escape: list[LonLat] | None = None
    final_reachable: bool = True
    length_m: float = Field(ge=0)
    repair: RepairInfo
    planned_at: AwareDatetime
    holds: list[PathHold] = Field(default_factory=list, max_length=MAX_TARGETS_PER_MISSION + 2)


class SeparationMinima(WireModel):
    """Two UAVs are separated unless, within ``time_s`` of each other, they are closer than
    ``horizontal_m`` horizontally and ``vertical_m`` vertically."""

    horizontal_m: float = Field(default=30.0, ge=0, le=10_000)
    vertical_m: float = Field(default=15.0, ge=0, le=10_000)
    time_s: float = Field(default=5.0, ge=0, le=3600)


class IntentResolution(WireModel):
    """How the planner resolved this intent against the higher-priority intents it knew."""

    method: Literal["none", "level", "delay", "reroute", "ground_wait", "hold",
                    "unresolved"] = "none"
    against: list[UavId] = Field(default_factory=list)  # conflicts found with these UAVs
    remaining: list[UavId] = Field(default_factory=list)  # still in conflict (unresolved)
    delay_s: float = Field(default=0.0, ge=0)
    extra_s: float = Field(default=0.0)  # later landing than the unresolved plan
    known_intents: int = Field(default=0, ge=0)
    compute_ms: float = Field(default=0.0, ge=0)


IntentVertex = tuple[float, float, float, float]  # lon, lat, alt_m (AGL), t_s after t0
MAX_INTENT_VERTICES = 4 * MAX_WAYPOINTS_PER_LEG


class Intent(WireModel):
    """A UAV's 4-D operational intent: where it will be when, published with every path.

    ``vertices`` are piecewise linear in time from ``t0``; the UAV is in the air only between
    the first and the last vertex. ``path_revision`` is that of the path it goes with (so it
    strictly increases). ``priority``: the mission's; ties go to the smaller UAV id."""

    kind: Literal["intent"] = "intent"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    uav_id: UavId
    mission_id: str
    path_revision: int = Field(ge=1)
    map_revision: int = Field(ge=0)
    priority: int = Field(default=0, ge=-1000, le=1000)
    t0: AwareDatetime
    vertices: list[IntentVertex] = Field(min_length=1, max_length=MAX_INTENT_VERTICES)
    minima: SeparationMinima = SeparationMinima()
    resolution: IntentResolution = IntentResolution()


class VehicleState(StrEnum):
    IDLE = "idle"
    CLIMBING = "climbing"
    EN_ROUTE = "en-route"
    AT_TARGET = "at-target"
    HOLDING = "holding"
    LANDING = "landing"
    LANDED = "landed"


class Telemetry(WireModel):
    """A vehicle's state, published at a fixed rate. ``velocity_m_s``: (east, north, up)."""

    kind: Literal["telemetry"] = "telemetry"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    uav_id: UavId
    seq: int = Field(ge=0)
    time: AwareDatetime
    position: LonLat
    alt_m: float
    velocity_m_s: tuple[float, float, float]
    state: VehicleState
    mission_id: str | None = None
    path_revision: int = Field(default=0, ge=0)
    leg_index: int | None = None
    next_target: str | None = None
    targets_done: list[str] = Field(default_factory=list)
    rejected_inputs: int = Field(default=0, ge=0)  # inputs dropped (invalid, out of area)
    last_rejection: str = Field(default="", max_length=512)  # "<what> from <key>: <why>"
    #: why the vehicle holds ("" while it does not), e.g. an expired map lease
    hold_reason: str = Field(default="", max_length=512)
    #: the vehicle's map lease: ``fresh`` (it knows the latest map), ``expired`` (it holds)
    map_lease: Literal["fresh", "expired"] | None = None
    waiting_for_separation: bool = False  # holding at a deconfliction hold point


class Progress(WireModel):
    """A vehicle's mission events, one message each."""

    kind: Literal["progress"] = "progress"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    uav_id: UavId
    time: AwareDatetime
    mission_id: str | None
    event: Literal["target_reached", "mission_complete", "holding", "resumed", "escaping"]
    target_id: str | None = None
    path_revision: int = Field(default=0, ge=0)
    detail: str = Field(default="", max_length=512)


class IntentConformance(WireModel):
    """How far a UAV's flown track (its telemetry) strayed from its last intent, exactly on
    the piecewise-linear track (``planner_core.conformance``): ``horizontal_m`` off the path,
    ``time_s`` off the schedule at the intent's vertices, ``at_time_m`` / ``vertical_m`` off
    the 4-D position at the same time; over ``flown_s`` seconds of track."""

    path_revision: int = Field(ge=0)
    horizontal_m: float = Field(ge=0)
    time_s: float = Field(ge=0)
    at_time_m: float = Field(ge=0)
    vertical_m: float = Field(ge=0)
    flown_s: float = Field(ge=0)


class PlannerStatus(WireModel):
    """A planner agent's answer to a status query."""

    kind: Literal["planner_status"] = "planner_status"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    uav_id: UavId
    state: Literal["waiting_map", "waiting_mission", "planned", "no_path"]
    mission_id: str | None = None
    mission_revision: int | None = None
    map_revision: int = Field(ge=-1)  # the latest revision the current path is valid for
    path_revision: int = Field(default=0, ge=0)
    path_map_revision: int = Field(default=-1, ge=-1)  # the revision the path was made at
    targets_left: int = Field(default=0, ge=0)
    done_targets: list[str] = Field(default_factory=list)
    unreachable: list[str] = Field(default_factory=list)
    in_zone: bool = False
    final_reachable: bool = True
    repairs: int = Field(default=0, ge=0)
    full_plans: int = Field(default=0, ge=0)
    last_repair: RepairInfo | None = None
    uptime_s: float = Field(ge=0)
    rejected_inputs: int = Field(default=0, ge=0)  # inputs dropped (invalid, out of area)
    last_rejection: str = Field(default="", max_length=512)  # "<what> from <key>: <why>"
    conflicts_found: int = Field(default=0, ge=0)  # paths that met a higher-priority intent
    conflicts_resolved: dict[str, int] = Field(default_factory=dict)  # method -> count
    conflicts_unresolved: int = Field(default=0, ge=0)
    last_resolution: IntentResolution | None = None
    conformance: IntentConformance | None = None  # the telemetry so far vs the last intent
    #: the planner's own map lease (docs/links.md): "expired" while it plans on a map that may
    #: miss zones (it still plans; the vehicle holds on its own lease); None: no heartbeat yet
    map_lease: Literal["fresh", "expired"] | None = None
    map_lease_reason: str = Field(default="", max_length=512)


# --- the coordinator (fleet missions, allocation status) ----------------------------------

MAX_UAVS_PER_FLEET_MISSION = 200
MAX_TARGETS_PER_FLEET_MISSION = 5000


class FleetUav(WireModel):
    """A UAV available to a fleet mission. ``final`` defaults to ``start`` (home).
    ``range_m`` (distance) and ``endurance_s`` (flight plus task time) are optional limits.
    ``priority``: its separation priority (``Mission.priority``, higher goes first); by
    default the highest priority of the targets it is given (0 without targets)."""

    id: UavId
    start: LonLat
    final: LonLat | None = None
    speed_m_s: float = Field(default=10.0, gt=0, le=150)
    range_m: float | None = Field(default=None, gt=0)
    endurance_s: float | None = Field(default=None, gt=0)
    priority: int | None = Field(default=None, ge=-1000, le=1000)


class FleetTarget(WireModel):
    """A target of a fleet mission; ``priority`` (0-100): higher is dropped last when the
    UAVs' ranges cannot cover every target."""

    id: ZoneId
    position: LonLat
    task: Task = Task()
    priority: int = Field(default=0, ge=0, le=100)


class FleetMission(WireModel):
    """Targets to share among UAVs (the coordinator's input).

    ``objective``: ``makespan`` (minimise the longest mission, the default) or ``distance``
    (the total). Submitting again with the same ``mission_id`` updates it: new targets are
    shared among the UAVs still flying, visited targets stay visited.
    """

    kind: Literal["fleet_mission"] = "fleet_mission"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    mission_id: str = Field(min_length=1, max_length=100, pattern=ID_PATTERN)
    uavs: list[FleetUav] = Field(min_length=1, max_length=MAX_UAVS_PER_FLEET_MISSION)
    targets: list[FleetTarget] = Field(default_factory=list,
                                       max_length=MAX_TARGETS_PER_FLEET_MISSION)
    objective: Literal["makespan", "distance"] = "makespan"
    altitude_m: float = Field(default=50.0, gt=0, le=10_000)
    margin_m: float = Field(default=0.0, ge=0, le=10_000)
    ordering: Literal["best", "paper", "fixed"] = "best"
    issued_at: AwareDatetime


class FleetMissionReply(WireModel):
    """The coordinator's answer to a submitted fleet mission (``revision``: its allocation)."""

    kind: Literal["fleet_mission_reply"] = "fleet_mission_reply"
    schema_version: int = SCHEMA_VERSION
    mission_id: str = ""
    accepted: bool
    revision: int = Field(default=0, ge=0)
    message: str = Field(default="", max_length=4096)


class UavAllocation(WireModel):
    """One UAV in the coordinator's current allocation."""

    uav_id: UavId
    #: ``unreachable``: flying when it fell silent, keeps its targets until its endurance
    #: would be spent (then ``lost``); see fleet.services.coordinator
    state: Literal["available", "flying", "landed", "unreachable", "lost"]
    mission_revision: int = Field(default=0, ge=0)
    targets: list[str] = Field(default_factory=list)  # assigned and not yet visited, in order
    done: list[str] = Field(default_factory=list)
    planned_length_m: float = Field(default=0.0, ge=0)  # 0 unless route_status is planned
    planned_time_s: float = Field(default=0.0, ge=0)
    #: ``unreachable``: a leg of the route has no clear path in the coordinator's costs (e.g.
    #: the UAV stands in a zone): no length is claimed, the planner agent decides.
    route_status: Literal["planned", "unreachable", "idle"] = "idle"


class UnassignedTarget(WireModel):
    id: str
    reason: Literal["unreachable", "out_of_range", "no_capacity", "no_uav", "no_solution"]


class CoordinatorStatus(WireModel):
    """The coordinator's allocation: published on every (re)allocation, answered on query."""

    kind: Literal["coordinator_status"] = "coordinator_status"
    schema_version: int = SCHEMA_VERSION
    fleet: str
    mission_id: str | None = None
    revision: int = Field(default=0, ge=0)  # +1 on every allocation
    cause: str = Field(default="", max_length=512)
    objective: Literal["makespan", "distance"] = "makespan"
    map_revision: int = Field(default=-1, ge=-1)
    uavs: list[UavAllocation] = Field(default_factory=list)
    unassigned: list[UnassignedTarget] = Field(default_factory=list)
    targets_total: int = Field(default=0, ge=0)
    targets_done: int = Field(default=0, ge=0)
    solve_ms: float = Field(default=0.0, ge=0)
    updated_at: AwareDatetime
    rejected_inputs: int = Field(default=0, ge=0)  # inputs dropped (invalid, out of area)
    last_rejection: str = Field(default="", max_length=512)  # "<what> from <key>: <why>"


Message = Annotated[
    EditRequest | EditReply | MapChange | MapSnapshot | MapStatus | MapHeartbeat | Mission | Path
    | Telemetry | Progress | PlannerStatus | Intent | FleetMission | FleetMissionReply
    | CoordinatorStatus,
    Field(discriminator="kind"),
]
MESSAGE_TYPES: tuple[type[WireModel], ...] = (
    EditRequest,
    EditReply,
    MapChange,
    MapSnapshot,
    MapStatus,
    MapHeartbeat,
    Mission,
    Path,
    Telemetry,
    Progress,
    PlannerStatus,
    Intent,
    FleetMission,
    FleetMissionReply,
    CoordinatorStatus,
)
@functools.cache
def _message_adapter() -> TypeAdapter[Message]:
    """Built on first use: a process validates only the messages it receives (each model's
    schema is built lazily too, ``defer_build``), which keeps an agent's memory small."""
    return TypeAdapter(Message)


def parse_message(payload: bytes | str) -> Message:
    """Parse and validate any bus message; raises ``pydantic.ValidationError`` on bad input."""
    return _message_adapter().validate_json(payload)


def to_json_bytes(message: BaseModel) -> bytes:
    return message.model_dump_json().encode()


def utc_now() -> datetime:
    return datetime.now(UTC)

