"""The vehicle agent's bus shell, the part every driver shares (sim, MAVSDK → PX4).

- :func:`vehicle_bus`: the declarations (under ``fleet/<name>/``): ``uav/<id>/path`` and
  ``uav/<id>/mission`` (advanced subscribers with history: a vehicle started after its planner
  or the coordinator gets the current one from their caches), the map heartbeat, the map
  (``MapSubscriber``: the zone set in revision order), the ``telemetry`` and ``progress``
  publishers, the ``vehicle_status`` queryable (:class:`StatusReply`: the latest telemetry) and
  the liveliness token ``alive/vehicle/<id>``; every input goes to the caller's ``put(kind,
  payload)``: ``("path", (key_expr, raw, received))``, ``("mission", raw)``, ``("heartbeat",
  (heard_at, raw))``, ``("map", MapState)`` (``received``, ``heard_at``: ``time.monotonic()``).
- :class:`PathGate`: the input guards on a path and on the assigned mission (was written in
  both drivers): a path is flown only if it parses, is for this fleet and UAV, lies in the
  operating area (checked before a coordinate of it is converted), is newer than the newest one
  the vehicle has, and the trust rule (``fleet.contract.path_trust``) accepts it for the mission
  assigned; a path refused for want of its mission is kept and judged again when it comes.
- :func:`telemetry_message`, :func:`progress_bytes`: what a vehicle publishes, built once.
- :class:`TrackLog`: the exact flown track (JSON lines), the same format for every driver.
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import IO, Any

import zenoh
from pydantic import ValidationError
from zenoh import ext

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.bus import json_encoding
from fleet.contract.operating_area import AreaCheck
from fleet.contract.path_trust import assigned_mission, judge_path
from fleet.contract.rejections import Rejections, validation_reason
from fleet.services.map_client import MapSubscriber
from fleet.vehicle.rules import VEHICLE_ROLE, XY

Put = Callable[[str, Any], None]
#: how much of a free-text field (hold reason, progress detail) goes on the wire
MAX_TEXT = 512


class StatusReply:
    """The ``vehicle_status`` queryable's handler: the latest telemetry, on the queryable's own
    key (a query may glob ``uav/*/...``, and the ACL lets a vehicle reply only on its keys)."""

    def __init__(self, key: str) -> None:
        self.key = key
        self.latest: bytes | None = None

    def __call__(self, query: zenoh.Query) -> None:
        latest = self.latest
        if latest is not None:
            query.reply(self.key, latest, encoding=json_encoding("telemetry"))
        else:
            query.reply_err(b"no telemetry yet")


@dataclass(frozen=True)
class VehicleBus:
    telemetry: zenoh.Publisher
    progress: zenoh.Publisher
    status: StatusReply


@contextlib.contextmanager
def vehicle_bus(session: zenoh.Session, fleet: str, uav_id: str, put: Put,
                status: StatusReply) -> Iterator[VehicleBus]:
    """Declare a vehicle's keys (module docstring) for the ``with`` block; undeclared after.
    ``status``: what the ``vehicle_status`` queryable answers (the caller sets its latest)."""
    def key(topic: str) -> str:
        return keys.uav(fleet, uav_id, topic)

    path_sub = ext.declare_advanced_subscriber(
        session, key("path"),
        lambda s: put("path", (str(s.key_expr), s.payload.to_bytes(), time.monotonic())),
        history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None),
    )
    mission_sub = ext.declare_advanced_subscriber(
        session, key("mission"), lambda s: put("mission", s.payload.to_bytes()),
        history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None),
    )
    telemetry_pub = session.declare_publisher(key("telemetry"),
                                              encoding=json_encoding("telemetry"))
    progress_pub = session.declare_publisher(key("progress"), encoding=json_encoding("progress"))
    status_q = session.declare_queryable(key("vehicle_status"), status)
    heartbeat_sub = session.declare_subscriber(
        keys.map_heartbeat(fleet),
        lambda s: put("heartbeat", (time.monotonic(), s.payload.to_bytes())))
    token = session.liveliness().declare_token(keys.alive(fleet, VEHICLE_ROLE, uav_id))
    try:
        with MapSubscriber(session, fleet, on_update=lambda st, _c: put("map", st)):
            yield VehicleBus(telemetry_pub, progress_pub, status)
    finally:
        for declared in (token, status_q, progress_pub, telemetry_pub, path_sub, mission_sub,
                         heartbeat_sub):
            declared.undeclare()  # type: ignore[no-untyped-call]


@dataclass(frozen=True)
class Refusal:
    """Why the gate did not let a path through (``silent``: a duplicate or history replay)."""

    reason: str
    silent: bool = False


class PathGate:
    """The input guards every vehicle applies (module docstring).

    ``on_reject(what, reason)``: told of every rejected input (MAVSDK prints an event);
    ``on_refuse(path, reason)``: told of every refused path (trusted transport, wrong mission).
    """

    def __init__(self, fleet: str, uav_id: str, rejections: Rejections, log: logging.Logger,
                 on_reject: Callable[[str, str], None] | None = None,
                 on_refuse: Callable[[wire.Path, str], None] | None = None) -> None:
        self.fleet = fleet
        self.uav_id = uav_id
        self.rejections = rejections
        self.log = log
        self.area: AreaCheck | None = None  # set once the map service said it
        self.mission: wire.Mission | None = None  # the mission assigned (path trust)
        self._untrusted: tuple[str, wire.Path, float] | None = None  # refused until a mission
        self._on_reject = on_reject
        self._on_refuse = on_refuse

    @property
    def own_key(self) -> str:
        return keys.uav(self.fleet, self.uav_id, "path")

    def _reject(self, key_expr: str, reason: str) -> None:
        self.rejections.reject(key_expr, "path", reason)
        if self._on_reject is not None:
            self._on_reject("path", self.rejections.last)

    def parse(self, key_expr: str, raw: bytes) -> wire.Path | None:
        """The path in ``raw`` if it parses, is for this vehicle and lies in the operating
        area; else None (a counted, logged rejection)."""
        try:
            path = wire.Path.model_validate_json(raw)
        except ValidationError as error:
            self._reject(key_expr, validation_reason(error))
            return None
        if path.fleet != self.fleet or path.uav_id != self.uav_id:
            self._reject(key_expr, f"for {path.fleet}/{path.uav_id}, not this UAV")
            return None
        if self.area is None:
            self._reject(key_expr, "the operating area is not known yet")
            return None
        problem = self.area.problem(path)  # before a single coordinate is converted
        if problem is not None:
            self._reject(key_expr, problem)
            return None
        return path

    def judge(self, path: wire.Path, key_expr: str, newest_revision: int, flown_revision: int,
              completed_mission: str | None, received: float = 0.0) -> Refusal | None:
        """None: fly ``path``; else why not (a refusal is logged unless it is ``silent``)."""
        if path.path_revision <= newest_revision and key_expr == self.own_key:
            return Refusal("a duplicate or history replay", silent=True)
        verdict = judge_path(path, key_expr=key_expr, fleet=self.fleet, uav_id=self.uav_id,
                             mission=self.mission, newest_path_revision=newest_revision)
        if not verdict:
            self.log.warning("refusing path %d: %s; keeping path %d", path.path_revision,
                             verdict.reason, flown_revision)
            if self._on_refuse is not None:
                self._on_refuse(path, verdict.reason)
            if verdict.retry_on_mission:
                self._untrusted = (key_expr, path, received)
            return Refusal(verdict.reason)
        if path.mission_id == completed_mission:
            self.log.info("ignoring path %d: mission %s is complete", path.path_revision,
                          path.mission_id)
            return Refusal(f"mission {path.mission_id} is complete")
        return None

    def on_mission(self, raw: bytes) -> tuple[str, wire.Path, float] | None:
        """A mission arrived on the mission key: held if it is a valid, newer one for this
        vehicle; returns the path refused for want of it (to judge again), if any."""
        mission = assigned_mission(raw, fleet=self.fleet, uav_id=self.uav_id,
                                   held=self.mission)
        if mission is None:
            return None
        self.mission = mission
        untrusted, self._untrusted = self._untrusted, None
        return untrusted


def telemetry_message(*, fleet: str, uav_id: str, seq: int, position: tuple[float, float],
                      alt_m: float, velocity_m_s: tuple[float, float, float],
                      state: wire.VehicleState, mission_id: str | None, path_revision: int,
                      leg_index: int | None, next_target: str | None,
                      targets_done: Sequence[str], rejections: Rejections, hold_reason: str,
                      lease_fresh: bool, waiting_for_separation: bool) -> wire.Telemetry:
    """One telemetry sample (``position``: lon, lat; ``velocity_m_s``: east, north, up); the
    hold reason is sent only while the vehicle holds."""
    return wire.Telemetry(
        fleet=fleet, uav_id=uav_id, seq=seq, time=wire.utc_now(), position=position,
        alt_m=alt_m, velocity_m_s=velocity_m_s, state=state, mission_id=mission_id,
        path_revision=path_revision, leg_index=leg_index, next_target=next_target,
        targets_done=list(targets_done), rejected_inputs=rejections.count,
        last_rejection=rejections.last,
        hold_reason=hold_reason[:MAX_TEXT] if state is wire.VehicleState.HOLDING else "",
        map_lease="fresh" if lease_fresh else "expired",
        waiting_for_separation=waiting_for_separation)


def progress_bytes(*, fleet: str, uav_id: str, mission_id: str | None, event: str,
                   target_id: str | None, path_revision: int, detail: str = "") -> bytes:
    """One progress event, serialised."""
    message = wire.Progress(
        fleet=fleet, uav_id=uav_id, time=wire.utc_now(), mission_id=mission_id,
        event=event,  # type: ignore[arg-type]
        target_id=target_id, path_revision=path_revision, detail=detail[:MAX_TEXT])
    return wire.to_json_bytes(message)


class TrackLog:
    """The exact flown track: one JSON line per point, ``{"t": monotonic s, "xy": [east,
    north] local metres, "alt_m", "state"}``; between two consecutive points the vehicle flew
    the straight segment joining them (each driver logs enough points for that to hold: the
    sim every vertex passed and every step, MAVSDK every position sample and every mission
    item reached). ``path`` None: no log (every call is a no-op)."""

    def __init__(self, path: FilePath | None) -> None:
        self.path = path
        self._file: IO[str] | None = None
        self.points = 0

    def __enter__(self) -> TrackLog:
        if self.path is not None:
            self._file = open(self.path, "a", encoding="utf-8")
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    @property
    def enabled(self) -> bool:
        return self._file is not None

    def point(self, xy: XY, alt_m: float, t: float, state: str) -> None:
        if self._file is None:
            return
        self._file.write(json.dumps({"t": round(t, 4), "xy": [xy[0], xy[1]], "alt_m": alt_m,
                                     "state": state}) + "\n")
        self.points += 1

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

