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
``fleet/<f>/uav/<uav>/<topic>``        per-UAV topics (mission, path, intent, telemetry)
``fleet/<f>/coordinator/submit``       queryable: :class:`FleetMission` → :class:`FleetMissionReply`
``fleet/<f>/coordinator/status``       queryable: → :class:`CoordinatorStatus`
``fleet/<f>/coordinator/allocation``   advanced publisher of :class:`CoordinatorStatus` (cache 1)
=====================================  ==========================================================
"""

from __future__ import annotations

import re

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


def intent(fleet: str, uav_id: str) -> str:
    """A UAV's 4-D intent (advanced publisher of its planner, cache 1)."""
    return uav(fleet, uav_id, "intent")


def intent_all(fleet: str) -> str:
    """Every UAV's intent: what planners deconflict against, and what operators watch."""
    return every_uav(fleet, "intent")
