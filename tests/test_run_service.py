"""``fleet.cli.service.run_service``: the one start-up of every long-running process, run here
in-process against the real router (the services' own end-to-end tests start them for real).

Each refusal (bad log level, bad fleet name, bad flag, a bus that does not open) has its valid
twin: the same start-up with good input serves and exits 0.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from fleet.cli.service import Service, add_service_arguments, run_service
from fleet.contract.errors import ExitCode, UsageError
from tests.conftest import Router


@pytest.fixture(autouse=True)
def _keep_signal_handlers() -> Iterator[None]:
    """run_service installs SIGINT/SIGTERM handlers; give pytest its own back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def _parser(*, bus: bool = True) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="svc")
    parser.add_argument("--limit", type=int, default=1)
    add_service_arguments(parser, "WARNING", bus=bus)
    return parser


def _args(router: Router, fleet: str, *extra: str) -> argparse.Namespace:
    return _parser().parse_args([*router.bus_flags(fleet), *extra])


def _serving(opened: list[zenoh.Session]) -> Callable[[Service], int | None]:
    def serve(svc: Service) -> int | None:
        if svc.args.limit < 0:
            raise UsageError("--limit must be >= 0")
        fleet = svc.fleet
        session = svc.open_bus()
        opened.append(session)
        session.put(f"fleet/{fleet}/probe", b"x")  # the session really works
        svc.ready(fleet=fleet, limit=svc.args.limit)
        return None

    return serve


def test_a_service_serves_prints_its_ready_line_and_exits_0(
        router: Router, fleet_name: str, capsys: pytest.CaptureFixture[str]) -> None:
    opened: list[zenoh.Session] = []
    assert run_service("svc", _args(router, fleet_name, "--limit", "4"), _serving(opened)) == 0
    out, err = capsys.readouterr()
    assert [json.loads(line) for line in out.splitlines()] == [
        {"event": "ready", "fleet": fleet_name, "limit": 4}]
    assert err == ""
    assert len(opened) == 1 and opened[0].is_closed()  # closed when serve returned


def test_bad_flags_are_one_line_and_exit_2_before_the_bus_is_tried(
        router: Router, fleet_name: str, capsys: pytest.CaptureFixture[str]) -> None:
    opened: list[zenoh.Session] = []
    code = run_service("svc", _args(router, fleet_name, "--limit", "-1"), _serving(opened))
    assert code == ExitCode.USAGE and opened == []
    assert capsys.readouterr() == ("", "svc: --limit must be >= 0\n")
    # a fleet name that cannot be a key chunk: the same
    code = run_service("svc", _args(router, "a/b"), _serving(opened))
    assert code == ExitCode.USAGE and opened == []
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("svc: ") and len(err.splitlines()) == 1


def test_a_bus_that_does_not_open_exits_3(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    args = _parser().parse_args(["--zenoh-config", str(tmp_path / "missing.json5")])
    code = run_service("svc", args, _serving([]))
    assert code == ExitCode.UNREACHABLE
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("svc: ") and "Zenoh" in err


def test_the_log_level_is_validated() -> None:
    assert _parser(bus=False).parse_args(["--log-level", "debug"]).log_level == "DEBUG"
    with pytest.raises(SystemExit) as exited:
        _parser(bus=False).parse_args(["--log-level", "verbose"])
    assert exited.value.code == 2
    # a namespace without a valid level (a parser built by hand) is refused, not guessed
    assert run_service("svc", argparse.Namespace(log_level="loud"), lambda svc: 0) == 2
    assert run_service("svc", argparse.Namespace(log_level="info"), lambda svc: 0) == 0


def test_sigterm_sets_stop_and_the_serve_exit_code_is_kept() -> None:
    def serve(svc: Service) -> int:
        assert not svc.stop.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        assert svc.stop.wait(10)
        return ExitCode.CRASH_INJECTED  # any code serve returns is the process's

    args = _parser(bus=False).parse_args([])
    assert run_service("svc", args, serve) == ExitCode.CRASH_INJECTED


def test_an_async_service_runs_until_sigint() -> None:
    seen: list[bool] = []

    def serve(svc: Service) -> int | None:
        async def main(stop: asyncio.Event) -> int:
            seen.append(stop.is_set())
            os.kill(os.getpid(), signal.SIGINT)
            await asyncio.wait_for(stop.wait(), 10)
            return ExitCode.OK

        return svc.run_async(main)

    assert run_service("svc", _parser(bus=False).parse_args([]), serve) == 0
    assert seen == [False]
