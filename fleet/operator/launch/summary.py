"""The summary of a ``fleet up`` run (``summary.json``), computed after the run from what the
recorder kept, the sim vehicles' exact track logs and the map service's journal (``map.db``).

The zone timeline (incursion check, figure) is rebuilt from the journal: every change, whoever
made it (the scenario, its timed events, an operator's ``fleet zones``), at its commit time.
"""

from __future__ import annotations

import json
import logging
import math
import statistics
from pathlib import Path
from typing import Any

from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.to_planner import planner_zone
from fleet.operator.launch.incursions import Incursion, TrackPoint, ZoneInterval, find_incursions
from fleet.operator.launch.recorder import Recorder, ZoneEventRecord
from fleet.operator.launch.separation_report import (
    conformance_report,
    read_track_log,
    separation_report,
)
from fleet.operator.launch.supervisor import Supervisor
from fleet.operator.scenarios.fleet_scenario import FleetScenario, UavSpec
from fleet.services.zone_store import StoreError, ZoneStore, apply_change
from planner_core import InvalidZoneError

log = logging.getLogger("fleet.up")
#: Time for a vehicle to learn of a new zone and brake, in simulated seconds.
LEARN_AND_BRAKE_SIM_S = 4.0


class RunSummary:
    """The summary half of :class:`~fleet.operator.launch.launcher.FleetRun`: what it reads
    of the run is declared here, the launcher sets it."""

    sc: FleetScenario
    run_dir: Path
    fleet: str
    frame: LocalFrame
    uavs: list[UavSpec]
    vehicle: str
    time_scale: float
    events: list[ZoneEventRecord]
    recorder: Recorder
    sup: Supervisor
    t0: float
    t_agents: float
    wall_minus_mono: float
    stopped_by: str

    def journal(self) -> list[wire.MapChange]:
        """Every change the map service committed in this run (empty if it never started)."""
        path = self.run_dir / "map.db"
        if not path.exists():
            return []
        try:
            with ZoneStore(path, self.fleet) as store:
                return list(store.journal())
        except (StoreError, OSError, ValueError) as exc:
            log.warning("cannot read the zone journal %s: %s", path, exc)
            return []

    def _on_clock(self, change: wire.MapChange) -> float:
        """A commit time on the tracks' (monotonic) clock; before the agents started: -inf."""
        t = change.committed_at.timestamp() - self.wall_minus_mono
        return -math.inf if t <= self.t_agents else t

    def zone_history(self) -> list[dict[str, Any]]:
        """Per zone that ever applied at the flight altitude: who made it and when it was on."""
        return [{"zone": z.zone_id, "by": self._origin(z.zone_id),
                 "from_s": _rel(z.active_from, self.t0), "to_s": _rel(z.active_to, self.t0)}
                for z in self.zone_timeline()]

    def _origin(self, zone_id: str) -> str:
        if any(z.id == zone_id for z in self.sc.zones):
            return "scenario"
        if any(e.zone_id == zone_id and e.what == "add" for e in self.events):
            return "scenario event"
        return "operator"

    def zone_timeline(self) -> list[ZoneInterval]:
        """The zones that applied at the flight altitude, each with when it was active,
        replayed from the journal (a replaced shape closes one interval and opens another)."""
        zones: dict[str, wire.Zone] = {}
        active: set[str] = set()
        on: dict[str, tuple[Any, float]] = {}  # zone id -> (shape, active since)
        out: list[ZoneInterval] = []
        for change in self.journal():
            apply_change(zones, active, change)
            t = self._on_clock(change)
            now = {zid: self._shape(zones[zid]) for zid in active if zid in zones}
            for zid, (shape, since) in list(on.items()):
                if now.get(zid) is None or not now[zid].equals_exact(shape, 0.0):
                    out.append(ZoneInterval(zid, shape, since, t))
                    del on[zid]
            for zid, shape in now.items():
                if shape is not None and zid not in on:
                    on[zid] = (shape, t)
        out.extend(ZoneInterval(zid, shape, since) for zid, (shape, since) in on.items())
        return sorted(out, key=lambda z: (z.active_from, z.zone_id))

    def _shape(self, zone: wire.Zone) -> Any:
        if zone.restriction is wire.Restriction.NO_RESTRICTION:
            return None
        try:
            z = planner_zone(zone, self.frame)
        except InvalidZoneError:
            return None
        return z.shape if z.applies_at(self.sc.altitude_m) else None

    def flown_tracks(self) -> dict[str, list[TrackPoint]]:
        """The exact flown tracks: the vehicles' track logs (the sim logs every position and
        every vertex passed, MAVSDK every position sample and mission item reached; monotonic
        clock, shared by the processes of this machine); without a log, telemetry."""
        out: dict[str, list[TrackPoint]] = {}
        for u in self.uavs:
            path = self.run_dir / "vehicles" / f"{u.id}.track.jsonl"
            if path.exists():
                pts = [json.loads(line) for line in path.read_text().splitlines() if line]
                out[u.id] = [TrackPoint(p["t"], p["xy"][0], p["xy"][1]) for p in pts]
            else:
                with self.recorder.lock:
                    out[u.id] = list(self.recorder.tracks[u.id])
        return out

    def incursions(self) -> list[Incursion]:
        tracks = self.flown_tracks()
        return find_incursions(tracks, self.zone_timeline(),
                               grace_s=LEARN_AND_BRAKE_SIM_S / self.time_scale)

    def repair_latencies_ms(self) -> list[float]:
        """Edit accepted → first repaired path (per affected UAV) valid for that revision."""
        out: list[float] = []
        with self.recorder.lock:
            paths = list(self.recorder.paths)
        for rec in self.events:
            if rec.error or rec.revision < 0:
                continue
            for u in self.uavs:
                first = next((t for t, p in paths if p.uav_id == u.id and not p.repair.full_plan
                              and p.map_revision == rec.revision and t >= rec.accepted_at), None)
                if first is not None and first - rec.accepted_at < 5.0:
                    out.append((first - rec.accepted_at) * 1e3)
        return out

    def separation(self) -> dict[str, Any]:
        """Conflicts the planners found and how they resolved them (from their intents), and
        the minimum separation flown per pair (exact, over the sim vehicles' track logs)."""
        with self.recorder.lock:
            intents = list(self.recorder.intents)
        tracks = {}
        if self.vehicle == "sim":
            for u in self.uavs:
                path = self.run_dir / "vehicles" / f"{u.id}.track.jsonl"
                if path.exists():
                    tracks[u.id] = read_track_log(path)
        report = separation_report(intents, tracks, self.sc.separation)
        report["conformance"] = conformance_report(intents, tracks, self.frame,
                                                   self.wall_minus_mono, self.time_scale)
        return report

    def target_visits(self) -> dict[str, list[str]]:
        """Target id -> the UAVs that reported visiting it (more than one: a double visit)."""
        visits: dict[str, list[str]] = {}
        for v in self.recorder.views.values():
            for t in sorted(v.targets_done):
                visits.setdefault(t, []).append(v.id)
        return visits

    def summary(self, wall_s: float) -> dict[str, Any]:
        views = list(self.recorder.views.values())
        lat = self.repair_latencies_ms()
        inc = self.incursions()
        assigned = {t for v in views for t in v.assigned}
        visits = self.target_visits()
        history = self.zone_history()
        return {
            "scenario": self.sc.name, "uavs": len(views), "time_scale": self.time_scale,
            "wall_s": round(wall_s, 2), "stopped_by": self.stopped_by or None,
            "missions_completed": sum(v.complete for v in views),
            "targets_assigned": len(assigned),
            "targets_visited": len(assigned & set(visits)),
            "double_visits": {t: u for t, u in sorted(visits.items()) if len(u) > 1},
            "unreachable": sorted({t for v in views for t in v.unreachable}),
            "lost": sorted(self.recorder.lost),
            "unassigned": dict(sorted(self.recorder.unassigned.items())),
            "repairs": sum(v.repairs for v in views),
            "repair_latency_ms": {
                "n": len(lat),
                "p50": round(statistics.median(lat), 1) if lat else None,
                "max": round(max(lat), 1) if lat else None},
            "zone_events": [{"at_s": r.at_s, "what": r.what, "zone": r.zone_id,
                             "revision": r.revision, "error": r.error} for r in self.events],
            "zones": history,
            "operator_zones": sorted({z["zone"] for z in history if z["by"] == "operator"}),
            "incursions": len(inc),
            "incursion_details": [{"uav": i.uav_id, "zone": i.zone_id,
                                   "at": [round(c, 2) for c in i.at]} for i in inc[:20]],
            "restarts": {c.name: c.restarts for c in self.sup.children.values() if c.restarts},
            "per_uav": {v.id: {"complete": v.complete, "assigned": v.assigned,
                               "done": sorted(v.targets_done), "repairs": v.repairs,
                               "state": v.state} for v in views},
            "separation": self.separation(),
            "run_dir": str(self.run_dir),
        }


def _rel(t: float, t0: float) -> float | None:
    """Seconds after the fleet started (None for -inf / +inf: before / still on at the end)."""
    return round(t - t0, 2) if math.isfinite(t) and math.isfinite(t0) else None

