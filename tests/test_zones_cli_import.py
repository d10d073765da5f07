"""Reading zone files: GeoJSON FeatureCollections and ED-269 JSON (in-process, no bus)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from fleet.contract.messages import CircleGeometry, PolygonGeometry
from fleet.contract.zone_formats import ZoneFormatError, read_zone_file
from fleet.services.zone_validation import check_zone
from tests.conftest import AREA_RADIUS_M, ORIGIN

FILES = Path(__file__).parent / "zone_files"
AREA = {"origin": ORIGIN, "radius_m": AREA_RADIUS_M}


def test_geojson_polygons_points_and_multipolygons() -> None:
    result = read_zone_file((FILES / "sample.geojson").read_text())
    assert result.format == "geojson"
    zones = {zone.id: zone for zone in result.zones}
    assert list(zones) == ["gj-park", "gj-mast", "gj-twin-1", "gj-twin-2"]
    park = zones["gj-park"]
    assert isinstance(park.geometry, PolygonGeometry)
    assert park.upper.unit == "ft" and park.upper.value == 400
    assert park.validity is not None and park.validity.start is not None
    mast = zones["gj-mast"]
    assert isinstance(mast.geometry, CircleGeometry) and mast.geometry.radius_m == 150
    assert mast.upper.value_m == 120 and mast.upper.reference == "AGL"
    assert zones["gj-twin-2"].restriction == "REQ_AUTHORISATION"


def test_ed269_volumes_limits_and_applicability() -> None:
    result = read_zone_file((FILES / "sample_ed269.json").read_text())
    assert result.format == "ed269"
    zones = {zone.id: zone for zone in result.zones}
    assert list(zones) == ["ED-PRISON", "ED-AIRSHOW-1", "ED-AIRSHOW-2"]
    assert zones["ED-PRISON"].validity is None  # permanent
    low = zones["ED-AIRSHOW-1"]
    assert (low.lower.value, low.lower.reference) == (0.0, "AGL")
    assert (low.upper.value, low.upper.unit, low.upper.reference) == (2000, "ft", "AMSL")
    assert isinstance(low.geometry, CircleGeometry)
    assert low.geometry.radius_m == pytest.approx(800 * 0.3048)
    assert low.validity is not None and low.validity.end is not None
    assert low.validity.schedule is not None  # the weekly schedule is kept, not dropped
    assert [d.value for d in low.validity.schedule[0].days] == ["SAT"]
    assert not any("schedule" in warning for warning in result.warnings)
    prison = zones["ED-PRISON"].info
    assert prison is not None and prison.message == "No flights"
    assert prison.reason == ["SENSITIVE"] and prison.authority[0].email == "a@example.org"


@pytest.mark.parametrize("path", sorted(FILES.glob("sample*")), ids=lambda p: p.name)
def test_sample_files_pass_the_service_checks(path: Path) -> None:
    from fleet.contract.messages import OperatingArea

    area = OperatingArea.model_validate(AREA)
    for zone in read_zone_file(path.read_text()).zones:
        assert check_zone(zone, area) is None, zone.id


@pytest.mark.parametrize(("text", "needle"), [
    ("not json", "not JSON"),
    ("[]", "JSON object"),
    ('{"type": "Feature"}', "neither"),
    ('{"type": "FeatureCollection", "features": [{"geometry": {"type": "Point", '
     '"coordinates": [11, 48]}, "properties": {"id": "p"}}]}', "radius_m"),
    ('{"type": "FeatureCollection", "features": [{"geometry": {"type": "LineString", '
     '"coordinates": [[11, 48], [11.1, 48]]}, "id": "l"}]}', "LineString"),
    ('{"type": "FeatureCollection", "features": [{"geometry": {"type": "Polygon", '
     '"coordinates": [[[11, 48], [11.1, 48], [11, 48.1], [11, 48]]]}}]}', "no id"),
    (json.dumps({"features": [{"identifier": "X", "geometry": [{"uomDimensions": "NM",
                                                               "horizontalProjection": {
        "type": "Circle", "center": [11, 48], "radius": 5}}]}]}), "uomDimensions"),
])
def test_bad_files_say_why(text: str, needle: str) -> None:
    with pytest.raises(ZoneFormatError, match=needle):
        read_zone_file(text)
