"""ED-269 complete: metadata kept, weekly schedules enforced by the map service, a round trip
through our exporter, and both our input and our output accepted by InterUSS's independent
ED-269 models (``uas_standards.eurocae_ed269``)."""

from __future__ import annotations

import json
import subprocess
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from uas_standards.eurocae_ed269 import ED269Schema

from fleet.contract import messages as wire
from fleet.contract.zone_formats import (
    ZoneFormatError,
    ed269_document,
    read_ed269,
    read_zone_file,
)
from fleet.services.map_client import MapClient
from tests.conftest import FRAME, MapServiceRunner, Router, fleet_argv, wait_until

FILES = Path(__file__).parent / "zone_files"


def independent_parse(document: dict[str, object]) -> ED269Schema:
    """Parse with InterUSS's ED-269 models. Their ``extendedProperties: Any`` cannot be
    instantiated by implicitdict (a limitation of that reader, uas_standards 4.4), so that one
    free-form field is left out of what it checks; everything else must parse."""
    doc = json.loads(json.dumps(document))
    for feature in doc.get("features", []):
        feature.pop("extendedProperties", None)
    return ED269Schema.from_dict(doc)


def test_sample_input_is_valid_ed269_for_an_independent_reader() -> None:
    independent_parse(json.loads((FILES / "sample_ed269.json").read_text()))


def test_round_trip_keeps_every_field_and_is_valid_ed269() -> None:
    first = read_zone_file((FILES / "sample_ed269.json").read_text()).zones
    exported = ed269_document(first, "round trip")
    independent_parse(exported)  # independent reader accepts it
    again = read_ed269(exported).zones
    assert again == first


def test_schedule_semantics_overnight_and_offsets() -> None:
    window = wire.ValidityWindow.model_validate({"schedule": [
        {"days": ["FRI"], "start_time": "22:00:00+02:00", "end_time": "06:00:00+02:00"}]})
    fri_23 = datetime(2026, 12, 18, 21, 0, tzinfo=UTC)  # Friday 23:00 +02
    sat_05 = datetime(2026, 12, 19, 3, 0, tzinfo=UTC)  # Saturday 05:00 +02: still Friday's
    sat_23 = datetime(2026, 12, 19, 21, 0, tzinfo=UTC)  # Saturday 23:00 +02: not scheduled
    assert window.is_active(fri_23) and window.is_active(sat_05)
    assert not window.is_active(sat_23)
    assert window.next_transition_after(fri_23) == datetime(2026, 12, 19, 4, 0, tzinfo=UTC)
    bounded = window.model_copy(update={"end": datetime(2026, 12, 19, 0, 0, tzinfo=UTC)})
    assert not bounded.is_active(sat_05)  # outside start/end, whatever the schedule
    assert bounded.next_transition_after(fri_23) == datetime(2026, 12, 19, 0, 0, tzinfo=UTC)


def scheduled_zone(zone_id: str, east_m: float, start: datetime,
                   end: datetime) -> dict[str, object]:
    lon, lat = FRAME.to_wgs84(east_m, 0.0)
    return {
        "identifier": zone_id, "country": "DEU", "name": zone_id, "type": "COMMON",
        "restriction": "PROHIBITED", "reason": ["EMERGENCY"], "message": "closed on schedule",
        "zoneAuthority": [{"name": "Ops", "email": "ops@example.org"}],
        "applicability": [{"permanent": "YES", "schedule": [
            {"day": ["ANY"], "startTime": start.strftime("%H:%M:%S.00Z"),
             "endTime": end.strftime("%H:%M:%S.00Z")}]}],
        "geometry": [{"uomDimensions": "M", "lowerLimit": 0, "lowerVerticalReference": "AGL",
                      "upperLimit": 120, "upperVerticalReference": "AGL",
                      "horizontalProjection": {"type": "Circle", "center": [lon, lat],
                                               "radius": 50}}]}


def test_map_service_enforces_a_weekly_schedule(router: Router, fleet_name: str,
                                                map_service: MapServiceRunner,
                                                map_client: MapClient, tmp_path: Path) -> None:
    now = datetime.now(UTC).replace(microsecond=0)
    # daily periods by time of day: one open until 25 s from now, one 3 h ahead (a period whose
    # end is not after its start runs past midnight, so this holds at any time of day)
    closing = scheduled_zone("closing", 0, now - timedelta(minutes=1), now + timedelta(seconds=25))
    later = scheduled_zone("later", 500, now + timedelta(hours=3),
                           now + timedelta(hours=3, minutes=30))
    doc = {"title": "scheduled", "features": [closing, later]}
    independent_parse(doc)
    path = tmp_path / "scheduled.ed269.json"
    path.write_text(json.dumps(doc))
    done = subprocess.run(fleet_argv("zones", "import", str(path), *router.bus_flags(fleet_name)),
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    snap = map_client.snapshot()
    assert set(snap.active_zone_ids) == {"closing"}  # "later" is outside its daily period
    kept = {z.id: z for z in snap.zones}["closing"].info
    assert kept is not None and kept.message == "closed on schedule"
    listed = subprocess.run(fleet_argv("zones", "list", *router.bus_flags(fleet_name)),
                            capture_output=True, text=True, timeout=60)
    assert listed.returncode == 0, listed.stderr
    assert "from file scheduled.ed269.json (ed269)" in listed.stdout  # the zone's source
    assert "valid ANY " in listed.stdout and "message: closed on schedule" in listed.stdout
    wait_until(lambda: "closing" not in map_client.snapshot().active_zone_ids, 60,
               "the daily period to close")
    assert time.time() >= (now + timedelta(seconds=24)).timestamp()  # not before its end
    out = tmp_path / "back.ed269.json"
    exported = subprocess.run(fleet_argv("zones", "export", str(out),
                                         *router.bus_flags(fleet_name)),
                              capture_output=True, text=True, timeout=60)
    assert exported.returncode == 0, exported.stderr
    back = json.loads(out.read_text())
    independent_parse(back)
    assert sorted(f["identifier"] for f in back["features"]) == ["closing", "later"]


def test_sfc_is_read_leniently_as_ground_level() -> None:
    """Some publishers write ``SFC`` (surface), which ED-269's enumeration lacks: read as 0 AGL."""
    doc = json.loads((FILES / "sample_ed269.json").read_text())
    volume = doc["features"][1]["geometry"][0]
    volume["lowerVerticalReference"], volume["lowerLimit"] = "SFC", 35
    with pytest.raises(ValueError, match="SFC"):
        independent_parse(doc)  # the strict reader refuses it...
    zone = read_ed269(doc).zones[1]  # ...we take it as the surface
    assert (zone.lower.value, zone.lower.reference) == (0.0, wire.AltitudeReference.AGL)


def _window(period: dict[str, object]) -> list[dict[str, object]]:
    return [{"permanent": "NO", "startDateTime": "2026-01-01T00:00:00Z",
             "endDateTime": "2027-01-01T00:00:00Z", "schedule": [period]}]


GOOD_PERIOD = {"day": ["MON"], "startTime": "08:00:00.00Z", "endTime": "10:00:00.00Z"}

#: (what, how the first feature is broken, the ED-269 field path the error must name)
ED269_DEFECTS = [
    ("day", lambda f: f.__setitem__("applicability", _window(
        {**GOOD_PERIOD, "day": ["MON", "MONDAY"]})), "applicability[0].schedule[0].day[1]"),
    ("startTime", lambda f: f.__setitem__("applicability", _window(
        {**GOOD_PERIOD, "startTime": "25:00:00.00Z"})), "applicability[0].schedule[0].startTime"),
    ("endTime", lambda f: f.__setitem__("applicability", _window(
        {**GOOD_PERIOD, "endTime": "late"})), "applicability[0].schedule[0].endTime"),
    ("schedule", lambda f: f["applicability"][0].__setitem__("schedule", {"day": ["MON"]}),
     "applicability[0].schedule"),
    ("startDateTime", lambda f: f.__setitem__("applicability", [
        {"permanent": "NO", "startDateTime": "yesterday"}]), "applicability[0].startDateTime"),
    ("purpose", lambda f: f["zoneAuthority"][0].__setitem__("purpose", "ASK"),
     "zoneAuthority[0].purpose"),
    ("message", lambda f: f.__setitem__("message", "m" * 2000), "message"),
    ("country", lambda f: f.__setitem__("country", "GERMANY"), "country"),
    ("restriction", lambda f: f.__setitem__("restriction", "FORBIDDEN"), "restriction"),
    ("restrictionConditions", lambda f: f.__setitem__("restrictionConditions", [5]),
     "restrictionConditions[0]"),
    ("vertex", lambda f: f["geometry"][0]["horizontalProjection"]["coordinates"][0]
     .__setitem__(1, [11.02, "north"]), "geometry[0].horizontalProjection.coordinates[0][1][1]"),
    ("upperLimit", lambda f: f["geometry"][0].__setitem__("upperLimit", "high"),
     "geometry[0].upperLimit"),
    ("upperVerticalReference", lambda f: f["geometry"][0].__setitem__(
        "upperVerticalReference", "WGS84"), "geometry[0].upperVerticalReference"),
    ("volume", lambda f: f.__setitem__("geometry", [5]), "geometry[0]"),
]


@pytest.mark.parametrize(("mutate", "field"), [(m, p) for _, m, p in ED269_DEFECTS],
                         ids=[what for what, _, _ in ED269_DEFECTS])
def test_ed269_defects_name_the_ed269_field(mutate: object, field: str) -> None:
    doc = json.loads((FILES / "sample_ed269.json").read_text())
    mutate(doc["features"][0])  # type: ignore[operator]
    with pytest.raises(ZoneFormatError) as caught:
        read_zone_file(json.dumps(doc))
    assert str(caught.value).startswith(f"features[0].{field}: "), str(caught.value)


def test_the_valid_twins_of_the_ed269_defects_read() -> None:
    """The same places, with valid values: a weekly period, an authority's purpose, a message
    and a country; the file reads and keeps them."""
    doc = json.loads((FILES / "sample_ed269.json").read_text())
    first = doc["features"][0]
    first["applicability"] = _window(GOOD_PERIOD)
    first["zoneAuthority"][0]["purpose"] = "AUTHORIZATION"
    first["message"], first["country"] = "m" * 1000, "FRA"
    independent_parse(doc)
    zone = read_zone_file(json.dumps(doc)).zones[0]
    assert zone.validity is not None and zone.validity.schedule is not None
    assert [d.value for d in zone.validity.schedule[0].days] == ["MON"]
    assert zone.info is not None and zone.info.country == "FRA"
    assert zone.info.authority[0].purpose is not None
    assert zone.info.message == "m" * 1000
