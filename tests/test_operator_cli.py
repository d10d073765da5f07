"""The operator CLI's polish: version, help on every flag, one timeout spelling, one --fleet
default, where clients look for the fleet, and what the summary and progress lines say."""

from __future__ import annotations

import argparse
import io
import json
import logging
import re
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest
from rich.console import Console

from fleet.cli.main import build_parser
from fleet.contract import endpoint
from fleet.operator.commands.up_cmd import (
    _JsonFormatter,
    _progress_lines,
    _UtcFormatter,
    live_table,
    print_summary,
)
from fleet.operator.launch.launcher import FleetRun
from fleet.operator.scenarios.fleet_scenario import resolve_fleet_scenario
from tests.conftest import REPO


def _flags(parser: argparse.ArgumentParser, path: str) -> list[tuple[str, argparse.Action]]:
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += _flags(sub, f"{path} {name}")
        elif not isinstance(action, argparse._HelpAction | argparse._VersionAction):
            out.append((path, action))
    return out


def test_every_flag_of_every_command_has_help_and_timeouts_are_spelt_one_way() -> None:
    flags = _flags(build_parser(), "fleet")
    assert len({path for path, _ in flags}) >= 15  # the walk really reached the subcommands
    missing = [f"{path} {a.option_strings or a.dest}" for path, a in flags if not a.help]
    assert missing == []
    spellings = {o for _, a in flags for o in a.option_strings if "timeout" in o}
    assert spellings == {"--timeout-s"}
    # The checker's twin: a flag without help is found.
    bare = argparse.ArgumentParser()
    bare.add_argument("--bare")
    assert [a.dest for _, a in _flags(bare, "x") if not a.help] == ["bare"]


def test_version_and_plain_help() -> None:
    done = subprocess.run([sys.executable, "-m", "fleet.cli.main", "--version"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.split()[:2] == ["fleet",
                                                               version("uav-fleet-planner")]
    up_help = subprocess.run([sys.executable, "-m", "fleet.cli.main", "up", "--help"],
                             cwd=REPO, capture_output=True, text=True, timeout=60).stdout
    assert "``" not in up_help and "**" not in up_help and "\n::" not in up_help
    assert "--listen ENDPOINT" in up_help and "tcp/127.0.0.1:7447" in up_help


def test_endpoint_and_fleet_resolution_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch
                                             ) -> None:
    monkeypatch.chdir(tmp_path)
    for var in (endpoint.ENV_ENDPOINT, endpoint.ENV_FLEET, endpoint.ENV_RUN_DIR):
        monkeypatch.delenv(var, raising=False)
    assert endpoint.resolve_endpoints(()).endpoints == (endpoint.DEFAULT_ENDPOINT,)
    assert endpoint.resolve_fleet(None) == "demo"
    (tmp_path / "out" / "run").mkdir(parents=True)
    endpoint.write_run_files(tmp_path / "out" / "run", "tcp/127.0.0.1:1111", "blue")
    assert endpoint.resolve_endpoints(()).endpoints == ("tcp/127.0.0.1:1111",)
    assert "out/run/endpoint" in endpoint.resolve_endpoints(()).source
    assert endpoint.resolve_fleet(None) == "blue"
    monkeypatch.setenv(endpoint.ENV_ENDPOINT, "tcp/127.0.0.1:2222, tcp/127.0.0.1:3333")
    monkeypatch.setenv(endpoint.ENV_FLEET, "red")
    assert endpoint.resolve_endpoints(()).endpoints == ("tcp/127.0.0.1:2222",
                                                        "tcp/127.0.0.1:3333")
    assert endpoint.resolve_fleet(None) == "red"
    assert endpoint.resolve_endpoints(["tcp/127.0.0.1:4444"]).endpoints == (
        "tcp/127.0.0.1:4444",)
    assert endpoint.resolve_fleet("green") == "green"
    monkeypatch.delenv(endpoint.ENV_ENDPOINT)
    monkeypatch.setenv(endpoint.ENV_RUN_DIR, str(tmp_path / "elsewhere"))
    assert endpoint.resolve_endpoints(()).source == "the default"  # no file there
    endpoint.remove_run_files(tmp_path / "out" / "run")
    assert not (tmp_path / "out" / "run" / "endpoint").exists()
    text = "Unable to connect!  at /root/.cargo/git/zenoh/src/net/orchestrator.rs:447."
    assert endpoint.clean_error(text) == "Unable to connect!"


def _offline_run(tmp_path: Path) -> FleetRun:
    return FleetRun(resolve_fleet_scenario("city"), tmp_path, fleet="demo")


def test_summary_progress_and_table_text(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                         ) -> None:
    run = _offline_run(tmp_path)
    summary = run.summary(1.0)
    print_summary(summary, as_json=False)
    text = capsys.readouterr().out
    assert "None" not in text and "no edit -> repaired path latency measured" in text
    summary["repair_latency_ms"] = {"n": 2, "p50": 41.5, "max": 60.0}
    print_summary(summary, as_json=False)  # the twin: measured latencies are printed
    assert "p50 41.5 ms, max 60.0 ms (2 repairs measured)" in capsys.readouterr().out

    buffer = io.StringIO()
    _progress_lines(Console(file=buffer, force_terminal=False, width=200))(run)
    assert re.fullmatch(r"\[fleet\] 0/5 missions complete, 0/0 targets, 0 repairs\n",
                        buffer.getvalue()), buffer.getvalue()

    run.views["uav1"].paths, run.views["uav1"].map_revision = 3, 7
    table = io.StringIO()
    Console(file=table, width=200).print(live_table(run))
    assert "paths (map rev)" in table.getvalue() and "3 (r7)" in table.getvalue()


def test_launcher_log_lines_carry_utc_iso_timestamps() -> None:
    record = logging.LogRecord("fleet.up", logging.WARNING, __file__, 1, "restarted %s",
                               ("planner-uav1",), None)
    record.created, record.msecs = 0.25, 250.0
    line = _UtcFormatter("%(asctime)s %(levelname)s %(name)s: %(message)s").format(record)
    assert line == "1970-01-01T00:00:00.250Z WARNING fleet.up: restarted planner-uav1"
    assert json.loads(_JsonFormatter().format(record)) == {  # --log-json
        "time": "1970-01-01T00:00:00.250Z", "level": "WARNING", "logger": "fleet.up",
        "message": "restarted planner-uav1"}
