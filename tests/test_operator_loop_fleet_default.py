"""One default for ``--fleet`` on every command: ``$FLEET_NAME``, then the running fleet's
``RUN_DIR/fleet``, then ``demo`` (``fleet.contract.endpoint.resolve_fleet``) — ``fleet security
init/table`` included."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from fleet.cli.main import build_parser
from tests.conftest import REPO


def _fleet_defaults(parser: argparse.ArgumentParser, path: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out |= _fleet_defaults(sub, f"{path} {name}")
        elif "--fleet" in action.option_strings:
            out[path] = action.default
    return out


def test_no_fleet_flag_has_a_literal_default() -> None:
    defaults = _fleet_defaults(build_parser(), "fleet")
    assert {"fleet security init", "fleet security table", "fleet status",
            "fleet zones add", "fleet up"} <= set(defaults)
    assert {path: d for path, d in defaults.items() if d is not None} == {}
    # The checker's twin: a literal default is found.
    toy = argparse.ArgumentParser()
    toy.add_argument("--fleet", default="default")
    assert _fleet_defaults(toy, "x") == {"x": "default"}


def _fleet(cwd: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if k not in ("FLEET_NAME", "FLEET_RUN_DIR")}
    return subprocess.run([sys.executable, "-m", "fleet.cli.main", *args], cwd=cwd,
                          env={**base, "PYTHONPATH": str(REPO), **env}, capture_output=True,
                          text=True, timeout=60)


def _fleets_in(table: str) -> set[str]:
    return {cell.split("/")[1] for line in table.splitlines()[2:]
            for cell in line.split("`") if cell.startswith("fleet/")}


def test_security_table_and_init_take_the_fleet_every_command_takes(tmp_path: Path) -> None:
    assert _fleets_in(_fleet(tmp_path, "security", "table", "--uav", "uav1").stdout) == {"demo"}
    table = _fleet(tmp_path, "security", "table", "--uav", "uav1", FLEET_NAME="blue")
    assert table.returncode == 0 and _fleets_in(table.stdout) == {"blue"}, table.stderr
    flag = _fleet(tmp_path, "security", "table", "--fleet", "green", FLEET_NAME="blue")
    assert _fleets_in(flag.stdout) == {"green"}  # the flag wins
    (tmp_path / "out" / "run").mkdir(parents=True)
    (tmp_path / "out" / "run" / "fleet").write_text("red\n")  # a running fleet up's
    assert _fleets_in(_fleet(tmp_path, "security", "table").stdout) == {"red"}

    done = _fleet(tmp_path, "security", "init", str(tmp_path / "sec"), "--uav", "uav1",
                  FLEET_NAME="blue")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["fleet"] == "blue"
    router = json.loads((tmp_path / "sec" / "router.ground.json5").read_text())
    exprs = json.dumps(router["access_control"])
    assert "fleet/blue/" in exprs and "fleet/demo/" not in exprs
    # A bad name from the environment is refused like a bad flag, and nothing is written;
    # the valid twin is the init above.
    for args in (("init", str(tmp_path / "bad")), ("table",)):
        bad = _fleet(tmp_path, "security", *args, FLEET_NAME="a/b")
        assert bad.returncode == 2, bad.stderr
        assert "'a/b' is not a valid name" in bad.stderr and "Traceback" not in bad.stderr
        assert bad.stdout == ""
    assert not (tmp_path / "bad").exists()
