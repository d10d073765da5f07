"""Every Zenoh key expression of the fleet, built here and nowhere else.

All keys live under ``fleet/<fleet name>/...`` so that two fleets can share one router without
seeing each other. Names (fleet, UAV ids) are single key chunks: letters, digits, ``_ . : -``.

=====================================  ==========================================================
``fleet/<f>/map/edit``                 queryable: :class:`EditRequest` → :class:`EditReply`
``fleet/<f>/map/edit/<operator>``      the same, by a named operator (only that operator's
                                       credential may query it on a secured bus)
``fleet/<f>/map/snapshot``             queryable: → :class:`MapSnapshot`
``fleet/<f>/map/status``               queryable: → :class:`MapStatus`
``fleet/<f>/map/changes``              advanced publisher of :class:`MapChange` (cache, misses)
``fleet/<f>/map/heartbeat``            :class:`MapHeartbeat` every 0.5 s (the map lease)
``fleet/<f>/alive/<role>/<id>``        liveliness tokens (``map-service``, ``planner``, ...)
``fleet/<f>/uav/<uav>/<topic>``        per-UAV topics (:data:`MISSION`, :data:`PATH`,
                                       :data:`INTENT`, :data:`TELEMETRY`, :data:`PROGRESS`)
``fleet/<f>/coordinator/submit``       queryable: :class:`FleetMission` → :class:`FleetMissionReply`
``fleet/<f>/coordinator/status``       queryable: → :class:`CoordinatorStatus`
``fleet/<f>/coordinator/allocation``   advanced publisher of :class:`CoordinatorStatus` (cache 1)
=====================================  ==========================================================

A per-UAV topic (:class:`UavTopic`) carries its key functions and how it is published: the
cache of its advanced publisher (what a late subscriber gets) and the heartbeat period of its
miss detection; :func:`fleet.contract.bus.declare_topic_publisher` and
``declare_topic_subscriber`` declare it with exactly these settings, wherever it is published.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "fleet"
_CHUNK = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,127}$")
MAP_SERVICE_ROLE = "map-service"
COORDINATOR_ROLE = "coordinator"


class KeyNameError(ValueError):
    """A fleet name, UAV id or role that cannot be a single key-expression chunk."""


def check_chunk(name: str) -> str:
    """Return ``name`` if it is a safe single key chunk (no ``/``, ``*``, ``$``, ``?``, ``#``)."""
    if not _CHUNK.fullmatch(name):
        raise KeyNameError(
            f"{name!r} is not a valid name: use 1-128 letters, digits, '_', '.', ':' or '-', "
            "starting with a letter or digit"
        )
    return name


def fleet_prefix(fleet: str) -> str:
    return f"{ROOT}/{check_chunk(fleet)}"


def fleet_all(fleet: str) -> tuple[str, str]:
    """Every key of the fleet, ``fleet/<f>/**``, and the advanced pub/sub keys under it
    (``fleet/<f>/**/@adv/**``, which ``**`` does not match): a router's grants."""
    prefix = fleet_prefix(fleet)
    return f"{prefix}/**", f"{prefix}/**/@adv/**"


def advanced(key_expr: str) -> str:
    """The advanced publisher/subscriber keys of ``key_expr`` (``<key>/@adv/**``: its
    liveliness, cache queries and heartbeats), which an ACL must name."""
    return f"{key_expr}/@adv/**"


def map_edit(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/map/edit"


def map_edit_by(fleet: str, operator: str) -> str:
    """The edit key of one operator: the ACL lets only that operator's credential query it,
    so the map service knows who edits from the key alone."""
    return f"{map_edit(fleet)}/{check_chunk(operator)}"


def map_snapshot(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/map/snapshot"


def map_status(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/map/status"


def map_changes(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/map/changes"


def map_heartbeat(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/map/heartbeat"


def alive(fleet: str, role: str, instance: str = "0") -> str:
    return f"{fleet_prefix(fleet)}/alive/{check_chunk(role)}/{check_chunk(instance)}"


def alive_all(fleet: str, role: str = "*") -> str:
    """Liveliness selector for every instance of ``role`` (or of every role)."""
    role_chunk = role if role == "*" else check_chunk(role)
    return f"{fleet_prefix(fleet)}/alive/{role_chunk}/*"


def map_service_alive(fleet: str) -> str:
    return alive(fleet, MAP_SERVICE_ROLE)


def uav(fleet: str, uav_id: str, topic: str) -> str:
    return f"{fleet_prefix(fleet)}/uav/{check_chunk(uav_id)}/{check_chunk(topic)}"


def map_edit_any(fleet: str) -> str:
    """``map/edit/*``: every operator's edit key (the map service's queryable, the ACL)."""
    return f"{map_edit(fleet)}/*"


def edit_operator(fleet: str, key_expr: str) -> str:
    """The operator a map edit key names (``''``: the anonymous ``map/edit``, or a glob such as
    ``map/edit/*`` that names nobody in particular)."""
    prefix = f"{map_edit(fleet)}/"
    if not key_expr.startswith(prefix):
        return ""
    try:
        return check_chunk(key_expr[len(prefix):])
    except KeyNameError:
        return ""


def every_uav(fleet: str, topic: str) -> str:
    """``uav/*/<topic>``: the same topic of every UAV of the fleet (subscriptions, glob queries,
    ACL grants)."""
    return f"{fleet_prefix(fleet)}/uav/*/{check_chunk(topic)}"


def any_uav(fleet: str) -> str:
    """``uav/*``: the UAV level itself (the ACL's base for per-UAV grants)."""
    return f"{fleet_prefix(fleet)}/uav/*"


def coordinator_submit(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/coordinator/submit"


def coordinator_status(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/coordinator/status"


def coordinator_allocation(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/coordinator/allocation"


@dataclass(frozen=True)
class UavTopic:
    """A per-UAV topic ``uav/<uav>/<name>`` (its message kind is ``name``) and its QoS."""

    name: str
    #: samples an advanced publisher keeps for late joiners (0: a plain publisher)
    cache_samples: int = 0
    #: the advanced publisher's miss-detection heartbeat, seconds
    heartbeat_s: float = 1.0

    def key(self, fleet: str, uav_id: str) -> str:
        return uav(fleet, uav_id, self.name)

    def every(self, fleet: str) -> str:
        return every_uav(fleet, self.name)


#: A UAV's mission (the coordinator's, or the launcher's): the latest one for a late planner.
MISSION = UavTopic("mission", cache_samples=1, heartbeat_s=1.0)
#: The planner's path: the last few for a vehicle that starts late.
PATH = UavTopic("path", cache_samples=4, heartbeat_s=0.5)
#: The planner's 4-D intent: the latest for a late planner of another UAV.
#: Its heartbeat is every 2 s, not 0.5 s: every planner subscribes to every intent, so the
#: heartbeats cost each of N planners N messages a period while nothing changes (N² in all);
#: periodic (not sporadic), so that a missed intent is detected again until it is recovered.
INTENT = UavTopic("intent", cache_samples=1, heartbeat_s=2.0)
#: The vehicle's telemetry and progress: plain publishers (the next sample supersedes).
TELEMETRY = UavTopic("telemetry")
PROGRESS = UavTopic("progress")


def mission(fleet: str, uav_id: str) -> str:
    return MISSION.key(fleet, uav_id)


def path(fleet: str, uav_id: str) -> str:
    return PATH.key(fleet, uav_id)


def telemetry(fleet: str, uav_id: str) -> str:
    return TELEMETRY.key(fleet, uav_id)


def progress(fleet: str, uav_id: str) -> str:
    return PROGRESS.key(fleet, uav_id)


def intent(fleet: str, uav_id: str) -> str:
    """A UAV's 4-D intent (advanced publisher of its planner, cache 1)."""
    return INTENT.key(fleet, uav_id)


def intent_all(fleet: str) -> str:
    """Every UAV's intent: what planners deconflict against, and what operators watch."""
    return INTENT.every(fleet)
