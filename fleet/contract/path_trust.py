"""Which paths a vehicle may fly: a pure rule, shared by every vehicle driver (sim, MAVSDK).

A vehicle flies a path only if all of these hold (else it keeps its last valid path, or holds):

1. it arrived on the vehicle's *own* path key ``fleet/<f>/uav/<id>/path`` — on a secured bus
   the router's ACL lets only the credential ``planner.<id>`` publish there, so that is what
   "its source is its own planner" means on the wire;
2. it is for this fleet and this UAV (``fleet``, ``uav_id``);
3. the vehicle knows its assigned mission (``uav/<id>/mission``, published by the coordinator)
   and the path's ``mission_id`` is that mission's, for that mission's revision or a later one
   (a planner may hear of a new mission revision first);
4. its ``path_revision`` is above the newest one the vehicle already has.

A refused path is reported with its reason (to log); a path refused only because the mission
is unknown or another one may become acceptable when the mission arrives, so the caller keeps
the latest such path and asks again then (:attr:`Verdict.retry_on_mission`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from pydantic import ValidationError

from fleet.contract import keys
from fleet.contract.messages import Mission, Path

log = logging.getLogger("fleet.path_trust")


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ""
    retry_on_mission: bool = False  # may be accepted once the (right) mission is known

    def __bool__(self) -> bool:
        return self.accepted


ACCEPTED = Verdict(True)


def assigned_mission(raw: bytes, *, fleet: str, uav_id: str,
                     held: Mission | None) -> Mission | None:
    """The mission a vehicle now holds after ``raw`` arrived on its mission key: the new one if
    it is a valid mission for this fleet and UAV, newer than ``held`` (another mission, or a
    later revision of it); else ``None`` (the reason is logged; the vehicle keeps ``held``)."""
    try:
        mission = Mission.model_validate_json(raw)
    except ValidationError as error:
        log.warning("ignoring a malformed mission: %s", error.errors(include_url=False)[:1])
        return None
    if mission.fleet != fleet or mission.uav_id != uav_id:
        log.warning("ignoring a mission for %s/%s", mission.fleet, mission.uav_id)
        return None
    if held is not None and held.mission_id == mission.mission_id \
            and mission.revision <= held.revision:
        return None  # a duplicate or an older revision of the mission held
    log.info("assigned mission %s revision %d", mission.mission_id, mission.revision)
    return mission


def judge_path(path: Path, *, key_expr: str, fleet: str, uav_id: str,
               mission: Mission | None, newest_path_revision: int) -> Verdict:
    """Whether the vehicle ``uav_id`` of ``fleet``, assigned ``mission``, may fly ``path``
    that arrived on ``key_expr`` (see the module docstring for the rule)."""
    own_key = keys.uav(fleet, uav_id, "path")
    if key_expr != own_key:
        return Verdict(False, f"arrived on {key_expr}, not on this vehicle's path key {own_key}")
    if path.fleet != fleet or path.uav_id != uav_id:
        return Verdict(False, f"it is for {path.fleet}/{path.uav_id}, not {fleet}/{uav_id}")
    if mission is None:
        return Verdict(False, f"no mission assigned yet (path is for {path.mission_id!r})",
                       retry_on_mission=True)
    if mission.fleet != fleet or mission.uav_id != uav_id:
        return Verdict(False, f"the mission held is for {mission.fleet}/{mission.uav_id}")
    if path.mission_id != mission.mission_id:
        return Verdict(False, f"path for mission {path.mission_id!r}, assigned mission is "
                       f"{mission.mission_id!r}", retry_on_mission=True)
    if path.mission_revision < mission.revision:
        return Verdict(False, f"path for revision {path.mission_revision} of mission "
                       f"{mission.mission_id!r}, assigned revision {mission.revision}")
    if path.path_revision <= newest_path_revision:
        return Verdict(False, f"path_revision {path.path_revision} is not above "
                       f"{newest_path_revision}")
    return ACCEPTED
