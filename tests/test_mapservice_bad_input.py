"""Bad input over the real bus: each malformed request is rejected with its reason, the zone
set is unchanged, and the service keeps answering."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from fleet.contract.messages import RejectionCode
from fleet.services.map_client import MapClient
from fleet.services.zone_validation import DEFAULT_MAX_REQUEST_BYTES
from tests.conftest import (
    FRAME,
    MapServiceRunner,
    Processes,
    Router,
    circle_zone,
    square_zone,
)

OK_ZONE = json.loads(circle_zone("fresh").model_dump_json())


def _request(*ops: dict[str, Any]) -> bytes:
    return json.dumps({"kind": "edit_request", "schema_version": 1, "ops": list(ops)}).encode()


def _add(**zone_fields: Any) -> bytes:
    return _request({"op": "add", "zone": {**OK_ZONE, **zone_fields}})


def _ring(*east_north: tuple[float, float]) -> list[list[float]]:
    ring = [list(FRAME.to_wgs84(e, n)) for e, n in east_north]
    return [*ring, ring[0]]


BOWTIE = {"type": "Polygon", "coordinates": [_ring((0, 0), (100, 100), (100, 0), (0, 100))]}
SQUARE = json.loads(square_zone("sq").model_dump_json())["geometry"]
FAR = FRAME.to_wgs84(0.0, 60_000.0)
CASES: list[tuple[str, bytes, RejectionCode]] = [
    ("garbage bytes", b"\xff\xfe\x00garbage\x80", RejectionCode.MALFORMED),
    ("empty payload", b"", RejectionCode.MALFORMED),
    ("json but not an object", b"[1, 2, 3]", RejectionCode.MALFORMED),
    ("truncated json", _add()[:-7], RejectionCode.MALFORMED),
    ("wrong kind", b'{"kind": "map_snapshot", "schema_version": 1}', RejectionCode.WRONG_KIND),
    ("unknown kind", b'{"kind": "drop_tables"}', RejectionCode.WRONG_KIND),
    ("future schema", _add().replace(b'"schema_version": 1', b'"schema_version": 9'),
     RejectionCode.UNSUPPORTED_SCHEMA),
    ("unknown field", _add(colour="red"), RejectionCode.MALFORMED),
    ("no ops", _request(), RejectionCode.MALFORMED),
    ("unknown op", _request({"op": "upsert", "zone": OK_ZONE}), RejectionCode.MALFORMED),
    ("NaN coordinate", _add(geometry={"type": "Circle", "center": [float("nan"), 48.0],
                                      "radius_m": 10}), RejectionCode.NON_FINITE),
    ("infinite radius", _add(geometry={"type": "Circle", "center": [11.0, 48.0],
                                       "radius_m": float("inf")}), RejectionCode.NON_FINITE),
    ("zero radius", _add(geometry={"type": "Circle", "center": [11.0, 48.0], "radius_m": 0}),
     RejectionCode.BAD_RADIUS),
    ("negative radius", _add(geometry={"type": "Circle", "center": [11.0, 48.0],
                                       "radius_m": -5}), RejectionCode.BAD_RADIUS),
    ("self-intersecting polygon", _add(geometry=BOWTIE), RejectionCode.SELF_INTERSECTING),
    ("unclosed ring", _add(geometry={"type": "Polygon",
                                     "coordinates": [SQUARE["coordinates"][0][:-1]]}),
     RejectionCode.INVALID_GEOMETRY),
    ("two-point ring", _add(geometry={"type": "Polygon", "coordinates": [
        [[11.0, 48.0], [11.001, 48.0], [11.0, 48.0]]]}), RejectionCode.INVALID_GEOMETRY),
    ("lat out of range", _add(geometry={"type": "Circle", "center": [11.0, 91.0],
                                        "radius_m": 10}), RejectionCode.INVALID_GEOMETRY),
    ("floor above ceiling", _add(lower={"value": 200}, upper={"value": 100}),
     RejectionCode.FLOOR_ABOVE_CEILING),
    ("floor above ceiling in feet", _add(lower={"value": 100, "unit": "m"},
                                         upper={"value": 300, "unit": "ft"}),
     RejectionCode.FLOOR_ABOVE_CEILING),
    ("validity ends before it starts", _add(validity={"start": "2026-01-02T00:00:00Z",
                                                      "end": "2026-01-01T00:00:00Z"}),
     RejectionCode.BAD_VALIDITY),
    ("naive datetime", _add(validity={"start": "2026-01-02T00:00:00"}), RejectionCode.MALFORMED),
    ("outside the area", _add(geometry={"type": "Circle", "center": list(FAR), "radius_m": 50}),
     RejectionCode.OUTSIDE_AREA),
    ("lon/lat swapped", _add(geometry={"type": "Circle", "center": [48.0, 11.0],
                                       "radius_m": 50}), RejectionCode.OUTSIDE_AREA),
    ("remove unknown id", _request({"op": "remove", "zone_id": "ghost"}),
     RejectionCode.UNKNOWN_ID),
    ("duplicate id on add", _add(id="existing"), RejectionCode.DUPLICATE_ID),
    ("same id twice in a batch", _request({"op": "add", "zone": OK_ZONE},
                                          {"op": "add", "zone": OK_ZONE}),
     RejectionCode.DUPLICATE_ID),
    ("bad id", _add(id="a/b*"), RejectionCode.MALFORMED),
    ("payload over the limit", _add(name="x" * 100) + b" " * DEFAULT_MAX_REQUEST_BYTES,
     RejectionCode.TOO_LARGE),
]


@pytest.fixture(scope="module")
def seeded(router: Router, session: zenoh.Session,
           tmp_path_factory: pytest.TempPathFactory) -> Iterator[MapClient]:
    """One map service for the whole table: it must survive every case in turn."""
    fleet = f"bad-input-{os.getpid()}"
    client = MapClient(session, fleet)
    tmp = tmp_path_factory.mktemp("bad-input")
    procs = Processes()
    try:
        MapServiceRunner(router, fleet, tmp / "zones.db", procs, tmp).start(client)
        assert client.add(circle_zone("existing", 500.0)).accepted
        yield client
    finally:
        procs.kill_all()


@pytest.mark.parametrize(("payload", "code"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_rejected_with_reason_and_nothing_changes(
    seeded: MapClient, payload: bytes, code: RejectionCode
) -> None:
    before = seeded.snapshot()
    counted = seeded.status().rejected_inputs
    reply = seeded.send_raw(payload)
    assert not reply.accepted
    assert reply.rejection is not None
    assert reply.rejection.code is code, reply.rejection.message
    assert reply.rejection.message
    assert reply.revision == before.revision
    assert seeded.snapshot() == before
    status = seeded.status()  # counted once, with its reason
    assert status.rejected_inputs == counted + 1
    assert reply.rejection.message[:200] in status.last_rejection, status.last_rejection
    # still answering, still editing: a valid edit right after the bad one is accepted
    probe = f"probe-{before.revision}"
    assert seeded.add(circle_zone(probe, 900.0)).accepted
    assert seeded.remove(probe).accepted
