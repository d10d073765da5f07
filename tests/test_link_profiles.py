"""Zenoh settings per link type: the radio profile is what the multi-host deploy/ configs carry,
and every config there loads in Zenoh."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from fleet.contract import link_profiles
from tests.conftest import REPO

DEPLOY = REPO / "deploy"


def _lease(config: zenoh.Config) -> int:
    return int(json.loads(config.get_json("transport/link/tx/lease")))


@pytest.mark.parametrize("name", ["router-mesh.json5", "router-ground.json5",
                                  "router-uav.json5"])
def test_multi_host_router_configs_carry_the_radio_link_settings(name: str) -> None:
    config = zenoh.Config.from_file(str(DEPLOY / name))
    assert _lease(config) == 30_000
    assert json.loads(config.get_json("transport/link/tx/keep_alive")) == 10
    retry = json.loads(config.get_json("connect/retry"))
    assert retry["period_max_ms"] == 4000


def test_the_single_host_router_keeps_zenohs_defaults() -> None:
    """The valid twin: a router on one machine needs no radio settings."""
    assert _lease(zenoh.Config.from_file(str(DEPLOY / "router.json5"))) == 10_000


def test_apply_merges_without_touching_the_rest() -> None:
    base = {"mode": "router", "connect": {"endpoints": ["tcp/g:7447"]},
            "transport": {"link": {"protocols": ["tls"]}}}
    radio = link_profiles.apply(base, "radio")
    assert radio["transport"]["link"]["protocols"] == ["tls"]
    assert radio["transport"]["link"]["tx"]["lease"] == 30_000
    assert radio["connect"]["endpoints"] == ["tcp/g:7447"]
    assert base == {"mode": "router", "connect": {"endpoints": ["tcp/g:7447"]},
                    "transport": {"link": {"protocols": ["tls"]}}}  # unchanged
    assert link_profiles.apply(base, "lan") == base
    zenoh.Config.from_json5(json.dumps(radio))  # Zenoh takes it


def test_a_radio_router_opens(tmp_path: Path) -> None:
    config = link_profiles.apply({"mode": "router", "listen": {"endpoints": [
        "tcp/127.0.0.1:0"]}, "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}}}, "radio")
    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))) as session:
        assert str(session.zid())
