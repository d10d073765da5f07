"""``fleet up --sim-driver {node,kinematic}``: which entry the sim vehicles run (issue 11): the
sim's own node (the default) or the shared vehicle agent flying the sim's kinematics
(``python -m sim_agents.vehicle --driver kinematic``). Offline: the parsed flags and the
children's argv, nothing started (the kinematic entry itself runs in
tests/test_vehicle_conformance.py)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from fleet.operator.commands.up_cmd import EXIT_OK, EXIT_USAGE, add_fleet_arguments, check_args
from fleet.operator.launch.launcher import FleetRun
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_fleet_arguments(parser, default_scale=10.0, default_listen=None)  # no port checked
    return parser.parse_args(list(argv))


def vehicle_argv(tmp_path: Path, vehicle_args: tuple[str, ...]) -> list[str]:
    run = FleetRun(resolve_fleet_scenario("city"), tmp_path, fleet="demo",
                   vehicle_args=vehicle_args)
    run._bus = lambda principal, *extra: ["--bus-flags-of", principal]  # type: ignore[method-assign]
    specs = run._agent_specs(run.uavs[0])
    return next(argv for name, argv, _restart in specs if name.startswith("vehicle-"))


def test_the_default_is_the_node_and_kinematic_is_passed_to_the_vehicles(
        tmp_path: Path) -> None:
    assert parse().sim_driver == "node"
    assert "--driver" not in vehicle_argv(tmp_path, ())
    args = parse("--sim-driver", "kinematic")
    assert check_args(args)[0] == EXIT_OK
    argv = vehicle_argv(tmp_path, ("--driver", "kinematic"))
    assert argv[argv.index("--driver") + 1] == "kinematic"
    assert "--state-file" in argv and "--start" in argv  # what the node gets, it gets too


def test_sim_driver_with_mavsdk_vehicles_is_refused_with_its_twin(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert check_args(parse("--vehicle", "mavsdk", "--sim-driver", "kinematic"))[0] == \
        EXIT_USAGE
    assert "--sim-driver is for --vehicle sim" in capsys.readouterr().err
    assert check_args(parse("--vehicle", "mavsdk"))[0] == EXIT_OK  # the twin
