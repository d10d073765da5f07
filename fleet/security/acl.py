"""Who may do what on the bus: the role table, and the router's ``access_control`` built from it.

This module is the ONE source of truth for the fleet's access control: ``fleet security init``,
``fleet up`` and the tests all generate the router's ACL with :func:`access_control`; nobody
writes one by hand. The key expressions come from :mod:`fleet.contract.keys`.

A *principal* is what a credential names (certificate CN, or user name): ``map-service``,
``coordinator``, ``operator.<name>``, ``launcher``, ``planner.<uav>``, ``vehicle.<uav>``,
``router.<name>``. Its *role* is the part before the dot. Each role is granted *capabilities*
on key expressions; each capability is a set of (flow, Zenoh message) pairs the router allows on
that principal's links, everything else is denied (``default_permission: deny``):

==============  ===============================================================================
capability      Zenoh messages allowed (flow as seen by the router)
==============  ===============================================================================
``publish``     ingress ``put``
``subscribe``   ingress ``declare_subscriber``; egress ``put``
``query``       ingress ``query``; egress ``reply``
``serve``       ingress ``declare_queryable``, ``reply``; egress ``query``
``token``       ingress ``liveliness_token``
``watch``       ingress ``declare_liveliness_subscriber``, ``liveliness_query``; egress
                ``liveliness_token``, ``reply``
``answer``      ingress ``reply`` (replies that carry the sample's own key: an advanced
                publisher's cache answers history queries on ``<key>``, not on ``@adv``)
``hear``        egress ``reply`` (the advanced subscriber's side of ``answer``)
``asked``       egress ``query`` (a queryable also receives the operators' glob queries,
                ``uav/*/planner_status``, which its own key does not include; it still
                replies only on its own key)
==============  ===============================================================================

Every principal also *sees* the fleet's subscriber and queryable declarations (egress
``declare_subscriber`` and ``declare_queryable`` on ``fleet/<f>/**`` and its ``@adv`` keys): a
publisher sends only where it knows a subscriber, and a subscription such as ``uav/*/progress``
(the coordinator's) is not *included* in ``uav/u1/progress``, so narrower grants would silently
cut the vehicle's progress off from it. Seeing a declaration grants nothing else.

An *advanced* publisher or subscriber (zenoh-ext: cache, miss detection, late joiners) also
uses ``<key>/@adv/**`` — which ``*``/``**`` never match, so it is spelled out: an advanced
publisher serves its cache, holds a token and publishes heartbeats there; an advanced
subscriber queries, watches and subscribes there and holds a token.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from fleet.contract import keys

Capability = Literal["publish", "subscribe", "query", "serve", "token", "watch", "answer",
                     "hear", "asked"]

_MESSAGES: dict[str, tuple[tuple[str, str], ...]] = {
    "publish": (("ingress", "put"),),
    "subscribe": (("ingress", "declare_subscriber"), ("egress", "put")),
    "query": (("ingress", "query"), ("egress", "reply")),
    "serve": (("ingress", "declare_queryable"), ("ingress", "reply"), ("egress", "query")),
    "token": (("ingress", "liveliness_token"),),
    "watch": (("ingress", "declare_liveliness_subscriber"), ("ingress", "liveliness_query"),
              ("egress", "liveliness_token"), ("egress", "reply")),
    "answer": (("ingress", "reply"),),
    "hear": (("egress", "reply"),),
    "asked": (("egress", "query"),),
}

CAPABILITIES: tuple[Capability, ...] = ("publish", "subscribe", "query", "serve", "token",
                                       "watch", "answer", "hear", "asked")
ROLES = ("map-service", "coordinator", "operator", "launcher", "planner", "vehicle", "router")
#: Roles whose principal carries an instance name: ``planner.<uav>``, ``operator.<name>``.
NAMED_ROLES = frozenset({"operator", "planner", "vehicle", "router"})


@dataclass(frozen=True)
class Grant:
    capability: Capability
    key_expr: str


def _adv_pub(key: str) -> list[Grant]:
    adv = keys.advanced(key)
    return [Grant("publish", key), Grant("answer", key), Grant("serve", adv),
            Grant("token", adv), Grant("publish", adv)]


def _adv_sub(key: str) -> list[Grant]:
    adv = keys.advanced(key)
    return [Grant("subscribe", key), Grant("hear", key), Grant("query", adv),
            Grant("watch", adv), Grant("subscribe", adv), Grant("token", adv)]


def _map_reader(fleet: str) -> list[Grant]:
    """What a :class:`~fleet.services.map_client.MapSubscriber` needs."""
    return [*_adv_sub(keys.map_changes(fleet)), Grant("query", keys.map_snapshot(fleet)),
            Grant("query", keys.map_status(fleet)), Grant("watch", keys.map_service_alive(fleet)),
            Grant("subscribe", keys.map_heartbeat(fleet))]


def _fleet_monitor(fleet: str) -> list[Grant]:
    """Read-only view of the whole fleet (operator consoles, the launcher)."""
    return [
        *[Grant("subscribe", keys.every_uav(fleet, topic)) for topic in ("telemetry", "progress")],
        # paths, missions and the allocation with their history (a late console or
        # `fleet export` gets the current ones from the publishers' caches)
        *[g for topic in ("path", "mission", "intent")
          for g in _adv_sub(keys.every_uav(fleet, topic))],
        *[Grant("query", keys.every_uav(fleet, topic))
          for topic in ("planner_status", "vehicle_status")],
        *_adv_sub(keys.coordinator_allocation(fleet)),
        Grant("query", keys.coordinator_status(fleet)),
        Grant("watch", keys.alive_all(fleet)),
    ]


def grants(fleet: str, principal: str) -> list[Grant]:
    """Everything ``principal`` may do in ``fleet`` (raises ``ValueError`` for an unknown role)."""
    role, _, name = principal.partition(".")
    if role not in ROLES or (role in NAMED_ROLES) != bool(name):
        raise ValueError(f"{principal!r} is not a principal: use one of {', '.join(ROLES)} "
                         "(planner, vehicle, operator and router as ROLE.NAME)")
    keys.check_chunk(fleet)
    if role == "map-service":
        return [*_adv_pub(keys.map_changes(fleet)), Grant("publish", keys.map_heartbeat(fleet)),
                Grant("serve", keys.map_edit(fleet)),
                Grant("serve", keys.map_edit_any(fleet)),
                Grant("serve", keys.map_snapshot(fleet)), Grant("serve", keys.map_status(fleet)),
                Grant("token", keys.map_service_alive(fleet))]
    if role == "coordinator":
        return [*_map_reader(fleet), Grant("serve", keys.coordinator_submit(fleet)),
                Grant("serve", keys.coordinator_status(fleet)),
                *[Grant("subscribe", keys.every_uav(fleet, topic))
                  for topic in ("telemetry", "progress", "path")],
                Grant("watch", keys.alive_all(fleet, "vehicle")),
                Grant("watch", keys.alive_all(fleet, "planner")),  # unreachable vs lost
                *_adv_pub(keys.coordinator_allocation(fleet)),
                *_adv_pub(keys.every_uav(fleet, "mission")),
                Grant("token", keys.alive(fleet, keys.COORDINATOR_ROLE))]
    if role in ("operator", "launcher"):
        operator = name if role == "operator" else "launcher"
        out = [*_map_reader(fleet), *_fleet_monitor(fleet),
               Grant("query", keys.map_edit_by(fleet, operator)),
               Grant("query", keys.coordinator_submit(fleet))]
        if role == "launcher":  # stands in for the coordinator under --no-coordinator
            out += _adv_pub(keys.every_uav(fleet, "mission"))
        return out
    if role == "planner":
        uav = keys.check_chunk(name)
        return [*_map_reader(fleet), *_adv_pub(keys.uav(fleet, uav, "path")),
                *_adv_sub(keys.uav(fleet, uav, "mission")),
                # separation: its own 4-D intent out, every intent of the fleet in
                *_adv_pub(keys.uav(fleet, uav, "intent")),
                *_adv_sub(keys.every_uav(fleet, "intent")),
                Grant("subscribe", keys.uav(fleet, uav, "telemetry")),
                Grant("serve", keys.uav(fleet, uav, "planner_status")),
                Grant("asked", keys.every_uav(fleet, "planner_status")),
                Grant("token", keys.alive(fleet, "planner", uav))]
    if role == "vehicle":
        uav = keys.check_chunk(name)
        return [*_map_reader(fleet), *_adv_sub(keys.uav(fleet, uav, "path")),
                *_adv_sub(keys.uav(fleet, uav, "mission")),
                Grant("publish", keys.uav(fleet, uav, "telemetry")),
                Grant("publish", keys.uav(fleet, uav, "progress")),
                Grant("serve", keys.uav(fleet, uav, "vehicle_status")),
                Grant("asked", keys.every_uav(fleet, "vehicle_status")),
                Grant("token", keys.alive(fleet, "vehicle", uav))]
    # router: a mesh peer forwards its own clients' traffic (its own ACL checks them).
    return [Grant(capability, key) for capability in CAPABILITIES
            for key in keys.fleet_all(fleet)]


def _subject(principal: str, auth: Literal["tls", "usrpwd"]) -> dict[str, Any]:
    field = "cert_common_names" if auth == "tls" else "usernames"
    return {"id": f"subject:{principal}", field: [principal]}


def access_control(fleet: str, principals: Iterable[str],
                   auth: Literal["tls", "usrpwd"] = "tls") -> dict[str, Any]:
    """The router's ``access_control`` section for these principals (default deny).

    Identical grants are merged into one rule per (capability, key expression, flow); each
    principal's policy lists its rules.
    """
    discover: dict[str, Any] = {"id": "discover:egress", "permission": "allow", "flows": ["egress"],
                "messages": ["declare_subscriber", "declare_queryable"],
                "key_exprs": list(keys.fleet_all(fleet))}
    rules: dict[str, dict[str, Any]] = {"discover:egress": discover}
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for principal in dict.fromkeys(principals):
        rule_ids: list[str] = ["discover:egress"]
        for grant in grants(fleet, principal):
            for flow in ("ingress", "egress"):
                messages = [m for f, m in _MESSAGES[grant.capability] if f == flow]
                if not messages:
                    continue
                rule_id = f"{grant.capability}:{flow}:{grant.key_expr}"
                rules.setdefault(rule_id, {
                    "id": rule_id, "permission": "allow", "flows": [flow],
                    "messages": messages, "key_exprs": [grant.key_expr]})
                if rule_id not in rule_ids:
                    rule_ids.append(rule_id)
        subjects.append(_subject(principal, auth))
        policies.append({"id": f"policy:{principal}", "rules": rule_ids,
                         "subjects": [f"subject:{principal}"]})
    return {"enabled": True, "default_permission": "deny", "rules": list(rules.values()),
            "subjects": subjects, "policies": policies}


def table(fleet: str, principals: Iterable[str]) -> list[tuple[str, str, str]]:
    """(principal, capability, key expression) rows: the table of docs/security.md."""
    return [(principal, grant.capability, grant.key_expr)
            for principal in principals for grant in grants(fleet, principal)]
