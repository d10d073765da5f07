"""The entry point of every vehicle agent, written once (``fleet.vehicle.entry``): the same
vehicle flags with the same meaning on the sim and the MAVSDK vehicle, and the UAV id checked
before the bus is tried. In process, nothing served: a bad UAV id exits 2 without a bus; its
valid twin gets past the check to the bus (here one that cannot open: exit 3)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from agents.mavsdk_vehicle import __main__ as mavsdk_entry
from fleet.contract.errors import ExitCode
from sim_agents.vehicle import __main__ as sim_entry

ENTRIES: dict[str, Callable[[Sequence[str] | None], int]] = {
    "sim_agents.vehicle": sim_entry.main, "agents.mavsdk_vehicle": mavsdk_entry.main}
VEHICLE_FLAGS = {"uav", "rate_hz", "map_lease_s", "track_file"}


def test_both_vehicles_take_the_vehicle_flags_with_one_meaning() -> None:
    argv = ["--uav", "u1", "--rate-hz", "20", "--map-lease-s", "2.5", "--track-file", "t.jsonl"]
    parsed = [vars(p.parse_args(argv)) for p in (sim_entry.build_parser(),
                                                 mavsdk_entry.build_parser())]
    for args in parsed:
        assert {k: args[k] for k in VEHICLE_FLAGS} == {
            "uav": "u1", "rate_hz": 20.0, "map_lease_s": 2.5, "track_file": Path("t.jsonl")}
    defaults = [vars(p.parse_args(["--uav", "u1"])) for p in (sim_entry.build_parser(),
                                                             mavsdk_entry.build_parser())]
    assert [{k: d[k] for k in VEHICLE_FLAGS} for d in defaults] == [
        {"uav": "u1", "rate_hz": 5.0, "map_lease_s": None, "track_file": None}] * 2


@pytest.mark.parametrize("prog", sorted(ENTRIES))
def test_a_bad_uav_id_exits_2_before_the_bus_and_a_good_one_reaches_the_bus(
        prog: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = str(tmp_path / "missing.json5")  # a bus that cannot open: exit 3 once tried
    code = ENTRIES[prog](["--uav", "a/b", "--zenoh-config", missing])
    out, err = capsys.readouterr()
    assert code == ExitCode.USAGE and out == ""
    assert err.startswith(f"{prog}: ") and len(err.splitlines()) == 1 and "Zenoh" not in err
    code = ENTRIES[prog](["--uav", "u1", "--zenoh-config", missing])  # the twin
    out, err = capsys.readouterr()
    assert code == ExitCode.UNREACHABLE and out == "" and "Zenoh" in err
