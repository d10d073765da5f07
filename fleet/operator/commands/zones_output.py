"""How ``fleet zones`` prints: one line per fact for people, one JSON document for scripts."""

from __future__ import annotations

import json
import sys

from pydantic import ValidationError

from fleet.contract.messages import (
    CircleGeometry,
    EditReply,
    MapChange,
    MapSnapshot,
    MapStatus,
    Zone,
)
from fleet.services.map_client import MapState


def validation_summary(error: ValidationError) -> str:
    items = error.errors(include_url=False)
    return "; ".join(
        f"{'.'.join(str(part) for part in item['loc']) or 'zone'}: {item['msg']}"
        for item in items[:3]
    )


def print_reply(reply: EditReply, as_json: bool) -> None:
    if as_json:
        print(reply.model_dump_json())
    elif reply.accepted:
        print(f"accepted, revision {reply.revision}")
    else:
        rejection = reply.rejection
        assert rejection is not None
        where = f" (op {rejection.op_index})" if rejection.op_index is not None else ""
        zone = f" zone {rejection.zone_id!r}" if rejection.zone_id else ""
        print(f"rejected{where}{zone}: {rejection.code}: {rejection.message}", file=sys.stderr)
        print(f"nothing changed; map revision is still {reply.revision}", file=sys.stderr)


def _shape(zone: Zone) -> str:
    geometry = zone.geometry
    if isinstance(geometry, CircleGeometry):
        lon, lat = geometry.center
        return f"circle {lon:.6f},{lat:.6f} r={geometry.radius_m:g} m"
    return f"polygon {len(geometry.coordinates[0]) - 1} vertices"


def _limits(zone: Zone) -> str:
    low, up = zone.lower, zone.upper
    return f"{low.value:g} {low.unit} {low.reference} - {up.value:g} {up.unit} {up.reference}"


def _validity(zone: Zone) -> str:
    """A zone's validity window in words: its start and end (UTC) and its weekly periods."""
    window = zone.validity
    assert window is not None
    parts = []
    if window.start is not None:
        parts.append(f"from {window.start.isoformat().replace('+00:00', 'Z')}")
    if window.end is not None:
        parts.append(f"until {window.end.isoformat().replace('+00:00', 'Z')}")
    for period in window.schedule or ():
        days = ",".join(d.value for d in period.days)
        parts.append(f"{days} {period.start_time.isoformat()}-{period.end_time.isoformat()}")
    return " ".join(parts) or "always"


def print_snapshot(snapshot: MapSnapshot, as_json: bool) -> None:
    if as_json:
        print(snapshot.model_dump_json())
        return
    active = set(snapshot.active_zone_ids)
    print(f"map revision {snapshot.revision}, {len(snapshot.zones)} zones "
          f"({len(active)} active)")
    for zone in snapshot.zones:
        state = "active" if zone.id in active else "inactive"
        print(f"  {zone.id:<24} rev {zone.revision:<6} {state:<8} {zone.restriction:<17} "
              f"{_shape(zone)}; {_limits(zone)}  {zone.name}")
        details = [f"valid {_validity(zone)}"] if zone.validity is not None else []
        if zone.info is not None and zone.info.source:
            details.append(f"from {zone.info.source}")
        if zone.info is not None and zone.info.message:
            details.append(f"message: {zone.info.message}")
        if details:
            print(f"  {'':<24} " + "; ".join(details))


def print_status(status: MapStatus, as_json: bool) -> None:
    if as_json:
        print(status.model_dump_json())
        return
    print(f"map service of fleet {status.fleet!r}: revision {status.revision}, "
          f"{status.zone_count} zones ({status.active_zone_count} active), "
          f"up {status.uptime_s:.1f} s")


def resync_diff(previous: MapState, state: MapState) -> dict[str, list[str]]:
    """The net change from ``previous`` to ``state`` (what a re-read snapshot brought)."""
    upserted = sorted(i for i, z in state.zones.items() if previous.zones.get(i) != z)
    removed = sorted(set(previous.zones) - set(state.zones))
    return {"upserted": upserted, "removed": removed,
            "activated": sorted(state.active_zone_ids - previous.active_zone_ids),
            "deactivated": sorted((previous.active_zone_ids - state.active_zone_ids)
                                  - set(removed))}


def print_update(state: MapState, change: MapChange | None, as_json: bool,
                 previous: MapState | None = None) -> None:
    """One line per applied change; a snapshot re-read (``change is None``) after the first
    one says so and lists the net difference, so that no change goes unreported."""
    if change is None:
        if previous is None or previous.revision < 0:
            if as_json:
                print(json.dumps({"kind": "resync", "revision": state.revision,
                                  "zone_count": len(state.zones)}), flush=True)
            else:
                print(f"snapshot: revision {state.revision}, {len(state.zones)} zones",
                      flush=True)
            return
        diff = resync_diff(previous, state)
        if as_json:
            print(json.dumps({"kind": "resync", "revision": state.revision,
                              "previous_revision": previous.revision,
                              "zone_count": len(state.zones), **diff}), flush=True)
            return
        parts = ([f"+{i}" for i in diff["upserted"]] + [f"-{i}" for i in diff["removed"]]
                 + [f"on:{i}" for i in diff["activated"]]
                 + [f"off:{i}" for i in diff["deactivated"]])
        print(f"resync: revision {state.revision} (after {previous.revision}; the changes in "
              f"between as one): {' '.join(parts) or '(no net change)'}", flush=True)
        return
    if as_json:
        print(change.model_dump_json(), flush=True)
        return
    parts = [f"+{z.id}" for z in change.upserted] + [f"-{i}" for i in change.removed]
    parts += [f"on:{i}" for i in change.activated] + [f"off:{i}" for i in change.deactivated]
    print(f"revision {change.revision} (after {change.previous_revision}) {change.cause}: "
          f"{' '.join(parts) or '(no net change)'}", flush=True)
