"""The console without a browser: its model of the fleet (batching), edits from the page, the
replay of a run directory, and the web server's token and bad-input handling (a real aiohttp
server on a loopback port, a real WebSocket client)."""

from __future__ import annotations

import asyncio
import json
from datetime import UTC, datetime, timedelta
from pathlib import Path
from types import MappingProxyType
from typing import Any

import aiohttp
import pytest

from fleet.console.live import EditRefused, _file_name, edit_request
from fleet.console.replay import ReplaySource, RunDirError, load_run
from fleet.console.server import COOKIE, ConsoleServer, bind_socket
from fleet.console.state import ConsoleState, heading_deg
from fleet.contract import messages as wire
from fleet.services.map_client import MapState
from fleet.services.zone_store import ZoneStore
from tests.conftest import FRAME, ORIGIN, square_zone

T0 = datetime(2026, 1, 1, 12, 0, 0, tzinfo=UTC)


def telemetry(uav: str, seq: int, at: datetime, xy: tuple[float, float],
              state: wire.VehicleState = wire.VehicleState.EN_ROUTE) -> wire.Telemetry:
    return wire.Telemetry(fleet="f", uav_id=uav, seq=seq, time=at, position=FRAME.to_wgs84(*xy),
                          alt_m=40.0, velocity_m_s=(0.0, 10.0, 0.0), state=state)


def path(uav: str, rev: int, at: datetime, recomputed: list[int]) -> wire.Path:
    legs = [wire.PathLeg(from_target=None, to_target="T1", length_m=100.0,
                         waypoints=[FRAME.to_wgs84(0, 0), FRAME.to_wgs84(0, 100)]),
            wire.PathLeg(from_target="T1", to_target=None, length_m=100.0,
                         waypoints=[FRAME.to_wgs84(0, 100), FRAME.to_wgs84(0, 200)])]
    return wire.Path(fleet="f", uav_id=uav, mission_id="m", mission_revision=1,
                     path_revision=rev, map_revision=1, altitude_m=40.0, speed_m_s=10.0,
                     legs=legs, targets=[wire.MissionTarget(id="T1", position=FRAME.to_wgs84(
                         0, 100))], length_m=200.0, planned_at=at,
                     repair=wire.RepairInfo(full_plan=not recomputed, recomputed=recomputed,
                                            compute_ms=3.5))


def test_heading_is_the_compass_direction_of_the_velocity() -> None:
    assert heading_deg((0.0, 5.0, 0.0)) == 0.0
    assert heading_deg((5.0, 0.0, 1.0)) == 90.0
    assert heading_deg((0.0, -5.0, 0.0)) == 180.0
    assert heading_deg((0.0, 0.0, 3.0)) is None  # climbing in place: no heading


def test_updates_are_batched_and_only_what_changed() -> None:
    state = ConsoleState(clock=lambda: 100.0)
    assert state.take_update() is None
    for seq in range(5):
        state.on_telemetry(telemetry("u1", seq, T0 + timedelta(seconds=seq), (0, seq)))
    state.on_telemetry(telemetry("u2", 0, T0, (50, 0)))
    update = state.take_update()
    assert update is not None and sorted(update["uavs"]) == ["u1", "u2"]
    assert update["uavs"]["u1"]["telemetry"]["seq"] == 4  # one batch: the latest sample
    assert "zones" not in update
    assert state.take_update() is None  # nothing new since
    state.on_telemetry(telemetry("u1", 3, T0 + timedelta(seconds=3), (0, 3)))  # a late sample
    late = state.take_update()
    assert late is not None and late["uavs"]["u1"]["telemetry"]["seq"] == 4
    zone = square_zone("Z1")
    state.on_map(MapState(7, MappingProxyType({"Z1": zone}), frozenset({"Z1"})))
    zones = state.take_update()
    assert zones is not None and zones["zones"]["revision"] == 7
    assert wire.Zone.model_validate(zones["zones"]["zones"][0]) == zone
    assert zones["uavs"] == {}


def test_paths_count_repairs_and_unreachable_targets_raise_alerts() -> None:
    state = ConsoleState(clock=lambda: 100.0)
    state.on_path(path("u1", 1, T0, []))
    state.on_path(path("u1", 2, T0, [1]))
    state.on_path(path("u1", 1, T0, [0]))  # an older path revision: ignored
    full = state.full()
    u1 = full["uavs"]["u1"]
    assert u1["path"]["path_revision"] == 2 and u1["path"]["recomputed"] == [1]
    assert u1["repairs"] == 1 and u1["repair_ms"] == [3.5]
    assert u1["targets"] == {"T1": {"position": list(FRAME.to_wgs84(0, 100)), "done": False}}
    assert full["alerts"] == []
    bad = path("u2", 1, T0, []).model_copy(update={"unreachable": ["T9"]})
    state.on_path(bad)
    state.on_progress(wire.Progress(fleet="f", uav_id="u1", time=T0, mission_id="m",
                                    event="target_reached", target_id="T1"))
    full = state.full()
    assert [a["text"] for a in full["alerts"]] == ["u2: unreachable target(s) T9"]
    assert full["uavs"]["u1"]["targets"]["T1"]["done"] is True


def zone_map(revision: int, zones: list[wire.Zone], active: list[str]) -> MapState:
    return MapState(revision, MappingProxyType({z.id: z for z in zones}), frozenset(active))


def test_a_uav_inside_an_active_zone_in_its_band_raises_an_incursion_alert() -> None:
    state = ConsoleState(clock=lambda: 100.0)
    z1 = square_zone("Z1", upper={"value": 100.0})  # 200 m square about the origin, 0-100 m
    future = square_zone("F", 1000, 0, validity={"start": T0 + timedelta(seconds=30)})
    free = square_zone("OK", -1000, 0, restriction="NO_RESTRICTION")
    state.on_map(zone_map(3, [z1, future, free], ["Z1", "OK"]))
    inside = telemetry("u1", 0, T0, (10, 20))
    state.on_telemetry(inside)  # the area (the frame) is not known yet: nothing to test
    assert state.full()["alerts"] == []
    state.set_area(wire.OperatingArea(origin=ORIGIN, radius_m=5000.0))
    # the valid twins first: no alert outside, on the edge, above the band, in a zone that is
    # not yet active, or in a zone that restricts nothing
    quiet = [telemetry("u1", 1, T0 + timedelta(seconds=1), (150, 20)),
             telemetry("u1", 2, T0 + timedelta(seconds=2), (100, 20)),  # on the edge
             telemetry("u1", 3, T0 + timedelta(seconds=3), (10, 20)).model_copy(
                 update={"alt_m": 120.0}),
             telemetry("u1", 4, T0 + timedelta(seconds=4), (1000, 0)),  # F starts at +30 s
             telemetry("u1", 5, T0 + timedelta(seconds=5), (-1000, 0))]
    for sample in quiet:
        state.on_telemetry(sample)
        assert state.full()["uavs"]["u1"]["inside"] == []
    assert state.full()["alerts"] == []
    state.on_telemetry(telemetry("u1", 6, T0 + timedelta(seconds=6), (10, 20)))
    state.on_telemetry(telemetry("u1", 7, T0 + timedelta(seconds=7), (30, 20)))  # still inside
    full = state.full()
    assert full["uavs"]["u1"]["inside"] == ["Z1"]
    assert [(a["kind"], a["level"], a["text"]) for a in full["alerts"]] == [
        ("incursion", "error", "u1 inside active zone Z1 at 40 m")]  # once per entry
    # F opens at +30 s by its own window, before the service's active set says so
    state.on_telemetry(telemetry("u1", 8, T0 + timedelta(seconds=31), (1000, 0)))
    full = state.full()
    assert full["uavs"]["u1"]["inside"] == ["F"]
    assert full["alerts"][-1]["text"] == "u1 inside active zone F at 40 m"
    state.on_map(zone_map(4, [z1], ["Z1"]))  # F removed
    state.on_telemetry(telemetry("u1", 9, T0 + timedelta(seconds=32), (1000, 0)))
    assert state.full()["uavs"]["u1"]["inside"] == []
    assert len(state.full()["alerts"]) == 2


def test_an_expired_map_lease_is_its_own_alert_and_reaches_the_page() -> None:
    state = ConsoleState(clock=lambda: 100.0)
    fresh = telemetry("u1", 0, T0, (0, 0)).model_copy(update={"map_lease": "fresh"})
    state.on_telemetry(fresh)
    assert state.full()["alerts"] == []  # the valid twin: a fresh lease raises nothing
    reason = "map lease expired: no heartbeat for 3.0 s"
    expired = telemetry("u1", 1, T0 + timedelta(seconds=1), (0, 0),
                        wire.VehicleState.HOLDING).model_copy(
        update={"map_lease": "expired", "hold_reason": reason})
    state.on_telemetry(expired)
    state.on_telemetry(expired.model_copy(update={"seq": 2, "time": T0 + timedelta(seconds=2)}))
    update = state.take_update()
    assert update is not None
    shown = update["uavs"]["u1"]["telemetry"]
    assert (shown["map_lease"], shown["hold_reason"], shown["state"]) == (
        "expired", reason, "holding")
    assert [(a["kind"], a["level"], a["text"]) for a in update["alerts"]] == [
        ("holding", "warning", f"u1 is holding: {reason}"),
        ("lease", "error", "u1: map lease expired (it no longer knows the latest zones)")]
    state.on_telemetry(fresh.model_copy(update={"seq": 3, "time": T0 + timedelta(seconds=3)}))
    update = state.take_update()
    assert update is not None
    assert [(a["kind"], a["text"]) for a in update["alerts"]] == [
        ("lease", "u1: map lease fresh again")]
    assert update["uavs"]["u1"]["telemetry"]["map_lease"] == "fresh"


def test_edit_requests_from_the_page_carry_the_operator_and_bad_ones_are_refused() -> None:
    zone = square_zone("Z1").model_dump(mode="json")
    request = edit_request({"request_id": "p1", "ops": [{"op": "add", "zone": zone}]}, "alice")
    assert request.request_id == "console:alice:p1"
    assert request.ops == [wire.AddOp(zone=wire.Zone.model_validate(zone))]
    for bad in ({"ops": []}, {"ops": [{"op": "add", "zone": {**zone, "extra": 1}}]},
                {"ops": [{"op": "explode"}]}, {"ops": "remove everything"}, {}):
        with pytest.raises(EditRefused):
            edit_request(bad, "alice")


def test_a_file_name_from_the_page_is_a_plain_name_in_the_temporary_directory() -> None:
    assert _file_name("survey.json", "mission.json") == "survey.json"  # kept as it is
    assert _file_name("../../etc/passwd", "mission.json") == "passwd"
    assert _file_name("my survey (2).json", "mission.json") == "my_survey__2_.json"
    for unusable in ("..", ".", "", None, "/", ".hidden"):
        name = _file_name(unusable, "mission.json")
        assert name in ("mission.json", "hidden") and "/" not in name


def write_run(run_dir: Path) -> list[wire.Telemetry]:
    run_dir.mkdir()
    with ZoneStore(run_dir / "map.db", "f") as store:
        store.commit(wire.MapChange(fleet="f", revision=1, previous_revision=0, committed_at=T0,
                                    cause=wire.ChangeCause.EDIT, upserted=[square_zone("A")],
                                    activated=["A"]))
        store.commit(wire.MapChange(fleet="f", revision=2, previous_revision=1,
                                    committed_at=T0 + timedelta(seconds=10),
                                    cause=wire.ChangeCause.EDIT, upserted=[square_zone("B")],
                                    activated=["B"]))
    samples = [telemetry("u1", i, T0 + timedelta(seconds=i), (0, 10 * i)) for i in range(20)]
    lines = [json.dumps({"t": i, "msg": s.model_dump(mode="json")}) for i, s in
             enumerate(samples)]
    (run_dir / "telemetry.jsonl").write_text("\n".join(lines) + "\n{\"t\": 1, \"msg\": {tor")
    return samples


def test_replay_shows_the_run_as_it_was_at_any_moment(tmp_path: Path) -> None:
    samples = write_run(tmp_path / "run")
    source = ReplaySource(load_run(tmp_path / "run"))
    assert source.hello()["replay"] == {"start": T0.timestamp(),
                                        "end": (T0 + timedelta(seconds=19)).timestamp()}
    at = source.handle({"type": "seek", "t": (T0 + timedelta(seconds=5.5)).timestamp()})
    assert at is not None and at["type"] == "state"
    assert at["uavs"]["u1"]["telemetry"]["position"] == list(samples[5].position)
    assert [z["id"] for z in at["zones"]["zones"]] == ["A"]
    later = source.handle({"type": "seek", "t": (T0 + timedelta(seconds=12)).timestamp()})
    assert later is not None and [z["id"] for z in later["zones"]["zones"]] == ["A", "B"]
    assert later["uavs"]["u1"]["telemetry"]["position"] == list(samples[12].position)
    for bad in ({"type": "seek", "t": "noon"}, {"type": "seek"}, {"type": "edit"},
                {"type": "seek", "t": True}):
        answer = source.handle(bad)
        assert answer is not None and answer["type"] == "error"


def test_a_directory_that_is_not_a_run_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RunDirError, match=r"no map\.db"):
        load_run(tmp_path)
    (tmp_path / "map.db").write_text("not sqlite")
    with pytest.raises(RunDirError):
        load_run(tmp_path)


async def _talk_to_server(source: ReplaySource) -> dict[str, Any]:
    sock = bind_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    server = ConsoleServer(source, token="secret-token", flush_s=0.05)
    stop = asyncio.Event()
    serving = asyncio.create_task(server.serve(sock, stop))
    out: dict[str, Any] = {}
    try:
        base = f"http://127.0.0.1:{port}"
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:
            await asyncio.sleep(0.05)
            async with http.get(f"{base}/") as r:
                out["no_token"] = r.status
            async with http.get(f"{base}/ws") as r:
                out["ws_no_token"] = r.status
            async with http.get(f"{base}/?token=secret-token") as r:
                out["with_token"] = r.status
                out["cookie"] = r.cookies[COOKIE].value
            async with http.get(f"{base}/app/console.js") as r:  # the cookie now
                out["script"] = r.status
            async with http.get(f"{base}/app/secret.py") as r:
                out["other_file"] = r.status
            async with http.ws_connect(f"{base}/ws",
                                       headers={"Origin": "http://evil.example"}) as ws:
                pass
    except aiohttp.WSServerHandshakeError as error:
        out["cross_origin"] = error.status
    try:
        async with aiohttp.ClientSession() as http, \
                http.ws_connect(f"{base}/ws?token=secret-token") as ws:
            out["hello"] = json.loads((await ws.receive()).data)["type"]
            out["state"] = json.loads((await ws.receive()).data)["type"]
            await ws.send_str("{not json")
            out["garbage"] = json.loads((await ws.receive()).data)["type"]
            await ws.send_str("[1, 2]")
            out["not_object"] = json.loads((await ws.receive()).data)["type"]
            await ws.send_str(json.dumps({"type": "seek", "t": source.rec.end}))
            out["seek"] = json.loads((await ws.receive()).data)["type"]
    finally:
        stop.set()
        await serving
    return out


def test_server_needs_the_token_and_survives_bad_messages(tmp_path: Path) -> None:
    write_run(tmp_path / "run")
    out = asyncio.run(_talk_to_server(ReplaySource(load_run(tmp_path / "run"))))
    assert out["no_token"] == 403 and out["ws_no_token"] == 403
    assert out["with_token"] == 200 and out["cookie"] == "secret-token"
    assert out["script"] == 200 and out["other_file"] == 404
    assert out["cross_origin"] == 403
    assert out["hello"] == "hello" and out["state"] == "state"
    assert out["garbage"] == "error" and out["not_object"] == "error"
    assert out["seek"] == "state"  # the valid twin, on the same connection
