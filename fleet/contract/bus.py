"""Opening a Zenoh session from the shared command-line flags.

Every ``fleet`` command that talks to the bus takes the same flags (see
:func:`add_bus_arguments`): ``--connect``, ``--listen``, ``--mode``, ``--zenoh-config`` and
``--fleet``. Multicast scouting is off unless a config file turns it on, so processes find each
other only through explicit endpoints (a router, usually ``fleet router``).

Sessions and declarations are context managers: ``with open_session(settings) as session: ...``.
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh
from zenoh import ext

from fleet.contract import keys

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_FLEET = "default"
Mode = Literal["client", "peer", "router"]


class BusError(RuntimeError):
    """The bus could not be opened (bad config, unreachable router)."""


@dataclass(frozen=True)
class BusSettings:
    """How to join the bus. ``connect`` defaults to the local router for clients and peers."""

    mode: Mode = "client"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_path: Path | None = None
    fleet: str = DEFAULT_FLEET
    multicast_scouting: bool = False
    extra_json5: dict[str, str] = field(default_factory=dict)
    connect_source: str = ""  # where ``connect`` came from (flag, env, run dir), for errors


def json_encoding(kind: str) -> zenoh.Encoding:
    """The Zenoh encoding of a contract message: ``application/json`` with the message's schema
    id (``urn:uav-fleet-planner:<kind>:v<schema_version>``, the ``$id`` of its JSON Schema in
    docs/schemas/), so other tools on the bus can decode and check what they receive."""
    from fleet.contract.messages import SCHEMA_VERSION

    return zenoh.Encoding.APPLICATION_JSON.with_schema(
        f"urn:uav-fleet-planner:{kind}:v{SCHEMA_VERSION}")


#: The encoding of an error reply (``Query.reply_err``): a line of text, not a contract message.
ERROR_ENCODING = zenoh.Encoding.TEXT_PLAIN


def reply_error(query: zenoh.Query, text: str, limit: int = 4096) -> None:
    """Answer ``query`` with an error: ``text`` (cut to ``limit`` characters), ``text/plain``,
    so that every reply on the bus says what it is (contract messages: :func:`json_encoding`)."""
    query.reply_err(text[:limit].encode(), encoding=ERROR_ENCODING)


def declare_message_publisher(session: zenoh.Session, key_expr: str, kind: str, *,
                              cache_samples: int = 1, heartbeat_s: float = 1.0,
                              priority: zenoh.Priority | None = None
                              ) -> ext.AdvancedPublisher:
    """An advanced publisher of one contract message kind: a cache of its last samples for
    late joiners, periodic heartbeats for miss detection, publisher detection, and the
    message's JSON encoding. One place for the settings every publisher of missions,
    paths, map changes and allocations shares. ``priority``: Zenoh's (default ``DATA``)."""
    return ext.declare_advanced_publisher(
        session, key_expr, encoding=json_encoding(kind), priority=priority,
        cache=ext.CacheConfig(max_samples=cache_samples),
        sample_miss_detection=ext.MissDetectionConfig(heartbeat=heartbeat_s,
                                                      sporadic_heartbeat=None),
        publisher_detection=True)


def declare_topic_publisher(session: zenoh.Session, topic: keys.UavTopic, fleet: str,
                            uav_id: str) -> ext.AdvancedPublisher:
    """The advanced publisher of one UAV's ``topic``, with the topic's QoS (keys.py)."""
    return declare_message_publisher(session, topic.key(fleet, uav_id), topic.name,
                                     cache_samples=max(topic.cache_samples, 1),
                                     heartbeat_s=topic.heartbeat_s)


def declare_topic_subscriber(session: zenoh.Session, key_expr: str,
                             callback: Callable[[zenoh.Sample], None]
                             ) -> ext.AdvancedSubscriber[None]:
    """An advanced subscriber to a cached per-UAV topic (one UAV's key or a ``uav/*``
    selector): the publishers' latest sample on start (and from a publisher that appears
    later), and a missed sample recovered on the publisher's heartbeat."""
    return ext.declare_advanced_subscriber(
        session, key_expr, callback,
        history=ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=ext.RecoveryConfig(heartbeat=True, periodic_queries=None))


def endpoints_of(settings: BusSettings) -> tuple[str, ...]:
    """Where ``settings`` connect: ``--connect``, else the endpoints its config file names."""
    if settings.connect or settings.config_path is None:
        return tuple(settings.connect)
    try:
        value = json.loads(zenoh.Config.from_file(str(settings.config_path))
                           .get_json("connect/endpoints"))
    except (zenoh.ZError, ValueError):
        return ()
    return tuple(str(e) for e in value) if isinstance(value, list) else ()


def add_bus_arguments(parser: argparse.ArgumentParser, *, default_mode: Mode = "client") -> None:
    group = parser.add_argument_group("bus", "how to reach the Zenoh bus")
    group.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT",
        help="endpoint to connect to (repeatable); default: $FLEET_ENDPOINT, else the "
        f"running fleet's RUN_DIR/endpoint, else {DEFAULT_ENDPOINT}",
    )
    group.add_argument(
        "--listen", action="append", default=[], metavar="ENDPOINT",
        help="endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:0",
    )
    group.add_argument(
        "--mode", choices=["client", "peer", "router"], default=default_mode,
        help=f"Zenoh session mode (default: {default_mode})",
    )
    group.add_argument(
        "--zenoh-config", type=Path, default=None, metavar="FILE",
        help="Zenoh JSON5 config file; the flags above override its values",
    )
    group.add_argument(
        "--fleet", default=None,
        help="fleet name: every key lives under fleet/<name>/ (default: $FLEET_NAME, else "
        "the running fleet's RUN_DIR/fleet, else 'demo')",
    )


def settings_from_args(args: argparse.Namespace) -> BusSettings:
    from fleet.contract import endpoint  # the one place the defaults are resolved

    fleet = keys.check_chunk(endpoint.resolve_fleet(args.fleet))
    connect, source = tuple(args.connect), "--connect"
    config = args.zenoh_config
    if not connect and config is not None:
        source = f"{config}, given with --zenoh-config"
    if not connect and config is None and args.mode != "router":
        # a secured fleet's operator credential, if any
        config, source = endpoint.resolve_credential()
    if not connect and config is None and args.mode != "router":
        resolved = endpoint.resolve_endpoints(())
        connect, source = resolved.endpoints, resolved.source
    return BusSettings(
        mode=args.mode,
        connect=connect,
        listen=tuple(args.listen),
        config_path=config,
        fleet=fleet,
        connect_source=source,
    )


def zenoh_config(settings: BusSettings) -> zenoh.Config:
    """Build the Zenoh config: file (if any), then mode, endpoints, scouting off, no
    shared-memory transport outside routers."""
    try:
        config = (
            zenoh.Config.from_file(str(settings.config_path))
            if settings.config_path is not None
            else zenoh.Config()
        )
        config.insert_json5("mode", json.dumps(settings.mode))
        connect = list(settings.connect)
        if not connect and settings.config_path is None and settings.mode != "router":
            connect = [DEFAULT_ENDPOINT]
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(connect))
        if settings.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        if settings.config_path is None:
            multicast = json.dumps(settings.multicast_scouting)
            config.insert_json5("scouting/multicast/enabled", multicast)
        if settings.mode != "router":
            # the shared-memory transport's pool (16 MB, locked in memory, made on the first
            # message over 3 KB) would cost every agent process 16 MB of RSS; fleet messages
            # are small and a loopback TCP copy of them is cheap
            config.insert_json5("transport/shared_memory/enabled", "false")
        for key, value in settings.extra_json5.items():
            config.insert_json5(key, value)
    except (zenoh.ZError, OSError, ValueError) as error:
        raise BusError(f"bad Zenoh configuration: {error}") from error
    return config


def open_session(settings: BusSettings) -> zenoh.Session:
    """Open a session (use it with ``with``); raises :class:`BusError` if it cannot."""
    config = zenoh_config(settings)
    try:
        return zenoh.open(config)
    except zenoh.ZError as error:
        from fleet.contract import endpoint

        if settings.connect_source and settings.mode == "client":
            why = endpoint.explain(  # the endpoints really tried: the config's if no flag
                endpoint.Resolved(endpoints_of(settings), settings.connect_source),
                settings.config_path)
        else:
            why = endpoint.clean_error(str(error))
        raise BusError(f"cannot open a Zenoh session ({settings.mode}): {why}") from error


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (call from the main thread of a service process)."""
    stop = threading.Event()

    def handler(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop
