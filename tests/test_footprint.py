"""Import footprint of the per-UAV agents: each imports only what it uses.

There is one planner and one vehicle process per UAV, so a library they load but never use is
paid a hundred times over. Checked in a fresh interpreter per role (what the launcher starts)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import REPO

#: Never needed by a per-UAV agent process (plots, console tables, the VRP solver, MAVSDK).
NEVER = ("matplotlib", "rich", "ortools", "mavsdk")
#: What a sim vehicle process imports: its entry and what ``serve`` imports (the one vehicle
#: agent, the kinematic driver, the fault switches; lazily, so the entry alone shows nothing)
SIM_VEHICLE = ("import sim_agents.vehicle.__main__\nimport fleet.vehicle.agent\n"
               "import sim_agents.vehicle.driver\nimport fleet.vehicle.fault_injection")
AGENTS = {"sim_agents.vehicle": SIM_VEHICLE, "agents.planner": "import agents.planner.__main__"}


def loaded(code: str) -> set[str]:
    """Top-level packages in ``sys.modules`` after running ``code`` in a fresh interpreter."""
    script = (f"{code}\nimport json, sys\n"
              "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True,
                         check=True, timeout=120).stdout
    return set(json.loads(out.decode().strip().splitlines()[-1]))


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_an_agent_loads_no_plotting_console_solver_or_autopilot_library(agent: str) -> None:
    got = loaded(AGENTS[agent])
    assert not got & set(NEVER), got & set(NEVER)
    assert {"zenoh", "pydantic"} <= got  # the twin: the check sees what it does load


def test_a_sim_vehicle_does_not_load_the_planners_compiled_kernels() -> None:
    assert "scipy" not in loaded(SIM_VEHICLE)
    # the twin: using the planner loads them (the lazy import works, it does not hide them)
    assert "scipy" in loaded("import planner_core\nplanner_core.plan")


def test_lazy_public_names_are_the_functions_even_after_their_submodules_load() -> None:
    import planner_core
    import planner_core.repair
    import planner_core.router

    assert callable(planner_core.repair) and planner_core.repair.__module__ == \
        "planner_core.repair"
    assert planner_core.route.__module__ == "planner_core.router"
    assert sorted(planner_core.__all__) == sorted(planner_core._HOME)
    with pytest.raises(AttributeError):
        _ = planner_core.no_such_name  # type: ignore[attr-defined]


def test_a_sync_agent_does_not_load_asyncio() -> None:
    """``run_service`` imports asyncio only for an async service (``Service.run_async``): the
    planner agent is threads and queues, and asyncio brings ssl and concurrent.futures. (The
    vehicle agent, sim and MAVSDK alike, is asyncio: its driver interface is.)"""
    got = loaded(AGENTS["agents.planner"])
    assert not got & {"asyncio", "ssl"}, got & {"asyncio", "ssl"}
    # the twin: an async service does load it, through the same entry point
    assert "asyncio" in loaded(
        "import argparse\nfrom fleet.cli.service import Service\n"
        "async def main(stop):\n    return 0\n"
        "assert Service('t', argparse.Namespace()).run_async(main) == 0")


def _cli(*argv: str) -> str:
    return ("from fleet.cli.main import main\ntry:\n"
            f"    main({list(argv)!r})\nexcept SystemExit:\n    pass")


@pytest.mark.parametrize("command", ["router", "map-service"])
def test_a_service_subcommand_imports_only_its_own_module(command: str) -> None:
    """``fleet router`` / ``fleet map-service`` (what ``fleet up`` starts first, and waits on)
    import their own subcommand's module, not every other one's (OR-Tools, plots, the console);
    the twin: ``fleet --help`` builds every subcommand and loads them."""
    assert not loaded(_cli(command, "--help")) & {"matplotlib", "rich", "ortools"}
    assert {"rich", "ortools"} <= loaded(_cli("--help"))  # the console's tables, the solver


def test_each_subcommand_name_maps_to_the_module_that_registers_it() -> None:
    """``COMMAND_MODULES`` (the lean entry's table) names exactly what each module of
    ``SUBCOMMAND_MODULES`` registers, and a lean parser's subcommand is the full parser's."""
    import argparse

    from fleet.cli.main import COMMAND_MODULES, SUBCOMMAND_MODULES, build_parser

    def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        return dict(action.choices)

    registered = {name: module for module in SUBCOMMAND_MODULES
                  for name in subparsers(build_parser((module,)))}
    assert registered == COMMAND_MODULES
    full = subparsers(build_parser())
    for name, module in COMMAND_MODULES.items():
        assert subparsers(build_parser((module,)))[name].format_help() == \
            full[name].format_help()
