"""One sim vehicle entry (issue 11): the sim's own node is gone, so ``fleet up`` has no
``--sim-driver`` and ``python -m sim_agents.vehicle`` takes only ``--driver kinematic`` (its
default, still accepted for the scripts of session 8). Offline: the parsed flags and the
children's argv, nothing started (the entry itself runs in tests/test_sim_vehicle_e2e.py and
tests/test_vehicle_conformance.py)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from fleet.operator.commands.up_cmd import EXIT_OK, add_fleet_arguments, check_args
from fleet.operator.launch.launcher import FleetRun
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from sim_agents.vehicle.__main__ import build_parser


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_fleet_arguments(parser, default_scale=10.0, default_listen=None)  # no port checked
    return parser.parse_args(list(argv))


def sim_vehicle_argv(tmp_path: Path) -> list[str]:
    run = FleetRun(resolve_fleet_scenario("city"), tmp_path, fleet="demo")
    run._bus = lambda principal, *extra: ["--bus-flags-of", principal]  # type: ignore[method-assign]
    specs = run._agent_specs(run.uavs[0])
    return next(argv for name, argv, _restart in specs if name.startswith("vehicle-"))


def test_fleet_up_has_no_sim_driver_and_its_sim_vehicles_run_the_one_entry(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as refused:
        parse("--sim-driver", "kinematic")
    assert refused.value.code == 2
    assert "unrecognized arguments: --sim-driver" in capsys.readouterr().err
    assert check_args(parse())[0] == EXIT_OK  # the twin: without it, a valid run
    argv = sim_vehicle_argv(tmp_path)
    assert "sim_agents.vehicle" in argv and "--driver" not in argv
    assert "--state-file" in argv and "--start" in argv and "--track-file" in argv


def test_the_sim_vehicle_refuses_driver_node_and_takes_driver_kinematic(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(["--uav", "u1", "--driver", "node"])
    assert refused.value.code == 2
    assert "invalid choice: 'node'" in capsys.readouterr().err
    assert build_parser().parse_args(["--uav", "u1", "--driver", "kinematic"]).driver == \
        "kinematic"  # the twin, and the default
    assert build_parser().parse_args(["--uav", "u1"]).driver == "kinematic"
