"""The vehicle shell's pure parts (``fleet.vehicle.shell``): the input guards every driver
applies (each refusal with its valid twin), the telemetry and progress builders, the track log.
The bus declarations are exercised by every vehicle end-to-end test."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from fleet.contract import keys
from fleet.contract import messages as wire
from fleet.contract.operating_area import AreaCheck
from fleet.contract.rejections import Rejections
from fleet.vehicle.shell import PathGate, TrackLog, progress_bytes, telemetry_message
from tests.conftest import AREA_RADIUS_M, ORIGIN
from tests.test_mavsdk_plan import path_through

log = logging.getLogger("tests.vehicle_shell")
FLEET, UAV = "f", "u"
OWN = keys.uav(FLEET, UAV, "path")


def gate() -> tuple[PathGate, list[tuple[str, str]], list[str]]:
    rejected: list[tuple[str, str]] = []
    refused: list[str] = []
    g = PathGate(FLEET, UAV, Rejections(log), log,
                 on_reject=lambda what, why: rejected.append((what, why)),
                 on_refuse=lambda path, why: refused.append(why))
    g.area = AreaCheck(wire.OperatingArea(origin=ORIGIN, radius_m=AREA_RADIUS_M))
    return g, rejected, refused


def assigned(mission_id: str = "m") -> bytes:
    ll = path_through([(0.0, 0.0), (100.0, 0.0)], {}).legs[0].waypoints
    return wire.to_json_bytes(wire.Mission(fleet=FLEET, uav_id=UAV, mission_id=mission_id,
                                           start=ll[0], final=ll[-1], targets=[],
                                           issued_at=wire.utc_now()))


def test_a_path_that_does_not_parse_or_is_not_ours_is_rejected() -> None:
    g, rejected, _ = gate()
    assert g.parse(OWN, b"{not json") is None
    other = path_through([(0.0, 0.0), (100.0, 0.0)], {}).model_copy(update={"uav_id": "x"})
    assert g.parse(OWN, wire.to_json_bytes(other)) is None
    far = path_through([(0.0, 0.0), (10.0 * AREA_RADIUS_M, 0.0)], {})
    assert g.parse(OWN, wire.to_json_bytes(far)) is None
    assert [what for what, _ in rejected] == ["path", "path", "path"]
    assert g.rejections.count == 3
    # the valid twin: our path, in the area, parses
    good = path_through([(0.0, 0.0), (100.0, 0.0)], {})
    assert g.parse(OWN, wire.to_json_bytes(good)) == good
    assert g.rejections.count == 3


def test_a_path_waits_for_its_mission_then_is_flown() -> None:
    g, _, refused = gate()
    path = path_through([(0.0, 0.0), (100.0, 0.0)], {})
    refusal = g.judge(path, OWN, 0, 0, None, received=1.5)
    assert refusal is not None and not refusal.silent and refused
    retry = g.on_mission(assigned("m"))
    assert retry is not None and retry[1] == path and retry[2] == 1.5
    assert g.judge(path, OWN, 0, 0, None) is None  # the twin: now it is flown
    assert g.on_mission(assigned("m")) is None  # the same mission again: nothing to retry


def test_duplicates_other_keys_and_complete_missions_are_not_flown() -> None:
    g, _, _ = gate()
    g.on_mission(assigned("m"))
    path = path_through([(0.0, 0.0), (100.0, 0.0)], {})  # path_revision 1
    dup = g.judge(path, OWN, 1, 1, None)
    assert dup is not None and dup.silent
    wrong_key = g.judge(path, keys.uav(FLEET, "v", "path"), 0, 0, None)
    assert wrong_key is not None and not wrong_key.silent
    done = g.judge(path, OWN, 0, 0, "m")
    assert done is not None and "complete" in done.reason
    assert g.judge(path, OWN, 0, 0, "other") is None  # the valid twin


def test_telemetry_sends_the_hold_reason_only_while_holding() -> None:
    def sample(state: wire.VehicleState) -> wire.Telemetry:
        return telemetry_message(
            fleet=FLEET, uav_id=UAV, seq=1, position=ORIGIN, alt_m=30.0,
            velocity_m_s=(1.0, 0.0, 0.0), state=state, mission_id="m", path_revision=1,
            leg_index=0, next_target=None, targets_done=["T1"], rejections=Rejections(log),
            hold_reason="x" * 600, lease_fresh=False, waiting_for_separation=False)
    held = sample(wire.VehicleState.HOLDING)
    assert held.hold_reason == "x" * 512 and held.map_lease == "expired"
    assert sample(wire.VehicleState.EN_ROUTE).hold_reason == ""
    event = json.loads(progress_bytes(fleet=FLEET, uav_id=UAV, mission_id="m",
                                      event="holding", target_id=None, path_revision=1,
                                      detail="y" * 600))
    assert event["event"] == "holding" and len(event["detail"]) == 512


def test_track_log_lines_and_its_off_switch(tmp_path: Path) -> None:
    path = tmp_path / "track.jsonl"
    with TrackLog(path) as track:
        assert track.enabled
        track.point((1.0, 2.0), 30.0, 5.123456, "en-route")
    assert [json.loads(line) for line in path.read_text().splitlines()] == [
        {"t": 5.1235, "xy": [1.0, 2.0], "alt_m": 30.0, "state": "en-route"}]
    with TrackLog(None) as off:  # the twin: no file, every call a no-op
        assert not off.enabled
        off.point((1.0, 2.0), 30.0, 5.0, "en-route")
        off.flush()
    assert off.points == 0
