"""Bus helpers: shared flags → Zenoh config, multicast off, the router and its deploy config."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from fleet.contract.bus import (
    DEFAULT_ENDPOINT,
    BusError,
    BusSettings,
    add_bus_arguments,
    open_session,
    settings_from_args,
    zenoh_config,
)
from fleet.contract.keys import KeyNameError
from tests.conftest import REPO, Processes, fleet_argv, free_port, wait_until


def _parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    return parser.parse_args(argv)


def test_defaults_are_a_client_of_the_local_router_with_multicast_off() -> None:
    config = zenoh_config(settings_from_args(_parse()))
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == [DEFAULT_ENDPOINT]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


def test_flags_set_mode_endpoints_and_fleet() -> None:
    args = _parse("--mode", "peer", "--listen", "tcp/127.0.0.1:0", "--connect",
                  "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2", "--fleet", "blue")
    settings = settings_from_args(args)
    assert settings.fleet == "blue"
    config = zenoh_config(settings)
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert len(json.loads(config.get_json("connect/endpoints"))) == 2


def test_config_file_then_flags_override() -> None:
    settings = BusSettings(mode="router", listen=("tcp/127.0.0.1:9",),
                           config_path=REPO / "deploy" / "router.json5")
    config = zenoh_config(settings)
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9"]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False


def test_bad_config_and_bad_fleet_names_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(BusError, match="bad Zenoh configuration"):
        zenoh_config(BusSettings(config_path=tmp_path / "missing.json5"))
    with pytest.raises(KeyNameError):
        settings_from_args(_parse("--fleet", "a/b"))
    with pytest.raises(BusError, match="cannot open"):
        open_session(BusSettings(connect=(f"tcp/127.0.0.1:{free_port()}",)))


def test_router_runs_from_the_deploy_config(processes: Processes) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = processes.start(fleet_argv("router", "--zenoh-config",
                                        str(REPO / "deploy" / "router.json5"),
                                        "--listen", endpoint))
    assert router.stdout is not None
    ready = json.loads(router.stdout.readline())
    assert ready["event"] == "ready" and ready["listen"] == [endpoint]
    settings = BusSettings(connect=(endpoint,))
    with open_session(settings) as one, open_session(settings) as two:
        got: list[bytes] = []
        with one.declare_subscriber("fleet/t/ping", lambda s: got.append(s.payload.to_bytes())):
            wait_until(lambda: (two.put("fleet/t/ping", b"hi"), bool(got))[1], 10, "a sample")
    router.terminate()
    wait_until(lambda: router.poll() is not None, 10, "the router to stop on SIGTERM")
    assert router.returncode == 0
