"""Wire zones (WGS84, ED-269 shape) → ``planner_core`` zones (local metres, an altitude band).

The one place where the bus's view of a zone becomes the planner's. Rules:

- Only **active** zones (validity window open, as the map service says) are obstacles, and every
  restriction but ``NO_RESTRICTION`` is treated as no-fly: the planner has no authorisations.
- Polygons (with holes) map vertex by vertex through the fleet's local frame; circles keep their
  centre, and their radius grows by the frame's scale error at that distance (< 31 ppm within
  50 km), so the planner's circle still contains the true one.
- Altitude limits become metres above ground: AGL values as they are, AMSL values minus the
  ground elevation ``ground_amsl_m`` (one number for the fleet's area: there is no terrain
  model; default 0). A plan made for ``altitude_m`` AGL avoids the zones whose band holds it.
"""

from __future__ import annotations

from collections.abc import Iterable

from shapely.geometry import Polygon

import planner_core
from fleet.contract import messages as wire
from fleet.contract.geodesy import LocalFrame
from fleet.contract.zone_geometry import LocalCircle, local_geometry
from planner_core.zones import DEFAULT_CHORD_ERROR_M

EARTH_RADIUS_M = 6_371_008.8


def _height_agl_m(limit: wire.AltitudeLimit, ground_amsl_m: float) -> float:
    value = limit.value_m
    return value if limit.reference is wire.AltitudeReference.AGL else value - ground_amsl_m


def planner_zone(zone: wire.Zone, frame: LocalFrame, ground_amsl_m: float = 0.0,
                 chord_error_m: float = DEFAULT_CHORD_ERROR_M
                 ) -> planner_core.Zone:
    """One wire zone as a planner zone (raises ``planner_core.InvalidZoneError`` if unusable)."""
    floor_m = _height_agl_m(zone.lower, ground_amsl_m)
    ceiling_m = _height_agl_m(zone.upper, ground_amsl_m)
    local = local_geometry(zone.geometry, frame)
    if isinstance(local, LocalCircle):
        cx, cy = local.center
        scale = 1.0 + (cx * cx) / (2 * EARTH_RADIUS_M**2)
        return planner_core.Zone.disc(zone.id, (cx, cy), local.radius_m * scale, chord_error_m,
                                      floor_m=floor_m, ceiling_m=ceiling_m)
    return planner_core.Zone(zone.id, Polygon(local.exterior, local.holes), floor_m, ceiling_m)

def planner_zones(zones: Iterable[wire.Zone], active_ids: Iterable[str], frame: LocalFrame,
                  ground_amsl_m: float = 0.0) -> tuple[planner_core.Zone, ...]:
    """The active, restrictive zones as planner zones, sorted by id (deterministic)."""
    active = set(active_ids)
    out = [planner_zone(z, frame, ground_amsl_m) for z in zones
           if z.id in active and z.restriction is not wire.Restriction.NO_RESTRICTION]
    return tuple(sorted(out, key=lambda z: z.id))
