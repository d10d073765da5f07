"""The wire contract: an example JSON for every message type, strictness, keys."""

from __future__ import annotations

import json
import typing
from pathlib import Path

import pytest
from pydantic import ValidationError

from fleet.contract import keys
from fleet.contract.messages import (
    MESSAGE_TYPES,
    SCHEMA_VERSION,
    AltitudeLimit,
    AltitudeUnit,
    Zone,
    parse_message,
    to_json_bytes,
)

EXAMPLES = Path(__file__).parent / "contract_examples"


def _kind(model: type) -> str:
    annotation = model.model_fields["kind"].annotation  # type: ignore[attr-defined]
    (value,) = typing.get_args(annotation)
    return str(value)


@pytest.mark.parametrize("model", MESSAGE_TYPES, ids=_kind)
def test_every_message_type_has_a_valid_example(model: type) -> None:
    path = EXAMPLES / f"{_kind(model)}.json"
    assert path.exists(), f"add an example for {model.__name__} at {path}"
    message = parse_message(path.read_bytes())
    assert type(message) is model
    assert message.schema_version == SCHEMA_VERSION
    assert parse_message(to_json_bytes(message)) == message  # lossless round trip


def test_no_example_without_a_message_type() -> None:
    kinds = {_kind(model) for model in MESSAGE_TYPES}
    assert {path.stem for path in EXAMPLES.glob("*.json")} == kinds


@pytest.mark.parametrize("mutate", [
    lambda m: m.update(colour="red"),  # unknown top-level field
    lambda m: m["zones"][0].update(height_m=3),  # unknown nested field
    lambda m: m.update(kind="map_snapshots"),  # unknown kind
    lambda m: m.pop("kind"),
    lambda m: m["zones"][0]["geometry"].update(radius_m=float("nan")),
    lambda m: m["zones"][0]["geometry"].update(center=[11.0, float("inf")]),
    lambda m: m["zones"][0]["upper"].update(unit="furlong"),
    lambda m: m["zones"][0].update(id="has/slash"),
    lambda m: m["zones"][0]["geometry"].update(type="Ellipse"),
    lambda m: m.update(revision=-1),
])
def test_strictness(mutate: typing.Callable[[dict[str, typing.Any]], None]) -> None:
    message = json.loads((EXAMPLES / "map_snapshot.json").read_text())
    mutate(message)
    with pytest.raises(ValidationError):
        parse_message(json.dumps(message))


def test_zone_defaults_and_units() -> None:
    zone = Zone.model_validate(
        {"id": "z", "geometry": {"type": "Circle", "center": [11, 48], "radius_m": 5}}
    )
    assert zone.restriction == "PROHIBITED" and zone.revision == 0 and zone.validity is None
    assert AltitudeLimit(value=100, unit=AltitudeUnit.FT).value_m == pytest.approx(30.48)
    assert zone.lower.reference == "AGL" and zone.lower.value_m == 0.0


def test_keys_live_under_the_fleet_and_reject_unsafe_names() -> None:
    assert keys.map_edit("alpha") == "fleet/alpha/map/edit"
    assert keys.map_changes("beta") == "fleet/beta/map/changes"
    assert keys.map_service_alive("alpha") == "fleet/alpha/alive/map-service/0"
    assert keys.uav("alpha", "uav-1", "path") == "fleet/alpha/uav/uav-1/path"
    built = [keys.map_edit, keys.map_snapshot, keys.map_status, keys.map_changes]
    assert len({build("alpha") for build in built}) == len(built)
    assert all(build("a").startswith("fleet/a/") for build in built)
    for bad in ["", "a/b", "*", "**", "a$b", "a?b", "a#b", " a", "-a"]:
        with pytest.raises(keys.KeyNameError):
            keys.map_edit(bad)
