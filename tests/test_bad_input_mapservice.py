"""Bad input to a running map service, on every path a zone takes (raw edit, ``fleet zones add
--polygon``, GeoJSON import), each with a valid twin that is accepted.

- zero-area (collinear) and sliver polygons are rejected (``invalid_geometry``), however the
  WGS84 round trip rounded their area; a thin but real strip is accepted;
- a self-intersection is reported in lon/lat; swapped lon/lat get a hint;
- a reused request id with other operations is a ``conflict`` (nothing applied), with the same
  operations it is a retry (the original reply);
- a ``too_large`` reply carries the request id; the byte limit holds 1,000 zones;
- each rejection is counted in the service's status with its reason.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from shapely.geometry import Point, Polygon, box

from fleet.contract.messages import (
    AddOp,
    EditRequest,
    OperatingArea,
    RejectionCode,
    Zone,
    to_json_bytes,
)
from fleet.contract.zone_geometry import MIN_WIDTH_M, thin_part
from fleet.services.map_client import MapClient
from fleet.services.zone_validation import DEFAULT_MAX_REQUEST_BYTES, check_zone
from tests.conftest import (
    AREA_RADIUS_M,
    FRAME,
    ORIGIN,
    MapServiceRunner,
    Processes,
    Router,
    fleet_argv,
)

FLEET = f"bad-map-{os.getpid()}"
AREA = OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M)


@pytest.fixture(scope="module")
def service(router: Router, session: zenoh.Session,
            tmp_path_factory: pytest.TempPathFactory) -> Iterator[MapClient]:
    client = MapClient(session, FLEET)
    tmp = tmp_path_factory.mktemp("bad-map")
    procs = Processes()
    try:
        MapServiceRunner(router, FLEET, tmp / "zones.db", procs, tmp).start(client)
        yield client
    finally:
        procs.kill_all()


def ring(*east_north: tuple[float, float]) -> list[list[float]]:
    points = [list(FRAME.to_wgs84(e, n)) for e, n in east_north]
    return [*points, points[0]]


def polygon_zone(zone_id: str, coordinates: list[list[float]]) -> Zone:
    return Zone.model_validate({"id": zone_id, "geometry": {"type": "Polygon",
                                                            "coordinates": [coordinates]}})


COLLINEAR = ring((0, 0), (100, 0), (200, 0))
DIAGONAL = ring((0, 0), (300, 300), (600, 600))
SLIVER = ring((0, 0), (1000, 0), (1000, 0.02), (0, 0.02))  # 2 cm wide
STRIP = ring((0, 0), (1000, 0), (1000, 1), (0, 1))  # 1 m wide: thin but real
# a 100 m square with a 1 km × 1 cm needle: its mean width (8 m) passes, its minimum fails
NEEDLE = ring((0, 0), (100, 0), (100, 50), (1100, 50), (1100, 50.01), (100, 50.01), (100, 100),
              (0, 100))
# the same square with a 1 km × 1 m corridor: thin but real
CORRIDOR = ring((0, 0), (100, 0), (100, 50), (1100, 50), (1100, 51), (100, 51), (100, 100),
                (0, 100))
BOWTIE = ring((0, 0), (100, 100), (100, 0), (0, 100))
SQUARE = ring((0, 0), (100, 0), (100, 100), (0, 100))
SWAPPED = [[lat, lon] for lon, lat in SQUARE]


def _rejected_and_unchanged(client: MapClient, zone: Zone, code: RejectionCode) -> str:
    before, status = client.snapshot(), client.status()
    reply = client.add(zone)
    assert not reply.accepted and reply.rejection is not None
    assert reply.rejection.code is code, reply.rejection.message
    assert client.snapshot() == before
    after = client.status()
    assert after.rejected_inputs == status.rejected_inputs + 1
    assert reply.rejection.message in after.last_rejection
    return reply.rejection.message


@pytest.mark.parametrize(("bad", "twin"), [(COLLINEAR, SQUARE), (DIAGONAL, STRIP),
                                           (SLIVER, STRIP), (NEEDLE, CORRIDOR)],
                         ids=["collinear", "diagonal-collinear", "2cm-sliver", "1cm-needle"])
def test_a_zero_area_or_sliver_polygon_is_rejected_by_raw_edit(
        service: MapClient, bad: list[list[float]], twin: list[list[float]],
        request: pytest.FixtureRequest) -> None:
    name = request.node.callspec.id
    message = _rejected_and_unchanged(service, polygon_zone(f"bad-{name}", bad),
                                      RejectionCode.INVALID_GEOMETRY)
    assert "sliver" in message or "zero area" in message
    assert service.add(polygon_zone(f"twin-{name}", twin)).accepted


def test_a_needle_is_refused_for_its_minimum_width_where_it_is() -> None:
    """Exactly (shapely): the needle's mean width passes, the minimum-width test finds the
    1 km part narrower than 0.1 m, and the reason says where it is (lon/lat); the 1 m
    corridor on the same square passes every test."""
    needle = Polygon([FRAME.to_local(*p) for p in NEEDLE])
    assert 2 * needle.area / needle.length > MIN_WIDTH_M  # the mean-width test lets it by
    found = thin_part(needle)
    assert found is not None
    length_m, (east, north) = found
    assert length_m == pytest.approx(1000.0, abs=1.0)
    assert box(100, 49.9, 1100, 50.1).contains(Point(east, north))
    assert thin_part(Polygon([FRAME.to_local(*p) for p in CORRIDOR])) is None
    rejection = check_zone(polygon_zone("needle", NEEDLE), AREA)
    assert rejection is not None and rejection.code is RejectionCode.INVALID_GEOMETRY
    lon, lat = FRAME.to_wgs84(east, north)
    assert "narrower than 0.1 m" in rejection.message
    assert f"at lon {lon:.7f}, lat {lat:.7f}" in rejection.message, rejection.message
    assert check_zone(polygon_zone("corridor", CORRIDOR), AREA) is None


def test_a_self_intersection_is_reported_in_lon_lat(service: MapClient) -> None:
    message = _rejected_and_unchanged(service, polygon_zone("bowtie", BOWTIE),
                                      RejectionCode.SELF_INTERSECTING)
    lon, lat = FRAME.to_wgs84(50.0, 50.0)  # where the bow tie crosses itself
    assert f"lon {lon:.7f}, lat {lat:.7f}" in message, message
    assert service.add(polygon_zone("bowtie-twin", SQUARE)).accepted


def test_swapped_lon_lat_get_a_hint(service: MapClient) -> None:
    message = _rejected_and_unchanged(service, polygon_zone("swapped", SWAPPED),
                                      RejectionCode.OUTSIDE_AREA)
    assert "[lon, lat]" in message and "hint" in message
    assert service.add(polygon_zone("unswapped", ring((2000, 0), (2100, 0), (2100, 90)))
                       ).accepted


def _zones_cli(router: Router, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "RUST_LOG": "error"}
    return subprocess.run(fleet_argv("zones", *args, "--connect", router.endpoint,
                                     "--fleet", FLEET), capture_output=True, text=True,
                          timeout=60, env=env, check=False)


def _flag(points: list[list[float]]) -> str:
    return " ".join(f"{lon!r},{lat!r}" for lon, lat in points[:-1])


def test_a_collinear_polygon_is_rejected_by_the_cli_flag(service: MapClient,
                                                         router: Router) -> None:
    before = service.snapshot()
    done = _zones_cli(router, "add", "--id", "flag-line", "--polygon", _flag(COLLINEAR))
    assert done.returncode == 1, done.stderr
    assert "invalid_geometry" in done.stderr and "Traceback" not in done.stderr
    assert service.snapshot() == before
    twin = _zones_cli(router, "add", "--id", "flag-square", "--polygon", _flag(SQUARE))
    assert twin.returncode == 0, twin.stderr


def _feature(zone_id: str, coordinates: list[list[float]]) -> dict[str, Any]:
    return {"type": "Feature", "id": zone_id, "properties": {"name": zone_id},
            "geometry": {"type": "Polygon", "coordinates": [coordinates]}}


def test_a_collinear_polygon_is_rejected_by_geojson_import(service: MapClient, router: Router,
                                                           tmp_path: Path) -> None:
    bad = tmp_path / "bad.geojson"
    bad.write_text(json.dumps({"type": "FeatureCollection", "features": [
        _feature("geo-ok", ring((3000, 0), (3100, 0), (3100, 100))),
        _feature("geo-line", DIAGONAL)]}))
    before = service.snapshot()
    done = _zones_cli(router, "import", str(bad))
    assert done.returncode == 1, done.stderr
    assert "invalid_geometry" in done.stderr and "Traceback" not in done.stderr
    assert service.snapshot() == before  # atomic: the good zone did not go in either
    good = tmp_path / "good.geojson"
    good.write_text(json.dumps({"type": "FeatureCollection", "features": [
        _feature("geo-ok", ring((3000, 0), (3100, 0), (3100, 100))),
        _feature("geo-strip", ring((3000, 500), (4000, 500), (4000, 501), (3000, 501)))]}))
    twin = _zones_cli(router, "import", str(good))
    assert twin.returncode == 0, twin.stderr
    assert {"geo-ok", "geo-strip"} <= {z.id for z in service.snapshot().zones}


def test_a_reused_request_id_with_other_operations_is_a_conflict(service: MapClient) -> None:
    first = polygon_zone("idem-a", ring((5000, 0), (5100, 0), (5100, 100)))
    other = polygon_zone("idem-b", ring((5000, 500), (5100, 500), (5100, 600)))
    accepted = service.edit([AddOp(zone=first)], request_id="reused-id")
    assert accepted.accepted
    before, status = service.snapshot(), service.status()
    conflict = service.edit([AddOp(zone=other)], request_id="reused-id")
    assert not conflict.accepted and conflict.rejection is not None
    assert conflict.rejection.code is RejectionCode.CONFLICT
    assert conflict.request_id == "reused-id"
    assert service.snapshot() == before
    assert service.status().rejected_inputs == status.rejected_inputs + 1
    # the valid twin: the same id with the same operations is a retry, answered as before
    retry = service.edit([AddOp(zone=first)], request_id="reused-id")
    assert retry.accepted and retry.revision == accepted.revision
    assert service.snapshot() == before


def test_a_too_large_reply_carries_the_request_id(service: MapClient) -> None:
    zone = polygon_zone("big", ring((6000, 0), (6100, 0), (6100, 100)))
    request = EditRequest(request_id="big-request", ops=[AddOp(zone=zone)])
    payload = to_json_bytes(request)
    padded = payload[:-1] + b" " * DEFAULT_MAX_REQUEST_BYTES + b"}"
    before = service.snapshot()
    reply = service.send_raw(padded)
    assert not reply.accepted and reply.rejection is not None
    assert reply.rejection.code is RejectionCode.TOO_LARGE
    assert reply.request_id == "big-request"
    assert service.snapshot() == before
    twin = service.send_raw(payload)
    assert twin.accepted and twin.request_id == "big-request"


def test_the_byte_limit_holds_the_documented_1000_zones() -> None:
    """1,000 zones of 64 full-precision vertices (the documented batch limit) fit one
    request, so ``fleet zones import`` of up to 1,000 zones is one atomic request."""
    zones = []
    for k in range(1000):
        east, north = (k % 40) * 400.0 + 0.123456789, (k // 40) * 400.0 + 0.987654321
        points = [(east + 150 * math.cos(2 * math.pi * i / 64 + 0.1),
                   north + 150 * math.sin(2 * math.pi * i / 64 + 0.1)) for i in range(64)]
        zones.append(polygon_zone(f"zone-{k:04d}-with-a-long-descriptive-id",
                                  ring(*points)))
    request = EditRequest(request_id="x" * 128, ops=[AddOp(zone=z) for z in zones])
    size = len(to_json_bytes(request))
    assert size <= DEFAULT_MAX_REQUEST_BYTES, size
