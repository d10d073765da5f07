"""The dependency rules of DESIGN.md, checked on the source (AST), not by convention.

- ``planner_core`` imports only the standard library, numpy, shapely and scipy (and itself);
  no I/O or clock modules either (it is pure: time and randomness are arguments).
- ``fleet`` never imports ``agents`` or ``sim_agents`` (it starts them as processes).
- ``agents`` and ``sim_agents`` never import each other (peers behind the same contract).
- ``fleet.vehicle`` (the one vehicle agent, its rules and its driver interface) imports
  neither ``agents``, ``sim_agents`` nor ``mavsdk``: the drivers sit above it.
- ``fleet.contract`` (the wire, the exit codes and error base, the endpoint resolution) imports
  nothing else of ``fleet``; ``fleet.security`` (credentials, ACL) only the contract;
  ``fleet.cli`` (the entry point, flag types, ``run_service``) neither the services, the
  operator tools nor the console; and ``fleet.services`` never imports ``fleet.operator`` (the
  operator tools sit on top).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PURE_ALLOWED = {"numpy", "shapely", "scipy", "planner_core"}
#: Standard-library modules that would make the core impure (I/O, clocks, processes, network).
PURE_FORBIDDEN_STDLIB = {"time", "datetime", "asyncio", "sqlite3", "socket", "subprocess",
                         "threading", "multiprocessing", "os", "io", "pathlib", "logging"}


def imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module"
              and node.args and isinstance(node.args[0], ast.Constant)):
            roots.add(str(node.args[0].value).split(".")[0])
    return roots


def sources(package: str) -> list[Path]:
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found for {package}"
    return files


@pytest.mark.parametrize("path", sources("planner_core"), ids=lambda p: p.name)
def test_planner_core_is_pure(path: Path) -> None:
    roots = imported_roots(path) - {"__future__"}
    stdlib = set(sys.stdlib_module_names)
    bad = {r for r in roots if r not in PURE_ALLOWED and (r not in stdlib
                                                           or r in PURE_FORBIDDEN_STDLIB)}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


@pytest.mark.parametrize("path", sources("fleet"), ids=lambda p: str(p.relative_to(ROOT)))
def test_fleet_never_imports_agents(path: Path) -> None:
    bad = imported_roots(path) & {"agents", "sim_agents"}
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def imported_modules(path: Path) -> set[str]:
    """Every absolute module name ``path`` imports (``a.b.c`` for ``from a.b.c import x``)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def imports_under(path: Path, packages: set[str]) -> set[str]:
    return {m for m in imported_modules(path)
            if any(m == p or m.startswith(p + ".") for p in packages)}


#: (package, packages it must never import)
ABOVE_SECURITY = {"fleet.cli", "fleet.services", "fleet.operator", "fleet.console"}
LAYERS = [("agents", {"sim_agents"}), ("sim_agents", {"agents"}),
          ("fleet/contract", {*ABOVE_SECURITY, "fleet.security"}),
          ("fleet/security", ABOVE_SECURITY),
          ("fleet/cli", {"fleet.services", "fleet.operator", "fleet.console"}),
          ("fleet/services", {"fleet.operator"}),
          # the vehicle agent and its drivers' interface sit below the agents that drive them
          ("fleet/vehicle", {"agents", "sim_agents", "mavsdk"})]


@pytest.mark.parametrize(("path", "forbidden"),
                         [(p, f) for package, f in LAYERS for p in sources(package)],
                         ids=lambda x: str(x.relative_to(ROOT)) if isinstance(x, Path) else "")
def test_layers_import_only_downward(path: Path, forbidden: set[str]) -> None:
    bad = imports_under(path, forbidden)
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_layer_checker_catches_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "x.py"
    bad.write_text("from fleet.operator.scenario import load\nimport fleet.services.mapservice\n"
                   "from fleet.contract import keys\n")
    assert imports_under(bad, {"fleet.operator"}) == {"fleet.operator.scenario",
                                                     "fleet.operator.scenario.load"}
    assert imports_under(bad, {"fleet.services"}) == {"fleet.services.mapservice"}
    # the valid twin: a downward import is not a violation
    assert imports_under(bad, {"fleet.operator", "fleet.services"}) & {"fleet.contract"} == set()
    assert "fleet.contract.keys" in imported_modules(bad)


def test_layer_checker_sees_a_driver_below_the_vehicle_agent(tmp_path: Path) -> None:
    """``fleet.vehicle`` importing MAVSDK or the sim is seen; its valid twin, an import of
    ``fleet.vehicle`` itself (what the drivers do), is not."""
    bad = tmp_path / "x.py"
    bad.write_text("from mavsdk.asyncio import Mavsdk\nimport sim_agents.vehicle.kinematics\n"
                   "from fleet.vehicle import rules\n")
    assert imports_under(bad, {"agents", "sim_agents", "mavsdk"}) == {
        "mavsdk.asyncio", "mavsdk.asyncio.Mavsdk", "sim_agents.vehicle.kinematics"}
    assert imports_under(bad, {"fleet.vehicle"}) == {"fleet.vehicle", "fleet.vehicle.rules"}


def test_layer_checker_sees_lazy_imports(tmp_path: Path) -> None:
    """An import inside a function (the contract's old lazy ``from fleet.cli import endpoint``)
    counts like one at the top; its valid twin, a lazy import of the contract, does not."""
    bad = tmp_path / "x.py"
    bad.write_text("def f():\n    from fleet.cli import endpoint\n"
                   "def g():\n    from fleet.contract import endpoint\n")
    assert imports_under(bad, {"fleet.cli"}) == {"fleet.cli", "fleet.cli.endpoint"}
    assert imports_under(bad, {"fleet.security", "fleet.services"}) == set()


def test_checker_catches_a_violation(tmp_path: Path) -> None:
    bad = tmp_path / "x.py"
    bad.write_text("import zenoh\nfrom agents.planner import main\nimport time\n")
    assert {"zenoh", "agents", "time"} <= imported_roots(bad)


def _keys_call(node: ast.AST) -> bool:
    """``keys.<function>(...)`` (a key from the keys module)."""
    if isinstance(node, ast.FormattedValue):
        node = node.value
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and isinstance(node.func.value, ast.Name) and node.func.value.id == "keys")


def _starts_a_chunk(node: ast.AST) -> bool:
    """A string (or f-string) that starts with ``/``: it extends a key by a chunk."""
    if isinstance(node, ast.JoinedStr) and node.values:
        node = node.values[0]
    return (isinstance(node, ast.Constant) and isinstance(node.value, str)
            and node.value.startswith("/"))


def built_bus_keys(path: Path) -> list[str]:
    """The keys a source file builds itself: an f-string with a UAV wildcard (``…/uav/*…``),
    or a key of the keys module extended by a chunk (``f"{keys.map_edit(f)}/*"``,
    ``keys.map_edit(f) + "/"``). Keys belong in ``fleet.contract.keys``, not at the call site."""
    tree = ast.parse(path.read_text(), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr):
            text = "".join(v.value for v in node.values
                           if isinstance(v, ast.Constant) and isinstance(v.value, str))
            extended = any(_keys_call(a) and _starts_a_chunk(b)
                           for a, b in zip(node.values, node.values[1:], strict=False))
            if "uav/*" in text or extended:
                out.append(f"line {node.lineno}: {text}")
        elif (isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add)
              and _keys_call(node.left) and _starts_a_chunk(node.right)):
            out.append(f"line {node.lineno}: keys call + a chunk")
    return out


@pytest.mark.parametrize("path", [p for package in ("fleet", "agents", "sim_agents")
                                  for p in sources(package)
                                  if p != ROOT / "fleet" / "contract" / "keys.py"],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_wildcard_keys_are_built_only_in_the_keys_module(path: Path) -> None:
    assert not built_bus_keys(path), f"{path.relative_to(ROOT)} builds {built_bus_keys(path)}"


def test_the_key_checker_sees_an_f_string_key_and_not_a_call(tmp_path: Path) -> None:
    bad = tmp_path / "x.py"
    bad.write_text('prefix = "fleet/f"\nkey = f"{prefix}/uav/*/telemetry"\n')
    assert built_bus_keys(bad) == ["line 2: /uav/*/telemetry"]
    good = tmp_path / "y.py"  # the valid twin: the same key from the keys module
    good.write_text('from fleet.contract import keys\nkey = keys.every_uav("f", "telemetry")\n'
                    '"""a docstring may say ``uav/*/telemetry``"""\n')
    assert built_bus_keys(good) == []
    assert built_bus_keys(ROOT / "fleet" / "contract" / "keys.py")  # where they are built


def test_the_key_checker_sees_a_keys_call_extended_by_a_chunk(tmp_path: Path) -> None:
    bad = tmp_path / "x.py"
    bad.write_text("from fleet.contract import keys\n"
                   "a = f\"{keys.map_edit('f')}/*\"\n"
                   "b = keys.map_edit('f') + '/'\n"
                   "c = keys.map_edit('f') + f'/{a}'\n")
    assert built_bus_keys(bad) == ["line 2: /*", "line 3: keys call + a chunk",
                                   "line 4: keys call + a chunk"]
    # the valid twin: the keys module's own functions, and a key quoted in a message
    good = tmp_path / "y.py"
    good.write_text("from fleet.contract import keys\n"
                    "a = keys.map_edit_any('f')\n"
                    "b = keys.map_edit_by('f', 'alice')\n"
                    "m = f\"{keys.map_edit('f')} refused\"\n")
    assert built_bus_keys(good) == []


#: The vehicle rules live once, in ``fleet.vehicle.rules``; no driver defines its own (the
#: emulated autopilot, ``sim_agents.autopilot``, is PX4's stand-in, not a vehicle agent).
VEHICLE_RULE_NAMES = {"flatten", "path_points", "choose_join", "segment_clear", "at_altitude",
                      "vertex_ahead", "known_zone", "known_zones", "zone_intervals",
                      "first_entry", "hold_distance", "decide", "braking_distance", "Stop",
                      "Polyline", "SafeZone", "KnownZone", "Zone", "VEHICLE_ROLE",
                      "HOLD_BUFFER_M", "ON_POINT_M", "CORE_TOL_M", "JOIN_FAR_M"}


def defined_names(path: Path) -> set[str]:
    """The module-level functions, classes and constants ``path`` defines."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return names


@pytest.mark.parametrize("path", [p for package in ("agents/mavsdk_vehicle", "sim_agents/vehicle",
                                                  "fleet/services", "fleet/vehicle")
                                  for p in sources(package)
                                  if p != ROOT / "fleet" / "vehicle" / "rules.py"],
                         ids=lambda p: str(p.relative_to(ROOT)))
def test_no_vehicle_rule_is_copied(path: Path) -> None:
    copies = defined_names(path) & VEHICLE_RULE_NAMES
    assert not copies, f"{path.relative_to(ROOT)} defines {sorted(copies)} (fleet.vehicle.rules)"


def test_vehicle_rules_are_pure_and_defined_once(tmp_path: Path) -> None:
    rules = ROOT / "fleet" / "vehicle" / "rules.py"
    assert not imported_roots(rules) & {"zenoh", "asyncio", "threading", "time", "mavsdk"}
    assert {"flatten", "choose_join", "decide", "VEHICLE_ROLE"} <= defined_names(rules)
    copy = tmp_path / "x.py"  # the checker's twin: a copy is seen
    copy.write_text("HOLD_BUFFER_M = 1.0\ndef choose_join():\n    pass\n")
    assert defined_names(copy) & VEHICLE_RULE_NAMES == {"HOLD_BUFFER_M", "choose_join"}
