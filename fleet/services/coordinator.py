"""The coordinator: shares a fleet mission's targets among the UAVs, and re-shares them.

:class:`CoordinatorCore` is the logic without the bus (inputs in, missions out);
:class:`~fleet.services.coordinator_node.CoordinatorNode` wires it to Zenoh. The node:

- answers ``coordinator/submit`` (:class:`FleetMission` → :class:`FleetMissionReply`) and
  ``coordinator/status`` (→ :class:`CoordinatorStatus`), holds ``alive/coordinator/0``;
- follows the map (``MapSubscriber``: zones for the obstacle-aware costs), every UAV's
  telemetry and progress (position, distance flown, targets visited), paths (targets the
  planner found unreachable) and the vehicles' liveliness (``alive/vehicle/<id>``);
- publishes each UAV's :class:`Mission` on ``uav/<id>/mission`` (advanced publisher, cache 1,
  ``mission_id = <fleet mission>-<uav>``, the revision increasing on every re-share), and the
  allocation (:class:`CoordinatorStatus`) on ``coordinator/allocation``, and logs it.

Re-allocation: when a vehicle's liveliness has been gone for ``lost_after_s`` (a restart
within that grace keeps its targets; a UAV that was flying is unreachable first, see below),
a planner reports a target unreachable for its UAV, a mission update brings new targets, or
a UAV lands with targets left, the targets nobody has
visited are re-shared (``fleet.services.allocation``) among the UAVs still available — from
where they are, with the range they have left. A target already visited is never recalled:
it stays in its UAV's mission, where the planner skips it. A lost UAV's mission keeps only
what it visited, so that a UAV coming back does not fly targets given to others.

Unreachable is not lost: a UAV that was flying when its vehicle fell silent is
``unreachable`` — it is still in the air (holding on its map lease, or flying on) whether its
host was cut off (a partition, a radio out of range) or only its vehicle agent stopped — and
keeps its targets until it has been silent longer than its remaining endurance allows
(``endurance_s`` minus the flight time seen, else the remaining ``range_m`` at its speed, else
``unreachable_max_s``); only then is it lost and re-shared. Where its planner runs does not
matter: a planner on the ground host answers while its UAV is cut off, so a planner that
answers says nothing about the vehicle. When it reappears it is simply flying again: the
targets it visited meanwhile are facts from its telemetry and progress, and a target visited
by one UAV is taken back from any other that has it. A UAV on the ground whose vehicle is gone
is lost after ``lost_after_s`` as before.

A re-share is bounded: every cause seen in one turn of the node (lost, unreachable, back,
missions, visits, unreachable targets) is coalesced into one re-share (the causes kept as a
short, capped list); the search starts from the current allocation and gets a time budget
proportional to the targets it moves (``allocation.allocate(current=...)``); the cost matrix
reads the field's visibility graph, one field (and graph) per zone revision, kept between
re-shares and derived from the previous one when the zones change (only the edges near the
changed zones are tested again). The state holds one field, the mission's UAVs and targets:
nothing grows with the number of events or map revisions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from typing import Any

import numpy as np

import planner_core as pc
from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.to_planner import planner_zones
from fleet.services.allocation import (
    Allocation,
    FloatArray,
    RouteStatus,
    SearchLimits,
    TargetInput,
    UavInput,
    allocate,
    obstacle_costs,
    points_of,
)
from fleet.services.map_client import MapState

XY = tuple[float, float]
DEFAULT_LOST_AFTER_S = 5.0
#: How long a silent, flying UAV of unknown endurance and range counts as unreachable.
DEFAULT_UNREACHABLE_MAX_S = 120.0
#: Distinct re-share causes kept per turn (the rest are counted: "... and 7 more").
MAX_CAUSES = 8


@dataclass
class UavTrack:
    """What the coordinator knows of one UAV."""

    id: str
    seen_alive: bool = False
    alive: bool = False
    gone_since: float | None = None  # monotonic time its liveliness disappeared
    lost: bool = False
    unreachable: bool = False  # flying when its vehicle fell silent: not lost yet
    position: XY | None = None
    flying: bool = False
    landed: bool = False
    flown_m: float = 0.0
    flight_s: float = 0.0
    last_time: datetime | None = None
    done: list[str] = field(default_factory=list)  # targets it visited, in order
    targets: list[str] = field(default_factory=list)  # assigned, not yet visited (planned)
    published: tuple[str, ...] | None = None  # target ids of the last mission sent
    mission_revision: int = 0
    planned_length_m: float = 0.0
    planned_time_s: float = 0.0
    route_status: RouteStatus = "idle"
    stranded: bool = False  # landed with targets left (already re-shared)
    epoch: int = 0  # +1 each time a landed UAV is sent out again (a new mission id)
    epoch_done: list[str] = field(default_factory=list)  # visited in the current mission


class CoordinatorCore:
    """The coordinator's state and decisions; see the module docstring."""

    def __init__(self, fleet: str, frame: LocalFrame, *,
                 limits: SearchLimits | None = None, wall: Callable[[], datetime] | None = None
                 ) -> None:
        self.fleet = fleet
        self.frame = frame
        self.limits = limits or SearchLimits(time_limit_s=1.0)
        self._wall = wall or (lambda: datetime.now(UTC))
        self.mission: wire.FleetMission | None = None
        self.zones: tuple[pc.Zone, ...] = ()
        self.map_revision = -1
        self.uavs: dict[str, UavTrack] = {}
        self.done: dict[str, str] = {}  # target -> the UAV that visited it
        self.forbidden: set[tuple[str, str]] = set()
        self.unassigned: dict[str, str] = {}
        self.revision = 0
        self.cause = ""
        self.solve_ms = 0.0
        self.pending = Causes()  # causes of a re-share not done yet
        #: the causes of a re-share refused on the current zones (beyond the planner's
        #: limits): asked again when the zones change (``on_map``)
        self.refused_cause: str | None = None
        self.moved = 0  # targets the last re-share's search start moved
        self.budget_s: float | None = None  # the last re-share's search time limit
        #: the field of the zones at ``_field_key`` (its visibility graph cached on it)
        self._field: pc.ObstacleField | None = None
        self._field_key: tuple[int, float, float] | None = None
        #: bumped whenever the zones change (the field's key: not the map revision, which a
        #: map service restarted on an empty database counts again from the start)
        self._zones_version = 0
        self._zone_cache: dict[str, tuple[wire.Zone, pc.Zone]] = {}  # id -> wire, planner
        #: the last cost matrix: its field, point -> row, the matrix
        self._costs: tuple[pc.ObstacleField, dict[XY, int], FloatArray] | None = None
        self.alive_now: dict[str, bool] = {}  # vehicle liveliness, mission or not
        self.last_missions: dict[str, wire.Mission] = {}  # the last mission sent to each UAV

    # --- inputs ---------------------------------------------------------------------------
    def on_map(self, state: MapState) -> None:
        """The zones of a new map revision; a zone unchanged since the last one is not
        converted again (the cache holds the active zones only)."""
        cache: dict[str, tuple[wire.Zone, pc.Zone]] = {}
        fresh: list[wire.Zone] = []
        for z in state.active_zones():
            hit = self._zone_cache.get(z.id)
            if hit is not None and (hit[0] is z or hit[0] == z):
                cache[z.id] = hit
            else:
                fresh.append(z)
        for z in fresh:
            for converted in planner_zones([z], [z.id], self.frame):
                cache[z.id] = (z, converted)
        self._zone_cache = cache
        zones = tuple(cache[i][1] for i in sorted(cache))
        if fresh or len(zones) != len(self.zones):  # the zones changed, whatever the revision
            self._zones_version += 1  # (a map service restarted on an emptied db counts again)
            if self.refused_cause is not None:  # refused on the old zones: try the new ones
                self.pending.add(self.refused_cause)
                self.refused_cause = None
        self.zones = zones
        self.map_revision = state.revision

    def submit(self, fm: wire.FleetMission) -> wire.FleetMissionReply:
        problems = _check(fm)
        if fm.fleet != self.fleet:
            problems.append(f"fleet {fm.fleet!r} is not this coordinator's ({self.fleet!r})")
        if problems:
            return wire.FleetMissionReply(mission_id=fm.mission_id, accepted=False,
                                          revision=self.revision, message="; ".join(problems))
        update = self.mission is not None and self.mission.mission_id == fm.mission_id
        if not update:
            self.uavs, self.done, self.forbidden, self.unassigned = {}, {}, set(), {}
            self.last_missions = {}
        self.mission = fm
        for u in fm.uavs:
            if u.id not in self.uavs:
                alive = self.alive_now.get(u.id, False)
                self.uavs[u.id] = UavTrack(u.id, seen_alive=alive, alive=alive)
        self.pending.add("mission updated" if update else "mission submitted")
        return wire.FleetMissionReply(
            mission_id=fm.mission_id, accepted=True, revision=self.revision + 1,
            message=f"{len(fm.targets)} targets for {len(fm.uavs)} UAVs")

    def mission_id_of(self, uav_id: str) -> str:
        """``<fleet mission>-<uav>``; ``-r<n>`` once a landed UAV was sent out again (a
        vehicle flies no more paths of a mission it completed)."""
        assert self.mission is not None
        u = self.uavs.get(uav_id)
        epoch = u.epoch if u is not None else 0
        return f"{self.mission.mission_id}-{uav_id}" + (f"-r{epoch}" if epoch else "")

    def _track(self, uav_id: str) -> UavTrack | None:
        return self.uavs.get(uav_id) if self.mission is not None else None

    def on_telemetry(self, t: wire.Telemetry) -> None:
        u = self._track(t.uav_id)
        if u is None or t.fleet != self.fleet:
            return
        xy = self.frame.to_local(*t.position)
        flying = t.state not in (wire.VehicleState.IDLE, wire.VehicleState.LANDED)
        if u.position is not None and (u.flying or flying):
            u.flown_m += math.dist(u.position, xy)
            if u.last_time is not None:
                u.flight_s += max(0.0, (t.time - u.last_time).total_seconds())
        u.position, u.flying, u.last_time = xy, flying, t.time
        u.landed = t.state is wire.VehicleState.LANDED
        current = t.mission_id == self.mission_id_of(u.id)
        if current:
            for target in t.targets_done:
                self._visited(u, target)
        if u.landed and current and u.targets and not u.stranded and not u.lost:
            u.stranded = True
            self.pending.add(f"{u.id} landed with {len(u.targets)} targets left")

    def on_progress(self, p: wire.Progress) -> None:
        u = self._track(p.uav_id)
        if u is None or p.fleet != self.fleet or p.mission_id != self.mission_id_of(u.id):
            return
        if p.event == "target_reached" and p.target_id:
            self._visited(u, p.target_id)

    def _visited(self, u: UavTrack, target: str) -> None:
        if target in self.done:
            return
        self.done[target] = u.id
        u.done.append(target)
        u.epoch_done.append(target)
        if target in u.targets:
            u.targets.remove(target)
        for other in self.uavs.values():
            if other is not u and target in other.targets:  # a race with a re-share
                other.targets.remove(target)
                self.pending.add(f"{target} visited by {u.id}, not {other.id}")

    def on_path(self, path: wire.Path) -> None:
        u = self._track(path.uav_id)
        if u is None or path.fleet != self.fleet or path.mission_id != self.mission_id_of(u.id):
            return
        if path.mission_revision != u.mission_revision:
            return
        new = [t for t in path.unreachable
               if t not in self.done and (u.id, t) not in self.forbidden]
        if new:
            self.forbidden |= {(u.id, t) for t in new}
            self.pending.add(f"{', '.join(new)} unreachable for {u.id}")

    def on_alive(self, uav_id: str, alive: bool, now: float) -> None:
        self.alive_now[uav_id] = alive
        u = self._track(uav_id)
        if u is None:
            return
        if alive:
            u.seen_alive, u.alive, u.gone_since = True, True, None
            u.unreachable = False  # flying again: what it visited comes from its telemetry
            if u.lost:
                u.lost = False
                self.pending.add(f"{uav_id} is back")
        elif u.alive:
            u.alive, u.gone_since = False, now

    def check_lost(self, now: float, lost_after_s: float,
                   unreachable_max_s: float = DEFAULT_UNREACHABLE_MAX_S) -> None:
        for u in self.uavs.values():
            if u.lost or u.gone_since is None:
                continue
            silent_s = now - u.gone_since
            if silent_s < lost_after_s:
                continue
            if u.flying:  # in the air: cut off, or its vehicle agent stopped; never "dead"
                if silent_s < self.endurance_left_s(u, unreachable_max_s):
                    u.unreachable = True
                    continue
                why = f"{u.id} lost (silent {silent_s:.0f} s, beyond its endurance)"
            else:
                why = f"{u.id} lost"
            u.lost, u.unreachable = True, False
            self.pending.add(why)

    def endurance_left_s(self, u: UavTrack, unreachable_max_s: float) -> float:
        """How long ``u`` can still be in the air, from what was seen of it."""
        assert self.mission is not None
        spec = next((s for s in self.mission.uavs if s.id == u.id), None)
        if spec is not None and spec.endurance_s is not None:
            return max(0.0, spec.endurance_s - u.flight_s)
        if spec is not None and spec.range_m is not None:
            return max(0.0, spec.range_m - u.flown_m) / spec.speed_m_s
        return unreachable_max_s

    # --- the allocation -------------------------------------------------------------------
    def state_of(self, u: UavTrack) -> str:
        if u.lost:
            return "lost"
        if u.unreachable:
            return "unreachable"
        if u.landed:
            return "landed"
        return "flying" if u.flying else "available"

    def reallocate(self) -> list[wire.Mission]:
        """Re-share the unvisited targets if anything asked for it; the missions to send."""
        if self.mission is None or not self.pending:
            return []
        fm = self.mission
        cause, self.pending = self.pending.text(), Causes()
        to_local = self.frame.to_local
        spec = {u.id: u for u in fm.uavs}
        eligible = [self.uavs[u.id] for u in fm.uavs if not self.uavs[u.id].lost]
        inputs = []
        for u in eligible:
            s = spec[u.id]
            start = (u.position if (u.flying or u.landed) and u.position is not None
                     else to_local(*s.start))
            final = to_local(*(s.final or s.start))
            inputs.append(UavInput(
                u.id, start, final, s.speed_m_s,
                None if s.range_m is None else max(0.0, s.range_m - u.flown_m),
                None if s.endurance_s is None else max(0.0, s.endurance_s - u.flight_s)))
        todo = [t for t in fm.targets if t.id not in self.done]
        targets = [TargetInput(t.id, to_local(*t.position), t.task.duration_s, t.priority)
                   for t in todo]
        if inputs:
            try:
                costs = self.costs(self.field(fm), points_of(inputs, targets))
            except pc.InvalidProblemError as refusal:
                # the zones are beyond the planner's limits (every planner refuses them too):
                # the allocation stays, the status says why (a new revision), and the
                # re-share is asked again when the zones change
                self.refused_cause = cause
                self.revision += 1
                self.cause = f"not re-shared ({refusal}): {cause}"[:512]
                return []
            current = {u.id: [t for t in u.targets if t not in self.done] for u in eligible}
            alloc = allocate(inputs, targets, costs, fm.objective, self.limits,
                             frozenset(self.forbidden),  # nothing held yet: the whole limit
                             current=current if any(current.values()) else None)
        else:
            alloc = Allocation({}, {t.id: "no_uav" for t in targets}, fm.objective, 0.0)
        self.revision += 1
        self.cause = cause
        self.solve_ms = alloc.solve_s * 1e3
        self.moved, self.budget_s = alloc.moved, alloc.budget_s
        self.unassigned = dict(alloc.unassigned)
        for u in self.uavs.values():
            r = alloc.routes.get(u.id)
            u.targets = list(r.targets) if r is not None else []
            u.route_status = r.status if r is not None else "idle"
            planned = u.route_status == "planned"  # never a length that is not finite
            u.planned_length_m = r.length_m if r is not None and planned else 0.0
            u.planned_time_s = r.time_s if r is not None and planned else 0.0
            if u.targets:
                u.stranded = False
        out = []
        by_id = {t.id: t for t in fm.targets}
        for s in fm.uavs:
            u = self.uavs[s.id]
            start = s.start
            if u.landed and u.targets and not u.lost:  # sent out again: a new mission
                u.epoch += 1
                u.epoch_done = []
                if u.position is not None:
                    start = self.frame.to_wgs84(*u.position)
            ids = tuple(u.epoch_done + u.targets)
            priority = mission_priority(s, [by_id[i] for i in ids])
            sent = self.last_missions.get(u.id)
            if ids == u.published and start == s.start and (sent is None
                                                             or sent.priority == priority):
                continue
            u.published, u.mission_revision = ids, self.revision
            out.append(mission := wire.Mission(
                fleet=self.fleet, uav_id=u.id, mission_id=self.mission_id_of(u.id),
                revision=self.revision, start=start, final=s.final or s.start,
                targets=[wire.MissionTarget(id=i, position=by_id[i].position,
                                            task=by_id[i].task) for i in ids],
                ordering=fm.ordering, altitude_m=fm.altitude_m, speed_m_s=s.speed_m_s,
                margin_m=fm.margin_m, priority=priority, issued_at=self._wall()))
            self.last_missions[u.id] = mission
        return out

    def costs(self, fld: pc.ObstacleField, points: list[XY]) -> FloatArray:
        """``obstacle_costs(fld, points)``; the last matrix is kept, and a re-share on the
        same field whose points all are among its points (UAVs still on their pads, the same
        targets: a lost or returning UAV) reads it instead of routing again."""
        kept = self._costs
        if kept is not None and kept[0] is fld:
            at = kept[1]
            index = [at.get(p) for p in points]
            if all(i is not None for i in index):
                rows = np.asarray(index, dtype=np.intp)
                return kept[2][np.ix_(rows, rows)]
        matrix = obstacle_costs(fld, points)
        self._costs = (fld, {p: i for i, p in enumerate(points)}, matrix)
        return matrix

    def field(self, fm: wire.FleetMission) -> pc.ObstacleField:
        """The obstacle field of the current zones: one per zone revision, kept between
        re-shares; a new one is derived from the previous field (its union updated, its
        visibility graph derived: ``planner_core.graph.updated``), never a chain of them."""
        key = (self._zones_version, fm.margin_m, fm.altitude_m)
        old = self._field
        if old is not None and self._field_key == key:
            return old
        same_kind = old is not None and (old.margin_m, old.altitude_m) == key[1:]
        fld = pc.ObstacleField(self.zones, fm.margin_m, fm.altitude_m,
                               base=old if same_kind else None)
        if old is not None and same_kind and isinstance(old.visibility, pc.VisibilityGraph):
            before, now = set(old.zones), set(fld.zones)
            gone, added = before - now, now - before
            fld.parent = (old, tuple(z.inflated(fm.margin_m).bounds for z in (*gone, *added)),
                          not gone)
        self._field, self._field_key = fld, key
        return fld

    def status(self) -> wire.CoordinatorStatus:
        fm = self.mission
        uavs = [] if fm is None else [self.uavs[s.id] for s in fm.uavs]
        return wire.CoordinatorStatus(
            fleet=self.fleet, mission_id=fm.mission_id if fm else None, revision=self.revision,
            cause=self.cause[:512], objective=fm.objective if fm else "makespan",
            map_revision=self.map_revision,
            uavs=[wire.UavAllocation(
                uav_id=u.id, state=self.state_of(u),  # type: ignore[arg-type]
                mission_revision=u.mission_revision, targets=list(u.targets),
                done=list(u.done), planned_length_m=u.planned_length_m,
                planned_time_s=u.planned_time_s, route_status=u.route_status) for u in uavs],
            unassigned=[wire.UnassignedTarget(id=t, reason=r)  # type: ignore[arg-type]
                        for t, r in sorted(self.unassigned.items())],
            targets_total=len(fm.targets) if fm else 0, targets_done=len(self.done),
            solve_ms=self.solve_ms, updated_at=self._wall())


    # --- durable state (fleet.services.coordinator_store) ---------------------------------
    def to_state(self) -> dict[str, Any]:
        """Everything a restarted coordinator needs to continue (JSON-ready)."""
        return {
            "mission": None if self.mission is None else self.mission.model_dump(mode="json"),
            "revision": self.revision, "cause": self.cause, "solve_ms": self.solve_ms,
            "uavs": [{**asdict(u), "published": None if u.published is None
                      else list(u.published), "gone_since": None,
                      "last_time": None if u.last_time is None else u.last_time.isoformat()}
                     for u in self.uavs.values()],
            "done": dict(self.done), "forbidden": sorted(self.forbidden),
            "unassigned": dict(self.unassigned),
            "last_missions": {i: m.model_dump(mode="json")
                              for i, m in self.last_missions.items()},
        }

    def restore(self, state: dict[str, Any], now: float) -> None:
        """Continue from :meth:`to_state`'s output. Every UAV counts as gone since ``now``
        until its liveliness is seen again (so one that died meanwhile is found lost)."""
        mission = state["mission"]
        self.mission = None if mission is None else wire.FleetMission.model_validate(mission)
        self.revision, self.cause = int(state["revision"]), str(state["cause"])
        self.solve_ms = float(state["solve_ms"])
        self.uavs = {}
        for data in state["uavs"]:
            u = UavTrack(**{**data, "published": None if data["published"] is None
                            else tuple(data["published"]),
                            "position": None if data["position"] is None
                            else tuple(data["position"]),
                            "last_time": None if data["last_time"] is None
                            else datetime.fromisoformat(data["last_time"])})
            u.alive = False
            u.gone_since = None if u.lost else now
            self.uavs[u.id] = u
        self.done = {str(t): str(u) for t, u in state["done"].items()}
        self.forbidden = {(str(u), str(t)) for u, t in state["forbidden"]}
        self.unassigned = {str(t): str(r) for t, r in state["unassigned"].items()}
        self.last_missions = {i: wire.Mission.model_validate(m)
                              for i, m in state["last_missions"].items()}

    def fingerprint(self) -> tuple[int, int, int]:
        """Changes whenever something a restart must not lose changes (not positions)."""
        return (self.revision, len(self.done), len(self.forbidden))


class Causes:
    """The causes of the next re-share: distinct, in order, at most :data:`MAX_CAUSES` kept
    (the others counted), so a storm of events costs no memory."""

    def __init__(self) -> None:
        self.kept: dict[str, None] = {}
        self.more = 0

    def add(self, cause: str) -> None:
        if cause in self.kept:
            return
        if len(self.kept) < MAX_CAUSES:
            self.kept[cause] = None
        else:
            self.more += 1

    def __bool__(self) -> bool:
        return bool(self.kept)

    def __len__(self) -> int:
        return len(self.kept) + self.more

    def text(self) -> str:
        return "; ".join(self.kept) + (f"; ... and {self.more} more" if self.more else "")


def mission_priority(uav: wire.FleetUav, targets: Sequence[wire.FleetTarget]) -> int:
    """A UAV's separation priority (``Mission.priority``): the fleet mission's ``priority``
    for that UAV if it gives one, else the highest priority of the targets its mission
    carries (0 without targets). Ties go to the smaller UAV id (in the planners). A function
    of the mission file and the allocation only: deterministic."""
    if uav.priority is not None:
        return uav.priority
    return max((t.priority for t in targets), default=0)


def _check(fm: wire.FleetMission) -> list[str]:
    problems = []
    for what, ids in (("UAV", [u.id for u in fm.uavs]), ("target", [t.id for t in fm.targets])):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            problems.append(f"duplicate {what} ids: {', '.join(dup)}")
    return problems
