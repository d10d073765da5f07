"""The planner agent's logic, without the bus: mission + map + progress in, paths out.

One :class:`PlannerCore` per UAV. Its inputs arrive in any order and it answers each with the
path to publish, or None when nothing changed for the vehicle:

- :meth:`on_mission`: a newer mission revision replaces the current one; plans it fully
  (from the UAV's position if it is flying, with the targets it already visited skipped);
- :meth:`on_map`: the zone set at a new revision (applied in order by ``MapSubscriber``);
  the remaining path is re-validated and only the affected legs are repaired
  (``planner_core.repair``); a change that touches no leg yields no path, but the core records
  that its path is valid for the new revision;
- :meth:`on_telemetry`: where the UAV is and which targets it has visited (no re-plan).

Invariant: the map revision of successive paths never decreases (the map subscriber never goes
backwards), and ``path_revision`` strictly increases (see ``messages.Path``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from typing import Any

from shapely import STRtree
from shapely.geometry import LineString, Point

import planner_core as pc
from agents.planner import lead_time
from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.to_planner import planner_zones
from fleet.services.map_client import MapState

Clock = Callable[[], float]


@dataclass
class Progress:
    """What the planner knows of its UAV from telemetry."""

    position: tuple[float, float] | None = None  # local metres
    flying: bool = False
    landed: bool = False
    mission_id: str | None = None
    targets_done: frozenset[str] = frozenset()
    path_revision: int = 0


def _zone_change(old: tuple[pc.Zone, ...], new: tuple[pc.Zone, ...]) -> pc.ZoneChange:
    before = {z.id: z for z in old}
    after = {z.id: z for z in new}
    added = tuple(z for zid, z in after.items() if before.get(zid) != z)
    removed = tuple(zid for zid in before if zid not in after)
    return pc.ZoneChange(added=added, removed=removed)


class PlannerCore:
    """Holds one UAV's mission and plan; see the module docstring."""

    def __init__(self, fleet: str, uav_id: str, frame: LocalFrame, *, full_replan: bool = False,
                 wall_clock: Clock = time.time, perf_clock: Clock = time.perf_counter,
                 ground_amsl_m: float = 0.0, settle_s: float = 1.0) -> None:
        self.fleet = fleet
        self.uav_id = uav_id
        self.frame = frame
        self.full_replan = full_replan  # benchmark baseline: re-plan everything on a change
        self._wall = wall_clock
        self._perf = perf_clock
        self._ground_amsl_m = ground_amsl_m
        self._started = perf_clock()
        self.mission: wire.Mission | None = None
        self.map: MapState | None = None
        self.zones: tuple[pc.Zone, ...] = ()
        self.plan: pc.Plan | None = None
        self.progress = Progress()
        self.path: wire.Path | None = None
        self.valid_revision = -1
        self.repairs = 0
        self.full_plans = 0
        #: separation re-plans that kept the current plan (:meth:`replan`)
        self.replans_kept = 0
        self.last_repair: wire.RepairInfo | None = None
        self._blind = False  # the current plan was made without knowing the UAV was flying
        # Right after a (re)start, wait up to ``settle_s`` for the UAV's telemetry before the
        # first plan, so that a UAV already flying is planned for from where it is.
        self._settle_deadline = self._started + settle_s
        self._deferred: str | None = None
        self._zone_cache: dict[tuple[str, int], tuple[pc.Zone, ...]] = {}
        self._pending: tuple[lead_time.Pending, ...] = ()  # known zones that open later
        self._lead: tuple[pc.Zone, ...] = ()  # those the current plan avoids (they fall due)
        #: ((the plan's legs, its escape), their STRtree, their lines): the leg test's cache
        self._leg_lines: tuple[tuple[tuple[pc.Leg, ...], tuple[Any, ...] | None], STRtree,
                               list[Any]] | None = None

    # --- inputs ---------------------------------------------------------------------------
    def on_telemetry(self, t: wire.Telemetry,
                     local: tuple[float, float] | None = None) -> wire.Path | None:
        """Record the UAV's progress. Re-plans only if the current path was made without
        knowing the UAV was flying (e.g. after a restart): then from where it is. ``local``:
        ``t.position`` already in local metres (the caller converted it once for its checks)."""
        self.progress = Progress(
            position=self.frame.to_local(*t.position) if local is None else local,
            flying=t.state not in (wire.VehicleState.IDLE, wire.VehicleState.LANDED),
            landed=t.state is wire.VehicleState.LANDED,
            mission_id=t.mission_id,
            targets_done=frozenset(t.targets_done),
            path_revision=t.path_revision,
        )
        if self._deferred is not None:
            cause, self._deferred = self._deferred, None
            return self._full_plan(cause)
        m = self.mission
        if (self._blind and self.progress.flying and m is not None
                and t.mission_id == m.mission_id and self.map is not None):
            return self._full_plan("resync")
        return None

    def on_mission(self, mission: wire.Mission) -> wire.Path | None:
        if self.mission is not None and mission.revision <= self.mission.revision \
                and mission.mission_id == self.mission.mission_id:
            return None  # a replay or an older revision
        self.mission = mission
        return self._full_plan("mission")

    def tick(self) -> wire.Path | None:
        """Call now and then: makes a plan deferred while waiting for telemetry."""
        if self._deferred is not None and self._perf() >= self._settle_deadline:
            cause, self._deferred = self._deferred, None
            return self._full_plan(cause)
        return None

    def next_tick_in_s(self) -> float | None:
        """Seconds until :meth:`tick` has work (a deferred plan falls due); None: none."""
        if self._deferred is None:
            return None
        return max(self._settle_deadline - self._perf(), 0.0)

    def waits_for_telemetry(self) -> bool:
        """Whether the next telemetry sample may make a plan at once (:meth:`on_telemetry`): a
        plan deferred until it comes, or a plan made blind that it may re-plan (its bus node
        looks at the telemetry at once then, and only at its next input otherwise)."""
        return self._deferred is not None or (self._blind and self.mission is not None
                                              and self.map is not None)

    def replan(self, cause: str) -> wire.Path | None:
        """A full plan from where the UAV is now (e.g. to deconflict again), or the current
        plan again when a full plan would only re-make it (:meth:`_plans_the_same`): a UAV
        on the ground plans from the same start on the same zones (issue 17: every UAV still
        on its pad re-planned in full for each conflicting intent heard, 0.5 s each at 100
        UAVs). Either way the path is new, for the caller to deconflict and publish."""
        if self.mission is None or self.mission_complete():
            return None
        if self._plans_the_same():
            assert self.plan is not None
            self.replans_kept += 1
            return self._publishable(wire.RepairInfo(
                full_plan=False, kept=list(range(len(self.plan.legs))), compute_ms=0.0,
                cause=cause))  # type: ignore[arg-type]
        return self._full_plan(cause)

    def _plans_the_same(self) -> bool:
        """Whether the current plan is valid for exactly the problem a full plan would solve
        now: the UAV is known to be on the ground (telemetry heard, not flying: the plan
        starts at the mission's start), no plan waits, no zone opens later (no lead-time
        zone: a full plan would look at when they fall due), and the problem (start, final,
        targets, done targets, the zones: the same objects, every setting) is the plan's.
        A full plan of that problem is the same plan when it was made by one (``pc.plan`` is
        a deterministic function of the problem); a repaired plan is an exact plan of it
        too, with the order the last full plan chose."""
        plan, prog = self.plan, self.progress
        if (plan is None or self.map is None or self.full_replan or self._deferred is not None
                or self._pending or self._lead or prog.position is None or prog.flying):
            return False
        new, old = self._problem(), plan.problem
        return (new.start == old.start and new.final == old.final
                and new.targets == old.targets and new.skip == old.skip
                and new.margin_m == old.margin_m and new.altitude_m == old.altitude_m
                and new.ordering == old.ordering and new.seed == old.seed
                and new.kicks == old.kicks and new.bounds == old.bounds
                and len(new.zones) == len(old.zones)
                and all(a is b for a, b in zip(new.zones, old.zones, strict=True)))

    def mission_complete(self) -> bool:
        """The UAV landed with every target of the current mission visited."""
        m, prog = self.mission, self.progress
        return (m is not None and prog.mission_id == m.mission_id and not prog.flying
                and prog.landed and {t.id for t in m.targets} <= prog.targets_done)

    def on_map(self, state: MapState) -> wire.Path | None:
        self.map = state
        self.zones = self._convert(state)
        self._pending = lead_time.pending_zones(
            state.zones, state.active_zone_ids, datetime.fromtimestamp(self._wall(), UTC),
            self._planner_zone)
        if self.mission is None:
            return None
        if self.mission_complete():
            self._valid_for_now()  # nothing left to fly: no new path
            return None
        if self.plan is None or self.full_replan or self._deferred is not None:
            return self._full_plan("map" if self.plan is not None else "mission")
        return self._repair()

    def _convert(self, state: MapState) -> tuple[pc.Zone, ...]:
        """Planner zones of the active zones; each wire zone converted once per revision."""
        out = []
        cache: dict[tuple[str, int], pc.Zone] = {}
        for zone in state.active_zones():
            key = (zone.id, zone.revision)
            got = self._zone_cache.get(key)
            if got is None:
                got = planner_zones([zone], [zone.id], self.frame, self._ground_amsl_m)
            if got:
                cache[key] = got[0]
                out.append(got[0])
        self._zone_cache = {k: (v,) for k, v in cache.items()}
        return tuple(sorted(out, key=lambda z: z.id))

    def _planner_zone(self, zone: wire.Zone) -> pc.Zone | None:
        got = planner_zones([zone], [zone.id], self.frame, self._ground_amsl_m)
        return got[0] if got else None

    def _planning_zones(self) -> tuple[pc.Zone, ...]:
        """The active zones and the lead-time zones the plan avoids (``lead_time``)."""
        by_id = {z.id: z for z in self._lead} | {z.id: z for z in self.zones}
        return tuple(sorted(by_id.values(), key=lambda z: z.id))

    def _lead_due(self, plan: pc.Plan) -> tuple[pc.Zone, ...]:
        assert self.mission is not None
        return lead_time.due(self._pending, datetime.fromtimestamp(self._wall(), UTC),
                             lead_time.remaining_time_s(plan, self.mission))

    def _plan_4d(self) -> pc.Plan:
        """Plan on the active zones, then again with the lead-time zones that fall due within
        the plan's time, until none more does (``lead_time``)."""
        lead: tuple[pc.Zone, ...] = ()
        self._lead = lead
        plan = pc.plan(self._problem())
        for _round in self._pending:
            have = {z.id for z in lead}
            more = tuple(z for z in self._lead_due(plan) if z.id not in have)
            if not more:
                break
            self._lead = lead = lead + more
            plan = pc.plan(self._problem())
        return plan

    def _touches_no_leg(self, change: pc.ZoneChange) -> bool:
        """Only added zones, none of which meets a leg or the escape: the plan stays exactly
        as it is (an added zone can only invalidate a leg it intersects, boundary included;
        and the escape's exit, still free and the nearest free point, since free space only
        shrank, unless the zone meets the escape segment; what was unreachable stays so).

        A plan with no legs but an escape (the UAV inside a zone, the rest unreachable) is
        kept too: at 50 UAVs (issue 17) every such planner re-published its same escape on
        every map change, and its intent was heard and checked by every other planner."""
        plan = self.plan
        assert plan is not None
        if change.removed or not (plan.legs or plan.escape):
            return False
        key = (plan.legs, plan.escape)
        held = self._leg_lines
        if held is None or held[0][0] is not plan.legs or held[0][1] is not plan.escape:
            parts = [leg.waypoints for leg in plan.legs]
            if plan.escape is not None:
                parts.append(plan.escape)
            lines = [LineString(w) if len(set(w)) > 1 else Point(w[0]) for w in parts]
            held = self._leg_lines = (key, STRtree(lines), lines)
        _, tree, lines = held
        p = plan.problem
        for zone in change.added:
            if not zone.applies_at(p.altitude_m):
                continue
            shape = zone.inflated(p.margin_m)
            if len(tree.query(shape, predicate="intersects")):
                return False
        return True

    # --- planning -------------------------------------------------------------------------
    def _problem(self) -> pc.Problem:
        m = self.mission
        assert m is not None
        done = self.progress.targets_done if self.progress.mission_id == m.mission_id else set()
        flying = self.progress.flying and self.progress.position is not None
        start = self.progress.position if flying else self.frame.to_local(*m.start)
        assert start is not None
        targets = tuple(self.frame.to_local(*t.position) for t in m.targets)
        skip = tuple(i for i, t in enumerate(m.targets) if t.id in done)
        return pc.Problem(start, self.frame.to_local(*m.final), targets, self._planning_zones(),
                          margin_m=m.margin_m, altitude_m=m.altitude_m,
                          ordering="fixed" if m.ordered else m.ordering, skip=skip)

    def _full_plan(self, cause: str) -> wire.Path | None:
        if self.map is None or self.mission is None:
            return None
        if self.progress.position is None and self._perf() < self._settle_deadline:
            self._deferred = cause
            return None
        t0 = self._perf()
        self._blind = self.progress.position is None  # no telemetry yet: flying or not?
        self.plan = self._plan_4d()
        ms = (self._perf() - t0) * 1e3
        self.full_plans += 1
        info = wire.RepairInfo(full_plan=True, recomputed=list(range(len(self.plan.legs))),
                               compute_ms=ms, cause=cause)  # type: ignore[arg-type]
        return self._publishable(info)

    def _current_leg(self) -> int:
        """The first leg whose destination the UAV has not visited yet."""
        assert self.plan is not None and self.mission is not None
        done = self.progress.targets_done
        for k, leg in enumerate(self.plan.legs):
            if leg.to is None or self.mission.targets[leg.to].id not in done:
                return k
        return max(len(self.plan.legs) - 1, 0)

    def _repair(self) -> wire.Path | None:
        assert self.plan is not None and self.mission is not None
        self._lead = self._lead_due(self.plan)
        zones = self._planning_zones()
        change = _zone_change(self.plan.problem.zones, zones)
        if (not change.added and not change.removed) or self._touches_no_leg(change):
            self.plan = replace(self.plan, problem=replace(self.plan.problem, zones=zones),
                                field_cache=None)
            self._valid_for_now()
            return None
        pos = self.progress.position if self.progress.flying else None
        if pos is not None and not self.plan.legs:
            pos = None
        t0 = self._perf()
        new = pc.repair(self.plan, change, position=pos,
                        leg=self._current_leg() if pos is not None else None)
        ms = (self._perf() - t0) * 1e3
        report = new.report
        assert report is not None
        unchanged = (not report.recomputed and new.unreachable == self.plan.unreachable
                     and new.escape is None and new.status == self.plan.status)
        if unchanged:
            # Nothing the vehicle flies changed: keep the published plan, now valid for this map.
            self.plan = replace(self.plan, problem=replace(self.plan.problem, zones=zones),
                                field_cache=None)
            self._valid_for_now()
            return None
        if {z.id for z in self._lead_due(new)} - {z.id for z in self._lead}:
            return self._full_plan("map")  # the detour makes more lead-time zones fall due
        self.plan = new
        self.repairs += 1
        info = wire.RepairInfo(full_plan=False, kept=list(report.kept),
                               recomputed=list(report.recomputed),
                               reoptimised=list(report.reoptimised), compute_ms=ms,
                               cause="escape" if new.escape else "map")
        return self._publishable(info)

    def _valid_for_now(self) -> None:
        if self.map is not None:
            self.valid_revision = self.map.revision

    def _publishable(self, info: wire.RepairInfo) -> wire.Path:
        plan, m, state = self.plan, self.mission, self.map
        assert plan is not None and m is not None and state is not None
        to_ll = self.frame.to_wgs84

        def ident(i: int | None) -> str | None:
            return None if i is None else m.targets[i].id

        legs = [wire.PathLeg(from_target=ident(leg.frm), to_target=ident(leg.to),
                             waypoints=[to_ll(*p) for p in _two_or_more(leg.waypoints)],
                             length_m=leg.length) for leg in plan.legs]
        now_ms = int(self._wall() * 1000)
        last = max(self.path.path_revision if self.path else 0, self.progress.path_revision)
        self.path = wire.Path(
            fleet=self.fleet, uav_id=self.uav_id, mission_id=m.mission_id,
            mission_revision=m.revision, path_revision=max(now_ms, last + 1),
            map_revision=state.revision, altitude_m=m.altitude_m, speed_m_s=m.speed_m_s,
            legs=legs, targets=[m.targets[i] for i in plan.order],
            done_targets=[m.targets[i].id for i in plan.problem.skip],
            unreachable=[m.targets[i].id for i in plan.unreachable],
            escape=[to_ll(*p) for p in plan.escape] if plan.escape else None,
            final_reachable=plan.status is not pc.PlanStatus.FINAL_UNREACHABLE,
            length_m=plan.length, repair=info,
            planned_at=datetime.fromtimestamp(self._wall(), UTC))
        self.last_repair = info
        self._valid_for_now()
        return self.path

    # --- status ---------------------------------------------------------------------------
    def status(self) -> wire.PlannerStatus:
        m, plan, path = self.mission, self.plan, self.path
        if self.map is None:
            state = "waiting_map"
        elif m is None:
            state = "waiting_mission"
        else:
            state = "planned" if plan is not None else "no_path"
        return wire.PlannerStatus(
            fleet=self.fleet, uav_id=self.uav_id, state=state,  # type: ignore[arg-type]
            mission_id=m.mission_id if m else None, mission_revision=m.revision if m else None,
            map_revision=self.valid_revision, path_revision=path.path_revision if path else 0,
            path_map_revision=path.map_revision if path else -1,
            targets_left=len(plan.order) if plan else 0,
            done_targets=path.done_targets if path else [],
            unreachable=path.unreachable if path else [],
            in_zone=bool(plan and plan.escape), final_reachable=path.final_reachable if path
            else True, repairs=self.repairs, full_plans=self.full_plans,
            last_repair=self.last_repair, uptime_s=max(self._perf() - self._started, 0.0))


def _two_or_more(points: tuple[tuple[float, float], ...]) -> tuple[tuple[float, float], ...]:
    if len(points) >= 2:
        return points
    return (points[0], points[0]) if points else ()

