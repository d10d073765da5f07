"""Zenoh transport settings per link type (one place; ``fleet security init`` and the deploy/
router configs use them; docs: deploy/README.md, docs/links.md).

The split that makes a patient transport safe: the **map lease** (``fleet.contract.lease``,
3 s) bounds how stale a map a UAV flies on, whatever the transport does; so the Zenoh session
over a radio may wait long through stalls instead of dropping and re-establishing (which loses
what was queued and re-runs every declaration, history query and liveliness exchange).

``lan`` is Zenoh's defaults (lease 10 s). ``radio`` (a lossy, slow link between a UAV's router
and the ground router, e.g. 30 % loss and 100 ms one way): a 30 s lease with a keep-alive
every 3 s (ten per lease: several may be lost), deeper queues for data and a blocking
publisher that waits 30 s before it gives the link up, and a connect that retries every 1-4 s
forever (a router comes back by itself after a partition).
"""

from __future__ import annotations

import copy
from typing import Any, Literal

LinkType = Literal["lan", "radio"]

_RADIO_TRANSPORT: dict[str, Any] = {
    "link": {"tx": {
        "lease": 30_000,  # ms
        "keep_alive": 10,  # keep-alives per lease
        "queue": {
            "size": {"control": 2, "real_time": 2, "interactive_high": 2,
                     "interactive_low": 2, "data_high": 4, "data": 8, "data_low": 4,
                     "background": 2},
            "congestion_control": {"drop": {"wait_before_drop": 1000},  # µs
                                   "block": {"wait_before_close": 30_000_000}},  # µs
        },
    }},
}
_RADIO_CONNECT: dict[str, Any] = {
    "timeout_ms": -1,
    "exit_on_failure": False,
    "retry": {"period_init_ms": 1000, "period_max_ms": 4000, "period_increase_factor": 2},
}


def merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    """``base`` updated by ``extra``, nested dicts merged (neither is changed)."""
    out = copy.deepcopy(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def apply(config: dict[str, Any], link: LinkType) -> dict[str, Any]:
    """``config`` (a Zenoh config as a dict) with the settings of ``link`` merged in."""
    if link == "lan":
        return copy.deepcopy(config)
    out = merge(config, {"transport": _RADIO_TRANSPORT})
    if "connect" in out:
        out["connect"] = merge(out["connect"], _RADIO_CONNECT)
    return out
